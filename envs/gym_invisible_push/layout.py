"""Geometry of the invisible-push task, in world coordinates (metres).

One frozen dataclass holds every number that places something in the scene, so the model
builder, the environment and the tests read the same values. The defaults reproduce the
paper's simulation task (Sec. "Simulation experiment"): a cylinder pushed to a fixed goal,
its initial X and Y drawn from nominal + U(-0.10, 0.10), success within 0.10 m of the goal.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace

import numpy as np

TABLE_TOP_Z = 0.40  # height of the Fetch table's top surface


@dataclass(frozen=True)
class TaskLayout:
    # The invisible object: a cylinder standing on the table.
    object_radius: float = 0.04
    object_half_height: float = 0.03
    object_mass: float = 2.0
    object_nominal_xy: tuple[float, float] = (1.20, 0.75)
    object_range: float = 0.10  # half-width of the uniform noise on X and on Y
    # The fixed goal (rendered as a red ball; never observed).
    goal_xy: tuple[float, float] = (1.20, 1.00)
    success_threshold: float = 0.10  # object-goal distance in the XY plane
    # The pushing tool: a vertical cylinder welded under the gripper that carries the
    # wrist force/torque sensor, so that the sensor sees contacts and not the arm's load.
    tool_radius: float = 0.015
    tool_half_length: float = 0.03
    tool_mass: float = 0.1
    tool_offset: float = 0.06  # tool centre below the `robot0:grip` site
    # End-effector (`robot0:grip` site) pose at reset: the start of the exploration sweeps,
    # behind the object region, with the tool at the object's mid height.
    home_xy: tuple[float, float] = (1.025, 0.75 - 0.2 / 3)

    @property
    def object_z(self) -> float:
        return TABLE_TOP_Z + self.object_half_height

    @property
    def home_pos(self) -> np.ndarray:
        """Grip-site position at reset; the tool centre is then 5 mm above the object's centre."""
        tool_z = self.object_z + 0.005
        return np.array([*self.home_xy, tool_z + self.tool_offset])

    @property
    def goal_pos(self) -> np.ndarray:
        return np.array([*self.goal_xy, self.object_z])

    @property
    def contact_distance(self) -> float:
        """Centre-to-centre XY distance at which the tool touches the object."""
        return self.object_radius + self.tool_radius

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    def with_overrides(self, overrides: Mapping) -> TaskLayout:
        """This layout with some fields replaced, given as plain JSON values.

        ``overrides`` maps field names to numbers, or to (x, y) pairs for the ``*_xy`` fields
        (JSON gives them as lists; they become tuples of floats), e.g.
        ``{"object_range": 0.15, "home_xy": [0.975, 0.6166666666666667]}``.

        Raises:
            ValueError: an unknown field (the message lists the allowed ones), or a value of the
                wrong kind (not a finite number, or not a pair of them).
        """
        if not isinstance(overrides, Mapping):
            raise ValueError(
                f"A layout override must be a dict of TaskLayout fields, got {type(overrides).__name__}"
            )
        allowed = self.field_names()
        unknown = sorted(set(overrides) - set(allowed))
        if unknown:
            raise ValueError(f"Unknown TaskLayout fields {unknown}; the allowed fields are {allowed}")
        return replace(self, **{name: _layout_value(name, value) for name, value in overrides.items()})

    def overrides(self, base: TaskLayout | None = None) -> dict:
        """The fields that differ from ``base`` (default: the default layout), as JSON values:
        ``base.with_overrides(layout.overrides(base)) == layout``."""
        base = base or TaskLayout()
        return {
            f.name: list(value) if isinstance(value, tuple) else value
            for f in fields(self)
            if (value := getattr(self, f.name)) != getattr(base, f.name)
        }


def _is_number(value) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


def _layout_value(name: str, value):
    """A JSON value for the TaskLayout field ``name``, as the field holds it (floats, tuples)."""
    if name.endswith("_xy"):
        pair = list(value) if isinstance(value, list | tuple | np.ndarray) else None
        if pair is None or len(pair) != 2 or not all(_is_number(v) and math.isfinite(v) for v in pair):
            raise ValueError(f"TaskLayout.{name} must be a pair of finite numbers [x, y], got {value!r}")
        return (float(pair[0]), float(pair[1]))
    if not (_is_number(value) and math.isfinite(value)):
        raise ValueError(f"TaskLayout.{name} must be a finite number, got {value!r}")
    return float(value)


def resolve_layout(layout: TaskLayout | Mapping | None) -> TaskLayout:
    """The env's ``layout`` argument as a `TaskLayout`: None is the default layout, a dict holds
    overrides of its fields (`TaskLayout.with_overrides`)."""
    if layout is None:
        return DEFAULT_LAYOUT
    if isinstance(layout, TaskLayout):
        return layout
    return DEFAULT_LAYOUT.with_overrides(layout)


DEFAULT_LAYOUT = TaskLayout()


# ---------------------------------------------------------------------------------------------
# A task variant: a longer exploration phase. The object starts anywhere in a larger region,
# swept by more lanes; everything else (object, goal, tool, demonstrator) is the default task's.
# Plain JSON values, so that they go as they are into beac-record's --layout / --exploration /
# --max-episode-steps, lerobot-train's --policy.exploration, lerobot-eval's --env.layout /
# --env.episode_length, and a study file. Derived from the default task's geometry:
#
# * object X, Y = (1.20, 0.75) + U(-0.15, 0.15) (default 0.10): X in [1.05, 1.35], Y in [0.60, 0.90].
#   The Fetch table spans X >= 1.05, so an object drawn at the very edge overhangs it by up to
#   its radius; its centre is still on the table and it stands (measured: it falls off only for
#   X <= 1.0502, 0.07% of the draws). The goal's success disc (r 0.10 around (1.20, 1.00))
#   touches the region only at (1.20, 0.90): no object starts successful (none of 500 seeds;
#   nearest start 0.104 m from the goal), but a few start close to it (3 within 0.11 m).
# * 5 lanes 0.2/3 apart (as by default), the first at Y = 0.75 - 2 * 0.2/3 = 0.6167: lanes at
#   0.617 ... 0.883, so every Y in [0.60, 0.90] is within 0.0333 m of a lane, less than the
#   contact distance (object + tool radius, 0.055 m), as by default.
# * home X 0.975: the nearest object (X 1.05) is touched at tool X >= 1.05 - 0.055 = 0.995,
#   2 cm after the sweep starts (default: 1.045 vs 1.025). Sweep length 0.44 m: the forward
#   sweeps end at X 1.415, 6.5 cm past the farthest object centre (default: 1.365 vs 1.30).
#   The arm reaches the whole pattern: over one cycle in free space the end effector is within
#   6.5 mm of the commanded path (default 5.1 mm), the lag of the step under way, not an offset.
# * one exploration cycle is 268 steps (default 130). The scripted demonstrator (unchanged)
#   succeeds on 500/500 seeds (0-499), in 123 steps on average and at most 251 (default: 59 and
#   120 over 1000 seeds; 39 of the 500 would not fit the default limit of 200). The step limit
#   is 400, the default's room for a learned policy (1.6x the longest demonstration). No episode
#   succeeds during exploration; 17 of the 500 succeed within 5 task-oriented steps of the touch
#   (objects near Y 0.90; default: none).
# A BEAC policy for the variant must run its pattern: train it with
# --policy.exploration=<WIDE_REGION_EXPLORATION> (a dataset's settings keep it).
WIDE_REGION_LAYOUT = {"object_range": 0.15, "home_xy": [0.975, 0.75 - 2 * 0.2 / 3]}
WIDE_REGION_EXPLORATION = {"num_lanes": 5, "sweep_length": 0.44}  # `SweepExplorationConfig` fields
WIDE_REGION_MAX_EPISODE_STEPS = 400
WIDE_REGION = {
    "layout": WIDE_REGION_LAYOUT,
    "exploration": WIDE_REGION_EXPLORATION,
    "max_episode_steps": WIDE_REGION_MAX_EPISODE_STEPS,
}
