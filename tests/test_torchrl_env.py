"""The native batched TorchRL env: specs, rollout layout, partial resets, shared reward, and the
equivalence of the PettingZoo, TorchRL and Gymnasium front-ends for the same seed and actions."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs, step_mdp

from jaeger_marl.envs import humanoid_wbc_v0
from jaeger_marl.envs.gym_single import HumanoidWbcGymEnv
from jaeger_marl.envs.torchrl_env import HumanoidWbcTorchEnv, copied_views

GROUPS = ("upper", "lower")
# No random draw changes an episode: nominal dynamics, "stand still" commands, upper body held.
DETERMINISTIC = dict(randomization="off", standing_probability=1.0, hold_upper_default=True)


@pytest.fixture
def envs():
    """Builds envs of any front-end (short episodes) and closes them afterwards."""
    made = []

    def factory(kind="torchrl", robot="h1", mode="root", **config):
        config.setdefault("episode_length_s", 1.0)
        if kind == "torchrl":
            config.setdefault("num_worlds", 4)
            made.append(HumanoidWbcTorchEnv(robot, mode, **config))
        elif kind == "pettingzoo":
            made.append(humanoid_wbc_v0.parallel_env(robot, mode, **config))
        else:
            made.append(HumanoidWbcGymEnv(robot, mode, **config))
        return made[-1]

    yield factory
    for env in made:
        env.close()


def group_actions(env: HumanoidWbcTorchEnv, rng: np.random.Generator, scale: float = 1.0) -> TensorDict:
    n = env.num_worlds
    return TensorDict({g: {"action": torch.as_tensor(
        rng.uniform(-scale, scale, (n, 1, env.groups[g].size)), dtype=torch.float32)} for g in GROUPS},
        batch_size=[n])


def window_rows(obs: torch.Tensor, steps: int) -> torch.Tensor:
    """[N, 1, steps * d] -> [N, steps, d]."""
    return obs.reshape(obs.shape[0], steps, -1)


# --------------------------------------------------------------------------------------- specs
@pytest.mark.parametrize("robot,mode", [("h1", "root"), ("h1_2", "pose")])
def test_check_env_specs(envs, robot, mode):
    env = envs(robot=robot, mode=mode, num_worlds=4, seed=0)
    check_env_specs(env, seed=0)
    assert env.batch_size == (4,)
    d = env.task.obs_dim
    assert env.observation_spec["lower", "observation"].shape == (4, 1, 15 * d)
    assert env.observation_spec["upper", "observation"].shape == (4, 1, 3 * d)
    assert env.observation_spec["state"].shape == (4, env.task.state_dim)
    for g in GROUPS:
        spec = env.action_spec[g, "action"]
        k = env.groups[g].size
        assert spec.shape == (4, 1, k)
        np.testing.assert_array_equal(spec.space.low[0, 0].numpy(), env.task.action_low[env.groups[g]])
        np.testing.assert_array_equal(spec.space.high[0, 0].numpy(), env.task.action_high[env.groups[g]])
    assert env.action_spec["lower", "action"].shape[-1] == (10 if robot == "h1" else 12)


def test_rollout_layout(envs):
    env = envs(num_worlds=4, seed=1)
    td = env.rollout(6)
    assert td.batch_size == (4, 6)
    d, s = env.task.obs_dim, env.task.state_dim
    expect = {
        ("upper", "observation"): (4, 6, 1, 3 * d), ("lower", "observation"): (4, 6, 1, 15 * d),
        ("upper", "action"): (4, 6, 1, 9), ("lower", "action"): (4, 6, 1, 10),
        "state": (4, 6, s), "done": (4, 6, 1), "terminated": (4, 6, 1), "truncated": (4, 6, 1),
    }
    for key, shape in expect.items():
        assert td[key].shape == shape, key
    nxt = td["next"]
    for g in GROUPS:
        for flag in ("reward", "done", "terminated", "truncated"):
            assert nxt[g, flag].shape == (4, 6, 1, 1), (g, flag)
        assert nxt[g, "observation"].shape == td[g, "observation"].shape
        assert nxt[g, "done"].dtype == torch.bool and nxt[g, "reward"].dtype == torch.float32
    assert nxt["state"].shape == (4, 6, s) and nxt["done"].shape == (4, 6, 1)
    # The observation after step t is the one the policy sees at step t + 1.
    torch.testing.assert_close(td["lower", "observation"][:, 1:], nxt["lower", "observation"][:, :-1])
    # Group windows share the latest per-step observation, which is the head of the state.
    torch.testing.assert_close(nxt["lower", "observation"][..., -3 * d:], nxt["upper", "observation"])
    torch.testing.assert_close(nxt["upper", "observation"][..., 0, -d:], nxt["state"][..., :d])
    # Actions stay within the spec and reach the task.
    for g in GROUPS:
        assert env.full_action_spec[g, "action"].is_in(td[g, "action"][:, -1])
    np.testing.assert_allclose(env.task.actions[:, env.groups["lower"]],
                               td["lower", "action"][:, -1, 0].numpy(), rtol=1e-6)


def test_reward_under_both_groups_is_the_task_reward(envs):
    env = envs(num_worlds=3, seed=2)
    td = env.reset()
    rng = np.random.default_rng(2)
    for _ in range(5):
        out = env.step(td.update(group_actions(env, rng, 0.5)))
        nxt = out["next"]
        expected = torch.as_tensor(env.task.reward, dtype=torch.float32).view(3, 1, 1)
        for g in GROUPS:
            torch.testing.assert_close(nxt[g, "reward"], expected, rtol=0, atol=0)
        terms = env.split_reward_terms(nxt["info", "reward_terms"])
        assert list(terms) == list(env.task.reward_terms)
        for name, values in terms.items():  # the columns, in order, are the task's per-term values
            torch.testing.assert_close(values, torch.as_tensor(env.task.reward_terms[name], dtype=torch.float32))
        torch.testing.assert_close(sum(terms.values()), expected.view(3), rtol=1e-5, atol=1e-6)
        td = step_mdp(out)
    assert torch.unique(nxt["upper", "reward"]).numel() == 3  # worlds have their own rewards


def test_each_group_has_its_own_reward_and_flags(envs):
    """Each group's reward and flags are its own tensors: shaping one group's reward in place, or
    editing its flags, leaves the other group's and the root's as they were."""
    env = envs(num_worlds=3, seed=0)
    nxt = env.step(env.reset().update(group_actions(env, np.random.default_rng(0))))["next"]
    lower_reward, root_done = nxt["lower", "reward"].clone(), nxt["done"].clone()
    nxt["upper", "reward"] += 100.0
    nxt["upper", "done"] |= True
    torch.testing.assert_close(nxt["lower", "reward"], lower_reward, rtol=0, atol=0)
    assert (nxt["done"] == root_done).all() and not nxt["lower", "done"].any()


def test_output_leaves_off_the_cpu_are_the_cpu_leaves(envs):
    """The leaves are views of one copy per staged array. On the CPU numpy takes the views; off
    it, torch takes the same views of one transfer (checked on torch's meta device, which has
    shapes but no values): the same shapes, dtypes and layout, and torch's indexing of the copy
    gives numpy's values. The leaves are a copy: changing the task's buffers changes none."""
    env = envs(num_worlds=3, seed=0)
    env.step(env.reset().update(group_actions(env, np.random.default_rng(0))))
    staged = [(env._scalars, env._scalar_views), (env._flags, env._flag_views),
              (env.task.lower_obs, [np.s_[:, None]]), (env.task.state, [...])]
    for array, views in staged:
        on_cpu = copied_views(array, views, torch.device("cpu"))
        off_cpu = copied_views(array, views, torch.device("meta"))
        whole = torch.from_numpy(np.array(array))
        for view, cpu, meta in zip(views, on_cpu, off_cpu, strict=True):
            assert meta.device.type == "meta" and (meta.shape, meta.dtype) == (cpu.shape, cpu.dtype)
            assert cpu.is_contiguous() and meta.is_contiguous() and torch.equal(whole[view], cpu)
        starts = [leaf.data_ptr() for leaf in on_cpu]
        assert max(starts) - min(starts) < array.nbytes  # the views of one block (several views)
        kept = [leaf.clone() for leaf in on_cpu]
        assert any((leaf != 1).any() for leaf in kept)
        array[...] = 1  # into the task's and env's own buffers (the env is not stepped again)
        assert all(torch.equal(leaf, before) for leaf, before in zip(on_cpu, kept))


def test_done_flags_follow_the_task(envs):
    env = envs(num_worlds=2, seed=0, episode_length_s=0.1)  # 5 steps
    td = env.reset()
    zeros = TensorDict({g: {"action": torch.zeros(2, 1, env.groups[g].size)} for g in GROUPS}, batch_size=[2])
    for step in range(1, 6):
        out = env.step(td.update(zeros))
        nxt = out["next"]
        np.testing.assert_array_equal(nxt["truncated"].view(2).numpy(), env.task.truncated)
        np.testing.assert_array_equal(nxt["terminated"].view(2).numpy(), env.task.terminated)
        for g in GROUPS:
            for flag in ("done", "terminated", "truncated"):
                torch.testing.assert_close(nxt[g, flag].view(2), nxt[flag].view(2))
        assert nxt["done"].all() == (step == 5)
        td = step_mdp(out)
    assert nxt["truncated"].all() and not nxt["terminated"].any()


def test_nan_action_names_the_group(envs):
    env = envs(num_worlds=2, seed=0)
    td = env.reset()
    actions = group_actions(env, np.random.default_rng(0))
    actions["lower", "action"][1, 0, 3] = float("nan")
    with pytest.raises(ValueError, match="lower"):
        env.step(td.update(actions))


# --------------------------------------------------------------------------------- partial reset
def test_partial_reset_only_resets_flagged_worlds(envs):
    env = envs(num_worlds=4, seed=3)
    td = env.reset()
    rng = np.random.default_rng(3)
    for _ in range(6):
        td = step_mdp(env.step(td.update(group_actions(env, rng, 0.5))))
    before = td.clone()
    steps_before = env.task.steps.copy()
    mask = torch.tensor([False, True, False, True]).view(4, 1)
    td["_reset"] = mask  # TorchRL: the input carries the data of the worlds not being reset
    out = env.reset(td)

    assert env.task.steps.tolist() == [steps_before[0], 0, steps_before[2], 0]
    for g, steps in (("lower", 15), ("upper", 3)):
        rows = window_rows(out[g, "observation"], steps)
        for w in (1, 3):  # reset: a constant history window, this episode's first observation
            torch.testing.assert_close(rows[w], rows[w, :1].expand_as(rows[w]), rtol=0, atol=0)
        for w in (0, 2):  # untouched
            torch.testing.assert_close(out[g, "observation"][w], before[g, "observation"][w], rtol=0, atol=0)
            assert not torch.equal(rows[w], rows[w, :1].expand_as(rows[w]))
    torch.testing.assert_close(out["state"][[0, 2]], before["state"][[0, 2]])
    assert not out["done"].any()
    # What the env returned for the reset worlds is the task's new window.
    np.testing.assert_array_equal(out["lower", "observation"][[1, 3], 0].numpy(), env.task.lower_obs[[1, 3]])

    # Stepping on: the reset worlds' history holds only their new episode.
    first = window_rows(out["lower", "observation"], 15)[[1, 3], 0].clone()
    nxt = env.step(out.update(group_actions(env, rng, 0.5)))["next"]
    rows = window_rows(nxt["lower", "observation"], 15)
    torch.testing.assert_close(rows[[1, 3], :14], first[:, None].expand(2, 14, -1), rtol=0, atol=0)


def step_both_paths(fast, generic, td_fast, td_generic):
    """``fast.step_and_maybe_reset`` and EnvBase's generic one on ``generic``, asserting that they
    give the same tensordicts, every key; returns the step output and both next roots."""
    from torchrl.envs import EnvBase

    out_fast, td_fast = fast.step_and_maybe_reset(td_fast)
    out_generic, td_generic = EnvBase._step_and_maybe_reset(generic, td_generic)
    assert set(out_fast.keys(True, True)) == set(out_generic.keys(True, True))
    assert (out_fast == out_generic).all()
    assert set(td_fast.keys(True, True)) == set(td_generic.keys(True, True))
    assert (td_fast == td_generic).all()
    return out_fast, td_fast, td_generic


@pytest.mark.parametrize("config", [dict(num_worlds=6, seed=2),  # worlds fall one by one
                                    dict(num_worlds=3, seed=0, episode_length_s=0.1, **DETERMINISTIC)])
@pytest.mark.parametrize("writes_next", [True, False], ids=["next-written", "next-unwritten"])
def test_step_and_maybe_reset_matches_torchrl_generic_path(envs, config, writes_next):
    """The env's own step_and_maybe_reset gives what EnvBase's generic one gives, resets included,
    with keys the env does not produce (at the root and in a group, as a policy's extras are)
    carried over, zeroed in the finished worlds by both, except when every world finished
    together (the second case: all episodes are cut short at once), where both keep them; and,
    where the policy wrote an undeclared key under "next", that key left there. Without such a
    key the next root shares the step output's leaves (the env's own path builds both at once)."""
    fast, generic = envs(**config), envs(**config)
    n = fast.num_worlds
    td_fast, td_generic = fast.reset(), generic.reset()
    rng = np.random.default_rng(0)
    resets = 0
    for _ in range(80):
        actions = {g: torch.as_tensor(rng.uniform(-1, 1, (n, 1, fast.groups[g].size)),
                                      dtype=torch.float32) for g in GROUPS}
        for td in (td_fast, td_generic):
            td.update({(g, "action"): a for g, a in actions.items()})
            td.set("carried", torch.ones(n, 2))
            td.set(("lower", "logits"), torch.full((n, 1, 3), 2.0))
            if writes_next:
                td.set(("next", "hint"), torch.full((n, 1), 5.0))  # undeclared: step_mdp leaves it
        out_fast, td_fast, td_generic = step_both_paths(fast, generic, td_fast, td_generic)
        finished = out_fast["next", "done"].squeeze(-1)
        if not finished.any():
            assert td_fast["lower", "observation"] is out_fast["next", "lower", "observation"]
        resets += int(finished.sum())
        zeroed = finished & ~finished.all()
        assert (td_fast["carried"][zeroed] == 0).all() and (td_fast["carried"][~zeroed] == 1).all()
        assert (td_fast["lower", "logits"][zeroed] == 0).all()
        assert (td_fast["lower", "logits"][~zeroed] == 2).all()
    assert resets >= 3


@pytest.mark.parametrize("config", [dict(num_worlds=6, seed=2),
                                    dict(num_worlds=3, seed=0, episode_length_s=0.1, **DETERMINISTIC)])
@pytest.mark.parametrize("writes_next", [True, False], ids=["next-written", "next-unwritten"])
def test_primed_env_keeps_its_own_step_and_matches_the_generic_path(envs, config, writes_next):
    """A PrimedEnv (a recurrent policy's memory declared by a zero TensorDictPrimer) steps through
    the env's own step_and_maybe_reset and gives what TorchRL's generic path through the primer
    gives: the policy's successors written under "next" become the next root's memory, zeroed
    where worlds reset, also when every world finished together; undeclared keys under "next"
    stay there, the root keeping its own entry. A policy that writes nothing under "next" (its
    memory updated at the root) has the primer carry the memory on every step."""
    from torchrl.data import Composite, Unbounded

    from jaeger_marl.envs.torchrl_env import PrimedEnv

    n = config["num_worlds"]
    specs = lambda: Composite(memory=Unbounded((n, 4, 2)), memory_valid=Unbounded((n, 4), dtype=torch.bool),
                              shape=(n,))
    fast, generic = (PrimedEnv(envs(**config), specs()) for _ in range(2))
    td_fast, td_generic = fast.reset(), generic.reset()
    assert (td_fast["memory"] == 0).all() and not td_fast["memory_valid"].any()
    calls = []
    own = fast.base_env.own_step_and_maybe_reset
    fast.base_env.own_step_and_maybe_reset = lambda *a, **k: calls.append(1) or own(*a, **k)
    rng = np.random.default_rng(0)
    resets, remembered = 0, 0
    for step in range(60):
        actions = group_actions(fast, rng)
        for td in (td_fast, td_generic):
            td.update(actions)
            td.set("carried", torch.ones(n, 2))
            td.set("extra", torch.ones(n, 1))  # undeclared under "next": the root's entry stays
            if not writes_next:
                td.set("memory", td["memory"] + 1)
                continue
            td.set(("next", "extra"), torch.full((n, 1), 100.0))
            td.set(("next", "lower", "hint"), torch.full((n, 1, 1), 5.0))
            if step % 7 != 3:  # the policy renews its memory; on the others the primer carries it
                td.set(("next", "memory"), td["memory"] + 1)
                td.set(("next", "memory_valid"), torch.ones(n, 4, dtype=torch.bool))
        out_fast, td_fast, td_generic = step_both_paths(fast, generic, td_fast, td_generic)
        finished = out_fast["next", "done"].squeeze(-1)
        resets += int(finished.sum())
        assert (td_fast["memory"][finished] == 0).all() and not td_fast["memory_valid"][finished].any()
        remembered = max(remembered, int(td_fast["memory"].max()))
        assert (td_fast["extra"] != 100).all() and ("lower", "hint") not in td_fast.keys(True)
    assert len(calls) == 60 and resets >= 3 and remembered >= 3


def test_primed_env_with_another_transform_takes_torchrl_generic_path(envs):
    """Transforms appended to a PrimedEnv are run: its own path steps the base env only."""
    from torchrl.data import Composite, Unbounded
    from torchrl.envs import StepCounter

    from jaeger_marl.envs.torchrl_env import PrimedEnv

    env = PrimedEnv(envs(num_worlds=2, seed=1), Composite(memory=Unbounded((2, 3)), shape=(2,)))
    env.append_transform(StepCounter())
    env.base_env.own_step_and_maybe_reset = lambda *a, **k: pytest.fail("the own path skipped a transform")
    td = env.reset()
    for _ in range(3):
        _, td = env.step_and_maybe_reset(td.update(group_actions(env, np.random.default_rng(1))))
    assert td["step_count"].view(-1).tolist() == [3, 3] and (td["memory"] == 0).all()


def test_a_reset_flagged_in_a_group_resets_only_that_world(envs):
    """TorchRL may flag resets under a group's "_reset" (its reset_keys list them); a world's
    agents live together, so the world is reset, and only it."""
    env = envs(num_worlds=3, seed=4)
    td = env.reset()
    rng = np.random.default_rng(4)
    for _ in range(4):
        td = step_mdp(env.step(td.update(group_actions(env, rng, 0.3))))
    assert ("lower", "_reset") in env.reset_keys
    td.set(("lower", "_reset"), torch.tensor([False, True, False]).view(3, 1, 1))
    env.reset(td)
    assert env.task.steps.tolist() == [4, 0, 4]


def test_construction_seed_equals_set_seed(envs):
    built, reseeded = envs(num_worlds=2, seed=21), envs(num_worlds=2, seed=5)
    reseeded.set_seed(21)
    torch.testing.assert_close(built.reset()["state"], reseeded.reset()["state"], rtol=0, atol=0)


def test_reset_without_mask_resets_everything(envs):
    env = envs(num_worlds=3, seed=4)
    td = env.reset()
    rng = np.random.default_rng(4)
    for _ in range(4):
        td = step_mdp(env.step(td.update(group_actions(env, rng))))
    out = env.reset()
    assert env.task.steps.tolist() == [0, 0, 0]
    rows = window_rows(out["lower", "observation"], 15)
    torch.testing.assert_close(rows, rows[:, :1].expand_as(rows), rtol=0, atol=0)


# ------------------------------------------------------------------------------- equivalence
def pettingzoo_rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    lowers, uppers, rewards = [obs["lower"]], [obs["upper"]], []
    for a in actions:
        obs, rew, term, trunc, _ = env.step({"upper": a[env.groups["upper"]], "lower": a[env.groups["lower"]]})
        lowers.append(obs["lower"])
        uppers.append(obs["upper"])
        rewards.append(rew["upper"])
        assert not (term["upper"] or trunc["upper"])
    return np.array(lowers), np.array(uppers), np.array(rewards)


def torchrl_rollout(env, seed, actions):
    env.set_seed(seed)
    td = env.reset()
    lowers, uppers, rewards = [td["lower", "observation"][0, 0].numpy()], [td["upper", "observation"][0, 0].numpy()], []
    for a in actions:
        td.update(TensorDict({g: {"action": torch.as_tensor(a[env.groups[g]]).view(1, 1, -1)} for g in GROUPS},
                             batch_size=[1]))
        out = env.step(td)
        nxt = out["next"]
        lowers.append(nxt["lower", "observation"][0, 0].numpy())
        uppers.append(nxt["upper", "observation"][0, 0].numpy())
        rewards.append(nxt["lower", "reward"].item())
        assert not nxt["done"].any()
        td = step_mdp(out)
    return np.array(lowers), np.array(uppers), np.array(rewards)


def gym_rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    lowers, rewards = [obs], []
    for a in actions:
        obs, rew, term, trunc, _ = env.step(a)
        lowers.append(obs)
        rewards.append(rew)
        assert not (term or trunc)
    return np.array(lowers), np.array(rewards)


@pytest.mark.parametrize("robot,mode", [("h1", "root"), ("h1_2", "pose")])
def test_three_front_ends_agree_for_the_same_seed(envs, robot, mode):
    """Full randomisation, random commands and clips: only the seed makes them agree."""
    pz = envs("pettingzoo", robot, mode, episode_length_s=2.0)
    trl = envs("torchrl", robot, mode, num_worlds=1, episode_length_s=2.0)
    gym = envs("gym", robot, mode, episode_length_s=2.0)
    ndof = pz.task.robot.num_dof
    actions = np.random.default_rng(9).uniform(-0.3, 0.3, (30, ndof)).astype(np.float32)

    pz_lower, pz_upper, pz_rew = pettingzoo_rollout(pz, 17, actions)
    trl_lower, trl_upper, trl_rew = torchrl_rollout(trl, 17, actions)
    gym_lower, gym_rew = gym_rollout(gym, 17, actions)

    np.testing.assert_array_equal(trl_lower, pz_lower)
    np.testing.assert_array_equal(trl_upper, pz_upper)
    np.testing.assert_array_equal(gym_lower, pz_lower)
    np.testing.assert_array_equal(gym_rew, pz_rew)
    np.testing.assert_array_equal(trl_rew, pz_rew.astype(np.float32))  # TorchRL rewards are float32
    np.testing.assert_array_equal(pz.task.state, trl.task.state)
    assert np.abs(pz_lower[-1] - pz_lower[0]).max() > 0.1  # something happened

    # A different seed gives a different episode (the seed, not luck, made them agree).
    other_lower, _, _ = torchrl_rollout(trl, 18, actions[:3])
    assert not np.array_equal(other_lower, pz_lower[:4])


def test_pettingzoo_and_batched_torchrl_agree(envs):
    """Each world of a batched env steps exactly like its own single-world PettingZoo env: batching
    (shared buffers, one rollout call for all worlds, group slicing) changes nothing. Random draws are
    switched off because a batch draws per-world values from one stream (see the draw test below)."""
    n = 3
    trl = envs("torchrl", num_worlds=n, episode_length_s=2.0, **DETERMINISTIC)
    pzs = [envs("pettingzoo", episode_length_s=2.0, **DETERMINISTIC) for _ in range(n)]
    rng = np.random.default_rng(5)
    actions = rng.uniform(-0.4, 0.4, (25, n, 19)).astype(np.float32)

    trl.set_seed(8)
    td = trl.reset()
    obs = [pz.reset(seed=8)[0] for pz in pzs]
    for w in range(n):
        np.testing.assert_array_equal(td["lower", "observation"][w, 0].numpy(), obs[w]["lower"])
    for a in actions:
        td.update(TensorDict({g: {"action": torch.as_tensor(a[:, trl.groups[g]]).unsqueeze(1)} for g in GROUPS},
                             batch_size=[n]))
        out = trl.step(td)
        nxt = out["next"]
        for w, pz in enumerate(pzs):
            o, r, *_ = pz.step({g: a[w, pz.groups[g]] for g in GROUPS})
            np.testing.assert_array_equal(nxt["lower", "observation"][w, 0].numpy(), o["lower"])
            np.testing.assert_array_equal(nxt["upper", "observation"][w, 0].numpy(), o["upper"])
            assert nxt["upper", "reward"][w].item() == np.float32(r["upper"])
            np.testing.assert_array_equal(nxt["state"][w].numpy(), pz.state())
        td = step_mdp(out)
    assert not np.array_equal(pzs[0].state(), pzs[1].state())  # different actions, different worlds


def test_batched_worlds_draw_their_own_episodes(envs):
    env = envs(num_worlds=4, seed=0)
    t = env.task
    assert len({tuple(row) for row in t.command.round(6)}) == 4
    assert len(set(t.sim.friction.round(9))) == 4
    assert len({tuple(row) for row in t.state[:, t.obs_dim:].round(6)}) == 4


def test_construction_seed_reproduces(envs):
    a, b = envs(num_worlds=2, seed=21), envs(num_worlds=2, seed=21)
    ta, tb = a.reset(), b.reset()
    torch.testing.assert_close(ta["state"], tb["state"], rtol=0, atol=0)
    rng_a, rng_b = np.random.default_rng(0), np.random.default_rng(0)
    na = a.step(ta.update(group_actions(a, rng_a)))["next"]
    nb = b.step(tb.update(group_actions(b, rng_b)))["next"]
    torch.testing.assert_close(na["lower", "observation"], nb["lower", "observation"], rtol=0, atol=0)


def test_bad_actions_name_the_group():
    env = HumanoidWbcTorchEnv("h1", "root", num_worlds=2, seed=0)
    td = env.reset()
    td = env.rand_action(td)
    td.set(("lower", "action"), torch.zeros(2, 1, 3))
    with pytest.raises(ValueError, match="'lower', 'action'.*shape"):
        env.step(td)
    td = env.rand_action(env.reset())
    td[("upper", "action")][0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="'upper', 'action'.*NaN"):
        env.step(td)
    td = env.rand_action(env.reset())
    del td["upper", "action"]
    with pytest.raises(ValueError, match="missing \\('upper', 'action'\\)"):
        env._step(td)
    env.close()


def test_partial_steps_misshapen_reset_masks_and_bf16_actions(envs):
    """One physics call advances every world, so a "_step" mask that holds some back is refused
    (all True passes); a reset mask must have its done flag's shape, checked before any world
    resets; a bfloat16 action, which has no numpy view, acts as its float32 value."""
    env = envs(num_worlds=4, seed=2)
    td = env.rand_action(env.reset())
    steps = env.task.steps.copy()
    with pytest.raises(ValueError, match="'_step': every world of this env steps together"):
        env.step(td.clone().set("_step", torch.tensor([True, False, True, True])))
    np.testing.assert_array_equal(env.task.steps, steps)  # nothing stepped
    env.step(td.clone().set("_step", torch.ones(4, dtype=torch.bool)))
    np.testing.assert_array_equal(env.task.steps, steps + 1)
    with pytest.raises(ValueError, match=r"'_reset': expected a mask of shape \(4, 1\), got \(4, 2\)"):
        env.reset(TensorDict({"_reset": torch.ones(4, 2, dtype=torch.bool)}, batch_size=[4]))
    with pytest.raises(ValueError, match=r"\('upper', '_reset'\): expected a mask of shape \(4, 1, 1\)"):
        env.reset(TensorDict({("upper", "_reset"): torch.ones(4, 1, dtype=torch.bool)}, batch_size=[4]))
    np.testing.assert_array_equal(env.task.steps, steps + 1)  # no world was reset
    half = td.clone()
    for g in ("upper", "lower"):
        half.set((g, "action"), td[g, "action"].to(torch.bfloat16))
    env.step(half)
    expected = np.concatenate([td[g, "action"].to(torch.bfloat16).float().reshape(4, -1).numpy()
                               for g in ("upper", "lower")], axis=1)
    order = np.concatenate([env.groups["upper"], env.groups["lower"]])
    np.testing.assert_array_equal(env._actions[:, order], expected)


def test_reset_clears_reward_terms_and_reports_divergence(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the blow-up to MUJOCO_LOG.TXT in the working directory
    env = HumanoidWbcTorchEnv("h1", "root", num_worlds=2, seed=0)
    td = env.reset()
    td = env.step(env.rand_action(td))
    assert td["next", "info", "reward_terms"].shape == (2, len(env.reward_term_names))
    assert td["next", "info", "reward_terms"].abs().sum() > 0
    out = env.reset()
    for key, value in out["info"].items():
        assert torch.all(value == 0), key
    env.task.sim.qvel[1] = 1e4
    nxt = env.step(env.rand_action(out))["next"]
    assert nxt["info", "diverged"].tolist() == [0.0, 1.0]
    assert nxt["terminated"][1].item() and nxt["upper", "reward"][1].item() == 0.0
    env.close()
