"""Robot models against their ground truth: the reference MJCF files in ``../shared/reference``.

The references are the upstream models our tables transcribe (Menagerie H1, Unitree H1-2
handless). They are loaded without meshes, exactly as a user's file would be.
"""

from __future__ import annotations

import pickle
import re
import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest

from jaeger_marl.robots import from_mjcf, get_robot, load_mjcf_without_meshes
from jaeger_marl.robots.table import Body, Inertial, Joint, _quat_to_mat, lump, mirror
from jaeger_marl.sim import BatchSim

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference"
REFERENCE_FILES = {"h1": "unitree_h1/h1.xml", "h1_2": "unitree_h1_2/h1_2_handless.xml"}
ROBOTS = tuple(REFERENCE_FILES)
TOL_POS = 5e-3  # m


def reference_path(name: str) -> Path:
    path = REFERENCE / REFERENCE_FILES[name]
    if not path.is_file():
        pytest.fail(f"reference model {path} is missing: the tests need the shared/ folder "
                    f"(shared/reference/...) beside the repository checkout")
    return path


@pytest.fixture(scope="module", params=ROBOTS)
def case(request):
    """(robot, our compiled model, the reference compiled model)."""
    robot = get_robot(request.param)
    ref = load_mjcf_without_meshes(reference_path(request.param)).compile()
    return robot, robot.spec().compile(), ref


def hinge_names(model: mujoco.MjModel) -> list[str]:
    return [model.joint(i).name for i in range(model.njnt)
            if model.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]


def at_default_pose(robot, model: mujoco.MjModel) -> mujoco.MjData:
    """Kinematics with the base at standing height and each named hinge at the default angle."""
    data = mujoco.MjData(model)
    data.qpos[:3] = (0.0, 0.0, robot.base_height)
    data.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
    for name, angle in zip(robot.joint_names, robot.default_pose):
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = angle
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)  # subtree_com
    return data


def reference_torque(ref: mujoco.MjModel) -> dict[str, float]:
    """Motor torque limit per joint name (ctrlrange x gear) of a reference model."""
    out = {}
    for a in range(ref.nu):
        assert ref.actuator_ctrllimited[a]
        joint = ref.joint(int(ref.actuator_trnid[a, 0])).name
        out[joint] = float(np.max(np.abs(ref.actuator_ctrlrange[a])) * abs(ref.actuator_gear[a, 0]))
    return out


# ------------------------------------------------------------------------------ fidelity


def test_joint_names_and_order_match_reference(case):
    robot, ours, ref = case
    expected = [n for n in hinge_names(ref) if "_wrist_" not in n]
    assert list(robot.joint_names) == expected
    assert hinge_names(ours) == expected
    if robot.name == "h1_2":  # the 21-DoF model fixes exactly the six wrist joints
        assert len(hinge_names(ref)) - len(expected) == 6


def test_joint_axes_and_ranges_match_reference(case):
    robot, ours, ref = case
    for name in robot.joint_names:
        np.testing.assert_allclose(ours.joint(name).axis, ref.joint(name).axis, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(ours.joint(name).range, ref.joint(name).range, atol=1e-9, err_msg=name)
        assert ours.jnt_limited[ours.joint(name).id], name
    np.testing.assert_allclose(robot.joint_range, [ref.joint(n).range for n in robot.joint_names])


def test_h1_2_keeps_reference_knee_range():
    robot = get_robot("h1_2")
    ref = load_mjcf_without_meshes(reference_path("h1_2")).compile()
    for side in ("left", "right"):
        k = robot.joint_names.index(f"{side}_knee_joint")
        np.testing.assert_allclose(robot.joint_range[k], ref.joint(f"{side}_knee_joint").range)


def test_torque_limits_match_reference_motors(case):
    robot, ours, ref = case
    expected = reference_torque(ref)
    want = np.array([expected[n] for n in robot.joint_names])
    np.testing.assert_allclose(robot.torque_limit, want)
    assert ours.actuator_forcelimited.all()
    np.testing.assert_allclose(ours.actuator_forcerange, np.stack([-want, want], axis=1))


def test_total_mass_matches_reference(case):
    robot, ours, ref = case
    ours_mass, ref_mass = mujoco.mj_getTotalmass(ours), mujoco.mj_getTotalmass(ref)
    assert ours_mass == pytest.approx(ref_mass, rel=0.01)


def test_body_positions_match_reference_at_default_pose(case):
    robot, ours, ref = case
    d_ours, d_ref = at_default_pose(robot, ours), at_default_pose(robot, ref)
    ref_bodies = {ref.body(i).name for i in range(ref.nbody)}
    common = [ours.body(i).name for i in range(1, ours.nbody) if ours.body(i).name in ref_bodies]
    assert len(common) == robot.num_dof + 1  # every link with a joint, plus the pelvis
    for name in common:
        err = np.linalg.norm(d_ours.xpos[ours.body(name).id] - d_ref.xpos[ref.body(name).id])
        assert err < TOL_POS, f"{robot.name}: body {name} is {err * 1e3:.1f} mm off the reference"


def test_h1_2_lumped_elbow_matches_reference_forearm_com():
    robot = get_robot("h1_2")
    ours, ref = robot.spec().compile(), load_mjcf_without_meshes(reference_path("h1_2")).compile()
    d_ours, d_ref = at_default_pose(robot, ours), at_default_pose(robot, ref)
    for side in ("left", "right"):
        elbow = f"{side}_elbow_link"
        assert ours.body_subtreemass[ours.body(elbow).id] == pytest.approx(
            ref.body_subtreemass[ref.body(elbow).id], rel=1e-9)
        err = np.linalg.norm(d_ours.subtree_com[ours.body(elbow).id] - d_ref.subtree_com[ref.body(elbow).id])
        assert err < TOL_POS, f"{elbow}: subtree CoM {err * 1e3:.1f} mm off elbow+wrist of the reference"


# ---------------------------------------------------------------------------- invariants


@pytest.mark.parametrize("name", ROBOTS)
def test_lowest_sole_touches_ground_at_default_pose(name):
    robot = get_robot(name)
    model = robot.spec().compile()
    data = at_default_pose(robot, model)
    soles = [data.site_xpos[model.site(f"{side}_sole").id][2] for side in ("left", "right")]
    assert abs(min(soles)) < TOL_POS, soles


@pytest.mark.parametrize("name, dof, lower, upper", [("h1", 19, 10, 9), ("h1_2", 21, 12, 9)])
def test_groups_partition_the_joints(name, dof, lower, upper):
    robot = get_robot(name)
    assert robot.num_dof == dof
    assert (len(robot.lower), len(robot.upper)) == (lower, upper)
    assert not set(robot.lower) & set(robot.upper)
    assert sorted(robot.lower + robot.upper) == sorted(robot.joint_names)
    np.testing.assert_array_equal(np.sort(np.concatenate([robot.lower_idx, robot.upper_idx])),
                                  np.arange(dof))
    assert [robot.joint_names[i] for i in robot.upper_idx] == list(robot.upper)


@pytest.mark.parametrize("name", ROBOTS)
def test_actuators_are_position_servos_with_robot_gains(name):
    robot = get_robot(name)
    ours = robot.spec().compile()
    assert ours.nu == robot.num_dof
    assert [ours.joint(int(j)).name for j in ours.actuator_trnid[:, 0]] == list(robot.joint_names)
    assert (ours.actuator_gaintype == mujoco.mjtGain.mjGAIN_FIXED).all()
    assert (ours.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE).all()
    np.testing.assert_array_equal(ours.actuator_gainprm[:, 0], robot.kp)
    np.testing.assert_array_equal(ours.actuator_biasprm[:, 0], 0.0)
    np.testing.assert_array_equal(ours.actuator_biasprm[:, 1], -robot.kp)
    np.testing.assert_array_equal(ours.actuator_biasprm[:, 2], -robot.kd)
    assert (robot.kp > 0).all() and (robot.kd > 0).all()


@pytest.mark.parametrize("name", ROBOTS)
def test_left_right_mirror_symmetry(name):
    robot = get_robot(name)
    model = robot.spec().compile()
    lefts = [n for n in robot.joint_names if n.startswith("left_")]
    assert len(lefts) == sum(n.startswith("right_") for n in robot.joint_names) > 0
    for left in lefts:
        right = left.replace("left_", "right_", 1)
        axis = model.joint(left).axis
        np.testing.assert_array_equal(model.joint(right).axis, axis)
        lo, hi = model.joint(left).range
        if abs(axis[1]) > 0.5:  # pitch: the reflection keeps the angle
            expected = (lo, hi)
        else:  # roll / yaw: the reflection flips the angle
            expected = (-hi, -lo)
        np.testing.assert_allclose(model.joint(right).range, expected, err_msg=left)
        i, j = robot.joint_names.index(left), robot.joint_names.index(right)
        assert robot.default_pose[j] == pytest.approx(
            robot.default_pose[i] if abs(axis[1]) > 0.5 else -robot.default_pose[i])
        assert robot.torque_limit[i] == robot.torque_limit[j]


# --------------------------------------------------------------------------- loading, errors


def test_get_robot_unknown_name():
    with pytest.raises(ValueError, match="nope"):
        get_robot("nope")


H1_FEET = ("left_ankle_link", "right_ankle_link")


def test_from_mjcf_reproduces_builtin_h1_metadata():
    h1 = get_robot("h1")
    robot = from_mjcf(reference_path("h1"), upper=h1.upper, lower=h1.lower, feet=H1_FEET)
    assert robot.joint_names == h1.joint_names
    np.testing.assert_allclose(robot.torque_limit, h1.torque_limit)
    assert robot.upper == h1.upper and robot.lower == h1.lower
    model = robot.spec().compile()
    np.testing.assert_allclose(model.actuator_forcerange[:, 1], h1.torque_limit)
    assert mujoco.mj_getTotalmass(model) == pytest.approx(mujoco.mj_getTotalmass(h1.spec().compile()))
    # picklable (vector-env workers copy envs so), and the copy builds the same model
    copied = pickle.loads(pickle.dumps(robot)).spec().compile()
    np.testing.assert_array_equal(copied.actuator_gainprm, model.actuator_gainprm)


def test_from_mjcf_expands_includes_relative_to_the_main_file(tmp_path, monkeypatch):
    """A scene that includes the robot (Menagerie's scene.xml style), loaded from another folder:
    the included file's meshes are stripped and its path is the main file's folder's."""
    h1 = get_robot("h1")
    (tmp_path / "robot").mkdir()
    shutil.copy(reference_path("h1"), tmp_path / "robot" / "h1.xml")
    scene = tmp_path / "scene.xml"
    scene.write_text('<mujoco model="scene"><include file="robot/h1.xml"/><worldbody>'
                     '<geom name="floor" type="plane" size="0 0 0.05"/></worldbody></mujoco>')
    monkeypatch.chdir(tmp_path / "robot")
    robot = from_mjcf(scene, upper=h1.upper, lower=h1.lower, feet=H1_FEET)
    assert robot.joint_names == h1.joint_names
    np.testing.assert_allclose(robot.torque_limit, h1.torque_limit)
    model = load_mjcf_without_meshes(scene).compile()
    assert model.ngeom > 0 and "floor" in [model.geom(g).name for g in range(model.ngeom)]
    looped = tmp_path / "loop.xml"
    looped.write_text('<mujoco><include file="loop.xml"/></mujoco>')
    with pytest.raises(ValueError, match="loop.xml.*includes itself"):
        load_mjcf_without_meshes(looped)
    with pytest.raises(ValueError, match="feet: give the"):
        from_mjcf(scene, upper=h1.upper, lower=h1.lower, feet=("left_ankle_link",))
    missing = tmp_path / "missing.xml"
    missing.write_text('<mujoco><include file="absent.xml"/></mujoco>')
    with pytest.raises(FileNotFoundError, match="absent.xml"):
        load_mjcf_without_meshes(missing)


def test_from_mjcf_reads_torque_limits_of_position_servos_from_their_force_range(tmp_path):
    """A file driving its joints with position servos: their ctrlrange is an angle, the torque
    limit is the forcerange (here the original motors' ranges)."""
    h1 = get_robot("h1")
    text = reference_path("h1").read_text()
    servo = re.sub(r'<motor ([^>]*?)ctrlrange="([^"]+)"', r'<position \1kp="100" ctrlrange="-1.57 1.57" '
                   r'forcelimited="true" forcerange="\2"', text)
    assert servo.count("<position") == 19
    path = tmp_path / "h1_servos.xml"
    path.write_text(servo)
    robot = from_mjcf(path, upper=h1.upper, lower=h1.lower, feet=H1_FEET)
    np.testing.assert_allclose(robot.torque_limit, h1.torque_limit)


def test_from_mjcf_takes_the_smallest_torque_limit_the_physics_applies(tmp_path):
    """A motor's ctrlrange of 300 N m with a forcerange of 100: the servo may only push 100."""
    h1 = get_robot("h1")
    text = reference_path("h1").read_text().replace(
        'name="left_knee" joint="left_knee" ctrlrange="-300 300"',
        'name="left_knee" joint="left_knee" ctrlrange="-300 300" forcelimited="true" forcerange="-100 100"')
    path = tmp_path / "h1_weak_knee.xml"
    path.write_text(text)
    robot = from_mjcf(path, upper=h1.upper, lower=h1.lower, feet=H1_FEET)
    knee = robot.joint_names.index("left_knee")
    assert robot.torque_limit[knee] == 100.0
    assert robot.spec().compile().actuator_forcerange[knee, 1] == 100.0


def test_from_mjcf_refuses_what_would_break_the_task(tmp_path):
    h1 = get_robot("h1")
    no_range = tmp_path / "no_range.xml"
    no_range.write_text(reference_path("h1").read_text().replace(
        '<joint name="left_knee" axis="0 1 0" range="-0.26 2.05"/>', '<joint name="left_knee" axis="0 1 0"/>'))
    with pytest.raises(ValueError, match="joint 'left_knee' has no range"):  # empty action bounds
        from_mjcf(no_range, upper=h1.upper, lower=h1.lower, feet=H1_FEET)
    bent = {name: 0.0 for name in h1.joint_names} | {"left_knee": 3.0}
    with pytest.raises(ValueError, match=r"joint 'left_knee' at 3 is outside its range \[-0.26, 2.05\]"):
        from_mjcf(reference_path("h1"), upper=h1.upper, lower=h1.lower, feet=H1_FEET, default_pose=bent)
    h1_2 = get_robot("h1_2")  # the reference file's feet collide through meshes only
    with pytest.raises(ValueError, match="foot body 'left_ankle_roll_link' has no collision geom"):
        from_mjcf(reference_path("h1_2"), upper=h1_2.upper, lower=h1_2.lower,
                  feet=("left_ankle_roll_link", "right_ankle_roll_link"))


def test_from_mjcf_robot_simulates():
    h1 = get_robot("h1")
    robot = from_mjcf(reference_path("h1"), upper=h1.upper, lower=h1.lower, feet=H1_FEET)
    sim = BatchSim(robot, 2, seed=0)
    try:
        targets = np.tile(robot.default_pose, (2, 1))
        start = sim.base_pos.copy()
        for _ in range(3):
            sim.step(targets)
        assert sim.joint_pos.shape == (2, 19) and sim.torque.shape == (2, 19)
        assert sim.foot_pos.shape == (2, 2, 3) and sim.foot_force.shape == (2, 2, 3)
        for arr in (sim.qpos, sim.qvel, sim.torque, sim.foot_pos, sim.foot_force):
            assert np.isfinite(arr).all()
        assert not sim.diverged.any()
        np.testing.assert_allclose(sim.time, 3 * sim.policy_dt)
        # the file's pelvis height (1.06 m) spawns it above the ground: it is falling
        assert (sim.base_pos[:, 2] < start[:, 2]).all()
    finally:
        sim.close()


def test_from_mjcf_rejects_unknown_group_joint():
    h1 = get_robot("h1")
    with pytest.raises(ValueError, match="no_such_joint"):
        from_mjcf(reference_path("h1"), upper=h1.upper + ("no_such_joint",), lower=h1.lower,
                  feet=H1_FEET)


def test_from_mjcf_missing_file(tmp_path):
    h1 = get_robot("h1")
    with pytest.raises(FileNotFoundError, match="absent.xml"):
        from_mjcf(tmp_path / "absent.xml", upper=h1.upper, lower=h1.lower, feet=H1_FEET)


def test_malformed_xml_names_the_file(tmp_path):
    bad = tmp_path / "broken_model.xml"
    bad.write_text("<mujoco><worldbody><body></worldbody>")
    with pytest.raises(ValueError, match="broken_model.xml"):
        load_mjcf_without_meshes(bad)
    h1 = get_robot("h1")
    with pytest.raises(ValueError, match="broken_model.xml"):
        from_mjcf(bad, upper=h1.upper, lower=h1.lower, feet=H1_FEET)


# ------------------------------------------------------------------------ table: mirror, lump


def _inertia_tensor(inertial: Inertial) -> np.ndarray:
    r = _quat_to_mat(inertial.quat)
    return r @ np.diag(inertial.diaginertia) @ r.T


SMALL = Body(
    "left_upper",
    pos=(0.1, 0.2, -0.3),
    quat=(0.9, 0.3, 0.2, 0.1),
    inertial=Inertial(1.5, (0.01, 0.02, -0.03), (0.01, 0.02, 0.03), (0.7, 0.1, 0.5, 0.3)),
    joint=Joint("left_roll", (1, 0, 0), (-0.2, 0.9), 50, 10, kp=40, kd=2, default=0.1),
    children=(Body("left_lower", pos=(0, 0.05, -0.2), inertial=Inertial(0.5, (0, 0.01, 0), (1e-3,) * 3),
                   joint=Joint("left_pitch", (0, 1, 0), (-1.0, 0.5), 20, 10, kp=20, kd=1, default=-0.3)),),
)


def test_mirror_twice_is_identity():
    right = mirror(SMALL)
    assert right != SMALL
    assert mirror(right, left="right_", right="left_") == SMALL


def test_mirror_reflects_through_sagittal_plane():
    right = mirror(SMALL)
    assert right.name == "right_upper" and right.children[0].name == "right_lower"
    assert right.pos == (0.1, -0.2, -0.3)
    assert right.joint.range == (-0.9, 0.2) and right.joint.default == -0.1  # roll flips
    pitch = right.children[0].joint
    assert pitch.range == (-1.0, 0.5) and pitch.default == -0.3  # pitch keeps its sign
    m = np.diag([1.0, -1.0, 1.0])  # the reflected rotation is M R M
    np.testing.assert_allclose(_quat_to_mat(right.quat), m @ _quat_to_mat(SMALL.quat) @ m, atol=1e-12)
    np.testing.assert_allclose(_inertia_tensor(right.inertial), m @ _inertia_tensor(SMALL.inertial) @ m,
                               atol=1e-12)
    with pytest.raises(ValueError, match="left_"):
        mirror(Body("pelvis", pos=(0, 0, 0), inertial=Inertial(1.0, (0, 0, 0), (1, 1, 1))))


def test_lump_conserves_mass_and_places_com_at_weighted_mean():
    parent = Inertial(2.0, (0.1, 0.0, -0.05), (0.02, 0.03, 0.01), (0.8, 0.2, -0.4, 0.4))
    fixed = [((0.3, 0.1, 0.0), Inertial(0.5, (0.02, 0.0, 0.01), (1e-3, 2e-3, 3e-3), (0.6, 0.0, 0.8, 0.0))),
             ((0.0, -0.2, 0.1), Inertial(1.5, (0.0, 0.03, 0.0), (4e-3, 4e-3, 1e-3)))]
    out = lump(parent, fixed)
    masses = np.array([2.0, 0.5, 1.5])
    coms = np.array([parent.pos] + [np.add(origin, p.pos) for origin, p in fixed])
    assert out.mass == pytest.approx(masses.sum())
    np.testing.assert_allclose(out.pos, masses @ coms / masses.sum(), atol=1e-12)
    assert np.linalg.norm(out.quat) == pytest.approx(1.0)
    assert min(out.diaginertia) > 0


def test_lump_point_mass_adds_m_d_squared_about_parent_com():
    parent = Inertial(3.0, (0.0, 0.0, 0.0), (0.04, 0.05, 0.06))
    m, d = 0.7, 0.25
    out = lump(parent, [((d, 0.0, 0.0), Inertial(m, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))])
    # shift the lumped inertia (about the combined CoM) back to the parent's CoM
    c = np.asarray(out.pos)
    about_parent = _inertia_tensor(out) + out.mass * (c @ c * np.eye(3) - np.outer(c, c))
    expected = np.diag([0.04, 0.05 + m * d * d, 0.06 + m * d * d])  # nothing about the x axis
    np.testing.assert_allclose(about_parent, expected, atol=1e-12)
    # about its own CoM the point adds the reduced-mass term M m d^2 / (M + m)
    mu = 3.0 * m / (3.0 + m)
    expected_own = np.sort([0.04, 0.05 + mu * d * d, 0.06 + mu * d * d])
    np.testing.assert_allclose(np.sort(out.diaginertia), expected_own, atol=1e-12)


@pytest.mark.parametrize("name", ["h1", "h1_2"])
def test_agent_groups_index_as_slices_where_consecutive(name):
    from jaeger_marl.robots.robot import as_slice

    robot = get_robot(name)
    values = np.arange(robot.num_dof) * 10.0
    for idx in (robot.upper_idx, robot.lower_idx):
        joints = as_slice(idx)
        assert isinstance(joints, slice)  # both built-in robots have consecutive groups
        np.testing.assert_array_equal(values[joints], values[idx])
    gappy = np.array([0, 2, 3])
    assert as_slice(gappy) is gappy
    assert as_slice(np.array([], dtype=np.int64)) == slice(0, 0)
