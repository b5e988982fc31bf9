"""Geometry of the invisible-push task, in world coordinates (metres).

One frozen dataclass holds every number that places something in the scene, so the model
builder, the environment and the tests read the same values. The defaults reproduce the
paper's simulation task (Sec. "Simulation experiment"): a cylinder pushed to a fixed goal,
its initial X and Y drawn from nominal + U(-0.10, 0.10), success within 0.10 m of the goal.
"""

from __future__ import annotations

from dataclasses import dataclass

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


DEFAULT_LAYOUT = TaskLayout()
