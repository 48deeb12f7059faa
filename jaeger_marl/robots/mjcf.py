"""Load any humanoid MJCF as a two-agent :class:`Robot`.

The user's file gives the kinematics and mass; we strip meshes (no assets needed), replace its
actuators with position servos on every hinge joint, filter collisions to robot-vs-ground, and add
the same IMU/foot sensors as the built-in robots. The caller says which joints each agent drives.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import mujoco
import numpy as np

from .builder import ROBOT_CONAFFINITY, ROBOT_CONTYPE, add_standard_sensors
from .robot import Robot


def _read_mujoco_xml(path: Path) -> ET.Element:
    if not path.is_file():
        raise FileNotFoundError(f"MJCF file not found: {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ValueError(f"{path}: not valid XML: {exc}") from exc
    if root.tag != "mujoco":
        raise ValueError(f"{path}: root element is <{root.tag}>, expected <mujoco>")
    return root


def _expand_includes(element: ET.Element, model_dir: Path, chain: tuple[Path, ...]) -> None:
    """Replace every ``<include file=...>`` by the included file's elements, as MuJoCo does (paths
    relative to the main file's folder), so that their meshes are stripped too and the string
    the spec is parsed from needs no files."""
    for index, child in reversed(list(enumerate(element))):
        if child.tag != "include":
            _expand_includes(child, model_dir, chain)
            continue
        if child.get("file") is None:
            raise ValueError(f"{chain[-1]}: <include> without a file attribute")
        path = (model_dir / child.get("file")).resolve()
        if path in chain:
            raise ValueError(f"{chain[-1]}: <include file={child.get('file')!r}> includes itself "
                             f"(through {' -> '.join(p.name for p in chain)})")
        included = _read_mujoco_xml(path)
        _expand_includes(included, model_dir, (*chain, path))
        element.remove(child)
        for offset, item in enumerate(included):
            element.insert(index + offset, item)


def load_mjcf_without_meshes(path: str | Path) -> mujoco.MjSpec:
    """Parse an MJCF file, its ``<include>`` files expanded, with every mesh asset and mesh geom
    removed (mesh files not needed)."""
    path = Path(path)
    root = _read_mujoco_xml(path)
    _expand_includes(root, path.parent, (path.resolve(),))
    for parent in root.iter():
        for child in list(parent):
            if child.tag == "mesh" or (child.tag == "geom" and (
                    child.get("type") == "mesh" or child.get("mesh") is not None)):
                parent.remove(child)
    for default in root.iter("default"):
        for geom in default.findall("geom"):
            if geom.get("type") == "mesh":
                del geom.attrib["type"]
    return mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))


def _free_body(spec: mujoco.MjSpec) -> mujoco.MjsBody:
    for body in spec.bodies:
        if any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in body.joints):
            return body
    raise ValueError("the MJCF has no free joint: a floating-base humanoid is required")


def _torque_limit(model: mujoco.MjModel, joint: int, path: Path) -> float:
    """The joint's torque limit from the file: the smallest of a motor's control range times its
    gain and gear (a motor's control is a torque), an actuator's force range and the joint's
    actuatorfrcrange, since the physics applies the smallest. Only actuators that drive this joint
    count; a position servo's control range is an angle."""
    limits = []
    for a in range(model.nu):
        if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT or model.actuator_trnid[a, 0] != joint:
            continue
        gear = abs(model.actuator_gear[a, 0])
        is_motor = (model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
                    and model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE)
        if is_motor and model.actuator_ctrllimited[a]:
            limits.append(np.max(np.abs(model.actuator_ctrlrange[a])) * model.actuator_gainprm[a, 0] * gear)
        if model.actuator_forcelimited[a]:
            limits.append(np.max(np.abs(model.actuator_forcerange[a])))
    if model.jnt_actfrclimited[joint]:
        limits.append(np.max(np.abs(model.jnt_actfrcrange[joint])))
    if not limits:
        raise ValueError(f"{path}: joint {model.joint(joint).name!r} has no torque limit (a motor's ctrlrange, "
                         f"an actuator's forcerange, or the joint's actuatorfrcrange)")
    return float(min(limits))


def _check_joint_ranges(model: mujoco.MjModel, joints: Sequence, defaults: np.ndarray, path: Path) -> None:
    """Every hinge needs a range (the action bounds and limit penalties are built from it) that
    holds its default pose."""
    for joint, q0 in zip(joints, defaults):
        if not model.jnt_limited[joint.id]:
            raise ValueError(f"{path}: joint {joint.name!r} has no range; give it range=\"lo hi\"")
        lo, hi = model.jnt_range[joint.id]
        if not lo <= q0 <= hi:
            raise ValueError(f"default_pose: joint {joint.name!r} at {q0:g} is outside its range "
                             f"[{lo:g}, {hi:g}]")


@dataclass(frozen=True)
class MjcfSpec:
    """Builds the robot's spec from the user's file: a picklable spec factory (a closure is not),
    so envs of a loaded robot can be pickled by vector-env workers."""

    path: Path
    base_name: str
    height: float
    joint_names: tuple[str, ...]
    kp: tuple[float, ...]
    kd: tuple[float, ...]
    torque: tuple[float, ...]
    feet: tuple[str, str]
    sole_offset: tuple[float, float, float]

    def __call__(self) -> mujoco.MjSpec:
        spec = load_mjcf_without_meshes(self.path)
        for act in list(spec.actuators):
            spec.delete(act)
        for element in list(spec.sensors) + list(spec.sites):
            spec.delete(element)  # their sensors are replaced by ours, which need these site names
        for geom in spec.geoms:
            geom.contype, geom.conaffinity = ROBOT_CONTYPE, ROBOT_CONAFFINITY
        for light in list(spec.lights):
            spec.delete(light)
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        spec.body(self.base_name).pos = [0.0, 0.0, self.height]
        for k, jname in enumerate(self.joint_names):
            act = spec.add_actuator(name=jname, target=jname)
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.set_to_position(kp=self.kp[k], kv=self.kd[k])
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-self.torque[k], self.torque[k]]
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        add_standard_sensors(spec, self.base_name, self.feet, (0.0, 0.0, 0.0), self.sole_offset)
        return spec


def from_mjcf(
    path: str | Path,
    *,
    upper: Sequence[str],
    lower: Sequence[str],
    feet: tuple[str, str],
    kp: Mapping[str, float] | float = 100.0,
    kd: Mapping[str, float] | float = 2.0,
    default_pose: Mapping[str, float] | None = None,
    base_height: float | None = None,
    decimation: int = 4,
    action_scale: float = 0.25,
    sole_offset=(0.0, 0.0, 0.0),
    velocity_limit: Mapping[str, float] | float = 20.0,
    name: str | None = None,
) -> Robot:
    """A :class:`Robot` from a user's MJCF plus the upper/lower joint-group mapping.

    Gains, defaults and limits may be a single value or a per-joint mapping. Torque limits are
    taken from the file (:func:`_torque_limit`); every hinge needs a range holding its default.
    """
    path = Path(path)
    if isinstance(feet, str) or len(feet) != 2:
        raise ValueError(f"feet: give the (left, right) foot body names, got {feet!r}")
    probe = load_mjcf_without_meshes(path)
    base = _free_body(probe)
    model = probe.compile()
    hinge = [model.joint(i) for i in range(model.njnt)
             if model.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]
    joint_names = tuple(j.name for j in hinge)
    for foot in feet:
        if foot not in [model.body(i).name for i in range(model.nbody)]:
            raise ValueError(f"{path}: foot body {foot!r} not found")
        if model.body_geomnum[model.body(foot).id] == 0:  # it would sink through the ground
            raise ValueError(f"{path}: foot body {foot!r} has no collision geom once mesh geoms are "
                             f"removed (meshes are not loaded); give it a box, capsule or sphere geom")

    def per_joint(value, what) -> np.ndarray:
        if isinstance(value, Mapping):
            missing = sorted(set(joint_names) - set(value))
            if missing:
                raise ValueError(f"{what}: no value for joints {missing}")
            return np.array([float(value[n]) for n in joint_names])
        return np.full(len(joint_names), float(value))

    torque = np.array([_torque_limit(model, model.joint(jname).id, path) for jname in joint_names])
    kp_arr, kd_arr = per_joint(kp, "kp"), per_joint(kd, "kd")
    defaults = per_joint(default_pose or {n: 0.0 for n in joint_names}, "default_pose")
    _check_joint_ranges(model, hinge, defaults, path)
    height = float(model.body(base.name).pos[2]) if base_height is None else float(base_height)
    base_name = base.name

    build = MjcfSpec(path, base_name, height, joint_names, tuple(kp_arr), tuple(kd_arr), tuple(torque),
                     tuple(feet), tuple(sole_offset))
    return Robot(
        name=name or model.names[: model.names.find(b"\0")].decode() or path.stem,
        spec_factory=build,
        joint_names=joint_names,
        upper=tuple(upper),
        lower=tuple(lower),
        default_pose=defaults,
        kp=kp_arr,
        kd=kd_arr,
        torque_limit=torque,
        velocity_limit=per_joint(velocity_limit, "velocity_limit"),
        base_name=base_name,
        feet=tuple(feet),
        base_height=height,
        decimation=decimation,
        action_scale=action_scale,
        sources={"model": str(path)},
    )
