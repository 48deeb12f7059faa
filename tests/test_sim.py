"""BatchSim: array layout, physics sanity, randomisation, control delay, pushes, resets, faults."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from jaeger_marl.robots import get_robot
from jaeger_marl.sim import BatchSim, Randomization
from terrain_rays import ground_below

OFF = Randomization.off()
DEFAULT = Randomization()
MODEL_TERMS = ("friction", "base_com_offset", "link_mass_scale", "kp_scale", "kd_scale")

# Everything a caller can read after a step; resets and faults must leave the others alone.
WORLD_ARRAYS = ("time", "qpos", "qvel", "base_pos", "base_quat", "base_lin_vel", "base_ang_vel",
                "base_lin_vel_world", "joint_pos", "joint_vel", "joint_acc", "torque", "foot_pos",
                "foot_vel", "foot_force", "foot_contact", "targets", "episode_steps")


def only(**terms) -> Randomization:
    """Randomisation with every term off except the given ones."""
    return dataclasses.replace(OFF, **terms)


def make(name="h1", n=4, randomization=OFF, seed=0, **kw) -> BatchSim:
    return BatchSim(get_robot(name), n, randomization=randomization, seed=seed, **kw)


@pytest.fixture
def sims():
    """Collects the sims a test builds and closes their thread pools."""
    made = []

    def factory(*args, **kw):
        made.append(make(*args, **kw))
        return made[-1]

    yield factory
    for sim in made:
        sim.close()


def default_targets(sim: BatchSim) -> np.ndarray:
    return np.tile(sim.robot.default_pose, (sim.num_worlds, 1))


def random_targets(sim: BatchSim, rng: np.random.Generator, scale: float | None = None) -> np.ndarray:
    scale = sim.robot.action_scale if scale is None else scale
    return sim.robot.default_pose + scale * rng.uniform(-1.0, 1.0, (sim.num_worlds, sim.robot.num_dof))


def snapshot(sim: BatchSim) -> dict[str, np.ndarray]:
    return {k: np.array(getattr(sim, k), copy=True) for k in WORLD_ARRAYS}


def rollout(sim: BatchSim, steps: int, seed: int = 1, scale: float | None = None) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        sim.step(random_targets(sim, rng, scale))
        out.append(snapshot(sim))
    return out


# -------------------------------------------------------------------------------- layout


@pytest.mark.parametrize("name", ["h1", "h1_2"])
def test_array_shapes(sims, name):
    sim = sims(name, n=4)
    n, dof = 4, sim.robot.num_dof
    expected = {"base_pos": (n, 3), "base_quat": (n, 4), "base_lin_vel": (n, 3), "base_ang_vel": (n, 3),
                "joint_pos": (n, dof), "joint_vel": (n, dof), "joint_acc": (n, dof), "torque": (n, dof),
                "foot_pos": (n, 2, 3), "foot_vel": (n, 2, 3), "foot_force": (n, 2, 3),
                "foot_contact": (n, 2), "diverged": (n,), "targets": (n, dof)}
    for _ in range(2):  # before and after a step
        for attr, shape in expected.items():
            assert getattr(sim, attr).shape == shape, attr
        assert sim.foot_contact.dtype == bool and sim.diverged.dtype == bool
        sim.step(default_targets(sim))
    np.testing.assert_allclose(np.linalg.norm(sim.base_quat, axis=1), 1.0)
    assert sim.policy_dt == pytest.approx(sim.robot.policy_dt)


# ------------------------------------------------------------------------------- physics


@pytest.mark.parametrize("name", ["h1", "h1_2"])
def test_standing_feet_carry_the_weight(sims, name):
    sim = sims(name, n=2)
    weight = 9.81 * mujoco.mj_getTotalmass(sim.model)
    assert sim.foot_contact.all()  # standing from the start
    load = []
    for _ in range(25):  # 0.5 s: the zero-action robot only tips over after ~1 s
        sim.step(default_targets(sim))
        load.append(sim.foot_force[:, :, 2].sum(axis=1))
    load = np.array(load[10:])  # after the initial settling of the servos
    assert sim.foot_contact.all()
    assert (load > 0).all()
    np.testing.assert_allclose(load.mean(axis=0), weight, rtol=0.10)
    # both feet share the load (symmetric pose): neither carries less than a quarter
    assert (sim.foot_force[:, :, 2] > 0.25 * weight).all()
    assert (np.abs(sim.base_pos[:, 2] - sim.robot.base_height) < 0.1).all()


@pytest.mark.parametrize("name", ["h1", "h1_2"])
def test_torque_within_limits_under_random_targets(sims, name):
    sim = sims(name, n=4)
    limit = sim.robot.torque_limit
    saturated = np.zeros(sim.robot.num_dof, dtype=bool)
    for state in rollout(sim, 10, scale=2.0):  # far targets: the servos saturate
        assert (np.abs(state["torque"]) <= limit + 1e-6).all()
        saturated |= np.isclose(np.abs(state["torque"]), limit).any(axis=0)
    assert saturated.any()  # the clamp was exercised, not just never reached


# ------------------------------------------------------------------------- randomisation


def test_same_seed_same_trajectory_different_seed_different_draws(sims):
    rnd = dataclasses.replace(DEFAULT, push_interval=0.1)
    a, b = sims(n=3, randomization=rnd, seed=7), sims(n=3, randomization=rnd, seed=7)
    for sa, sb in zip(rollout(a, 12), rollout(b, 12)):
        for key in sa:
            np.testing.assert_array_equal(sa[key], sb[key], err_msg=key)
    c = sims(n=3, randomization=rnd, seed=8)
    assert not np.array_equal(a.friction, c.friction)
    assert not np.array_equal(a.mass_scale, c.mass_scale)
    assert not np.array_equal(a.kp_scale, c.kp_scale)
    assert not np.array_equal(a.base_com_offset, c.base_com_offset)


def test_default_randomization_draws_in_range(sims):
    sim = sims(n=8, randomization=DEFAULT)
    nominal = sim.model
    base = nominal.body(sim.robot.base_name).id
    assert len({id(m) for m in sim.models}) == 8  # one model per world
    assert len(np.unique(sim.friction)) == 8
    for w, model in enumerate(sim.models):
        assert 0.2 <= sim.friction[w] <= 1.1
        np.testing.assert_array_equal(model.geom_friction[:, 0], sim.friction[w])
        scale = sim.mass_scale[w]
        assert ((0.7 <= scale) & (scale <= 1.3)).all()
        np.testing.assert_allclose(model.body_mass[1:], nominal.body_mass[1:] * scale)
        np.testing.assert_allclose(model.body_inertia[1:], nominal.body_inertia[1:] * scale[:, None])
        np.testing.assert_allclose(sim.weight[w], 9.81 * mujoco.mj_getTotalmass(model))
        kp, kd = sim.kp_scale[w], sim.kd_scale[w]
        assert ((0.75 <= kp) & (kp <= 1.25)).all() and ((0.75 <= kd) & (kd <= 1.25)).all()
        np.testing.assert_allclose(model.actuator_gainprm[:, 0], sim.robot.kp * kp)
        np.testing.assert_allclose(model.actuator_biasprm[:, 1], -sim.robot.kp * kp)
        np.testing.assert_allclose(model.actuator_biasprm[:, 2], -sim.robot.kd * kd)
        offset = sim.base_com_offset[w]
        assert ((-0.1 <= offset) & (offset <= 0.0)).all()
        np.testing.assert_allclose(model.body_ipos[base], nominal.body_ipos[base] + offset)
        others = np.arange(nominal.nbody) != base
        np.testing.assert_array_equal(model.body_ipos[others], nominal.body_ipos[others])
    lo, hi = (int(round(t / sim.dt)) for t in DEFAULT.control_delay)
    assert ((lo <= sim.delay_substeps) & (sim.delay_substeps <= hi)).all()
    assert len(np.unique(sim.delay_substeps)) > 1
    # the nominal model is never written
    robot = sim.robot.spec().compile()
    np.testing.assert_array_equal(nominal.actuator_gainprm[:, 0], sim.robot.kp)
    np.testing.assert_array_equal(nominal.body_mass[1:], robot.body_mass[1:])


@pytest.mark.parametrize("rnd", [DEFAULT, only(kp_scale=(0.5, 1.5), control_delay=(0.0, 0.04))],
                         ids=["paper", "two terms"])
def test_reset_draws_are_one_uniform_call_per_world_and_term(sims, rnd):
    """The batched draw gives the numbers of per-world, per-term ``uniform`` calls in the
    documented order, so a seed's worlds do not depend on how many are reset at once."""
    sim = sims(n=5, randomization=rnd, seed=3)
    rng = np.random.default_rng(42)
    sim.rng = np.random.default_rng(42)
    sim.reset([4, 1, 3])
    m = sim.model
    order = (("mass_scale", rnd.link_mass_scale, m.nbody - 1), ("friction", rnd.friction, None),
             ("base_com_offset", rnd.base_com_offset, 3), ("kp_scale", rnd.kp_scale, m.nu),
             ("kd_scale", rnd.kd_scale, m.nu), ("control_delay", rnd.control_delay, None))
    for w in (4, 1, 3):
        for name, bounds, size in order:
            if bounds is None:
                continue
            value = rng.uniform(*bounds, size=size)
            if name == "control_delay":
                assert sim.delay_substeps[w] == int(round(value / sim.dt))
            else:
                # equal on x86-64; a build that fuses numpy's low + range * u may differ by an ulp
                np.testing.assert_allclose(getattr(sim, name)[w], value, rtol=1e-15, atol=0, err_msg=name)
    assert sim.rng.random() == rng.random()  # and nothing more was drawn


def _deviations(sim: BatchSim) -> set[str]:
    """Which randomised quantities differ from nominal in any world."""
    m = sim.model
    out = set()
    if any(not np.array_equal(w.geom_friction, m.geom_friction) for w in sim.models) \
            or (sim.friction != m.geom_friction[:, 0].max()).any():
        out.add("friction")
    if sim.base_com_offset.any() or any(not np.array_equal(w.body_ipos, m.body_ipos) for w in sim.models):
        out.add("base_com_offset")
    if (sim.mass_scale != 1).any() or any(not np.array_equal(w.body_mass, m.body_mass) for w in sim.models):
        out.add("link_mass_scale")
    if (sim.kp_scale != 1).any() or any(
            not np.array_equal(w.actuator_gainprm, m.actuator_gainprm)
            or not np.array_equal(w.actuator_biasprm[:, 1], m.actuator_biasprm[:, 1]) for w in sim.models):
        out.add("kp_scale")
    if (sim.kd_scale != 1).any() or any(
            not np.array_equal(w.actuator_biasprm[:, 2], m.actuator_biasprm[:, 2]) for w in sim.models):
        out.add("kd_scale")
    if sim.delay_substeps.any():
        out.add("control_delay")
    return out


@pytest.mark.parametrize("term", MODEL_TERMS + ("control_delay",))
def test_each_term_switches_alone(sims, term):
    sim = sims(n=4, randomization=only(**{term: getattr(DEFAULT, term)}))
    assert _deviations(sim) == {term}
    sim.reset([2])  # a reset resamples the term, still alone
    assert _deviations(sim) == {term}


def test_off_leaves_everything_nominal(sims):
    sim = sims(n=3, randomization=OFF)
    assert _deviations(sim) == set()
    assert all(m is sim.model for m in sim.models)  # nothing to write: the worlds share it
    np.testing.assert_array_equal(sim.friction, sim.model.geom_friction[:, 0].max())
    # nothing moves the base horizontally: no pushes
    q = np.tile(sim.default_qpos(), (3, 1))
    q[:, 2] = 5.0  # in free fall only a push could change horizontal velocity
    sim.reset(qpos=q)
    for _ in range(10):
        sim.step(default_targets(sim))
    assert np.abs(sim.base_lin_vel_world[:, :2]).max() < 1e-9


@pytest.mark.parametrize("bad", [
    dict(friction=(1.1, 0.2)), dict(link_mass_scale=(float("nan"), 1.3)), dict(kp_scale=(0.75, float("inf"))),
    dict(kd_scale=(1.25, 0.75)), dict(base_com_offset=(0.0, float("nan"))), dict(control_delay=(0.06, 0.02)),
    dict(control_delay=(-0.01, 0.02)), dict(push_interval=0.0), dict(push_interval=-1.0),
    # ranges that make every world diverge, or its servos push the wrong way
    dict(friction=(-1.0, -0.5)), dict(link_mass_scale=(-1.0, -0.5)), dict(link_mass_scale=(0.0, 1.0)),
    dict(kp_scale=(-2.0, -1.0)), dict(kd_scale=(-0.5, 1.0)), dict(push_velocity=float("nan")),
    dict(push_velocity=-1.0),
    # the same checks for ranges given as lists or arrays, and for ranges that are not pairs
    dict(friction=[float("nan"), 1.0]), dict(kd_scale=np.array([1.25, -0.5])), dict(friction=(0.2, 0.5, 1.1)),
    dict(kp_scale="wide"), dict(push_interval=float("inf")),
])
def test_invalid_randomization_rejected(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        Randomization(**bad)


def test_randomization_ranges_given_as_lists_are_stored_as_float_pairs():
    config = Randomization(friction=[0.3, 0.9], kp_scale=np.array([0.8, 1.2]))
    assert config.friction == (0.3, 0.9) and config.kp_scale == (0.8, 1.2)
    assert all(type(v) is float for v in config.kp_scale)


def test_a_push_interval_shorter_than_a_policy_step_is_refused():
    with pytest.raises(ValueError, match="push_interval 0.009 s is shorter than half a policy step"):
        make(randomization=only(push_interval=0.009))


# ------------------------------------------------------------------------- control delay


@pytest.mark.parametrize("name", ["h1", "h1_2"])
def test_control_delay_lags_the_response(sims, name):
    """A 40 ms delay: a step of targets has no effect for two 20 ms policy steps, then the joints
    respond as an undelayed robot did right after the step."""
    delayed = sims(name, n=1, randomization=only(control_delay=(0.04, 0.04)))
    immediate = sims(name, n=1, randomization=OFF)
    held = sims(name, n=1, randomization=OFF)  # never sees the new targets
    assert delayed.policy_dt == pytest.approx(0.02)
    np.testing.assert_array_equal(delayed.delay_substeps, round(0.04 / delayed.dt))
    new = default_targets(delayed) + 0.3
    for k in range(2):
        delayed.step(new)
        immediate.step(new)
        held.step(default_targets(held))
        if k == 0:
            first_response = immediate.joint_pos - held.joint_pos
        # with the delay, the servos still track the old target: bitwise the held trajectory
        np.testing.assert_array_equal(delayed.torque, held.torque)
        np.testing.assert_array_equal(delayed.joint_pos, held.joint_pos)
        # without it, the joints have started towards the new target
        assert np.abs(immediate.joint_pos - held.joint_pos).max() > 0.03
        np.testing.assert_array_equal(delayed.targets, new)  # what was issued, not what is applied
    delayed.step(new)
    held.step(default_targets(held))
    assert not np.array_equal(delayed.torque, held.torque)  # 40 ms later the step arrives
    lagged_response = delayed.joint_pos - held.joint_pos
    size = np.abs(first_response).max()
    assert np.abs(lagged_response - first_response).max() < 0.25 * size


def test_partial_control_delay_applies_within_a_policy_step(sims):
    """30 ms = 1.5 policy steps: the new target starts mid-way through the second step, so after
    it the joints have moved less than with a 20 ms delay (the whole second step)."""
    moved = {}
    for delay in (0.02, 0.03):
        delayed = sims(n=1, randomization=only(control_delay=(delay, delay)))
        held = sims(n=1, randomization=OFF)
        new = default_targets(delayed) + 0.2
        delayed.step(new)
        held.step(default_targets(held))
        np.testing.assert_array_equal(delayed.joint_pos, held.joint_pos)  # not yet applied
        delayed.step(new)
        held.step(default_targets(held))
        moved[delay] = np.abs(delayed.joint_pos - held.joint_pos).max()
    assert 0.0 < moved[0.03] < 0.6 * moved[0.02]


def test_reset_clears_the_targets_still_in_the_delay(sims):
    """Targets issued before a reset never act after it: through the delay a reset world holds
    its start pose, bitwise as a world fresh from construction does, while a world that was not
    reset still applies what it was sent before."""
    rnd = only(control_delay=(0.04, 0.04))
    sim, fresh = sims(n=2, randomization=rnd), sims(n=2, randomization=rnd)
    sim.step(default_targets(sim) + 0.3)  # both worlds: 0.3 rad pending in the delay
    sim.reset([1])
    for _ in range(2):
        sim.step(default_targets(sim))
        fresh.step(default_targets(fresh))
        np.testing.assert_array_equal(sim.joint_pos[1], fresh.joint_pos[1])
        np.testing.assert_array_equal(sim.torque[1], fresh.torque[1])
    assert not np.array_equal(sim.torque[0], fresh.torque[0])  # world 0's pending target arrived
    np.testing.assert_array_equal(sim.delay_substeps, round(0.04 / sim.dt))


# --------------------------------------------------------------------------------- pushes


def test_pushes_kick_the_base_at_the_interval(sims):
    rnd = only(push_interval=0.1, push_velocity=1.0)
    sim = sims(n=3, randomization=rnd, seed=4)
    every = int(round(0.1 / sim.policy_dt))
    assert every == 5
    q = np.tile(sim.default_qpos(), (3, 1))
    q[:, 2] = 5.0  # airborne: no ground contact to absorb the kick within the step
    sim.reset(qpos=q)
    prev = sim.base_lin_vel_world[:, :2].copy()
    for k in range(1, 2 * every + 2):
        sim.step(default_targets(sim))
        v = sim.base_lin_vel_world[:, :2].copy()
        jump = np.linalg.norm(v - prev, axis=1)
        if (k - 1) % every == 0 and k > 1:  # the step that starts at t = push_interval, 2 x ...
            np.testing.assert_allclose(jump, rnd.push_velocity, rtol=0.02)
        else:
            assert (jump < 1e-6).all(), (k, jump)
        prev = v
    assert not sim.diverged.any()


def test_push_on_the_ground(sims):
    sim = sims(n=2, randomization=only(push_interval=0.1, push_velocity=1.0), seed=0)
    speeds = []
    for _ in range(6):
        sim.step(default_targets(sim))
        speeds.append(np.linalg.norm(sim.base_lin_vel_world[:, :2], axis=1))
    assert (speeds[4] < 0.2).all()
    np.testing.assert_allclose(speeds[5] - speeds[4], 1.0, atol=0.1)


# --------------------------------------------------------------------------------- resets


def test_partial_reset_touches_only_that_world(sims):
    rnd = dataclasses.replace(DEFAULT, push_interval=None)
    sim, twin = sims(n=3, randomization=rnd, seed=2), sims(n=3, randomization=rnd, seed=2)
    rollout(sim, 5)
    rollout(twin, 5)
    before = snapshot(sim)
    params = {k: getattr(sim, k).copy() for k in ("friction", "mass_scale", "kp_scale", "kd_scale",
                                                   "base_com_offset", "delay_substeps")}
    gains = [m.actuator_gainprm.copy() for m in sim.models]
    assert not np.array_equal(before["qpos"][1], sim.default_qpos())

    assert sim.reset([1]).tolist() == [1]
    after = snapshot(sim)
    np.testing.assert_array_equal(sim.qpos[1], sim.default_qpos())
    np.testing.assert_array_equal(sim.qvel[1], 0.0)
    assert sim.time[1] == 0.0
    np.testing.assert_array_equal(sim.targets[1], sim.robot.default_pose)
    np.testing.assert_array_equal(sim.joint_acc[1], 0.0)
    assert sim.foot_contact[1].all()
    for key in WORLD_ARRAYS:
        np.testing.assert_array_equal(after[key][[0, 2]], before[key][[0, 2]], err_msg=key)
    for key, value in params.items():
        np.testing.assert_array_equal(getattr(sim, key)[[0, 2]], value[[0, 2]], err_msg=key)
    np.testing.assert_array_equal(sim.models[0].actuator_gainprm, gains[0])
    np.testing.assert_array_equal(sim.models[2].actuator_gainprm, gains[2])
    assert not np.array_equal(sim.kp_scale[1], params["kp_scale"][1])  # world 1 was resampled
    assert sim.episode_steps[1] == 0
    # and worlds 0 and 2 carry on exactly as if nothing had happened
    targets = random_targets(sim, np.random.default_rng(9))
    sim.step(targets)
    twin.step(targets)
    for key in WORLD_ARRAYS:
        np.testing.assert_array_equal(getattr(sim, key)[[0, 2]], getattr(twin, key)[[0, 2]], err_msg=key)


def test_reset_with_explicit_state(sims):
    from jaeger_marl.sim import kernels

    sim = sims(n=2)
    q = np.tile(sim.default_qpos(), (1, 1))
    q[0, 0] = 0.5
    v = np.zeros((1, sim.model.nv))
    v[0, 0] = 0.3
    sim.reset([0], qpos=q, qvel=v)
    assert sim.base_pos[0, 0] == 0.5 and sim.base_lin_vel_world[0, 0] == 0.3
    # any layout of the start pose resets alike, through the one compiled reset kernel
    compiled = len(kernels.after_reset.signatures)
    read_only = q.copy()
    read_only.setflags(write=False)
    for given in (read_only, np.asfortranarray(np.tile(q, (1, 1))), q.astype(np.float32), q.tolist()):
        sim.reset([1], qpos=given)
        np.testing.assert_array_equal(sim.qpos[1], q[0].astype(np.asarray(given).dtype))
    assert len(kernels.after_reset.signatures) == compiled
    with pytest.raises(ValueError, match="qpos"):
        sim.reset([0], qpos=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="qvel"):
        sim.reset([0], qvel=np.full((1, sim.model.nv), np.nan))


# --------------------------------------------------------------------------------- faults


@pytest.mark.parametrize("kind", ["nan", "inf", "shape"])
def test_bad_targets_rejected(sims, kind):
    sim = sims(n=2)
    before = snapshot(sim)
    targets = default_targets(sim)
    if kind == "nan":
        targets[1, 3] = np.nan
    elif kind == "inf":
        targets[0, 0] = np.inf
    else:
        targets = targets[:, :-1]
    with pytest.raises(ValueError, match="targets"):
        sim.step(targets)
    for key, value in snapshot(sim).items():  # a rejected step changes nothing
        np.testing.assert_array_equal(value, before[key], err_msg=key)


@pytest.mark.parametrize("layout", ["strided", "read-only", "float32", "list"])
def test_targets_in_any_layout_reach_the_kernel_as_compiled_and_step_alike(sims, layout):
    """A target array the kernels are not compiled for (a strided view, such as a column slice of
    a larger array, or a read-only one) is converted first, to exactly the type the simulator's
    bound kernel was compiled for (its entry point does not check, and a dispatcher would compile
    a new specialisation, a stall of seconds): the same step."""
    from numba import typeof

    from jaeger_marl.held import kernel_input

    reference, other = sims(n=2, seed=3), sims(n=2, seed=3)
    rng = np.random.default_rng(0)
    targets = default_targets(reference) + rng.uniform(-0.2, 0.2, (2, reference.model.nu))
    given = {"strided": np.repeat(targets, 2, axis=1)[:, ::2], "float32": targets.astype(np.float32),
             "read-only": targets.copy(), "list": targets.tolist()}[layout]
    if layout == "read-only":
        given.setflags(write=False)
    reference.step(targets if layout != "float32" else targets.astype(np.float32).astype(np.float64))
    assert typeof(kernel_input(given, targets.shape, "targets")) == typeof(other.targets)
    other.step(given)
    for key, value in snapshot(reference).items():
        np.testing.assert_array_equal(snapshot(other)[key], value, err_msg=key)


@pytest.mark.parametrize("worlds", [[3], [-1], [0, 5]])
def test_reset_out_of_range_rejected(sims, worlds):
    sim = sims(n=3)
    with pytest.raises(ValueError, match="worlds"):
        sim.reset(worlds)


def test_reset_rejects_boolean_mask(sims):
    sim = sims(n=3)
    sim.step(default_targets(sim))
    before = snapshot(sim)
    with pytest.raises(ValueError, match="worlds"):
        sim.reset(np.array([False, False, True]))
    for key, value in snapshot(sim).items():
        np.testing.assert_array_equal(value, before[key], err_msg=key)
    assert sim.reset(np.flatnonzero([False, False, True])).tolist() == [2]
    assert sim.time.tolist() == [sim.policy_dt, sim.policy_dt, 0.0]


@pytest.mark.parametrize("n", [0, -1, 1.5])
def test_bad_world_count_rejected(n):
    with pytest.raises(ValueError, match="num_worlds"):
        BatchSim(get_robot("h1"), n)


def _provoke(sim: BatchSim, how: str) -> None:
    if how == "velocity":
        sim.qvel[1] = 1e4
    else:  # an unstable model: near-massless links (restored by the next mass draw)
        sim.models[1].body_mass[1:] *= 1e-12
        sim.models[1].body_inertia[1:] *= 1e-12


@pytest.mark.parametrize("how", ["velocity", "model"])
def test_diverging_world_is_reset_others_continue(sims, how, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working directory
    rnd = only(link_mass_scale=DEFAULT.link_mass_scale, kp_scale=DEFAULT.kp_scale)
    sim, twin = sims(n=3, randomization=rnd, seed=5), sims(n=3, randomization=rnd, seed=5)
    assert sim.models[1] is not sim.models[0]  # per-world models: the fault stays in world 1
    rng = np.random.default_rng(3)
    for _ in range(3):
        targets = random_targets(sim, rng)
        sim.step(targets)
        twin.step(targets)
    _provoke(sim, how)
    for _ in range(10):  # an unstable model blows up within a few steps, how soon depends on the draw
        targets = random_targets(sim, rng)
        sim.step(targets)
        twin.step(targets)
        if sim.diverged.any():
            break

    assert sim.diverged.tolist() == [False, True, False]
    assert not twin.diverged.any()
    for key in WORLD_ARRAYS:
        value = getattr(sim, key)
        assert np.isfinite(value).all(), key
        np.testing.assert_array_equal(value[[0, 2]], getattr(twin, key)[[0, 2]], err_msg=key)
    np.testing.assert_array_equal(sim.qpos[1], sim.default_qpos())
    np.testing.assert_array_equal(sim.qvel[1], 0.0)
    assert sim.time[1] == 0.0
    # world 1 runs on afterwards, nominal again, and the flags clear
    for _ in range(3):
        sim.step(default_targets(sim))
        assert not sim.diverged.any()
    assert np.isfinite(sim.qpos).all() and np.isfinite(sim.torque).all()
    assert sim.models[1].body_mass[1:].min() > 0.5 * sim.model.body_mass[1:].min()


# -------------------------------------------------------------------------------- terrain


def test_rough_terrain(sims):
    sim = sims(n=2, terrain="rough")
    assert sim.model.nhfield == 1
    ground = sim.model.geom("ground")
    assert ground.type[0] == mujoco.mjtGeom.mjGEOM_HFIELD
    assert np.ptp(sim.model.hfield_data) > 0  # actually rough away from the spawn
    for _ in range(5):
        sim.step(default_targets(sim))
    assert sim.foot_contact.all()
    assert (sim.foot_force[:, :, 2] > 0).all()
    assert np.isfinite(sim.qpos).all()


def test_rough_terrain_is_flat_within_a_metre_of_the_spawn_and_rough_beyond(sims):
    """Ground heights read by rays: 0 everywhere within 1 m (as documented), bumps beyond. The
    vertices MuJoCo spreads edge to edge and interpolates between are placed where it puts them."""
    sim = sims(n=1, terrain="rough")
    model, data = sim.model, mujoco.MjData(sim.model)
    data.qpos[2] = -10.0  # the robot out of the rays' way, below the ground
    mujoco.mj_forward(model, data)
    ground = model.geom("ground").id

    def heights(radius: float) -> np.ndarray:
        out = []
        for angle in np.linspace(0.0, 2 * np.pi, 72, endpoint=False):
            start = np.array([radius * np.cos(angle), radius * np.sin(angle), 1.0])
            hit = np.zeros(1, np.int32)
            distance = mujoco.mj_ray(model, data, start, np.array([0.0, 0.0, -1.0]), None, 1, -1, hit)
            assert hit[0] == ground
            out.append(1.0 - distance)
        return np.array(out)

    for radius in (0.0, 0.5, 0.9, 0.99):
        np.testing.assert_allclose(heights(radius), 0.0, atol=1e-9)
    assert heights(1.5).max() > 0.01


def test_the_ground_under_the_soles_is_the_heightfield_surface_mujoco_collides_with(sims):
    """``foot_ground`` reads the terrain under each sole (for the feet-height reward); its surface
    is checked against MuJoCo's own rays at random points, past the field's edge too, and at
    the soles of robots walked onto the bumps."""
    from jaeger_marl.sim.kernels import ground_height
    from jaeger_marl.sim.scene import ground_grid

    sim = sims(n=3, terrain="rough")
    grid = ground_grid(sim.model)
    points = np.random.default_rng(4).uniform(-24.99, 24.99, (200, 2))
    np.testing.assert_allclose([ground_height(*grid, x, y) for x, y in points], ground_below(sim.model, points),
                               rtol=0, atol=1e-9)
    edge = ground_below(sim.model, np.array([24.999999, -3.0]))
    assert ground_height(*grid, 30.0, -3.0) == pytest.approx(edge, abs=1e-6)  # the edge's
    assert np.isnan(ground_height(*grid, np.nan, 0.0))
    qpos = np.tile(sim.default_qpos(), (3, 1))
    qpos[:, :2] = [[3.0, 2.0], [-4.5, 7.25], [10.0, -6.0]]  # standing on the bumps
    qpos[:, 2] += 0.06  # above the highest bump
    sim.reset(qpos=qpos)
    for _ in range(10):
        sim.step(default_targets(sim))
    np.testing.assert_allclose(sim.foot_ground, ground_below(sim.model, sim.foot_pos), rtol=0, atol=1e-9)
    assert np.ptp(sim.foot_ground) > 0.005
    flat = sims(n=1)
    flat.step(default_targets(flat))
    np.testing.assert_array_equal(flat.foot_ground, 0.0)


def test_unknown_terrain_rejected():
    with pytest.raises(ValueError, match="terrain"):
        BatchSim(get_robot("h1"), 1, terrain="lava")


# -------------------------------------------------------------------------------- threads


def test_thread_count_does_not_change_results(sims):
    one = sims(n=4, nthread=1, randomization=DEFAULT, seed=11)
    two = sims(n=4, nthread=2, randomization=DEFAULT, seed=11)
    for s1, s2 in zip(rollout(one, 8), rollout(two, 8)):
        for key in s1:
            np.testing.assert_array_equal(s1[key], s2[key], err_msg=key)


def test_sensors_at_reset_see_the_servos_holding_the_pose():
    """Right after reset the torques are the PD response at the start pose, not a servo pulling to 0."""
    sim = BatchSim(get_robot("h1"), 2, randomization=Randomization.off(), seed=0)
    assert np.abs(sim.torque).max() < 1.0  # zero error, zero velocity: (almost) no servo torque
    assert np.abs(sim.foot_force[:, :, 2]).max() < 0.5 * sim.model.body_subtreemass[1] * 9.81 * 2


@pytest.mark.parametrize("imu_pos", [(0.0, 0.0, 0.0), (0.05, -0.03, 0.12)])
def test_imu_reads_the_state_the_step_ends_in(imu_pos):
    """rollout records sensors before each substep's integration; the exposed gyro and
    velocimeter are MuJoCo's own sensors evaluated at the final state, IMU offset included."""
    from jaeger_marl.robots.builder import from_table
    from jaeger_marl.robots.h1 import H1

    robot = from_table(dataclasses.replace(H1, imu_pos=imu_pos))
    sim = BatchSim(robot, 3, randomization=OFF, seed=0)
    data, rng = mujoco.MjData(sim.model), np.random.default_rng(0)
    gyro, velocimeter = (sim.model.sensor(name) for name in ("imu_gyro", "imu_velocimeter"))
    try:
        for _ in range(20):
            sim.step(robot.default_pose + robot.action_scale * rng.uniform(-1, 1, (3, robot.num_dof)))
            for w in range(3):
                mujoco.mj_setState(sim.model, data, sim.physics_state[w], mujoco.mjtState.mjSTATE_FULLPHYSICS)
                mujoco.mj_forward(sim.model, data)
                np.testing.assert_allclose(sim.base_ang_vel[w], data.sensordata[gyro.adr[0]:gyro.adr[0] + 3],
                                           atol=1e-12)
                np.testing.assert_allclose(sim.base_lin_vel[w],
                                           data.sensordata[velocimeter.adr[0]:velocimeter.adr[0] + 3], atol=1e-12)
        assert np.abs(sim.base_ang_vel).max() > 0.1  # moving: the check means something
    finally:
        sim.close()


def test_step_readings_are_mujocos_own_record_of_the_step(sims):
    """Each world's step replayed with plain mj_step: the final state and clock, the last substep's
    sole, force and torque sensors (the force on the foot is the sensor's negation), the contact
    flags, the joint accelerations over the step and the step count all match. Randomisation is
    off, so every substep applies the step's targets; the delay and push tests cover the rest."""
    sim = sims(n=3)
    m, data, rng = sim.model, mujoco.MjData(sim.model), np.random.default_rng(4)
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    feet = ("left", "right")
    sole_pos, sole_vel, force = ([m.sensor(f"{f}_{kind}") for f in feet]
                                 for kind in ("sole_pos", "sole_vel", "foot_force"))
    torques = [m.sensor(f"{j}_torque") for j in sim.robot.joint_names]
    read = lambda sensor, dim=3: data.sensordata[sensor.adr[0]:sensor.adr[0] + dim]
    contacts_seen = set()
    for step in range(1, 31):
        before = sim.physics_state.copy()
        targets = random_targets(sim, rng)
        sim.step(targets)
        assert sim.episode_steps.tolist() == [step] * 3
        for w in range(3):
            mujoco.mj_setState(m, data, before[w], full)
            data.ctrl[:] = targets[w]
            for _ in range(sim.nsub):
                mujoco.mj_step(m, data)
            np.testing.assert_allclose(sim.qpos[w], data.qpos, atol=1e-9)
            np.testing.assert_allclose(sim.qvel[w], data.qvel, atol=1e-9)
            assert sim.time[w] == pytest.approx(data.time, abs=1e-12)
            np.testing.assert_allclose(sim.torque[w], [read(t, 1)[0] for t in torques], atol=1e-6)
            for k in range(2):
                np.testing.assert_allclose(sim.foot_pos[w, k], read(sole_pos[k]), atol=1e-9)
                np.testing.assert_allclose(sim.foot_vel[w, k], read(sole_vel[k]), atol=1e-9)
                np.testing.assert_allclose(sim.foot_force[w, k], -read(force[k]), atol=1e-6)
                assert sim.foot_contact[w, k] == (-read(force[k])[2] > 1.0)
                contacts_seen.add(bool(sim.foot_contact[w, k]))
            acc = (data.qvel[6:] - before[w, 1 + m.nq + 6:1 + m.nq + m.nv]) / sim.policy_dt
            np.testing.assert_allclose(sim.joint_acc[w], acc, atol=1e-6)
    assert contacts_seen == {True, False}  # both cases were checked


def test_state_dict_continues_exactly_and_loads_earlier_versions(sims):
    sim = sims(n=3, randomization=DEFAULT, seed=2)
    rollout(sim, 4)
    saved = sim.state_dict()
    first = rollout(sim, 6, seed=9)
    sim.load_state_dict(saved)
    for a, b in zip(first, rollout(sim, 6, seed=9)):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    # a checkpoint written before the step's kernels also held these derived arrays
    # and it had no weight per world (derived from the masses) nor the ground under the soles
    earlier = {**saved, "_rows": np.zeros((3, sim.nsub), dtype=np.int64), "_imu_pos": np.zeros(3)}
    del earlier["weight"], earlier["foot_ground"]
    sim.weight[:] = 0.0
    sim.foot_ground[:] = np.nan
    sim.load_state_dict(earlier)
    np.testing.assert_array_equal(sim.weight, saved["weight"])
    np.testing.assert_array_equal(sim.foot_ground, saved["foot_ground"])
    np.testing.assert_array_equal(rollout(sim, 6, seed=9)[-1]["qpos"], first[-1]["qpos"])
    with pytest.raises(ValueError, match="snapshot field '_unknown'"):
        sim.load_state_dict({**saved, "_unknown": np.zeros(2)})
    # a snapshot that lacks a field would go on with this sim's values of it (its delays here)
    partial = {k: v for k, v in saved.items() if k not in ("delay_substeps", "_lag", "rng")}
    with pytest.raises(ValueError, match=r"lacks \['_lag', 'delay_substeps', 'rng'\]"):
        sim.load_state_dict(partial)
    with pytest.raises(ValueError, match="lacks"):
        sim.load_state_dict({})
