"""Turn a :class:`RobotTable` into a MuJoCo model with ``mujoco.MjSpec``.

The model carries what the simulator reads every step, so no Python runs per physics substep:
position servos (kp, kv, torque limit as force range) run PD inside MuJoCo, and sensors give the
IMU (gyro, velocimeter, orientation) and per-foot sole position and velocity. The feet's net
contact-force sensors need the ground, so the scene adds them (``sim.scene.build_scene``).
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np

from .robot import Robot
from .table import Body, RobotTable

# Collision filtering: robot geoms collide with the ground only (no self-collision), which is
# what the humanoid RL references train with and keeps contact detection cheap.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 0, 1
GROUND_CONTYPE, GROUND_CONAFFINITY = 1, 0

_REDUCE_NETFORCE = 3  # MJCF reduce="netforce"

_GEOM_TYPES = {
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
}


def _pad3(size) -> list[float]:
    return list(size) + [0.0] * (3 - len(size))


def _add_body(parent: mujoco.MjsBody, body: Body, table: RobotTable) -> None:
    b = parent.add_body(name=body.name, pos=list(body.pos), quat=list(body.quat))
    b.mass = body.inertial.mass
    b.ipos = list(body.inertial.pos)
    b.iquat = list(body.inertial.quat)
    b.inertia = list(body.inertial.diaginertia)
    b.explicitinertial = True
    if body.joint is None:
        b.add_freejoint(name="root")
    else:
        j = body.joint
        b.add_joint(
            name=j.name,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=list(j.axis),
            range=list(j.range),
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            damping=table.joint_damping,
            armature=table.joint_armature,
            frictionloss=table.joint_frictionloss,
        )
    for k, g in enumerate(body.geoms):
        kw = dict(
            name=f"{body.name}_col{k}",
            type=_GEOM_TYPES[g.type],
            size=_pad3(g.size),
            contype=ROBOT_CONTYPE,
            conaffinity=ROBOT_CONAFFINITY,
            rgba=[0.7, 0.7, 0.75, 1.0],
        )
        if g.fromto is not None:
            kw["fromto"] = list(g.fromto)
        else:
            kw.update(pos=list(g.pos), quat=list(g.quat))
        geom = b.add_geom(**kw)
        geom.mass = 0.0  # mass comes from the explicit inertial only
    for child in body.children:
        _add_body(b, child, table)


def build_spec(table: RobotTable) -> mujoco.MjSpec:
    """The robot alone (no ground): free-floating base, servos, sensors."""
    spec = mujoco.MjSpec()
    spec.modelname = table.name
    spec.compiler.autolimits = True
    spec.compiler.degree = False  # every angle in the tables is in radians
    spec.option.timestep = table.sim_dt
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.iterations = 20
    spec.option.ls_iterations = 20
    _add_body(spec.worldbody, table.root, table)
    spec.body(table.root.name).pos = [0.0, 0.0, table.base_height]

    for joint in table.joints:
        act = spec.add_actuator(name=joint.name, target=joint.name)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=joint.kp, kv=joint.kd)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-joint.torque, joint.torque]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    add_standard_sensors(spec, table.root.name, table.feet, table.imu_pos, table.sole_offset)
    return spec


def add_standard_sensors(spec, base: str, feet, imu_pos, sole_offset) -> None:
    """IMU on the base and sole sites on the feet; the layout :class:`Robot` reads back."""
    spec.body(base).add_site(name="imu", pos=list(imu_pos), size=[0.01, 0, 0])
    spec.add_sensor(name="imu_gyro", type=mujoco.mjtSensor.mjSENS_GYRO,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname="imu")
    spec.add_sensor(name="imu_velocimeter", type=mujoco.mjtSensor.mjSENS_VELOCIMETER,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname="imu")
    spec.add_sensor(name="imu_quat", type=mujoco.mjtSensor.mjSENS_FRAMEQUAT,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname="imu")
    for side, foot in zip(("left", "right"), feet):
        site = f"{side}_sole"
        spec.body(foot).add_site(name=site, pos=list(sole_offset), size=[0.01, 0, 0])
        spec.add_sensor(name=f"{site}_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)
        spec.add_sensor(name=f"{site}_vel", type=mujoco.mjtSensor.mjSENS_FRAMELINVEL,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)
    for act in spec.actuators:
        spec.add_sensor(name=f"{act.name}_torque", type=mujoco.mjtSensor.mjSENS_ACTUATORFRC,
                        objtype=mujoco.mjtObj.mjOBJ_ACTUATOR, objname=act.name)


def add_foot_contact_sensors(spec: mujoco.MjSpec, feet, ground: str) -> None:
    """Net contact force between each foot subtree and the ground (world frame, on the ground)."""
    for side, foot in zip(("left", "right"), feet):
        sensor = spec.add_sensor(name=f"{side}_foot_force", type=mujoco.mjtSensor.mjSENS_CONTACT)
        sensor.objtype = mujoco.mjtObj.mjOBJ_XBODY
        sensor.objname = foot
        sensor.reftype = mujoco.mjtObj.mjOBJ_GEOM
        sensor.refname = ground
        # intprm = (data fields bitmask, reduction, number of contacts): net force, one value.
        sensor.intprm = [1 << int(mujoco.mjtConDataField.mjCONDATA_FORCE), _REDUCE_NETFORCE, 1]


def from_table(table: RobotTable) -> Robot:
    joints = table.joints
    names = tuple(j.name for j in joints)
    return Robot(
        name=table.name,
        spec_factory=functools.partial(build_spec, table),  # picklable, unlike a lambda
        joint_names=names,
        upper=table.upper,
        lower=table.lower,
        default_pose=np.array([j.default for j in joints]),
        kp=np.array([j.kp for j in joints]),
        kd=np.array([j.kd for j in joints]),
        torque_limit=np.array([j.torque for j in joints]),
        velocity_limit=np.array([j.velocity for j in joints]),
        base_name=table.root.name,
        feet=table.feet,
        base_height=table.base_height,
        decimation=table.decimation,
        action_scale=table.action_scale,
        sources=dict(table.sources),
    )
