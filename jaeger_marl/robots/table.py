"""Declarative robot tables: bodies, joints, inertials and collision primitives as plain data.

A robot is written once as a tree of frozen dataclasses (left limbs only; the right side is
produced by :func:`mirror`), then turned into a MuJoCo model by :mod:`jaeger_marl.robots.builder`.
Keeping the numbers as data makes them reviewable against their sources (docs/robots.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # (w, x, y, z), MuJoCo convention

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Inertial:
    """Mass properties in the body frame: CoM position and principal inertia with its frame."""

    mass: float
    pos: Vec3
    diaginertia: Vec3
    quat: Quat = IDENTITY


@dataclass(frozen=True)
class Joint:
    """A hinge joint with its actuator: limits, PD gains and default angle."""

    name: str
    axis: Vec3
    range: tuple[float, float]
    torque: float  # |tau| limit, N m; becomes the position servo's force range
    velocity: float  # |qdot| limit, rad/s (used by penalties, not enforced by physics)
    kp: float
    kd: float
    default: float = 0.0


@dataclass(frozen=True)
class Geom:
    """A collision primitive. ``size`` follows MuJoCo's per-type convention."""

    type: str  # "capsule" | "sphere" | "box" | "cylinder"
    size: tuple[float, ...]
    pos: Vec3 = (0.0, 0.0, 0.0)
    quat: Quat = IDENTITY
    fromto: tuple[float, float, float, float, float, float] | None = None


@dataclass(frozen=True)
class Body:
    """A link: its placement in the parent, mass properties, the joint that moves it, children."""

    name: str
    pos: Vec3
    inertial: Inertial
    joint: Joint | None = None
    quat: Quat = IDENTITY
    geoms: tuple[Geom, ...] = ()
    children: tuple["Body", ...] = ()

    def walk(self):
        """Depth-first traversal: the joint order of the robot (MJCF order)."""
        yield self
        for child in self.children:
            yield from child.walk()


@dataclass(frozen=True)
class RobotTable:
    """Everything needed to build one robot and to split it into the two agents."""

    name: str
    root: Body  # the floating base (pelvis); its joint is None, a free joint is added
    base_height: float  # pelvis height standing on flat ground at the default pose, m
    feet: tuple[str, str]  # (left, right) foot body names
    sole_offset: Vec3  # sole centre in the foot body frame, for foot sites
    imu_pos: Vec3  # IMU site on the pelvis
    upper: tuple[str, ...]  # joint names driven by agent "upper"
    lower: tuple[str, ...]  # joint names driven by agent "lower"
    sim_dt: float
    decimation: int
    action_scale: float
    joint_damping: float = 1.0
    joint_armature: float = 0.1
    joint_frictionloss: float = 0.0
    sources: dict[str, str] = field(default_factory=dict)

    @property
    def joints(self) -> tuple[Joint, ...]:
        return tuple(b.joint for b in self.root.walk() if b.joint is not None)


# --------------------------------------------------------------------------------------------
# Mirroring: the right limbs are the reflection of the left ones through the sagittal (x-z) plane.


def _mirror_vec(v: Vec3) -> Vec3:
    return (v[0], -v[1], v[2])


def _mirror_quat(q: Quat) -> Quat:
    # R' = M R M with M = diag(1, -1, 1): rotations about x and z change sign, about y do not.
    return (q[0], -q[1], q[2], -q[3])


def _mirror_joint(j: Joint, rename) -> Joint:
    # A hinge keeps its axis; angles about x (roll) and z (yaw) flip sign, about y (pitch) do not.
    flips = abs(j.axis[1]) < 0.5
    lo, hi = j.range
    return replace(
        j,
        name=rename(j.name),
        range=(-hi, -lo) if flips else (lo, hi),
        default=-j.default if flips else j.default,
    )


def _mirror_geom(g: Geom) -> Geom:
    fromto = None
    if g.fromto is not None:
        a, b = g.fromto[:3], g.fromto[3:]
        fromto = (*_mirror_vec(a), *_mirror_vec(b))
    return replace(g, pos=_mirror_vec(g.pos), quat=_mirror_quat(g.quat), fromto=fromto)


def mirror(body: Body, left: str = "left_", right: str = "right_") -> Body:
    """Reflect a left-side subtree into its right-side twin (names, offsets, inertia, ranges)."""

    def rename(name: str) -> str:
        if left not in name:
            raise ValueError(f"cannot mirror {name!r}: it does not contain {left!r}")
        return name.replace(left, right)

    inertial = replace(
        body.inertial, pos=_mirror_vec(body.inertial.pos), quat=_mirror_quat(body.inertial.quat)
    )
    return Body(
        name=rename(body.name),
        pos=_mirror_vec(body.pos),
        quat=_mirror_quat(body.quat),
        inertial=inertial,
        joint=None if body.joint is None else _mirror_joint(body.joint, rename),
        geoms=tuple(_mirror_geom(g) for g in body.geoms),
        children=tuple(mirror(c, left, right) for c in body.children),
    )


# --------------------------------------------------------------------------------------------
# Lumping fixed links: a welded chain is merged into its parent's mass properties.


def _quat_to_mat(q: Sequence[float]) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _mat_to_quat(r: np.ndarray) -> Quat:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r).reshape(9))
    return tuple(float(v) for v in q)


def lump(parent: Inertial, fixed: Sequence[tuple[Vec3, Inertial]]) -> Inertial:
    """Merge rigidly attached links into ``parent`` (parallel-axis theorem).

    ``fixed`` lists (origin of the fixed link in the parent frame, its inertial); the fixed links
    must not be rotated relative to the parent (true for the H1-2 wrist chain at zero angles).
    """
    parts = [((0.0, 0.0, 0.0), parent), *fixed]
    mass = sum(p.mass for _, p in parts)
    coms = [np.add(origin, p.pos) for origin, p in parts]
    com = sum(p.mass * c for (_, p), c in zip(parts, coms)) / mass
    inertia = np.zeros((3, 3))
    for (_, p), c in zip(parts, coms):
        r = _quat_to_mat(p.quat)
        d = c - com
        inertia += r @ np.diag(p.diaginertia) @ r.T + p.mass * (d @ d * np.eye(3) - np.outer(d, d))
    eigval, eigvec = np.linalg.eigh(inertia)
    if np.linalg.det(eigvec) < 0:
        eigvec[:, 0] *= -1
    return Inertial(
        mass=float(mass),
        pos=tuple(float(v) for v in com),
        diaginertia=tuple(float(v) for v in eigval),
        quat=_mat_to_quat(eigvec),
    )
