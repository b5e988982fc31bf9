"""LeRobot's own generic policy checks (`tests/policies/test_policies.py` upstream), run on `beac`.

Upstream runs these for its in-tree policies only; a plugin policy should pass them too, since
LeRobot's tooling relies on the same properties: the `config` annotation of `__init__` is the
config class itself, the defaults build on a foreign feature layout (a camera and a 6-D arm,
LeRobot's dummy metadata), and a checkpoint saves and loads with identical parameters.
"""

import inspect

import torch
from lerobot.configs.types import FeatureType
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import get_policy_class, make_policy_config
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE
from lerobot.utils.feature_utils import dataset_to_policy_features

import lerobot_policy_beac  # noqa: F401  (registers `beac`, as LeRobot's scripts do on start-up)

MOTORS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]


def dummy_dataset_metadata(root) -> LeRobotDatasetMetadata:
    """The layout of upstream's `dummy_dataset_metadata` fixture: one 84x84 camera, 6-D state and action."""
    features = {
        f"{OBS_IMAGES}.laptop": {
            "dtype": "image",
            "shape": (84, 84, 3),
            "names": ["height", "width", "channels"],
        },
        ACTION: {"dtype": "float32", "shape": (6,), "names": MOTORS},
        OBS_STATE: {"dtype": "float32", "shape": (6,), "names": MOTORS},
    }
    return LeRobotDatasetMetadata.create(repo_id="local/dummy", fps=30, features=features, root=root)


def config_for(meta: LeRobotDatasetMetadata):
    """As upstream: actions are outputs, every other policy feature an input."""
    cfg = make_policy_config("beac", device="cpu")
    features = dataset_to_policy_features(meta.features)
    cfg.output_features = {key: ft for key, ft in features.items() if ft.type is FeatureType.ACTION}
    cfg.input_features = {key: ft for key, ft in features.items() if key not in cfg.output_features}
    return cfg


def test_get_policy_and_config_classes():
    policy_cls = get_policy_class("beac")
    policy_cfg = make_policy_config("beac")
    assert policy_cls.name == "beac"
    assert issubclass(
        policy_cfg.__class__, inspect.signature(policy_cls.__init__).parameters["config"].annotation
    )


def test_policy_defaults(tmp_path):
    policy = get_policy_class("beac")(config_for(dummy_dataset_metadata(tmp_path / "meta")))
    assert list(policy.config.input_features) == [OBS_STATE]  # the camera is ignored, with a warning


def test_save_and_load_pretrained(tmp_path):
    policy_cls = get_policy_class("beac")
    cfg = config_for(dummy_dataset_metadata(tmp_path / "meta"))
    policy = policy_cls(cfg)
    policy.to(cfg.device)
    save_dir = tmp_path / "test_save_and_load_pretrained_BEACPolicy"
    policy.save_pretrained(save_dir)
    loaded = policy_cls.from_pretrained(save_dir, config=cfg)
    torch.testing.assert_close(list(policy.parameters()), list(loaded.parameters()), rtol=0, atol=0)
