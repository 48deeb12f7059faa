"""The MLP retargeter: files (round trip, atomic save, errors), streaming = batched, the shipped
default weights."""

from __future__ import annotations

import numpy as np
import pytest

from jaeger_marl.motion.features import pose_features
from jaeger_marl.motion.keypoints import robot_keypoints
from jaeger_marl.motion.mlp import MLPRetargeter, default_weights_path, load_default
from jaeger_marl.motion.retarget import Retargeter
from jaeger_marl.motion.scaling import fit_skeleton
from jaeger_marl.motion.sources.procedural import procedural_motion
from jaeger_marl.motion.streaming import StreamingRetargeter
from jaeger_marl.motion.train import (KEYPOINT_EPS, TrainConfig, TrainingPairs, keypoint_distance, pose_inputs,
                                     train_mlp)
from jaeger_marl.robots import get_robot
from motion_fixtures import one_torch_thread  # noqa: F401  (autouse fixture)


@pytest.fixture(scope="module")
def motion():
    return procedural_motion(2.0, seed=21)


@pytest.fixture(scope="module", params=["silu", "relu"])
def tiny(request, motion):
    """A barely trained MLP (weights are arbitrary but real) and the fit of its subject."""
    robot = get_robot("h1")
    kps = robot_keypoints(robot)
    fit = fit_skeleton(robot, motion, kps)
    feats = pose_features(fit.targets(motion), kps)
    rng = np.random.default_rng(0)
    pairs = TrainingPairs(feats, robot.default_pose + rng.normal(0, 0.1, (len(feats), robot.num_dof)),
                          np.tile([1.0, 0, 0, 0, 1, 0], (len(feats), 1)), np.zeros(len(feats), int))
    mlp = train_mlp(robot, pairs, TrainConfig(steps=20, hidden=32, activation=request.param),
                    info={"note": "test"}, log=lambda s: None)
    return mlp, fit


def test_weights_round_trip(tmp_path, tiny, motion):
    mlp, fit = tiny
    path = tmp_path / "w.npz"
    mlp.save(path)
    back = MLPRetargeter.load(path)
    feats = pose_features(fit.targets(motion), fit.keypoints)
    for a, b in zip(mlp.predict(feats), back.predict(feats)):
        np.testing.assert_array_equal(a, b)
    assert back.info["note"] == "test" and back.info["frames"] == 2 * len(feats)  # with the mirror images
    assert back.keypoint_names == tuple(k.name for k in fit.keypoints)
    lo, hi = get_robot("h1").joint_range.T
    np.testing.assert_array_equal(back.joint_lower, lo)  # the robot's limits exactly, not float32's
    np.testing.assert_array_equal(back.joint_upper, hi)
    dof, root = back.predict(feats)
    assert ((dof >= lo) & (dof <= hi)).all() and root.shape == (len(feats), 6)


def test_save_is_atomic(tmp_path, tiny, monkeypatch):
    mlp, _ = tiny
    path = tmp_path / "w.npz"
    mlp.save(path)
    before = path.read_bytes()

    def crash(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", crash)
    with pytest.raises(OSError, match="disk full"):
        mlp.save(path)
    assert path.read_bytes() == before  # the old file is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.npz"]  # no temp file left


def test_load_errors_name_file_and_field(tmp_path, tiny):
    mlp, _ = tiny
    path = tmp_path / "w.npz"
    mlp.save(path)
    fields = dict(np.load(path))
    del fields["w1"]
    np.savez(tmp_path / "nolayer.npz", **fields)
    with pytest.raises(ValueError, match=r"nolayer\.npz.*w1"):
        MLPRetargeter.load(tmp_path / "nolayer.npz")
    fields = dict(np.load(path))
    fields["w2"] = fields["w2"][:3]
    np.savez(tmp_path / "shape.npz", **fields)
    with pytest.raises(ValueError, match=r"shape\.npz.*outputs"):
        MLPRetargeter.load(tmp_path / "shape.npz")
    for name, change, match in (("flat.npz", lambda f: f["w0"].reshape(-1), r"flat\.npz.*\(matrix, bias vector\)"),
                                ("text.npz", lambda f: f["w0"].astype(str), r"text\.npz.*real numbers")):
        fields = dict(np.load(path))
        fields["w0"] = change(fields)
        np.savez(tmp_path / name, **fields)
        with pytest.raises(ValueError, match=match):
            MLPRetargeter.load(tmp_path / name)
    with pytest.raises(FileNotFoundError):
        MLPRetargeter.load(tmp_path / "absent.npz")


def test_streaming_equals_batched(tiny, motion):
    mlp, fit = tiny
    batched, _ = mlp.predict(pose_features(fit.targets(motion), fit.keypoints))
    stream = StreamingRetargeter(mlp, fit)
    joints = motion.positions[:, [motion.index(n) for n in stream.joint_names]]
    out = None
    for t in range(0, motion.num_frames, 7):
        out = stream(joints[t])
        np.testing.assert_allclose(out, batched[t], atol=1e-4)
    assert stream(joints[0]) is out  # one preallocated buffer, reused every call
    # a tracking dropout (every joint at the origin) reads as the batched path reads it
    dropout = np.zeros((2, *motion.positions.shape[1:]))
    at_origin = type(motion)(motion.name, motion.fps, dropout, motion.joint_names, motion.source)
    expected, _ = mlp.predict(pose_features(fit.targets(at_origin), fit.keypoints))
    np.testing.assert_allclose(stream(joints[0] * 0.0), expected[0], atol=1e-4)


def test_a_copied_streaming_retargeter_computes_as_the_original(tiny, motion):
    """Its flat feature view must follow the copy's own features (a copied view would be a
    separate, stale array)."""
    import copy
    import pickle

    mlp, fit = tiny
    stream = StreamingRetargeter(mlp, fit)
    joints = motion.positions[:, [motion.index(n) for n in stream.joint_names]]
    expected = [stream(joints[t]).copy() for t in (3, 30)]
    for clone in (copy.deepcopy(stream), pickle.loads(pickle.dumps(stream))):
        np.testing.assert_array_equal([clone(joints[t]).copy() for t in (3, 30)], expected)


def test_streaming_refuses_non_finite_joints_and_other_shapes(tiny, motion):
    """np.clip keeps NaN: a dropout sent as NaN would reach the robot as its joint targets."""
    mlp, fit = tiny
    stream = StreamingRetargeter(mlp, fit)
    joints = motion.positions[0, [motion.index(n) for n in stream.joint_names]].copy()
    joints[stream.joint_names.index("L_Knee"), 2] = np.nan
    with pytest.raises(ValueError, match=r"joints: not finite \(\['L_Knee'\]\)"):
        stream(joints)
    with pytest.raises(ValueError, match=rf"joints: expected shape \({len(stream.joint_names)}, 3\)"):
        stream(joints[:-1])


def test_streaming_rejects_a_fit_with_other_keypoints(tiny, motion):
    mlp, _ = tiny
    robot = get_robot("h1")
    no_toes = tuple(k for k in robot_keypoints(robot) if not k.optional)
    with pytest.raises(ValueError, match="keypoints"):
        StreamingRetargeter(mlp, fit_skeleton(robot, motion, no_toes))
    with pytest.raises(ValueError, match="missing"):
        mlp.poses(np.zeros((2, len(no_toes), 3)), no_toes)


def test_root_offset_outputs(tmp_path, tiny, motion):
    """Pairs with the teacher's root offset give 3 more outputs: the root leaves the pelvis target
    by the predicted offset (heading frame), and the file round-trips; pairs without it keep the
    root on the target (the older file layout)."""
    mlp, fit = tiny
    robot = get_robot("h1")
    targets = fit.targets(motion)
    assert not mlp.has_root_offset
    np.testing.assert_array_equal(mlp.poses(targets, fit.keypoints).root_pos, targets[:, 0])
    feats = pose_features(targets, fit.keypoints)
    pairs = TrainingPairs(feats, np.tile(robot.default_pose, (len(feats), 1)),
                          np.tile([1.0, 0, 0, 0, 1, 0], (len(feats), 1)), np.zeros(len(feats), int),
                          np.tile([0.05, -0.02, 0.01], (len(feats), 1)))
    config = TrainConfig(steps=300, hidden=32, keypoint_weight=0.0)  # regression only: learn the constant
    with_offset = train_mlp(robot, pairs, config, log=lambda s: None)
    assert with_offset.has_root_offset and with_offset.weights[4].shape == (robot.num_dof + 9, 32)
    with_offset.save(tmp_path / "w.npz")
    back = MLPRetargeter.load(tmp_path / "w.npz")
    assert back.has_root_offset
    dof, root6, offset = back.predict_all(feats)
    np.testing.assert_array_equal(back.predict(feats)[0], dof)
    np.testing.assert_allclose(offset, np.broadcast_to([0.05, -0.02, 0.01], offset.shape), atol=0.01)
    poses = back.poses(targets, fit.keypoints)
    moved = poses.root_pos - targets[:, 0]
    np.testing.assert_allclose(np.linalg.norm(moved, axis=1), np.linalg.norm(offset, axis=1), atol=1e-9)
    np.testing.assert_allclose(moved[:, 2], offset[:, 2], atol=1e-9)  # yaw-only heading rotation
    stream = StreamingRetargeter(back, fit)  # streaming uses the joint outputs only
    joints = motion.positions[:, [motion.index(n) for n in stream.joint_names]]
    np.testing.assert_allclose(stream(joints[3]), dof[3], atol=1e-4)


def test_keypoint_term_scores_the_clamped_pose_by_distance():
    """The training's keypoint term is the mean keypoint distance (m) of the pose inference
    returns: zero (up to its smoothing) at the targets' own pose, a uniform shift of the targets'
    length on every keypoint but the pelvis, and joint angles past a limit score as the limit,
    since ``predict`` clips them."""
    import torch

    from jaeger_marl.motion.ik import KeypointModel

    robot = get_robot("h1")
    kps = robot_keypoints(robot)
    fk = KeypointModel(robot, kps)
    knee = robot.joint_names.index("left_knee")
    q = torch.tensor(robot.default_pose, dtype=torch.float32)[None].repeat(3, 1)
    q[1, knee] = float(robot.joint_range[knee, 1])  # at the limit
    q[2, knee] = float(robot.joint_range[knee, 1]) + 0.7  # past it
    root6 = torch.tensor([[1.0, 0, 0, 0, 1, 0]]).repeat(3, 1)
    offset = torch.tensor([[0.01, -0.02, 0.03]]).repeat(3, 1)
    pts = fk(offset, torch.eye(3).repeat(3, 1, 1), q.clamp(fk.lower, fk.upper))
    pelvis_target = pts[:, :1]  # so the pelvis keypoint sits on its target: zero distance
    features = (pts[:, 1:] - pelvis_target).reshape(3, -1)
    out = torch.cat([q, root6, offset - pelvis_target[:, 0]], dim=1)
    at_pose = keypoint_distance(fk, out, features, with_offset=True)
    assert at_pose.item() == pytest.approx(KEYPOINT_EPS, rel=1e-3)
    shifted = keypoint_distance(fk, out, features + torch.tensor([0.0, 0.3, 0.4]).repeat(len(kps) - 1), True)
    assert shifted.item() == pytest.approx((len(kps) - 1) / len(kps) * 0.5, rel=1e-3)  # pelvis unmoved
    per_pose = [keypoint_distance(fk, out[k:k + 1], features[1:2], True).item() for k in (1, 2)]
    assert per_pose[0] == pytest.approx(per_pose[1], abs=1e-7) and per_pose[0] < 1e-2
    out.requires_grad_(True)
    keypoint_distance(fk, out, features, True).backward()
    assert torch.isfinite(out.grad).all() and (out.grad[2, knee] == 0)


def test_unlabelled_poses_are_learned_through_the_keypoint_term_alone():
    """Poses given without teacher outputs pull the network towards them through the FK keypoint
    term: trained on upright labelled poses, the MLP fits a crouch only when the crouch's inputs
    come as unlabelled poses. The inputs are the pipeline's own (stage 1), and a wrong width is
    named."""
    import torch

    from jaeger_marl.motion.ik import KeypointModel

    robot = get_robot("h1")
    kps = robot_keypoints(robot)
    fk = KeypointModel(robot, kps)
    rng = np.random.default_rng(0)

    def robot_poses(q):  # exact features of the robot's own poses, root upright at the origin
        q = torch.as_tensor(q, dtype=torch.float32)
        pts = fk(torch.zeros(len(q), 3), torch.eye(3).repeat(len(q), 1, 1), q)
        return (pts[:, 1:] - pts[:, :1]).reshape(len(q), -1).numpy(), -pts[:, 0].numpy()

    upright = robot.default_pose + rng.normal(0.0, 0.05, (400, robot.num_dof))
    crouch = upright.copy()
    for side in ("left", "right"):
        for joint, angle in (("hip_pitch", -0.9), ("knee", 1.6), ("ankle", -0.7)):
            crouch[:, robot.joint_names.index(f"{side}_{joint}")] = angle
    feats, offset = robot_poses(upright)
    pairs = TrainingPairs(feats, upright, np.tile([1.0, 0, 0, 0, 1, 0], (len(feats), 1)),
                          np.zeros(len(feats), int), offset)
    goal = robot_poses(crouch)[0]
    config = TrainConfig(steps=200, hidden=32, seed=0)

    def crouch_error(mlp):
        dof, root6, off = mlp.predict_all(goal)
        out = torch.as_tensor(np.concatenate([dof, root6, off], axis=1), dtype=torch.float32)
        return keypoint_distance(fk, out, torch.as_tensor(goal), with_offset=True).item()

    without = train_mlp(robot, pairs, config, log=lambda s: None)
    with_crouch = train_mlp(robot, pairs, config, log=lambda s: None, unlabelled=goal)
    assert with_crouch.info["unlabelled_frames"] == 2 * len(goal)  # with their mirror images
    assert with_crouch.info["frames"] == without.info["frames"] == 2 * len(feats)
    assert crouch_error(with_crouch) < 0.5 * crouch_error(without)
    with pytest.raises(ValueError, match="unlabelled poses"):
        train_mlp(robot, pairs, config, log=lambda s: None, unlabelled=goal[:, :-3])
    with pytest.raises(ValueError, match="unlabelled_fraction must be in"):  # a batch with no labelled row
        TrainConfig(batch=4, unlabelled_fraction=0.9)
    motion = procedural_motion(2.0, seed=3)
    fit = fit_skeleton(robot, motion, kps)
    np.testing.assert_allclose(pose_inputs(robot, [motion]), pose_features(fit.targets(motion), kps))


@pytest.mark.parametrize("name", ["h1", "h1_2"])
def test_shipped_default_weights(name, motion):
    robot = get_robot(name)
    path = default_weights_path(name)
    assert path.stat().st_size < 1_000_000
    mlp = load_default(name)
    mlp.check_robot(robot)
    assert mlp.info["command"].startswith("jaeger-marl train-retargeter") and f"--robot {name}" in mlp.info["command"]
    np.testing.assert_array_equal(mlp.joint_lower, robot.joint_range[:, 0])
    np.testing.assert_array_equal(mlp.joint_upper, robot.joint_range[:, 1])
    (clip,) = Retargeter(robot, mlp).retarget(motion)
    assert clip.keypoint_error.mean() < 0.06  # held-out seed; the IK teacher gets ~0.02-0.03
    other = get_robot("h1_2" if name == "h1" else "h1")
    with pytest.raises(ValueError, match=f"for robot '{name}'"):
        mlp.check_robot(other)
    with pytest.raises(ValueError, match=f"for robot '{name}'"):  # the Python pipeline checks too
        Retargeter(other, mlp)
    with pytest.raises(ValueError, match=f"sizes the subject to '{other.name}'"):  # same keypoint names
        StreamingRetargeter(mlp, fit_skeleton(other, motion, robot_keypoints(other)))


@pytest.mark.parametrize("field,value", [("joint_lower", np.nan), ("out_std", 0.0), ("joint_upper", -10.0)])
def test_weights_with_bad_limits_or_normalisation_are_refused(field, value):
    """The limits clip every output: NaN or crossed limits would let NaN or out-of-range angles out."""
    import dataclasses

    mlp = load_default("h1")
    bad = getattr(mlp, field).copy()
    bad[0] = value
    with pytest.raises(ValueError, match="joint limits contain NaN/inf, a non-positive std or a lower limit"):
        dataclasses.replace(mlp, **{field: bad})
    widened = dataclasses.replace(mlp, joint_upper=mlp.joint_upper + 0.5)
    with pytest.raises(ValueError, match="joint limits differ"):
        widened.check_robot(get_robot("h1"))


@pytest.mark.parametrize("name", ["h1", "h1_2"])
def test_docs_give_the_command_that_trained_the_shipped_weights(name):
    """docs/retargeting.md's command (its climbing-clip glob expanded) parses to the same options
    and inputs as the command stored in the shipped file, so the documented recipe is the real one.
    Only ``--out`` may differ: the files were written elsewhere and copied in."""
    import shlex
    from pathlib import Path

    from jaeger_marl.cli import build_parser
    from jaeger_marl.motion.sources.holosoma import CLIMB_CLIPS

    docs = (Path(__file__).resolve().parents[1] / "docs" / "retargeting.md").read_text()
    (line,) = [l for l in docs.splitlines()
               if l.startswith("jaeger-marl train-retargeter") and f"jaeger_marl/motion/weights/mlp_{name}.npz" in l]
    glob = "benchmarks/.cache/climb/*.npy"
    words = [w for word in shlex.split(line)[1:]
             for w in ([f"benchmarks/.cache/climb/{c}" for c in CLIMB_CLIPS] if word == glob else [word])]
    documented = vars(build_parser().parse_args(words))
    stored = vars(build_parser().parse_args(shlex.split(load_default(name).info["command"])[1:]))
    for key in ("func", "out"):
        documented.pop(key), stored.pop(key)
    assert documented == stored
