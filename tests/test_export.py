"""ONNX export: onnxruntime acts as the torch policy does, for one robot and for a batch in the
batched env, the file describes its robot and run, a graph that strays from torch is not kept,
and bad input is named."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import onnx
import pytest
import torch

from jaeger_marl.agents import export
from jaeger_marl.agents.deploy import DeployedPolicy
from jaeger_marl.agents.onnx_policy import OnnxPolicy
from jaeger_marl.agents.policy import build_policy
from jaeger_marl.agents.trainer import make_env, make_task
from train_fixtures import tiny_config


def trained_like(recipe: str = "rl", *extra: str):
    """(config, a one-world env, policy, observation widths): tiny networks moved well away from
    their initialisation, so that the memory and every layer shape the actions."""
    torch.manual_seed(0)
    cfg = tiny_config(*extra, recipe=recipe)
    env = make_env(cfg, num_worlds=1)
    policy = build_policy(env, cfg.model)
    for net in policy.nets.values():
        for p in net.parameters():
            p.data.add_(0.1 * torch.randn_like(p))
    widths = {g: env.observation_spec[g, "observation"].shape[-1] for g in ("upper", "lower")}
    return cfg, env, policy, widths


def exported(policy, env, widths, path, config=None):
    robot = env.base_env.task.robot
    worst = export.export_onnx(policy.policy_step(), robot, widths["upper"], widths["lower"], path,
                               config=config)
    return worst, OnnxPolicy(path)


@pytest.fixture(scope="module")
def dual(tmp_path_factory):
    """(env, policy, widths, path, the export's check): one dual policy exported, without its
    configuration, for the tests that only read the file."""
    _, env, policy, widths = trained_like("rl", "task.episode_length_s=0.3")
    path = tmp_path_factory.mktemp("dual") / "policy.onnx"
    worst, _ = exported(policy, env, widths, path)
    yield env, policy, widths, path, worst
    env.close()


def test_onnxruntime_acts_as_the_deployed_policy_across_episode_resets(dual):
    env, policy, widths, path, worst_check = dual
    task, robot = env.base_env.task, env.base_env.task.robot
    onnx_policy = OnnxPolicy(path)
    assert worst_check < export.TOLERANCE
    assert onnx_policy.robot == robot.name and onnx_policy.joint_names == robot.joint_names
    np.testing.assert_array_equal(onnx_policy.default_pose, robot.default_pose)
    assert onnx_policy.action_scale == robot.action_scale
    deployed = DeployedPolicy(policy.policy_step(), robot.default_pose, robot.action_scale)
    td, resets, worst, moved = env.reset(), 0, 0.0, 0.0
    for _ in range(40):
        upper, lower = task.upper_obs[0].copy(), task.lower_obs[0].copy()
        expected = deployed.targets(upper, lower)
        targets = onnx_policy.targets(upper, lower)
        worst = max(worst, float(np.abs(targets - expected).max()))
        moved = max(moved, float(np.abs(targets - robot.default_pose).max()))
        assert np.abs(targets - robot.default_pose).max() <= robot.action_scale * (1 + 1e-6)  # clipped
        actions = (expected - robot.default_pose) / robot.action_scale
        for g, idx in (("upper", robot.upper_idx), ("lower", robot.lower_idx)):
            td[g, "action"] = torch.as_tensor(actions[idx], dtype=torch.float32).view(1, 1, -1)
        td, following = env.step_and_maybe_reset(td)
        if td["next", "done"].any():
            deployed.reset()
            onnx_policy.reset()
            resets += 1
        td = following
    assert resets >= 2 and worst < 1e-4 and moved > 0.05


def test_the_torch_deployed_policy_refuses_what_onnx_refuses_and_keeps_its_memory_clean(dual):
    """A NaN from one bad sensor sample would enter the transformer's memory and the next 15
    steps' targets; a refused step changes nothing. Other layouts are converted as OnnxPolicy's."""
    env, policy, widths, _, _ = dual
    robot = env.base_env.task.robot
    deployed = DeployedPolicy(policy.policy_step(), robot.default_pose, robot.action_scale)
    upper, lower = np.zeros(widths["upper"], np.float32), np.zeros(widths["lower"], np.float32)
    first = deployed.act(upper, lower).copy()
    deployed.reset()
    bad = lower.copy()
    bad[-1] = np.nan
    with pytest.raises(ValueError, match="lower_obs: contains NaN"):
        deployed.act(upper, bad)
    with pytest.raises(ValueError, match=r"upper_obs: expected shape \(%d,\)" % widths["upper"]):
        deployed.act(upper[:-1], lower)
    for short in (lower[:-1], lower[:0]):
        with pytest.raises(ValueError, match=r"lower_obs: \d+ values are not a whole number \(>= 1\) of steps"):
            deployed.act(upper, short)
    np.testing.assert_array_equal(deployed.act(upper.astype(np.float64).tolist(), lower.astype(np.float64)), first)


def test_a_refused_onnx_step_keeps_its_memory_clean(dual):
    """As the torch runtime's: the step after a refused one acts as the first step of an episode."""
    _, _, widths, path, _ = dual
    onnx_policy = OnnxPolicy(path, threads=np.int64(1))
    upper, lower = np.zeros(widths["upper"], np.float32), np.ones(widths["lower"], np.float32)
    first = onnx_policy.act(upper, lower).copy()
    onnx_policy.reset()
    bad = lower.copy()
    bad[3] = np.inf
    for refused in ((upper, bad), (upper[:-1], lower)):
        with pytest.raises(ValueError):
            onnx_policy.act(*refused)
    np.testing.assert_array_equal(onnx_policy.act(upper, lower), first)


def test_the_step_makes_its_tensors_on_its_networks_device():
    """A CUDA run's networks: the joint order, the bounds and the initial memory follow them
    (shown on torch's data-less "meta" device, which every build has)."""
    _, env, policy, _ = trained_like()
    for net in policy.nets.values():
        net.to("meta")
    step = policy.policy_step()
    memory, valid = step.initial_memory(2)
    assert {step.order.device.type, step.low.device.type, memory.device.type, valid.device.type} == {"meta"}
    env.close()


def test_a_failed_export_keeps_the_file_that_was_there_and_too_short_a_check_is_refused(tmp_path, monkeypatch):
    class Straying(OnnxPolicy):
        def run(self, *args):
            actions, *memory = super().run(*args)
            return actions + np.float32(1.0), *memory

    _, env, policy, widths = trained_like()
    robot = env.base_env.task.robot
    old = tmp_path / "policy.onnx"
    old.write_bytes(b"the robot's current policy")
    with pytest.raises(ValueError, match="check_steps must be at least 4"):
        export.export_onnx(policy.policy_step(), robot, widths["upper"], widths["lower"], old, check_steps=3)
    monkeypatch.setattr(export, "OnnxPolicy", Straying)
    with pytest.raises(RuntimeError, match="differ from torch"):
        exported(policy, env, widths, old)
    assert old.read_bytes() == b"the robot's current policy"
    assert [p.name for p in tmp_path.iterdir()] == ["policy.onnx"]
    env.close()


def test_the_single_transformer_architecture_exports_too(tmp_path):
    _, env, policy, widths = trained_like("jaeger-single")
    _, onnx_policy = exported(policy, env, widths, tmp_path / "single.onnx")
    step = policy.policy_step()
    memory, valid = step.initial_memory()
    rng = np.random.default_rng(0)
    with torch.inference_mode():
        for _ in range(5):
            upper, lower = (rng.standard_normal(widths[g]).astype(np.float32) for g in ("upper", "lower"))
            actions, memory, valid = step(torch.from_numpy(upper)[None], torch.from_numpy(lower)[None],
                                          memory, valid)
            np.testing.assert_allclose(onnx_policy.act(upper, lower), actions[0].numpy(), atol=1e-4)
    env.close()


@pytest.mark.parametrize("stray", [2e-3, float("nan")])
def test_a_graph_that_strays_from_torch_is_not_kept(tmp_path, monkeypatch, stray):
    """A graph whose actions differ from torch's by more than the tolerance, or are not finite,
    is refused, and neither the file nor a temporary is left."""
    class Straying(OnnxPolicy):
        def run(self, *args):
            actions, *memory = super().run(*args)
            return actions + np.float32(stray), *memory

    _, env, policy, widths = trained_like()
    monkeypatch.setattr(export, "OnnxPolicy", Straying)
    with pytest.raises(RuntimeError, match="differ from torch"):
        exported(policy, env, widths, tmp_path / "policy.onnx")
    assert list(tmp_path.iterdir()) == []
    env.close()


def test_the_check_replays_the_observations_of_the_policy_driving_the_runs_task(tmp_path, monkeypatch):
    """Given the run's task, the check also feeds the graph the windows that the task's worlds
    produce under the torch step's own actions (reset at the start and half-way)."""
    seen = []

    class Recording(OnnxPolicy):
        def run(self, upper, lower, memory, valid):
            seen.append((upper.copy(), lower.copy(), valid.copy()))
            return super().run(upper, lower, memory, valid)

    cfg, env, policy, widths = trained_like()
    env.close()
    monkeypatch.setattr(export, "OnnxPolicy", Recording)
    step, task, twin = policy.policy_step(), make_task(cfg, 3, seed=5), make_task(cfg, 3, seed=5)
    worst = export.export_onnx(step, task.robot, widths["upper"], widths["lower"], tmp_path / "p.onnx",
                               task=task, check_steps=6)
    assert worst < export.TOLERANCE and len(seen) == 3 * 6  # random batches of 1 and 3, then the task
    replayed = seen[12:]
    twin.reset()
    memory, valid = step.initial_memory(3)
    with torch.inference_mode():
        for k, (upper, lower, onnx_valid) in enumerate(replayed):
            if k == 3:
                twin.reset()
                memory, valid = step.initial_memory(3)
            assert (not onnx_valid.any()) == (k in (0, 3))  # the graph's memory starts empty there only
            np.testing.assert_array_equal(upper, twin.upper_obs)
            np.testing.assert_array_equal(lower, twin.lower_obs)
            actions, memory, valid = step(torch.from_numpy(twin.upper_obs.copy()),
                                          torch.from_numpy(twin.lower_obs.copy()), memory, valid)
            twin.step(actions.numpy())
    assert not np.array_equal(replayed[1][1], replayed[2][1])  # the robots move
    task.close(), twin.close()


def test_bad_input_and_foreign_files_are_named(dual, tmp_path):
    from jaeger_marl.agents.onnx_actor import OnnxActor

    _, _, widths, path, _ = dual
    onnx_policy = OnnxPolicy(path)
    upper, lower = np.zeros(widths["upper"]), np.zeros(widths["lower"])
    with pytest.raises(ValueError, match=r"upper_obs: expected shape \(%d,\)" % widths["upper"]):
        onnx_policy.act(upper[:-1], lower)
    with pytest.raises(ValueError, match="lower_obs: contains NaN"):
        onnx_policy.act(upper, np.full_like(lower, np.nan))
    memory, valid = np.zeros((1, *onnx_policy.metadata["memory_shape"])), np.zeros((1, 15), bool)
    with pytest.raises(ValueError, match="run takes a batch"):
        onnx_policy.run(upper, lower, memory, valid)
    with pytest.raises(ValueError, match="memory: contains NaN"):
        onnx_policy.run(upper[None], lower[None], np.full_like(memory, np.nan), valid)
    with pytest.raises(ValueError, match="memory_valid: expected booleans"):
        onnx_policy.run(upper[None], lower[None], memory, np.full((1, 15), 0.5))
    with pytest.raises(FileNotFoundError, match="missing.onnx"):
        OnnxPolicy(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="junk.onnx: not a readable ONNX model"):
        OnnxPolicy(tmp_path / "junk.onnx")
    foreign = onnx.helper.make_model(onnx.helper.make_graph(
        [onnx.helper.make_node("Identity", ["x"], ["y"])], "g",
        [onnx.helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1])],
        [onnx.helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1])]),
        opset_imports=[onnx.helper.make_opsetid("", 17)])  # onnx's newest may be past onnxruntime's
    onnx.save(foreign, tmp_path / "foreign.onnx")
    with pytest.raises(ValueError, match="not exported by jaeger-marl export"):
        OnnxPolicy(tmp_path / "foreign.onnx")
    onnx.helper.set_model_props(foreign, {"jaeger_marl": "{}"})  # the key, but not our graph
    onnx.save(foreign, tmp_path / "foreign.onnx")
    with pytest.raises(ValueError, match=r"inputs/outputs \(\('x',\), \('y',\)\)"):
        OnnxPolicy(tmp_path / "foreign.onnx")
    ours = onnx.load(path)  # our graph, its metadata cut short or not JSON
    for text, lacks in (('{"robot": "h1"}', r"\['action_scale', 'default_pose'"), ("not json", r"\['robot'")):
        onnx.helper.set_model_props(ours, {"jaeger_marl": text})
        onnx.save(ours, tmp_path / "cut.onnx")
        with pytest.raises(ValueError, match=rf"cut\.onnx: its 'jaeger_marl' metadata lacks {lacks}"):
            OnnxPolicy(tmp_path / "cut.onnx")
    memory = np.zeros((2, *onnx_policy.metadata["memory_shape"]), dtype=np.float32)
    with pytest.raises(ValueError, match=r"memory_valid: expected shape \(2, 15\)"):
        onnx_policy.run(np.zeros((2, widths["upper"])), np.zeros((2, widths["lower"])), memory,
                        np.zeros((2, 14), dtype=bool))
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        OnnxPolicy(path, threads=0)
    with pytest.raises(ValueError, match="exported without its training configuration"):
        OnnxActor(path)
    meta = dict(onnx_policy.metadata, config={"run": {"robot": "h1"}})  # edited: no upper joints
    del meta["upper_idx"]
    onnx.helper.set_model_props(ours, {"jaeger_marl": json.dumps(meta)})
    onnx.save(ours, tmp_path / "edited.onnx")
    with pytest.raises(ValueError, match=r"edited\.onnx: its metadata lacks \['upper_idx'\]"):
        OnnxActor(tmp_path / "edited.onnx")


def test_the_runtime_needs_neither_torch_nor_the_training_side(dual):
    _, _, widths, path, _ = dual
    code = f"""
import sys, numpy as np
from jaeger_marl.agents.onnx_policy import OnnxPolicy
p = OnnxPolicy({str(path)!r})
a = p.act(np.zeros({widths['upper']}), np.zeros({widths['lower']}))
assert a.shape == (len(p.joint_names),) and np.isfinite(a).all()
print(sorted(m for m in ("torch", "torchrl", "tensordict") if m in sys.modules))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_the_exported_file_acts_in_the_batched_env_as_the_training_modules(tmp_path):
    """OnnxActor (the file as a TensorDict actor, a batch of robots, the memory in the
    tensordict) writes the actions and the memory's successor that the training modules write,
    step by step across partial resets; the file carries the configuration it came from."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from jaeger_marl.agents.onnx_actor import OnnxActor
    from jaeger_marl.agents.policy import MEMORY, MEMORY_VALID

    cfg, one, policy, widths = trained_like("rl", "task.episode_length_s=0.3")
    assert cfg.run.device == "cpu"
    stored = cfg.to_dict()
    stored["run"]["device"] = "cuda"  # trained on a GPU: onnxruntime still runs on the CPU
    exported(policy, one, widths, tmp_path / "policy.onnx", config=stored)
    one.close()
    actor = OnnxActor(tmp_path / "policy.onnx")
    assert actor.config.to_dict() == cfg.to_dict()
    env = make_env(cfg, num_worlds=3)
    td, resets, worst = env.reset(), 0, 0.0
    keys = [("upper", "action"), ("lower", "action"), ("next", MEMORY), ("next", MEMORY_VALID)]
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(40):
            expected = policy.acting(td.clone())
            td = actor(td)
            for key in keys[:2]:  # the env clips actions to [-1, 1], the exported step already has
                worst = max(worst, float((td[key] - expected[key].clamp(-1, 1)).abs().max()))
            worst = max(worst, float((td[keys[2]] - expected[keys[2]]).abs().max()))
            assert torch.equal(td[keys[3]], expected[keys[3]])
            td, following = env.step_and_maybe_reset(td)
            resets += int(td["next", "done"].sum())
            td = following
    env.close()
    assert resets >= 3 and worst < 1e-4


def test_joint_range_bounds_reach_the_deployed_and_exported_policies(tmp_path):
    """With action_bounds="joint_range" the torch step and its ONNX graph clip each joint's action
    to the env's bounds for that joint, not to [-1, 1]."""
    cfg, env, policy, widths = trained_like("rl", "task.action_bounds=joint_range")
    task = env.base_env.task
    assert (task.action_high > 1.5).any() and (task.action_low < -1.5).any()
    for net in policy.nets.values():  # means far out, so that the bounds bind
        for p in net.parameters():
            p.data.mul_(8.0)
    step = policy.policy_step()
    rng = np.random.default_rng(0)
    upper = torch.as_tensor(rng.normal(size=(64, widths["upper"])), dtype=torch.float32)
    lower = torch.as_tensor(rng.normal(size=(64, widths["lower"])), dtype=torch.float32)
    with torch.no_grad():
        actions = step(upper, lower, *step.initial_memory(64))[0].numpy()
    low, high = task.action_low, task.action_high
    assert ((actions >= low) & (actions <= high)).all()
    assert (np.abs(actions) > 1.0).mean() > 0.2 and np.isclose(actions, high).any() and np.isclose(actions, low).any()
    worst, onnx = exported(policy, env, widths, tmp_path / "policy.onnx")  # kept: within export.TOLERANCE
    assert worst <= export.TOLERANCE
    onnx_actions = onnx.act(upper[0].numpy(), lower[0].numpy())
    np.testing.assert_allclose(onnx_actions, actions[0], rtol=1e-4, atol=export.TOLERANCE)
    env.close()
