"""`InvisiblePush-v0`: push an object the policy cannot see to a fixed goal.

A short subclass of gymnasium-robotics' `MujocoFetchEnv` (which owns the simulation, the
mocap-driven end effector and rendering) that changes the task as in the BEAC paper:

* the object is a cylinder whose initial X and Y are nominal + U(-range, range);
* the goal is fixed; the episode terminates with ``info["is_success"]`` once the object is
  within ``success_threshold`` of it (XY distance);
* the observation is only proprioception and touch: ``agent_pos`` = end-effector position
  (3), velocity (3, m/s) and the wrist force (3, N) / torque (3, N m), all in the world frame.
  Nothing about the object or the goal is observed;
* the action is the end-effector displacement (dX, dY, dZ) in metres per step, bounded by
  ``max_step``; the gripper is locked closed and its orientation fixed.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils.ezpickle import EzPickle
from gymnasium_robotics.envs.fetch import MujocoFetchEnv

from gym_invisible_push.layout import TaskLayout, resolve_layout
from gym_invisible_push.model import FETCH_PUSH_XML, FORCE_SENSOR, FT_SITE, TORQUE_SENSOR, build_spec

OBS_DIM = 12
ACTION_DIM = 3
STATE_NAMES = [
    "ee_x", "ee_y", "ee_z",
    "ee_vx", "ee_vy", "ee_vz",
    "force_x", "force_y", "force_z",
    "torque_x", "torque_y", "torque_z",
]  # fmt: skip
ACTION_NAMES = ["dx", "dy", "dz"]

GRIP_SITE = "robot0:grip"
FINGER_JOINTS = ("robot0:l_gripper_finger_joint", "robot0:r_gripper_finger_joint")
# Fixed gripper orientation, as in Fetch (MuJoCo normalises mocap quaternions): set at start-up,
# and added to the current quaternion by every action, which keeps it.
_GRIPPER_QUAT = np.array([1.0, 0.0, 1.0, 0.0])

CAMERA_CONFIG = {  # from beyond the table, looking back at the robot: the sweeps run towards the camera
    "distance": 1.0,
    "azimuth": 180.0,
    "elevation": -55.0,
    "lookat": np.array([1.22, 0.85, 0.42]),
}

# How far the mocap target may lead the gripper (m): bounds the pushing force.
_MAX_TRACKING_LAG = 0.01

# The object is parked off the workspace while the arm moves to its home pose at start-up.
_PARKED_OBJECT_QPOS = [1.50, 1.05, 0.45, 1.0, 0.0, 0.0, 0.0]


TASK_DESCRIPTION = "Push the invisible object to the goal."


class InvisiblePushEnv(MujocoFetchEnv, EzPickle):
    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 25}
    # Read by lerobot-eval (`env.call("task_description")`) for language-conditioned policies.
    task = "InvisiblePush-v0"
    task_description = TASK_DESCRIPTION

    def __init__(
        self,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        max_step: float = 0.03,
        ft_noise_std: float = 0.0,
        layout: TaskLayout | dict | None = None,
    ):
        """
        Args:
            render_mode: None, "rgb_array", "depth_array" or "human".
            width, height: render size in pixels.
            max_step: bound on each action component (metres per 0.04 s step).
            ft_noise_std: standard deviation of Gaussian noise added to each force (N) and
                torque (N m) reading; 0 gives the noiseless sensor.
            layout: the task geometry (object, goal, tool, home pose): a `TaskLayout`, or a dict
                of overrides of the default layout's fields in plain JSON values (so that it can
                travel through ``gym.make``, LeRobot's ``--env.layout`` and a recording's
                settings), e.g. ``{"object_range": 0.15, "home_xy": [0.975, 0.6166666666666667]}``
                (`gym_invisible_push.WIDE_REGION`). None is the default layout.
        """
        if max_step <= 0:
            raise ValueError(f"max_step must be positive, got {max_step}")
        if ft_noise_std < 0:
            raise ValueError(f"ft_noise_std must be >= 0, got {ft_noise_std}")
        self.layout = resolve_layout(layout)  # ValueError naming the fields for an unknown one
        self.max_step = float(max_step)
        self.ft_noise_std = float(ft_noise_std)
        super().__init__(
            model_path=FETCH_PUSH_XML,  # checked for existence by the base; the model comes from build_spec
            has_object=True,
            block_gripper=True,
            n_substeps=20,
            gripper_extra_height=0.0,
            target_in_the_air=False,
            target_offset=0.0,
            obj_range=self.layout.object_range,
            target_range=0.0,
            distance_threshold=self.layout.success_threshold,
            reward_type="sparse",
            initial_qpos={
                "robot0:slide0": 0.405,
                "robot0:slide1": 0.48,
                "robot0:slide2": 0.0,
                "object0:joint": _PARKED_OBJECT_QPOS,
            },
            render_mode=render_mode,
            width=width,
            height=height,
            default_camera_config=CAMERA_CONFIG,
        )
        EzPickle.__init__(self, render_mode, width, height, max_step, ft_noise_std, layout)
        self.goal = self.layout.goal_pos.copy()
        self.action_space = spaces.Box(-self.max_step, self.max_step, shape=(ACTION_DIM,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {"agent_pos": spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float32)}
        )

    # ------------------------------------------------------------------ simulation set-up
    def _initialize_simulation(self):
        self.model = build_spec(self.layout).compile()
        self.data = mujoco.MjData(self.model)
        self._model_names = self._utils.MujocoModelNames(self.model)
        self.model.vis.global_.offwidth = self.width
        self.model.vis.global_.offheight = self.height

        self._grip_site = self.model.site(GRIP_SITE).id
        self._ft_site = self.model.site(FT_SITE).id
        self._force_adr = self.model.sensor_adr[self.model.sensor(FORCE_SENSOR).id]
        self._torque_adr = self.model.sensor_adr[self.model.sensor(TORQUE_SENSOR).id]
        self._object_body = self.model.body("object0").id
        self._gripper_body = self.model.body("robot0:gripper_link").id
        self._finger_qpos = np.array([self.model.jnt_qposadr[self.model.joint(j).id] for j in FINGER_JOINTS])
        self._ft_bias = np.zeros(6)
        # The mocap ramp's weights and each substep's raw wrist sensor data and sensor
        # orientation, allocated once (see `_mujoco_step`).
        ramp = np.arange(1, self.n_substeps + 1)[:, None] / self.n_substeps
        self._ramp_from, self._ramp_to = 1 - ramp, ramp
        self._substep_sensordata = np.zeros((self.n_substeps, self.model.nsensordata))
        self._substep_rot = np.zeros((self.n_substeps, 9))

        self._env_setup(initial_qpos=self.initial_qpos)
        self.initial_time = self.data.time
        self.initial_qpos = np.copy(self.data.qpos)
        self.initial_qvel = np.copy(self.data.qvel)
        self.initial_mocap_pos = np.copy(self.data.mocap_pos)
        self.initial_mocap_quat = np.copy(self.data.mocap_quat)

    def _env_setup(self, initial_qpos):
        for name, value in initial_qpos.items():
            self._utils.set_joint_qpos(self.model, self.data, name, value)
        self._utils.reset_mocap_welds(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)

        # Move the gripper to the home pose over the table (up, across, down), then settle,
        # correcting the mocap target until the grip site sits on the home pose.
        self._utils.set_mocap_quat(self.model, self.data, "robot0:mocap", _GRIPPER_QUAT)
        start = self.data.site_xpos[self._grip_site].copy()
        home = self.layout.home_pos
        high = max(start[2], home[2]) + 0.1
        waypoints = [start, np.array([*start[:2], high]), np.array([*home[:2], high]), home]
        for a, b in zip(waypoints[:-1], waypoints[1:], strict=True):
            for s in np.linspace(0.0, 1.0, 25)[1:]:
                self._utils.set_mocap_pos(self.model, self.data, "robot0:mocap", (1 - s) * a + s * b)
                mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
        for _ in range(40):
            error = home - self.data.site_xpos[self._grip_site]
            self.data.mocap_pos[0] += 0.5 * error
            mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
        self.initial_gripper_xpos = self.data.site_xpos[self._grip_site].copy()
        self.height_offset = self.layout.object_z
        # Tare the force/torque sensor at rest, as one does with a real wrist sensor.
        self._ft_bias = self._ft_world()
        self._ft_mean = self._ft_bias.copy()

    def _reset_sim(self):
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = self.initial_time
        self.data.qpos[:] = self.initial_qpos
        self.data.qvel[:] = self.initial_qvel
        self.data.mocap_pos[:] = self.initial_mocap_pos
        self.data.mocap_quat[:] = self.initial_mocap_quat
        mujoco.mj_forward(self.model, self.data)
        self._ft_mean = self._ft_world()
        return True

    def _render_callback(self):
        """Nothing to update: the goal is fixed and placed in the model by `build_spec`."""

    def _place_object(self, xy: np.ndarray) -> None:
        qpos = np.array([xy[0], xy[1], self.layout.object_z, 1.0, 0.0, 0.0, 0.0])
        self._utils.set_joint_qpos(self.model, self.data, "object0:joint", qpos)
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset; ``options={"object_xy": (x, y)}`` places the object instead of sampling it."""
        gym.Env.reset(self, seed=seed)  # seeds self.np_random (GoalEnv's key check does not apply)
        self._reset_sim()
        options = options or {}
        if "object_xy" in options:
            xy = np.asarray(options["object_xy"], dtype=np.float64)
            if xy.shape != (2,):
                raise ValueError(f"options['object_xy'] must be (x, y), got shape {xy.shape}")
        else:
            r = self.layout.object_range
            xy = np.asarray(self.layout.object_nominal_xy) + self.np_random.uniform(-r, r, size=2)
        self._place_object(xy)
        if self.render_mode == "human":
            self.render()
        return self._observe(), self._info()

    def step(self, action):
        """One control step. A malformed action is refused before it touches the simulation.

        A NaN would reach MuJoCo as a NaN mocap target: MuJoCo warns, resets its state (the
        target jumps to the origin) and the episode goes on with finite but meaningless
        observations; an infinite component would be clipped silently to ``max_step``. Both
        are errors of the caller, so they raise, and the env stays as it was.
        """
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"Expected an action of shape {self.action_space.shape}, got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"The action is not finite: {action.tolist()}")
        action = np.clip(action, -self.max_step, self.max_step)
        self._set_action(action)
        self._mujoco_step(action)
        self._step_callback()
        if self.render_mode == "human":
            self.render()
        info = self._info()
        terminated = bool(info["is_success"])
        return self._observe(), float(terminated), terminated, False, info

    def _set_action(self, action: np.ndarray) -> None:
        """Move the end-effector target by ``action``; `_mujoco_step` ramps the mocap to it.

        The target integrates the commanded displacements, so free-space motion follows them
        exactly. Its lead over the gripper (before this step's displacement) is capped at
        ``_MAX_TRACKING_LAG``, so that pushing against the object cannot wind up the force.
        """
        self._mocap_start = self.data.mocap_pos[0].copy()
        gripper = self.data.xpos[self._gripper_body]
        lag = self._mocap_start - gripper
        norm = np.linalg.norm(lag)
        if norm > _MAX_TRACKING_LAG:
            lag *= _MAX_TRACKING_LAG / norm
        self._mocap_target = gripper + lag + action

    def _mujoco_step(self, action):
        """Advance one control step (n_substeps physics steps), ramping the mocap linearly.

        The wrist force/torque observation is the average over the substeps of the world-frame
        reading, as a sensor's anti-aliasing filter would give at the 25 Hz control rate: short
        impacts register.

        The loop does only what must happen between physics steps: set the mocap, record the
        raw sensor data and the sensor's orientation (into arrays allocated once). Rotating and
        averaging follow, for all substeps at once: done substep by substep in Python, with
        MjData's arrays fetched anew each time, they cost about a fifth of the step
        (`benchmarks/env_speed.py --profile`). The arithmetic is unchanged (the same
        matrix-vector products, summed in substep order), and so are the observations, to the
        bit (`tests/test_env_identity.py`).
        """
        model, data = self.model, self.data
        mocap, sensordata = data.mocap_pos[0], data.sensordata  # views into MjData
        site_rot = data.site_xmat[self._ft_site]
        # The mocap at the end of substep k = 1..n: (1 - k/n) * start + k/n * target.
        ramp = self._ramp_from * self._mocap_start + self._ramp_to * self._mocap_target
        for k in range(self.n_substeps):
            mocap[:] = ramp[k]
            mujoco.mj_step(model, data)
            self._substep_sensordata[k] = sensordata
            self._substep_rot[k] = site_rot
        ft_sum = np.zeros(6)
        for ft in self._ft_to_world(self._substep_rot, self._substep_sensordata):
            ft_sum += ft
        self._ft_mean = ft_sum / self.n_substeps

    def _step_callback(self):
        """Keep the gripper locked closed, as Fetch's ``block_gripper`` does.

        Fetch's version looks both finger joints up by name at every step; here their
        addresses are looked up once. The `mj_forward` stays: the observation reads the new
        state's positions and velocities, and the next step's solver warm-starts from it.
        """
        self.data.qpos[self._finger_qpos] = 0.0
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ observation
    def _ft_to_world(self, site_rot: np.ndarray, sensordata: np.ndarray) -> np.ndarray:
        """Force and torque on the tool, rotated from the sensor site's frame to the world's.

        Takes n readings, ``site_rot`` (n, 9) (row-major `site_xmat` rows) and ``sensordata``
        (n, nsensordata), and returns (n, 6): force, then torque. NumPy's stacked matmul makes
        for each reading the same matrix-vector product as ``rot @ force`` alone would.
        """
        rot = site_rot.reshape(-1, 3, 3)
        force = rot @ sensordata[:, self._force_adr : self._force_adr + 3, None]
        torque = rot @ sensordata[:, self._torque_adr : self._torque_adr + 3, None]
        return np.concatenate([force, torque], axis=1)[..., 0]

    def _ft_world(self) -> np.ndarray:
        """The current force/torque reading in the world frame (6,)."""
        site_rot, sensordata = self.data.site_xmat[self._ft_site], self.data.sensordata
        return self._ft_to_world(site_rot[None], sensordata[None])[0]

    def _observe(self) -> dict[str, np.ndarray]:
        pos = self.data.site_xpos[self._grip_site]
        vel = self._utils.get_site_xvelp(self.model, self.data, GRIP_SITE)
        ft = self._ft_mean - self._ft_bias
        if self.ft_noise_std > 0:
            ft = ft + self.np_random.normal(0.0, self.ft_noise_std, size=6)
        return {"agent_pos": np.concatenate([pos, vel, ft]).astype(np.float32)}

    def _info(self) -> dict[str, Any]:
        obj = self.object_position()
        distance = float(np.linalg.norm(obj[:2] - self.goal[:2]))
        return {
            "is_success": distance < self.layout.success_threshold,
            "object_goal_distance": distance,
            "object_pos": obj,
        }

    # ------------------------------------------------------------------ oracle access
    # For the scripted demonstrator and for analysis only: policies see `agent_pos`.
    def object_position(self) -> np.ndarray:
        return self.data.xpos[self._object_body].copy()

    def grip_position(self) -> np.ndarray:
        return self.data.site_xpos[self._grip_site].copy()
