"""Native batched TorchRL env over N worlds with agent groups ``upper`` and ``lower``.

TorchRL's multi-agent key layout: per group ``(group, "observation")`` [N, 1, obs],
``(group, "action")`` [N, 1, act], ``(group, "reward")`` [N, 1, 1] and
``(group, "done" | "terminated" | "truncated")`` [N, 1, 1]; the critic ``state`` [N, state_dim] and
the episode flags [N, 1] at the root. Under ``"info"``: ``reward_terms`` [N, terms], each reward
term's weighted value in ``reward_term_names`` order (one leaf, not one per term: every consumer of
a tensordict, from this env's step to a collector's stacking and a loss's splits, pays per leaf),
and ``episode_return``, ``episode_length``, ``diverged`` [N]. Partial resets (``"_reset"``) reset
only the flagged worlds. Needs the ``[train]`` extra.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple, Optional, Sequence

from jaeger_marl import MissingExtra

try:
    import torch
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Composite, Unbounded
    from torchrl.envs import EnvBase, TensorDictPrimer, TransformedEnv
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise MissingExtra("jaeger_marl.envs.torchrl_env needs the [train] extra: "
                       "pip install 'jaeger-marl[train]'") from exc

import numpy as np

from jaeger_marl.robots.robot import as_slice
from jaeger_marl.task import TaskConfig, WbcTask

GROUPS = ("upper", "lower")
FLAGS = ("done", "terminated", "truncated")
_NUMPY_FLOATS = (torch.float32, torch.float64)

# TensorDict's public constructor checks every leaf's shape and device, about 30 µs for one of
# our outputs. The leaves here are built to the specs (tests check them against check_env_specs)
# and the nodes bottom-up, so outputs use the unchecked constructor that TorchRL's own envs use,
# without its per-entry test for a dict to nest.
_new_tensordict = partial(TensorDict._new_unsafe, nested=False)


def copied_views(array: np.ndarray, views: Sequence[Any], device: torch.device) -> list[torch.Tensor]:
    """``[copy[view] for view in views]`` on ``device``, where ``copy`` is one copy of ``array``
    (``...`` as a view for all of it): the task reuses its buffers and collectors keep what we
    return. Off the CPU, the copy is moved once and indexed there."""
    # numpy copies and indexes: torch's copy of a large array wakes its thread pool, whose threads
    # then spin on the cores MuJoCo's pool is stepping on (the throughput benchmark's h1 row at
    # N = 64 and 2 threads went from 10,378 to 13,520 steps/s when the copies moved to numpy), and
    # a numpy index plus from_numpy costs a third of a torch index.
    copy = np.array(array)
    if device.type == "cpu":
        return [torch.from_numpy(copy[view]) for view in views]
    whole = torch.from_numpy(copy).to(device)
    return [whole[view] for view in views]


class _Leaves(NamedTuple):
    """Every world's outputs as tensors, before they are put into tensordicts."""

    root: dict  # state, info (a dict of its leaves) and the episode flags
    groups: dict[str, dict]  # each group's observation and flags
    rewards: dict[str, torch.Tensor]  # each group's reward


class HumanoidWbcTorchEnv(EnvBase):
    """``num_worlds`` humanoids stepped together; ``config`` keys are TaskConfig fields."""

    def __init__(self, robot: str = "h1", mode: str = "root", num_worlds: int = 64, *,
                 device: str | torch.device = "cpu", seed: Optional[int] = None, **config: Any):
        super().__init__(device=device, batch_size=torch.Size([num_worlds]))
        self.task = WbcTask(robot, num_worlds, TaskConfig.from_kwargs(mode=mode, **config), seed=seed)
        if seed is not None:  # the first reset() then draws what set_seed(seed) + reset() draws
            self.task.seed(seed)
        r = self.task.robot
        self.groups = {"upper": r.upper_idx, "lower": r.lower_idx}
        self._actions = np.zeros((num_worlds, r.num_dof))
        self.reward_term_names = tuple(self.task.reward_terms)
        self._info_scalars = ("episode_return", "episode_length", "diverged")
        # (group, its joints, its action shape); a consecutive joint group is a slice (no gather)
        self._action_layout = [(g, as_slice(idx), torch.Size((num_worlds, 1, idx.size)))
                               for g, idx in self.groups.items()]
        # Staging (float32) for the reward terms [N, terms] and the per-world scalars (the info
        # scalars, then each group's reward); bool for the done / terminated / truncated flags of
        # the root and of each group. Every leaf gets its own rows: an in-place edit of one
        # group's reward or flags (reward shaping) must not change another's. The leaves of a
        # staged array are views of one copy of it, taken with these indices.
        k = len(self._info_scalars)
        self._terms = np.zeros((num_worlds, len(self.reward_term_names)), dtype=np.float32)
        self._scalars = np.zeros((k + len(GROUPS), num_worlds), dtype=np.float32)
        self._scalar_views = (*range(k), *(np.s_[k + i, :, None, None] for i in range(len(GROUPS))))
        self._flags = np.zeros((len(FLAGS), 1 + len(GROUPS), num_worlds), dtype=bool)
        self._flag_views = (*(np.s_[f, 0, :, None] for f in range(len(FLAGS))),  # the root's [N, 1]
                            *(np.s_[f, 1 + i, :, None, None]  # each group's [N, 1, 1]
                              for i in range(len(GROUPS)) for f in range(len(FLAGS))))
        self._group_batch = torch.Size((num_worlds, 1))
        self._make_specs()
        # Input keys that a step's following root does not carry over: what a reset output holds
        # (every observation and done key) and the rewards, i.e. every key of a step output
        self._not_carried = {*self.full_observation_spec.keys(True, True),
                             *self.full_done_spec.keys(True, True), *self.reward_keys}

    def _make_specs(self) -> None:
        t, n = self.task, self.num_worlds
        history = {"upper": t.config.upper_history, "lower": t.config.lower_history}
        flag = lambda *shape: Unbounded(shape=(n, *shape), dtype=torch.bool, device=self.device)
        obs, act, rew, done = {}, {}, {}, {}
        for g in GROUPS:
            idx = self.groups[g]
            obs[g] = Composite(observation=Unbounded((n, 1, history[g] * t.obs_dim), device=self.device),
                               shape=(n, 1))
            low = torch.as_tensor(t.action_low[idx]).expand(n, 1, idx.size)
            high = torch.as_tensor(t.action_high[idx]).expand(n, 1, idx.size)
            act[g] = Composite(action=Bounded(low, high, (n, 1, idx.size), device=self.device),
                               shape=(n, 1))
            rew[g] = Composite(reward=Unbounded((n, 1, 1), device=self.device), shape=(n, 1))
            done[g] = Composite(done=flag(1, 1), terminated=flag(1, 1), truncated=flag(1, 1),
                                shape=(n, 1))
        info = Composite(reward_terms=Unbounded((n, len(self.reward_term_names)), device=self.device),
                         **{name: Unbounded((n,), device=self.device) for name in self._info_scalars},
                         shape=(n,))
        self.observation_spec = Composite(**obs, state=Unbounded((n, t.state_dim), device=self.device),
                                          info=info, shape=(n,))
        self.action_spec = Composite(**act, shape=(n,))
        self.reward_spec = Composite(**rew, shape=(n,))
        self.done_spec = Composite(**done, done=flag(1), terminated=flag(1), truncated=flag(1), shape=(n,))

    @property
    def num_worlds(self) -> int:
        return self.task.num_worlds

    def split_reward_terms(self, values: torch.Tensor) -> dict[str, torch.Tensor]:
        """``{term name: values[..., k]}`` for an ``("info", "reward_terms")`` tensor of any batch."""
        return dict(zip(self.reward_term_names, values.unbind(-1)))

    def _leaves(self) -> _Leaves:
        """Every world's outputs. Per-world scalars are gathered into arrays that are copied once
        each, the leaves being views of them: a step's fixed cost is per array and per leaf."""
        t, k, device = self.task, len(self._info_scalars), self.device
        values, terms = t.info_values, len(self.reward_term_names)  # the terms, diverged, the step
        self._terms[:] = values[:, :terms]
        scalars, flags = self._scalars, self._flags
        scalars[0], scalars[1], scalars[2], scalars[k:] = (t.episode_return, values[:, terms + 1],
                                                           values[:, terms], t.reward)
        np.logical_or(t.terminated, t.truncated, out=flags[0, 0])
        flags[1, 0], flags[2, 0] = t.terminated, t.truncated
        flags[:, 1:] = flags[:, :1]  # both groups share the episode's flags, each in its own rows
        per_world = copied_views(scalars, self._scalar_views, device)
        flag_leaves = copied_views(flags, self._flag_views, device)  # the root's three, then each group's
        owner_flags = [dict(zip(FLAGS, flag_leaves[i:i + len(FLAGS)]))
                       for i in range(0, len(flag_leaves), len(FLAGS))]
        [term_leaf], [state] = (copied_views(a, [...], device) for a in (self._terms, t.state))
        info = dict(zip(self._info_scalars, per_world[:k]), reward_terms=term_leaf)
        windows = {"upper": t.upper_obs, "lower": t.lower_obs}
        groups = {g: {"observation": copied_views(windows[g], [np.s_[:, None]], device)[0],  # [N, 1, obs]
                      **owner_flags[1 + i]} for i, g in enumerate(GROUPS)}
        return _Leaves({"state": state, "info": info, **owner_flags[0]}, groups,
                       dict(zip(GROUPS, per_world[k:])))

    def _assemble(self, leaves: _Leaves, with_reward: bool) -> TensorDictBase:
        """An output made of ``leaves``. Two outputs of the same leaves share only the leaves, as
        TorchRL's ``step_mdp`` shares them: every node is new."""
        new = lambda entries, batch: _new_tensordict(entries, batch_size=batch, device=self.device)
        out = dict(leaves.root, info=new(leaves.root["info"], self.batch_size))
        for g, entries in leaves.groups.items():
            if with_reward:
                entries = dict(entries, reward=leaves.rewards[g])
            out[g] = new(entries, self._group_batch)
        return new(out, self.batch_size)

    def _output(self, with_reward: bool) -> TensorDictBase:
        """Every world's observations, flags, infos and (``with_reward``) rewards."""
        return self._assemble(self._leaves(), with_reward)

    def _reset(self, tensordict: Optional[TensorDictBase] = None, **kwargs) -> TensorDictBase:
        """All worlds, or those flagged by any of the reset keys given (the root's ``"_reset"``
        or a group's: a world's agents live and reset together). Each mask must have its done
        flag's shape, checked before any world is reset."""
        masks = []
        for key in self.reset_keys if tensordict is not None else ():
            mask = tensordict.get(key, None)
            if mask is None:
                continue
            want = self.full_done_spec[key[:-1] + ("done",) if isinstance(key, tuple) else "done"].shape
            if mask.shape != want:
                raise ValueError(f"{key!r}: expected a mask of shape {tuple(want)}, got {tuple(mask.shape)}")
            masks.append(mask.reshape(self.num_worlds, -1).any(-1))
        if not masks:
            self.task.reset()
        else:
            self.task.reset(np.flatnonzero(torch.stack(masks).any(0).cpu().numpy()))
        return self._output(with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._advance(tensordict)
        return self._output(with_reward=True)

    def _advance(self, tensordict: TensorDictBase) -> None:
        """Check both groups' actions and step the task with them. Every world steps: one physics
        call advances them all, so a partial step (a ``"_step"`` mask with False entries, what
        ``rollout(break_when_all_done=True)`` sends once some worlds are done) is refused."""
        partial = tensordict.get("_step", None)
        if partial is not None and not bool(partial.all()):
            raise ValueError("'_step': every world of this env steps together, so a partial step cannot "
                             "hold some of them; roll out with break_when_any_done=False (finished "
                             "worlds reset and go on, as in TorchRL's collectors) or stop at the "
                             "first done (break_when_any_done=True)")
        for g, joints, expected in self._action_layout:
            action = tensordict.get((g, "action"), None)
            if action is None:
                raise ValueError(f"missing ({g!r}, 'action') in the input tensordict")
            if action.shape != expected:
                raise ValueError(f"({g!r}, 'action'): expected shape {tuple(expected)}, "
                                 f"got {tuple(action.shape)}")
            if action.dtype not in _NUMPY_FLOATS:  # bfloat16 and half have no numpy view
                action = action.to(torch.float32)
            self._actions[:, joints] = action.reshape(self.num_worlds, -1).detach().cpu().numpy()
        try:
            self.task.step(self._actions)
        except ValueError:  # NaN or inf (the shape is ours); the task changed nothing: name the group
            bad = [g for g in GROUPS if not np.isfinite(self._actions[:, self.groups[g]]).all()]
            if not bad:  # some other error: let it through as raised
                raise
            raise ValueError(f"({bad[0]!r}, 'action'): contains NaN or inf") from None

    def _step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        if not self.has_own_step_and_reset(tensordict):
            return super()._step_and_maybe_reset(tensordict)
        return self.own_step_and_maybe_reset(tensordict)

    def has_own_step_and_reset(self, tensordict: TensorDictBase) -> bool:
        """Whether :meth:`own_step_and_maybe_reset` serves this input: no ``"_step"`` key and no
        post-step hooks, which TorchRL's generic path handles (a partial step is refused there,
        by :meth:`_advance`)."""
        return "_step" not in tensordict.keys() and self._post_step_mdp_hooks is None

    def own_step_and_maybe_reset(self, tensordict: TensorDictBase,
                                 primed: frozenset = frozenset()) -> tuple[TensorDictBase, TensorDictBase]:
        """EnvBase's contract (step, step_mdp, reset of the finished worlds) built from what the
        env knows: its step output is complete and every output covers all worlds. The next root
        is the step output without the rewards, or the reset output where worlds finished, plus
        the input's keys the env does not produce (actions, a policy's extras) carried over, and
        zeroed in the finished worlds, as TorchRL's generic step_mdp and partial-reset merge do
        (when every world finished, TorchRL's merge is an update, which keeps them as they are).
        That generic path masks every leaf against a reset output and costs about as much again
        as the env's own output.

        What a policy wrote under ``"next"`` joins the step output, as EnvBase's step keeps it;
        the next root takes from it only what the specs declare, as step_mdp does. ``primed``:
        the keys of a zero ``TensorDictPrimer`` (:class:`PrimedEnv`), declared by the primer, so
        their successors (a recurrent policy's memory) replace the root's entries; as the primer
        does, they are copied into the step output where the policy did not renew them, and
        zeroed in the finished worlds even when every world finished."""
        if tensordict.device != self.device:
            tensordict = tensordict.to(self.device)
        preset = tensordict.get("next", None)
        self._advance(tensordict)
        leaves = self._leaves()
        step = self._assemble(leaves, with_reward=True)
        root = tensordict if preset is None else tensordict.exclude("next")
        stepped = self._not_carried  # the step output's keys: the env's, then what the policy wrote
        if preset is not None:  # the env's own outputs win, as in EnvBase.step
            written = preset.exclude(*self._not_carried)
            step.update(written)  # what is not primed stays under "next" only
            stepped = stepped.union(written.keys(True, True))
        for key in primed.difference(stepped):  # TensorDictPrimer's step: carried if not renewed
            step.set(key, root.get(key))
        carried = [(key, root.get(key)) for key in root.keys(True, True)
                   if key not in self._not_carried and key not in primed]
        successors = [(key, step.get(key)) for key in primed]
        tensordict.set("next", step)
        finished = np.flatnonzero(self._flags[0, 0])  # the step's done flags, before a reset restages them
        if finished.size == 0:
            following = self._assemble(leaves, with_reward=False)
            for key, value in successors + carried:
                following.set(key, value)
            return tensordict, following
        done = step.get("done").view(-1)
        self.task.reset(finished)
        following = self._output(with_reward=False)
        everyone = finished.size == self.num_worlds  # TorchRL then merges by update: kept as they are
        for key, value in successors + carried:
            if key in primed or not everyone:
                value = value.masked_fill(done.view(-1, *[1] * (value.ndim - 1)), 0)
            following.set(key, value)
        return tensordict, following

    def _set_seed(self, seed: Optional[int]) -> None:
        self.task.seed(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.task.close()
        super().close(raise_if_closed=raise_if_closed)


class PrimedEnv(TransformedEnv):
    """The env with entries that are zero at every (partial) reset, such as a recurrent policy's
    memory: ``TransformedEnv(env, TensorDictPrimer(specs))`` whose ``step_and_maybe_reset`` stays
    the env's own. Inside a rollout such a primer only carries an entry the policy did not renew
    and zeroes it where worlds reset, which the env's own path does for ``primed`` keys;
    TorchRL's generic path (about 1 ms more per step at 64 worlds) runs once another transform is
    appended."""

    def __init__(self, env: HumanoidWbcTorchEnv, specs: Composite):
        primer = TensorDictPrimer(specs, reset_key="_reset", expand_specs=False)
        super().__init__(env, primer)
        self._primer = primer
        self._primed_keys = frozenset(specs.keys(True, True))

    def _step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        base = self.base_env
        # The primer has no post-step hook; the base env's own is checked by has_own_step_and_reset.
        if self.transform is self._primer and base.has_own_step_and_reset(tensordict):
            return base.own_step_and_maybe_reset(tensordict, primed=self._primed_keys)
        return super()._step_and_maybe_reset(tensordict)
