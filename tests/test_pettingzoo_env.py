"""The PettingZoo front-end: PettingZoo's own API tests, spaces, shared episode end, infos, input
checking, rendering, and interop (TorchRL's PettingZooWrapper, SuperSuit vector envs, pickling)."""

from __future__ import annotations

import contextlib
import copy as copying
import pickle
import warnings

import gymnasium
import mujoco
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, state_test
from pettingzoo.test.render_test import collect_render_results

import jaeger_marl
from jaeger_marl.envs import gym_single, humanoid_wbc_v0

ACT_DIM = {"h1": {"upper": 9, "lower": 10}, "h1_2": {"upper": 9, "lower": 12}}
OBS_DIM = {"h1": 87, "h1_2": 95}
COMBOS = [("h1", "root"), ("h1", "pose"), ("h1_2", "root"), ("h1_2", "pose")]


@pytest.fixture
def make():
    """Builds short-episode envs and closes them afterwards."""
    made = []

    def factory(robot="h1", mode="root", **config):
        config.setdefault("episode_length_s", 1.0)
        made.append(humanoid_wbc_v0.parallel_env(robot, mode, **config))
        return made[-1]

    yield factory
    for env in made:
        env.close()


def zero_actions(env) -> dict[str, np.ndarray]:
    return {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.possible_agents}


def sample_actions(env, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.possible_agents}


# --------------------------------------------------------------------------- PettingZoo's tests
# PettingZoo reports many failures (NaN observations, an agent given a reward after it died) as
# warnings: every warning fails the tests except these, which are this env's design (unbounded
# observations, two agents of different sizes named for their body parts).
BY_DESIGN = ("space value is -?infinity", "Agents have different (action|observation) space sizes",
             "Observations are different shapes", "We recommend agents to be named")


@contextlib.contextmanager
def warnings_fail_except_by_design():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for message in BY_DESIGN:
            warnings.filterwarnings("ignore", message=f".*{message}")
        yield


@pytest.mark.parametrize("robot,mode", COMBOS)
def test_parallel_api(make, robot, mode):
    with warnings_fail_except_by_design():
        parallel_api_test(make(robot, mode), num_cycles=120)


@pytest.mark.parametrize("robot,mode", [("h1", "root"), ("h1_2", "pose")])
def test_aec_api(robot, mode):
    env = humanoid_wbc_v0.env(robot=robot, mode=mode, episode_length_s=1.0)
    with warnings_fail_except_by_design():
        api_test(env, num_cycles=60)
    env.close()


def test_parallel_seed():
    parallel_seed_test(lambda: humanoid_wbc_v0.parallel_env("h1", episode_length_s=1.0), num_cycles=60)


def test_different_seeds_differ(make):
    a, b = make(), make()
    obs_a, _ = a.reset(seed=1)
    obs_b, _ = b.reset(seed=2)
    rng = np.random.default_rng(0)
    actions = sample_actions(a, rng)
    obs_a, *_ = a.step(actions)
    obs_b, *_ = b.step(actions)
    assert not np.array_equal(obs_a["lower"], obs_b["lower"])


@pytest.mark.parametrize("robot,mode", [("h1", "root"), ("h1_2", "pose")])
def test_state(make, robot, mode):
    with warnings_fail_except_by_design():
        state_test(humanoid_wbc_v0.env(robot=robot, mode=mode, episode_length_s=1.0),
                   make(robot, mode), num_cycles=30)
    env = make(robot, mode)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(10):
        env.step(sample_actions(env, rng))
        state = env.state()
        assert env.state_space.contains(state)
        assert state.shape == (env.task.state_dim,) and state.dtype == np.float32
        np.testing.assert_array_equal(state[:OBS_DIM[robot]], env.task.step_obs[0])
    state[:] = 0.0  # a copy: callers cannot corrupt the env
    assert np.abs(env.state()).max() > 0


@pytest.mark.parametrize("parallel,robot,mode", [(True, "h1", "root"), (True, "h1_2", "pose"),
                                                  (False, "h1", "root")])
def test_render_rgb_array(parallel, robot, mode):
    if parallel:
        env = humanoid_wbc_v0.parallel_env(robot, mode, render_mode="rgb_array", episode_length_s=1.0)
        env.reset(seed=0)
        frames = [env.render()]
        rng = np.random.default_rng(0)
        for _ in range(10):
            env.step(sample_actions(env, rng))
        frames.append(env.render())
    else:
        env = humanoid_wbc_v0.env(robot=robot, mode=mode, render_mode="rgb_array", episode_length_s=1.0)
        frames = collect_render_results(env)
    try:
        for frame in frames:
            assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
            assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 100 and frame.shape[1] > 100
            assert frame.std() > 5.0  # a scene, not a blank image
            assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 50
        if parallel:
            assert not np.array_equal(frames[0], frames[-1])  # the robot moved
    finally:
        env.close()


def test_frames_larger_than_the_model_framebuffer_render():
    """The models declare a 640 x 480 offscreen framebuffer; a larger frame (a 720p video) grows it."""
    from jaeger_marl.robots import get_robot
    from jaeger_marl.sim import BatchSim
    from jaeger_marl.sim.render import WorldRenderer

    sim = BatchSim(get_robot("h1"), 1)
    renderer = WorldRenderer(sim, width=1280, height=720)
    try:
        frame = renderer.render(0)
        assert frame.shape == (720, 1280, 3) and frame.std() > 5.0
    finally:
        renderer.close()
        sim.close()


@pytest.mark.parametrize("front_end", ["pettingzoo", "gymnasium"])
def test_render_without_mode_warns_and_returns_none(front_end):
    env = ONE_WORLD_FRONT_ENDS[front_end]("h1", episode_length_s=1.0)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="without a render_mode"):
        assert env.render() is None
    env.close()


def test_human_mode_without_a_display_is_refused_when_made(monkeypatch):
    """Not in the first step: that step would have run before the viewer failed."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="needs a display.*rgb_array"):
        humanoid_wbc_v0.parallel_env("h1", render_mode="human")


def test_rendering_without_an_opengl_platform_names_mujoco_gl(tmp_path):
    """In a process with no display and no MUJOCO_GL, MuJoCo's GLFW has nothing to open: the
    error says what to set instead of MuJoCo's own fatal error. The command line sets EGL there
    by itself."""
    import os
    import subprocess
    import sys

    script = ("import jaeger_marl\n"
              "from jaeger_marl import RenderingUnavailable\n"
              "env = jaeger_marl.parallel_env('h1', render_mode='rgb_array')\n"
              "env.reset(seed=0)\n"
              "try:\n    env.render()\nexcept RenderingUnavailable as exc:\n    print('refused:', exc)\n"
              "from jaeger_marl.cli import _headless_rendering_default\n"
              "_headless_rendering_default()\n"
              "import os; print('MUJOCO_GL =', os.environ['MUJOCO_GL'])\n")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}
    run = subprocess.run([sys.executable, "-c", script], env=env, cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "refused: offscreen rendering needs an OpenGL context" in run.stdout
    assert "set MUJOCO_GL=egl" in run.stdout and "MUJOCO_GL = egl" in run.stdout


def test_bad_render_mode_rejected():
    with pytest.raises(ValueError, match="render_mode"):
        humanoid_wbc_v0.parallel_env("h1", render_mode="ascii")


# ------------------------------------------------------------------------------ spaces, attributes
@pytest.mark.parametrize("robot", ["h1", "h1_2"])
def test_agents_and_spaces(make, robot):
    env = make(robot)
    assert env.possible_agents == ["upper", "lower"]
    assert env.agents == []
    obs, infos = env.reset(seed=0)
    assert env.agents == ["upper", "lower"] and set(obs) == set(infos) == {"upper", "lower"}
    d = OBS_DIM[robot]
    assert env.observation_space("lower").shape == (15 * d,)
    assert env.observation_space("upper").shape == (3 * d,)
    task = env.task
    for agent in env.possible_agents:
        space = env.action_space(agent)
        idx = env.groups[agent]
        assert isinstance(space, gymnasium.spaces.Box) and space.dtype == np.float32
        assert space.shape == (ACT_DIM[robot][agent],) == idx.shape
        assert space.low.shape == space.high.shape == space.shape
        np.testing.assert_array_equal(space.low, task.action_low[idx])
        np.testing.assert_array_equal(space.high, task.action_high[idx])
        assert (space.low >= -1).all() and (space.high <= 1).all() and (space.low < space.high).all()
        assert env.observation_space(agent).contains(obs[agent])
        assert env.action_space(agent) is space and env.observation_space(agent) is env.observation_space(agent)
    assert env.state_space.shape == (task.state_dim,)


@pytest.mark.parametrize("robot", ["h1", "h1_2"])
def test_exposed_robot_description(make, robot):
    env = make(robot)
    assert isinstance(env.model, mujoco.MjModel)
    assert env.model.nu == len(env.joint_names)
    names = list(env.joint_names)
    upper, lower = env.groups["upper"], env.groups["lower"]
    assert sorted(np.concatenate([upper, lower]).tolist()) == list(range(len(names)))
    assert all("hip" in names[i] or "knee" in names[i] or "ankle" in names[i] for i in lower)
    assert not any("knee" in names[i] or "ankle" in names[i] for i in upper)
    assert env.default_pose.shape == (len(names),)
    env.reset(seed=0)
    np.testing.assert_allclose(env.task.sim.joint_pos[0], env.default_pose)


def test_history_config_changes_spaces(make):
    env = make(lower_history=5, upper_history=2)
    assert env.observation_space("lower").shape == (5 * 87,)
    assert env.observation_space("upper").shape == (2 * 87,)
    obs, _ = env.reset(seed=0)
    assert obs["lower"].shape == (5 * 87,) and obs["upper"].shape == (2 * 87,)


def test_package_shortcut():
    env = jaeger_marl.parallel_env("h1_2", mode="pose", episode_length_s=1.0)
    try:
        assert isinstance(env, humanoid_wbc_v0.HumanoidWbcParallelEnv)
        assert env.task.config.mode == "pose" and env.task.robot.name == "h1_2"
        obs, _ = env.reset(seed=0)
        assert obs["lower"].shape == (15 * 95,)
    finally:
        env.close()


# ----------------------------------------------------------------------- stepping, shared end, infos
def test_observations_are_the_task_windows(make):
    env = make()
    obs, _ = env.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(5):
        obs, *_ = env.step(sample_actions(env, rng))
        np.testing.assert_array_equal(obs["lower"], env.task.lower_obs[0])
        np.testing.assert_array_equal(obs["upper"], env.task.upper_obs[0])
        np.testing.assert_array_equal(obs["lower"][-3 * 87:], obs["upper"])
        assert obs["lower"].dtype == np.float32
    obs["lower"][:] = 0.0  # a copy, not a view into the task's ring
    assert np.abs(env.task.lower_obs).max() > 0


def test_actions_reach_their_joints(make):
    env = make()
    env.reset(seed=0)
    r = env.task.robot
    upper = np.linspace(-0.5, 0.5, 9, dtype=np.float32)
    lower = np.linspace(0.3, -0.3, 10, dtype=np.float32)
    env.step({"upper": upper, "lower": lower})
    np.testing.assert_allclose(env.task.actions[0, env.groups["upper"]], upper, rtol=1e-6)
    np.testing.assert_allclose(env.task.actions[0, env.groups["lower"]], lower, rtol=1e-6)
    np.testing.assert_allclose(env.task.sim.targets[0], r.default_pose + r.action_scale * env.task.actions[0])


@pytest.mark.parametrize("how", ["fall", "time"])
def test_agents_end_together(make, how):
    env = make(episode_length_s=4.0 if how == "fall" else 0.3, randomization="off")
    env.reset(seed=0)
    for step in range(1, 400):
        obs, rewards, terms, truncs, infos = env.step(zero_actions(env))
        assert set(rewards) == set(terms) == set(truncs) == set(infos) == {"upper", "lower"}
        assert rewards["upper"] == rewards["lower"] == pytest.approx(float(env.task.reward[0]))
        assert terms["upper"] == terms["lower"] and truncs["upper"] == truncs["lower"]
        if terms["upper"] or truncs["upper"]:
            break
        assert env.agents == ["upper", "lower"]
    assert env.agents == []
    if how == "fall":
        assert terms["upper"] and not truncs["upper"]
    else:
        assert truncs["upper"] and not terms["upper"] and step == 15
    with pytest.raises(RuntimeError, match="reset"):
        env.step(zero_actions(env))
    env.reset()
    assert env.agents == ["upper", "lower"]


@pytest.mark.parametrize("kept", [["feet_height"], []])
def test_infos_with_one_or_no_reward_term(make, kept):
    """A weight of 0 removes a term, down to one term or none; the infos follow."""
    from jaeger_marl.task.rewards import REWARD_NAMES

    env = make(reward_weights={name: 0.0 for name in REWARD_NAMES if name not in kept})
    env.reset(seed=0)
    _, rewards, _, _, infos = env.step(zero_actions(env))
    assert set(infos["upper"]) == {*(f"reward/{name}" for name in kept), "diverged", "episode_step"}
    assert sum(infos["upper"][f"reward/{name}"] for name in kept) == pytest.approx(rewards["upper"])


def test_infos_numeric_and_stable(make):
    env = make(mode="pose")
    _, infos = env.reset(seed=0)
    keys = set(infos["upper"])
    assert keys == set(infos["lower"])
    assert {"diverged", "episode_step"} <= keys
    assert {f"reward/{name}" for name in env.task.reward_terms} <= keys
    assert all(v == 0.0 for k, v in infos["upper"].items() if k.startswith("reward/"))
    rng = np.random.default_rng(1)
    for step in range(1, 6):
        _, rewards, _, _, infos = env.step(sample_actions(env, rng))
        for agent in ("upper", "lower"):
            assert set(infos[agent]) == keys
            assert all(isinstance(v, float) and np.isfinite(v) for v in infos[agent].values())
        assert infos["upper"]["episode_step"] == step
        total = sum(v for k, v in infos["upper"].items() if k.startswith("reward/"))
        assert total == pytest.approx(rewards["upper"], rel=1e-9, abs=1e-12)
    infos["upper"]["episode_step"] = -1.0  # each agent gets its own dict
    assert infos["lower"]["episode_step"] == 5


@pytest.mark.parametrize("problem,agent,match", [
    ("missing", "lower", "'lower'"),
    ("shape", "upper", "'upper'.*shape"),
    ("ragged", "lower", "'lower'.*shape.*ragged"),
    ("text", "upper", "'upper'.*not an array of numbers"),
    ("numeric text", "lower", "'lower'.*not an array of numbers"),
    ("nan", "lower", "'lower'.*NaN"),
    ("inf", "upper", "'upper'.*inf"),
    ("not a dict", None, r"actions: expected a dict \{agent: action\} .*got list"),
])
def test_bad_actions_name_the_agent(make, problem, agent, match):
    env = make()
    env.reset(seed=0)
    actions = zero_actions(env)
    if problem == "missing":
        del actions[agent]
    elif problem == "shape":
        actions[agent] = np.zeros(actions[agent].size + 1)
    elif problem == "ragged":
        actions[agent] = [0.0, [1.0, 2.0]]
    elif problem == "text":
        actions[agent] = np.full(actions[agent].shape, "x")
    elif problem == "numeric text":  # numpy would read it as numbers
        actions[agent] = ["0.5"] * actions[agent].size
    elif problem == "not a dict":
        actions = list(actions.values())
    else:
        actions[agent][2] = np.nan if problem == "nan" else np.inf
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    assert env.task.steps[0] == 0


def test_aec_bad_action_is_rejected_on_its_own_turn_and_the_episode_goes_on():
    """The AEC env checks an agent's action on that agent's turn: the error names it, nothing is
    stored, and the same turn taken again with a valid action continues as an env that never saw
    the bad one."""
    def aec(seed):
        env = humanoid_wbc_v0.env(robot="h1", episode_length_s=1.0)
        env.reset(seed=seed)
        return env

    env, clean = aec(3), aec(3)
    bad = np.zeros(env.action_space("upper").shape, np.float32)
    bad[1] = np.nan
    assert env.agent_selection == "upper"
    with pytest.raises(ValueError, match="'upper'.*NaN"):
        env.step(bad)
    assert env.agent_selection == "upper"
    rng = np.random.default_rng(3)
    for _ in range(6):  # three full turns of both agents
        action = np.full(env.action_space(env.agent_selection).shape, rng.uniform(-1, 1), np.float32)
        env.step(action)
        clean.step(action)
    np.testing.assert_array_equal(env.observe("lower"), clean.observe("lower"))
    assert env.rewards == clean.rewards
    env.close()
    clean.close()


def test_step_after_close_is_a_clear_error():
    env = humanoid_wbc_v0.parallel_env("h1")
    env.reset(seed=0)
    env.close()
    env.close()  # closing twice is fine
    for _ in range(2):  # refused before anything changes
        with pytest.raises(RuntimeError, match="step\\(\\) on a closed simulator"):
            env.step(zero_actions(env))
        assert env.task.steps[0] == 0


def test_unknown_option_rejected():
    with pytest.raises(TypeError, match="episode_lenght"):
        humanoid_wbc_v0.parallel_env("h1", episode_lenght=3.0)
    with pytest.raises(ValueError, match="mode"):
        humanoid_wbc_v0.parallel_env("h1", mode="dance")
    with pytest.raises(ValueError, match="robot"):
        humanoid_wbc_v0.parallel_env("h3")


def test_pickled_copy_continues_identically(make):
    """Vector-env wrappers copy envs by pickling; the copy must be independent and exact."""
    env = make()
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    for _ in range(3):
        env.step(sample_actions(env, rng))
    copy = pickle.loads(pickle.dumps(env))  # the standard library's: no closures anywhere
    try:
        for _ in range(5):
            actions = sample_actions(env, rng)
            a, ra, *_ = env.step(actions)
            b, rb, *_ = copy.step(actions)
            np.testing.assert_array_equal(a["lower"], b["lower"])
            assert ra == rb
        # and so does a reset, the copy's from what it rebuilt on unpickling
        np.testing.assert_array_equal(env.reset()[0]["lower"], copy.reset()[0]["lower"])
        actions = sample_actions(env, rng)
        np.testing.assert_array_equal(env.step(actions)[0]["upper"], copy.step(actions)[0]["upper"])
        # The copy's state views still follow its own physics state.
        np.testing.assert_array_equal(copy.task.sim.base_pos, copy.task.sim.qpos[:, :3])
        assert np.shares_memory(copy.task.sim.qpos, copy.task.sim.physics_state)
        assert not np.shares_memory(copy.task.sim.qpos, env.task.sim.qpos)
    finally:
        copy.close()


ONE_WORLD_FRONT_ENDS = {"pettingzoo": humanoid_wbc_v0.parallel_env, "gymnasium": gym_single.HumanoidWbcGymEnv}


def _reset_state(env) -> tuple:
    t = env.task
    return (t.rng.bit_generator.state, t.clip.copy(), t.clip_time.copy(), t.steps.copy(),
            t.sim.qpos.copy(), env._has_reset)


@pytest.mark.parametrize("front_end", ONE_WORLD_FRONT_ENDS)
def test_reset_after_close_is_refused_with_nothing_changed(front_end):
    env = ONE_WORLD_FRONT_ENDS[front_end]("h1", mode="pose")
    env.reset(seed=0)
    env.close()
    before = _reset_state(env)
    for seed in (None, 1):  # neither the seed nor the clip draw runs
        with pytest.raises(RuntimeError, match="reset\\(\\) on a closed simulator"):
            env.reset(seed=seed)
        after = _reset_state(env)
        assert after[0] == before[0] and after[5] == before[5]
        for was, now in zip(before[1:5], after[1:5]):
            np.testing.assert_array_equal(now, was)


@pytest.mark.parametrize("front_end", ONE_WORLD_FRONT_ENDS)
@pytest.mark.parametrize("seed", [-1, 1.5, "7", True])
def test_a_seed_that_is_not_a_non_negative_integer_is_named(front_end, seed):
    env = ONE_WORLD_FRONT_ENDS[front_end]("h1")
    env.reset(seed=0)
    before = env.task.rng.bit_generator.state
    with pytest.raises(ValueError, match="seed must be a non-negative integer or None"):
        env.reset(seed=seed)
    assert env.task.rng.bit_generator.state == before  # refused before anything was reseeded
    env.close()


@pytest.mark.parametrize("front_end", ONE_WORLD_FRONT_ENDS)
def test_a_numpy_integer_seed_is_that_integer(front_end):
    envs = [ONE_WORLD_FRONT_ENDS[front_end]("h1", mode="pose") for _ in range(2)]
    try:
        for env, seed in zip(envs, (np.int64(3), 3)):
            env.reset(seed=seed)
        for a, b in zip(envs[0].task.rng.random(3), envs[1].task.rng.random(3)):
            assert a == b
        np.testing.assert_array_equal(envs[0].task.sim.qpos, envs[1].task.sim.qpos)
        if front_end == "gymnasium":  # Gymnasium's own generator is seeded the same way too
            assert envs[0].np_random.random() == envs[1].np_random.random()
    finally:
        for env in envs:
            env.close()


@pytest.mark.parametrize("front_end", ONE_WORLD_FRONT_ENDS)
def test_an_env_that_has_rendered_still_copies(front_end):
    """Vector envs copy by pickling or deepcopy; an OpenGL context cannot be copied, so a copy
    leaves the renderer behind and makes its own on its first render()."""
    env = ONE_WORLD_FRONT_ENDS[front_end]("h1", render_mode="rgb_array", episode_length_s=1.0)
    env.reset(seed=0)
    first, second = env.render(), env.render()  # a renderer's first frame differs a little
    copies = [pickle.loads(pickle.dumps(env)), copying.deepcopy(env)]
    try:
        for twin in copies:  # the same state, drawn by a new renderer
            np.testing.assert_array_equal(twin.render(), first)
            np.testing.assert_array_equal(twin.render(), second)
        np.testing.assert_array_equal(env.render(), second)  # the original keeps its own
    finally:
        for e in (env, *copies):
            e.close()


@pytest.mark.parametrize("front_end", ONE_WORLD_FRONT_ENDS)
def test_copies_made_before_the_first_reset_do_not_replay_each_other(front_end):
    """Gymnasium's seeding rule: the first reset without a seed draws fresh entropy, so copies
    of a never-reset env (how vector envs make their copies) draw their own commands; a seed
    still makes them equal. No stand-still commands: two copies could both draw one."""
    env = ONE_WORLD_FRONT_ENDS[front_end]("h1", episode_length_s=1.0, standing_probability=0.0)
    copies = [pickle.loads(pickle.dumps(env)) for _ in range(3)]
    try:
        for twin in copies:
            twin.reset()
        commands = [twin.task.command[0].copy() for twin in copies]
        assert not np.array_equal(commands[0], commands[1]) and not np.array_equal(commands[1], commands[2])
        for twin in copies:
            twin.reset(seed=3)
        np.testing.assert_array_equal(copies[0].task.command, copies[1].task.command)
    finally:
        for e in (env, *copies):
            e.close()


# ----------------------------------------------------------------------------------- interop
def test_torchrl_pettingzoo_wrapper():
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TorchRL's note on the tested PettingZoo version
        env = PettingZooWrapper(humanoid_wbc_v0.parallel_env("h1", episode_length_s=1.0), return_state=True)
    check_env_specs(env)
    td = env.rollout(8)
    assert td.batch_size == (8,)
    assert td["upper", "observation"].shape == (8, 1, 3 * 87)
    assert td["lower", "observation"].shape == (8, 1, 15 * 87)
    assert td["upper", "action"].shape == (8, 1, 9)
    assert td["lower", "action"].shape == (8, 1, 10)
    assert td["state"].shape == td["next", "state"].shape == (8, 159)
    assert td["next", "upper", "reward"].shape == (8, 1, 1)
    np.testing.assert_array_equal(td["next", "upper", "reward"].numpy(), td["next", "lower", "reward"].numpy())
    assert td["next", "done"].shape == (8, 1)
    env.close()


def test_supersuit_vector_env():
    import supersuit as ss

    env = humanoid_wbc_v0.parallel_env("h1", episode_length_s=0.2)
    env = ss.pad_action_space_v0(ss.pad_observations_v0(env))
    # Padded to the larger agent: lower's observation window and action vector.
    assert env.observation_space("upper").shape == env.observation_space("lower").shape == (15 * 87,)
    assert env.action_space("upper").shape == env.action_space("lower").shape == (10,)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    vec = ss.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="gymnasium")
    try:
        assert vec.num_envs == 4  # 2 copies x 2 agents
        obs, infos = vec.reset(seed=0)
        assert obs.shape == (4, 15 * 87) and len(infos) == 4
        # The upper agent's padded observation: its 3-step window, then zeros.
        np.testing.assert_array_equal(obs[0, 3 * 87:], 0.0)
        np.testing.assert_array_equal(obs[0, :3 * 87], obs[1, -3 * 87:])
        rng = np.random.default_rng(0)
        ended = np.zeros(4, dtype=bool)
        for _ in range(12):  # past the 10-step episode: the vector env resets by itself
            obs, rewards, terms, truncs, infos = vec.step(rng.uniform(-1, 1, (4, 10)).astype(np.float32))
            assert obs.shape == (4, 15 * 87) and obs.dtype == np.float32
            assert rewards.shape == terms.shape == truncs.shape == (4,) and len(infos) == 4
            np.testing.assert_array_equal(rewards[0::2], rewards[1::2])  # shared reward
            ended |= truncs.astype(bool)
        assert ended.all()
    finally:
        vec.close()


def test_unknown_agent_in_actions_is_rejected():
    env = humanoid_wbc_v0.parallel_env("h1")
    env.reset(seed=0)
    actions = {a: env.action_space(a).sample() for a in env.agents}
    actions["arms"] = actions["upper"]
    with pytest.raises(ValueError, match="unknown agent.*arms"):
        env.step(actions)
