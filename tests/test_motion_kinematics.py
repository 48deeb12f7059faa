"""The differentiable FK agrees with MuJoCo; stage 1 (size fit) and the keypoint tables."""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest
import torch

from jaeger_marl.motion.fk import RobotKinematics, matrix_to_rotation_6d, rotation_6d_to_matrix
from jaeger_marl.motion.human import HumanMotion
from jaeger_marl.motion.ik import KeypointModel
from jaeger_marl.motion.keypoints import robot_keypoints, usable_keypoints
from jaeger_marl.motion.poses import MjPoser
from jaeger_marl.motion.rotations import (euler_to_matrix, matrix_to_euler, matrix_to_quat,
                                          orthonormal_frame, quat_to_matrix)
from jaeger_marl.motion.scaling import fit_skeleton, robot_rest_keypoints
from jaeger_marl.robots import get_robot
from motion_fixtures import one_torch_thread  # noqa: F401  (autouse fixture)


def _random_poses(robot, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = robot.joint_range.T
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return rng.normal(size=(n, 3)), quat, rng.uniform(lo, hi, (n, robot.num_dof))


@pytest.mark.parametrize("name", ["h1", "h1_2"])
def test_fk_matches_mujoco_body_poses(name):
    robot = get_robot(name)
    fk = RobotKinematics(robot, torch.float64)
    root_pos, root_quat, dof = _random_poses(robot, 16, seed=1)
    pos, rot = (a.numpy() for a in fk.forward(torch.tensor(root_pos), torch.tensor(quat_to_matrix(root_quat)),
                                               torch.tensor(dof)))
    poser = MjPoser(robot)
    ids = [poser.model.body(b).id for b in fk.stacked_body_names]
    assert len(ids) == poser.model.nbody - 1  # every body but the world
    for t in poser.each_frame(root_pos, root_quat, dof):
        np.testing.assert_allclose(pos[t], poser.data.xpos[ids], atol=1e-5)
        np.testing.assert_allclose(rot[t], poser.data.xmat[ids].reshape(-1, 3, 3), atol=1e-5)


def test_fk_handles_hinges_off_the_body_origin():
    spec = get_robot("h1").spec()  # move one hinge's anchor: MuJoCo rotates about jnt_pos
    spec.joint("left_knee").pos = [0.03, -0.02, 0.05]
    robot = get_robot("h1")
    from dataclasses import replace

    moved = replace(robot, spec_factory=lambda: spec)
    fk = RobotKinematics(moved, torch.float64)
    root_pos, root_quat, dof = _random_poses(robot, 4, seed=2)
    pos, _ = fk.forward(torch.tensor(root_pos), torch.tensor(quat_to_matrix(root_quat)), torch.tensor(dof))
    model = spec.compile()
    data = mujoco.MjData(model)
    ankle = model.body("left_ankle_link").id
    k = fk.body_index("left_ankle_link")
    adr = [model.jnt_qposadr[model.joint(n).id] for n in robot.joint_names]
    for t in range(4):
        data.qpos[:3], data.qpos[3:7], data.qpos[adr] = root_pos[t], root_quat[t], dof[t]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(pos[t, k].numpy(), data.xpos[ankle], atol=1e-5)


def test_keypoint_model_matches_mujoco_keypoints_and_has_gradients():
    robot = get_robot("h1")
    kps = robot_keypoints(robot)
    model = KeypointModel(robot, kps, torch.float64)
    root_pos, root_quat, dof = _random_poses(robot, 5, seed=3)
    q = torch.tensor(dof, requires_grad=True)
    pts = model(torch.tensor(root_pos), torch.tensor(quat_to_matrix(root_quat)), q)
    np.testing.assert_allclose(pts.detach().numpy(), MjPoser(robot).keypoints(kps, root_pos, root_quat, dof),
                               atol=1e-9)
    pts.sum().backward()
    assert q.grad is not None and torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0


def test_rotation_helpers_round_trip():
    rng = np.random.default_rng(0)
    for order in ("xyz", "zxy", "yxz", "zyx"):
        angles = rng.uniform(-1.4, 1.4, (50, 3))
        np.testing.assert_allclose(matrix_to_euler(order, euler_to_matrix(order, angles)), angles, atol=1e-9)
    quat = rng.normal(size=(50, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    quat[quat[:, 0] < 0] *= -1
    np.testing.assert_allclose(matrix_to_quat(quat_to_matrix(quat)), quat, atol=1e-9)
    rot = torch.tensor(quat_to_matrix(quat))
    np.testing.assert_allclose(rotation_6d_to_matrix(matrix_to_rotation_6d(rot)).numpy(), rot.numpy(), atol=1e-9)


@pytest.mark.parametrize("axes", ["zx", "xy", "yz"])
def test_orthonormal_frame_is_a_rotation_even_for_degenerate_directions(axes):
    rng = np.random.default_rng(1)
    primary, hint = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    hint[1] = 2.5 * primary[1]  # a straight limb: the hint along the primary
    hint[2] = 0.0
    primary[3] = 0.0  # a dropout: both points at one place
    primary[4], hint[4] = [0.0, 0.0, 1e-3], [0.0, 0.0, -1.0]  # short, and antiparallel
    frames = orthonormal_frame(primary, hint, axes)
    i, j = "xyz".index(axes[0]), "xyz".index(axes[1])
    np.testing.assert_allclose(frames.swapaxes(-1, -2) @ frames, np.broadcast_to(np.eye(3), frames.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-12)
    for k in (0, 1, 2, 4, 5):  # the first axis along the primary wherever it has a direction
        np.testing.assert_allclose(frames[k, :, i], primary[k] / np.linalg.norm(primary[k]), atol=1e-12)
    np.testing.assert_array_equal(frames[3, :, i], np.eye(3)[i])
    for k in (0, 5):  # the second axis in the plane of the two, on the hint's side
        assert frames[k, :, j] @ hint[k] > 0 and abs(np.cross(primary[k], hint[k]) @ frames[k, :, j]) < 1e-12
    # nearly straight limbs: the hint's sideways part from far below the degenerate threshold to
    # well above the double projection's
    limb = rng.normal(size=(2000, 3)) * 0.4
    sideways = np.cross(limb, rng.normal(size=(2000, 3)))
    sideways *= 10.0 ** rng.uniform(-10, -2, (2000, 1)) / np.linalg.norm(sideways, axis=1, keepdims=True)
    near = orthonormal_frame(limb, 1.3 * limb + sideways, axes)
    np.testing.assert_allclose(near.swapaxes(-1, -2) @ near, np.broadcast_to(np.eye(3), near.shape), atol=1e-12)


@pytest.mark.parametrize("name", ["h1", "h1_2"])
def test_stage1_maps_a_scaled_robot_onto_the_robot(name):
    """A 'human' that is the robot at half size, in the rest pose: scale 2, targets = robot rest."""
    robot = get_robot(name)
    kps = robot_keypoints(robot)
    rest = robot_rest_keypoints(robot, kps)
    human = np.repeat((0.5 * rest)[None], 3, axis=0)
    motion = HumanMotion("half", 50.0, human, tuple(k.human for k in kps))
    fit = fit_skeleton(robot, motion, kps)
    assert fit.scale == pytest.approx(2.0)
    np.testing.assert_allclose(fit.ratios, 2.0)
    targets = fit.targets(motion)
    np.testing.assert_allclose(targets[0] - targets[0, 0], rest - rest[0], atol=1e-9)
    uniform = fit_skeleton(robot, motion, kps, proportions=False)
    np.testing.assert_allclose(uniform.ratios, uniform.scale)


def test_keypoint_table_checks():
    robot = get_robot("h1")
    kps = robot_keypoints(robot)
    names = [k.name for k in kps]
    swapped = list(kps)  # the knee before its parent, the hip: its row would be read unfilled
    i, j = names.index("left_hip"), names.index("left_knee")
    swapped[i], swapped[j] = swapped[j], swapped[i]
    motion = HumanMotion("rest", 50.0, np.repeat(robot_rest_keypoints(robot, kps)[None], 2, axis=0),
                         tuple(k.human for k in kps))
    with pytest.raises(ValueError, match="must name a parent listed before it"):
        fit_skeleton(robot, motion, tuple(swapped))
    orphan = list(kps)
    orphan[j] = replace(orphan[j], parent="left_thigh")
    with pytest.raises(ValueError, match=r"parent\(s\) \['left_thigh'\] are not keypoints"):
        fit_skeleton(robot, motion, tuple(orphan))
    no_toes = tuple(k.human for k in kps if not k.optional)
    assert [k.name for k in usable_keypoints(kps, no_toes, "x")] == [k.name for k in kps if not k.optional]
    with pytest.raises(ValueError, match=r"clip\.bvh.*L_Elbow"):
        usable_keypoints(kps, [n for n in no_toes if n != "L_Elbow"], "clip.bvh")
    with pytest.raises(ValueError, match="no keypoint table"):
        robot_keypoints(replace(robot, name="g1"))
