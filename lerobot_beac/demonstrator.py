"""The scripted demonstrator for `InvisiblePush-v0`, with oracle access to the object.

As in the paper's simulation experiment, it plays the role of the human of Alg. 1:

* mode c_t = 0: it lets the shared exploration policy act (`lerobot_beac.exploration`);
* it switches to c_t = 1 once it *feels* the object (wrist force above a threshold, read from
  the same observation the policy gets) while the tool is at the object (oracle distance);
* mode c_t = 1: a closed-loop pushing controller that uses the oracle object position: it
  circles the object until the tool is behind it (opposite the goal), then pushes it along
  the object-goal line, steering back onto the line as the object slides.

The switch is one-way within an episode: after first contact the demonstrator knows where the
object is and keeps pushing (circling back behind it if it slides off the tool).

With a ``probe`` exploration policy (three modes, issue 9; beac-record ``--probe``) the first
touch hands over to the probe instead, c_t = 2: the short local probing pattern of
`lerobot_beac.exploration.ProbeExplorationConfig`, run once from the touch point (its own phase
from 0 to its cycle length), and only then to the push, c_t = 1. The sequence is
sweep (0) -> probe (2) -> push (1), each switch once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_beac.dataset import EXPLORATION, FIRST_EXTRA_MODE, TASK
from lerobot_beac.exploration import ExplorationPolicy

PROBE = FIRST_EXTRA_MODE  # the mode of the probe, with three modes
PROBE_MODE_NAMES = ("sweep", "task", "probe")  # the label values 0, 1, 2 of a recording with the probe


@dataclass(frozen=True)
class DemonstratorConfig:
    """Gains and thresholds of the scripted demonstrator (SI units, per 0.04 s step).

    Attributes:
        contact_force: wrist force magnitude (N) that counts as feeling the object.
        contact_margin: oracle gap (m) between tool and object surfaces that counts as being
            at the object; together with the force this rejects inertial force spikes.
        push_speed: displacement per step along the object-goal direction while pushing.
        lateral_gain: fraction of the offset from the object-goal line corrected per step.
        align_angle: bearing error (rad) around the object beyond which the tool first
            circles the object to get behind it, instead of pushing.
        orbit_clearance: gap (m) kept from the object's surface while circling it.
        orbit_speed: displacement per step while circling.
        radial_gain: fraction of the orbit-radius error corrected per step.
        height_gain: fraction of the height error to the sweep height corrected per step.
        max_speed: bound on the norm of each task-oriented action.
    """

    contact_force: float = 3.0
    contact_margin: float = 0.01
    push_speed: float = 0.015
    lateral_gain: float = 0.5
    align_angle: float = 0.35
    orbit_clearance: float = 0.015
    orbit_speed: float = 0.015
    radial_gain: float = 0.5
    height_gain: float = 0.5
    max_speed: float = 0.02


class ScriptedDemonstrator:
    """Mode-switching demonstrator: `act(obs)` returns (a_t, c_t) for the current step.

    Args:
        env: the `InvisiblePush-v0` env (read for the oracle object position).
        exploration: the sweep, mode 0 (default: the default sweep).
        config: gains and thresholds.
        probe: an exploration policy run once between the first touch and the push, mode 2
            (None: two modes, the paper's demonstrator).
    """

    def __init__(
        self,
        env,
        exploration: ExplorationPolicy | None = None,
        config: DemonstratorConfig | None = None,
        probe: ExplorationPolicy | None = None,
    ):
        self.env = env.unwrapped  # oracle access to the simulation
        self.layout = self.env.layout
        self.exploration = exploration or ExplorationPolicy()
        self.config = config or DemonstratorConfig()
        self.probe = probe
        self.reset()

    def reset(self) -> None:
        self.mode = EXPLORATION
        self.phase = 0  # sweep phase: steps the sweep has been in control
        self.probe_phase = 0  # probe phase: steps the probe has been in control

    def act(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, int]:
        if self.mode == EXPLORATION and self._feels_object(obs["agent_pos"]):
            self.mode = TASK if self.probe is None else PROBE
        if self.mode == PROBE and self.probe_phase >= self.probe.cycle_length:
            self.mode = TASK  # one probing cycle done: the object is localised
        if self.mode == EXPLORATION:
            action = self.exploration.action(self.phase)
        elif self.mode == PROBE:
            action = self.probe.action(self.probe_phase)
        else:
            action = self._push_action(obs["agent_pos"])
        self.phase = ExplorationPolicy.advance(self.phase, self.mode)
        self.probe_phase = ExplorationPolicy.advance(self.probe_phase, self.mode, own_mode=PROBE)
        return np.asarray(action, dtype=np.float32), self.mode

    # ------------------------------------------------------------------ mode switching
    def _feels_object(self, state: np.ndarray) -> bool:
        force = np.linalg.norm(state[6:9])
        gap = np.linalg.norm(self.env.object_position()[:2] - state[:2]) - self.layout.contact_distance
        return bool(force > self.config.contact_force and gap < self.config.contact_margin)

    # ------------------------------------------------------------------ task-oriented actions
    def _push_action(self, state: np.ndarray) -> np.ndarray:
        """Orbit the object until the tool is behind it (opposite the goal), then push."""
        cfg = self.config
        tool = state[:2].astype(np.float64)
        obj = self.env.object_position()[:2]
        u = np.asarray(self.layout.goal_xy) - obj
        u /= np.linalg.norm(u) + 1e-9  # push direction: object -> goal
        offset = tool - obj
        distance = np.linalg.norm(offset) + 1e-9
        radial = offset / distance
        # Signed angle from the tool's bearing (seen from the object) to the push bearing -u.
        misalignment = np.arctan2(
            radial[0] * -u[1] - radial[1] * -u[0], radial[0] * -u[0] + radial[1] * -u[1]
        )
        if abs(misalignment) > cfg.align_angle:
            # Circle the object just off its surface, the short way round.
            tangent = np.sign(misalignment) * np.array([-radial[1], radial[0]])
            orbit_radius = self.layout.contact_distance + cfg.orbit_clearance
            speed = min(cfg.orbit_speed, orbit_radius * abs(misalignment))
            xy = speed * tangent + cfg.radial_gain * (orbit_radius - distance) * radial
        else:
            # Push along u, steering the tool back onto the object-goal line.
            push_point = obj - self.layout.contact_distance * u
            error = push_point - tool
            xy = cfg.push_speed * u + cfg.lateral_gain * (error - (error @ u) * u)
        dz = cfg.height_gain * (self.layout.home_pos[2] - state[2])
        action = np.array([xy[0], xy[1], dz])
        norm = np.linalg.norm(action)
        if norm > cfg.max_speed:
            action *= cfg.max_speed / norm
        return action


def run_episode(env, demonstrator: ScriptedDemonstrator, seed: int | None = None, on_step=None) -> dict:
    """Roll out one demonstration; ``on_step(obs, action, mode)`` is called for every frame.

    Returns a summary: success, number of frames, and the step at which the mode switched to
    the task-oriented action (None if it never did); with a probe also ``probe_step``, the step
    at which the probe took over.
    """
    obs, info = env.reset(seed=seed)
    demonstrator.reset()
    frames, switch_step, probe_step, success = 0, None, None, False
    while True:
        action, mode = demonstrator.act(obs)
        if on_step is not None:
            on_step(obs, action, mode)
        if mode == TASK and switch_step is None:
            switch_step = frames
        if mode == PROBE and probe_step is None:
            probe_step = frames
        obs, _, terminated, truncated, info = env.step(action)
        frames += 1
        if terminated or truncated:
            success = bool(info["is_success"])
            break
    summary = {"success": success, "frames": frames, "switch_step": switch_step}
    if demonstrator.probe is not None:
        summary["probe_step"] = probe_step
    return summary
