"""Left-right mirroring: joint partners and signs found from the kinematics, mirrored pairs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from jaeger_marl.motion.keypoints import robot_keypoints
from jaeger_marl.motion.mirror import REFLECT, joint_mirror, mirror_points, partner_index
from jaeger_marl.motion.poses import MjPoser
from jaeger_marl.motion.rotations import axis_rotation, matrix_to_quat
from jaeger_marl.motion.train import TrainingPairs, with_mirror_images
from jaeger_marl.robots import ROBOT_NAMES, get_robot

F = np.diag(REFLECT)


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_mirrored_joints_give_mirrored_keypoints(name):
    robot = get_robot(name)
    kps = robot_keypoints(robot)
    partner, sign = joint_mirror(robot, kps)
    assert sorted(partner.tolist()) == list(range(robot.num_dof)) and (partner[partner] == np.arange(robot.num_dof)).all()
    rng = np.random.default_rng(0)
    low, high = robot.joint_range.T
    q = rng.uniform(low, high, (6, robot.num_dof))
    rot = axis_rotation("z", rng.uniform(-3, 3, 6)) @ axis_rotation("x", rng.uniform(-0.5, 0.5, 6))
    pos = rng.normal(0.0, 1.0, (6, 3))
    poser = MjPoser(robot)
    points = poser.keypoints(kps, pos, matrix_to_quat(rot), q)
    mirrored = poser.keypoints(kps, pos * REFLECT, matrix_to_quat(F @ rot @ F), sign * q[:, partner])
    np.testing.assert_allclose(mirrored, mirror_points(points, kps), atol=1e-9)
    mirrored_q = sign * q[:, partner]  # limits mirror onto each other: still within them
    assert ((mirrored_q >= low - 1e-12) & (mirrored_q <= high + 1e-12)).all()


def test_partner_names_and_asymmetry_are_errors():
    assert partner_index(["left_a", "torso", "right_a"]).tolist() == [2, 1, 0]
    with pytest.raises(ValueError, match="'left_a' has no mirror partner 'right_a'"):
        partner_index(["left_a", "torso"])
    robot = get_robot("h1")
    kps = list(robot_keypoints(robot))
    hand = next(i for i, k in enumerate(kps) if k.name == "left_hand")
    kps[hand] = dataclasses.replace(kps[hand], offset=(0.05, 0.02, 0.0))  # left hand no longer mirrors the right
    with pytest.raises(ValueError, match="not mirror-symmetric"):
        joint_mirror(robot, tuple(kps))


def test_a_joint_that_moves_no_keypoint_has_no_sign_to_find():
    """Without the optional toes nothing shows H1-2's ankle roll: either sign would 'match', and
    the mirror images of the training pairs would carry a wrong ankle-roll label."""
    robot = get_robot("h1_2")
    no_toes = tuple(k for k in robot_keypoints(robot) if not k.optional)
    with pytest.raises(ValueError, match="joint 'left_ankle_roll_joint' moves none of the keypoints"):
        joint_mirror(robot, no_toes)


def test_asymmetric_joint_limits_are_an_error():
    robot = get_robot("h1")

    def spec_with_a_wider_left_hip_yaw():
        spec = robot.spec()
        low, high = spec.joint("left_hip_yaw").range
        spec.joint("left_hip_yaw").range = [low - 0.1, high]
        return spec

    lopsided = dataclasses.replace(robot, spec_factory=spec_with_a_wider_left_hip_yaw)
    with pytest.raises(ValueError, match="limits of 'left_hip_yaw' .* not those of 'right_hip_yaw' mirrored"):
        joint_mirror(lopsided, robot_keypoints(robot))


def test_mirror_images_of_pairs():
    robot = get_robot("h1")
    kps = robot_keypoints(robot)
    rng = np.random.default_rng(1)
    n = 5
    rot = axis_rotation("x", rng.uniform(-0.4, 0.4, n)) @ axis_rotation("y", rng.uniform(-0.4, 0.4, n))
    pairs = TrainingPairs(rng.normal(size=(n, 3 * (len(kps) - 1))), rng.uniform(*robot.joint_range.T, (n, robot.num_dof)),
                          np.concatenate([rot[..., 0], rot[..., 1]], axis=1), np.array([0, 0, 1, 1, 1]),
                          rng.normal(size=(n, 3)))
    both = with_mirror_images(robot, kps, pairs)
    assert both.num_frames == 2 * n and both.clip_id.tolist() == [0, 0, 1, 1, 1, 2, 2, 3, 3, 3]
    np.testing.assert_array_equal(both.features[:n], pairs.features)
    # the mirrored root 6D is that of F R F, and the mirror of the mirror is the original
    np.testing.assert_allclose(both.root_6d[n:], np.concatenate([(F @ rot @ F)[..., 0], (F @ rot @ F)[..., 1]], axis=1))
    back = with_mirror_images(robot, kps, TrainingPairs(both.features[n:], both.dof_pos[n:], both.root_6d[n:],
                                                        both.clip_id[n:], both.root_offset[n:]))
    for field in ("features", "dof_pos", "root_6d", "root_offset"):
        np.testing.assert_allclose(getattr(back, field)[n:], getattr(pairs, field), atol=1e-12)
    no_offset = TrainingPairs(pairs.features, pairs.dof_pos, pairs.root_6d, pairs.clip_id)
    assert with_mirror_images(robot, kps, no_offset).root_offset is None  # the older layout stays
