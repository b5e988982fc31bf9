"""LeRobot env config for the invisible-push task: ``--env.type=invisible_push``.

LeRobot builds the env with ``gym.make("gym_invisible_push/InvisiblePush-v0", **gym_kwargs)``
and maps the env's ``agent_pos`` observation to ``observation.state``.

This module imports ``gym_invisible_push``, which registers the gym id: lerobot-eval's
``AsyncVectorEnv`` workers (forkserver) unpickle this config, so importing its module is what
registers the env in every worker process.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from gym_invisible_push import ACTION_DIM, MAX_EPISODE_STEPS, OBS_DIM, InvisiblePushEnv
from gym_invisible_push.layout import resolve_layout

logger = logging.getLogger(__name__)


@EnvConfig.register_subclass("invisible_push")
@dataclass
class InvisiblePushEnvConfig(EnvConfig):
    """The BEAC paper's simulated task: push a cylinder the policy cannot see to a fixed goal.

    Attributes:
        episode_length: step limit (truncation) of an evaluation episode.
        render_mode: "rgb_array" so that lerobot-eval can record videos.
        render_width, render_height: size of those videos (lerobot-eval renders 10 episodes).
        max_step: bound on each action component (metres per step).
        ft_noise_std: Gaussian noise on each wrist force (N) / torque (N m) reading.
        layout: overrides of the task geometry's fields (`gym_invisible_push.TaskLayout`), as
            JSON, e.g. ``--env.layout='{"object_range": 0.15, "home_xy": [0.975, 0.6166666666666667]}'``;
            None: the default task. Passed to the env only when set. A policy evaluated on
            another layout needs the exploration pattern made for it (``--policy.exploration``
            at training time; see `gym_invisible_push.layout.WIDE_REGION`).
    """

    task: str | None = "InvisiblePush-v0"
    fps: int = InvisiblePushEnv.metadata["render_fps"]
    episode_length: int = MAX_EPISODE_STEPS
    render_mode: str = "rgb_array"
    render_width: int = 256
    render_height: int = 256
    max_step: float = 0.03
    ft_noise_std: float = 0.0
    layout: dict | None = None
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(OBS_DIM,)),
        }
    )
    features_map: dict[str, str] = field(default_factory=lambda: {ACTION: ACTION, "agent_pos": OBS_STATE})

    def __post_init__(self):
        if self.layout is not None:
            try:
                resolve_layout(self.layout)  # an unknown field or a bad value fails here, naming the fields
            except ValueError as err:
                # draccus replaces the error by "Couldn't instantiate class InvisiblePushEnvConfig";
                # logged first, the reason reaches the terminal.
                logger.error("Invalid --env.layout: %s", err)
                raise

    @property
    def gym_kwargs(self) -> dict:
        kwargs = {
            "render_mode": self.render_mode,
            "width": self.render_width,
            "height": self.render_height,
            "max_episode_steps": self.episode_length,
            "max_step": self.max_step,
            "ft_noise_std": self.ft_noise_std,
        }
        if self.layout is not None:
            kwargs["layout"] = self.layout
        return kwargs
