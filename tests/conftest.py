import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering on the CPU

import gymnasium as gym  # noqa: E402
import pytest  # noqa: E402

import gym_invisible_push  # noqa: E402,F401  (registers the env)
from lerobot_beac.recording import RecordingConfig, record_demonstrations  # noqa: E402

REPO_ID = "local/invisible_push_test"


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
