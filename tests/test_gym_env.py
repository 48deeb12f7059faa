"""The Gymnasium single-agent view: Gymnasium's env checker, the whole-body action, the critic state
in the info, rendering and input checking."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from jaeger_marl.envs.gym_single import HumanoidWbcGymEnv


@pytest.fixture
def make():
    made = []

    def factory(robot="h1", mode="root", **config):
        config.setdefault("episode_length_s", 1.0)
        made.append(HumanoidWbcGymEnv(robot, mode, **config))
        return made[-1]

    yield factory
    for env in made:
        env.close()


@pytest.mark.parametrize("robot,mode", [("h1", "root"), ("h1_2", "pose")])
def test_gymnasium_env_checker(make, robot, mode):
    env = make(robot, mode)
    with warnings.catch_warnings():
        warnings.simplefilter("error", category=UserWarning)  # the checker warns on anything odd
        warnings.filterwarnings("ignore", message=".*Box observation space m(in|ax)imum value is -?infinity")
        check_env(env, skip_render_check=True)


@pytest.mark.parametrize("robot,ndof,obs_dim", [("h1", 19, 87), ("h1_2", 21, 95)])
def test_spaces_are_the_whole_body(make, robot, ndof, obs_dim):
    env = make(robot)
    t = env.task
    assert isinstance(env.action_space, gymnasium.spaces.Box)
    assert env.action_space.shape == (ndof,) == (len(env.joint_names),)
    np.testing.assert_array_equal(env.action_space.low, t.action_low)
    np.testing.assert_array_equal(env.action_space.high, t.action_high)
    assert env.observation_space.shape == (15 * obs_dim,) and env.observation_space.dtype == np.float32
    assert env.joint_names == t.robot.joint_names


def test_action_drives_every_joint_in_robot_order(make):
    env = make()
    env.reset(seed=0)
    r = env.task.robot
    action = np.linspace(-0.6, 0.6, r.num_dof)
    env.step(action)
    np.testing.assert_allclose(env.task.actions[0], action)
    np.testing.assert_allclose(env.task.sim.targets[0], r.default_pose + r.action_scale * action)


def test_observation_reward_info(make):
    env = make(mode="pose")
    obs, info = env.reset(seed=1)
    t = env.task
    assert obs.shape == (15 * t.obs_dim,) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs, t.lower_obs[0])
    assert info["state"].shape == (t.state_dim,) and info["state"].dtype == np.float32
    assert (info["episode_step"], info["diverged"]) == (0.0, 0.0)
    keys = set(info)
    rng = np.random.default_rng(1)
    for step in range(1, 6):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        assert set(info) == keys and (info["episode_step"], info["diverged"]) == (float(step), 0.0)
        assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
        assert reward == pytest.approx(float(t.reward[0]))
        assert info["state"].shape == (t.state_dim,)
        np.testing.assert_array_equal(info["state"], t.state[0])
        np.testing.assert_array_equal(info["state"][:t.obs_dim], obs[-t.obs_dim:])
        terms = sum(v for k, v in info.items() if k.startswith("reward/"))
        assert terms == pytest.approx(reward, rel=1e-9, abs=1e-12)
    info["state"][:] = 0.0  # a copy, not the task's buffer
    assert np.abs(t.state).max() > 0


def test_episode_ends(make):
    env = make(episode_length_s=0.2, randomization="off")
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, np.float32)
    for step in range(1, 11):
        _, _, terminated, truncated, _ = env.step(zero)
        assert not terminated and truncated == (step == 10)


@pytest.mark.parametrize("bad,match", [(np.zeros(18), r"^action: expected shape \(19,\)"),
                                       (np.full(19, np.nan), r"^action: contains NaN or inf$"),
                                       (np.full(19, "x"), r"^action: not an array of numbers"),
                                       (["0.5"] * 19, r"^action: not an array of numbers"),
                                       ([0.0, [1.0, 2.0]], r"^action: not an array of numbers")])
def test_bad_action_rejected_and_changes_nothing(make, bad, match):
    env = make()
    env.reset(seed=0)
    before = env.task.sim.physics_state.copy(), env.task.steps.copy()
    with pytest.raises(ValueError, match=match):
        env.step(bad)
    np.testing.assert_array_equal(env.task.sim.physics_state, before[0])
    np.testing.assert_array_equal(env.task.steps, before[1])


def test_render_rgb_array(make):
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 5.0
    assert make().render() is None  # no render mode, no frame


def test_bad_render_mode_rejected():
    with pytest.raises(ValueError, match="render_mode"):
        HumanoidWbcGymEnv("h1", render_mode="human")


def test_gymnasium_make_finds_the_registered_view():
    """``gymnasium.make`` with the module prefix imports ``jaeger_marl.envs.gym_single``, which registers the view;
    keyword arguments reach it, and no TimeLimit is added (the task truncates its episodes)."""
    env = gymnasium.make("jaeger_marl.envs.gym_single:jaeger_marl/HumanoidWbc-v0", robot="h1_2", mode="pose",
                         episode_length_s=0.1)
    try:
        assert isinstance(env.unwrapped, HumanoidWbcGymEnv) and env.spec.max_episode_steps is None
        obs, _ = env.reset(seed=0)
        assert obs.shape == (15 * 95,)
        zero = np.zeros(env.action_space.shape, np.float32)
        truncated = [env.step(zero)[3] for _ in range(5)]
        assert truncated == [False] * 4 + [True]
    finally:
        env.close()
