"""Left-right mirror symmetry of the robots, used to double the MLP's training pairs for free.

H1 and H1-2 are mirror-symmetric about their sagittal (x-z) plane, so the mirror image of a
retargeted frame is another exact teacher pair: mirrored human keypoints map to mirrored joint
angles. Symmetry augmentation is standard practice for humanoid policies; here it matters because
real motion is rarely as symmetric as a procedural body's, and an asymmetric pose seen on one side
is then also seen on the other.

Mirroring reflects y (``REFLECT``), swaps every ``left_*`` keypoint and joint with its ``right_*``
partner, and flips the sign of the joints whose axes do not survive the reflection (rolls and
yaws). Those signs are not read from joint names: :func:`joint_mirror` finds them from the
robot's own kinematics and refuses a robot that is not symmetric.
"""

from __future__ import annotations

import numpy as np

from ..robots.robot import Robot
from .keypoints import Keypoint
from .poses import MjPoser
from .scaling import UPRIGHT

REFLECT = np.array([1.0, -1.0, 1.0])  # the mirror: y -> -y
_PROBE = 0.3  # rad, the test angle each joint is turned by to find its mirror sign


def partner_index(names: tuple[str, ...] | list[str]) -> np.ndarray:
    """(n,) index of each name's mirror partner: ``left_x`` <-> ``right_x``, others themselves."""
    swap = {"left": "right", "right": "left"}
    out = []
    for name in names:
        side, _, rest = name.partition("_")
        other = f"{swap[side]}_{rest}" if side in swap else name
        if other not in names:
            raise ValueError(f"{name!r} has no mirror partner {other!r}")
        out.append(list(names).index(other))
    return np.array(out)


def mirror_points(points: np.ndarray, keypoints: tuple[Keypoint, ...]) -> np.ndarray:
    """(..., K, 3) keypoint positions mirrored: partners swapped, y reflected."""
    return points[..., partner_index([k.name for k in keypoints]), :] * REFLECT


def joint_mirror(robot: Robot, keypoints: tuple[Keypoint, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(partner, sign) with mirrored joint angles ``sign * q[partner]``.

    Each joint is turned by a small angle at the zero pose; the mirror image of the resulting
    keypoints must be what turning its partner by +/- that angle gives. ValueError if a joint
    moves no keypoint (its sign cannot be told), if neither sign reproduces it (the robot or the
    keypoints are not mirror-symmetric), or if a joint's limits are not its partner's mirrored
    (a mirrored pose could then leave them).
    """
    poser, n = MjPoser(robot), robot.num_dof
    partner = partner_index(robot.joint_names)
    at = lambda q: poser.keypoints(keypoints, np.zeros((1, 3)), UPRIGHT, q[None])[0]
    sign, rest = np.zeros(n), at(np.zeros(n))
    for j in range(n):
        turned = np.zeros(n)
        turned[j] = _PROBE
        if np.allclose(at(turned), rest, atol=1e-6):  # both signs would "match": none can be told
            raise ValueError(f"{robot.name}: joint {robot.joint_names[j]!r} moves none of the keypoints "
                             f"{[k.name for k in keypoints]}, so its mirror sign cannot be found; "
                             "mirror with keypoints that it moves (e.g. the optional toes)")
        want = mirror_points(at(turned), keypoints)
        for s in (1.0, -1.0):
            probe = np.zeros(n)
            probe[partner[j]] = s * _PROBE
            if np.allclose(at(probe), want, atol=1e-6):
                sign[j] = s
                break
        else:
            raise ValueError(f"{robot.name}: joint {robot.joint_names[j]!r} has no mirror image in "
                             f"{robot.joint_names[partner[j]]!r}; the robot is not mirror-symmetric")
    low, high = robot.joint_range.T
    mirrored = np.where(sign[:, None] > 0, robot.joint_range[partner], -robot.joint_range[partner][:, ::-1])
    for j in np.flatnonzero(~np.isclose(mirrored, robot.joint_range, rtol=0.0, atol=1e-9).all(axis=1)):
        raise ValueError(f"{robot.name}: the limits of {robot.joint_names[j]!r} [{low[j]}, {high[j]}] are not "
                         f"those of {robot.joint_names[partner[j]]!r} mirrored ({mirrored[j].tolist()})")
    return partner, sign
