"""The learning side: networks, transformer-memory invariants, the MAPPO loss, the trainer,
checkpoints and exact resume, configuration errors, evaluation."""

from __future__ import annotations

import json
import os
from collections import Counter
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp
from torchrl.trainers import TrainerHookBase

from jaeger_marl.agents.config import TrainConfig, apply, load_config
from jaeger_marl.agents.evaluate import ROOT_METRICS, evaluate
from jaeger_marl.agents.hooks import ReturnScale
from jaeger_marl.agents.mappo import GroupPPOLoss, make_gae, shared_reward
from jaeger_marl.agents.networks import GatedTransformerXL, GTrXLBlock, LowerActor, MLPActor
from jaeger_marl.agents.policy import MEMORY, MEMORY_VALID, build_policy
from jaeger_marl.agents.trainer import MappoRun, make_env
from jaeger_marl.robots import get_robot
from train_fixtures import TINY, tiny_config



# ------------------------------------------------------------------------------- networks
def test_gtrxl_shapes_and_memory_slide():
    net = GatedTransformerXL(input_dim=7, embed_dim=12, num_heads=3, num_blocks=2, memory_length=5)
    token = torch.randn(4, 7)
    memory = torch.randn(4, 5, 2, 12)
    valid = torch.tensor([[True] * 5, [False] * 5, [False, False, True, True, True], [True] * 5])
    out, new_memory, new_valid = net(token, memory, valid)
    assert out.shape == (4, 12) and new_memory.shape == (4, 5, 2, 12)
    # the window slides by one: old slots 1.. move to 0.., the newest slot is this step's
    torch.testing.assert_close(new_memory[:, :4], memory[:, 1:])
    torch.testing.assert_close(new_memory[:, 4, 0], net.embed(token))
    assert new_valid[:, -1].all() and torch.equal(new_valid[:, :4], valid[:, 1:])


def test_attention_equals_projecting_every_key():
    """The block's absorbed projections compute textbook multi-head attention (keys and values
    projected one by one), for the output and for every parameter's gradient."""
    torch.manual_seed(0)
    block = GTrXLBlock(12, 3, gru_bias=0.0)
    x = torch.randn(5, 12)
    keys = torch.cat([torch.randn(5, 6, 12), x[:, None]], dim=1)
    valid = torch.rand(5, 7) > 0.4
    valid[:, -1] = True

    def textbook() -> torch.Tensor:
        b, k, d = keys.shape
        q = block.query(block.norm_attn(x)).view(b, 1, 3, 4)
        key, value = block.key_value(block.norm_attn(keys)).view(b, k, 2, 3, 4).unbind(2)
        scores = (key * q).sum(-1).masked_fill(~valid[:, :, None], float("-inf")) / 2.0
        attended = (scores.softmax(dim=1)[..., None] * value).sum(1).reshape(b, d)
        y = block.gate_attn(x, block.out(attended))
        return block.gate_ff(y, block.ff(block.norm_ff(y)))

    weights = torch.randn(5, 12)
    outputs, grads = [], []
    for forward in (lambda: block(x, keys, valid), textbook):
        block.zero_grad()
        out = forward()
        (out * weights).sum().backward()
        outputs.append(out.detach())
        grads.append({n: p.grad.clone() for n, p in block.named_parameters()})
    torch.testing.assert_close(outputs[0], outputs[1])
    for name in grads[0]:
        torch.testing.assert_close(grads[0][name], grads[1][name], msg=name)


def test_invalid_memory_cannot_influence_output():
    """Nothing leaks across episodes: memory slots marked invalid are ignored entirely."""
    torch.manual_seed(0)
    net = GatedTransformerXL(input_dim=7, embed_dim=12, num_heads=3, num_blocks=2, memory_length=5)
    token = torch.randn(3, 7)
    valid = torch.zeros(3, 5, dtype=torch.bool)
    a = net(token, torch.randn(3, 5, 2, 12), valid)[0]
    b = net(token, 100 * torch.randn(3, 5, 2, 12), valid)[0]
    torch.testing.assert_close(a, b)
    valid[:, -2:] = True  # valid slots do matter
    assert not torch.allclose(net(token, torch.randn(3, 5, 2, 12), valid)[0],
                              net(token, torch.randn(3, 5, 2, 12), valid)[0])


def test_worlds_do_not_share_memory():
    torch.manual_seed(0)
    actor = LowerActor(9, 4, embed_dim=12, num_heads=2, num_blocks=2, memory_length=5,
                       gru_bias=0.0, hidden_size=8, init_std=0.3)
    obs = torch.randn(3, 1, 5 * 9)
    memory, valid = torch.randn(3, 5, 2, 12), torch.ones(3, 5, dtype=torch.bool)
    loc, scale, mem_out, valid_out = actor(obs, memory, valid)
    assert loc.shape == (3, 1, 4) and scale.shape == (3, 1, 4)
    assert mem_out.shape == (3, 5, 2, 12) and valid_out.shape == (3, 5)
    memory2 = memory.clone()
    memory2[1] = 3 * torch.randn(5, 2, 12)  # perturb world 1 only (a constant shift would be normalised away)
    loc2 = actor(obs, memory2, valid)[0]
    torch.testing.assert_close(loc2[[0, 2]], loc[[0, 2]])
    assert not torch.allclose(loc2[1], loc[1])


def test_logged_reward_per_step_is_the_env_reward_not_the_critics_scaled_one():
    from tensordict import TensorDict

    from jaeger_marl.agents.hooks import TrainingStats

    n, t = 2, 3
    env_reward = torch.arange(n * t, dtype=torch.float32).reshape(n, t, 1, 1)
    batch = TensorDict({"next": {
        "done": torch.zeros(n, t, 1, dtype=torch.bool),
        "reward": env_reward[:, :, 0] / 100.0,  # what AdvantageHook leaves at the root
        "upper": {"reward": env_reward}, "lower": {"reward": env_reward},
        "info": {"episode_return": torch.zeros(n, t), "episode_length": torch.zeros(n, t),
                 "diverged": torch.zeros(n, t), "reward_terms": torch.ones(n, t, 2)}}}, batch_size=[n, t])
    stats = TrainingStats(("a", "b"))(batch)
    assert stats["reward_per_step"] == pytest.approx(env_reward.mean().item())
    assert stats["reward/a"] == stats["reward/b"] == 1.0


def test_return_scale_divides_by_the_std_of_the_discounted_return():
    """A batch is scaled by the statistics that include it; scaling step by step as rewards arrive
    (the rsl_rl baseline) reaches the same statistics; a done restarts a world's return."""
    gamma, rng = 0.9, np.random.default_rng(0)
    reward = torch.as_tensor(rng.normal(1.0, 2.0, (3, 6, 1)), dtype=torch.float32)
    done = torch.zeros(3, 6, 1, dtype=torch.bool)
    done[1, 2] = True
    returns = np.zeros((3, 6))
    for w in range(3):
        running = 0.0
        for t in range(6):
            running = gamma * running + float(reward[w, t, 0])
            returns[w, t] = running
            running *= not done[w, t, 0]
    batch = ReturnScale(gamma, num_worlds=3)
    scaled = batch(TensorDict({("next", "reward"): reward, ("next", "done"): done}, batch_size=[3, 6]))
    torch.testing.assert_close(scaled, reward / returns.std(), rtol=1e-5, atol=0)
    stepwise = ReturnScale(gamma, num_worlds=3)
    for t in range(6):
        step = stepwise.scale_step(reward[:, t, 0], done[:, t, 0])
        torch.testing.assert_close(step, reward[:, t, 0] / returns[:, :t + 1].std(), rtol=1e-5, atol=0)
    assert stepwise.count == batch.count == 18
    np.testing.assert_allclose([stepwise.mean, stepwise.var], [batch.mean, batch.var], rtol=1e-9)


def test_mlp_actor_shapes_and_initial_std():
    actor = MLPActor(30, 9, [32, 16, 8], init_std=0.2)
    loc, scale = actor(torch.randn(5, 1, 30))
    assert loc.shape == (5, 1, 9)
    torch.testing.assert_close(scale, torch.full((5, 1, 9), 0.2))


# ------------------------------------------------------------------ memory through the env
def test_partial_reset_clears_only_that_worlds_memory():
    cfg = tiny_config()
    env = make_env(cfg, num_worlds=3)
    policy = build_policy(env, cfg.model)
    actor = policy.acting
    td = env.reset()
    assert not td[MEMORY_VALID].any() and not td[MEMORY].any()
    for _ in range(3):
        td = step_mdp(env.step(actor(td)))
    assert td[MEMORY_VALID][:, -3:].all() and td[MEMORY].abs().sum() > 0
    before = td[MEMORY].clone()
    td["_reset"] = torch.tensor([[False], [True], [False]])
    out = env.reset(td)
    assert not out[MEMORY_VALID][1].any() and not out[MEMORY][1].any()
    torch.testing.assert_close(out[MEMORY][[0, 2]], before[[0, 2]])
    env.close()


def test_rollout_and_update_give_the_same_distribution():
    """The PPO update re-evaluates each stored sample on its stored memory: same log-prob."""
    cfg = tiny_config()
    env = make_env(cfg)
    policy = build_policy(env, cfg.model)
    with torch.no_grad():
        td = env.rollout(16, policy.acting, break_when_any_done=False)
    flat = td.reshape(-1)
    stored = flat[("lower", "action_log_prob")].clone()
    dist = policy.actors["lower"].get_dist(flat.clone())
    torch.testing.assert_close(dist.log_prob(flat[("lower", "action")]), stored, rtol=1e-5, atol=1e-5)
    env.close()


# ---------------------------------------------------------------------------------- loss
def test_loss_decreases_on_a_fixed_batch():
    torch.manual_seed(0)
    cfg = tiny_config()
    env = make_env(cfg)
    policy = build_policy(env, cfg.model)
    with torch.no_grad():
        batch = env.rollout(32, policy.acting,
                            break_when_any_done=False)
    batch = shared_reward(batch)
    with torch.no_grad():
        make_gae(policy, cfg.ppo)(batch)
    loss = GroupPPOLoss(policy, cfg.ppo)
    flat = batch.reshape(-1)
    out = loss(flat)
    assert {"loss_objective_upper", "loss_objective_lower", "loss_critic",
            "loss_entropy_upper", "loss_entropy_lower"} <= set(out.keys())
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-3)

    def total():
        td = loss(flat)
        return sum(v for k, v in td.items() if k.startswith("loss_"))

    first = total().item()
    for _ in range(30):
        optimizer.zero_grad()
        total().backward()
        optimizer.step()
    assert total().item() < first - 0.1 * abs(first)
    env.close()


# ------------------------------------------------------------------------------- trainer
def test_two_iteration_training_run(tmp_path):
    cfg = tiny_config("run.total_frames=128", "run.torch_threads=1", "run.update_threads=2")
    process_threads = torch.get_num_threads()
    torch.set_num_threads(3)
    try:
        run = MappoRun(cfg, tmp_path / "run", progress_bar=False)
        before = {k: v.clone() for k, v in run.policy.actors["lower"].state_dict().items()}
        threads = {"collect": set(), "update": set()}  # torch's thread count seen in each phase
        run.trainer.register_op("batch_process", lambda b: threads["collect"].add(torch.get_num_threads()) or b)
        run.trainer.register_op("post_optim", lambda: threads["update"].add(torch.get_num_threads()))
        run.train()
        run.close()
        assert torch.get_num_threads() == 3  # the run gives the process its thread count back
    finally:
        torch.set_num_threads(process_threads)
    assert threads == {"collect": {1}, "update": {2}}
    assert run.trainer.collected_frames == 128
    after = run.policy.actors["lower"].state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    metrics = {line.split(",")[1] for line in rows[1:]}
    assert {"loss_critic", "kl_approx_lower", "entropy_upper", "reward_per_step",
            "reward/upper_dof_pos"} <= metrics
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["model"]["embed_dim"] == 16 and saved["run"]["total_frames"] == 128
    assert (tmp_path / "run" / "checkpoints" / "last.pt").is_file()


def _final_params(run_dir: Path) -> dict:
    state = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=False)
    return {**state["modules"], **{f"companion/{k}": v for k, v in state["companions"].items()}}


TRAIN_SCRIPT = """
import os, sys
from jaeger_marl.agents.config import load_config
from jaeger_marl.agents.trainer import MappoRun
cfg = load_config("quick", sys.argv[2:], recipe="jaeger")  # three stages
from pathlib import Path
resume = (Path(sys.argv[1]) / "checkpoints" / "last.pt").exists()
run = MappoRun(cfg, sys.argv[1], progress_bar=False, resume=resume)
die_at = int(os.environ.get("DIE_AT_FRAMES", "0"))
if die_at:  # dies like a kill (no cleanup) once this batch is trained and logged
    run.trainer.register_op("post_steps_log",
                            lambda batch: os._exit(137) if run.trainer.collected_frames >= die_at else None)
run.train()
run.close()
"""


def test_killed_run_resumes_to_the_same_result(tmp_path):
    # stages: base to 192 frames, init to 384 (the kill and the checkpoint resumed), rl to 640
    args = [*TINY, "run.total_frames=640", "run.checkpoint_every_frames=128", "curriculum.init_fraction=0.3"]
    script = tmp_path / "train.py"
    script.write_text(TRAIN_SCRIPT)
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    subprocess.run([sys.executable, str(script), str(tmp_path / "full"), *args], check=True, env=env,
                   capture_output=True)

    # killed between two checkpoints: the last is at 256 frames, the rows of 320 are logged
    died = subprocess.run([sys.executable, str(script), str(tmp_path / "cut"), *args],
                          env={**env, "DIE_AT_FRAMES": "320"}, capture_output=True)
    assert died.returncode == 137
    ckpt = tmp_path / "cut" / "checkpoints" / "last.pt"
    saved = torch.load(ckpt, weights_only=False)
    assert saved["trainer"]["collected_frames"] == 256 and saved["hooks"]["curriculum"]["index"] == 1
    assert any(line.startswith("320,") for line in (tmp_path / "cut" / "metrics.csv").read_text().splitlines())
    subprocess.run([sys.executable, str(script), str(tmp_path / "cut"), *args], check=True, env=env,
                   capture_output=True)

    full, resumed = _final_params(tmp_path / "full"), _final_params(tmp_path / "cut")
    for module in full:
        for key in full[module]:
            torch.testing.assert_close(resumed[module][key], full[module][key], rtol=0, atol=0)
    # rows logged after the checkpoint were dropped, not duplicated: the resumed log has exactly
    # the full run's rows (fps aside: the first batch after a resume has no previous one to time)
    def rows(run):
        lines = (tmp_path / run / "metrics.csv").read_text().splitlines()[1:]
        return Counter(tuple(line.split(",")[:2]) for line in lines if line.split(",")[1] != "fps")

    assert rows("cut") == rows("full")


def test_an_existing_run_is_never_overwritten(tmp_path):
    run = MappoRun(tiny_config("run.total_frames=64"), tmp_path / "a", progress_bar=False)
    run.train()
    run.close()
    before = {p.name: p.read_bytes() for p in (tmp_path / "a").rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match=r"last.pt was written with a different config \(ppo.lr: 0.0003 -> 0.01\)"):
        MappoRun(tiny_config("run.total_frames=64", "ppo.lr=1e-2"), tmp_path / "a",
                 progress_bar=False, resume=True)
    with pytest.raises(FileExistsError, match="--resume"):
        MappoRun(tiny_config("run.total_frames=64"), tmp_path / "a", progress_bar=False)
    after = {p.name: p.read_bytes() for p in (tmp_path / "a").rglob("*") if p.is_file()}
    assert after == before


def test_a_checkpoint_without_training_state_is_not_resumed(tmp_path):
    """A distilled student's checkpoint holds the config and the networks only: a resume used to
    rewrite config.json and then fail with a KeyError."""
    cfg = tiny_config("run.total_frames=64")
    run = MappoRun(cfg, tmp_path / "a", progress_bar=False)
    state = run.state_dict()
    run.close()
    student = tmp_path / "a" / "checkpoints" / "last.pt"
    student.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"config": state["config"], "modules": state["modules"]}, student)
    before = {p.name: p.read_bytes() for p in (tmp_path / "a").rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match=r"last.pt holds no training state to resume \(no optimizer, "
                                         r"trainer, collector, env, hooks, torch_rng\)"):
        MappoRun(cfg, tmp_path / "a", progress_bar=False, resume=True)
    assert {p.name: p.read_bytes() for p in (tmp_path / "a").rglob("*") if p.is_file()} == before


class _CountingHook(TrainerHookBase):
    """A user's hook with state: how many batches it has seen (at post_steps, as the savers)."""

    def __init__(self):
        self.batches = 0

    def __call__(self):
        self.batches += 1

    def register(self, trainer, name):
        trainer.register_op("post_steps", self)

    def state_dict(self):
        return {"batches": self.batches}

    def load_state_dict(self, state):
        self.batches = state["batches"]


class _Stop(Exception):
    pass


def test_a_resumed_run_restores_the_hooks_registered_after_construction(tmp_path):
    """A hook registered with register_hook runs before the checkpointer of its stage, so a
    checkpoint holds what it counted in that batch. A resumed run gives it that state when it is
    registered again, and refuses to train without it (its next checkpoint would lose it)."""
    cfg = tiny_config("run.total_frames=192", "run.checkpoint_every_frames=64")
    run = MappoRun(cfg, tmp_path / "a", progress_bar=False)
    run.register_hook("counter", counting := _CountingHook())
    def stop_after_two(batch):
        if run.trainer.collected_frames >= 128:
            raise _Stop
    run.trainer.register_op("post_steps_log", stop_after_two)  # after the checkpoint of 128 frames
    with pytest.raises(_Stop):
        run.train()
    run.close()
    saved = torch.load(tmp_path / "a" / "checkpoints" / "last.pt", weights_only=False)
    assert counting.batches == 2 and saved["hooks"]["counter"] == {"batches": 2}

    resumed = MappoRun(cfg, tmp_path / "a", progress_bar=False, resume=True)
    with pytest.raises(ValueError, match=r"last.pt holds the state of hook\(s\) \['counter'\].*register_hook"):
        resumed.train()
    resumed.register_hook("counter", again := _CountingHook())
    assert again.batches == 2
    resumed.train()
    resumed.close()
    saved = torch.load(tmp_path / "a" / "checkpoints" / "last.pt", weights_only=False)
    assert again.batches == 3 and saved["hooks"]["counter"] == {"batches": 3}


def test_a_checkpoint_from_before_a_new_setting_still_resumes(tmp_path):
    """A setting added since a checkpoint was written takes its default: the run resumes."""
    cfg = tiny_config("run.total_frames=64")
    run = MappoRun(cfg, tmp_path / "a", progress_bar=False)
    run.train()
    run.close()
    path = tmp_path / "a" / "checkpoints" / "last.pt"
    state = torch.load(path, weights_only=False)
    del state["config"]["run"]["update_threads"]  # as written before the setting existed
    torch.save(state, path)
    resumed = MappoRun(cfg, tmp_path / "a", progress_bar=False, resume=True)
    assert resumed.trainer.collected_frames == 64
    assert TrainConfig.from_dict(state["config"]).run.update_threads == TrainConfig().run.update_threads
    resumed.close()


def test_a_run_with_tuple_task_settings_resumes_from_its_config_json(tmp_path):
    """``--set "task.lin_vel_x=(0.0, 0.5)"`` is a tuple; config.json stores a list. Resuming from
    config.json (what ``train --resume`` does) must see the same config."""
    cfg = tiny_config("run.total_frames=64", "task.lin_vel_x=(0.0, 0.5)")
    run = MappoRun(cfg, tmp_path / "a", progress_bar=False)
    run.train()
    run.close()
    saved = TrainConfig.from_dict(json.loads((tmp_path / "a" / "config.json").read_text()))
    resumed = MappoRun(saved, tmp_path / "a", progress_bar=False, resume=True)
    assert resumed.trainer.collected_frames == 64
    assert tuple(resumed.env.base_env.task.config.lin_vel_x) == (0.0, 0.5)
    resumed.close()


# -------------------------------------------------------------------------------- config
@pytest.mark.parametrize("setting, message", [("run.update_threads=-1", "run.update_threads must be >= 0"),
                                              ("run.torch_threads=0", "run.torch_threads must be >= 1")])
def test_bad_thread_counts_fail_before_the_run_directory_exists(tmp_path, setting, message):
    with pytest.raises(ValueError, match=message):
        MappoRun(tiny_config(setting), tmp_path / "run", progress_bar=False)
    assert not (tmp_path / "run").exists()


def test_wrong_config_key_is_named():
    with pytest.raises(ValueError, match="ppo.lrr"):
        load_config("quick", ["ppo.lrr=1e-3"])
    with pytest.raises(ValueError, match="unknown preset 'nope'"):
        load_config("nope")
    with pytest.raises(ValueError, match="run.num_worlds: expected a number"):
        load_config("quick", ["run.num_worlds=many"])


def test_legitimate_edge_values_are_kept():
    assert load_config("quick", ["ppo.lmbda=0", "ppo.gamma=1"]).ppo.lmbda == 0.0  # one-step TD advantages
    seed = 2**64 + 1  # a float would round it, from a file and from --set alike
    assert TrainConfig.from_dict({"run": {"seed": seed}}).run.seed == seed
    assert load_config("quick", [f"run.seed={seed}"]).run.seed == seed
    assert load_config("quick", ["run.total_frames=1e5"]).run.total_frames == 100_000
    assert load_config("quick", ["model.upper_hidden=[64, 32]"]).model.upper_hidden == (64, 32)
    assert load_config("quick", ["mode_tasks={'pose': {'procedural_clips': 6}}"]).mode_tasks == \
        {"pose": {"procedural_clips": 6}}
    with pytest.raises(ValueError, match=r"upper_hidden\[0\]: expected a whole number, got 64.5"):
        load_config("quick", ["model.upper_hidden=[]", "model.upper_hidden=[64.5]"])  # typed as the default's
    with pytest.raises(ValueError, match="run.seed: expected a number, got True"):  # JSON's true is not 1
        TrainConfig.from_dict({"run": {"seed": True}})
    with pytest.raises(ValueError, match="run.seed: expected a whole number, got '1e400'"):  # inf
        TrainConfig.from_dict({"run": {"seed": "1e400"}})
    with pytest.raises(ValueError, match="ppo.lr: expected a number"):  # no float that large
        TrainConfig.from_dict({"ppo": {"lr": 10**400}})


def test_cli_reports_bad_config(capsys):
    from jaeger_marl.cli import main

    assert main(["train", "--preset", "quick", "--set", "model.embed=3"]) == 2
    assert "model.embed" in capsys.readouterr().err


@pytest.mark.parametrize("setting,message", [
    ("run.num_worlds=0", "run.num_worlds must be >= 1"),
    ("run.total_frames=-5", "run.total_frames must be >= 1"),
    ("ppo.lr=-1", "ppo.lr must be > 0"),
    ("ppo.num_minibatches=5", "must be a multiple of ppo.num_minibatches (5)"),
    ("task.bogus=1", "task: unknown task option(s) ['bogus']"),
    ("task.gait_period=0", "gait_period must be > 0"),
    ("task.motion_library='missing.npz'", "motion library not found"),
    ("run.num_worlds=4.7", "run.num_worlds: expected a whole number, got '4.7'"),
    ("run.total_frames=inf", "run.total_frames: expected a whole number, got 'inf'"),
    ("ppo.gamma=2", "ppo.gamma must be in [0, 1], got 2.0"),
    ("run.num_worlds=5", "ppo.frames_per_batch (1536) must be a multiple of run.num_worlds (5)"),
    ("ppo.max_grad_norm=nan", "ppo.max_grad_norm must be a finite number, got nan"),
    ("model.init_std=0", "model.init_std must be > 0, got 0.0"),
    ("ppo.betas=[0.9,1.0]", "ppo.betas must be two numbers in [0, 1), got [0.9, 1.0]"),
    ("ppo.betas=(0.9,'a')", "ppo.betas[1]: expected a number, got 'a'"),
    ("model.upper_hidden=(128.5,64)", "model.upper_hidden[0]: expected a whole number, got 128.5"),
    ("model.critic_hidden=[64,0]", "model.critic_hidden: every width must be >= 1, got [64, 0]"),
    ("model.upper_hidden=(1,", "model.upper_hidden: expected a list, got '(1,'"),
    ("run.seed=-3", "run.seed must be >= 0, got -3"),
    ("run.seed=+-5", "run.seed: expected a number, got '+-5'"),
    ("model.upper_hidden={[1]}", "model.upper_hidden: expected a list, got '{[1]}'"),
])
def test_a_failed_start_is_one_line_and_leaves_no_run_directory(tmp_path, monkeypatch, capsys, setting, message):
    from jaeger_marl.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["train", "--mode", "pose", "--set", setting]) == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_resume_refuses_other_options_and_names_config_changes(tmp_path, capsys):
    from jaeger_marl.cli import main

    assert main(["train", "--resume", str(tmp_path), "--set", "run.total_frames=100", "--preset", "cpu"]) == 2
    assert "it takes no --preset, --set" in capsys.readouterr().err
    for broken in ('{"run": {"num_worl', "[1]", '{"task": 5}', '{"mode_tasks": {"root": 5}}',
                   '{"model": {"upper_hidden": "(1,"}}'):  # truncated, not a table, no table where one belongs
        (tmp_path / "config.json").write_text(broken)
        assert main(["train", "--resume", str(tmp_path)]) == 2
        assert capsys.readouterr().err.startswith(f"jaeger-marl: error: {tmp_path / 'config.json'}: ")


def test_a_diverging_update_stops_the_run_and_never_reaches_a_checkpoint(tmp_path):
    from jaeger_marl import TrainingDiverged

    run = MappoRun(tiny_config("run.total_frames=640", "run.checkpoint_every_frames=64"), tmp_path / "run",
                   progress_bar=False)
    critic = run.policy.critic
    # from the fourth batch on, a NaN loss term: its gradients make every parameter NaN
    run.stepper.aux["poison"] = lambda batch: (float("nan") if run.trainer.collected_frames >= 256 else 0.0) * \
        sum(p.sum() for p in critic.parameters())
    with pytest.raises(TrainingDiverged, match="training diverged at 256 frames: .* non-finite values in upper"
                                               ".* start a new run with a lower ppo.lr"):
        run.train()
    run.close()
    saved = torch.load(run.checkpoint_path, weights_only=False)
    assert saved["trainer"]["collected_frames"] == 192  # the last good one is kept
    assert all(v.isfinite().all() for m in saved["modules"].values() for v in m.values() if v.is_floating_point())


def test_a_checkpoint_that_does_not_fit_its_config_or_is_not_finite_is_refused(tmp_path):
    from jaeger_marl.agents.cli import load_policy

    run = MappoRun(tiny_config("run.total_frames=64"), tmp_path / "run", progress_bar=False)
    run.train()
    run.close()
    good = torch.load(run.checkpoint_path, weights_only=False)

    def broken(name, change):
        state = {**good, "config": json.loads(json.dumps(good["config"])),
                 "modules": {k: dict(v) for k, v in good["modules"].items()}}
        change(state)
        torch.save(state, tmp_path / name)
        return tmp_path / name

    other_sizes = broken("sizes.pt", lambda s: s["config"]["model"].update(upper_hidden=[16, 16]))
    with pytest.raises(ValueError, match=r"sizes.pt: the 'upper' weights do not fit the checkpoint's own "
                                         r"config \(RuntimeError: Error\(s\) in loading state_dict"):
        load_policy(other_sizes)
    key = next(iter(good["modules"]["lower"]))
    diverged = broken("nan.pt", lambda s: s["modules"]["lower"].update({key: torch.full_like(
        good["modules"]["lower"][key], float("nan"))}))
    with pytest.raises(ValueError, match=rf"nan.pt: the 'lower' weights hold NaN or inf \({key};"):
        load_policy(diverged)
    with pytest.raises(ValueError, match="text.pt: its config: a config is a table of settings, got str"):
        load_policy(broken("text.pt", lambda s: s.update(config="x")))


def test_a_run_never_lands_in_another_recipes_run(tmp_path, capsys):
    from jaeger_marl.cli import main

    rsl = tmp_path / "rsl"
    rsl.mkdir()
    (rsl / "policy.pt").write_bytes(b"an rsl_rl run's policy")
    (rsl / "config.json").write_text("{}")
    with pytest.raises(FileExistsError, match=r"already holds an rsl_rl run \(policy.pt\)"):
        MappoRun(tiny_config("run.total_frames=64"), rsl, progress_bar=False)
    mappo = tmp_path / "mappo"
    (mappo / "checkpoints").mkdir(parents=True)
    (mappo / "checkpoints" / "last.pt").write_bytes(b"a checkpoint")
    (mappo / "config.json").write_text("{}")
    assert main(["train", "--recipe", "rsl_rl", "--run-dir", str(mappo), "--set", "run.total_frames=64"]) == 2
    assert "already holds a run (checkpoints/last.pt)" in capsys.readouterr().err
    assert (rsl / "config.json").read_text() == (mappo / "config.json").read_text() == "{}"


def test_relative_motion_library_is_stored_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = load_config("quick", ["task.motion_library='lib.npz'"])
    assert cfg.task["motion_library"] == str(tmp_path / "lib.npz")


def test_overrides_reach_the_task():
    cfg = load_config("quick", ["task.terrain=rough", "task.upper_history=4"])
    env = make_env(cfg, num_worlds=1)
    assert env.base_env.task.config.terrain == "rough"
    assert env.observation_spec["upper", "observation"].shape[-1] == 4 * env.base_env.task.obs_dim
    env.close()


@pytest.mark.parametrize("override", ["task.reward_weights={'alive': 0}", "task.reward_weights.alive=0"])
def test_an_override_inside_a_preset_table_keeps_its_other_keys(override):
    """The cpu preset's termination weight stayed only if the alive override did not replace
    the whole reward_weights table (it fell back to 0 silently)."""
    preset = load_config("cpu").task["reward_weights"]
    assert preset["termination"] == -500 and preset["alive"] == 50
    cfg = load_config("cpu", [override])
    assert cfg.task["reward_weights"] == {**preset, "alive": 0}
    data = {"task": {"reward_weights": {"alive": 1.0}}}
    saved = TrainConfig.from_dict(data)
    apply(saved, {"task": {"reward_weights": {"termination": -1.0}}})
    assert data == {"task": {"reward_weights": {"alive": 1.0}}}  # the caller's table is not edited


@pytest.mark.parametrize("recipe", ["rl", "jaeger-single"])
def test_deployed_policy_acts_as_the_training_modules_across_episode_resets(recipe):
    """DeployedPolicy (plain torch, its own memory) gives the deterministic actions of the
    training modules step by step, for both architectures (each joint's action in its place),
    and its reset() after acting starts a new episode cleanly."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from jaeger_marl.agents.deploy import DeployedPolicy

    torch.manual_seed(0)
    cfg = tiny_config("task.episode_length_s=0.3", recipe=recipe)
    env = make_env(cfg, num_worlds=1)
    task, robot = env.base_env.task, env.base_env.task.robot
    policy = build_policy(env, cfg.model)
    for net in policy.nets.values():  # weights far from the initialisation, so memory matters
        for p in net.parameters():
            p.data.add_(0.3 * torch.randn_like(p))
    deployed = DeployedPolicy(policy.policy_step(), robot.default_pose, robot.action_scale)
    td, resets, worst = env.reset(), 0, 0.0
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(40):
            targets = deployed.targets(task.upper_obs[0].copy(), task.lower_obs[0].copy())
            td = policy.acting(td)
            action = np.zeros(robot.num_dof, dtype=np.float32)
            for g, idx in (("upper", robot.upper_idx), ("lower", robot.lower_idx)):
                action[idx] = td[g, "action"][0, 0].numpy()
            expected = robot.default_pose + robot.action_scale * np.clip(action, -1.0, 1.0)
            worst = max(worst, float(np.abs(targets - expected).max()))
            td, following = env.step_and_maybe_reset(td)
            if td["next", "done"].any():
                deployed.reset()
                resets += 1
            td = following
    env.close()
    assert resets >= 2 and worst < 1e-5


# ------------------------------------------------------------------------------ evaluation
def test_zero_action_evaluation_is_deterministic_and_bounded():
    cfg = tiny_config()
    a = evaluate(cfg, None, episodes=3, seconds=1.0, seed=7)
    b = evaluate(cfg, None, episodes=3, seconds=1.0, seed=7)
    assert a == b
    assert set(ROOT_METRICS) <= set(a)
    assert 0.0 <= a["survival"] <= 1.0 and 0.0 < a["mean_survival_s"] <= 1.0
    assert all(np.isfinite(a[k]) and a[k] >= 0 for k in ROOT_METRICS)
    assert np.isfinite(a["mean_return"]) and a["mean_return"] != 0.0


def test_evaluation_keeps_torch_on_the_collection_threads_and_gives_them_back():
    cfg = tiny_config("run.torch_threads=1")
    robot = get_robot(cfg.run.robot)
    joints = {"upper": robot.upper_idx, "lower": robot.lower_idx}
    seen = set()

    def zero_actor(td):  # what a policy sees of torch's thread count while the worlds step
        seen.add(torch.get_num_threads())
        for group, idx in joints.items():
            td.set((group, "action"), torch.zeros(*td.batch_size, 1, idx.size))
        return td

    process_threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        evaluate(cfg, zero_actor, episodes=2, seconds=0.2, seed=7)
        assert seen == {1} and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(process_threads)


def test_evaluation_return_sums_the_reward_until_the_fall(monkeypatch):
    """mean_return = the task's shared reward summed per robot while it is up (the step it falls
    on included), whatever the per-step numbers are."""
    from jaeger_marl.task.core import WbcTask

    seen = []
    step = WbcTask.step

    def recording_step(task, *args, **kwargs):
        out = step(task, *args, **kwargs)
        seen.append((task.reward.copy(), task.terminated.copy()))
        return out

    monkeypatch.setattr(WbcTask, "step", recording_step)
    result = evaluate(tiny_config(), None, episodes=3, seconds=3.0, seed=7)
    alive, expected = np.ones(3, dtype=bool), np.zeros(3)
    for reward, terminated in seen:
        expected += np.where(alive, reward, 0.0)
        alive &= ~terminated
    assert not alive.all()  # zero actions fall within 3 s: the cut-off at the fall is exercised
    assert result["mean_return"] == pytest.approx(expected.mean())


def test_pose_evaluation_stops_scoring_a_robot_when_its_clip_ends(monkeypatch):
    """A pose episode also ends with its clip (truncated); nothing resets the robot, so its later
    frames, which track a frozen last frame, must not count, and it has not fallen."""
    import jaeger_marl.agents.evaluate as evaluation

    cfg = tiny_config("run.mode=pose", "task.max_roll_pitch=100.0", "task.min_base_height=-100.0")
    seen, frame_errors = [], evaluation.frame_errors

    def recording(task):
        errors = frame_errors(task)
        seen.append((task.truncated.copy(), task.terminated.copy(), errors["E_lower_j"], task.dt))
        return errors

    monkeypatch.setattr(evaluation, "frame_errors", recording)
    result = evaluation.evaluate(cfg, None, episodes=6, seconds=6.0, seed=1)
    running, frames, sums = np.ones(6, dtype=bool), np.zeros(6), np.zeros(6)
    for truncated, terminated, error, dt in seen:
        assert not terminated.any()  # falls are switched off
        frames += running
        sums += np.where(running, error, 0.0)
        running &= ~truncated
    assert not running.all()  # some clip ended before the 6 s: the cut-off is exercised
    assert result["survival"] == 1.0
    assert result["mean_survival_s"] == pytest.approx(frames.mean() * dt)
    assert result["mean_survival_s"] < 6.0 - dt
    assert result["E_lower_j"] == pytest.approx((sums / frames).mean())


def test_cli_train_eval_play_export(tmp_path, capsys, monkeypatch):
    from jaeger_marl.cli import main

    run_dir = tmp_path / "run"
    sets = [a for s in [*TINY, "run.total_frames=128"] for a in ("--set", s)]
    assert main(["train", "--preset", "quick", *sets, "--run-dir", str(run_dir)]) == 0
    out = capsys.readouterr().out
    assert "| trained |" in out and "| zero-action |" in out and str(run_dir) in out
    rows = json.loads((run_dir / "eval.json").read_text())
    assert set(rows) == {"trained", "zero-action"} and set(ROOT_METRICS) <= set(rows["trained"])
    assert (run_dir / "learning_curve.png").stat().st_size > 0
    ckpt = str(run_dir / "checkpoints" / "last.pt")
    assert main(["eval", ckpt, "--episodes", "2", "--seconds", "0.4"]) == 0
    assert "E_root_lin_vel" in capsys.readouterr().out
    video = tmp_path / "play.mp4"
    assert main(["play", ckpt, "--video", str(video), "--seconds", "0.3", "--width", "160",
                 "--height", "120"]) == 0
    import imageio.v2 as imageio

    frames = imageio.mimread(video)
    assert len(frames) == 15 and frames[0].shape == (120, 160, 3)  # 0.3 s at 50 Hz, the size asked
    assert np.abs(frames[-1].astype(int) - frames[0]).mean() > 0.5  # the robot moved on screen
    assert sorted(p.name for p in tmp_path.iterdir()) == ["play.mp4", "run"]  # no temporary left
    from jaeger_marl.agents import trainer

    modes, make_env_ = [], trainer.make_env  # play --mode acts in the other mode (a student's both)
    monkeypatch.setattr(trainer, "make_env", lambda cfg, **kw: modes.append(cfg.run.mode) or make_env_(cfg, **kw))
    assert main(["play", ckpt, "--video", str(video), "--seconds", "0.1", "--width", "64", "--height",
                 "48", "--mode", "pose"]) == 0 and modes[-1] == "pose"
    assert "trained in root mode only; it acts in pose mode on its own run's task" in capsys.readouterr().err
    monkeypatch.setattr(trainer, "make_env", make_env_)
    assert main(["play", ckpt, "--video", str(tmp_path / "odd.mp4"), "--width", "161"]) == 2
    assert "even sides" in capsys.readouterr().err and not (tmp_path / "odd.mp4").exists()
    assert main(["eval", str(tmp_path / "missing.pt")]) == 2
    with pytest.raises(SystemExit):  # argparse refuses these before any work
        main(["eval", ckpt, "--json", str(tmp_path)])  # a folder
    with pytest.raises(SystemExit):
        main(["export", ckpt, "--out", str(tmp_path / "policy.txt")])  # eval reads only .onnx
    with pytest.raises(SystemExit):
        main(["play", ckpt, "--width", "0"])
    with pytest.raises(SystemExit):  # a file where the folder would be: found before the rendering
        main(["play", ckpt, "--video", str(video / "clip.mp4")])
    err = capsys.readouterr().err
    assert f"--json: {tmp_path} is a folder" in err and "policy.txt: expected a .onnx file" in err
    assert "--width: expected a number >= 1" in err
    assert f"--video: {video / 'clip.mp4'}: {video} is a file, not a folder" in err
    onnx_path = tmp_path / "deploy" / "policy.onnx"
    assert main(["export", ckpt, "--out", str(onnx_path)]) == 0
    assert "onnxruntime's actions match torch's" in capsys.readouterr().out
    assert [p.name for p in onnx_path.parent.iterdir()] == ["policy.onnx"]  # no temporary left
    from jaeger_marl.agents.onnx_policy import OnnxPolicy

    assert OnnxPolicy(onnx_path).joint_names == get_robot("h1").joint_names
    # the file scores as its checkpoint does, in the checkpoint's own evaluation
    for source, out in ((ckpt, "ckpt.json"), (str(onnx_path), "onnx.json")):
        assert main(["eval", source, "--episodes", "2", "--seconds", "0.4", "--json", str(tmp_path / out)]) == 0
    rows = {out: json.loads((tmp_path / out).read_text())["trained"] for out in ("ckpt.json", "onnx.json")}
    assert rows["onnx.json"] == pytest.approx(rows["ckpt.json"], rel=1e-4)
    assert main(["eval", ckpt, "--seconds", "0.01"]) == 2  # rounds to no step: every error was NaN
    assert "an episode of 0.01 s rounds to no policy step of 0.02 s" in capsys.readouterr().err
    # a run trained on a GPU is scored and exported on a machine without one
    saved = torch.load(ckpt, weights_only=False)
    saved["config"]["run"]["device"] = "cuda"
    torch.save(saved, tmp_path / "gpu.pt")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert main(["eval", str(tmp_path / "gpu.pt"), "--episodes", "2", "--seconds", "0.4",
                 "--json", str(tmp_path / "gpu.json")]) == 0
    assert json.loads((tmp_path / "gpu.json").read_text())["trained"] == pytest.approx(rows["ckpt.json"], rel=1e-4)
    assert main(["export", str(tmp_path / "gpu.pt"), "--out", str(tmp_path / "gpu.onnx")]) == 0
    assert OnnxPolicy(tmp_path / "gpu.onnx").metadata["config"]["run"]["device"] == "cpu"
    from jaeger_marl.agents import export

    monkeypatch.setattr(export, "TOLERANCE", -1.0)  # no graph matches: the refusal is one line
    assert main(["export", ckpt, "--out", str(tmp_path / "stray.onnx")]) == 2
    assert "actions differ from torch's" in capsys.readouterr().err and not (tmp_path / "stray.onnx").exists()
    monkeypatch.undo()

    real = export.importlib.util.find_spec  # as without [deploy]: no onnx packages
    monkeypatch.setattr(export.importlib.util, "find_spec",
                        lambda name, *a: None if name.startswith("onnx") else real(name, *a))
    assert main(["export", ckpt, "--out", str(tmp_path / "other.onnx")]) == 2
    assert "needs the [deploy] extra" in capsys.readouterr().err and not (tmp_path / "other.onnx").exists()


def test_default_run_directories_never_collide(tmp_path):
    from jaeger_marl.agents.trainer import fresh_run_dir

    cfg = tiny_config(f"run.run_dir={tmp_path}", "run.total_frames=64")
    first = MappoRun(cfg, progress_bar=False)
    first.train()
    first.close()
    assert first.dir == tmp_path / "h1-root-rl-quick-s0"
    assert fresh_run_dir(cfg) == tmp_path / "h1-root-rl-quick-s0-2"
    killed = tmp_path / "h1-root-rl-quick-s0-2"  # a run killed before its first checkpoint
    killed.mkdir()
    (killed / "metrics.csv").write_text("frames,metric,value\n64,old,1\n")
    assert fresh_run_dir(cfg) == tmp_path / "h1-root-rl-quick-s0-3"


def test_a_new_run_in_a_killed_runs_directory_starts_its_logs_afresh(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "metrics.csv").write_text("frames,metric,value\n999,stale,1\n")
    run = MappoRun(tiny_config("run.total_frames=64"), run_dir, progress_bar=False)
    run.train()
    run.close()
    rows = (run_dir / "metrics.csv").read_text().splitlines()
    assert rows[0] == "frames,metric,value" and not any("stale" in r for r in rows) and len(rows) > 1


def test_evaluation_closes_its_env_when_the_actor_fails(monkeypatch):
    from jaeger_marl.agents import evaluate, trainer

    built, make_env = [], trainer.make_env
    monkeypatch.setattr(trainer, "make_env", lambda cfg, **kw: built.append(make_env(cfg, **kw)) or built[-1])

    def broken(td):
        raise RuntimeError("a broken policy")

    with pytest.raises(RuntimeError, match="a broken policy"):
        evaluate.evaluate(tiny_config(), broken, episodes=2, seconds=0.1)
    assert built[0].is_closed
    with pytest.raises(RuntimeError, match="closed simulator"):  # its threads stopped too
        built[0].base_env.task.sim.check_open()
