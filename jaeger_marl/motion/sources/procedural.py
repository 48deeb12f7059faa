"""Embedded procedural human motion, so retargeting, training and tests run with no dataset.

A canonical 22-joint body (arms hanging, ~1.7 m, proportions close to the SMPL neutral mean) is
posed by joint rotations that are smooth functions of time and pushed through forward kinematics.
A clip is a sequence of segments; each segment pairs a lower-body behaviour (idle, walk forward,
walk sideways, turn on the spot, squat, bend down to pick up) with an upper-body one (natural
swing, arm swings, reach with one or both hands, wave, carry with both hands, close in or hugging a
wide box). Segments cross-fade over ``BLEND`` seconds so joint angles stay C1 across boundaries.
Each segment also draws a posture (stance width, toe-out, soft knees, pelvis tilt and roll, lean)
and slow torso, shoulder-girdle and head motion (twist, side bend, shrug, looking around). Each
clip's body has its own size, bone lengths and shape: where the hips, collars, shoulders and head
sit relative to the pelvis and spine. The feet carry the body: the pelvis moves horizontally so that
the supporting foot stays planted (walking speed follows from the stride, turns pivot on a foot),
and its height is set every frame so the lowest foot point rests on the floor.

Frames are x forward, y left, z up (metres). Angles below are in radians; "flex" is the
anatomical flexion: hip/shoulder flexion, forward spine bend, elbow bend (forearm forward), ankle
dorsiflexion (toes up), and knee bend, the one that moves its far end backward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..human import HumanMotion
from ..rotations import axis_rotation, euler_to_matrix
from ..skeleton import BODY_JOINTS, SMPL_PARENTS

BLEND = 0.6  # s of cross-fade between segments
ANKLE_HEIGHT, TOE_HEIGHT = 0.08, 0.025  # joint centres above the floor when the foot is flat
STANCE = 0.6  # share of a stride a walking hip sweeps back at the steady stance rate (both: 0.1, twice)
SUPPORT_SOFTNESS = 0.003  # m: feet closer in height than this share the body's weight
GROUND_SOFTNESS = 0.003  # m: the ground rests on a soft minimum of the foot points

# Rest offsets of each joint from its parent (arms down), for a 1.7 m body.
_L_OFFSETS = {
    "L_Hip": (0.0, 0.075, -0.09), "L_Knee": (0.0, 0.005, -0.39), "L_Ankle": (0.0, 0.0, -0.40),
    "L_Foot": (0.12, 0.0, -0.055), "L_Collar": (0.0, 0.075, 0.11), "L_Shoulder": (0.0, 0.11, 0.02),
    "L_Elbow": (0.0, 0.0, -0.27), "L_Wrist": (0.0, 0.0, -0.25),
}
_CENTRE_OFFSETS = {
    "Pelvis": (0.0, 0.0, 0.0), "Spine1": (0.0, 0.0, 0.11), "Spine2": (0.0, 0.0, 0.13),
    "Spine3": (0.0, 0.0, 0.06), "Neck": (0.0, 0.0, 0.21), "Head": (0.02, 0.0, 0.10),
}


def _rest_offsets() -> np.ndarray:
    out = np.zeros((len(BODY_JOINTS), 3))
    for name, off in {**_CENTRE_OFFSETS, **_L_OFFSETS}.items():
        out[BODY_JOINTS.index(name)] = off
        if name.startswith("L_"):
            out[BODY_JOINTS.index("R_" + name[2:])] = (off[0], -off[1], off[2])
    return out


REST_OFFSETS = _rest_offsets()
# Per-subject shape jitter (m) added to the rest offsets of the left joints (mirrored on the
# right, plus a little asymmetry): real bodies differ in where the hip and shoulder centres sit
# relative to the pelvis and spine, not only in size. Without it every procedural body has the
# same hip direction from the pelvis, and real captures (e.g. OMOMO's SMPL-H fits, hips nearer
# the midline and lower) fall far outside it.
_SHAPE_JITTER = {
    "L_Hip": ((-0.03, 0.015), (-0.03, 0.01), (-0.025, 0.025)),
    "L_Collar": ((-0.03, 0.015), (-0.025, 0.02), (-0.03, 0.02)),
    "L_Shoulder": ((-0.02, 0.02), (-0.025, 0.015), (-0.02, 0.02)),
    "Spine3": ((-0.02, 0.02), (0.0, 0.0), (-0.02, 0.02)),
    "Neck": ((-0.03, 0.02), (0.0, 0.0), (-0.03, 0.02)),
    "Head": ((-0.01, 0.03), (0.0, 0.0), (-0.02, 0.02)),
}
_ASYMMETRY = 0.006  # m, left/right difference of the jittered offsets
_BONE_ASYMMETRY = 0.006  # relative left/right difference of a bone's length
_RIGHT = [j for j, name in enumerate(BODY_JOINTS) if name.startswith("R_")]
_LEFT_TWIN = [BODY_JOINTS.index("L_" + BODY_JOINTS[j][2:]) for j in _RIGHT]  # each right joint's twin
LOWER_BEHAVIOURS = ("idle", "walk", "sidestep", "turn", "squat", "pick_up")
UPPER_BEHAVIOURS = ("natural", "arm_swing", "reach", "wave", "carry")
# Ranges of the reach keyframes (shoulder flex, abduct, twist, elbow flex; rad). "everyday" keeps to
# common reaches; "wide" spans more of the arms' range of motion (shoulder rotation, adduction
# across the body, a deep elbow bend), for poses the MLP meets in real captures and learns without
# teacher labels (``train-retargeter --unlabelled-procedural``).
ARM_RANGES = {
    "everyday": ((-0.5, 2.4), (0.0, 1.4), (-0.6, 0.6), (0.0, 1.6)),
    "wide": ((-0.5, 2.4), (-0.3, 1.6), (-1.1, 1.0), (0.0, 2.2)),
}


@dataclass
class _Pose:
    """Per-frame joint angles of one segment: (T, 3) Euler 'zyx' (twist, flex, abduct) per joint."""

    angles: dict
    yaw_rate: np.ndarray  # (T,) rad/s of the heading; the pelvis path follows from the feet

    @classmethod
    def zeros(cls, t: int) -> "_Pose":
        return cls({j: np.zeros((t, 3)) for j in BODY_JOINTS}, np.zeros(t))

    def blend(self, other: "_Pose", w: np.ndarray) -> "_Pose":
        w2 = w[:, None]
        return _Pose({j: self.angles[j] * (1 - w2) + other.angles[j] * w2 for j in BODY_JOINTS},
                     self.yaw_rate * (1 - w) + other.yaw_rate * w)


# Axis signs that turn (twist, flex, abduct) into rotations about (z, y, x) of each joint frame:
# flexing a downward limb forward is a negative rotation about y (the elbow's flexion brings the
# forearm forward too); the spine bends forward and the knee flexes the shank backward about +y.
# Abduction is about +x on the left and -x on the right.
def _set(pose: _Pose, joint: str, twist=0.0, flex=0.0, abduct=0.0, t=slice(None)) -> None:
    down = joint not in ("Pelvis", "Spine1", "Spine2", "Spine3", "Neck", "Head", "L_Knee", "R_Knee")
    side = -1.0 if joint.startswith("R_") else 1.0
    a = pose.angles[joint]
    a[t, 0] += side * np.asarray(twist)
    a[t, 1] += (-1.0 if down else 1.0) * np.asarray(flex)
    a[t, 2] += side * np.asarray(abduct)


def _lower(kind: str, t: np.ndarray, rng: np.random.Generator) -> _Pose:
    pose = _Pose.zeros(len(t))
    if kind == "idle":
        sway = 0.04 * np.sin(2 * np.pi * rng.uniform(0.15, 0.3) * t + rng.uniform(0, 6.3))
        for s in ("L", "R"):
            _set(pose, f"{s}_Hip", abduct=sway * (1 if s == "L" else -1))
        _set(pose, "Spine1", flex=0.03 * np.sin(2 * np.pi * 0.25 * t))
        return pose
    if kind == "squat":
        freq, depth = rng.uniform(0.2, 0.45), rng.uniform(0.5, 1.2)
        a = depth * 0.5 * (1 - np.cos(2 * np.pi * freq * t))  # knee half-angle-ish
        for s in ("L", "R"):
            _set(pose, f"{s}_Hip", flex=0.8 * a, abduct=0.1 * a)
            _set(pose, f"{s}_Knee", flex=1.6 * a)
            _set(pose, f"{s}_Ankle", flex=0.75 * a)  # dorsiflex keeps the foot flat
        _set(pose, "Spine1", flex=0.35 * a)
        return pose
    if kind == "pick_up":  # hip hinge: the pelvis tips forward, knees bend, the spine curls
        freq = rng.uniform(0.12, 0.3)
        a = 0.5 * (1 - np.cos(2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi)))
        tilt, knee, curl = a * rng.uniform(0.3, 1.0), a * rng.uniform(0.1, 1.6), a * rng.uniform(0.1, 0.7)
        thigh = 0.5 * knee  # thighs swing forward half as much as the knees bend
        _set(pose, "Pelvis", flex=tilt)
        for s in ("L", "R"):
            _set(pose, f"{s}_Hip", flex=tilt + thigh, abduct=0.1 * a)
            _set(pose, f"{s}_Knee", flex=knee)
            _set(pose, f"{s}_Ankle", flex=knee - thigh)  # shank pitch undone: foot flat
        for j, share in (("Spine1", 0.4), ("Spine2", 0.35), ("Spine3", 0.25)):
            _set(pose, j, flex=share * curl)
        _set(pose, "Neck", flex=-0.3 * (tilt + curl))  # keep looking ahead
        return pose
    freq = rng.uniform(0.8, 1.05)  # strides per second
    phase = 2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi)
    if kind == "sidestep":  # both legs open, the leading one lifted; then close, the trailing one lifted
        opening = np.cos(phase)  # > 0 while the abduction grows
        lead = str(rng.choice(["L", "R"]))
        width = rng.uniform(0.08, 0.16)
        for s in ("L", "R"):
            lift = _lift(opening if s == lead else -opening)
            _set(pose, f"{s}_Hip", abduct=width * (1 + np.sin(phase)), flex=0.1 + 0.3 * lift)
            _set(pose, f"{s}_Knee", flex=0.15 + 0.6 * lift)
            _set(pose, f"{s}_Ankle", flex=0.05 + 0.3 * lift)  # shank pitch undone: foot level
    if kind in ("walk", "turn"):
        # walk: the hips sweep about 0.05 rad, where the straight-ish leg (knee 0.1) is vertical,
        # so the front foot comes down level with the back one; turn: marching on the spot, each
        # thigh lifts in turn while the stance leg stays
        sweep, lift = (rng.uniform(0.3, 0.45), 0.0) if kind == "walk" else (0.0, rng.uniform(0.2, 0.4))
        for s, half in (("L", 0.0), ("R", 0.5)):
            cycle = (phase / (2 * np.pi) + half) % 1.0
            swing = _swing(cycle)
            hip = 0.05 + _stride(cycle, sweep) + lift * swing
            knee = 0.1 + (0.6 if kind == "walk" else 2 * lift) * swing
            _set(pose, f"{s}_Hip", flex=hip)
            _set(pose, f"{s}_Knee", flex=knee)
            _set(pose, f"{s}_Ankle", flex=knee - hip + 0.15 * swing)  # foot level, toes up in the swing
        pose.yaw_rate[:] = (rng.uniform(-0.3, 0.3) if kind == "walk"
                            else rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.2))
    # Natural counter-swing: each arm forward as the other side's leg is (a hip is furthest
    # forward near cycle 0.05), the elbow bending more in front, the shoulders turning with them.
    left_arm = -np.cos(phase - 0.1 * np.pi)
    _set(pose, "Spine1", twist=-0.08 * left_arm)
    for s, forward in (("L", left_arm), ("R", -left_arm)):
        _set(pose, f"{s}_Shoulder", flex=0.3 * forward, abduct=0.08)
        _set(pose, f"{s}_Elbow", flex=0.35 + 0.15 * forward)
    return pose


def _stride(cycle: np.ndarray, amp: float) -> np.ndarray:
    """Hip flexion over a stride (``cycle`` in [0, 1), 0 = the foot put down in front): in the
    stance it sweeps from ``amp`` to ``-amp`` at a steady rate, so both feet move back alike while
    both are down and the planted foot can carry the body; the swing brings it forward again, a
    cubic that leaves and arrives at the stance's rate (no velocity corner)."""
    rate = -2 * amp / STANCE
    u = (cycle - STANCE) / (1 - STANCE)
    m = rate * (1 - STANCE)  # the stance's rate per unit of swing
    swing = ((2 * u**3 - 3 * u**2 + 1) * -amp + (u**3 - 2 * u**2 + u) * m
             + (-2 * u**3 + 3 * u**2) * amp + (u**3 - u**2) * m)
    return np.where(cycle < STANCE, amp + rate * cycle, swing)


def _swing(cycle: np.ndarray) -> np.ndarray:
    """0 in the stance, a smooth bump to 1 in mid-swing: the knee's (and thigh's) lift."""
    u = np.clip((cycle - STANCE) / (1 - STANCE), 0.0, 1.0)
    return np.sin(np.pi * u) ** 2


def _lift(x: np.ndarray) -> np.ndarray:
    """The positive part of ``x``, squared: a swing that starts and ends with zero velocity (a
    plain ``clip(x, 0)`` puts a velocity corner into the knee at every lift-off and touch-down)."""
    return np.maximum(x, 0.0) ** 2


def _random_body(rng: np.random.Generator) -> np.ndarray:
    """(22, 3) rest offsets of one subject: overall size, per-bone length and shape jitter. A
    right bone is its left twin's length within ``_BONE_ASYMMETRY``: legs of unequal length would
    put the longer one's swinging foot down early, and the planted one would slide."""
    scale = rng.uniform(0.95, 1.05, len(BODY_JOINTS))
    scale[_RIGHT] = scale[_LEFT_TWIN] * (1 + rng.uniform(-_BONE_ASYMMETRY, _BONE_ASYMMETRY, len(_RIGHT)))
    offsets = REST_OFFSETS * rng.uniform(0.9, 1.1) * scale[:, None]
    for name, ranges in _SHAPE_JITTER.items():
        shift = np.array([rng.uniform(lo, hi) for lo, hi in ranges])
        if not name.startswith("L_"):
            offsets[BODY_JOINTS.index(name)] += shift
            continue
        for side, mirror in (("L_", (1.0, 1.0, 1.0)), ("R_", (1.0, -1.0, 1.0))):
            own = shift + rng.uniform(-_ASYMMETRY, _ASYMMETRY, 3)
            offsets[BODY_JOINTS.index(side + name[2:])] += own * np.array(mirror)
    return offsets


def _posture(pose: _Pose, t: np.ndarray, rng: np.random.Generator) -> _Pose:
    """Per-segment style (stance width, toe-out, soft knees, pelvis tilt and roll, lean) and slow
    torso, shoulder-girdle and head motion (twist, side bend, shrug, looking around), so the body
    is not always the same upright, square figure; legs are compensated to keep the feet flat."""
    tilt, knee, roll = rng.uniform(-0.1, 0.25), rng.uniform(0.0, 0.25), rng.uniform(-0.08, 0.08)
    # Stance width and toe-out, nearly the same on both sides: legs turned out unequally would
    # swing in planes that point the walk off its heading, and a wider leg reaches less far down.
    width, toe_out = rng.uniform(-0.08, 0.15), rng.uniform(-0.1, 0.35)
    _set(pose, "Pelvis", flex=tilt, abduct=roll)
    for s in ("L", "R"):
        level = -roll if s == "L" else roll  # the thighs undo the pelvis roll
        _set(pose, f"{s}_Hip", flex=tilt + 0.5 * knee, abduct=width + rng.uniform(-0.02, 0.02) + level,
             twist=toe_out + rng.uniform(-0.03, 0.03))
        _set(pose, f"{s}_Knee", flex=knee)
        _set(pose, f"{s}_Ankle", flex=0.5 * knee)
    _set(pose, "Spine2", flex=rng.uniform(-0.1, 0.3))
    n = max(3, int((t[-1] - t[0]) / 1.5))  # a new torso/head target every ~1.5 s
    amount = rng.uniform(0.0, 1.0)  # how much this segment moves the torso and head at all
    torso = _smooth_keys(t, amount * np.column_stack([rng.uniform(-0.7, 0.7, n), rng.uniform(-0.25, 0.25, n)]),
                         rng)
    for j, share in (("Spine1", 0.3), ("Spine2", 0.35), ("Spine3", 0.35)):
        _set(pose, j, twist=share * torso[:, 0], abduct=share * torso[:, 1])
    girdle = _smooth_keys(t, amount * np.column_stack([rng.uniform(-0.3, 0.4, (n, 2)),
                                                       rng.uniform(-0.15, 0.3, (n, 2))]), rng)
    for k, s in enumerate(("L", "R")):
        _set(pose, f"{s}_Collar", twist=girdle[:, k], abduct=girdle[:, 2 + k])  # protraction, shrug
    head = _smooth_keys(t, amount * np.column_stack([rng.uniform(-0.8, 0.8, n), rng.uniform(-0.3, 0.5, n),
                                                     rng.uniform(-0.2, 0.2, n)]), rng)
    _set(pose, "Neck", twist=head[:, 0], flex=head[:, 1], abduct=head[:, 2])
    return pose


def _smooth_keys(t: np.ndarray, keys: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Smoothstep interpolation through keyframes (K, D) -> (T, D) at jittered, even times."""
    times = np.linspace(t[0], t[-1], len(keys))
    times[1:-1] += rng.uniform(-0.3, 0.3, len(keys) - 2) * (times[1] - times[0])
    seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    u = (t - times[seg]) / np.maximum(times[seg + 1] - times[seg], 1e-9)
    u = u * u * (3 - 2 * u)
    return keys[seg] * (1 - u[:, None]) + keys[seg + 1] * u[:, None]


def _upper(kind: str, t: np.ndarray, rng: np.random.Generator, base: _Pose, arms: str) -> _Pose:
    """Arm (and spine) angles; ``natural`` keeps whatever the lower behaviour swings; ``arms``
    names the :data:`ARM_RANGES` of reaches; "wide" also lets each carrying arm leave the
    shared path by its own grip and rotation."""
    if kind == "natural":
        return base
    pose = _Pose({j: base.angles[j].copy() for j in BODY_JOINTS}, base.yaw_rate)
    for s in ("L", "R"):
        for j in (f"{s}_Shoulder", f"{s}_Elbow", f"{s}_Wrist"):
            pose.angles[j][:] = 0.0
    if kind == "arm_swing":
        freq = rng.uniform(0.3, 1.0)
        amp = rng.uniform(0.5, 1.6)
        lag = rng.choice([0.0, np.pi])
        for s, off in (("L", 0.0), ("R", lag)):
            ph = 2 * np.pi * freq * t + off
            _set(pose, f"{s}_Shoulder", flex=amp * np.sin(ph) + 0.3, abduct=0.2 + 0.2 * np.sin(ph / 2))
            _set(pose, f"{s}_Elbow", flex=0.4 + 0.3 * np.sin(ph + 0.5))
    elif kind == "reach":
        n = max(3, int((t[-1] - t[0]) / 1.2))  # a new target every ~1.2 s
        both_hands = rng.uniform() < 0.5  # bimanual: the arms reach for mirrored targets
        keys = None
        for s in ("L", "R"):
            if keys is not None and both_hands:
                keys = keys + rng.normal(0.0, 0.12, keys.shape)
            else:
                keys = np.column_stack([rng.uniform(lo, hi, n) for lo, hi in ARM_RANGES[arms]])
            keys[[0, -1]] = (0.2, 0.1, 0.0, 0.3)
            path = _smooth_keys(t, keys, rng)
            _set(pose, f"{s}_Shoulder", flex=path[:, 0], abduct=path[:, 1], twist=path[:, 2])
            _set(pose, f"{s}_Elbow", flex=path[:, 3])
        bend = _smooth_keys(t, np.r_[0.0, rng.uniform(0.0, 0.9, max(1, n - 2)), 0.0][:, None], rng)[:, 0]
        for j, share in (("Spine1", 0.4), ("Spine2", 0.35), ("Spine3", 0.25)):
            _set(pose, j, flex=share * bend)
    elif kind == "carry":  # both hands in front, as if holding a box: close in, or hugging a
        n = max(3, int((t[-1] - t[0]) / 1.5))  # wide one with the elbows out
        flex, elbow, abduct = ((0.2, 1.6), (0.2, 1.4), (-0.1, 0.8)) if rng.uniform() < 0.5 else \
            ((-0.2, 0.9), (0.9, 1.8), (0.8, 1.5))
        path = _smooth_keys(t, np.column_stack([rng.uniform(*flex, n), rng.uniform(*elbow, n),
                                                rng.uniform(*abduct, n)]), rng)
        for s in ("L", "R"):
            arm, twist = path, 0.0
            if arms == "wide":
                own = _smooth_keys(t, np.column_stack([rng.normal(0.0, 0.15, (n, 3)),
                                                       rng.uniform(-0.5, 0.5, n)]), rng)
                arm, twist = path + own[:, :3], own[:, 3]
            _set(pose, f"{s}_Shoulder", flex=arm[:, 0], abduct=arm[:, 2], twist=-0.3 * arm[:, 2] + twist)
            _set(pose, f"{s}_Elbow", flex=np.maximum(arm[:, 1], 0.0))
    else:  # wave with one hand overhead, the other hanging
        s = rng.choice(["L", "R"])
        ph = 2 * np.pi * rng.uniform(1.0, 2.0) * t
        rise = np.clip(t - t[0], 0, 0.8) / 0.8
        rise = rise * rise * (3 - 2 * rise)  # smoothstep: the arm comes to rest overhead
        _set(pose, f"{s}_Shoulder", abduct=rise * (2.2 + 0.1 * np.sin(ph)), flex=rise * 0.3)
        _set(pose, f"{s}_Elbow", flex=rise * (1.2 + 0.4 * np.sin(ph)))
        other = "R" if s == "L" else "L"
        _set(pose, f"{other}_Elbow", flex=0.2)
    return pose


# The ankles and toes (left foot, then right), and their heights above the floor when a foot is flat.
_FOOT_POINTS = [BODY_JOINTS.index(n) for n in ("L_Ankle", "L_Foot", "R_Ankle", "R_Foot")]
_CLEARANCE = np.array([ANKLE_HEIGHT, TOE_HEIGHT, ANKLE_HEIGHT, TOE_HEIGHT])


def _forward_kinematics(offsets: np.ndarray, pose: _Pose, fps: float) -> np.ndarray:
    """(T, 22, 3) global joint positions. The pelvis moves only as the feet carry it: horizontally
    so that the supporting foot stays where it was put down, vertically so that the lowest foot
    point rests on the floor (both measures soft, see :func:`_support` and :func:`_ground`)."""
    n = len(pose.yaw_rate)
    local = {j: euler_to_matrix("zyx", pose.angles[j]) for j in BODY_JOINTS}
    yaw = np.cumsum(pose.yaw_rate) / fps
    pos = np.zeros((n, len(BODY_JOINTS), 3))  # the pelvis at the origin, first
    rot = np.zeros((n, len(BODY_JOINTS), 3, 3))
    rot[:, 0] = axis_rotation("z", yaw) @ local["Pelvis"]
    for j in range(1, len(BODY_JOINTS)):
        p = SMPL_PARENTS[j]
        pos[:, j] = pos[:, p] + rot[:, p] @ offsets[j]
        rot[:, j] = rot[:, p] @ local[BODY_JOINTS[j]]
    height = pos[:, _FOOT_POINTS, 2] - _CLEARANCE  # (T, 4): each point above its flat-foot height
    weight = _support(height.reshape(n, 2, 2).min(axis=2))  # (T, foot)
    feet = pos[:, _FOOT_POINTS, :2].reshape(n, 2, 2, 2).mean(axis=2)  # (T, foot, xy): ankle-toe middle
    moves = np.diff(feet, axis=0, prepend=feet[:1])  # each foot's step relative to the pelvis
    pos[..., :2] -= np.cumsum(np.einsum("tf,tfi->ti", weight, moves), axis=0)[:, None]
    pos[..., 2] -= _ground(height)[:, None]
    return pos


def _support(foot_height: np.ndarray) -> np.ndarray:
    """(T, 2) share of the weight on each foot: all of it on a foot that is clearly the lower, a
    smooth hand-over between, so the pelvis path has no velocity corner when the support changes."""
    left = 1.0 / (1.0 + np.exp((foot_height[:, 0] - foot_height[:, 1]) / SUPPORT_SOFTNESS))
    return np.stack([left, 1.0 - left], axis=1)


def _ground(height: np.ndarray) -> np.ndarray:
    """(T,) how far to lower the body so the lowest foot point touches the floor: a soft minimum,
    which leaves the feet at most ``GROUND_SOFTNESS * ln 4`` above it (when all four points are
    level) and none below, without the velocity corner of a hard minimum where the lowest point
    changes (heel to toe, one foot to the other)."""
    low = height.min(axis=1)
    return low - GROUND_SOFTNESS * np.log(np.exp(-(height - low[:, None]) / GROUND_SOFTNESS).sum(axis=1))


def procedural_motion(duration: float = 10.0, *, fps: float = 50.0, seed: int = 0,
                      segment_seconds: tuple[float, float] = (3.0, 7.0), noise: float = 0.0,
                      lower: tuple[str, ...] = LOWER_BEHAVIOURS,
                      upper: tuple[str, ...] = UPPER_BEHAVIOURS, arms: str = "everyday") -> HumanMotion:
    """One clip of ``duration`` s: random behaviour segments on a randomly shaped body.

    ``noise`` adds i.i.d. Gaussian jitter (m) to every joint, like marker noise in mocap.
    ``arms`` ("everyday" or "wide") picks the :data:`ARM_RANGES` of the arm behaviours.
    """
    bad = [b for b in lower if b not in LOWER_BEHAVIOURS] + [b for b in upper if b not in UPPER_BEHAVIOURS]
    if bad:
        raise ValueError(f"unknown behaviour(s) {bad}; lower: {LOWER_BEHAVIOURS}, upper: {UPPER_BEHAVIOURS}")
    if arms not in ARM_RANGES:
        raise ValueError(f"arms must be one of {tuple(ARM_RANGES)}, got {arms!r}")
    if not 0 < segment_seconds[0] <= segment_seconds[1]:  # else the segment loop never advances
        raise ValueError(f"segment_seconds must be a range of positive lengths, got {segment_seconds}")
    if duration <= 0 or fps <= 0 or noise < 0:
        raise ValueError(f"need duration > 0, fps > 0, noise >= 0; got {duration}, {fps}, {noise}")
    rng = np.random.default_rng(seed)
    n = max(2, int(round(duration * fps)))
    t = np.arange(n) / fps
    offsets = _random_body(rng)
    pose, start, names = None, 0.0, []
    while start < t[-1]:
        length = rng.uniform(*segment_seconds)
        kinds = (str(rng.choice(lower)), str(rng.choice(upper)))
        seg = _upper(kinds[1], t, rng, _posture(_lower(kinds[0], t, rng), t, rng), arms)
        names.append("+".join(kinds))
        if pose is None:
            pose = seg
        else:
            w = np.clip((t - start) / BLEND, 0.0, 1.0)
            pose = pose.blend(seg, w * w * (3 - 2 * w))
        start += length
    positions = _forward_kinematics(offsets, pose, fps)
    if noise > 0:
        positions = positions + rng.normal(0.0, noise, positions.shape)
    return HumanMotion(f"procedural_{seed}_{'_'.join(names)}", fps, positions, BODY_JOINTS,
                       source=f"procedural(seed={seed})")


def procedural_dataset(num_clips: int, duration: float = 10.0, *, fps: float = 50.0,
                       seed: int = 0, noise: float = 0.0, arms: str = "everyday") -> list[HumanMotion]:
    """``num_clips`` clips with seeds ``seed, seed+1, ...`` (disjoint seeds = held-out data)."""
    return [procedural_motion(duration, fps=fps, seed=seed + k, noise=noise, arms=arms)
            for k in range(num_clips)]
