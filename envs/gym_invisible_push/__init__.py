"""Gymnasium package for BEAC's invisible-object pushing task.

Importing it registers ``gym_invisible_push/InvisiblePush-v0``::

    import gymnasium as gym
    import gym_invisible_push  # noqa: F401

    env = gym.make("gym_invisible_push/InvisiblePush-v0", render_mode="rgb_array")
"""

import farama_notifications
from gymnasium.envs.registration import register

# gymnasium-robotics prints a notice about its Adroit envs' rewards to stderr on import; it does
# not concern this task and would head every log. Only that project's notices are dropped.
farama_notifications.notifications.pop("gymnasium_robotics", None)

from gym_invisible_push.invisible_push import (  # noqa: E402  (after the notice is dropped)
    ACTION_DIM,
    ACTION_NAMES,
    OBS_DIM,
    STATE_NAMES,
    TASK_DESCRIPTION,
    InvisiblePushEnv,
)
from gym_invisible_push.layout import (  # noqa: E402
    DEFAULT_LAYOUT,
    WIDE_REGION,
    TaskLayout,
    resolve_layout,
)

ENV_ID = "gym_invisible_push/InvisiblePush-v0"
# The scripted demonstrator's slowest episode over 1000 seeds takes 120 steps; the limit
# leaves a learned policy room to recover, and keeps failing rollouts short in evaluation.
MAX_EPISODE_STEPS = 200

register(
    id=ENV_ID,
    entry_point="gym_invisible_push.invisible_push:InvisiblePushEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
)

__all__ = [
    "ACTION_DIM",
    "ACTION_NAMES",
    "DEFAULT_LAYOUT",
    "ENV_ID",
    "MAX_EPISODE_STEPS",
    "OBS_DIM",
    "STATE_NAMES",
    "TASK_DESCRIPTION",
    "InvisiblePushEnv",
    "TaskLayout",
    "WIDE_REGION",
    "resolve_layout",
]
