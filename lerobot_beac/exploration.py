"""The pre-designed, state-independent exploration policies pi^exploration.

Feed-forward, as in the paper: the action depends only on the policy's own phase, never on
the observation. The phase is the number of steps the exploration policy has been in control;
it advances only on steps where the mode is that policy's, so an exploration interrupted by
task-oriented actions (or by another exploration policy) resumes where it stopped.

Two patterns, each a list of straight segments cut into steps of at most ``step_size``:

* ``sweep`` (`SweepExplorationConfig`, mode c_t = 0): the coarse search of the paper;
* ``probe`` (`ProbeExplorationConfig`): a short local probing pattern around the point where the
  sweep first touched the object, for the demonstrations with more than two modes (issue 9): an
  exploration policy in mode c_t = 2 (see `lerobot_beac.dataset` for the label values).

The pattern is a lane sweep over the region where the object may be: a *forward sweep* along
+X at the object's height, a lift, a *backward sweep* along -X above the object that also
shifts to the next lane in Y, and a descent; after the last lane it returns to the first and
repeats. One piece of code serves the scripted demonstrator (which records c_t = 0 while it
runs) and the learned BEAC policy (which runs it whenever it predicts c_t = 0).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


class _PatternConfig:
    """What the pattern configs share: the dict form kept in configs and recordings, and checks."""

    _what = "exploration"  # how errors call the parameters

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict):
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(
                f"Unknown {cls._what} parameters {sorted(unknown)}; expected {list(cls.__dataclass_fields__)}"
            )
        return cls(**data)

    def _check_positive(self, *names: str) -> None:
        for name in names:
            if getattr(self, name) <= 0:
                raise ValueError(f"{type(self).__name__}.{name} must be positive, got {getattr(self, name)}")


@dataclass(frozen=True)
class SweepExplorationConfig(_PatternConfig):
    """Parameters of the sweep pattern, in metres; the defaults fit `InvisiblePush-v0`.

    The pattern starts from the end effector's pose at reset (the env's home pose).

    Attributes:
        sweep_length: length of each forward (+X) and backward (-X) sweep.
        num_lanes: number of forward sweeps per cycle, one per lane.
        lane_spacing: distance in Y between neighbouring lanes (+Y from the first lane).
        lift_height: how far the end effector rises for the backward sweep, so that it
            passes over the object instead of pushing it away.
        step_size: displacement per step (m/step); each segment is split into equal steps
            no longer than this.
    """

    sweep_length: float = 0.34
    num_lanes: int = 3
    lane_spacing: float = 0.2 / 3
    lift_height: float = 0.08
    step_size: float = 0.02

    def __post_init__(self):
        self._check_positive("sweep_length", "lane_spacing", "lift_height", "step_size")
        if self.num_lanes < 1:
            raise ValueError(f"SweepExplorationConfig.num_lanes must be >= 1, got {self.num_lanes}")

    def segments(self) -> list[tuple[str, np.ndarray]]:
        """(name, displacement) for each straight segment of one cycle."""
        segments = []
        for lane in range(self.num_lanes):
            last = lane == self.num_lanes - 1
            dy = -(self.num_lanes - 1) * self.lane_spacing if last else self.lane_spacing
            segments += [
                ("forward", np.array([self.sweep_length, 0.0, 0.0])),
                ("lift", np.array([0.0, 0.0, self.lift_height])),
                ("backward", np.array([-self.sweep_length, dy, 0.0])),
                ("lower", np.array([0.0, 0.0, -self.lift_height])),
            ]
        return segments


@dataclass(frozen=True)
class ProbeExplorationConfig(_PatternConfig):
    """Parameters of the local probing pattern, in metres (``"type": "probe"``).

    Run from where the sweep first touched the object, the tool backs off along -X, taps
    forward (+X) ``offset`` to the left (+Y) of the touch point, then ``offset`` to its right,
    and returns to the touch point: which taps meet the object, and with what force, tells on
    which side of the tool's path the object's centre lies. One cycle returns to its start.

    Attributes:
        backoff: how far the tool withdraws along -X before moving sideways.
        offset: sideways (Y) distance of each tap from the touch point.
        reach: forward travel of each tap from the backed-off line (reach > backoff: the taps
            end past the touch point, into the object if it is there).
        step_size: displacement per step (m/step).
    """

    _what = "probe"

    backoff: float = 0.03
    offset: float = 0.03
    reach: float = 0.04
    step_size: float = 0.02

    def __post_init__(self):
        self._check_positive("backoff", "offset", "reach", "step_size")

    def segments(self) -> list[tuple[str, np.ndarray]]:
        back, side, reach = self.backoff, self.offset, self.reach
        return [
            ("back", np.array([-back, 0.0, 0.0])),
            ("left", np.array([0.0, side, 0.0])),
            ("tap", np.array([reach, 0.0, 0.0])),
            ("back", np.array([-reach, 0.0, 0.0])),
            ("right", np.array([0.0, -2 * side, 0.0])),
            ("tap", np.array([reach, 0.0, 0.0])),
            ("back", np.array([-reach, 0.0, 0.0])),
            ("left", np.array([0.0, side, 0.0])),
            ("return", np.array([back, 0.0, 0.0])),
        ]


# The exploration policies that may act in the modes c_t >= 2, by the ``type`` of their spec.
EXPLORATION_TYPES = {"sweep": SweepExplorationConfig, "probe": ProbeExplorationConfig}


def exploration_config(spec: dict) -> SweepExplorationConfig | ProbeExplorationConfig:
    """The pattern of an exploration spec ``{"type": "probe", <its parameters>}``.

    Raises:
        ValueError: no or an unknown ``type``, or bad parameters, naming what is allowed.
    """
    if not isinstance(spec, dict) or spec.get("type") not in EXPLORATION_TYPES:
        raise ValueError(
            f"An exploration policy is a JSON object with a 'type' among {sorted(EXPLORATION_TYPES)} and that "
            f'pattern\'s parameters, e.g. {{"type": "probe", "reach": 0.04}}; got {spec!r}.'
        )
    params = {name: value for name, value in spec.items() if name != "type"}
    return EXPLORATION_TYPES[spec["type"]].from_dict(params)


def exploration_spec(spec: dict) -> dict:
    """``spec`` with every parameter spelled out (defaults filled in): the form kept in configs and
    recordings, so that two specs of the same pattern compare equal."""
    config = exploration_config(spec)
    return {"type": spec["type"], **config.to_dict()}


class ExplorationPolicy:
    """pi^exploration(a_t | phase): a fixed table of actions indexed by the phase.

    ``action_table`` has shape (cycle_length, 3); the action for phase p is row
    ``p % cycle_length``. Works on one phase (int) or a batch (numpy array); the BEAC policy
    indexes the same table as a torch buffer. ``config`` is a sweep (the default) or a probe.
    """

    def __init__(self, config: SweepExplorationConfig | ProbeExplorationConfig | None = None):
        self.config = config or SweepExplorationConfig()
        self.action_table = self._build_table(self.config)
        # Which part of the cycle each phase belongs to (for plots and tests).
        self.segment_names = self._segment_names(self.config)

    @classmethod
    def for_actions(
        cls, action_dim: int, sweep: dict | None = None, table: list[list[float]] | None = None
    ) -> np.ndarray:
        """The action table for an action space of ``action_dim`` values, shape (cycle, action_dim).

        An explicit ``table`` (a list of actions, for any robot) wins; otherwise the sweep, in
        the first three action components (X, Y, Z displacements), zeros in the others.
        """
        if table is not None:
            actions = np.asarray(table, dtype=np.float32)
            if actions.ndim != 2 or actions.shape[1] != action_dim:
                raise ValueError(
                    f"The exploration table must have shape (n, {action_dim}), got {actions.shape}."
                )
            return actions
        sweep_table = cls(SweepExplorationConfig.from_dict(sweep or {})).action_table
        return cls.padded(sweep_table, action_dim)

    @classmethod
    def for_spec(cls, action_dim: int, spec: dict) -> np.ndarray:
        """The action table of an exploration spec (`exploration_config`), (cycle, action_dim): the
        pattern in the first three action components (X, Y, Z), zeros in the others."""
        return cls.padded(cls(exploration_config(spec)).action_table, action_dim)

    @staticmethod
    def padded(table: np.ndarray, action_dim: int) -> np.ndarray:
        if action_dim < table.shape[1]:
            raise ValueError(
                f"The exploration patterns move in X, Y, Z: they need at least 3 action values, got {action_dim}."
            )
        return np.pad(table, ((0, 0), (0, action_dim - table.shape[1])))

    @property
    def cycle_length(self) -> int:
        return len(self.action_table)

    def action(self, phase):
        """Action(s) for the given phase(s): shape (3,) for an int, (B, 3) for an array."""
        return self.action_table[np.asarray(phase) % self.cycle_length]

    @staticmethod
    def advance(phase, mode, own_mode: int = 0):
        """Next phase: advances by one where this exploration policy acted (mode == own_mode;
        0 for the sweep, the paper's c_t = 0).

        Plain arithmetic, so it works on ints, numpy arrays and torch tensors alike.
        """
        return phase + (mode == own_mode) * 1

    # ------------------------------------------------------------------ pattern
    @staticmethod
    def _steps(cfg) -> list[tuple[str, np.ndarray, int]]:
        return [
            (name, disp, max(1, math.ceil(np.linalg.norm(disp) / cfg.step_size - 1e-9)))
            for name, disp in cfg.segments()
        ]

    @classmethod
    def _build_table(cls, cfg) -> np.ndarray:
        rows = [np.repeat((disp / n)[None], n, axis=0) for _, disp, n in cls._steps(cfg)]
        return np.concatenate(rows).astype(np.float32)

    @classmethod
    def _segment_names(cls, cfg) -> list[str]:
        return [name for name, _, n in cls._steps(cfg) for _ in range(n)]
