import hashlib
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering on the CPU

import gymnasium as gym  # noqa: E402
import pytest  # noqa: E402

import gym_invisible_push  # noqa: E402,F401  (registers the env)
from lerobot_beac.recording import RecordingConfig, record_demonstrations  # noqa: E402

REPO_ID = "local/invisible_push_test"
PROBE_REPO_ID = "local/invisible_push_probe_test"


def tree_digest(root) -> str:
    """One hash of every file under ``root`` (names and bytes): "nothing was written" checks."""
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        if path.is_file():
            digest.update(str(path.relative_to(root)).encode() + path.read_bytes())
    return digest.hexdigest()


@pytest.fixture
def env():
    env = gym.make(gym_invisible_push.ENV_ID)
    yield env
    env.close()


@pytest.fixture(scope="session")
def recorded_dataset(tmp_path_factory):
    """Six demonstrations recorded once for the whole session (read-only for tests)."""
    root = tmp_path_factory.mktemp("datasets") / "demos"
    summary = record_demonstrations(
        RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=6), progress=False
    )
    return root, summary


@pytest.fixture(scope="session")
def probe_dataset(tmp_path_factory):
    """Three demonstrations of the three-mode demonstrator (sweep, probe, push), recorded once for
    the whole session (read-only for tests)."""
    root = tmp_path_factory.mktemp("datasets") / "probe"
    summary = record_demonstrations(
        RecordingConfig(repo_id=PROBE_REPO_ID, root=root, num_episodes=3, probe={}), progress=False
    )
    return root, summary


@pytest.fixture
def synthetic_dataset(tmp_path):
    """``synthetic_dataset(**kwargs)`` writes a dataset with `make_synthetic_dataset` and returns its root."""
    count = iter(range(1000))
    return lambda **kwargs: make_synthetic_dataset(tmp_path / f"synthetic{next(count)}", **kwargs)


def make_synthetic_dataset(
    root, state_dim=14, action_dim=4, lengths=(30, 25, 40), labels=(0.0, 1.0), with_mode=True
):
    """A small LeRobotDataset in any layout (default: the paper's real robot, 14-D state, 4-D action).

    Each episode switches from the first label value to the second halfway through.
    """
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.state": {"dtype": "float32", "shape": (state_dim,), "names": None},
        "action": {"dtype": "float32", "shape": (action_dim,), "names": None},
    }
    if with_mode:
        features["observation.mode"] = {"dtype": "float32", "shape": (1,), "names": ["mode"]}
    dataset = LeRobotDataset.create("local/synthetic", fps=10, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for length in lengths:
        for t in range(length):
            frame = {
                "observation.state": rng.normal(size=state_dim).astype(np.float32),
                "action": rng.normal(size=action_dim).astype(np.float32),
                "task": "synthetic",
            }
            if with_mode:
                frame["observation.mode"] = np.array([labels[int(t >= length // 2)]], dtype=np.float32)
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    return root
