"""The throughput benchmark's baseline for the env rows: BatchSim replaying the env's own episodes.

The env rows' targets are ratios to it, so it must run exactly their physics: the episodes of the
PettingZoo env (and of the TorchRL env) step for step, and it must notice if it ever does not.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture
def throughput(monkeypatch):
    """The benchmark module, its recordings cut to the warm-up plus ENV_EPISODE_MIN_STEPS."""
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import throughput

    monkeypatch.setattr(throughput, "ENV_EPISODE_WORLD_STEPS", 0)
    return throughput


def _setup(throughput, worlds: int, randomize: bool = False):
    return throughput.make_setup(throughput.Cell("h1", worlds, 1, randomize), limit_steps=5, seed=0)


def _capture(monkeypatch, module, name: str) -> list:
    """Make ``module.name`` (a constructor) hand each object it builds to the returned list."""
    built, make = [], getattr(module, name)

    def capturing(*args, **kwargs):
        built.append(make(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(module, name, capturing)
    return built


def _record(stepper, sim, steps: int, task=None) -> tuple[np.ndarray, np.ndarray, list]:
    """What ``steps`` calls of ``stepper`` did: the PD targets ``sim`` was stepped with, its
    physics state after each call (after the call's resets) and, given ``task``, the worlds the
    task reset in each call (a list of arrays per call)."""
    targets, states, resets = [], [], []
    step = sim.step

    def recording_step(step_targets):
        targets.append(np.array(step_targets, dtype=float))
        step(step_targets)

    sim.step = recording_step
    if task is not None:
        reset = task.reset

        def recording_reset(worlds=None):
            ids = reset(worlds)
            resets[-1].append(ids.copy())
            return ids

        task.reset = recording_reset
    for _ in range(steps):
        resets.append([])
        stepper.step()
        states.append(sim.physics_state.copy())
    return np.array(targets), np.array(states), resets


# front-end -> (its module, the env constructor its row calls, the row)
FRONT_ENDS = {"pettingzoo": ("jaeger_marl.envs.humanoid_wbc_v0", "parallel_env", "pettingzoo_env_step"),
              "torchrl": ("jaeger_marl.envs.torchrl_env", "HumanoidWbcTorchEnv", "torchrl_env_step")}


@pytest.mark.parametrize("front_end, worlds, randomize", [("pettingzoo", 1, False), ("torchrl", 4, False),
                                                          ("torchrl", 4, True)])
def test_the_recorded_episodes_are_the_env_rows_step_for_step(throughput, monkeypatch, front_end,
                                                               worlds, randomize):
    """The same PD targets, resets and physics states. The targets follow from the actions alone;
    the states and resets from the seed as well, which with the paper's randomisation also draws
    each reset world's dynamics."""
    if front_end == "torchrl":
        pytest.importorskip("torchrl")  # the [train] extra, which the test command installs
    module, constructor, row_kind = FRONT_ENDS[front_end]
    setup = _setup(throughput, worlds, randomize)
    episodes = throughput.record_env_episodes(setup)
    steps = len(episodes.targets)
    assert steps == throughput.warmup_steps(setup.sim) + throughput.ENV_EPISODE_MIN_STEPS
    assert sum(r.size for r in episodes.resets) >= 3  # several episodes: random actions fall

    envs = _capture(monkeypatch, importlib.import_module(module), constructor)
    row = getattr(throughput, row_kind)(setup)
    try:
        targets, states, resets = _record(row, envs[0].task.sim, steps, envs[0].task)
    finally:
        row.close()
    np.testing.assert_array_equal(targets, episodes.targets)
    for step, calls in enumerate(resets):
        assert len(calls) <= 1
        np.testing.assert_array_equal(calls[0] if calls else [], episodes.resets[step])
    for done, state in episodes.states.items():
        np.testing.assert_array_equal(states[done - 1], state)


def test_the_replay_reproduces_every_pass_and_goes_on_from_the_warmups_end(throughput, monkeypatch):
    setup = _setup(throughput, 1)
    episodes = throughput.record_env_episodes(setup)
    steps, rejoin = len(episodes.targets), episodes.rejoin
    sims = _capture(monkeypatch, throughput, "cell_sim")
    replay = throughput.batchsim_env_episodes(setup, episodes)
    sim = sims[0]
    try:
        _, states, _ = _record(replay, sim, steps + (steps - rejoin))  # two passes
    finally:
        replay.close()
    assert {rejoin, steps} <= episodes.states.keys()
    for done, state in episodes.states.items():
        if done < steps:
            np.testing.assert_array_equal(states[done - 1], state)
    # the last step of a pass ends in the state before step `rejoin`, and the next pass goes on
    # from there through the same states again
    np.testing.assert_array_equal(states[steps - 1], episodes.states[rejoin])
    np.testing.assert_array_equal(states[steps:], states[rejoin:steps])
    assert "full passes: 2," in replay.notes()


def test_a_replay_that_leaves_the_recording_is_refused(throughput):
    setup = _setup(throughput, 1)
    episodes = throughput.record_env_episodes(setup)
    # a target the task never issued, in the last step before a check that is not followed by a
    # reset (a reset would put the world back in its start state)
    check = next(k for k in sorted(episodes.states) if not episodes.resets[k - 1].size)
    episodes.targets[check - 1, 0, 3] += 0.05
    replay = throughput.batchsim_env_episodes(setup, episodes)
    try:
        with pytest.raises(RuntimeError, match=f"left the recording at step {check}$"):
            for _ in range(check):
                replay.step()
    finally:
        replay.close()



def test_the_env_rows_are_judged_against_their_own_episodes_only(throughput):
    cell, episodes_row = throughput.Cell("h1", 1, 1, False), throughput.ENV_EPISODES

    def row(kind: str, rate: float, step_us: float):
        return throughput.Row(cell, kind, rate, 20_000.0, "", 0.0, step_us)

    bare, same = row("BatchSim", 16_000, 62.0), row(episodes_row, 14_000, 68.0)
    env = row("PettingZoo env", 12_000, 71.0)

    assert throughput.front_end_verdicts([bare, same, env]) == [
        "- h1: PettingZoo env at N=1, 1 thread: 17% overhead over BatchSim's step in the same episodes "
        "(target <= 30%: met); 33% over the BatchSim row's"]
    where = "- h1, N=1, 1 thread: BatchSim.step in the"
    assert throughput.physics_slowdowns([bare, same, env]) == [
        f"{where} {episodes_row} row 68 µs, in the BatchSim row 62 µs (+10%)",
        f"{where} PettingZoo env row 71 µs, in the {episodes_row} row 68 µs (+4%)"]
    # without the episodes row the BatchSim row stands in, and the target is not judged
    assert throughput.front_end_verdicts([bare, env]) == [
        "- h1: PettingZoo env at N=1, 1 thread: 33% overhead over BatchSim's step in the BatchSim row "
        f"(target <= 30%: not judged without the {episodes_row!r} row)"]
    assert throughput.physics_slowdowns([bare, env]) == [
        f"{where} PettingZoo env row 71 µs, in the BatchSim row 62 µs (+15%)"]
