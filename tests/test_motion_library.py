"""MotionLibrary files (round trip, atomic save, malformed input), procedural clips, splits, and
using a saved library from the env."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from jaeger_marl.envs import humanoid_wbc_v0
from jaeger_marl.robots import get_robot
from jaeger_marl.task import MotionLibrary, procedural_library
from jaeger_marl.task.kinematics import sole_heights
from jaeger_marl.task.motion_library import REQUIRED

FIELDS_2D = ("dof_pos", "root_pos", "root_quat")


@pytest.fixture(scope="module")
def h1_library() -> MotionLibrary:
    return procedural_library(get_robot("h1"), 4, duration=2.0, seed=3)


def raw_fields(library: MotionLibrary) -> dict[str, np.ndarray]:
    """The on-disk fields of ``library``, for writing altered copies."""
    return dict(robot=np.array(library.robot), joint_names=np.array(library.joint_names),
                clip_names=np.array(library.names), clip_lengths=library.length, fps=library.fps,
                dof_pos=library.dof_pos, root_pos=library.root_pos, root_quat=library.root_quat)


def write(path, **fields) -> str:
    with open(path, "wb") as f:
        np.savez(f, **fields)
    return str(path)


def test_yaw_rate_is_the_turn_about_the_roots_own_z_axis(h1_library):
    """A root pitched by 0.3 rad, turning at 0.5 rad/s about the vertical: its gyro reads
    0.5 cos(0.3) about its own z axis, and that is the yaw-rate command the reward compares with it."""
    clip = h1_library.clips[0]
    yaw, pitch = 0.5 * np.arange(len(clip.dof_pos)) / clip.fps, 0.3
    cz, sz, cy, sy = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    turning = np.stack([cz * cy, -sz * sy, cz * sy, sz * cy], axis=1)  # Rz(yaw) Ry(pitch)
    lib = MotionLibrary("h1", h1_library.joint_names, [dataclasses.replace(clip, root_quat=turning)])
    np.testing.assert_allclose(lib.root_ang_vel[1:-1], np.tile([0.0, 0.0, 0.5], (len(yaw) - 2, 1)), atol=1e-4)
    np.testing.assert_allclose(lib.yaw_rate[1:-1], 0.5 * np.cos(pitch), atol=1e-4)
    np.testing.assert_allclose(lib.pitch, pitch, atol=1e-9)


# ------------------------------------------------------------------------------ save and load
def test_sample_interpolates_within_each_clip_and_root_motion_is_derived_by_hand():
    """Two clips of a joint ramp and a root walking and turning at known rates: the lookup blends
    the two frames around a time, clamps at the clip's end without reaching the next clip, and
    the heading-frame velocity, yaw rate, roll and pitch are the motion's own."""
    from jaeger_marl.task.motion_library import Clip

    robot = get_robot("h1")
    d, fps, yaw_rate, speed = robot.num_dof, 50.0, 0.4, 0.8  # rad/s, m/s forward along the heading
    t = np.arange(11) / fps
    yaw = yaw_rate * t
    dof = np.tile(robot.default_pose, (11, 1))
    dof[:, 0] += 0.01 * np.arange(11)  # one joint ramps 0.01 rad per frame
    radius = speed / yaw_rate  # a circle walked facing along it: velocity = speed along the heading
    root = np.column_stack([radius * np.sin(yaw), radius * (1 - np.cos(yaw)), np.full(11, 0.98)])
    quat = np.column_stack([np.cos(yaw / 2), np.zeros(11), np.zeros(11), np.sin(yaw / 2)])
    lib = MotionLibrary("h1", robot.joint_names, [Clip("a", fps, dof, root, quat),
                                                  Clip("b", fps, dof + 1.0, root, quat)])
    got = lib.sample(lib.dof_pos, np.array([0, 0, 0, 1]), np.array([0.031, -1.0, 5.0, 0.05]))
    np.testing.assert_allclose(got[:, 0] - robot.default_pose[0],
                               [0.0155, 0.0, 0.10, 1.025], atol=1e-12)  # frame 1.55; 0; the last; b's 2.5
    i0, i1, w = lib.frame_index(np.array([0, 1]), np.array([0.2, 0.2]))  # both clips' last frame
    assert (i0.tolist(), i1.tolist(), w.tolist()) == ([10, 21], [10, 21], [0.0, 0.0])
    inner = slice(1, 10)  # np.gradient's one-sided ends aside
    np.testing.assert_allclose(lib.yaw_rate[inner], yaw_rate, rtol=1e-3)
    np.testing.assert_allclose(lib.lin_vel_heading[inner, 0], speed, rtol=1e-3)
    np.testing.assert_allclose(lib.lin_vel_heading[inner, 1], 0.0, atol=1e-12)  # a symmetric chord
    np.testing.assert_allclose(np.r_[lib.roll, lib.pitch], 0.0, atol=1e-12)


def test_save_load_round_trip(tmp_path, h1_library):
    path = tmp_path / "sub" / "lib.npz"  # the folder is created
    h1_library.save(path)
    loaded = MotionLibrary.load(path)
    assert loaded.robot == "h1"
    assert loaded.joint_names == h1_library.joint_names
    assert loaded.names == h1_library.names
    np.testing.assert_array_equal(loaded.length, h1_library.length)
    np.testing.assert_array_equal(loaded.fps, h1_library.fps)
    for key in FIELDS_2D + ("lin_vel_heading", "yaw_rate", "roll", "pitch", "duration", "start"):
        np.testing.assert_array_equal(getattr(loaded, key), getattr(h1_library, key), err_msg=key)
    for a, b in zip(loaded.clips, h1_library.clips):
        assert a.name == b.name and a.duration == b.duration
    assert [p.name for p in path.parent.iterdir()] == ["lib.npz"]  # no temp file left behind


def test_save_is_atomic(tmp_path, h1_library, monkeypatch):
    """The target appears only by the final rename, complete, from a temp file in the same folder."""
    path = tmp_path / "lib.npz"
    seen = {}
    real_replace = os.replace

    def spy_replace(src, dst):
        seen["target_existed"] = os.path.exists(dst)
        seen["src_dir"] = os.path.dirname(os.path.abspath(src))
        seen["src_complete"] = MotionLibrary.load(src).names == h1_library.names
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy_replace)
    h1_library.save(path)
    assert seen == {"target_existed": False, "src_dir": str(tmp_path), "src_complete": True}


def test_failing_save_leaves_no_partial_file(tmp_path, h1_library, monkeypatch):
    path = tmp_path / "lib.npz"

    def broken_savez(f, **_):
        f.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        h1_library.save(path)
    assert list(tmp_path.iterdir()) == []  # neither the target nor a *.tmp

    monkeypatch.undo()
    h1_library.save(path)
    before = path.read_bytes()
    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError):
        procedural_library(get_robot("h1"), 2, duration=1.0, seed=9).save(path)
    assert path.read_bytes() == before  # the existing library is untouched
    assert [p.name for p in tmp_path.iterdir()] == ["lib.npz"]
    monkeypatch.undo()
    assert MotionLibrary.load(path).names == h1_library.names


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        MotionLibrary.load(tmp_path / "nope.npz")


def test_not_an_npz(tmp_path):
    path = tmp_path / "notes.npz"
    path.write_text("these are not joint angles\n")
    with pytest.raises(ValueError, match="notes.npz"):
        MotionLibrary.load(path)


@pytest.mark.parametrize("field", REQUIRED)
def test_missing_field_named(tmp_path, h1_library, field):
    fields = raw_fields(h1_library)
    del fields[field]
    path = write(tmp_path / "lib.npz", **fields)
    with pytest.raises(ValueError, match=field) as info:
        MotionLibrary.load(path)
    assert "lib.npz" in str(info.value)


@pytest.mark.parametrize("field,bad", [
    ("dof_pos", lambda a: a[:-1]),              # rows do not add up to clip_lengths
    ("root_pos", lambda a: a[:, :2]),           # not 3 columns
    ("root_quat", lambda a: a[:, :3]),          # not 4 columns
    ("dof_pos", lambda a: a[:, :-1]),           # a joint short
    ("root_pos", lambda a: a.reshape(-1)),      # not 2-D
    ("fps", lambda a: np.full(2, 50.0)),        # neither one value nor one per clip
])
def test_wrong_shape_named(tmp_path, h1_library, field, bad):
    fields = raw_fields(h1_library)
    fields[field] = bad(fields[field])
    path = write(tmp_path / "lib.npz", **fields)
    with pytest.raises(ValueError, match=field) as info:
        MotionLibrary.load(path)
    assert "lib.npz" in str(info.value)


@pytest.mark.parametrize("field,bad,match", [
    ("clip_lengths", lambda a: a + 0.5, "whole numbers"),                   # truncated, it blamed dof_pos
    ("dof_pos", lambda a: a.astype(complex), "real numbers"),               # the imaginary part dropped
    ("fps", lambda a: np.array([str(v) for v in np.atleast_1d(a)]), "real numbers"),
    ("robot", lambda a: np.array(["h1", "h1"]), "one name"),
    ("joint_names", lambda a: np.arange(len(a)), "must hold text"),
])
def test_wrong_kind_of_value_named(tmp_path, h1_library, field, bad, match):
    fields = raw_fields(h1_library)
    fields[field] = bad(fields[field])
    path = write(tmp_path / "lib.npz", **fields)
    with pytest.raises(ValueError, match=f"lib.npz: {field} .*{match}"):
        MotionLibrary.load(path)


def test_a_rate_no_capture_has_is_refused(tmp_path, h1_library):
    fields = {**raw_fields(h1_library), "fps": np.full_like(h1_library.fps, 1e300)}  # velocities: inf
    with pytest.raises(ValueError, match=r"lib.npz: clip .*fps must be positive and at most 10000, got 1e\+300"):
        MotionLibrary.load(write(tmp_path / "lib.npz", **fields))


def test_nan_in_dof_pos_named(tmp_path, h1_library):
    fields = raw_fields(h1_library)
    fields["dof_pos"] = fields["dof_pos"].copy()
    fields["dof_pos"][h1_library.start[2] + 5, 3] = np.nan
    path = write(tmp_path / "lib.npz", **fields)
    with pytest.raises(ValueError, match="dof_pos") as info:
        MotionLibrary.load(path)
    assert "lib.npz" in str(info.value) and h1_library.names[2] in str(info.value)


def test_non_unit_quaternions_named(tmp_path, h1_library):
    fields = raw_fields(h1_library)
    fields["root_quat"] = fields["root_quat"] * 1.5
    path = write(tmp_path / "lib.npz", **fields)
    with pytest.raises(ValueError, match="root_quat") as info:
        MotionLibrary.load(path)
    assert "lib.npz" in str(info.value)


@pytest.mark.parametrize("lengths,match", [
    (lambda a: np.r_[a[:-2], a[-2] + a[-1] + 2, -2], r"clip_lengths\[\d+\] is -2; a clip needs at least 2"),
    (lambda a: np.r_[a[:-1], np.inf], "clip_lengths must be whole numbers"),
])
def test_clip_lengths_that_cannot_be_clips_are_named(tmp_path, h1_library, lengths, match):
    """The rows still add up, so only the lengths themselves can tell (they blamed a clip's frames
    or the shape of dof_pos)."""
    fields = raw_fields(h1_library)
    fields["clip_lengths"] = lengths(fields["clip_lengths"].astype(float))
    with pytest.raises(ValueError, match=f"lib.npz: {match}"):
        MotionLibrary.load(write(tmp_path / "lib.npz", **fields))


def test_clip_names_and_lengths_must_agree(tmp_path, h1_library):
    fields = raw_fields(h1_library)
    fields["clip_names"] = fields["clip_names"][:-1]
    path = write(tmp_path / "lib.npz", **fields)
    with pytest.raises(ValueError, match="clip_names"):
        MotionLibrary.load(path)


# -------------------------------------------------------------------------------- procedural
@pytest.mark.parametrize("robot_name", ["h1", "h1_2"])
def test_procedural_clips_are_feasible_smooth_and_grounded(robot_name):
    robot = get_robot(robot_name)
    lib = procedural_library(robot, 6, duration=4.0, seed=5)
    assert len(lib) == 6 and lib.robot == robot_name and lib.joint_names == robot.joint_names
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    for clip in lib.clips:
        q = clip.dof_pos
        assert clip.duration == pytest.approx(4.0)
        assert (q >= lo - 1e-9).all() and (q <= hi + 1e-9).all(), clip.name
        speed = np.abs(np.diff(q, axis=0)) * clip.fps
        accel = np.abs(np.diff(q, 2, axis=0)) * clip.fps ** 2
        assert (speed <= 0.5 * robot.velocity_limit).all(), clip.name
        assert accel.max() < 30.0, clip.name  # rad/s^2: no jumps between frames
        np.testing.assert_allclose(q[0], robot.default_pose, atol=1e-12)
        np.testing.assert_allclose(q[-1], robot.default_pose, atol=1e-12)
        soles = sole_heights(robot, clip.root_pos, clip.root_quat, q)
        assert np.abs(soles.min(axis=1)).max() < 0.005, clip.name
        np.testing.assert_allclose(np.linalg.norm(clip.root_quat, axis=1), 1.0)
    moved = np.abs(lib.dof_pos - robot.default_pose).max(axis=0)
    assert (moved[robot.upper_idx] > 0.05).all()  # every upper joint gestures somewhere
    squats = [c for c in lib.clips if "squat" in c.name]
    assert squats and all(c.root_pos[:, 2].min() < c.root_pos[0, 2] - 0.02 for c in squats)


def test_procedural_library_is_seeded():
    robot = get_robot("h1")
    a = procedural_library(robot, 3, duration=2.0, seed=1)
    b = procedural_library(robot, 3, duration=2.0, seed=1)
    c = procedural_library(robot, 3, duration=2.0, seed=2)
    np.testing.assert_array_equal(a.dof_pos, b.dof_pos)
    assert not np.array_equal(a.dof_pos, c.dof_pos)


@pytest.mark.parametrize("kwargs", [{"num_clips": 0}, {"duration": 0.0}])
def test_procedural_library_rejects_bad_sizes(kwargs):
    with pytest.raises(ValueError, match="need num_clips >= 1 and duration > 0"):
        procedural_library(get_robot("h1"), **{"num_clips": 2, **kwargs})


# ------------------------------------------------------------------------------------- split
def test_split_is_disjoint_complete_and_seeded():
    lib = procedural_library(get_robot("h1"), 10, duration=1.0, seed=0)
    train, held = lib.split(0.3, seed=4)
    assert len(held) == 3 and len(train) == 7
    assert set(train.names).isdisjoint(held.names)
    assert set(train.names) | set(held.names) == set(lib.names)
    by_name = dict(zip(lib.names, lib.clips))
    for part in (train, held):
        assert part.robot == lib.robot and part.joint_names == lib.joint_names
        for clip in part.clips:
            np.testing.assert_array_equal(clip.dof_pos, by_name[clip.name].dof_pos)
    again = lib.split(0.3, seed=4)
    assert again[1].names == held.names
    assert any(lib.split(0.3, seed=s)[1].names != held.names for s in range(5, 10))
    tiny_train, tiny_held = lib.split(0.0)
    assert len(tiny_held) == 1 and len(tiny_train) == 9  # always holds out one, keeps one
    for bad in (float("nan"), 1.5):
        with pytest.raises(ValueError, match=r"holdout_fraction must be in \[0, 1\]"):
            lib.split(bad)


def test_split_keeps_the_pieces_of_one_capture_on_one_side():
    """Curation cuts a capture into name#0, name#1, ...: all of them are trained on, or all held out."""
    import dataclasses

    lib = procedural_library(get_robot("h1"), 9, duration=1.0, seed=0)
    names = ["a#0", "a#1", "a#2", "b", "c#0", "c#1", "d", "e#0", "e#1"]
    pieces = MotionLibrary(lib.robot, lib.joint_names,
                           [dataclasses.replace(c, name=n) for c, n in zip(lib.clips, names)])
    for seed in range(8):
        train, held = pieces.split(0.4, seed=seed)
        sources = lambda part: {n.split("#")[0] for n in part.names}
        assert sources(train).isdisjoint(sources(held)) and len(sources(held)) == 2
        assert sorted(train.names + held.names) == sorted(names)


def test_split_needs_two_clips():
    with pytest.raises(ValueError, match=r"come from 1 .*use clips='all'"):
        procedural_library(get_robot("h1"), 1, duration=1.0).split(0.5)


# ------------------------------------------------------------------------------- env + library
def test_env_uses_a_saved_library(tmp_path):
    robot = get_robot("h1")
    lib = procedural_library(robot, 3, duration=2.0, seed=21)
    path = tmp_path / "mine.npz"
    lib.save(path)
    env = humanoid_wbc_v0.parallel_env("h1", mode="pose", motion_library=str(path), episode_length_s=1.0)
    try:
        task = env.task
        assert task.library.names == lib.names
        np.testing.assert_array_equal(task.library.dof_pos, lib.dof_pos)
        obs, _ = env.reset(seed=0)
        for _ in range(5):
            obs, rewards, *_ = env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
        d = robot.num_dof
        ref = obs["lower"][-task.obs_dim:][11 + 3 * d:]
        expected = lib.sample(lib.dof_pos, task.clip, task.clip_time)[0]
        np.testing.assert_allclose(ref, expected, atol=1e-6)
        assert np.isfinite(rewards["upper"])
    finally:
        env.close()


def test_library_for_the_wrong_robot_rejected(tmp_path):
    path = tmp_path / "h1_2.npz"
    procedural_library(get_robot("h1_2"), 2, duration=1.0).save(path)
    with pytest.raises(ValueError, match=f"{path}: motion library is for robot 'h1_2'"):
        humanoid_wbc_v0.parallel_env("h1", mode="pose", motion_library=str(path))


def test_names_stored_as_bytes_read_as_text(tmp_path, h1_library):
    fields = raw_fields(h1_library)
    for key in ("robot", "joint_names", "clip_names"):
        fields[key] = np.char.encode(fields[key])
    back = MotionLibrary.load(write(tmp_path / "bytes.npz", **fields))
    assert (back.robot, back.joint_names, back.names) == (h1_library.robot, h1_library.joint_names,
                                                          h1_library.names)


def test_library_naming_another_robot_rejected_even_with_matching_joints():
    """The robot field counts on its own: a file that says h1_2 is refused for h1."""
    lib = procedural_library(get_robot("h1"), 2, duration=1.0)
    renamed = MotionLibrary("h1_2", lib.joint_names, lib.clips)
    with pytest.raises(ValueError, match="is for robot 'h1_2', not 'h1'"):
        renamed.check_robot(get_robot("h1"))


def test_a_library_beyond_the_joint_ranges_is_refused():
    robot = get_robot("h1")
    lib = procedural_library(robot, 3, duration=1.0)
    knee = robot.joint_names.index("left_knee")
    far = [dataclasses.replace(c, dof_pos=c.dof_pos.copy()) for c in lib.clips]
    far[1].dof_pos[7, knee] = robot.joint_range[knee, 1] + 0.5
    with pytest.raises(ValueError, match=f"clip {lib.names[1]!r} puts left_knee at .* by more than 0.2 rad"):
        MotionLibrary("h1", lib.joint_names, far).check_robot(robot)
    far[1].dof_pos[7, knee] = robot.joint_range[knee, 1] + 0.1  # another model's limits: accepted
    MotionLibrary("h1", lib.joint_names, far).check_robot(robot)


def test_missing_library_path_rejected(tmp_path):
    with pytest.raises(FileNotFoundError, match="absent.npz"):
        humanoid_wbc_v0.parallel_env("h1", motion_library=str(tmp_path / "absent.npz"))
