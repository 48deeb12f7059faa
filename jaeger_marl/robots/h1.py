"""Unitree H1, 19 DoF (legs 5+5, torso 1, arms 4+4).

Kinematics, inertials and collision primitives: MuJoCo Menagerie ``unitree_h1/h1.xml`` (BSD-3).
Velocity limits: unitree_rl_gym ``h1.urdf``. PD gains: the 19-DoF whole-body set of
human2humanoid / HumanoidVerse (``h1_teleop_config.py``, ``config/robot/h1/h1.yaml``).
Default pose and standing height: the Menagerie ``home`` keyframe. See docs/robots.md.
"""

from __future__ import annotations

from .table import Body, Geom, Inertial, Joint, RobotTable, mirror

_FOOT = (
    Geom("capsule", (0.014,), fromto=(-0.035, 0, -0.056, 0.02, 0, -0.045)),
    Geom("capsule", (0.014,), fromto=(0.02, 0, -0.045, 0.115, 0, -0.056)),
    Geom("capsule", (0.014,), fromto=(0.14, -0.03, -0.056, 0.14, 0.03, -0.056)),
)

_LEFT_LEG = Body(
    "left_hip_yaw_link",
    pos=(0, 0.0875, -0.1742),
    inertial=Inertial(2.244, (-0.04923, 0.0001, 0.0072), (0.00304494, 0.00296885, 0.00189201),
                      (0.69699, 0.219193, 0.233287, 0.641667)),
    joint=Joint("left_hip_yaw", (0, 0, 1), (-0.43, 0.43), 200, 23, kp=200, kd=5),
    children=(Body(
        "left_hip_roll_link",
        pos=(0.039468, 0, 0),
        inertial=Inertial(2.232, (-0.0058, -0.00319, -9e-05), (0.00243264, 0.00225325, 0.00205492),
                          (0.0438242, 0.70721, -0.0729075, 0.701867)),
        joint=Joint("left_hip_roll", (1, 0, 0), (-0.43, 0.43), 200, 23, kp=200, kd=5),
        children=(Body(
            "left_hip_pitch_link",
            pos=(0, 0.11536, 0),
            inertial=Inertial(4.152, (0.00746, -0.02346, -0.08193), (0.0829503, 0.0821457, 0.00510909),
                              (0.979828, 0.0513522, -0.0169854, -0.192382)),
            joint=Joint("left_hip_pitch", (0, 1, 0), (-1.57, 1.57), 200, 23, kp=200, kd=5, default=-0.4),
            geoms=(Geom("capsule", (0.03,), fromto=(0.02, 0, -0.4, 0.02, 0, 0.02)),),
            children=(Body(
                "left_knee_link",
                pos=(0, 0, -0.4),
                inertial=Inertial(1.721, (-0.00136, -0.00512, -0.1384), (0.0125237, 0.0123104, 0.0019428),
                                  (0.626132, -0.034227, -0.0416277, 0.777852)),
                joint=Joint("left_knee", (0, 1, 0), (-0.26, 2.05), 300, 14, kp=300, kd=6, default=0.8),
                geoms=(Geom("capsule", (0.025,), fromto=(0.02, 0, -0.4, 0.02, 0, 0)),
                       Geom("sphere", (0.05,), pos=(0, 0, -0.115))),
                children=(Body(
                    "left_ankle_link",
                    pos=(0, 0, -0.4),
                    inertial=Inertial(0.446, (0.06722, 0.00015, -0.04497),
                                      (0.00220848, 0.00218961, 0.000214202),
                                      (0.489101, 0.503197, 0.565782, 0.432972)),
                    joint=Joint("left_ankle", (0, 1, 0), (-0.87, 0.52), 40, 9, kp=40, kd=2, default=-0.4),
                    geoms=_FOOT,
                ),),
            ),),
        ),),
    ),),
)

_LEFT_ARM = Body(
    "left_shoulder_pitch_link",
    pos=(0.0055, 0.15535, 0.42999),
    quat=(0.976296, 0.216438, 0, 0),
    inertial=Inertial(1.033, (0.005045, 0.053657, -0.015715), (0.00129936, 0.000987113, 0.000858198),
                      (0.814858, 0.579236, -0.0201072, -0.00936488)),
    joint=Joint("left_shoulder_pitch", (0, 1, 0), (-2.87, 2.87), 40, 9, kp=100, kd=2),
    children=(Body(
        "left_shoulder_roll_link",
        pos=(-0.0055, 0.0565, -0.0165),
        quat=(0.976296, -0.216438, 0, 0),
        inertial=Inertial(0.793, (0.000679, 0.00115, -0.094076), (0.00170388, 0.00158256, 0.00100336),
                          (0.732491, 0.00917179, 0.0766656, 0.676384)),
        joint=Joint("left_shoulder_roll", (1, 0, 0), (-0.34, 3.11), 40, 9, kp=100, kd=2),
        children=(Body(
            "left_shoulder_yaw_link",
            pos=(0, 0, -0.1343),
            inertial=Inertial(0.839, (0.01365, 0.002767, -0.16266), (0.00408038, 0.00370367, 0.000622687),
                              (0.703042, -0.0331229, -0.0473362, 0.708798)),
            joint=Joint("left_shoulder_yaw", (0, 0, 1), (-1.3, 4.45), 18, 20, kp=100, kd=2),
            geoms=(Geom("capsule", (0.03,), fromto=(0, 0, 0.15, 0, 0, -0.2)),),
            children=(Body(
                "left_elbow_link",
                pos=(0.0185, 0, -0.198),
                inertial=Inertial(0.669, (0.15908, -0.000144, -0.015776), (0.00601829, 0.00600579, 0.000408305),
                                  (0.0765232, 0.720327, 0.0853116, 0.684102)),
                joint=Joint("left_elbow", (0, 1, 0), (-1.25, 2.61), 18, 20, kp=100, kd=2),
                geoms=(Geom("capsule", (0.025,), fromto=(0, 0, 0, 0.28, 0, -0.015)),
                       Geom("sphere", (0.033,), pos=(0.28, 0, -0.015))),
            ),),
        ),),
    ),),
)

_TORSO = Body(
    "torso_link",
    pos=(0, 0, 0),
    inertial=Inertial(17.789, (0.000489, 0.002797, 0.20484), (0.487315, 0.409628, 0.127837),
                      (0.999989, -0.00130808, -0.00282289, -0.00349105)),
    joint=Joint("torso", (0, 0, 1), (-2.35, 2.35), 200, 23, kp=300, kd=6),
    geoms=(Geom("sphere", (0.073,), pos=(0.045, 0, 0.68)),
           Geom("box", (0.07, 0.1, 0.22), pos=(0, 0, 0.25)),
           Geom("capsule", (0.05,), fromto=(0, -0.1, -0.05, 0, 0.1, -0.05))),
    children=(_LEFT_ARM, mirror(_LEFT_ARM)),
)

H1 = RobotTable(
    name="h1",
    root=Body(
        "pelvis",
        pos=(0, 0, 0),
        inertial=Inertial(5.39, (-0.0002, 4e-05, -0.04522), (0.0490211, 0.0445821, 0.00824619),
                          (0.498303, 0.499454, -0.500496, 0.501741)),
        children=(_LEFT_LEG, mirror(_LEFT_LEG), _TORSO),
    ),
    base_height=0.98,
    feet=("left_ankle_link", "right_ankle_link"),
    sole_offset=(0.05, 0.0, -0.07),
    imu_pos=(0.0, 0.0, 0.0),
    lower=("left_hip_yaw", "left_hip_roll", "left_hip_pitch", "left_knee", "left_ankle",
           "right_hip_yaw", "right_hip_roll", "right_hip_pitch", "right_knee", "right_ankle"),
    upper=("torso", "left_shoulder_pitch", "left_shoulder_roll", "left_shoulder_yaw", "left_elbow",
           "right_shoulder_pitch", "right_shoulder_roll", "right_shoulder_yaw", "right_elbow"),
    sim_dt=0.005,
    decimation=4,
    action_scale=0.25,
    joint_damping=1.0,
    joint_armature=0.1,
    sources={
        "kinematics, inertials, collision": "mujoco_menagerie unitree_h1/h1.xml (BSD-3)",
        "velocity limits": "unitree_rl_gym resources/robots/h1/urdf/h1.urdf",
        "PD gains": "human2humanoid h1_teleop_config.py / HumanoidVerse config/robot/h1/h1.yaml",
        "default pose, base height": "mujoco_menagerie unitree_h1/scene.xml keyframe 'home'",
        "dt x decimation, action scale": "unitree_rl_gym legged_robot_config.py / h1_config.py",
    },
)
