"""The project as LeRobot sees it: plugin discovery and `--env.type=invisible_push`."""

import importlib.metadata
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import draccus
import numpy as np
import pytest
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env, make_env_config
from lerobot.envs.utils import env_to_policy_features, preprocess_observation
from lerobot.utils.constants import ACTION, OBS_STATE

import gym_invisible_push
import lerobot_policy_beac  # noqa: F401  (the plugin entry module: registers the env and policy types)


def test_distribution_name_is_the_plugin_module():
    """LeRobot imports the module named exactly like each `lerobot_policy_*` distribution."""
    names = {d.metadata["Name"] for d in importlib.metadata.distributions()}
    assert "lerobot_policy_beac" in names


def test_lerobot_plugin_discovery_registers_the_env_and_policy_types():
    # A fresh interpreter, so that nothing imported by the tests does the registering.
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "from lerobot.envs.configs import EnvConfig\n"
        "from lerobot.configs.policies import PreTrainedConfig\n"
        "assert 'invisible_push' not in EnvConfig.get_known_choices()\n"
        "register_third_party_plugins()\n"
        "assert 'invisible_push' in EnvConfig.get_known_choices()\n"
        "assert 'beac' in PreTrainedConfig.get_known_choices()\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_make_env_through_lerobot():
    cfg = make_env_config("invisible_push")
    assert isinstance(cfg, EnvConfig) and cfg.gym_id == gym_invisible_push.ENV_ID
    assert env_to_policy_features(cfg) == {
        ACTION: cfg.features[ACTION],
        OBS_STATE: cfg.features["agent_pos"],
    }
    assert cfg.episode_length == gym_invisible_push.MAX_EPISODE_STEPS and cfg.fps == 25
    envs = make_env(cfg, n_envs=2)
    vec = envs["invisible_push"][0]
    try:
        obs, _ = vec.reset(seed=[0, 1])
        batch = preprocess_observation(obs)
        assert batch[OBS_STATE].shape == (2, 12)
        obs, reward, terminated, truncated, info = vec.step(np.zeros((2, 3), dtype=np.float32))
        assert vec.call("_max_episode_steps")[0] == cfg.episode_length
        assert vec.call("render")[0].shape[-1] == 3
    finally:
        vec.close()


def test_lerobot_train_shows_why_a_setting_is_refused(tmp_path):
    """draccus swallows the config's ValueError; the reason must still reach the terminal."""
    done = subprocess.run(
        [
            str(Path(sys.executable).parent / "lerobot-train"),
            "--policy.type=beac",
            "--policy.k=0",
            "--dataset.repo_id=local/never_loaded",
            f"--output_dir={tmp_path / 'train'}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode != 0
    assert "k must be >= 1, got 0" in done.stderr
    assert not (tmp_path / "train").exists()


def test_env_config_forwards_a_layout_only_when_set():
    layout = gym_invisible_push.WIDE_REGION["layout"]
    assert "layout" not in make_env_config("invisible_push").gym_kwargs  # the default task as before
    cfg = make_env_config("invisible_push", layout=layout, episode_length=400)
    assert cfg.gym_kwargs["layout"] == layout and cfg.gym_kwargs["max_episode_steps"] == 400
    vec = make_env(cfg, n_envs=1)["invisible_push"][0]
    try:
        obs, _ = vec.reset(seed=[0])
        home = gym_invisible_push.resolve_layout(layout).home_pos
        np.testing.assert_allclose(obs["agent_pos"][0, :3], home, atol=1e-3)
        assert vec.call("_max_episode_steps")[0] == 400
        assert vec.call("layout")[0] == gym_invisible_push.resolve_layout(layout)
    finally:
        vec.close()


def test_env_layout_on_the_command_line(caplog):
    """`lerobot-eval --env.type=invisible_push --env.layout='{...}'`: draccus reads the JSON."""
    layout = gym_invisible_push.WIDE_REGION["layout"]

    @dataclass
    class Args:
        env: EnvConfig

    args = ["--env.type=invisible_push", f"--env.layout={json.dumps(layout)}", "--env.episode_length=400"]
    cfg = draccus.parse(Args, args=args).env
    assert cfg.layout == layout and cfg.episode_length == 400
    assert draccus.parse(Args, args=["--env.type=invisible_push"]).env.layout is None
    with pytest.raises(draccus.utils.ParsingError):
        draccus.parse(Args, args=["--env.type=invisible_push", '--env.layout={"object_rnage": 0.15}'])
    # draccus hides the reason behind "Couldn't instantiate class"; the log shows it.
    assert "Invalid --env.layout: Unknown TaskLayout fields ['object_rnage']" in caplog.text
