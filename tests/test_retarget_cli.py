"""``jaeger-marl retarget`` / ``train-retargeter``: files in, a library the env loads out."""

from __future__ import annotations

import json
import shlex

import numpy as np
import pytest

from jaeger_marl.cli import main
from jaeger_marl.envs import humanoid_wbc_v0
from jaeger_marl.robots import get_robot
from jaeger_marl.motion.mlp import MLPRetargeter, load_default
from jaeger_marl.motion.retarget import Retargeter
from jaeger_marl.motion.sources.joint_npz import load_joint_npz, save_joint_npz
from jaeger_marl.motion.sources.procedural import procedural_motion
from jaeger_marl.task.motion_library import MotionLibrary
from motion_fixtures import one_torch_thread  # noqa: F401  (autouse fixture)


@pytest.fixture(scope="module")
def motion_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("human") / "carry.npz"
    save_joint_npz(procedural_motion(2.0, seed=1, lower=("squat",), upper=("carry",)), path)  # none curated away
    return path


def test_retarget_ik_writes_a_library_the_env_runs(tmp_path, motion_file, capsys):
    out = tmp_path / "lib.npz"
    assert main(["retarget", str(motion_file), "--robot", "h1", "--method", "ik", "--ik-iterations", "30",
                 "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    library = MotionLibrary.load(out)
    assert library.robot == "h1" and library.names == ("carry",) and (library.fps == 50.0).all()
    env = humanoid_wbc_v0.parallel_env("h1", mode="pose", motion_library=str(out), episode_length_s=1.0)
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(3):
            obs, rewards, *_ = env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
        assert all(np.isfinite(o).all() for o in obs.values()) and np.isfinite(rewards["upper"])
    finally:
        env.close()


def test_retarget_mlp_works_out_of_the_box(tmp_path, motion_file):
    out = tmp_path / "lib_mlp.npz"
    assert main(["retarget", str(motion_file), "--robot", "h1_2", "--method", "mlp", "--procedural", "1",
                 "--seed", "3", "--clip-seconds", "2", "--out", str(out)]) == 0
    library = MotionLibrary.load(out)
    assert library.robot == "h1_2" and library.names == ("carry", procedural_motion(2.0, seed=3).name)
    # the clip is the shipped MLP's retargeting of the file, as the Python API gives it
    robot = get_robot("h1_2")
    (expected,) = Retargeter(robot, load_default("h1_2")).retarget(load_joint_npz(motion_file))
    carry = slice(library.start[0], library.start[0] + library.length[0])
    np.testing.assert_allclose(library.dof_pos[carry], expected.clip.dof_pos, atol=1e-6)
    np.testing.assert_allclose(library.root_pos[carry], expected.clip.root_pos, atol=1e-6)
    low, high = robot.joint_range[:, 0], robot.joint_range[:, 1]
    assert ((library.dof_pos >= low) & (library.dof_pos <= high)).all()  # exactly, not to float32
    assert expected.keypoint_error.mean() < 0.06  # a pose that fits the human, not just any pose


def test_retarget_with_a_joint_mapping(tmp_path, motion_file):
    data = dict(np.load(motion_file))
    names = [f"j_{n}" for n in data["joint_names"]]
    theirs = tmp_path / "theirs.npz"
    np.savez(theirs, positions=data["positions"], fps=data["fps"], joint_names=np.array(names))
    mapping = tmp_path / "map.json"
    mapping.write_text(json.dumps({f"j_{n}": str(n) for n in data["joint_names"]}))
    out, canonical = tmp_path / "lib.npz", tmp_path / "canonical.npz"
    assert main(["retarget", str(theirs), "--mapping", str(mapping), "--method", "direct", "--out", str(out)]) == 0
    assert main(["retarget", str(motion_file), "--method", "direct", "--out", str(canonical)]) == 0
    mapped = MotionLibrary.load(out)
    assert mapped.names == ("theirs",)  # and every joint where the canonical file puts it:
    np.testing.assert_array_equal(mapped.dof_pos, MotionLibrary.load(canonical).dof_pos)


def test_retarget_errors_exit_2_without_writing(tmp_path, capsys):
    out = tmp_path / "lib.npz"
    assert main(["retarget", str(tmp_path / "absent.bvh"), "--out", str(out)]) == 2
    assert "absent.bvh" in capsys.readouterr().err
    assert main(["retarget", "--out", str(out)]) == 2
    assert "no input" in capsys.readouterr().err
    bad = tmp_path / "map.json"
    bad.write_text("[1, 2]")
    assert main(["retarget", "--procedural", "1", "--mapping", str(bad), "--out", str(out)]) == 2
    # options that do not apply to the method or the input are refused, not silently ignored
    assert main(["retarget", "--procedural", "1", "--weights", "w.npz", "--out", str(out)]) == 2
    assert "--weights applies to --method mlp, not ik" in capsys.readouterr().err
    assert main(["retarget", "--procedural", "1", "--method", "direct", "--smoothness", "5",
                 "--out", str(out)]) == 2
    assert "--smoothness applies to --method ik, not direct" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse's exit: NaN would have come back as all-NaN poses
        main(["retarget", "--procedural", "1", "--smoothness", "nan", "--out", str(out)])
    assert "expected a finite number >= 0, got nan" in capsys.readouterr().err
    for option, value in (("--ik-iterations", "50"), ("--threads", "2")):
        assert main(["retarget", "--procedural", "1", "--method", "mlp", option, value,
                     "--out", str(out)]) == 2
        assert f"{option} applies to --method ik, not mlp" in capsys.readouterr().err
    clip = tmp_path / "clip.npy"
    clip.write_bytes(b"")
    mapping = tmp_path / "map_ok.json"
    mapping.write_text('{"Hips": "Pelvis"}')
    assert main(["retarget", str(clip), "--mapping", str(mapping), "--out", str(out)]) == 2
    assert "clip.npy: a joint mapping applies to" in capsys.readouterr().err
    amass = tmp_path / "amass.npz"  # a female body: --smpl-gender picks another model for it
    np.savez(amass, poses=np.zeros((5, 156)), trans=np.zeros((5, 3)), betas=np.zeros(16),
             gender=np.array("female"), mocap_framerate=np.array(120.0))
    assert main(["retarget", str(amass), "--smpl-model-dir", str(tmp_path), "--smpl-gender", "neutral",
                 "--out", str(out)]) == 2
    assert "smplh/SMPLH_NEUTRAL.npz" in capsys.readouterr().err
    from jaeger_marl.motion.mlp import default_weights_path

    other = default_weights_path("h1_2")  # the weights of another robot name their file
    assert main(["retarget", "--procedural", "1", "--robot", "h1", "--method", "mlp", "--weights", str(other),
                 "--out", str(out)]) == 2
    assert f"{other}: MLP weights are for robot 'h1_2'" in capsys.readouterr().err
    assert not out.exists()


def test_the_dropped_frame_count_counts_the_resampled_frames(tmp_path, capsys):
    """A 30 fps clip whose 50 Hz length rounds differently from its floor: nothing is dropped."""
    motion = procedural_motion(2.0, seed=1)
    t = np.arange(int(2.0 * 30) + 2) / 30.0  # 62 frames at 30 fps: 2.0333 s -> 102 frames at 50 Hz
    frames = np.minimum(np.round(t * 50).astype(int), motion.num_frames - 1)
    path = tmp_path / "at30.npz"
    np.savez(path, positions=motion.positions[frames], fps=30.0, joint_names=np.array(motion.joint_names))
    out = tmp_path / "lib.npz"
    assert main(["retarget", str(path), "--method", "direct", "--out", str(out)]) == 0
    kept = int(MotionLibrary.load(out).length.sum())
    assert kept == 102 and "(0 of 102 frames dropped by curation)" in capsys.readouterr().out


def test_train_retargeter_records_its_command(tmp_path):
    out = tmp_path / "w.npz"
    assert main(["train-retargeter", "--robot", "h1", "--procedural", "1", "--seed", "1", "--clip-seconds", "2",
                 "--ik-iterations", "40", "--steps", "5", "--hidden", "16", "--unlabelled-procedural", "1",
                 "--out", str(out)]) == 0
    mlp = MLPRetargeter.load(out)
    assert mlp.robot == "h1" and mlp.weights[0].shape == (16, 45)
    assert mlp.info["unlabelled_frames"] == 2 * 100  # one 2 s clip at 50 Hz, and its mirror image
    cmd = mlp.info["command"]
    assert cmd.startswith("jaeger-marl train-retargeter") and "--steps 5" in cmd and "--procedural 1" in cmd
    assert "--unlabelled-procedural 1" in cmd and "--unlabelled-fraction 0.25" in cmd
    assert "--mirror" in cmd.split() and mlp.info["config"]["mirror"] is True
    # the recorded command runs as it stands (switches spelled --flag / --no-flag)
    again = tmp_path / "again.npz"
    argv = shlex.split(cmd)[1:]
    argv[argv.index("--out") + 1] = str(again)
    assert main([*argv, "--no-mirror"]) == 0
    assert MLPRetargeter.load(again).info["config"]["mirror"] is False
