"""The pre-designed, state-independent exploration policy pi^exploration (mode c_t = 0).

Feed-forward, as in the paper: the action depends only on the policy's own phase, never on
the observation. The phase is the number of steps the exploration policy has been in control;
it advances only on steps where the mode is 0, so an exploration interrupted by task-oriented
actions resumes where it stopped.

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


@dataclass(frozen=True)
class SweepExplorationConfig:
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
        for name in ("sweep_length", "lane_spacing", "lift_height", "step_size"):
            if getattr(self, name) <= 0:
                raise ValueError(f"SweepExplorationConfig.{name} must be positive, got {getattr(self, name)}")
        if self.num_lanes < 1:
            raise ValueError(f"SweepExplorationConfig.num_lanes must be >= 1, got {self.num_lanes}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> SweepExplorationConfig:
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(
                f"Unknown exploration parameters {sorted(unknown)}; expected {list(cls.__dataclass_fields__)}"
            )
        return cls(**data)


class ExplorationPolicy:
    """pi^exploration(a_t | phase): a fixed table of actions indexed by the phase.

    ``action_table`` has shape (cycle_length, 3); the action for phase p is row
    ``p % cycle_length``. Works on one phase (int) or a batch (numpy array); the BEAC policy
    indexes the same table as a torch buffer.
    """

    def __init__(self, config: SweepExplorationConfig | None = None):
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
        if action_dim < sweep_table.shape[1]:
            raise ValueError(
                f"The sweep moves in X, Y, Z: it needs at least 3 action values, got {action_dim}."
            )
        return np.pad(sweep_table, ((0, 0), (0, action_dim - sweep_table.shape[1])))

    @property
    def cycle_length(self) -> int:
        return len(self.action_table)

    def action(self, phase):
        """Action(s) for the given phase(s): shape (3,) for an int, (B, 3) for an array."""
        return self.action_table[np.asarray(phase) % self.cycle_length]

    @staticmethod
    def advance(phase, mode):
        """Next phase: advances by one where the exploration policy acted (mode == 0).

        Plain arithmetic, so it works on ints, numpy arrays and torch tensors alike.
        """
        return phase + (mode == 0) * 1

    # ------------------------------------------------------------------ pattern
    @staticmethod
    def _segments(cfg: SweepExplorationConfig) -> list[tuple[str, np.ndarray]]:
        """(name, displacement) for each straight segment of one cycle."""
        segments = []
        for lane in range(cfg.num_lanes):
            last = lane == cfg.num_lanes - 1
            dy = -(cfg.num_lanes - 1) * cfg.lane_spacing if last else cfg.lane_spacing
            segments += [
                ("forward", np.array([cfg.sweep_length, 0.0, 0.0])),
                ("lift", np.array([0.0, 0.0, cfg.lift_height])),
                ("backward", np.array([-cfg.sweep_length, dy, 0.0])),
                ("lower", np.array([0.0, 0.0, -cfg.lift_height])),
            ]
        return segments

    @classmethod
    def _steps(cls, cfg: SweepExplorationConfig) -> list[tuple[str, np.ndarray, int]]:
        return [
            (name, disp, max(1, math.ceil(np.linalg.norm(disp) / cfg.step_size - 1e-9)))
            for name, disp in cls._segments(cfg)
        ]

    @classmethod
    def _build_table(cls, cfg: SweepExplorationConfig) -> np.ndarray:
        rows = [np.repeat((disp / n)[None], n, axis=0) for _, disp, n in cls._steps(cfg)]
        return np.concatenate(rows).astype(np.float32)

    @classmethod
    def _segment_names(cls, cfg: SweepExplorationConfig) -> list[str]:
        return [name for name, _, n in cls._steps(cfg) for _ in range(n)]
