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


def _setup(throughput, worlds: int):
    return throughput.make_setup(throughput.Cell("h1", worlds, 1, False), limit_steps=5, seed=0)


def _capture(monkeypatch, module, name: str) -> list:
    """Make ``module.name`` (a constructor) hand each object it builds to the returned list."""
    built, make = [], getattr(module, name)

    def capturing(*args, **kwargs):
        built.append(make(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(module, name, capturing)
    return built


def _steps_of(stepper, sim, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The PD targets ``sim`` was stepped with in ``steps`` calls of ``stepper``, and its physics
    state after each call (after the call's resets)."""
    targets, states, step = [], [], sim.step

    def recording(step_targets):
        targets.append(np.array(step_targets, dtype=float))
        step(step_targets)

    sim.step = recording
    for _ in range(steps):
        stepper.step()
        states.append(sim.physics_state.copy())
    return np.array(targets), np.array(states)


# front-end -> (its module, the env constructor its row calls, the row, the worlds tested)
FRONT_ENDS = {"pettingzoo": ("jaeger_marl.envs.humanoid_wbc_v0", "parallel_env", "pettingzoo_env_step", 1),
              "torchrl": ("jaeger_marl.envs.torchrl_env", "HumanoidWbcTorchEnv", "torchrl_env_step", 4)}


@pytest.mark.parametrize("front_end", FRONT_ENDS)
def test_the_recorded_episodes_are_the_env_rows_step_for_step(throughput, monkeypatch, front_end):
    if front_end == "torchrl":
        pytest.importorskip("torchrl")  # the [train] extra, which the test command installs
    module, constructor, row_kind, worlds = FRONT_ENDS[front_end]
    setup = _setup(throughput, worlds)
    episodes = throughput.record_env_episodes(setup)
    assert len(episodes.targets) == throughput.warmup_steps(setup.sim) + throughput.ENV_EPISODE_MIN_STEPS
    assert sum(r.size for r in episodes.resets) >= 3  # several episodes: random actions fall

    envs = _capture(monkeypatch, importlib.import_module(module), constructor)
    row = getattr(throughput, row_kind)(setup)
    try:
        targets, _ = _steps_of(row, envs[0].task.sim, len(episodes.targets))
    finally:
        row.close()
    np.testing.assert_array_equal(targets, episodes.targets)


def test_the_replay_reproduces_every_pass_and_goes_on_from_the_warmups_end(throughput, monkeypatch):
    setup = _setup(throughput, 1)
    episodes = throughput.record_env_episodes(setup)
    steps, rejoin = len(episodes.targets), episodes.rejoin
    sims = _capture(monkeypatch, throughput, "cell_sim")
    replay = throughput.batchsim_env_episodes(setup, episodes)
    sim = sims[0]
    try:
        _, states = _steps_of(replay, sim, steps + (steps - rejoin))  # two passes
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
    assert "2 full passes" in replay.notes()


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

