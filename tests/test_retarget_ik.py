"""The IK teacher: recovers known poses, respects limits, puts the feet on the ground; the
direct-copy baseline; the whole pipeline with curation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from jaeger_marl.motion.direct_copy import DirectCopy
from jaeger_marl.motion.grounding import CONTACT_TOLERANCE, FootGeometry, ground_contact_fix, human_foot_clearance
from jaeger_marl.motion.human import HumanMotion
from jaeger_marl.motion.ik import IKConfig, KeypointModel, solve_ik
from jaeger_marl.motion.keypoints import robot_keypoints
from jaeger_marl.motion.poses import MjPoser
from jaeger_marl.motion.retarget import IKMethod, Retargeter, build_library
from jaeger_marl.motion.rotations import axis_rotation, matrix_to_quat
from jaeger_marl.motion.scaling import robot_rest_keypoints
from jaeger_marl.motion.sources.procedural import procedural_motion
from jaeger_marl.robots import get_robot
from motion_fixtures import one_torch_thread  # noqa: F401  (autouse fixture)

FAST = IKConfig(iterations=150, learning_rate=0.05)


def _known_poses(robot, n, seed, spread=0.35):
    """Joint angles near the default pose (well inside the limits) and a yawed, shifted root."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.joint_range.T
    q = np.clip(robot.default_pose + rng.uniform(-spread, spread, (n, robot.num_dof)), lo + 0.05, hi - 0.05)
    yaw = rng.uniform(-np.pi, np.pi, n)
    root_rot = axis_rotation("z", yaw) @ axis_rotation("y", rng.uniform(-0.15, 0.15, n))
    root_pos = np.column_stack([rng.uniform(-2, 2, (n, 2)), np.full(n, 0.95)])
    return q, root_pos, root_rot


@pytest.mark.parametrize("name", ["h1", "h1_2"])
def test_ik_recovers_poses_from_our_own_fk(name):
    robot = get_robot(name)
    torch.manual_seed(0)
    kps = robot_keypoints(robot)
    q, root_pos, root_rot = _known_poses(robot, 12, seed=4)
    targets = MjPoser(robot).keypoints(kps, root_pos, matrix_to_quat(root_rot), q)
    model = KeypointModel(robot, kps)
    got = solve_ik(model, targets, kps, IKConfig(iterations=300, posture=0.0))
    error = MjPoser(robot).keypoint_error(kps, got, targets)
    assert error.max() < 0.01, error  # m, every frame
    # joints that keypoints pin down (knees, elbows) come back too
    pinned = [k for k, n in enumerate(robot.joint_names) if "knee" in n or "elbow" in n]
    assert np.abs(got.dof_pos[:, pinned] - q[:, pinned]).max() < 0.1
    np.testing.assert_allclose(got.root_pos, root_pos, atol=0.02)


def test_ik_keeps_joints_within_limits():
    robot = get_robot("h1")
    kps = robot_keypoints(robot)
    q, root_pos, root_rot = _known_poses(robot, 6, seed=5)
    targets = MjPoser(robot).keypoints(kps, root_pos, matrix_to_quat(root_rot), q)
    names = [k.name for k in kps]
    for side in ("left", "right"):  # hands far above the head: out of reach within the limits
        targets[:, names.index(f"{side}_hand")] += [0.0, 0.0, 1.5]
        targets[:, names.index(f"{side}_knee")] += [0.6, 0.0, 0.3]
    got = solve_ik(KeypointModel(robot, kps), targets, kps, FAST)
    lo, hi = robot.joint_range.T
    assert (got.dof_pos >= lo - 1e-6).all() and (got.dof_pos <= hi + 1e-6).all()
    at_limit = np.isclose(got.dof_pos, lo, atol=1e-4) | np.isclose(got.dof_pos, hi, atol=1e-4)
    assert at_limit.any(axis=1).all()  # every frame's solution is held by a limit somewhere
    # knees pulled 0.6 m forward: the ankles pitch up onto their upper limit in most frames
    ankles = [robot.joint_names.index(f"{side}_ankle") for side in ("left", "right")]
    assert (np.isclose(got.dof_pos[:, ankles], hi[ankles], atol=1e-4).sum(axis=0) >= 4).all()


def test_smoothness_term_reduces_frame_to_frame_jitter():
    robot = get_robot("h1")
    kps = robot_keypoints(robot)
    q, root_pos, root_rot = _known_poses(robot, 1, seed=6)
    base = MjPoser(robot).keypoints(kps, root_pos, matrix_to_quat(root_rot), q)
    noisy = base + np.random.default_rng(0).normal(0, 0.01, (40,) + base.shape[1:])  # 40 jittery frames
    model = KeypointModel(robot, kps)
    rough = solve_ik(model, noisy, kps, FAST)
    smooth = solve_ik(model, noisy, kps, IKConfig(iterations=150, smoothness=10.0))
    d2 = lambda p: np.sqrt((np.diff(p.dof_pos, 2, axis=0) ** 2).mean())
    assert d2(smooth) < 0.5 * d2(rough)
    with pytest.raises(ValueError, match="iterations >= 1"):
        IKConfig(iterations=0)
    # NaN would pass a "< 0" test and come back as all-NaN poses
    for bad, match in (({"smoothness": float("nan")}, "weights must be finite and >= 0"),
                       ({"posture": float("inf")}, "weights must be finite and >= 0"),
                       ({"learning_rate": float("inf")}, "finite learning_rate > 0"),
                       ({"final_lr_fraction": float("nan")}, r"final_lr_fraction in \[0, 1\]")):
        with pytest.raises(ValueError, match=match):
            IKConfig(**bad)
    assert IKConfig(final_lr_fraction=0.0).final_lr_fraction == 0.0  # a decay to zero is valid


@pytest.fixture(scope="module")
def squat_walk():
    return procedural_motion(3.0, seed=8, lower=("walk", "squat"))


def test_pipeline_puts_feet_on_the_ground(squat_walk):
    robot = get_robot("h1")
    retargeter = Retargeter(robot, IKMethod(robot, config=IKConfig(iterations=60)), robot_criteria=None)
    (clip,) = retargeter.retarget(squat_walk)
    c = clip.clip
    assert c.fps == 50.0 and c.dof_pos.shape == (150, robot.num_dof)
    # the procedural human always has a foot planted: no floating, no penetration, every frame
    np.testing.assert_allclose(_floor_clearance(robot, c.root_pos, c.root_quat, c.dof_pos), 0.0, atol=1e-6)
    lo, hi = robot.joint_range.T
    assert ((c.dof_pos >= lo - 1e-6) & (c.dof_pos <= hi + 1e-6)).all()
    assert clip.keypoint_error.mean() < 0.08
    np.testing.assert_allclose(np.linalg.norm(c.root_quat, axis=1), 1.0, atol=1e-9)
    library = build_library(robot, [clip, clip])
    assert library.names == (c.name, c.name + "~1")
    named_like_a_copy = dataclasses.replace(clip, clip=dataclasses.replace(c, name=c.name + "~1"))
    library = build_library(robot, [clip, clip, named_like_a_copy])  # "~1" is taken: no duplicate
    assert library.names == (c.name, c.name + "~1", c.name + "~1~1")
    assert np.isfinite(library.yaw_rate).all()


def _floor_clearance(robot, root_pos, root_quat, dof_pos):
    """(T,) MuJoCo's own signed distance from the feet's collision geoms to the scene's floor:
    a measure of the ground fix that shares nothing with FootGeometry's formulas."""
    import mujoco

    from jaeger_marl.sim.scene import GROUND, build_scene

    model = build_scene(robot, "flat")
    data = mujoco.MjData(model)
    feet = [g for g in range(model.ngeom) if model.body(model.geom_bodyid[g]).name in robot.feet]
    floor = model.geom(GROUND).id
    out = np.empty(len(dof_pos))
    for t in range(len(dof_pos)):
        data.qpos[:3], data.qpos[3:7], data.qpos[7:] = root_pos[t], root_quat[t], dof_pos[t]
        mujoco.mj_kinematics(model, data)
        out[t] = min(mujoco.mj_geomDistance(model, data, g, floor, 2.0, None) for g in feet)
    return out


def test_ground_fix_as_mujocos_collision_measures_it_and_a_jump_lifts_smoothly():
    robot = get_robot("h1")
    q, root_pos, root_rot = _known_poses(robot, 8, seed=11)
    quat = matrix_to_quat(root_rot)
    # a jump: both human feet leave the floor for frames 3-5, by 2, 6 and 10 cm (above the 3 cm
    # tolerance only in the last two); the clearance is the lift above the tolerance, scaled
    foot_z = np.array([0.0, 0.0, 0.0, 0.02, 0.06, 0.10, 0.0, 0.0])
    pos = np.zeros((8, 2, 3))
    pos[:, :, 2] = 0.08 + foot_z[:, None]
    human = HumanMotion("jump", 50.0, pos, ("L_Ankle", "R_Ankle"))
    clearance = human_foot_clearance(human, scale=0.9)
    np.testing.assert_allclose(clearance, 0.9 * np.maximum(foot_z - CONTACT_TOLERANCE, 0.0), atol=1e-12)
    fixed = ground_contact_fix(FootGeometry(robot), root_pos, quat, q, clearance)
    np.testing.assert_allclose(_floor_clearance(robot, fixed, quat, q), clearance, atol=1e-6)
    np.testing.assert_array_equal(fixed[:, :2], root_pos[:, :2])  # a vertical shift only


def test_direct_copy_is_identity_at_rest_and_worse_than_ik(squat_walk):
    robot = get_robot("h1")
    kps = robot_keypoints(robot)
    rest = robot_rest_keypoints(robot, kps)[None]
    angles = DirectCopy(robot).joint_angles(rest, kps)
    arms_legs = [k for k, n in enumerate(robot.joint_names) if "ankle" not in n and "elbow" not in n]
    np.testing.assert_allclose(angles[0, arms_legs], 0.0, atol=0.06)  # zero pose -> ~zero angles
    errors = {}
    for name, method in (("direct", DirectCopy(robot)), ("ik", IKMethod(robot, config=IKConfig(iterations=100)))):
        out = Retargeter(robot, method, human_criteria=None, robot_criteria=None).retarget(squat_walk)
        errors[name] = np.concatenate([c.keypoint_error for c in out]).mean()
    assert errors["ik"] < 0.7 * errors["direct"], errors


def test_pipeline_reports_missing_joints(squat_walk):
    robot = get_robot("h1")
    keep = [n for n in squat_walk.joint_names if n != "Head"]
    motion = HumanMotion("headless", 50.0, squat_walk.positions[:, [squat_walk.index(n) for n in keep]],
                         tuple(keep), source="headless.npz")
    with pytest.raises(ValueError, match=r"headless\.npz.*Head"):
        Retargeter(robot, DirectCopy(robot)).retarget(motion)
    with pytest.raises(ValueError, match="this Retargeter has no method"):  # stage 1 only
        Retargeter(robot, None).retarget(squat_walk)


def test_direct_copy_follows_a_joint_axis_that_points_the_other_way(squat_walk):
    """A knee about -y turns by minus the angle about +y: its copied angle comes out negated (its
    limits read negated), every other joint as before."""
    from jaeger_marl.motion.scaling import fit_skeleton

    robot = get_robot("h1")
    knee = robot.joint_names.index("left_knee")

    def flipped_knee():
        spec = robot.spec()
        joint = spec.joint("left_knee")
        low, high = joint.range
        joint.axis, joint.range = [0.0, -1.0, 0.0], [-high, -low]
        return spec

    pose = robot.default_pose.copy()
    pose[knee] *= -1
    flipped = dataclasses.replace(robot, name="h1_flipped_knee", spec_factory=flipped_knee, default_pose=pose)
    kps = robot_keypoints(robot)
    targets = fit_skeleton(robot, squat_walk, kps).targets(squat_walk)
    q, q_flipped = DirectCopy(robot).joint_angles(targets, kps), DirectCopy(flipped).joint_angles(targets, kps)
    assert np.ptp(q[:, knee]) > 0.3  # the squat bends it
    np.testing.assert_allclose(q_flipped[:, knee], -q[:, knee], atol=1e-9)
    others = [j for j in range(robot.num_dof) if j != knee]
    np.testing.assert_allclose(q_flipped[:, others], q[:, others], atol=1e-9)


def test_library_derives_root_velocities():
    from jaeger_marl.task.motion_library import Clip, MotionLibrary

    t = np.arange(100) / 50.0
    rot = axis_rotation("z", 0.7 * t) @ axis_rotation("x", np.full(100, 0.3))
    quat = matrix_to_quat(rot)
    quat[::3] *= -1  # the same rotations with flipped quaternion signs
    pos = np.column_stack([t, 2 * t, np.zeros(100)])
    lib = MotionLibrary("h1", ["j"], [Clip("spin", 50.0, np.zeros((100, 1)), pos, quat)])
    np.testing.assert_allclose(lib.root_lin_vel, np.tile([1.0, 2.0, 0.0], (100, 1)), atol=1e-9)
    np.testing.assert_allclose(lib.root_ang_vel[1:-1], np.tile([0.0, 0.0, 0.7], (98, 1)), atol=1e-3)
