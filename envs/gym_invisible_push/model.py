"""Build the invisible-push MuJoCo model from gymnasium-robotics' own Fetch push assets.

The installed `fetch/push.xml` is loaded with `mujoco.MjSpec` and edited in memory (nothing
is copied): the box becomes a black cylinder, a pushing tool carrying a force/torque sensor
is welded under the gripper, and the goal gets a red ball and a disc marking the success
region. Only renders show the object and the goal; the policy never observes them.
"""

from __future__ import annotations

import os

import gymnasium_robotics
import mujoco
import numpy as np

from gym_invisible_push.layout import TABLE_TOP_Z, TaskLayout

FETCH_PUSH_XML = os.path.join(
    os.path.dirname(gymnasium_robotics.__file__), "envs", "assets", "fetch", "push.xml"
)

GRIPPER_BODY = "robot0:gripper_link"
FINGER_BODIES = ("robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")
TOOL_BODY = "beac:tool"
FT_SITE = "beac:ft"
FORCE_SENSOR = "beac:force"
TORQUE_SENSOR = "beac:torque"
GOAL_SITE = "target0"  # Fetch's goal marker, a site of the `floor0` body

# The gripper link's local x axis points down (world -z): rotating a cylinder's z axis onto
# local x (90 degrees about local y) makes the tool vertical.
_LOCAL_Z_TO_X = np.array([np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0])


def build_spec(layout: TaskLayout) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(FETCH_PUSH_XML)

    # The object: a 2 kg black cylinder. Fetch's red marker site on it is hidden so that
    # renders do not confuse it with the goal.
    geom = spec.geom("object0")
    geom.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    geom.size = [layout.object_radius, layout.object_half_height, 0.0]
    geom.mass = layout.object_mass
    geom.material = ""
    geom.rgba = [0.05, 0.05, 0.05, 1.0]
    spec.site("object0").rgba = [0.0, 0.0, 0.0, 0.0]

    # End-effector tracking: the arm's weight is compensated and the mocap weld stiffened
    # (time constant 5 ms instead of 20 ms), so that the end effector moves by the commanded
    # displacement within a step (~98% instead of ~60%) and does not sag under gravity.
    for body in spec.bodies:
        if body.name.startswith("robot0:"):
            body.gravcomp = 1.0
    for weld in spec.equalities:
        weld.solref = [0.005, 1.0]

    # The tool hangs below the fingers (which end 18.5 mm below the grip site), so that
    # only the tool touches the object and the sensor sees every contact.
    gripper = spec.body(GRIPPER_BODY)
    grip_site_depth = 0.02  # `robot0:grip` sits 2 cm below the gripper link's origin
    tool = gripper.add_body(name=TOOL_BODY, pos=[grip_site_depth + layout.tool_offset, 0.0, 0.0])
    tool.add_geom(
        name="beac:tool",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[layout.tool_radius, layout.tool_half_length, 0.0],
        quat=_LOCAL_Z_TO_X,
        mass=layout.tool_mass,
        rgba=[0.85, 0.55, 0.1, 1.0],
        condim=3,
    )
    # The sensor site sits where the tool meets the gripper (its top end).
    tool.add_site(name=FT_SITE, pos=[-layout.tool_half_length, 0.0, 0.0], size=[0.005, 0.005, 0.005])
    spec.add_sensor(
        name=FORCE_SENSOR,
        type=mujoco.mjtSensor.mjSENS_FORCE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=FT_SITE,
    )
    spec.add_sensor(
        name=TORQUE_SENSOR,
        type=mujoco.mjtSensor.mjSENS_TORQUE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=FT_SITE,
    )
    for finger in FINGER_BODIES:
        spec.add_exclude(bodyname1=TOOL_BODY, bodyname2=finger)

    # The goal: a red ball, and a translucent disc on the table for the success region.
    goal_site = spec.site(GOAL_SITE)
    goal_site.size = [0.025, 0.025, 0.025]
    goal_site.pos = layout.goal_pos - np.asarray(spec.body("floor0").pos)
    spec.worldbody.add_site(
        name="beac:success_region",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[*layout.goal_xy, TABLE_TOP_Z + 0.0005],
        size=[layout.success_threshold, 0.0005, 0.0],
        rgba=[1.0, 0.3, 0.3, 0.35],
    )
    return spec
