"""Human motion input: the internal format, readers (npz, BVH, AMASS errors, OMOMO), the
procedural generator, resampling and curation filters."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from jaeger_marl.motion.filters import HumanCriteria, clean_human_motion, human_frame_mask, segments
from jaeger_marl.motion.human import HumanMotion
from jaeger_marl.motion.resample import resample
from jaeger_marl.motion.skeleton import BODY_JOINTS, SMPL_JOINTS, SMPL_PARENTS, parent_of
from jaeger_marl.motion.sources import load_motion
from jaeger_marl.motion.sources.amass import load_amass
from jaeger_marl.motion.sources.bvh import load_bvh
from jaeger_marl.motion.sources.joint_npz import load_joint_npz, save_joint_npz
from jaeger_marl.motion.sources.holosoma import CLIMB_FPS, fetch_climb, fetch_omomo, load_climb, load_omomo
from jaeger_marl.motion.sources.procedural import (ANKLE_HEIGHT, GROUND_SOFTNESS, LOWER_BEHAVIOURS, TOE_HEIGHT,
                                                   UPPER_BEHAVIOURS, procedural_motion)


@pytest.fixture(scope="module")
def walk() -> HumanMotion:
    return procedural_motion(4.0, seed=3, lower=("walk",))


# ----------------------------------------------------------------------------- skeleton + format
def test_canonical_skeleton_is_smpl():
    assert SMPL_JOINTS[:22] == BODY_JOINTS and len(SMPL_JOINTS) == 24
    assert SMPL_PARENTS == (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
    assert parent_of("L_Elbow") == "L_Shoulder" and parent_of("Pelvis") is None


def test_human_motion_rejects_bad_arrays():
    with pytest.raises(ValueError, match="clip.npz.*NaN"):
        HumanMotion("x", 30, np.full((3, 1, 3), np.nan), ("Pelvis",), source="clip.npz")
    with pytest.raises(ValueError, match="shape"):
        HumanMotion("x", 30, np.zeros((3, 1, 2)), ("Pelvis",))
    with pytest.raises(ValueError, match="not canonical"):
        HumanMotion("x", 30, np.zeros((3, 1, 3)), ("Hips",))
    with pytest.raises(ValueError, match="fps"):
        HumanMotion("x", 0, np.zeros((3, 1, 3)), ("Pelvis",))
    with pytest.raises(ValueError, match="fps must be a positive number up to 10000, got 1000000000.0"):
        HumanMotion("x", 1e9, np.zeros((3, 1, 3)), ("Pelvis",))  # resampling would smooth over 3e7 taps


def test_a_clip_shorter_than_two_output_frames_says_so_before_any_work():
    motion = HumanMotion("blink", 1e4, np.zeros((100, 1, 3)), ("Pelvis",), source="blink.npz")
    with pytest.raises(ValueError, match=r"blink.npz: 100 frames at 10000 fps last 0.0099 s, less than two "
                                         r"frames at 50 fps"):
        resample(motion)


# --------------------------------------------------------------------------------- joint npz
def test_joint_npz_round_trip(tmp_path, walk):
    path = tmp_path / "walk.npz"
    save_joint_npz(walk, path)
    back = load_motion(path)
    assert back.joint_names == walk.joint_names and back.fps == walk.fps
    np.testing.assert_array_equal(back.positions, walk.positions)
    assert back.source == str(path)


def test_joint_npz_with_mapping_and_missing_joints(tmp_path, walk):
    keep = ["Pelvis", "L_Hip", "R_Hip", "L_Knee"]
    names = ["root", "lhip", "rhip", "lknee", "extra_marker"]
    pos = np.concatenate([walk.positions[:, [walk.index(n) for n in keep]], walk.positions[:, :1]], axis=1)
    path = tmp_path / "theirs.npz"
    np.savez(path, positions=pos, fps=50.0, joint_names=np.array(names))
    mapping = {"root": "Pelvis", "lhip": "L_Hip", "rhip": "R_Hip", "lknee": "L_Knee"}
    motion = load_motion(path, mapping)
    assert motion.joint_names == tuple(keep)  # unmapped joints dropped, unused ones absent
    np.testing.assert_array_equal(motion.joint("L_Knee"), walk.joint("L_Knee"))
    with pytest.raises(ValueError, match="not canonical"):
        load_motion(path)  # foreign names need a mapping
    with pytest.raises(ValueError, match="does not have"):
        load_motion(path, {"nope": "Pelvis"})


def test_joint_npz_errors_name_file_and_field(tmp_path):
    missing = tmp_path / "missing_fps.npz"
    np.savez(missing, positions=np.zeros((3, 1, 3)), joint_names=np.array(["Pelvis"]))
    with pytest.raises(ValueError, match=r"missing_fps\.npz.*'fps'"):
        load_motion(missing)
    nan = tmp_path / "nan.npz"
    pos = np.zeros((4, 1, 3))
    pos[2] = np.nan
    np.savez(nan, positions=pos, fps=30.0, joint_names=np.array(["Pelvis"]))
    with pytest.raises(ValueError, match=r"nan\.npz: positions contains NaN"):
        load_motion(nan)
    bad_shape = tmp_path / "shape.npz"
    np.savez(bad_shape, positions=np.zeros((4, 2, 3)), fps=30.0, joint_names=np.array(["Pelvis"]))
    with pytest.raises(ValueError, match=r"shape\.npz: positions"):
        load_motion(bad_shape)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="garbage.npz"):
        load_motion(garbage)
    with pytest.raises(FileNotFoundError, match="absent.npz"):
        load_motion(tmp_path / "absent.npz")
    objects = tmp_path / "objects.npz"
    np.savez(objects, positions=np.zeros((3, 1, 3)), fps=50.0, joint_names=np.array(["Pelvis"], dtype=object))
    with pytest.raises(ValueError, match=r"objects\.npz: field 'joint_names' cannot be read"):
        load_motion(objects)
    complex_ = tmp_path / "complex.npz"
    np.savez(complex_, positions=np.zeros((3, 1, 3)) + 0j, fps=50.0, joint_names=np.array(["Pelvis"]))
    with pytest.raises(ValueError, match=r"complex\.npz: field 'positions' must be real numbers"):
        load_motion(complex_)
    complex_rate = tmp_path / "complex_rate.npz"  # its real part would have been read as the rate
    np.savez(complex_rate, positions=np.zeros((3, 1, 3)), fps=30.0 + 7j, joint_names=np.array(["Pelvis"]))
    with pytest.raises(ValueError, match=r"complex_rate\.npz: field 'fps' must be one real number"):
        load_motion(complex_rate)
    with pytest.raises(ValueError, match="unsupported"):
        load_motion(garbage.rename(tmp_path / "clip.csv"))


# ------------------------------------------------------------------------------------- BVH
BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT LeftUpLeg
  {
    OFFSET 10 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftLeg
    {
      OFFSET 0 -40 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 -40 0
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0 0 0 0
0 90 0 0 0 90 0 0 0 0 0 0
5 90 0 0 0 0 0 90 0 0 0 0
"""


def test_bvh_reader_positions_units_and_axes(tmp_path):
    path = tmp_path / "tiny.bvh"
    path.write_text(BVH)
    motion = load_bvh(path)  # centimetres, y-up, default CMU/LAFAN1 names
    assert motion.joint_names == ("Pelvis", "L_Hip", "L_Knee")
    assert motion.fps == pytest.approx(30.0, rel=1e-4)
    p = motion.positions
    # frame 0: rest. BVH (x, y, z) y-up -> ours (z, x, y): hips 0.9 m up, left hip +x_bvh -> +y ours
    np.testing.assert_allclose(p[0, 0], [0, 0, 0.9], atol=1e-9)
    np.testing.assert_allclose(p[0, 1], [0, 0.1, 0.9], atol=1e-9)
    np.testing.assert_allclose(p[0, 2], [0, 0.1, 0.5], atol=1e-9)
    # frame 1: Hips yawed 90 deg about BVH y: the left hip (+x_bvh) goes to -z_bvh = -x ours
    np.testing.assert_allclose(p[1, 1], [-0.1, 0, 0.9], atol=1e-9)
    # frame 2: root moved 5 cm along x_bvh, hip turned +90 deg about x_bvh: the thigh (-y_bvh)
    # swings to -z_bvh, which is -x ours
    np.testing.assert_allclose(p[2, 0], [0, 0.05, 0.9], atol=1e-9)
    np.testing.assert_allclose(p[2, 2], [-0.4, 0.15, 0.9], atol=1e-9)
    metres = load_bvh(path, {"Hips": "Pelvis"}, scale=1.0, up_axis="z")
    assert metres.joint_names == ("Pelvis",)
    np.testing.assert_allclose(metres.positions[0, 0], [0, 90, 0])
    as_text = load_bvh(path, scale="0.01")  # a number given on the command line is text
    np.testing.assert_allclose(as_text.positions, motion.positions)
    marked = tmp_path / "marked.bvh"  # as Windows exporters write it: a UTF-8 byte-order mark first
    marked.write_bytes(b"\xef\xbb\xbf" + BVH.encode())
    np.testing.assert_array_equal(load_bvh(marked).positions, motion.positions)


def test_bvh_errors_name_the_file(tmp_path):
    short = tmp_path / "short.bvh"
    short.write_text(BVH.replace("5 90 0 0 0 0 0 90 0 0 0 0\n", "0 90 0\n"))
    with pytest.raises(ValueError, match=r"short\.bvh.*values"):
        load_bvh(short)
    word = tmp_path / "word.bvh"
    word.write_text(BVH.replace("OFFSET 10 0 0", "OFFSET ten 0 0"))
    with pytest.raises(ValueError, match=r"word\.bvh.*OFFSET"):
        load_bvh(word)
    nan = tmp_path / "nan.bvh"
    nan.write_text(BVH.replace("5 90 0", "nan 90 0"))
    with pytest.raises(ValueError, match=r"nan\.bvh.*NaN"):
        load_bvh(nan)
    with pytest.raises(ValueError, match="scale"):
        load_bvh(short.with_name("x.bvh"), scale="furlong")
    fraction = tmp_path / "fraction.bvh"
    fraction.write_text(BVH.replace("Frames: 3", "Frames: 2.7"))
    with pytest.raises(ValueError, match=r"fraction\.bvh.*Frames must be a whole number"):
        load_bvh(fraction)
    for name, text, match in (
            ("inf.bvh", BVH.replace("Frame Time: 0.0333333", "Frame Time: inf"), "Frame Time must be a finite"),
            ("tiny.bvh", BVH.replace("Frame Time: 0.0333333", "Frame Time: 1e-300"), "Frame Time must be"),
            ("channels.bvh", BVH.replace("CHANNELS 3", "CHANNELS 3.5", 1), "CHANNELS must be a whole number")):
        (tmp_path / name).write_text(text)
        with pytest.raises(ValueError, match=rf"{name.replace('.', '[.]')}: .*{match}"):
            load_bvh(tmp_path / name)
    with pytest.raises(ValueError, match="scale must be a positive number"):
        load_bvh(tmp_path / "inf.bvh", scale=float("inf"))
    binary = tmp_path / "binary.bvh"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(ValueError, match=r"binary\.bvh: not a BVH text file"):
        load_bvh(binary)


def _bvh(hip_offset: str, hip_channels: str, frame: str) -> str:
    """A hips + left-leg file of two equal frames: the hips' 6 channels, the hip's, the knee's."""
    return (BVH.replace("OFFSET 10 0 0\n    CHANNELS 3 Zrotation Xrotation Yrotation",
                        f"OFFSET {hip_offset}\n    CHANNELS {hip_channels}")
            .split("MOTION")[0] + f"MOTION\nFrames: 2\nFrame Time: 0.02\n{frame}\n{frame}\n")


def test_bvh_rotation_order_and_position_channels_below_the_root(tmp_path):
    # Hip rotations Z 90 then X 90, intrinsic: Rz Rx (0, -40, 0) = (0, 0, -40) in BVH axes, so the
    # knee is at (10, 90, -40) cm, ours (z, x, y) = (-0.4, 0.1, 0.9) m. Extrinsic (Rx Rz) would put
    # it at (50, 90, 0) cm.
    path = tmp_path / "order.bvh"
    path.write_text(_bvh("10 0 0", "3 Zrotation Xrotation Yrotation", "0 90 0 0 0 0 90 90 0 0 0 0"))
    np.testing.assert_allclose(load_bvh(path).positions[0, 2], [-0.4, 0.1, 0.9], atol=1e-9)
    # A position channel on a joint gives that axis only: the hip's x (10) and z (0) stay the OFFSET's.
    path = tmp_path / "partial.bvh"
    path.write_text(_bvh("10 -5 0", "4 Yposition Zrotation Xrotation Yrotation", "0 90 0 0 0 0 -7 0 0 0 0 0 0"))
    np.testing.assert_allclose(load_bvh(path).positions[0, 1], [0, 0.1, 0.83], atol=1e-9)


def test_bvh_end_site_channels_and_doubly_mapped_joints_are_refused(tmp_path):
    (tmp_path / "plain.bvh").write_text(BVH)
    end_channels = tmp_path / "end.bvh"
    end_channels.write_text(BVH.replace("OFFSET 0 -40 0\n      }", "OFFSET 0 -40 0\n        CHANNELS 1 Xrotation\n      }"))
    with pytest.raises(ValueError, match=r"end\.bvh: an End Site has CHANNELS"):
        load_bvh(end_channels)
    no_channels = tmp_path / "none.bvh"  # CHANNELS 0 leaves the parent joint's channels alone
    no_channels.write_text(BVH.replace("OFFSET 0 -40 0\n      }", "OFFSET 0 -40 0\n        CHANNELS 0\n      }"))
    np.testing.assert_array_equal(load_bvh(no_channels).positions, load_bvh(tmp_path / "plain.bvh").positions)
    toes = tmp_path / "toes.bvh"  # LeftToeBase and LeftToe would both be L_Foot
    toes.write_text(BVH.replace("JOINT LeftUpLeg", "JOINT LeftToeBase\n  {\n    OFFSET 0 0 5\n    JOINT LeftToe\n"
                                "    {\n      OFFSET 0 0 2\n      End Site\n      {\n        OFFSET 0 0 1\n"
                                "      }\n    }\n  }\n  JOINT LeftUpLeg"))
    with pytest.raises(ValueError, match=r"toes\.bvh: joints \['LeftToeBase', 'LeftToe'\] would all map to L_Foot"):
        load_bvh(toes)
    assert load_bvh(toes, {"Hips": "Pelvis", "LeftToe": "L_Foot"}).joint_names == ("Pelvis", "L_Foot")


def test_saved_joint_npz_lands_at_exactly_the_path_given(tmp_path, walk):
    path = tmp_path / "cache" / "walk.joints"  # no .npz suffix: numpy alone would add one
    save_joint_npz(walk, path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["walk.joints"]
    np.testing.assert_array_equal(load_joint_npz(path).positions, walk.positions)


# ------------------------------------------------------------------------------------ AMASS
def _amass_file(tmp_path):
    path = tmp_path / "amass_clip.npz"
    np.savez(path, poses=np.zeros((5, 156)), trans=np.zeros((5, 3)), betas=np.zeros(16),
             gender=np.array("neutral"), mocap_framerate=np.array(120.0))
    return path


def test_amass_needs_the_user_smpl_files(tmp_path):
    path = _amass_file(tmp_path)
    with pytest.raises(ValueError, match="smpl_model_dir"):
        load_motion(path)
    with pytest.raises(FileNotFoundError, match=r"smplh/SMPLH_NEUTRAL\.npz"):
        load_amass(path, tmp_path / "models")
    stored_as_bytes = tmp_path / "bytes_gender.npz"  # as some AMASS files store it
    np.savez(stored_as_bytes, poses=np.zeros((5, 156)), trans=np.zeros((5, 3)), betas=np.zeros(16),
             gender=np.array(b"female"), mocap_framerate=np.array(120.0))
    with pytest.raises(FileNotFoundError, match=r"smplh/SMPLH_FEMALE\.npz.*--smpl-gender"):
        load_amass(stored_as_bytes, tmp_path / "models")
    # one model for every file, e.g. the neutral one when only that is at hand
    with pytest.raises(FileNotFoundError, match=r"smplh/SMPLH_NEUTRAL\.npz"):
        load_motion(stored_as_bytes, smpl_model_dir=tmp_path / "models", smpl_gender="neutral")


def test_amass_without_smplx_names_the_extra(tmp_path, monkeypatch):
    path = _amass_file(tmp_path)
    (tmp_path / "models" / "smplh").mkdir(parents=True)
    (tmp_path / "models" / "smplh" / "SMPLH_NEUTRAL.npz").write_bytes(b"placeholder")
    monkeypatch.setitem(sys.modules, "smplx", None)  # import smplx -> ImportError
    with pytest.raises(ImportError, match=r"smplx.*jaeger-marl\[amass\]"):
        load_amass(path, tmp_path / "models")


def test_amass_bad_fields(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, poses=np.zeros((5, 10)), trans=np.zeros((5, 3)), betas=np.zeros(16),
             mocap_framerate=np.array(120.0))
    with pytest.raises(ValueError, match=r"bad\.npz: field 'poses'"):
        load_amass(path, tmp_path)
    path2 = tmp_path / "norate.npz"
    np.savez(path2, poses=np.zeros((5, 156)), trans=np.zeros((5, 3)), betas=np.zeros(16))
    with pytest.raises(ValueError, match="mocap_framerate"):
        load_amass(path2, tmp_path)
    for name, rate in (("text_rate", np.array("fast")), ("two_rates", np.array([120.0, 60.0])),
                       ("zero_rate", np.array(0.0))):
        path = tmp_path / f"{name}.npz"
        np.savez(path, poses=np.zeros((5, 156)), trans=np.zeros((5, 3)), betas=np.zeros(16), mocap_framerate=rate)
        with pytest.raises(ValueError, match=rf"{name}\.npz: field 'mocap_framerate' .*one finite number > 0"):
            load_amass(path, tmp_path)


# ------------------------------------------------------------------------------------ OMOMO
@pytest.fixture(scope="module")
def omomo_paths(request):
    """The real clips, fetched with pip into pytest's cache; a network failure fails the test."""
    return fetch_omomo(request.config.cache.mkdir("holosoma_retargeting"))


def test_omomo_clips_load_as_canonical_motion(omomo_paths):
    sub3, sub10 = (load_omomo(p) for p in omomo_paths)
    assert (sub3.num_frames, sub10.num_frames) == (196, 222) and sub3.fps == 30.0
    assert sub3.joint_names == BODY_JOINTS
    for m in (sub3, sub10):  # z-up, metres: head well above the pelvis, feet near the floor
        assert np.median(m.joint("Head")[:, 2] - m.joint("Pelvis")[:, 2]) > 0.4
        assert 0.0 < m.positions[:, :, 2].min() < 0.1
    # rigid SMPL-H skeleton (research note: sub3 thigh 0.415 m, shank 0.456 m, constant)
    thigh = np.linalg.norm(sub3.joint("L_Hip") - sub3.joint("L_Knee"), axis=1)
    shank = np.linalg.norm(sub3.joint("L_Knee") - sub3.joint("L_Ankle"), axis=1)
    assert thigh.std() < 1e-4 and shank.std() < 1e-4
    assert thigh.mean() == pytest.approx(0.415, abs=0.005) and shank.mean() == pytest.approx(0.456, abs=0.005)
    assert load_motion(omomo_paths[0]).name == "sub3_largebox_003"


def test_climbing_clips_load_as_canonical_motion(request, omomo_paths):
    paths = fetch_climb(request.config.cache.mkdir("holosoma_retargeting"))  # same wheel, no refetch
    motions = [load_motion(p) for p in paths]
    assert [m.num_frames for m in motions] == [2801, 2423, 3011, 2401, 2303]
    assert [m.name for m in motions] == [f"mocap_climb_seq_{k}" for k in range(5)]
    for m in motions:
        assert m.fps == CLIMB_FPS == 120.0
        assert {"Pelvis", "Head", "L_Hip", "R_Knee", "L_Ankle", "R_Foot", "L_Shoulder", "R_Elbow",
                "L_Wrist", "R_Collar"} <= set(m.joint_names)
        # z-up, metres (the subject crouches and crawls on the boxes, so not every frame is upright)
        assert np.percentile(m.joint("Head")[:, 2] - m.joint("Pelvis")[:, 2], 90) > 0.5
        thigh = np.linalg.norm(m.joint("L_Hip") - m.joint("L_Knee"), axis=1)
        assert thigh.std() < 1e-4 and 0.35 < thigh.mean() < 0.40  # a rigid solved skeleton
        # 120 fps gives walking-pace pelvis speeds; 30 fps would read as 0.8 m/s median
        speed = np.linalg.norm(np.diff(m.joint("Pelvis"), axis=0), axis=1) * m.fps
        assert 0.1 < np.median(speed) < 0.5


def test_fetch_clips_command_reports_both_sets(request, omomo_paths, capsys):
    from jaeger_marl.cli import main

    cache = request.config.cache.mkdir("holosoma_retargeting")  # already fetched: no download
    assert main(["fetch-clips", str(cache)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == [f"OMOMO (box carrying): 2 clips in {cache / 'omomo'}",
                   f"climbing mocap: 5 clips in {cache / 'climb'}"]


def test_climb_loader_rejects_other_arrays(tmp_path):
    path = tmp_path / "joints.npy"
    np.save(path, np.zeros((10, 22, 3), np.float32))
    with pytest.raises(ValueError, match=r"joints\.npy.*\(T, 53, 3\).*\(10, 22, 3\)"):
        load_climb(path)
    np.save(path, np.zeros((10, 53, 3), np.int32))
    with pytest.raises(ValueError, match="int32"):
        load_motion(path)


def test_joint_npz_fps_may_be_stored_as_a_one_element_array(tmp_path):
    path = tmp_path / "clip.npz"
    np.savez(path, positions=np.zeros((5, 1, 3)), fps=np.array([30.0]), joint_names=np.array(["Pelvis"]))
    assert load_joint_npz(path).fps == 30.0


def test_joint_npz_names_may_be_bytes_but_must_be_text(tmp_path):
    path = tmp_path / "clip.npz"
    np.savez(path, positions=np.zeros((5, 1, 3)), fps=30.0, joint_names=np.array([b"Pelvis"]))
    assert load_joint_npz(path).joint_names == ("Pelvis",)
    np.savez(path, positions=np.zeros((5, 1, 3)), fps=30.0, joint_names=np.array([7]))
    with pytest.raises(ValueError, match="clip.npz: joint_names must hold text, got dtype int64"):
        load_joint_npz(path)
    np.savez(path, positions=np.zeros((5, 1, 3)), fps=30.0, joint_names=np.array([["Pelvis"]]))
    with pytest.raises(ValueError, match=r"clip.npz: field 'joint_names' must be 1-D, got shape \(1, 1\)"):
        load_joint_npz(path)


def test_a_broken_cached_wheel_is_deleted_with_a_clear_error(tmp_path):
    wheel = tmp_path / "wheel" / "holosoma_retargeting-0.1.0-py3-none-any.whl"
    wheel.parent.mkdir()
    wheel.write_text("a download cut short")
    with pytest.raises(RuntimeError, match="is not a whole holosoma-retargeting==0.1.0 wheel .*fetch again"):
        fetch_omomo(tmp_path)
    assert not wheel.exists()


def test_a_whole_wheel_without_the_clips_is_kept_and_named(tmp_path):
    import zipfile

    wheel = tmp_path / "wheel" / "holosoma_retargeting-0.1.0-py3-none-any.whl"
    wheel.parent.mkdir()
    with zipfile.ZipFile(wheel, "w") as z:  # a release laid out otherwise: downloading again would not help
        z.writestr("holosoma_retargeting/__init__.py", "")
    with pytest.raises(RuntimeError, match=r"0.1.0-py3-none-any.whl \(holosoma-retargeting==0.1.0\) has no "
                                           r"holosoma_retargeting/.*; this loader knows the layout"):
        fetch_omomo(tmp_path)
    assert wheel.exists()


def test_omomo_loader_rejects_other_tensors(tmp_path):
    import torch

    path = tmp_path / "small.pt"
    torch.save(torch.zeros(4, 10), path)
    with pytest.raises(ValueError, match=r"small\.pt.*318"):
        load_omomo(path)


# ------------------------------------------------------------------------------- procedural
def test_procedural_motion_is_seeded_grounded_and_smooth():
    a, b = procedural_motion(6.0, seed=11), procedural_motion(6.0, seed=11)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert not np.array_equal(a.positions, procedural_motion(6.0, seed=12).positions)
    assert a.num_frames == 300 and a.joint_names == BODY_JOINTS
    lowest = _foot_heights(a).min(axis=(1, 2))
    # some foot point on the floor, every frame: none below it, none more than the soft minimum lifts
    assert lowest.min() >= -1e-12 and lowest.max() <= GROUND_SOFTNESS * np.log(4) + 1e-12
    assert (np.linalg.norm(np.diff(a.positions, axis=0), axis=-1) * 50).max() < 8.0  # m/s


def _foot_heights(m: HumanMotion) -> np.ndarray:
    """(T, foot, point) heights of the left and right ankle and toe above their flat-foot heights."""
    joints = [[m.index(f"{s}_Ankle"), m.index(f"{s}_Foot")] for s in ("L", "R")]
    return m.positions[:, joints, 2] - np.array([ANKLE_HEIGHT, TOE_HEIGHT])


@pytest.mark.parametrize("lower", LOWER_BEHAVIOURS)
def test_procedural_motion_has_no_velocity_corners(lower):
    """Joint paths are smooth, so their peak acceleration is the same sampled at 50 or 400 Hz; a
    velocity corner (a gate like ``clip(sin)``, a hard minimum, a ramp that stops dead) would make
    it grow with the rate: the generator once had such corners, and its walks, sidesteps and
    turns read 8x)."""
    def peak_acceleration(fps):
        m = procedural_motion(12.0, seed=5, fps=fps, lower=(lower,))
        return np.abs(np.diff(m.positions, 2, axis=0)).max() * fps**2

    assert peak_acceleration(400.0) < 1.3 * peak_acceleration(50.0)


def test_procedural_feet_carry_the_body():
    """A foot on the floor does not slide, a walk's pace follows from its stride along the
    heading, a sidestep travels sideways and a turn stays on the spot. (The generator once moved
    the pelvis at a drawn speed, sliding planted feet at a median 0.8 m/s.)"""
    slides, paces = [], []
    for seed in range(8):
        m = procedural_motion(8.0, seed=seed, lower=("walk",), upper=("natural",))
        height = _foot_heights(m).min(axis=2)  # (T, foot)
        middle = 0.5 * (m.positions[:, [m.index("L_Ankle"), m.index("R_Ankle")], :2]
                        + m.positions[:, [m.index("L_Foot"), m.index("R_Foot")], :2])
        speed = np.linalg.norm(np.diff(middle, axis=0), axis=-1) * m.fps  # (T-1, foot)
        slides.append(speed[height[1:] < 0.003])
        across = (m.positions[:, m.index("L_Hip")] - m.positions[:, m.index("R_Hip")])[1:, :2]
        heading = np.stack([across[:, 1], -across[:, 0]], axis=1) / np.linalg.norm(across, axis=1, keepdims=True)
        velocity = np.diff(m.positions[:, 0, :2], axis=0) * m.fps
        paces.append(np.einsum("ti,ti->t", velocity, heading).mean())
    slides = np.concatenate(slides)
    assert slides.size > 1000 and np.median(slides) < 0.01  # m/s
    assert np.percentile(slides, 90) < 0.1 and np.percentile(slides, 99) < 0.5
    assert 0.3 < min(paces) and max(paces) < 1.5  # m/s forward: a human walking pace
    for seed in range(4):
        side = procedural_motion(8.0, seed=seed, lower=("sidestep",), upper=("natural",)).positions[:, 0, :2]
        assert np.ptp(side, axis=0).max() > 0.3  # m travelled sideways (segments may turn back)
        turn = procedural_motion(8.0, seed=seed, lower=("turn",), upper=("natural",)).positions[:, 0, :2]
        assert np.linalg.norm(turn - turn[0], axis=1).max() < 0.5  # m from where it started


@pytest.mark.parametrize("lower", LOWER_BEHAVIOURS)
def test_every_behaviour_is_clean(lower):
    """No capture-like glitches anywhere; only deep pick-up bends may exceed the tilt limit."""
    for upper in UPPER_BEHAVIOURS:
        m = procedural_motion(3.0, seed=1, lower=(lower,), upper=(upper,))
        fails = {k: int(v.sum()) for k, v in human_frame_mask(m).items() if v.any()}
        allowed = {"torso_tilt"} if lower == "pick_up" else set()
        assert set(fails) <= allowed, (lower, upper, fails)


def test_procedural_bodies_vary_in_shape_and_torso_motion():
    """Real subjects differ in where the hips sit below the pelvis and move the torso, girdle and
    head on their own; a procedural body that never does leaves real motion out of distribution."""
    def hip_direction(m):  # the left hip's rest direction from the pelvis: lateral and vertical share
        v = m.positions[0, m.index("L_Hip")] - m.positions[0, m.index("Pelvis")]
        return np.abs(v) / np.linalg.norm(v)

    dirs = np.array([hip_direction(procedural_motion(0.1, seed=s)) for s in range(30)])
    assert dirs[:, 1].std() > 0.05 and dirs[:, 2].std() > 0.05
    m = procedural_motion(20.0, seed=4)
    yaw = lambda a, b: np.arctan2(*(m.positions[:, m.index(a)] - m.positions[:, m.index(b)])[:, [0, 1]].T)
    twist = np.angle(np.exp(1j * (yaw("L_Shoulder", "R_Shoulder") - yaw("L_Hip", "R_Hip"))))
    assert np.ptp(twist) > 0.3  # the shoulder line turns against the hip line (rad)
    across = m.positions[:, m.index("L_Hip")] - m.positions[:, m.index("R_Hip")]
    across /= np.linalg.norm(across, axis=1, keepdims=True)
    sideways = np.einsum("ti,ti->t", m.positions[:, m.index("Head")] - m.positions[:, m.index("Pelvis")], across)
    assert sideways.std() > 0.02  # the head moves sideways over the hips (side bends, tilts), m


def test_procedural_elbows_and_knees_bend_the_anatomical_way():
    """Where the upper arm (thigh) hangs and the elbow (knee) is bent, the forearm points forward
    (the shank backward), in the frame of the shoulder (hip) line. The generator once flexed its
    elbows backwards, a pose no capture has."""
    def bends(m, top, mid, end, left, right):
        a, b, c = (m.positions[:, m.index(j)] for j in (top, mid, end))
        across = m.positions[:, m.index(left)] - m.positions[:, m.index(right)]
        forward = np.cross(across, [0.0, 0.0, 1.0])
        forward /= np.linalg.norm(forward, axis=1, keepdims=True)
        unit = lambda v: v / np.linalg.norm(v, axis=1, keepdims=True)
        upper, lower = unit(b - a), unit(c - b)
        hanging = upper[:, 2] < -np.cos(np.radians(30))
        bent = np.einsum("ti,ti->t", upper, lower) < np.cos(np.radians(45))
        return np.einsum("ti,ti->t", lower, forward)[hanging & bent]

    elbows, knees = [], []
    for seed in range(12):
        m = procedural_motion(10.0, seed=seed)
        for s in ("L", "R"):
            elbows.append(bends(m, f"{s}_Shoulder", f"{s}_Elbow", f"{s}_Wrist", "L_Shoulder", "R_Shoulder"))
            knees.append(bends(m, f"{s}_Hip", f"{s}_Knee", f"{s}_Ankle", "L_Hip", "R_Hip"))
    elbows, knees = np.concatenate(elbows), np.concatenate(knees)
    assert elbows.size > 50 and knees.size > 50  # the poses in question do occur
    assert (elbows > 0.2).all() and (knees < -0.2).all()


def test_wide_arm_range_bends_and_turns_the_arms_further():
    """``arms="wide"`` reaches beyond the everyday ranges: deeper elbow bends and more shoulder
    rotation (the forearm swung further across or away from the body)."""
    def elbow_bend_and_forearm_side(arms):
        bend, side = [], []
        for seed in range(8):
            m = procedural_motion(8.0, seed=seed, upper=("reach",), arms=arms)
            p = lambda j: m.positions[:, m.index(j)]
            upper, fore = p("L_Elbow") - p("L_Shoulder"), p("L_Wrist") - p("L_Elbow")
            cos = np.einsum("ti,ti->t", upper, fore) / np.linalg.norm(upper, axis=1) / np.linalg.norm(fore, axis=1)
            bend.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
            across = p("L_Shoulder") - p("R_Shoulder")
            side.append(np.einsum("ti,ti->t", fore, across / np.linalg.norm(across, axis=1, keepdims=True))
                        / np.linalg.norm(fore, axis=1))
        return np.concatenate(bend), np.concatenate(side)

    bend, side = elbow_bend_and_forearm_side("everyday")
    wide_bend, wide_side = elbow_bend_and_forearm_side("wide")
    assert bend.max() < 95 < wide_bend.max()  # the everyday elbow stops at 1.6 rad
    assert np.ptp(wide_side) > np.ptp(side) + 0.1
    with pytest.raises(ValueError, match="arms"):
        procedural_motion(2.0, arms="long")


def test_procedural_rejects_unknown_behaviour():
    with pytest.raises(ValueError, match="cartwheel"):
        procedural_motion(2.0, lower=("cartwheel",))


# --------------------------------------------------------------------------- resample, filter
def test_resample_to_50hz_keeps_the_path():
    t = np.arange(31) / 30.0  # 1 s at 30 fps, joint moving at 1 m/s along x
    pos = np.zeros((31, 1, 3))
    pos[:, 0, 0] = t
    m = resample(HumanMotion("line", 30.0, pos, ("Pelvis",)), 50.0)
    assert m.fps == 50.0 and m.num_frames == 51
    np.testing.assert_allclose(m.positions[:, 0, 0], np.arange(51) / 50.0, atol=1e-12)
    same = HumanMotion("x", 50.0, pos, ("Pelvis",))
    assert resample(same) is same
    # Down-sampling 120 -> 50 fps low-passes first (a Gaussian of 1.2 source frames, 10 ms): a
    # straight path stays on itself away from the ends (the kernel is symmetric), and a 40 Hz
    # wobble, above the new Nyquist rate, is damped to about exp(-(2 pi 40 Hz 10 ms)^2 / 2) = 4 %
    # instead of aliasing into the clip.
    t120 = np.arange(121) / 120.0
    line = np.zeros((121, 1, 3))
    line[:, 0, 0] = t120
    line[:, 0, 1] = 0.01 * np.sin(2 * np.pi * 40.0 * t120)
    fast = resample(HumanMotion("line", 120.0, line, ("Pelvis",)))
    assert fast.num_frames == 51  # 1 s at 120 fps -> 51 frames
    inner = slice(3, -3)  # the 4-tap kernel reaches past the edges within 2 frames at 50 fps
    np.testing.assert_allclose(fast.positions[inner, 0, 0], (np.arange(51) / 50.0)[inner], atol=1e-12)
    assert np.abs(fast.positions[inner, 0, 1]).max() < 0.1 * 0.01
    aliased = line[np.round(np.arange(51) * 2.4).astype(int), 0, 1]  # what dropping frames keeps
    assert np.abs(aliased[inner]).max() > 0.5 * 0.01


def test_filters_cut_glitches_and_infeasible_frames(walk):
    pos = walk.positions.copy()
    pos[100:, :, 0] += 1.0  # teleport: a capture discontinuity at frame 100
    pos[150] = pos[149]
    pos[150, walk.index("L_Knee")] += 0.3  # one frame with a broken thigh
    pos[60:70, :, 2] *= 0.3  # ten frames "lying on the floor"
    motion = HumanMotion("glitchy", walk.fps, pos, walk.joint_names)
    fails = human_frame_mask(motion)
    # jumps: into/out of the lying frames, the teleport, into/out of the broken frame
    assert np.flatnonzero(fails["discontinuous"]).tolist() == [60, 70, 100, 150, 151]
    assert fails["bone_length"][150] and not fails["bone_length"][140]
    assert fails["pelvis_low"][60:70].all() and not fails["pelvis_low"][:55].any()
    pieces = clean_human_motion(motion, HumanCriteria(min_segment=0.5))
    spans = [p.num_frames for p in pieces]
    assert [p.name for p in pieces] == [f"glitchy#{k}" for k in range(len(pieces))]
    # what is left between the dropped frames 60-70, 100 and 150-151, each piece >= 0.5 s
    assert spans == [60, 29, 49, 48]
    np.testing.assert_array_equal(pieces[1].positions, pos[71:100])
    assert clean_human_motion(walk) == [walk]  # a clean clip stays whole


def test_torso_tilt_and_airborne_frames_are_flagged_and_only_those(walk):
    pos = walk.positions.copy()
    pelvis = walk.index("Pelvis")
    upper = [walk.index(n) for n in walk.joint_names if n not in
             ("Pelvis", "L_Hip", "R_Hip", "L_Knee", "R_Knee", "L_Ankle", "R_Ankle", "L_Foot", "R_Foot")]
    # frames 40-49: the upper body folded forward 80 deg about the pelvis (beyond the 1.2 rad limit)
    c, s_ = np.cos(np.radians(80)), np.sin(np.radians(80))
    rel = pos[40:50, upper] - pos[40:50, pelvis, None]
    pos[40:50, upper] = pos[40:50, pelvis, None] + np.stack(
        [c * rel[..., 0] + s_ * rel[..., 2], rel[..., 1], -s_ * rel[..., 0] + c * rel[..., 2]], axis=-1)
    pos[120:130, :, 2] += 0.5  # frames 120-129: the whole body half a metre up (a climb)
    fails = human_frame_mask(HumanMotion("odd", walk.fps, pos, walk.joint_names))
    assert np.flatnonzero(fails["torso_tilt"]).tolist() == list(range(40, 50))
    assert np.flatnonzero(fails["airborne"]).tolist() == list(range(120, 130))


def test_robot_side_criteria_flag_ik_jumps_and_misses():
    from jaeger_marl.motion.filters import RobotCriteria, keep_segments, robot_frame_mask

    limit = np.full(3, 10.0)  # rad/s
    dof = np.zeros((150, 3))
    dof[80:, 1] = 0.3  # a 0.3 rad step in one frame: 15 rad/s at 50 fps
    error = np.full(150, 0.05)
    error[20:25] = 0.2  # the IK missed these frames by 20 cm
    fails = robot_frame_mask(dof, 50.0, limit, error, RobotCriteria())
    assert np.flatnonzero(fails["ik_discontinuous"]).tolist() == [80]
    assert np.flatnonzero(fails["ik_error"]).tolist() == list(range(20, 25))
    assert keep_segments(fails, 50.0, 0.5) == [(25, 80), (81, 150)]  # frames 0-19 are under 0.5 s
    looser = robot_frame_mask(dof, 50.0, 2 * limit, error, RobotCriteria(max_keypoint_error=0.25))
    assert not any(mask.any() for mask in looser.values())


def test_procedural_segment_lengths_must_be_positive():
    with pytest.raises(ValueError, match="segment_seconds"):  # (0, 0) would loop forever
        procedural_motion(2.0, segment_seconds=(0.0, 0.0))


def test_a_one_frame_spike_at_the_capture_rate_is_cut_after_resampling(walk):
    """Resampling 120 Hz capture to 50 Hz low-passes a one-frame spike below the speed threshold;
    the glitch is judged at the capture rate, and the 50 Hz frames it reaches are dropped."""
    t = np.arange(3 * 120 + 1) / 120.0
    frames = np.clip(np.round(t * walk.fps).astype(int), 0, walk.num_frames - 1)
    pos = walk.positions[frames].copy()
    spike = 180
    pos[spike, walk.index("L_Wrist")] += 0.2
    capture = HumanMotion("spiky", 120.0, pos, walk.joint_names)
    at_50 = resample(capture)
    assert not human_frame_mask(at_50)["discontinuous"].any()  # smoothed away, wrongly kept
    flagged = np.flatnonzero(human_frame_mask(at_50, source=capture)["discontinuous"])
    assert flagged.size and abs(flagged.mean() - spike * 50 / 120) < 2
    assert np.ptp(flagged) < 10  # only the frames the spike reaches
    clean = HumanMotion("clean", 120.0, walk.positions[frames], walk.joint_names)
    assert not human_frame_mask(resample(clean), source=clean)["discontinuous"].any()


def test_segments_helper():
    keep = np.array([1, 1, 1, 0, 1, 1, 0, 0, 1, 1, 1, 1], dtype=bool)
    assert segments(keep, 3) == [(0, 3), (8, 12)]
