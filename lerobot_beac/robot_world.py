"""A LeRobot `Robot` as beac-teleop's world (``beac-teleop --robot.type=...``).

The dataset's features are the robot's, made by LeRobot's own `hw_to_dataset_features` as
lerobot-record makes them: ``observation.state`` is the vector of the robot's scalar observations
(``observation_features`` of type float, in their order), ``action`` that of its
``action_features``; each step's observation becomes the state with LeRobot's
`build_dataset_frame`, and an action vector goes to `Robot.send_action` as the dict of those
names. The recorded action is the one commanded (as lerobot-record records it), not what a
robot's safety limits (``max_relative_target``) may have clipped it to. Cameras are not
recorded: BEAC reads ``observation.state`` only.

The person's action: the teleoperator's action values of the robot's action names (a leader arm
gives its follower's joint targets, ``shoulder_pan.pos`` ...); ``delta_x/y/z`` in [-1, 1] are
scaled by the session's ``step``, for robots that take end-effector steps under those names. A
teleoperator that does not give every action name of the robot is refused when the world is
made, before anything moves or is written.

The wrist force, for the force limit and the display, is the observation keys the user names
(``force_keys``; they are part of the state). A robot without them has no force limit.

A robot has no seeds and no step limit: the seed only numbers the attempts, the person resets the
scene between episodes (driving the robot, unrecorded; `World.person_resets`) and ends each one
with the end key, which saves it as a success (`World.success_when_ended`).
"""

from __future__ import annotations

import logging
import sys
import time

import numpy as np
from lerobot.utils.constants import ACTION, OBS_STATE, OBS_STR
from lerobot.utils.feature_utils import build_dataset_frame, hw_to_dataset_features

from gym_invisible_push import TASK_DESCRIPTION
from lerobot_beac.dataset import MODE_FEATURE, MODE_KEY, DatasetSpec
from lerobot_beac.teleop import DELTA_KEYS, EXPLORATION, LiveStatus, TeleopError

logger = logging.getLogger(__name__)

ROBOT_ENV_PREFIX = "lerobot_robot/"  # the env id of a robot's recordings: no sim replays them
DEFAULT_FPS = 30  # lerobot-record's default control rate


def teleop_action_names(features: dict) -> list[str]:
    """The names of a teleoperator's action values: the keys of its ``action_features``, or, for
    those that describe their action as one vector (keyboard_ee, gamepad), its ``names``."""
    names = features.get("names")
    if {"dtype", "shape"} <= set(features) and isinstance(names, dict | list):
        return list(names)
    return list(features)


class RobotWorld:
    """A LeRobot `Robot` as a `World` (see the module docstring); it connects in `connect`.

    Args:
        robot: the robot, made from its config (``make_robot_from_config``); not yet connected.
        teleop_action_features: the teleoperator's ``action_features``, checked against the robot's.
        force_keys: the robot's observation keys of the wrist force (float observations).
        fps: the control rate (the dataset's fps).
        task: the task description of every frame.

    Raises:
        TeleopError: the robot has no scalar observations, a force key is not one of them, or the
            teleoperator does not give the robot's actions.
    """

    person_resets = True
    success_when_ended = True

    def __init__(
        self,
        robot,
        teleop_action_features: dict,
        force_keys: tuple[str, ...] | list[str] = (),
        fps: int = DEFAULT_FPS,
        task: str = TASK_DESCRIPTION,
    ):
        self.robot = robot
        if not fps >= 1:
            raise TeleopError(f"The control rate must be at least 1 Hz, got {fps}.")
        observed = hw_to_dataset_features(robot.observation_features, OBS_STR, use_video=False)
        if OBS_STATE not in observed:
            raise TeleopError(
                f"The {robot.name} robot has no scalar observations (its observation_features are "
                f"{sorted(robot.observation_features)}): BEAC's observation.state is made of them."
            )
        state, action = observed[OBS_STATE], hw_to_dataset_features(robot.action_features, ACTION)[ACTION]
        unrecorded = sorted(set(observed) - {OBS_STATE})
        if unrecorded:
            logger.info("Not recorded (BEAC reads observation.state only): %s.", ", ".join(unrecorded))
        self.spec = DatasetSpec(
            features={OBS_STATE: state, ACTION: action, MODE_KEY: dict(MODE_FEATURE)},
            fps=int(fps),
            robot_type=robot.name,
            env_id=ROBOT_ENV_PREFIX + robot.name,
            task=task,
        )
        self.state_names, self.action_names = list(state["names"]), list(action["names"])
        self.action_dim, self.fps, self.env_kwargs = len(self.action_names), int(fps), {}
        unknown = [key for key in force_keys if key not in self.state_names]
        if unknown:
            raise TeleopError(
                f"The force keys {unknown} are not scalar observations of the {robot.name} robot; it has "
                f"{self.state_names}. Name the keys of its wrist force (--robot-force-keys=KEY,KEY,KEY), or "
                "leave them out (no force limit)."
            )
        self.force_names = list(force_keys)
        self._force_index = [self.state_names.index(key) for key in force_keys]
        given = teleop_action_names(teleop_action_features)
        missing = [name for name in self.action_names if name not in given]
        if missing:
            raise TeleopError(
                f"The teleoperator gives {given} but the {robot.name} robot takes {self.action_names}: "
                f"{missing} would have no value. Use a teleoperator whose actions are the robot's (its "
                "leader arm, e.g. --teleop.type=so101_leader for so101_follower), or a robot that takes "
                "delta_x / delta_y / delta_z end-effector steps for keyboard_ee or the gamepad."
            )

    def connect(self) -> None:
        if self.robot.is_connected:
            return
        try:
            self.robot.connect()
        except (ImportError, OSError, RuntimeError, ConnectionError) as err:  # no SDK, port, or reply
            raise TeleopError(f"The {self.robot.name} robot cannot connect: {err}") from None

    def reset(self, seed: int) -> np.ndarray:
        """The robot's state where the person left it (nothing is seeded)."""
        return self._observe()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        self.robot.send_action(dict(zip(self.action_names, map(float, action), strict=True)))
        return self._observe(), False, False

    def _observe(self) -> np.ndarray:
        observation = self.robot.get_observation()
        return build_dataset_frame({OBS_STATE: self.spec.features[OBS_STATE]}, observation, OBS_STR)[
            OBS_STATE
        ]

    def force(self, state: np.ndarray) -> np.ndarray:
        return np.asarray(state, dtype=np.float64)[self._force_index]

    def person_action(self, action: dict, step: float) -> np.ndarray:
        """The teleoperator's values of the robot's action names; delta_x/y/z scaled by ``step``."""
        return np.array(
            [
                np.clip(float(action[name]), -1.0, 1.0) * step if name in DELTA_KEYS else float(action[name])
                for name in self.action_names
            ],
            dtype=np.float32,
        )

    def close(self) -> None:
        if self.robot.is_connected:
            self.robot.disconnect()


class ConsoleDisplay:
    """The live status on one terminal line (a robot is watched directly): the mode, the step and
    the wrist force against the limit, at most ``hz`` times a second; outcomes on their own line."""

    def __init__(self, force_limit: float | None = None, hz: float = 5.0, stream=None):
        self.force_limit, self.period, self.stream = force_limit, 1.0 / hz, stream or sys.stderr
        self._last = 0.0

    def update(self, status: LiveStatus) -> None:
        now = time.monotonic()
        if not status.message and now - self._last < self.period:
            return
        self._last = now
        mode = "exploration" if status.mode == EXPLORATION else "you drive"
        if status.message == "reset":
            mode = "reset (unrecorded)"
        force = np.asarray(status.force, dtype=np.float64)
        reading = f"force {np.linalg.norm(force):6.1f} N" if force.size else "no force reading"
        if force.size and self.force_limit:
            reading += f" / {self.force_limit:g} N"
        line = f"episode {status.episode + 1} step {status.step:4d} | {mode:18s} | {reading}"
        ending = "\n" if status.message and status.message != "reset" else ""
        self.stream.write(f"\r{line}{': ' + status.message if ending else ''}\033[K{ending}")
        self.stream.flush()

    def is_open(self) -> bool:
        return True

    def close(self) -> None:
        self.stream.write("\n")
        self.stream.flush()
