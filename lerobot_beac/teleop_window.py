"""beac-teleop's live window: MuJoCo's passive viewer on the invisible-push scene.

The object is hidden (moved to a geom group the viewer does not draw; groups do not touch the
physics), unless ``show_object`` for practice. Overlaid: the mode and what the keys do, the wrist
force as numbers and as a bar against the force limit, and an arrow at the tool along the force.
The camera looks at the table from beyond it, towards the robot (as the README's figure), and
`SimWorld.person_action` maps the teleoperator's axes to that view: up moves the tool away
from the viewer (-X), right to the right (+Y).

The window lives in a process of its own, with its own copy of the scene (the same env, built
from the recording's env settings), and is sent the simulation's positions after every step. On
a machine without a GPU the viewer renders in software and a frame can take longer than the
40 ms of a control step; in the recorder's process that would hold the loop back (rendering
holds Python's GIL), in its own it only lowers the window's frame rate: the newest state wins.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import sys
import time
from dataclasses import asdict

import numpy as np

from lerobot_beac.teleop import EXPLORATION, KeyMap, LiveStatus, TeleopError

_HIDDEN_GROUP = 5  # a geom group the window does not draw
_ARROW_M_PER_N = 0.01  # arrow length per newton
_ARROW_MAX = 0.3
_BAR_CELLS = 30
_BAR_FULL_SCALE = 60.0  # N, where no force limit is set
_OPEN_TIMEOUT_S = 60.0


class TeleopWindow:
    """The live window of a `SimWorld` (a `Display`), drawn by a child process."""

    def __init__(
        self,
        world,
        show_object: bool = False,
        force_limit: float | None = None,
        keys: KeyMap | None = None,
    ):
        self.world = world
        if sys.platform.startswith("linux") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        ):
            raise TeleopError(
                "No display (DISPLAY is not set): beac-teleop opens a window and reads the keyboard. Run it "
                "in a desktop session, over ssh -X, or under Xvfb (xvfb-run beac-teleop ...)."
            )
        context = mp.get_context("spawn")  # a fresh interpreter: no copy of this one's GL or threads
        self._states = context.Queue(maxsize=1)
        self._errors = context.Queue()
        self._ready = context.Event()
        self._process = context.Process(
            target=_window_main,
            args=(
                world.env_kwargs,
                show_object,
                force_limit,
                asdict(keys or KeyMap()),
                self._states,
                self._ready,
                self._errors,
            ),
            daemon=True,
            name="beac-teleop-window",
        )
        self._process.start()
        deadline = time.monotonic() + _OPEN_TIMEOUT_S
        while not self._ready.wait(0.2) and self._process.is_alive() and time.monotonic() < deadline:
            pass
        if not self._ready.is_set() or not self._process.is_alive():
            try:
                problem = self._errors.get(timeout=1.0)
            except queue.Empty:
                problem = "its process ended" if not self._process.is_alive() else "it did not open in time"
            self.close()
            raise TeleopError(
                f"Cannot open the MuJoCo window ({problem}). beac-teleop needs a display with OpenGL: run it "
                "in a desktop session (or under Xvfb with Mesa's GL libraries installed)."
            )

    def is_open(self) -> bool:
        return self._process.is_alive()

    def update(self, status: LiveStatus) -> None:
        data = self.world.unwrapped.data
        message = (data.qpos.copy(), data.mocap_pos.copy(), self.world.unwrapped.grip_position(), status)
        with contextlib.suppress(queue.Empty):  # the newest state replaces one not drawn yet
            self._states.get_nowait()
        with contextlib.suppress(queue.Full):
            self._states.put_nowait(message)

    def close(self) -> None:
        if self._process.is_alive():
            with contextlib.suppress(queue.Full):
                self._states.put(None, timeout=1.0)
            self._process.join(timeout=5.0)
            if self._process.is_alive():
                self._process.terminate()
                self._process.join(timeout=5.0)


def _window_main(env_kwargs, show_object, force_limit, keys, states, ready, errors) -> None:
    """The window's process: draw the newest state it is sent until it is sent None or closed."""
    with contextlib.suppress(OSError):
        os.nice(5)  # the recorder's 25 Hz loop comes first; software rendering takes what is left
    import gymnasium as gym
    import mujoco
    import mujoco.viewer

    from gym_invisible_push import ENV_ID

    env = gym.make(ENV_ID, **env_kwargs).unwrapped
    model, data = env.model, env.data
    if not show_object:
        model.geom_group[model.geom_bodyid == env._object_body] = _HIDDEN_GROUP
    try:
        viewer = mujoco.viewer.launch_passive(model, data, show_left_ui=False, show_right_ui=False)
    except Exception as err:  # GLFW: no display, no OpenGL
        errors.put(f"{type(err).__name__}: {err}")
        return
    with viewer.lock():
        viewer.opt.geomgroup[_HIDDEN_GROUP] = 0
        cam = viewer.cam
        cam.lookat[:] = [1.25, 0.8, 0.42]  # the table's middle
        cam.distance, cam.azimuth, cam.elevation = 1.0, 180.0, -60.0
    viewer.sync()
    ready.set()
    overlay = _Overlay(KeyMap(**keys), force_limit)
    while viewer.is_running():
        try:
            message = states.get(timeout=0.1)
        except queue.Empty:
            continue
        if message is None:
            break
        qpos, mocap_pos, grip, status = message
        viewer.set_texts(overlay.texts(status))  # takes the viewer's lock itself
        with viewer.lock():
            data.qpos[:] = qpos
            data.mocap_pos[:] = mocap_pos
            mujoco.mj_forward(model, data)
            overlay.force_arrow(viewer.user_scn, grip, np.asarray(status.force, dtype=np.float64))
        viewer.sync()
    viewer.close()


class _Overlay:
    """The texts and the force arrow drawn over the scene."""

    def __init__(self, keys: KeyMap, force_limit: float | None):
        self.keys, self.force_limit = keys, force_limit

    def texts(self, status: LiveStatus) -> list:
        import mujoco

        force = np.asarray(status.force, dtype=np.float64)
        magnitude = float(np.linalg.norm(force))
        scale = self.force_limit or _BAR_FULL_SCALE
        cells = min(_BAR_CELLS, int(round(_BAR_CELLS * magnitude / scale)))
        bar = "|" * cells + "." * (_BAR_CELLS - cells)
        k = self.keys
        if not status.with_switch:
            mode = "MODE 1  person (demo w/o switch)"
        elif status.mode == EXPLORATION:
            mode = f"MODE 0  exploration policy  ({k.mode}: take over)"
        else:
            mode = "MODE 1  person"
        limit = f" / limit {self.force_limit:g} N" if self.force_limit else ""
        torque = " ".join(f"{t:+5.2f}" for t in np.asarray(status.state)[9:12])
        return [
            (
                mujoco.mjtFontScale.mjFONTSCALE_200,
                mujoco.mjtGridPos.mjGRID_TOPLEFT,
                mode,
                f"episode {status.episode + 1}  step {status.step}  seed {status.seed}"
                + (f"  {status.message}" if status.message else ""),
            ),
            (
                mujoco.mjtFontScale.mjFONTSCALE_150,
                mujoco.mjtGridPos.mjGRID_BOTTOMLEFT,
                f"force {magnitude:5.1f} N{limit}\nFx Fy Fz\ntorque",
                f"[{bar}]\n{force[0]:+6.1f} {force[1]:+6.1f} {force[2]:+6.1f} N\n{torque} N m",
            ),
            (
                mujoco.mjtFontScale.mjFONTSCALE_150,
                mujoco.mjtGridPos.mjGRID_BOTTOMRIGHT,
                f"arrows\nshift / right shift\n{k.mode}\n{k.end}\n{k.discard}\n{k.quit} / esc",
                "move X, Y\ndown / up\ntake over\nend episode\ndiscard, redo\nquit",
            ),
        ]

    def force_arrow(self, scn, start: np.ndarray, force: np.ndarray) -> None:
        import mujoco

        scn.ngeom = 0
        magnitude = float(np.linalg.norm(force))
        if magnitude < 0.5:
            return
        end = start + force / magnitude * min(_ARROW_MAX, _ARROW_M_PER_N * magnitude)
        level = min(1.0, magnitude / (self.force_limit or _BAR_FULL_SCALE))
        rgba = np.array([level, 1.0 - level, 0.1, 0.9], dtype=np.float32)
        geom = scn.geoms[0]
        mujoco.mjv_initGeom(
            geom, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba
        )
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, 0.012, start, end)
        scn.ngeom = 1
