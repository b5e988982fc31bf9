"""The project as LeRobot sees it: plugin discovery and `--env.type=invisible_push`."""

import importlib.metadata
import subprocess
import sys

import numpy as np
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env, make_env_config
from lerobot.envs.utils import env_to_policy_features, preprocess_observation
from lerobot.utils.constants import ACTION, OBS_STATE

import gym_invisible_push
from lerobot_beac import env_config


def test_distribution_name_is_the_plugin_module():
    """LeRobot imports the module named exactly like each `lerobot_policy_*` distribution."""
    names = {d.metadata["Name"] for d in importlib.metadata.distributions()}
    assert "lerobot_policy_beac" in names


def test_lerobot_plugin_discovery_registers_the_env_type():
    # A fresh interpreter, so that nothing imported by the tests does the registering.
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "from lerobot.envs.configs import EnvConfig\n"
        "assert 'invisible_push' not in EnvConfig.get_known_choices()\n"
        "register_third_party_plugins()\n"
        "assert 'invisible_push' in EnvConfig.get_known_choices()\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_env_config_constants_match_the_env():
    assert env_config.OBS_DIM == gym_invisible_push.OBS_DIM
    assert env_config.ACTION_DIM == gym_invisible_push.ACTION_DIM
    assert env_config.EPISODE_LENGTH == gym_invisible_push.MAX_EPISODE_STEPS
    assert gym_invisible_push.InvisiblePushEnv.metadata["render_fps"] == env_config.FPS


def test_make_env_through_lerobot():
    cfg = make_env_config("invisible_push")
    assert isinstance(cfg, EnvConfig) and cfg.gym_id == gym_invisible_push.ENV_ID
    assert env_to_policy_features(cfg) == {
        ACTION: cfg.features[ACTION],
        OBS_STATE: cfg.features["agent_pos"],
    }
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
