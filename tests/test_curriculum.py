"""The curriculum (base -> supervised init -> RL), its losses, the single-transformer ablation and
the recipes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

from jaeger_marl.agents.config import available_recipes, load_config
from jaeger_marl.agents.curriculum import BaseKL, UpperImitation, check_stages, gaussian_kl
from jaeger_marl.agents.policy import build_policy
from jaeger_marl.agents.trainer import MappoRun, make_env

TINY = ["model.embed_dim=16", "model.num_heads=2", "model.hidden_size=16",
        "model.upper_hidden=[32, 16]", "model.critic_hidden=[32, 16]",
        "run.num_worlds=4", "ppo.frames_per_batch=64", "run.eval_episodes=2", "run.eval_seconds=0.5"]


def tiny(recipe: str, *extra: str):
    return load_config("quick", [*TINY, *extra], recipe=recipe)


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
    cfg = tiny("jaeger", "run.total_frames=256", "curriculum.base_fraction=1.0")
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

    run.trainer.register_op("post_steps", watch)
    run.train()
    run.close()
    for k, v in seen["base"].items():  # the base is the lower actor as the base stage left it
        torch.testing.assert_close(v, seen["lower"][k], rtol=0, atol=0)
    assert seen["amplitude"] == 0.5 and seen["hold"] is False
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
