"""Robot keypoints and their human counterparts: what the IK matches and the MLP sees.

Each keypoint is a point fixed on a robot body and one canonical human joint. The set follows
H2O's correspondences (pelvis, hips, knees, ankles, shoulders = shoulder-roll links, elbows,
hands, head; ``human2humanoid scripts/data_process/grad_fit_h1_shape.py``) plus PHC's toe points
(``phc/data/cfg/robot/unitree_h1_fitting.yaml``), which fix the ankle pitch. Choices that are ours:
hips are the points where the thighs start (the hip-pitch/roll axes), hands are the centre of each
robot's hand sphere and match the human wrist (the canonical 22-joint body has no hand joint),
the head is the centre of the head sphere on the torso, and each toe point lies ~23 deg below the
ankle's forward axis, the angle of a flat human foot's ankle-to-toe line (canonical body: 0.12 m
forward, 0.055 m down; OMOMO sub3: 22 deg), so a flat human foot maps to a flat robot foot.
``parent`` builds the tree that stage 1 (segment proportions) walks.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..robots.robot import Robot


@dataclass(frozen=True)
class Keypoint:
    name: str
    human: str  # canonical SMPL joint
    body: str  # robot body the point is fixed on
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # in the body frame, m
    parent: str | None = None  # keypoint this one hangs from in the proportion tree
    optional: bool = False  # dropped when the source lacks the joint


def _table(bodies: dict, hand: tuple, toe: tuple, head: tuple) -> tuple[Keypoint, ...]:
    kp = [Keypoint("pelvis", "Pelvis", bodies["pelvis"])]
    for side, s in (("left", "L"), ("right", "R")):
        b = lambda part: bodies[part].format(side=side)
        kp += [
            Keypoint(f"{side}_hip", f"{s}_Hip", b("hip"), parent="pelvis"),
            Keypoint(f"{side}_knee", f"{s}_Knee", b("knee"), parent=f"{side}_hip"),
            Keypoint(f"{side}_ankle", f"{s}_Ankle", b("ankle"), parent=f"{side}_knee"),
            Keypoint(f"{side}_toe", f"{s}_Foot", b("ankle"), toe, parent=f"{side}_ankle", optional=True),
            Keypoint(f"{side}_shoulder", f"{s}_Shoulder", b("shoulder"), parent="pelvis"),
            Keypoint(f"{side}_elbow", f"{s}_Elbow", b("elbow"), parent=f"{side}_shoulder"),
            Keypoint(f"{side}_hand", f"{s}_Wrist", b("elbow"),
                     hand if side == "left" else (hand[0], -hand[1], hand[2]), parent=f"{side}_elbow"),
        ]
    kp.append(Keypoint("head", "Head", bodies["torso"], head, parent="pelvis"))
    return tuple(kp)


_TABLES = {
    # H1 bodies and geoms: jaeger_marl/robots/h1.py (hand sphere at (0.28, 0, -0.015) on the elbow
    # link, head sphere at (0.045, 0, 0.68) on the torso, sole 0.07 m below the ankle link).
    "h1": lambda: _table(
        dict(pelvis="pelvis", hip="{side}_hip_pitch_link", knee="{side}_knee_link",
             ankle="{side}_ankle_link", shoulder="{side}_shoulder_roll_link",
             elbow="{side}_elbow_link", torso="torso_link"),
        hand=(0.28, 0.0, -0.015), toe=(0.12, 0.0, -0.05), head=(0.045, 0.0, 0.68)),
    # H1-2: jaeger_marl/robots/h1_2.py (hand sphere at (0.28, -0.0329, -0.011), sole 0.045 m
    # below the ankle-roll link).
    "h1_2": lambda: _table(
        dict(pelvis="pelvis", hip="{side}_hip_roll_link", knee="{side}_knee_link",
             ankle="{side}_ankle_roll_link", shoulder="{side}_shoulder_roll_link",
             elbow="{side}_elbow_link", torso="torso_link"),
        hand=(0.28, -0.0329, -0.011), toe=(0.10, 0.0, -0.042), head=(0.045, 0.0, 0.68)),
}


def robot_keypoints(robot: Robot) -> tuple[Keypoint, ...]:
    """The keypoint table of a built-in robot (pass your own tuple for other robots)."""
    if robot.name not in _TABLES:
        raise ValueError(f"no keypoint table for robot {robot.name!r} (have {sorted(_TABLES)}); "
                         f"pass keypoints=(Keypoint(...), ...) for it")
    return _TABLES[robot.name]()


def usable_keypoints(keypoints: tuple[Keypoint, ...], joint_names, source: str) -> tuple[Keypoint, ...]:
    """The keypoints a motion with ``joint_names`` can drive; missing required joints raise."""
    missing = [k.human for k in keypoints if not k.optional and k.human not in joint_names]
    if missing:
        raise ValueError(f"{source}: motion lacks joints {missing} needed for retargeting "
                         f"(map them with a joint mapping)")
    return tuple(k for k in keypoints if k.human in joint_names)
