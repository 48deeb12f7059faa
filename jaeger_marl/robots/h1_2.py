"""Unitree H1-2 in JAEGER's 21-DoF configuration (legs 6+6, torso 1, arms 4+4).

Kinematics and inertials: Unitree ``unitree_mujoco/unitree_robots/h1_2/h1_2_handless.xml`` (BSD-3),
whose knee range (-0.12, 2.19) we keep. The wrist roll/pitch/yaw links are fixed, as in
unitree_rl_gym's 21-DoF H1-2 ("we fix all the joints in the hands, wrists and the elbow roll
joints"), and their mass is lumped onto the elbow link. PD gains: unitree_rl_gym ``h1_2_config.py``
@30dcc48 (the 21-DoF task). Leg default angles: unitree_rl_gym H1-2 config @bd00c6a and
``deploy_mujoco/configs/h1_2.yaml``; dt x decimation: @bd00c6a (the deploy config uses 0.002 x 10).
Collision primitives are ours (the references use meshes); the foot footprint follows
``h1_2_simplified.urdf``. See docs/robots.md.
"""

from __future__ import annotations

from .table import Body, Geom, Inertial, Joint, RobotTable, lump, mirror

_FOOT = (  # heel and toe lines, sole 0.045 m below the ankle-roll axis, x in [-0.08, 0.17]
    Geom("capsule", (0.01,), fromto=(-0.07, -0.035, -0.035, -0.07, 0.035, -0.035)),
    Geom("capsule", (0.01,), fromto=(0.16, -0.03, -0.035, 0.16, 0.03, -0.035)),
)

_LEFT_LEG = Body(
    "left_hip_yaw_link",
    pos=(0, 0.0875, -0.1632),
    inertial=Inertial(2.829, (0, -0.026197, 0.006647), (0.00574303, 0.00455361, 0.00349461),
                      (0.704899, -0.0553755, 0.0548434, 0.705013)),
    joint=Joint("left_hip_yaw_joint", (0, 0, 1), (-0.43, 0.43), 200, 23, kp=200, kd=5),
    children=(Body(
        "left_hip_pitch_link",
        pos=(0, 0.0755, 0),
        inertial=Inertial(2.92, (-0.00781, -0.004724, -6.3e-05), (0.00560661, 0.00445055, 0.00385068),
                          (0.701575, 0.711394, 0.0330266, 0.0249149)),
        joint=Joint("left_hip_pitch_joint", (0, 1, 0), (-3.14, 2.5), 200, 23, kp=200, kd=5, default=-0.16),
        children=(Body(
            "left_hip_roll_link",
            pos=(0, 0, 0),
            inertial=Inertial(4.962, (0.004171, -0.008576, -0.194509), (0.0480229, 0.0462788, 0.00887409),
                              (0.634842, 0.0146079, 0.0074063, 0.772469)),
            joint=Joint("left_hip_roll_joint", (1, 0, 0), (-0.43, 3.14), 200, 23, kp=200, kd=5),
            geoms=(Geom("capsule", (0.05,), fromto=(0, 0, -0.05, 0, 0, -0.33)),),
            children=(Body(
                "left_knee_link",
                pos=(0, 0, -0.4),
                inertial=Inertial(3.839, (0.000179, 0.000121, -0.168936), (0.0391044, 0.038959, 0.00501125),
                                  (0.416585, 0.0104983, 0.00514003, 0.909021)),
                joint=Joint("left_knee_joint", (0, 1, 0), (-0.12, 2.19), 300, 14, kp=300, kd=7.5,
                            default=0.36),
                geoms=(Geom("cylinder", (0.04, 0.1), pos=(0, 0, -0.2)),),
                children=(Body(
                    "left_ankle_pitch_link",
                    pos=(0, 0, -0.4),
                    inertial=Inertial(0.102, (-0.000294, 0, -0.010794), (2.39454e-05, 2.1837e-05, 1.34126e-05),
                                      (0.999984, 0, -0.00574445, 0)),
                    joint=Joint("left_ankle_pitch_joint", (0, 1, 0), (-0.897334, 0.523598), 60, 9,
                                kp=60, kd=1.0, default=-0.2),
                    children=(Body(
                        "left_ankle_roll_link",
                        pos=(0, 0, -0.02),
                        inertial=Inertial(0.747, (0.029589, 0, -0.015973),
                                          (0.00359178, 0.00343534, 0.000640307), (0, 0.725858, 0, 0.687845)),
                        joint=Joint("left_ankle_roll_joint", (1, 0, 0), (-0.261799, 0.261799), 40, 9,
                                    kp=40, kd=0.3),
                        geoms=_FOOT,
                    ),),
                ),),
            ),),
        ),),
    ),),
)

# Wrist roll -> pitch -> yaw, welded at zero angles; origins in the elbow frame.
_ELBOW = Inertial(0.691, (0.077092, -0.028751, -0.009714), (0.000942091, 0.000905273, 0.00023025),
                  (0.544921, 0.610781, 0.423352, 0.388305))
_WRIST_CHAIN = (
    ((0.121, -0.0329, -0.011), Inertial(0.683, (0.035281, -0.00232, 0.000337),
                                        (0.00034681, 0.000328248, 0.000294628),
                                        (0.334998, 0.622198, -0.240131, 0.66557))),
    ((0.208, -0.0329, -0.011), Inertial(0.484, (0.020395, 3.6e-05, -0.002973),
                                        (7.25675e-05, 7.00325e-05, 6.9381e-05),
                                        (0.915893, -0.228405, -0.327262, -0.0432527))),
    ((0.228, -0.0329, -0.011), Inertial(0.124, (0.027967, 9.6e-05, 0.000739),
                                        (0.000169999, 0.000137463, 8.46436e-05),
                                        (0.704961, -0.0198461, -0.019614, 0.708697))),
)

_LEFT_ARM = Body(
    "left_shoulder_pitch_link",
    pos=(0, 0.14806, 0.42333),
    quat=(0.991445, 0.130526, 0, 0),
    inertial=Inertial(1.327, (0.003053, 0.06042, -0.0059), (0.000588757, 0.00053309, 0.000393023),
                      (0.761799, 0.645681, -0.0378496, -0.0363943)),
    joint=Joint("left_shoulder_pitch_joint", (0, 1, 0), (-3.14, 1.57), 40, 9, kp=80, kd=2),
    children=(Body(
        "left_shoulder_roll_link",
        pos=(0.0342, 0.061999, -0.0060011),
        quat=(0.991445, -0.130526, 0, 0),
        inertial=Inertial(1.393, (-0.030932, -1e-06, -0.10609), (0.00200869, 0.00193464, 0.000449847),
                          (0.986055, 0.000456937, 0.166408, 0.00213553)),
        joint=Joint("left_shoulder_roll_joint", (1, 0, 0), (-0.38, 3.4), 40, 9, kp=80, kd=2),
        children=(Body(
            "left_shoulder_yaw_link",
            pos=(-0.0342, 0, -0.1456),
            inertial=Inertial(1.505, (0.004583, 0.001128, -0.001128), (0.00431782, 0.00420697, 0.000645658),
                              (0.663644, -0.0108866, -0.0267235, 0.747492)),
            joint=Joint("left_shoulder_yaw_joint", (0, 0, 1), (-2.66, 3.01), 18, 20, kp=40, kd=1),
            geoms=(Geom("capsule", (0.035,), fromto=(0, 0, 0.05, 0, 0, -0.17)),),
            children=(Body(
                "left_elbow_link",
                pos=(0.006, 0.0329, -0.182),
                inertial=lump(_ELBOW, _WRIST_CHAIN),
                joint=Joint("left_elbow_joint", (0, 1, 0), (-0.95, 3.18), 18, 20, kp=60, kd=1),
                geoms=(Geom("capsule", (0.03,), fromto=(0.02, 0, -0.005, 0.23, -0.0329, -0.011)),
                       Geom("sphere", (0.04,), pos=(0.28, -0.0329, -0.011))),
            ),),
        ),),
    ),),
)

_TORSO = Body(
    "torso_link",
    pos=(0, 0, 0),
    inertial=Inertial(17.789, (0.000489, 0.002797, 0.20484), (0.487315, 0.409628, 0.127837),
                      (0.999989, -0.00130808, -0.00282289, -0.00349105)),
    joint=Joint("torso_joint", (0, 0, 1), (-2.35, 2.35), 200, 23, kp=600, kd=15),
    geoms=(Geom("sphere", (0.073,), pos=(0.045, 0, 0.68)),
           Geom("box", (0.07, 0.1, 0.22), pos=(0, 0, 0.25))),
    children=(_LEFT_ARM, mirror(_LEFT_ARM)),
)

H1_2 = RobotTable(
    name="h1_2",
    root=Body(
        "pelvis",
        pos=(0, 0, 0),
        inertial=Inertial(5.983, (-0.0004, 3.7e-05, -0.046864), (0.0531565, 0.0491678, 0.00902583),
                          (0.497097, 0.496809, -0.503132, 0.502925)),
        geoms=(Geom("sphere", (0.05,)),),
        children=(_LEFT_LEG, mirror(_LEFT_LEG), _TORSO),
    ),
    base_height=1.015,
    feet=("left_ankle_roll_link", "right_ankle_roll_link"),
    sole_offset=(0.045, 0.0, -0.045),
    imu_pos=(0.0, 0.0, 0.0),
    lower=tuple(f"{side}_{j}_joint" for side in ("left", "right")
                for j in ("hip_yaw", "hip_pitch", "hip_roll", "knee", "ankle_pitch", "ankle_roll")),
    upper=("torso_joint",) + tuple(f"{side}_{j}_joint" for side in ("left", "right")
                                   for j in ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow")),
    sim_dt=0.0025,
    decimation=8,
    action_scale=0.25,
    joint_damping=1.0,
    joint_armature=0.1,
    joint_frictionloss=0.2,
    sources={
        "kinematics, inertials": "unitree_mujoco unitree_robots/h1_2/h1_2_handless.xml (BSD-3)",
        "fixed wrists (21 DoF)": "unitree_rl_gym legged_gym/envs/h1_2/README.md",
        "velocity limits": "unitree_rl_gym resources/robots/h1_2/h1_2_simplified.urdf",
        "PD gains": "unitree_rl_gym legged_gym/envs/h1_2/h1_2_config.py @30dcc48 (21 DoF)",
        "leg default pose": "unitree_rl_gym h1_2_config.py @bd00c6a, deploy/deploy_mujoco/configs/h1_2.yaml",
        "dt x decimation": "unitree_rl_gym h1_2_config.py @bd00c6a",
        "foot footprint": "unitree_rl_gym h1_2_simplified.urdf (cylinders at z=-0.04)",
    },
)
