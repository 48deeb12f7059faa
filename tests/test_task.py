"""WbcTask: observation layout and history windows, critic state, rewards, commands, references,
curriculum knobs, terminations and input checking."""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np
import pytest

from jaeger_marl.robots import get_robot
from jaeger_marl.sim import Randomization
from jaeger_marl.task import MotionLibrary, TaskConfig, WbcTask, kernels, procedural_library
from jaeger_marl.task.rewards import REWARD_TERMS
from terrain_rays import ground_below

WEIGHTS = {term.name: term.weight for term in REWARD_TERMS}
OBS_DIM = {"h1": 87, "h1_2": 95}


@pytest.fixture
def tasks():
    """Builds tasks (short episodes, seeded) and closes their thread pools afterwards."""
    made = []

    def factory(robot="h1", n=1, seed=0, library=None, **config):
        config.setdefault("episode_length_s", 2.0)
        made.append(WbcTask(robot, n, TaskConfig(**config), seed=seed, library=library))
        return made[-1]

    yield factory
    for task in made:
        task.close()


def blocks(task: WbcTask, obs: np.ndarray) -> dict[str, np.ndarray]:
    """The named slices of a per-step observation (last axis)."""
    d = task.robot.num_dof
    return {"ang_vel": obs[..., 0:3], "gravity": obs[..., 3:6], "command": obs[..., 6:11],
            "dof_pos": obs[..., 11:11 + d], "dof_vel": obs[..., 11 + d:11 + 2 * d],
            "actions": obs[..., 11 + 2 * d:11 + 3 * d], "ref": obs[..., 11 + 3 * d:11 + 4 * d]}


def random_actions(task: WbcTask, rng: np.random.Generator, scale: float = 0.3) -> np.ndarray:
    return rng.uniform(-scale, scale, (task.num_worlds, task.robot.num_dof))


def rollout(task: WbcTask, steps: int, seed: int = 1, scale: float = 0.3) -> list[np.ndarray]:
    """Steps with seeded random actions; returns the per-step observations seen."""
    rng = np.random.default_rng(seed)
    seen = []
    for _ in range(steps):
        task.step(random_actions(task, rng, scale))
        seen.append(task.step_obs.copy())
    return seen


def quat_from_roll_pitch(roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of R = Ry(pitch) Rx(roll): z-y-x Euler angles (roll, pitch, 0)."""
    cr, sr, cp, sp = np.cos(roll / 2), np.sin(roll / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    return np.stack([cp * cr, cp * sr, sp * cr, -sp * sr], axis=1)


def tilted_library(robot_name: str, roll_end: float, pitch_end: float) -> MotionLibrary:
    """A procedural library whose root rolls and pitches linearly from 0 to the given angles."""
    robot = get_robot(robot_name)
    base = procedural_library(robot, 2, duration=3.0, seed=4)
    clips = []
    for clip in base.clips:
        s = np.linspace(0.0, 1.0, len(clip.dof_pos))
        clips.append(dataclasses.replace(clip, root_quat=quat_from_roll_pitch(roll_end * s, pitch_end * s)))
    return MotionLibrary(robot.name, robot.joint_names, clips)


# ------------------------------------------------------------------------------ sizes, windows
@pytest.mark.parametrize("robot", ["h1", "h1_2"])
def test_observation_and_window_sizes(tasks, robot):
    task = tasks(robot, n=2)
    d = OBS_DIM[robot]
    assert task.obs_dim == d == 11 + 4 * task.robot.num_dof
    assert task.step_obs.shape == (2, d)
    assert task.lower_obs.shape == (2, 15 * d)
    assert task.upper_obs.shape == (2, 3 * d)
    assert task.lower_obs.dtype == task.upper_obs.dtype == np.float32
    assert task.state.shape == (2, task.state_dim)
    assert task.state_dim > d


def test_history_lengths_configurable(tasks):
    task = tasks(lower_history=4, upper_history=2)
    assert task.lower_obs.shape == (1, 4 * 87)
    assert task.upper_obs.shape == (1, 2 * 87)
    seen = rollout(task, 6)
    np.testing.assert_array_equal(task.lower_obs.reshape(4, 87), np.concatenate(seen[-4:]))
    np.testing.assert_array_equal(task.upper_obs.reshape(2, 87), np.concatenate(seen[-2:]))


def test_upper_history_may_exceed_lower(tasks):
    task = tasks(lower_history=2, upper_history=5)
    seen = rollout(task, 7)
    np.testing.assert_array_equal(task.upper_obs.reshape(5, 87), np.concatenate(seen[-5:]))
    np.testing.assert_array_equal(task.lower_obs.reshape(2, 87), np.concatenate(seen[-2:]))


@pytest.mark.parametrize("bad", [{"lower_history": 0}, {"upper_history": -1}])
def test_history_must_be_positive(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        TaskConfig(**bad)


def test_windows_are_shift_registers_over_the_same_observation(tasks):
    """Both windows end with the latest per-step observation; the lower window's last 3 steps are
    the upper window; older steps are the earlier observations, oldest first, padded at the start
    with the episode's first observation. 20 steps: more than the history, so the ring wraps."""
    task = tasks(n=2)
    d = task.obs_dim
    history = [task.step_obs.copy()] * 15
    rng = np.random.default_rng(1)
    for _ in range(20):
        task.step(random_actions(task, rng))
        history.append(task.step_obs.copy())
        lower = task.lower_obs.reshape(2, 15, d)
        np.testing.assert_array_equal(lower, np.stack(history[-15:], axis=1))
        np.testing.assert_array_equal(lower[:, -1], task.step_obs)
        np.testing.assert_array_equal(task.upper_obs.reshape(2, 3, d)[:, -1], task.step_obs)
        np.testing.assert_array_equal(task.lower_obs[:, -3 * d:], task.upper_obs)
    assert not np.array_equal(history[-1], history[-2])


def test_reset_history_is_first_observation_repeated(tasks):
    task = tasks(n=3)
    d = task.obs_dim
    for window, steps in ((task.lower_obs, 15), (task.upper_obs, 3)):
        rows = window.reshape(3, steps, d)
        np.testing.assert_array_equal(rows, np.broadcast_to(task.step_obs[:, None], rows.shape))


def test_partial_reset_does_not_leak_across_episodes_or_worlds(tasks):
    task = tasks(n=3)
    control = tasks(n=3)  # same seed, never reset: the other worlds must evolve exactly like it
    rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(12):
        task.step(random_actions(task, rng_a))
        control.step(random_actions(control, rng_b))
    d = task.obs_dim
    lower_before, upper_before = task.lower_obs.copy(), task.upper_obs.copy()
    assert not np.all(lower_before[1].reshape(15, d) == lower_before[1, :d])  # it has a history

    assert list(task.reset([1])) == [1]
    np.testing.assert_array_equal(task.lower_obs[[0, 2]], lower_before[[0, 2]])
    np.testing.assert_array_equal(task.upper_obs[[0, 2]], upper_before[[0, 2]])
    reset_obs = task.step_obs[1].copy()
    np.testing.assert_array_equal(task.lower_obs[1].reshape(15, d), np.tile(reset_obs, (15, 1)))
    np.testing.assert_array_equal(task.upper_obs[1].reshape(3, d), np.tile(reset_obs, (3, 1)))
    assert task.steps.tolist() == [12, 0, 12]
    np.testing.assert_array_equal(task.actions[1], 0.0)

    for k in range(1, 6):
        actions = random_actions(task, rng_a)
        task.step(actions)
        control.step(actions)
        lower = task.lower_obs.reshape(3, 15, d)
        # World 1's window: its first observation, then only this episode's steps.
        np.testing.assert_array_equal(lower[1, :15 - k], np.tile(reset_obs, (15 - k, 1)))
        # The others are untouched by world 1's reset.
        np.testing.assert_array_equal(task.lower_obs[[0, 2]], control.lower_obs[[0, 2]])
        np.testing.assert_array_equal(task.reward[[0, 2]], control.reward[[0, 2]])


# ---------------------------------------------------------------------------- observation slices
@pytest.mark.parametrize("robot", ["h1", "h1_2"])
def test_root_mode_observation_slices(tasks, robot):
    task = tasks(robot, n=2, command_resample_s=100.0)
    cfg, r = task.config, task.robot
    at_reset = blocks(task, task.step_obs)
    np.testing.assert_array_equal(at_reset["ang_vel"], 0.0)
    np.testing.assert_allclose(at_reset["gravity"], [[0.0, 0.0, -1.0]] * 2, atol=1e-6)
    np.testing.assert_array_equal(at_reset["actions"], 0.0)
    np.testing.assert_allclose(at_reset["command"][:, 3:], [[0.0, 1.0]] * 2)  # clock at phase 0

    rng = np.random.default_rng(3)
    for k in range(1, 8):
        actions = random_actions(task, rng)
        task.step(actions)
        o = blocks(task, task.step_obs)
        np.testing.assert_allclose(o["ang_vel"], task.sim.base_ang_vel * cfg.ang_vel_scale, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(o["gravity"], task.projected_gravity, atol=1e-6)
        assert np.linalg.norm(o["gravity"], axis=1) == pytest.approx(1.0, abs=1e-5)
        np.testing.assert_allclose(o["command"][:, 0:2], task.command[:, :2] * 2.0, rtol=1e-6)
        np.testing.assert_allclose(o["command"][:, 2], task.command[:, 2] * 0.25, rtol=1e-6)
        phase = 2 * np.pi * k * task.dt / cfg.gait_period
        np.testing.assert_allclose(o["command"][:, 3], np.sin(phase), atol=1e-6)
        np.testing.assert_allclose(o["command"][:, 4], np.cos(phase), atol=1e-6)
        np.testing.assert_allclose(np.square(o["command"][:, 3:]).sum(axis=1), 1.0, atol=1e-6)
        np.testing.assert_allclose(o["dof_pos"], task.sim.joint_pos - r.default_pose, atol=1e-6)
        np.testing.assert_allclose(o["dof_vel"], task.sim.joint_vel * 0.05, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(o["actions"], actions, atol=1e-7)
        np.testing.assert_array_equal(o["ref"][:, r.lower_idx], 0.0)  # no lower reference
        np.testing.assert_allclose(o["ref"][:, r.upper_idx], task.ref_dof[:, r.upper_idx], atol=1e-7)
        lib = task.library
        expected = lib.sample(lib.dof_pos, task.clip, task.clip_time)[:, r.upper_idx]
        np.testing.assert_allclose(o["ref"][:, r.upper_idx], expected, atol=1e-6)
    assert np.abs(o["dof_vel"]).max() > 0  # the robot actually moved


@pytest.mark.parametrize("robot", ["h1", "h1_2"])
def test_pose_mode_observation_slices(tasks, robot):
    """Pose mode: target roll/pitch in the command block, a lower-body joint reference."""
    lib = tilted_library(robot, roll_end=0.08, pitch_end=-0.12)
    task = tasks(robot, n=2, mode="pose", library=lib)
    r = task.robot
    rng = np.random.default_rng(5)
    for _ in range(6):
        o = blocks(task, task.step_obs)
        frames = lib.frame_index(task.clip, task.clip_time)
        t_frac = np.array([(f - lib.start[c]) / (lib.length[c] - 1)
                           for f, c in zip(frames[0] + frames[2], task.clip)])
        np.testing.assert_allclose(o["command"][:, 3], 0.08 * t_frac, atol=1e-5)
        np.testing.assert_allclose(o["command"][:, 4], -0.12 * t_frac, atol=1e-5)
        heading_vel = lib.sample(lib.lin_vel_heading, task.clip, task.clip_time)
        np.testing.assert_allclose(o["command"][:, 0:2], heading_vel * 2.0, atol=1e-6)
        ref = lib.sample(lib.dof_pos, task.clip, task.clip_time)
        np.testing.assert_allclose(o["ref"], ref, atol=1e-6)
        assert np.abs(o["ref"][:, r.lower_idx]).max() > 0.1
        task.step(random_actions(task, rng, 0.1))
    assert (t_frac > 0).all()


@pytest.mark.parametrize("action_bounds", ["unit", "joint_range"])
def test_pose_mode_starts_at_the_reference(tasks, action_bounds):
    """The start pose is the first reference, and the action history reads the targets the servos
    hold until the first action arrives: that pose in action units, within the bounds."""
    task = tasks(mode="pose", n=16, action_bounds=action_bounds)
    lib, r = task.library, task.robot
    ref = lib.sample(lib.dof_pos, task.clip, task.clip_time)
    np.testing.assert_allclose(task.sim.joint_pos, ref, atol=1e-12)
    np.testing.assert_allclose(blocks(task, task.step_obs)["gravity"], [[0, 0, -1]] * 16, atol=1e-6)
    held = (task.sim.joint_pos - r.default_pose) / r.action_scale
    low, high = task.action_low, task.action_high
    expected = np.clip(held, low, high)
    np.testing.assert_allclose(task.actions, expected, atol=1e-12)
    np.testing.assert_allclose(blocks(task, task.step_obs)["actions"], expected, atol=1e-6)
    if action_bounds == "joint_range":
        np.testing.assert_allclose(task.actions, held, atol=1e-12)  # every start pose in reach
    else:
        assert (np.abs(held) > 1).any() and np.abs(task.actions).max() <= 1  # some clipped


def test_root_mode_action_history_starts_at_zero(tasks):
    task = tasks(n=4)
    task.step(random_actions(task, np.random.default_rng(0)))
    task.reset([1, 2])
    np.testing.assert_array_equal(task.actions[[1, 2]], 0.0)
    assert np.abs(task.actions[[0, 3]]).max() > 0


def test_root_commands_within_configured_ranges(tasks):
    ranges = dict(lin_vel_x=(0.2, 0.6), lin_vel_y=(-0.3, -0.1), yaw_rate=(0.1, 0.4))
    task = tasks(n=8, standing_probability=0.0, **ranges)
    commands = []
    for _ in range(8):
        task.reset()
        commands.append(task.command.copy())
    commands = np.concatenate(commands)
    for k, (lo, hi) in enumerate(ranges.values()):
        assert (commands[:, k] >= lo).all() and (commands[:, k] <= hi).all()
        assert commands[:, k].std() > 0.05 * (hi - lo)  # drawn, not fixed

    standing = tasks(n=8, standing_probability=1.0, **ranges)
    np.testing.assert_array_equal(standing.command, 0.0)


def test_commands_are_the_numbers_of_four_uniform_draws(tasks):
    """The commands draw the stream that separate uniform draws (vx, vy, yaw rate, standing)
    drew, so runs seeded before the draws were fused reproduce."""
    task = tasks(n=6, standing_probability=0.5, randomization="off")
    cfg, twin = task.config, copy.deepcopy(task.rng)
    task.reset()
    twin.integers(len(task.library), size=6)  # the reset's clip draw comes first
    expected = np.stack([twin.uniform(*cfg.lin_vel_x, 6), twin.uniform(*cfg.lin_vel_y, 6),
                         twin.uniform(*cfg.yaw_rate, 6)], axis=1)
    standing = twin.uniform(size=6) < cfg.standing_probability
    expected[standing] = 0.0
    assert 0 < standing.sum() < 6  # both kinds of command occur
    np.testing.assert_array_equal(task.command, expected)


def test_commands_resampled_at_the_interval(tasks):
    task = tasks(n=4, command_resample_s=0.1, standing_probability=0.0)  # every 5 policy steps
    first = task.command.copy()
    rollout(task, 4)
    np.testing.assert_array_equal(task.command, first)
    rollout(task, 1)
    assert (task.command != first).all(axis=1).all()


# --------------------------------------------------------------------------------- critic state
@pytest.mark.parametrize("mode", ["root", "pose"])
def test_critic_state(tasks, mode):
    task = tasks(n=2, mode=mode)
    d = task.obs_dim
    rollout(task, 5)
    assert task.state.shape == (2, task.state_dim)
    assert np.isfinite(task.state).all()
    np.testing.assert_array_equal(task.state[:, :d], task.step_obs)
    np.testing.assert_allclose(task.state[:, d:d + 3], task.sim.base_lin_vel * 2.0, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(task.state[:, d + 3], task.sim.friction, rtol=1e-6)
    # Privileged terms make the state more than the observation, and they differ across worlds.
    assert not np.array_equal(task.state[0, d:], task.state[1, d:])


def test_foot_forces_are_read_in_each_worlds_own_weight(tasks):
    """Worlds with drawn link masses, standing still, carry about one of their own body weights on
    their feet in the critic's state (its foot forces sit just before the control delay). In the
    nominal robot's weight, these worlds would read 0.9 to 1.1."""
    masses = dataclasses.replace(Randomization.off(), link_mass_scale=(0.7, 1.3))
    task = tasks(n=4, randomization=masses, seed=3)
    weights = task.sim.weight / (9.81 * mujoco.mj_getTotalmass(task.sim.model))
    assert weights.max() - weights.min() > 0.1  # the draws differ enough to tell the two readings apart
    load = []
    for _ in range(40):  # 0.8 s: the zero-action robot only tips over after ~1.2 s
        task.step(np.zeros_like(task.actions))
        load.append(task.state[:, -7:-1][:, [2, 5]].sum(axis=1))
    mean_load = np.mean(load[5:], axis=0)  # over the servos' settling sway
    np.testing.assert_allclose(mean_load, 1.0, rtol=0.05)
    assert mean_load.max() / mean_load.min() < 1.01


# ------------------------------------------------------------------------------------- rewards
@pytest.mark.parametrize("mode", ["root", "pose"])
def test_reward_is_the_sum_of_its_terms(tasks, mode):
    task = tasks(n=3, mode=mode)
    rng = np.random.default_rng(0)
    for _ in range(10):
        task.step(random_actions(task, rng))
        total = np.sum([v for v in task.reward_terms.values()], axis=0)
        np.testing.assert_allclose(task.reward, total, rtol=1e-12, atol=1e-12)
        assert np.isfinite(task.reward).all()
    # Tracking terms are positive, penalties non-positive (weights carry the sign).
    assert (task.reward_terms["upper_dof_pos"] > 0).all()
    assert (task.reward_terms["upper_action_rate"] < 0).all()
    assert task.reward_terms["upper_dof_pos"].max() <= WEIGHTS["upper_dof_pos"] * task.dt


def documented_terms(task: WbcTask) -> dict[str, np.ndarray]:
    """Every term as rewards.py's docstring states it (before weight x dt), in numpy from the
    task's and the simulator's arrays: an oracle for the compiled kernel."""
    sim, cfg, r = task.sim, task.config, task.robot
    up, lo = r.upper_idx, r.lower_idx
    q, f = sim.joint_pos, sim.foot_force
    tracking = lambda idx: np.exp(-4 * np.abs(task.ref_dof[:, idx] - q[:, idx]).mean(axis=1))
    rate = lambda idx: np.square(task.actions[:, idx] - task.prev_actions[:, idx]).sum(axis=1)
    moving = np.linalg.norm(task.command[:, :2], axis=1) > 0.1
    excess = np.maximum(np.linalg.norm(f, axis=2) / sim.weight[:, None] - cfg.max_contact_force, 0.0)
    return {
        "upper_dof_pos": tracking(up), "lower_dof_pos": tracking(lo),
        "feet_height": np.exp(-10 * np.abs(task.ref_feet_height - (sim.foot_pos[:, :, 2] - ground_below(
            sim.model, sim.foot_pos)))).mean(axis=1),
        "linear_velocity": np.exp(-4 * np.linalg.norm(task.command[:, :2] - task.base_lin_vel_heading,
                                                      axis=1)),
        "angular_velocity": np.exp(-4 * np.abs(task.command[:, 2] - sim.base_ang_vel[:, 2])),
        "roll_pitch": np.exp(-4 * np.abs(task.ref_roll_pitch - task.base_rpy[:, :2]).mean(axis=1)),
        "torque_limits": (np.abs(sim.torque) > cfg.soft_limit * r.torque_limit).sum(axis=1),
        "dof_pos_limits": ((q < task.soft_range[:, 0]) | (q > task.soft_range[:, 1])).sum(axis=1),
        "dof_vel_limits": (np.abs(sim.joint_vel) > cfg.soft_limit * r.velocity_limit).sum(axis=1),
        "dof_acc": np.square(sim.joint_acc).sum(axis=1),
        "lower_action_rate": rate(lo), "upper_action_rate": rate(up),
        "action_smoothness": np.square(task.actions - 2 * task.prev_actions
                                       + task.prev_prev_actions).sum(axis=1),
        "torque": np.square(sim.torque).sum(axis=1),
        "feet_air_time": moving * ((task.air_time_at_touchdown - cfg.air_time_target)
                                   * task.first_contact).sum(axis=1),
        "feet_contact_force": np.square(excess).sum(axis=1),
        "stumble": (np.linalg.norm(f[:, :, :2], axis=2) > 5 * np.abs(f[:, :, 2])).any(axis=1),
        "orientation": np.square(task.projected_gravity[:, :2]).sum(axis=1),
        "alive": ~task.terminated,
        "termination": task.terminated & ~sim.diverged,
    }


@pytest.mark.parametrize("mode,terrain", [("root", "flat"), ("pose", "flat"), ("root", "rough")])
def test_reward_terms_match_their_documented_formulas(tasks, mode, terrain):
    every_term_on = {"alive": 1.0, "termination": -1.0}
    task = tasks(n=4, mode=mode, reward_weights=every_term_on, randomization="paper", terrain=terrain)
    if terrain == "rough":  # off the flat spawn disc, onto the bumps: the feet's heights count from them
        qpos = np.tile(task.sim.default_qpos(), (4, 1))
        qpos[:, :2] = [[3.0, 2.0], [-4.5, 7.25], [10.0, -6.0], [-8.0, -8.0]]
        qpos[:, 2] += 0.06
        task.sim.reset(qpos=qpos)
    rng = np.random.default_rng(3)
    seen_contact = seen_events = 0
    for _ in range(40):
        task.step(random_actions(task, rng, scale=1.0))
        expected = documented_terms(task)
        for term in task.terms:
            want = term.weight * task.dt * np.where(task.sim.diverged, 0.0, expected[term.name])
            np.testing.assert_allclose(task.reward_terms[term.name], want, rtol=1e-9, atol=1e-12,
                                       err_msg=term.name)
        seen_contact += task.first_contact.sum()
        seen_events += sum(expected[name].sum() for name in ("torque_limits", "dof_pos_limits",
                                                             "dof_vel_limits", "stumble"))
        finished = np.flatnonzero(task.terminated | task.truncated)
        task.reset(finished)
        for w in range(task.num_worlds):  # the infos' values: after a step or a reset
            assert task.world_info(w) == expected_world_info(task, w)
    assert seen_contact and seen_events  # the count and event terms were exercised, not all zero


def test_base_orientation_terms_match_the_rotation_helpers(tasks):
    from jaeger_marl.math import projected_gravity, quat_to_rpy

    task = tasks(n=3)
    rollout(task, 20, scale=1.0)
    q = task.sim.base_quat
    np.testing.assert_allclose(task.base_rpy, quat_to_rpy(q), atol=1e-12)
    np.testing.assert_allclose(task.projected_gravity, projected_gravity(q), atol=1e-12)
    yaw, v = task.base_rpy[:, 2], task.sim.base_lin_vel_world
    heading = np.stack([np.cos(yaw) * v[:, 0] + np.sin(yaw) * v[:, 1],
                        -np.sin(yaw) * v[:, 0] + np.cos(yaw) * v[:, 1]], axis=1)
    np.testing.assert_allclose(task.base_lin_vel_heading, heading, atol=1e-12)


def test_mode_specific_reward_terms(tasks):
    root, pose = tasks(mode="root"), tasks(mode="pose")
    assert "feet_air_time" in root.reward_terms and "lower_dof_pos" not in root.reward_terms
    assert "lower_dof_pos" in pose.reward_terms and "feet_air_time" not in pose.reward_terms
    # Every term with a nonzero default weight is active in both modes, apart from the two above.
    shared = {name for name, w in WEIGHTS.items() if w != 0} - {"feet_air_time", "lower_dof_pos"}
    assert shared <= set(root.reward_terms) and shared <= set(pose.reward_terms)
    off = {name for name, w in WEIGHTS.items() if w == 0}  # zero weight: not computed at all
    assert not off & (set(root.reward_terms) | set(pose.reward_terms))
    rollout(pose, 3)
    assert 0 < pose.reward_terms["lower_dof_pos"][0] <= WEIGHTS["lower_dof_pos"] * pose.dt


def test_reward_weight_override_scales_that_term(tasks):
    base = tasks(n=2)
    doubled = tasks(n=2, reward_weights={"upper_dof_pos": 2 * WEIGHTS["upper_dof_pos"]})
    dropped = tasks(n=2, reward_weights={"orientation": 0.0})
    assert "orientation" not in dropped.reward_terms
    for task in (base, doubled, dropped):
        rollout(task, 4)
    np.testing.assert_allclose(doubled.reward_terms["upper_dof_pos"], 2 * base.reward_terms["upper_dof_pos"],
                               rtol=1e-12)
    for name in set(base.reward_terms) - {"upper_dof_pos"}:
        np.testing.assert_array_equal(doubled.reward_terms[name], base.reward_terms[name])
    np.testing.assert_allclose(doubled.reward - base.reward, base.reward_terms["upper_dof_pos"], rtol=1e-9)
    np.testing.assert_allclose(dropped.reward, base.reward - base.reward_terms["orientation"], rtol=1e-9)


def test_unknown_reward_weight_rejected(tasks):
    with pytest.raises(ValueError, match="no_such_term"):
        tasks(reward_weights={"no_such_term": 1.0})


# ------------------------------------------------------------------------- references, curricula
def test_hold_upper_default_ignores_upper_actions(tasks):
    task = tasks(n=2, hold_upper_default=True)
    r = task.robot
    up, lo = r.upper_idx, r.lower_idx
    rng = np.random.default_rng(2)
    for _ in range(5):
        actions = rng.uniform(-1, 1, (2, r.num_dof))
        task.step(actions)
        np.testing.assert_array_equal(task.actions[:, up], 0.0)
        np.testing.assert_allclose(task.sim.targets[:, up], np.broadcast_to(r.default_pose[up], (2, up.size)))
        np.testing.assert_allclose(task.sim.targets[:, lo], r.default_pose[lo] + r.action_scale * actions[:, lo])
        np.testing.assert_allclose(task.ref_dof[:, up], np.broadcast_to(r.default_pose[up], (2, up.size)))


@pytest.mark.parametrize("mode", ["root", "pose"])
def test_amplitude_scale_halves_the_reference_deviation(tasks, mode):
    full = tasks(n=3, mode=mode, seed=11, amplitude_scale=1.0)
    half = tasks(n=3, mode=mode, seed=11, amplitude_scale=0.5)
    q0 = full.robot.default_pose
    joints = full.robot.upper_idx if mode == "root" else slice(None)
    zeros = np.zeros((3, full.robot.num_dof))
    for _ in range(30):  # root-mode clips start at the default pose: give them time to move
        np.testing.assert_array_equal(half.clip, full.clip)
        dev_full = full.ref_dof[:, joints] - q0[joints]
        dev_half = half.ref_dof[:, joints] - q0[joints]
        np.testing.assert_allclose(dev_half, 0.5 * dev_full, atol=1e-12)
        full.step(zeros)
        half.step(zeros)
    assert np.abs(dev_full).max() > 0.05


@pytest.mark.parametrize("bad", [-0.1, 1.5])
def test_amplitude_scale_range_checked(bad):
    with pytest.raises(ValueError, match=r"amplitude_scale must be in \[0, 1\]"):
        TaskConfig(amplitude_scale=bad)


@pytest.mark.parametrize("bad,match", [
    ({"lin_vel_x": (float("nan"), 1.0)}, "lin_vel_x: invalid range"),
    ({"yaw_rate": (-0.5, float("inf"))}, "yaw_rate: invalid range"),
    ({"gait_period": 0.0}, "gait_period must be > 0"),
    ({"episode_length_s": float("nan")}, "episode_length_s must be finite"),
    ({"dof_vel_scale": float("inf")}, "dof_vel_scale must be finite"),
    ({"standing_probability": 1.5}, r"standing_probability must be in \[0, 1\]"),
    ({"stance_fraction": 1.0}, r"stance_fraction must be in \[0, 1\): each foot needs a swing phase"),
    ({"reward_weights": {"orientation": float("nan")}}, "reward_weights must be finite"),
])
def test_non_finite_and_meaningless_options_rejected(bad, match):
    """A NaN or inf option would reach every observation or reward without the physics
    diverging (so no divergence reset would catch it); a zero gait period divides by zero."""
    with pytest.raises(ValueError, match=match):
        TaskConfig(**bad)


# -------------------------------------------------------------------------------- terminations
@pytest.mark.parametrize("robot", ["h1", "h1_2"])
def test_falling_robot_terminates(tasks, robot):
    task = tasks(robot, n=2, episode_length_s=5.0, randomization="off")
    zeros = np.zeros((2, task.robot.num_dof))
    for _ in range(int(4.0 / task.dt)):  # no balance: the default pose alone topples over
        task.step(zeros)
        assert not task.truncated.any()
        if task.terminated.all():
            break
    assert task.terminated.all() and not task.truncated.any()
    tilt = np.abs(task.base_rpy[:, :2]).max(axis=1)
    height = task.sim.base_pos[:, 2] - task.sim.foot_pos[:, :, 2].min(axis=1)
    assert ((tilt > task.config.max_roll_pitch) | (height < 0.5 * task.robot.base_height)).all()


def test_large_random_actions_terminate(tasks):
    task = tasks(n=2, episode_length_s=5.0)
    rng = np.random.default_rng(0)
    ended = np.zeros(2, dtype=bool)
    for _ in range(int(4.0 / task.dt)):
        task.step(rng.uniform(-3, 3, (2, task.robot.num_dof)))
        assert not task.truncated.any()
        ended |= task.terminated
        if ended.all():
            break
    assert ended.all()


def test_truncation_at_episode_length(tasks):
    task = tasks(n=2, episode_length_s=0.2, randomization="off")  # 10 policy steps
    assert task.max_steps == 10
    zeros = np.zeros((2, task.robot.num_dof))
    for _ in range(9):
        task.step(zeros)
        assert not task.truncated.any() and not task.terminated.any()
    task.step(zeros)
    assert task.truncated.all() and not task.terminated.any()
    task.reset()
    assert not task.truncated.any() and task.steps.tolist() == [0, 0]


def test_an_episode_shorter_than_half_a_policy_step_is_refused(tasks):
    """It rounds to no step, so every step would truncate (and an evaluation would score none)."""
    assert tasks(episode_length_s=0.011).max_steps == 1  # rounds up to one 0.02 s step
    with pytest.raises(ValueError, match=r"episode_length_s: an episode of 0.01 s rounds to no policy "
                                         r"step of 0.02 s"):
        WbcTask("h1", 1, TaskConfig(episode_length_s=0.01))


@pytest.mark.parametrize("duration", [0.2, 0.3, 0.5])
def test_pose_mode_truncates_at_clip_end(tasks, duration):
    """Clips shorter than a second start at their first frame, so the episode ends after exactly
    duration / dt steps (not a step late from rounding in the accumulated clip time)."""
    robot = get_robot("h1")
    lib = procedural_library(robot, 2, duration=duration, seed=1)
    task = tasks(mode="pose", episode_length_s=5.0, randomization="off", library=lib)
    np.testing.assert_array_equal(task.clip_time, 0.0)
    steps = int(round(duration / task.dt))
    zeros = np.zeros((1, robot.num_dof))
    for _ in range(steps - 1):
        task.step(zeros)
        assert not task.truncated[0]
    task.step(zeros)
    assert task.truncated[0] and not task.terminated[0]


# ------------------------------------------------------------------------------ input checking
def test_reset_rejects_masks_and_bad_indices_before_changing_anything(tasks):
    task = tasks(n=3)
    for _ in range(4):
        task.step(np.zeros((3, task.robot.num_dof)))
    before = {name: getattr(task, name).copy() for name in ("clip", "clip_time", "command", "steps")}
    with pytest.raises(ValueError, match="boolean mask"):
        task.reset(np.array([False, False, True]))
    with pytest.raises(ValueError, match=r"indices must be in \[0, 3\)"):
        task.reset([-1])
    for fractional in ([1.9], ["2"]):  # cast to int they named worlds 1 and 2
        with pytest.raises(ValueError, match="give integer indices"):
            task.reset(fractional)
    for name, value in before.items():
        np.testing.assert_array_equal(getattr(task, name), value)


def expected_world_info(task, world: int) -> list[float]:
    """What ``world_info`` documents, read from the task's own arrays."""
    terms = [float(values[world]) for values in task.reward_terms.values()]
    return [*terms, float(task.sim.diverged[world]), float(task.steps[world])]


def test_state_dict_restores_the_infos_and_refuses_a_partial_snapshot(tasks):
    """A snapshot from before the info row was kept loads with its infos rebuilt from the
    restored state; one without a field the task owns is refused, nothing restored."""
    task = tasks(n=3)
    rng = np.random.default_rng(3)
    for _ in range(5):
        task.step(random_actions(task, rng))
    saved, infos = task.state_dict(), [task.world_info(w) for w in range(3)]
    for _ in range(3):
        task.step(random_actions(task, rng))
    earlier = {"task": {k: v for k, v in saved["task"].items() if k != "info_values"}, "sim": saved["sim"]}
    task.load_state_dict(earlier)
    assert [task.world_info(w) for w in range(3)] == infos == [expected_world_info(task, w) for w in range(3)]
    partial = {"task": {k: v for k, v in saved["task"].items() if k != "clip_time"}, "sim": saved["sim"]}
    with pytest.raises(ValueError, match=r"WbcTask lacks \['clip_time'\]"):
        task.load_state_dict(partial)
    # Refused in its second part (the sim's), or in a field after others that fit: nothing loaded.
    task.step(random_actions(task, rng))
    now = task.state_dict()
    bad_sim = {"task": saved["task"], "sim": {k: v for k, v in saved["sim"].items() if k != "rng"}}
    bad_field = {"task": {**saved["task"], "clip_time": np.zeros(4)}, "sim": saved["sim"]}
    bad_rng = {"task": {**saved["task"], "rng": {"bit_generator": "MT19937"}}, "sim": saved["sim"]}
    bad_slot = {"task": {**saved["task"], "_slot": task.history}, "sim": saved["sim"]}  # past the ring
    bad_head = {"task": saved["task"], "sim": {**saved["sim"], "_head": "0"}}
    for bad, message in ((bad_sim, r"BatchSim lacks \['rng'\]"), (bad_field, "'clip_time' does not fit"),
                         (bad_rng, "'rng' is not a PCG64 state"), ({"task": saved["task"]}, "holds 'task' and 'sim'"),
                         (bad_slot, rf"'_slot' of a WbcTask must be an integer in \[0, {task.history}\)"),
                         (bad_head, r"'_head' of a BatchSim must be an integer in \[0, \d+\), got '0'")):
        with pytest.raises(ValueError, match=message):
            task.load_state_dict(bad)
        assert_snapshots_equal(task.state_dict(), now)


def assert_snapshots_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], dict):
            assert_snapshots_equal(a[key], b[key])
        elif isinstance(a[key], np.ndarray):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        else:
            assert a[key] == b[key], key


def test_a_new_episode_is_not_flagged_diverged(tasks, tmp_path, monkeypatch):
    """Nor in the infos' values, which report the divergence with zero reward terms until then."""
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the blow-up to MUJOCO_LOG.TXT in the working directory
    task = tasks(n=2)
    task.sim.qvel[1] = 1e4
    task.step(np.zeros((2, task.robot.num_dof)))
    assert task.sim.diverged.tolist() == [False, True] and task.terminated[1]
    assert task.world_info(1) == [0.0] * len(task.reward_terms) + [1.0, 1.0]
    assert task.world_info(0) == expected_world_info(task, 0) and task.world_info(0)[-2:] == [0.0, 1.0]
    task.reset([1])
    assert not task.sim.diverged.any()
    assert task.world_info(1) == [0.0] * len(task.reward_terms) + [0.0, 0.0]


def test_construction_seed_equals_reseeding(tasks):
    """WbcTask(seed=s) starts where seed(s) + reset() does: what a front-end's reset(seed=s) or
    TorchRL's set_seed(s) does, so every way of seeding gives the same rollout."""
    built, reseeded = tasks(n=2, seed=11), tasks(n=2, seed=99)
    reseeded.seed(11)
    reseeded.reset()
    for a, b in ((built.state, reseeded.state), (built.command, reseeded.command),
                 (built.sim.friction, reseeded.sim.friction)):
        np.testing.assert_array_equal(a, b)


def test_rough_terrain_is_fixed_by_its_own_seed(tasks):
    a, b = tasks(terrain="rough", seed=1), tasks(terrain="rough", seed=2)
    c = tasks(terrain="rough", terrain_seed=1)
    np.testing.assert_array_equal(a.sim.model.hfield_data, b.sim.model.hfield_data)
    assert not np.array_equal(a.sim.model.hfield_data, c.sim.model.hfield_data)


@pytest.mark.parametrize("kept", [["upper_dof_pos"], []])
def test_one_or_no_reward_term_left_active(tasks, kept):
    """A weight of 0 removes a term, down to one term or none."""
    weights = {name: 0.0 for name in WEIGHTS if name not in kept}
    task = tasks(reward_weights=weights)
    task.step(np.zeros((1, task.robot.num_dof)))
    assert list(task.reward_terms) == kept
    *values, diverged, step = task.world_info(0)
    assert len(values) == len(kept) and (diverged, step) == (0.0, 1.0)
    assert task.reward[0] == pytest.approx(sum(values))


def test_unknown_config_key_names_it():
    with pytest.raises(TypeError, match="episode_lenght_s"):
        TaskConfig.from_kwargs(episode_lenght_s=3.0)


def test_scalar_options_stored_as_their_type_and_compile_nothing(tasks):
    """``amplitude_scale=1`` (an int) or a numpy scalar is stored as a float: the kernels are
    specialised on their arguments' types, and would otherwise compile anew (seconds)."""
    tasks().step(np.zeros((1, 19)))  # load the one specialisation of each kernel
    compiled = {k: set(getattr(kernels, k).signatures) for k in ("prepare_step", "after_step", "after_reset")}
    task = tasks(amplitude_scale=1, gait_period=np.float32(0.8), lower_history=np.int64(15),
                 hold_upper_default=np.bool_(True))
    cfg = task.config
    assert [type(v) for v in (cfg.amplitude_scale, cfg.gait_period, cfg.lower_history, cfg.hold_upper_default)] \
        == [float, float, int, bool]
    task.set_curriculum(amplitude_scale=np.float32(0.5), hold_upper_default=np.bool_(False))
    task.config.amplitude_scale = 1  # a direct assignment is cast as well
    assert type(task.config.amplitude_scale) is float and type(task.config.hold_upper_default) is bool
    task.step(np.zeros((1, task.robot.num_dof)))
    task.reset()
    assert {k: set(getattr(kernels, k).signatures) for k in compiled} == compiled


@pytest.mark.parametrize("option, value", [("hold_upper_default", 1), ("lower_history", 15.5),
                                           ("gait_period", True), ("episode_length_s", "20")])
def test_scalar_option_of_the_wrong_type_names_it(option, value):
    with pytest.raises(TypeError, match=option):
        TaskConfig(**{option: value})
    config = TaskConfig()
    with pytest.raises(TypeError, match=option):
        setattr(config, option, value)


def test_invalid_mode_rejected():
    with pytest.raises(ValueError, match="mode"):
        TaskConfig(mode="dance")


def test_nan_and_misshaped_actions_rejected(tasks):
    task = tasks(n=2)
    good = np.zeros((2, 19))
    bad = good.copy()
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        task.step(bad)
    bad[1, 4] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        task.step(bad)
    with pytest.raises(ValueError, match="shape"):
        task.step(np.zeros((2, 18)))
    with pytest.raises(ValueError, match="shape"):
        task.step(np.zeros(19))
    assert task.steps.tolist() == [0, 0]  # nothing was applied


def test_out_of_range_actions_are_clipped(tasks):
    task = tasks(n=2)
    r = task.robot
    assert (task.action_low >= -1).all() and (task.action_high <= 1).all()
    assert (task.action_low < task.action_high).all()
    # The bounds never ask for a target beyond the joint range.
    assert (r.default_pose + r.action_scale * task.action_low >= r.joint_range[:, 0] - 1e-6).all()
    assert (r.default_pose + r.action_scale * task.action_high <= r.joint_range[:, 1] + 1e-6).all()
    actions = np.stack([np.full(r.num_dof, 7.0), np.full(r.num_dof, -7.0)])
    task.step(actions)
    np.testing.assert_allclose(task.actions[0], task.action_high)
    np.testing.assert_allclose(task.actions[1], task.action_low)
    np.testing.assert_allclose(task.sim.targets, r.default_pose + r.action_scale * task.actions)
    np.testing.assert_allclose(blocks(task, task.step_obs)["actions"], task.actions, atol=1e-7)
    np.testing.assert_array_equal(actions[0], 7.0)  # the caller's array is not modified


@pytest.mark.parametrize("robot", ["h1", "h1_2"])
def test_joint_range_action_bounds_reach_every_joint_angle(tasks, robot):
    """action_bounds="joint_range": the bounds are the joint range in action units, so the PD
    targets of the largest actions are the joint limits; "unit" keeps [-1, 1] within it."""
    task, unit = tasks(robot, n=2, action_bounds="joint_range"), tasks(robot)
    r = task.robot
    np.testing.assert_allclose(r.default_pose + r.action_scale * task.action_low, r.joint_range[:, 0], atol=1e-5)
    np.testing.assert_allclose(r.default_pose + r.action_scale * task.action_high, r.joint_range[:, 1], atol=1e-5)
    np.testing.assert_array_equal(unit.action_low, np.maximum(task.action_low, -1.0))
    np.testing.assert_array_equal(unit.action_high, np.minimum(task.action_high, 1.0))
    task.step(np.stack([np.full(r.num_dof, 100.0), np.full(r.num_dof, -100.0)]))
    np.testing.assert_allclose(task.sim.targets, r.joint_range.T[::-1], atol=1e-5)
    with pytest.raises(ValueError, match="action_bounds must be one of"):
        tasks(robot, action_bounds="wide")


@pytest.mark.parametrize("knob", [{"amplitude_scale": 0.5}, {"hold_upper_default": True}])
def test_pose_mode_start_is_grounded_when_the_pose_is_not_the_clips(knob):
    from jaeger_marl.task.kinematics import sole_heights

    task = WbcTask("h1", 4, TaskConfig(mode="pose", randomization="off", **knob), seed=3)
    q = task.sim.qpos
    lowest = sole_heights(task.robot, q[:, :3], q[:, 3:7], q[:, 7:]).min(axis=1)
    np.testing.assert_allclose(lowest, 0.0, atol=0.005)
    if knob.get("hold_upper_default"):
        up = task.robot.upper_idx
        np.testing.assert_allclose(task.sim.joint_pos[:, up], np.tile(task.robot.default_pose[up], (4, 1)))


def test_train_and_eval_clip_sets_are_disjoint_and_cover_the_library():
    sets = {name: WbcTask("h1", 1, TaskConfig(clips=name, procedural_clips=10), seed=0).library
            for name in ("all", "train", "eval")}
    names = {k: {c.name for c in lib.clips} for k, lib in sets.items()}
    assert names["train"].isdisjoint(names["eval"])
    assert names["train"] | names["eval"] == names["all"] and len(names["eval"]) == 2
    with pytest.raises(ValueError, match="clips must be one of"):
        TaskConfig(clips="test")
    with pytest.raises(ValueError, match="holdout_fraction must be in"):
        TaskConfig(clips="train", holdout_fraction=1.5)
