"""The curriculum (base -> supervised init -> RL), its losses, the single-transformer ablation and
the recipes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

from jaeger_marl.agents.config import TrainConfig, available_recipes, load_config
from jaeger_marl.agents.curriculum import BaseKL, UpperImitation, check_stages, gaussian_kl
from jaeger_marl.agents.policy import build_policy
from jaeger_marl.agents.trainer import MappoRun, make_env
from train_fixtures import TINY, tiny_config



def tiny(recipe: str, *extra: str):
    return tiny_config(*extra, recipe=recipe)


def metric_rows(run_dir, name: str) -> list[tuple[int, float]]:
    rows = []
    for line in (run_dir / "metrics.csv").read_text().splitlines()[1:]:
        frames, key, value = line.split(",")
        if key == name:
            rows.append((int(frames), float(value)))
    return rows


def test_stage_lists_are_checked():
    check_stages(("base", "init", "rl"))
    check_stages(("rl",))
    with pytest.raises(ValueError, match="order"):
        check_stages(("rl", "base"))
    with pytest.raises(ValueError, match="needs 'base'"):
        check_stages(("init", "rl"))
    with pytest.raises(ValueError, match="distinct names"):
        check_stages(("base", "warmup"))


@pytest.mark.parametrize("settings, message", [
    (("curriculum.base_fraction=0.8", "curriculum.init_fraction=0.4"), "sum to at most 1"),
    # read only when init begins, after the whole base budget
    (("curriculum.init_amplitude=1.5",), r"curriculum.init_amplitude: amplitude_scale must be in \[0, 1\]"),
    (("curriculum.kl_coeff=-1",), "curriculum.kl_coeff must be >= 0"),
    # negative used to mean "off"; above the episode length it could never be reached
    (("curriculum.base_until_episode_s=-1",), r"base_until_episode_s must be in \[0, task.episode_length_s = 20\]"),
    (("task.episode_length_s=5", "curriculum.base_until_episode_s=6"),
     r"base_until_episode_s must be in \[0, task.episode_length_s = 5\] \(0: off\), got 6"),
    (("curriculum.init_fraction=0",), "curriculum.init_fraction is 0 while 'init' is listed"),
    # the curriculum sets it in every stage, so training ignored it while evaluation held the arms
    (("task.hold_upper_default=True",), "task.hold_upper_default is the curriculum's knob"),
])
def test_bad_curriculum_settings_fail_before_the_run_directory_exists(tmp_path, settings, message):
    cfg = tiny("jaeger", *settings)
    with pytest.raises(ValueError, match=message):
        MappoRun(cfg, tmp_path / "run", progress_bar=False)
    assert not (tmp_path / "run").exists()


def test_recipes_load_with_their_curricula():
    assert {"rl", "jaeger", "jaeger-no-init", "jaeger-single"} <= set(available_recipes())
    jaeger = load_config("quick", recipe="jaeger")
    assert jaeger.curriculum.stages == ("base", "init", "rl") and jaeger.model.architecture == "dual"
    assert load_config("quick", recipe="jaeger-no-init").curriculum.stages == ("base", "rl")
    assert load_config("quick", recipe="jaeger-single").model.architecture == "single"
    with pytest.raises(ValueError, match="unknown recipe 'nope'"):
        load_config("quick", recipe="nope")


def test_gaussian_kl_matches_torch():
    torch.manual_seed(0)
    loc, loc_b = torch.randn(5, 3), torch.randn(5, 3)
    scale, scale_b = torch.rand(5, 3) + 0.1, torch.rand(5, 3) + 0.1
    Normal = torch.distributions.Normal
    expected = torch.distributions.kl_divergence(Normal(loc, scale), Normal(loc_b, scale_b)).sum(-1)
    torch.testing.assert_close(gaussian_kl(loc, scale, loc_b, scale_b), expected)
    torch.testing.assert_close(gaussian_kl(loc, scale, loc, scale), torch.zeros(5))


def test_imitation_target_is_the_reference_in_action_units():
    cfg = tiny("jaeger")
    env = make_env(cfg, num_worlds=3)
    task = env.base_env.task
    policy = build_policy(env, cfg.model)
    td = step_mdp(env.step(policy.acting(env.reset())))
    up = task.robot.upper_idx
    expected = (task.ref_dof[:, up] - task.robot.default_pose[up]) / task.robot.action_scale
    expected = np.clip(expected, task.action_low[up], task.action_high[up])
    target = UpperImitation(policy, task, coeff=1.0).target(td)
    np.testing.assert_allclose(target.reshape(3, -1).numpy(), expected, rtol=1e-5, atol=1e-6)
    env.close()


def test_base_stage_trains_only_the_lower_body_with_the_upper_body_held(tmp_path):
    cfg = tiny("jaeger", "run.total_frames=256", "curriculum.stages=['base']")
    run = MappoRun(cfg, tmp_path / "run", progress_bar=False)
    task = run.env.base_env.task
    assert task.config.hold_upper_default
    upper0 = {k: v.clone() for k, v in run.policy.actors["upper"].state_dict().items()}
    lower0 = {k: v.clone() for k, v in run.policy.actors["lower"].state_dict().items()}
    run.train()
    run.close()
    assert {v for _, v in metric_rows(tmp_path / "run", "curriculum/stage")} == {0.0}  # base throughout
    for k, v in run.policy.actors["upper"].state_dict().items():
        torch.testing.assert_close(v, upper0[k], rtol=0, atol=0)  # no gradient reached the upper actor
    assert any(not torch.equal(v, lower0[k]) for k, v in run.policy.actors["lower"].state_dict().items())
    np.testing.assert_array_equal(task.actions[:, task.robot.upper_idx], 0.0)
    assert not metric_rows(tmp_path / "run", "loss_objective_upper")


def test_the_first_episodes_already_start_as_the_base_stage_has_them(tmp_path):
    """The collector's first reset comes after the curriculum set the base stage's knobs: in pose
    mode the upper body starts, and is referenced, at the default pose."""
    run = MappoRun(tiny("jaeger", "run.mode=pose"), tmp_path / "run", progress_bar=False)
    task = run.env.base_env.task
    up, default = task.robot.upper_idx, task.robot.default_pose[task.robot.upper_idx]
    first = run.collector._carrier["upper", "observation"][:, 0, -task.obs_dim:].numpy()
    np.testing.assert_allclose(first[:, task.reference_slice][:, up], np.broadcast_to(default, (len(first), len(up))),
                               atol=1e-6)
    np.testing.assert_allclose(task.sim.joint_pos[:, up], np.broadcast_to(default, (len(first), len(up))), atol=1e-9)
    run.close()


def test_init_stage_snapshots_the_base_and_fits_the_upper_body(tmp_path):
    cfg = tiny("jaeger", "run.total_frames=1280", "curriculum.base_fraction=0.1",
               "curriculum.init_fraction=0.85", "ppo.lr=3e-3")
    run = MappoRun(cfg, tmp_path / "run", progress_bar=False)
    curriculum, task = run.hooks["curriculum"], run.env.base_env.task
    seen = {}

    def watch():  # runs after the curriculum's own post_steps hook
        if curriculum.stage == "init" and "base" not in seen:
            base = run.companions["base"].module[0].module
            seen["base"] = {k: v.clone() for k, v in base.state_dict().items()}
            seen["lower"] = {k: v.clone() for k, v in run.policy.nets["lower"].state_dict().items()}
            seen["amplitude"] = task.config.amplitude_scale
            seen["hold"] = task.config.hold_upper_default

    def first_init_batch(batch):  # collected after the snapshot, before any init update
        if curriculum.stage == "init" and "batch" not in seen:
            seen["batch"] = batch.select(("base", "lower", "loc"), ("lower", "loc")).clone()
        base_loc = batch.get(("base", "lower", "loc"))  # the companion sleeps where nothing reads it
        seen.setdefault("base_loc", {}).setdefault(curriculum.stage, set()).add(
            "nan" if base_loc.isnan().all() else "finite" if base_loc.isfinite().all() else "mixed")

    run.trainer.register_op("post_steps", watch)
    run.trainer.register_op("pre_steps_log", first_init_batch)
    run.train()
    run.close()
    for k, v in seen["base"].items():  # the base is the lower actor as the base stage left it
        torch.testing.assert_close(v, seen["lower"][k], rtol=0, atol=0)
    # ... and it acts as that actor from its first step: it continues that actor's memory
    torch.testing.assert_close(seen["batch"]["base", "lower", "loc"], seen["batch"]["lower", "loc"],
                               rtol=0, atol=0)
    assert seen["amplitude"] == 0.5 and seen["hold"] is False
    assert seen["base_loc"] == {"base": {"nan"}, "init": {"finite"}, "rl": {"nan"}}
    imitation = [v for _, v in metric_rows(tmp_path / "run", "loss_imitation_upper")]
    assert len(imitation) >= 10 and np.mean(imitation[-3:]) < 0.7 * np.mean(imitation[:3])
    kl = [v for _, v in metric_rows(tmp_path / "run", "loss_kl_base")]
    assert all(v >= -1e-6 for v in kl) and kl[0] < 1e-3  # starts at the base: KL ~ 0
    supervised = {f for f, _ in metric_rows(tmp_path / "run", "loss_imitation_upper")}
    ppo = {f for f, _ in metric_rows(tmp_path / "run", "loss_objective_upper")}
    assert ppo and not supervised & ppo  # no batch mixes the supervised and the PPO objectives
    stages = metric_rows(tmp_path / "run", "curriculum/stage")
    assert [v for _, v in stages] == sorted(v for _, v in stages) and stages[-1][1] == 2.0
    assert task.config.amplitude_scale == 1.0


def test_a_users_loss_term_is_kept_through_every_stage(tmp_path):
    run = MappoRun(tiny("jaeger", "run.total_frames=640"), tmp_path / "run", progress_bar=False)
    actor = run.policy.nets["upper"]
    run.stepper.aux["l2"] = lambda batch: 1e-4 * sum(p.pow(2).sum() for p in actor.parameters())
    run.train()
    run.close()
    stages = {v for _, v in metric_rows(tmp_path / "run", "curriculum/stage")}
    assert stages == {0.0, 1.0, 2.0}
    assert [f for f, _ in metric_rows(tmp_path / "run", "loss_l2")] == list(range(64, 641, 64))  # every batch


def test_base_kl_reads_the_companions_record():
    cfg = tiny("jaeger")
    env = make_env(cfg, num_worlds=2, companions={"base": cfg.model})
    policy = build_policy(env, cfg.model)
    base = policy.frozen_copy("base", ("lower",))
    td = env.reset()
    with torch.no_grad():
        for _ in range(3):
            td = step_mdp(env.step(base(policy.acting(td))))
        td = base(policy.acting(td))
        assert BaseKL(policy, coeff=1.0)(td).abs() < 1e-6  # an exact copy with its own memory
        policy.nets["lower"].head.log_std.add_(0.5)  # a wider lower-body Gaussian than the base
        assert BaseKL(policy, coeff=1.0)(td) > 1e-3
    env.close()


def test_single_transformer_acts_for_the_whole_body():
    cfg = tiny("jaeger-single")
    env = make_env(cfg, num_worlds=3)
    policy = build_policy(env, cfg.model)
    assert list(policy.actors) == ["whole"]
    with torch.no_grad():
        td = env.rollout(8, policy.acting, break_when_any_done=False)
    whole = td[("whole", "action")]
    robot = env.base_env.task.robot
    torch.testing.assert_close(td[("upper", "action")], whole[..., robot.upper_idx])
    torch.testing.assert_close(td[("lower", "action")], whole[..., robot.lower_idx])
    flat = td.reshape(-1)
    dist = policy.actors["whole"].get_dist(flat.clone())
    torch.testing.assert_close(dist.log_prob(flat[("whole", "action")]), flat[("whole", "action_log_prob")],
                               rtol=1e-5, atol=1e-5)
    loc, _ = policy.gaussian(flat.clone(), "upper")
    assert loc.shape[-1] == robot.upper_idx.size
    env.close()


def test_single_transformer_in_base_learns_through_its_lower_body_dims_only(tmp_path):
    """In base the env holds the upper body: the whole-body Gaussian leaves those dimensions out
    of its log-probability and entropy, so no gradient reaches their outputs, even under a large
    entropy bonus (as none reaches the dual architecture's upper actor); from rl on they count."""
    cfg = tiny("jaeger-single", "run.total_frames=512", "curriculum.base_fraction=0.5",
               "curriculum.init_fraction=0", "curriculum.stages=['base', 'rl']", "ppo.entropy_coeff=1.0")
    run = MappoRun(cfg, tmp_path / "run", progress_bar=False)
    curriculum, head = run.hooks["curriculum"], run.policy.nets["whole"].head
    robot = run.env.base_env.task.robot
    up, low = robot.upper_idx, robot.lower_idx
    outputs = lambda: {"log_std": head.log_std.detach().clone(), "weight": head.mean[-1].weight.detach().clone(),
                       "bias": head.mean[-1].bias.detach().clone()}
    seen = {"start": outputs()}

    def after_each_update():  # the last one in base is its end, before the curriculum moves on
        seen[curriculum.stage] = outputs()

    def check_the_stored_log_prob(batch):  # the collector's log-prob is the masked one in base
        if curriculum.stage == "base" and "batch" not in seen:
            seen["batch"] = batch.reshape(-1)[:16].clone()

    run.trainer.register_op("post_optim", after_each_update)
    run.trainer.register_op("pre_steps_log", check_the_stored_log_prob)
    run.train()
    run.close()
    for key, start in seen["start"].items():
        torch.testing.assert_close(seen["base"][key][up], start[up], rtol=0, atol=0)  # held: untouched
        assert not torch.equal(seen["base"][key][low], start[low])
        assert not torch.equal(seen["rl"][key][up], start[up])  # free again in rl
    flat = seen["batch"]
    loc, scale = flat["whole", "loc"], flat["whole", "scale"]
    lower_only = torch.distributions.Normal(loc[..., low], scale[..., low]).log_prob(
        flat["whole", "action"][..., low]).sum(-1)
    torch.testing.assert_close(flat["whole", "action_log_prob"], lower_only, rtol=1e-5, atol=1e-5)
    assert run.policy.held_dims.held is None  # rl: every dimension counts


# ------------------------------------------------------------------ the rsl_rl baseline
def test_rsl_rl_vec_env_serves_the_gym_views_contract():
    from jaeger_marl.agents.rsl_rl_baseline import RslRlVecEnv, as_actor, train_config

    cfg = tiny("rsl_rl", "task.episode_length_s=0.1")
    env = RslRlVecEnv(cfg)
    task = env.task
    obs = env.get_observations()
    assert obs["policy"].shape == (4, task.config.lower_history * task.obs_dim)
    assert obs["critic"].shape == (4, task.state_dim)
    for step in range(1, 6):
        obs, rewards, dones, extras = env.step(torch.zeros(4, env.num_actions))
        assert rewards.shape == (4,) and dones.shape == (4,)
        if step < 5:  # (at step 5 the worlds restart, which clears the task's reward buffer)
            std = env.return_scale.var ** 0.5 + env.return_scale.epsilon  # scaled as MAPPO's are
            np.testing.assert_allclose(rewards.numpy() * std, task.reward, rtol=1e-5)
    # 0.1 s episodes end by truncation at step 5: reported as time-outs, then restarted in place
    assert dones.all() and extras["time_outs"].all() and (task.steps == 0).all()
    assert "/reward/alive" in extras["log"]
    rc = train_config(cfg)
    assert rc["num_steps_per_env"] * cfg.run.num_worlds == cfg.ppo.frames_per_batch
    assert rc["algorithm"]["learning_rate"] == cfg.ppo.lr and rc["algorithm"]["schedule"] == "fixed"
    # MAPPO's losses: TorchRL's ClipPPOLoss has no value clipping and normalises per minibatch
    assert not rc["algorithm"]["use_clipped_value_loss"]
    assert rc["algorithm"]["normalize_advantage_per_mini_batch"]
    # the trained MLP acts on the TorchRL env's keys, split into the two groups
    mlp = torch.nn.Linear(obs["policy"].shape[1], env.num_actions)
    env.close()
    tenv = make_env(cfg, num_worlds=2)
    td = as_actor(mlp, task.robot)(tenv.reset())
    whole = mlp(td[("lower", "observation")])
    torch.testing.assert_close(td[("upper", "action")], whole[..., task.robot.upper_idx])
    tenv.close()


def test_rsl_rl_recipe_trains_and_evaluates_through_the_cli(tmp_path, capsys):
    from jaeger_marl.cli import main

    run_dir = tmp_path / "rsl"
    args = ["train", "--recipe", "rsl_rl", "--run-dir", str(run_dir),
            *[a for s in [*TINY, "run.total_frames=100"] for a in ("--set", s)]]
    assert main(args) == 0
    rows = json.loads((run_dir / "eval.json").read_text())
    assert set(rows) == {"trained", "zero-action"} and 0.0 <= rows["trained"]["survival"] <= 1.0
    assert (run_dir / "policy.pt").is_file()
    # it learned: two iterations of 64 frames (whole batches up to 100 frames, as TorchRL's
    # collector counts them), each a full set of PPO updates that moved the actor
    from jaeger_marl.agents.rsl_rl_baseline import train_config

    algorithm = train_config(tiny("rsl_rl", "run.total_frames=100"))["algorithm"]
    first, last = (torch.load(run_dir / "rsl_rl" / f"model_{i}.pt", weights_only=False) for i in (0, 1))
    updates = {int(state["step"]) for state in last["optimizer_state_dict"]["state"].values()}
    assert last["iter"] == 1 and updates == {2 * algorithm["num_learning_epochs"] * algorithm["num_mini_batches"]}
    assert any(not torch.equal(first["actor_state_dict"][k], v) for k, v in last["actor_state_dict"].items())
    assert main(["eval", str(run_dir / "policy.pt"), "--episodes", "2", "--seconds", "0.2"]) == 0
    assert "| trained |" in capsys.readouterr().out
    assert main(args) == 2  # never overwrites a finished run
    assert "already holds" in capsys.readouterr().err


def test_rsl_rl_runs_that_fail_or_diverge_leave_nothing_to_act_with(tmp_path, monkeypatch, capsys):
    from jaeger_marl.agents import rsl_rl_baseline
    from jaeger_marl.cli import main

    def args(run_dir):
        return ["train", "--recipe", "rsl_rl", "--run-dir", str(run_dir),
                *[a for s in [*TINY, "run.total_frames=64"] for a in ("--set", s)]]

    def no_clips(*_, **__):
        raise ValueError("the motion library does not fit")

    for where in ("make_task", "OnPolicyRunner"):  # a start that fails in the env or the networks writes nothing
        with monkeypatch.context() as patch:
            patch.setattr(rsl_rl_baseline, where, no_clips)
            assert main(args(tmp_path / "failed")) == 2
        assert "does not fit" in capsys.readouterr().err and not (tmp_path / "failed").exists()

    learn = rsl_rl_baseline.OnPolicyRunner.learn

    def diverging_learn(runner, *a, **kw):
        learn(runner, *a, **kw)
        with torch.no_grad():
            next(runner.alg.get_policy().parameters()).fill_(float("nan"))

    with monkeypatch.context() as patch:
        patch.setattr(rsl_rl_baseline.OnPolicyRunner, "learn", diverging_learn)
        assert main(args(tmp_path / "diverged")) == 2
    assert "training diverged: rsl_rl's updates left non-finite values" in capsys.readouterr().err
    assert not (tmp_path / "diverged" / "policy.pt").exists()

    assert main(args(tmp_path / "good")) == 0  # a policy.pt made NaN after the fact is refused
    policy = torch.jit.load(str(tmp_path / "good" / "policy.pt"))
    with torch.no_grad():
        next(policy.parameters()).fill_(float("nan"))
    torch.jit.save(policy, str(tmp_path / "good" / "policy.pt"))
    capsys.readouterr()
    assert main(["eval", str(tmp_path / "good" / "policy.pt"), "--episodes", "1", "--seconds", "0.1"]) == 2
    assert "policy.pt: the policy's weights hold NaN or inf" in capsys.readouterr().err


# ---------------------------------------------------------------------------- distillation
@pytest.fixture(scope="module")
def teachers(tmp_path_factory):
    root = tmp_path_factory.mktemp("teachers")
    paths = {}
    # the pose teacher's task differs from the root teacher's: its own set of clips
    own_task = {"root": [], "pose": ["task.procedural_clips=6"]}
    for mode in ("root", "pose"):
        run = MappoRun(tiny("rl", f"run.mode={mode}", "run.total_frames=64", *own_task[mode]), root / mode,
                       progress_bar=False)
        run.train()
        run.close()
        paths[mode] = run.checkpoint_path
    return paths


def test_distillation_fits_the_matching_teacher_in_both_modes(teachers, tmp_path):
    from jaeger_marl.agents.distill import DistillRun

    run = DistillRun(teachers, tmp_path / "student", total_frames=640, lr=3e-3, progress_bar=False)
    torch.manual_seed(run.cfg.run.seed)  # as the root teacher's run drew its initial weights
    teacher_start = build_policy(run.envs["root"], run.cfg.model)
    assert not torch.equal(run.student.nets["lower"].head.mean[0].weight,
                           teacher_start.nets["lower"].head.mean[0].weight)
    batch = next(iter(run.collector))
    assert batch.shape[0] == 4  # two worlds per mode, concatenated
    # the recorded labels are the matching teacher's own means: here the (memoryless) upper MLP's
    for rows, mode in ((slice(0, 2), "root"), (slice(2, 4), "pose")):
        teacher_upper = run.teachers[mode].nets["upper"]
        with torch.no_grad():
            expected, _ = teacher_upper(batch[rows][("upper", "observation")])
        torch.testing.assert_close(batch[rows][("teacher", "upper", "loc")], expected)
    assert ("teacher", "lower", "loc") in batch.keys(True)
    path = run.train()
    for group in ("upper", "lower"):
        losses = [v for _, v in metric_rows(tmp_path / "student", f"loss_imitation_{group}")]
        assert len(losses) >= 4 and losses[-1] < losses[0]
    state = torch.load(path, weights_only=False)
    assert state["config"]["recipe"] == "distilled" and set(state["modules"]) == {"upper", "lower", "critic"}
    # evaluated in a mode, the student takes that mode's teacher's task (eval --mode, distill)
    student = TrainConfig.from_dict(state["config"])
    for mode in ("root", "pose"):
        student.in_mode(mode)
        teacher = TrainConfig.from_dict(torch.load(teachers[mode], weights_only=False)["config"])
        assert student.run.mode == mode and student.task == teacher.task
    assert student.task["procedural_clips"] == 6
    with pytest.raises(FileExistsError, match="already holds"):
        DistillRun(teachers, tmp_path / "student", total_frames=64, progress_bar=False)


def test_distillation_checks_the_teachers_modes(teachers, tmp_path):
    from jaeger_marl.agents.distill import DistillRun

    with pytest.raises(ValueError, match="--root: .* trained in 'pose' mode"):
        DistillRun({"root": teachers["pose"], "pose": teachers["pose"]}, tmp_path / "s", total_frames=64)
    assert not (tmp_path / "s").exists()  # nothing written for a refused run
    rsl = tmp_path / "rsl"  # a run of another recipe is not distilled into either
    rsl.mkdir()
    (rsl / "policy.pt").write_bytes(b"an rsl_rl run's policy")
    with pytest.raises(FileExistsError, match=r"already holds an rsl_rl run \(policy.pt\)"):
        DistillRun(teachers, rsl, total_frames=64)


def _retouched_teacher(path, out, *settings: tuple[str, str, object]):
    """A copy of the checkpoint at ``path`` whose saved config has (section, key, value) set."""
    state = torch.load(path, weights_only=False)
    for section, key, value in settings:
        state["config"][section][key] = value
    torch.save(state, out)
    return out


def test_distillation_refuses_teachers_of_other_histories_and_takes_one_device(teachers, tmp_path):
    from jaeger_marl.agents.distill import DistillRun

    # one student network reads both modes' observations: it used to fail in its first matmul
    longer = _retouched_teacher(teachers["pose"], tmp_path / "longer.pt", ("task", "upper_history", 5))
    with pytest.raises(ValueError, match=r"different histories \(upper, lower steps: root \(3, 15\), "
                                         r"pose \(5, 15\)\)"):
        DistillRun({"root": teachers["root"], "pose": longer}, tmp_path / "s", total_frames=64)
    assert not (tmp_path / "s").exists()
    # a teacher trained elsewhere runs on the student's device (the root teacher's), not its own
    elsewhere = _retouched_teacher(teachers["pose"], tmp_path / "gpu.pt", ("run", "device", "cuda"))
    run = DistillRun({"root": teachers["root"], "pose": elsewhere}, tmp_path / "s", total_frames=64,
                     progress_bar=False)
    assert {env.device.type for env in run.envs.values()} == {"cpu"}
    assert next(iter(run.collector)).shape[0] == 4
