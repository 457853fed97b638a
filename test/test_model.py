"""The estimated model (Pinocchio) against pybullet and against the paper's eq. 23-25."""

import dataclasses
import math
from pathlib import Path

from natosc_ros.core import find_config, load_arm, NatoscError
from natosc_ros.core.dynamics.model import (ArmModel, Factors, link_parameters, load_estimates,
                                            load_offsets, planar_base_parameters)
import numpy as np
import pinocchio as pin
import pybullet
import pybullet_data
import pytest
from sim_node.world import ArmWorld
import yaml

L, M, G = 0.25, 1.0, 9.81


def kuka_arm(tmp_path):
    urdf = Path(pybullet_data.getDataPath()) / 'kuka_iiwa' / 'model.urdf'
    (tmp_path / 'kuka.yaml').write_text(f'urdf: {urdf}\n')
    return load_arm(tmp_path / 'kuka.yaml')


def arms(tmp_path):
    return [load_arm(find_config(f'arm_{n}dof')) for n in (1, 2, 3)] + [kuka_arm(tmp_path)]


def test_true_model_equals_pybullet_inverse_dynamics(tmp_path):
    """With the URDF's parameters, Pinocchio's rnea equals pybullet's inverse dynamics."""
    rng = np.random.default_rng(2)
    for arm in arms(tmp_path):
        model = ArmModel(arm)
        with ArmWorld(arm) as world:
            for _ in range(10):
                q, dq, ddq = rng.uniform(-1.5, 1.5, size=(3, arm.dof))
                expected = pybullet.calculateInverseDynamics(
                    world._body, q.tolist(), dq.tolist(), ddq.tolist(),
                    physicsClientId=world._client)
                np.testing.assert_allclose(model.inverse_dynamics(q, dq, ddq), expected,
                                           rtol=1e-7, atol=1e-9, err_msg=arm.name)


def test_true_model_equals_pybullet_mass_matrix(tmp_path):
    """With the URDF's parameters, Pinocchio's A(q) equals pybullet's mass matrix."""
    rng = np.random.default_rng(3)
    for arm in arms(tmp_path):
        model = ArmModel(arm)
        with ArmWorld(arm) as world:
            for q in rng.uniform(-1.5, 1.5, size=(10, arm.dof)):
                np.testing.assert_allclose(model.mass_matrix(q), world.mass_matrix(q),
                                           rtol=1e-7, atol=1e-9, err_msg=arm.name)


def test_regressor_times_parameters_is_inverse_dynamics(tmp_path):
    """Y(q, dq, ddq) theta equals the inverse dynamics, with any gravity factors applied."""
    rng = np.random.default_rng(4)
    for arm in arms(tmp_path):
        factors = Factors(rng.uniform(0.9, 1.1, arm.dof), np.ones(arm.dof))
        model = ArmModel(arm, factors=factors)
        q, dq, ddq = rng.uniform(-1.0, 1.0, size=(3, arm.dof))
        np.testing.assert_allclose(model.regressor(q, dq, ddq) @ model.theta,
                                   model.inverse_dynamics(q, dq, ddq), rtol=1e-9, atol=1e-12)


def paper_gravity(q, fm):
    """Paper eq. 23-25: gravity terms with per joint factors (for g(q) = dP/dq, sign -)."""
    n = len(q)
    s = [math.sin(sum(q[:k + 1])) for k in range(n)]
    # Joint k's term: fm_k (m_k / 2 + sum_{i>k} m_i) L g sin(phi_k).
    terms = [fm[k] * (0.5 * M + (n - 1 - k) * M) * L * G * s[k] for k in range(n)]
    return -np.array([sum(terms[j:]) for j in range(n)])


def paper_mass_matrix(q, n):
    """Paper eq. 23-25 inertia matrices of the 1/2/3-DOF bars (all factors 1)."""
    c = [math.cos(x) for x in q]
    if n == 1:
        return np.array([[M * L * L / 3.0]])
    if n == 2:
        a11 = M * L * L / 3.0 + M * L * L * (4.0 / 3.0 + c[1])
        a12 = M * L * L * (1.0 / 3.0 + 0.5 * c[1])
        return np.array([[a11, a12], [a12, M * L * L / 3.0]])
    c23 = math.cos(q[1] + q[2])
    m1 = m2 = m3 = M
    a11 = ((m1 + 4 * m2 + 7 * m3) * L * L / 3.0 + (m2 + 2 * m3) * L * L * c[1]
           + m3 * L * L * (c[2] + c23))
    a12 = ((m2 + 4 * m3) * L * L / 3.0 + 0.5 * (m2 + 2 * m3) * L * L * c[1]
           + 0.5 * m3 * L * L * (2 * c[2] + c23))
    a13 = m3 * L * L * (2 + 3 * c[2] + 3 * c23) / 6.0
    a23 = m3 * L * L * (2 + 3 * c[2]) / 6.0
    # The paper prints A_22 = fm6 (m2 + 4 m3) L^2 / 3 + fm4 3 m3 L^2 C3; the C3 term is
    # m3 L^2 C3 (the 3 is a misprint: A_22 of links 2-3 alone is the 2-DOF A_11).
    a22 = (m2 + 4 * m3) * L * L / 3.0 + m3 * L * L * c[2]
    return np.array([[a11, a12, a13], [a12, a22, a23], [a13, a23, m3 * L * L / 3.0]])


@pytest.mark.parametrize('n', [1, 2, 3])
def test_gravity_with_factors_equals_paper_symbolic_model(n):
    """g~(q) with distinct gravity factors equals the paper's eq. 23-25."""
    rng = np.random.default_rng(n)
    fm = rng.uniform(0.95, 1.05, n)
    model = ArmModel(load_arm(find_config(f'arm_{n}dof')), factors=Factors(fm, np.ones(n)))
    for q in rng.uniform(-1.0, 1.0, size=(10, n)):
        np.testing.assert_allclose(model.gravity(q), paper_gravity(q, fm), rtol=1e-12,
                                   atol=1e-12)


@pytest.mark.parametrize('n', [1, 2, 3])
def test_mass_matrix_equals_paper_symbolic_model(n):
    """A(q) of the bars equals the paper's eq. 23-25 (with its A_22 misprint corrected)."""
    model = ArmModel(load_arm(find_config(f'arm_{n}dof')))
    for q in np.random.default_rng(n).uniform(-1.0, 1.0, size=(10, n)):
        np.testing.assert_allclose(model.mass_matrix(q), paper_mass_matrix(q, n),
                                   rtol=1e-12, atol=1e-12)


def test_inertia_factor_scales_the_one_link_inertia():
    """On one bar, an inertia factor f gives I~ = f m L^2 / 3 (eq. 23)."""
    model = ArmModel(load_arm(find_config('arm_1dof')),
                     factors=Factors(np.ones(1), np.array([1.1])))
    assert model.mass_matrix(np.zeros(1))[0, 0] == pytest.approx(1.1 * M * L * L / 3.0)


def test_common_inertia_factor_scales_inertial_forces_not_gravity(tmp_path):
    """A common inertia factor f gives A~ = f A and c~ = f c, with g~ unchanged."""
    rng = np.random.default_rng(5)
    for arm in arms(tmp_path):
        plain = ArmModel(arm)
        scaled = ArmModel(arm, factors=Factors(np.ones(arm.dof), np.full(arm.dof, 1.1)))
        q, dq = rng.uniform(-1.0, 1.0, size=(2, arm.dof))
        np.testing.assert_allclose(scaled.mass_matrix(q), 1.1 * plain.mass_matrix(q),
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(scaled.coriolis(q, dq), 1.1 * plain.coriolis(q, dq),
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(scaled.gravity(q), plain.gravity(q), atol=1e-12)


def test_inertia_factor_scales_one_links_share_of_the_mass_matrix():
    """Inertia factors f_k give A~ = sum_k f_k A_k, A_k from link k's parameters alone."""
    arm = load_arm(find_config('arm_3dof'))
    f = np.array([1.1, 0.9, 1.05])
    scaled = ArmModel(arm, factors=Factors(np.ones(3), f))
    q = np.array([0.3, -0.2, 0.4])
    expected = np.zeros((3, 3))
    for k in range(3):
        alone = ArmModel(arm).model
        for j in range(1, alone.njoints):
            if j != k + 1:
                alone.inertias[j] = pin.Inertia.Zero()
        matrix = pin.crba(alone, alone.createData(), q)
        expected += f[k] * (np.triu(matrix) + np.triu(matrix, 1).T)
    np.testing.assert_allclose(scaled.mass_matrix(q), expected, rtol=1e-12, atol=1e-14)


def test_planar_base_parameters_of_the_paper_bars():
    """MZR_k = m c + L sum m_beyond, ZZR_k = m L^2 / 3 + L^2 sum m_beyond (1 kg, 0.25 m)."""
    base = planar_base_parameters(load_arm(find_config('arm_3dof')))
    assert base['MZR_1'] == pytest.approx(0.125 + 0.5) and base['MZR_3'] == 0.125
    assert base['ZZR_1'] == pytest.approx(L * L / 3 + 2 * L * L)
    assert base['MXR_2'] == 0.0


def test_estimates_file_overrides_named_links(tmp_path):
    """An estimates file replaces the named links' parameters and keeps the others."""
    arm = load_arm(find_config('arm_2dof'))
    path = tmp_path / 'identified.yaml'
    path.write_text('links:\n  joint_2: {mass: 1.5, com: [0, 0, 0.1], '
                    'inertia: [0.01, 0, 0, 0.01, 0, 0.0001]}\n')
    theta = load_estimates(path, arm)
    prior = link_parameters(ArmModel(arm).model)
    np.testing.assert_allclose(theta[:10], prior[:10], rtol=1e-15, atol=1e-18)
    assert theta[10] == 1.5 and theta[13] == pytest.approx(0.15)


@pytest.mark.parametrize('text, problem', [
    ('links: {joint_9: {mass: 1, com: [0, 0, 0], inertia: [1, 0, 0, 1, 0, 1]}}', 'no such'),
    ('links: {joint_1: {mass: -1, com: [0, 0, 0], inertia: [1, 0, 0, 1, 0, 1]}}', '> 0'),
    ('links: {joint_1: {mass: 1, com: [0, 0], inertia: [1, 0, 0, 1, 0, 1]}}', '3 finite'),
    ('links: {joint_1: {mass: 1, com: [0, 0, 0], inertia: [1, 0, 0, -1, 0, 1]}}', 'definite'),
    ('links: {joint_1: {mass: 1}}', 'exactly mass'),
    ('nothing: 1', 'mapping'),
])
def test_bad_estimates_are_refused_with_the_key(tmp_path, text, problem):
    """A bad estimates file names the file, the key and the problem."""
    path = tmp_path / 'est.yaml'
    path.write_text(text)
    with pytest.raises(NatoscError, match=f'est.yaml: links.*{problem}'):
        load_estimates(path, load_arm(find_config('arm_2dof')))


def test_estimates_file_joints_section_sets_the_armatures(tmp_path):
    """joints.<name>.armature replaces that joint's armature; the mass matrix gains it."""
    arm = load_arm(find_config('arm_2dof'))
    path = tmp_path / 'identified.yaml'
    path.write_text('links: {}\njoints:\n  joint_2: {armature: 0.03, viscous: 0.1}\n')
    theta = load_estimates(path, arm)
    np.testing.assert_array_equal(theta[20:], [0.0, 0.03])
    q = np.array([0.3, -0.4])
    difference = ArmModel(arm, theta).mass_matrix(q) - ArmModel(arm).mass_matrix(q)
    np.testing.assert_allclose(difference, np.diag([0.0, 0.03]), rtol=0.0, atol=1e-15)


@pytest.mark.parametrize('text, problem', [
    ('joints: {joint_9: {armature: 0.1}}', 'joints.joint_9.*no such'),
    ('joints: {joint_1: {armature: -0.1}}', 'joints.joint_1.armature.*>= 0'),
    ('joints: {joint_1: {armature: .nan}}', 'joints.joint_1.armature.*finite'),
    ('joints: [1, 2]', 'joints.*mapping'),
])
def test_bad_joint_armatures_are_refused_with_the_key(tmp_path, text, problem):
    """A negative, NaN or misplaced armature in an estimates file is refused with its key."""
    path = tmp_path / 'est.yaml'
    path.write_text('links: {}\n' + text)
    with pytest.raises(NatoscError, match=f'est.yaml: {problem}'):
        load_estimates(path, load_arm(find_config('arm_2dof')))


def test_model_with_armature_equals_mujoco(tmp_path):
    """An arm file's armature is on the model's mass-matrix diagonal, as MuJoCo's world has."""
    from sim_node.mujoco_world import MujocoWorld
    spec = yaml.safe_load(find_config('arm_3dof.yaml').read_text())
    spec['armature'] = [0.02, 0.01, 0.005]
    (tmp_path / 'drive.yaml').write_text(yaml.safe_dump(spec))
    arm = load_arm(tmp_path / 'drive.yaml')
    model = ArmModel(arm)
    rng = np.random.default_rng(8)
    with MujocoWorld(arm) as world:
        for q in rng.uniform(-1.5, 1.5, size=(5, arm.dof)):
            np.testing.assert_allclose(model.mass_matrix(q), world.mass_matrix(q),
                                       rtol=1e-9, atol=1e-12)
            dq, ddq = rng.uniform(-1.0, 1.0, size=(2, arm.dof))
            expected = model.mass_matrix(q) @ ddq + model.coriolis(q, dq) + model.gravity(q)
            np.testing.assert_allclose(model.inverse_dynamics(q, dq, ddq), expected,
                                       rtol=1e-9, atol=1e-12)


def test_an_inertia_factor_scales_the_armature_with_its_link():
    """fi_k scales joint k's armature as it scales link k's inertia."""
    spec = load_arm(find_config('arm_2dof'))
    arm = dataclasses.replace(spec, armature=np.array([0.0, 0.05]))
    q = np.array([0.2, 0.7])
    plain = ArmModel(arm).mass_matrix(q)
    scaled = ArmModel(arm, factors=Factors(np.ones(2), np.array([1.0, 1.5]))).mass_matrix(q)
    links = ArmModel(spec, factors=Factors(np.ones(2), np.array([1.0, 1.5]))).mass_matrix(q)
    np.testing.assert_allclose(scaled - links, np.diag([0.0, 1.5 * 0.05]), atol=1e-14)
    assert not np.allclose(plain, scaled)


def test_estimates_file_offsets_replace_the_arm_files(tmp_path):
    """joints.<name>.offset gives that joint's offset; the others keep torque_offset."""
    spec = load_arm(find_config('arm_2dof'))
    arm = dataclasses.replace(spec, torque_offset=np.array([0.1, 0.2]))
    path = tmp_path / 'identified.yaml'
    path.write_text('links: {}\njoints:\n  joint_2: {offset: -0.25, armature: 0.0}\n')
    np.testing.assert_array_equal(load_offsets(path, arm), [0.1, -0.25])


def test_the_law_sends_the_offset_less():
    """With an estimated offset o the command is the law's torque minus o, within limits."""
    from natosc_ros.core.dynamics.control import control_torque, ControlConfig
    arm = load_arm(find_config('arm_2dof'))
    model = ArmModel(arm)
    config = ControlConfig(mode='hold', kp=1.0, kv=0.0, hold_kp=100.0, hold_kv=20.0,
                           q0=np.zeros(2), free=np.ones(2, dtype=bool),
                           fall_limit=1.0).validated(2)
    q, dq, target = np.array([0.2, -0.3]), np.array([0.1, 0.0]), np.array([0.25, -0.3])
    limits = np.array([100.0, 100.0])
    plain = control_torque(model, config, q, dq, target, limits)
    model.update(offset=np.array([0.4, -0.3]))
    np.testing.assert_allclose(control_torque(model, config, q, dq, target, limits),
                               plain - [0.4, -0.3], rtol=0.0, atol=1e-12)
    with pytest.raises(NatoscError, match='torque offset'):
        model.update(offset=np.array([np.nan, 0.0]))


def test_bad_factors_are_refused():
    """Factors of the wrong length or not positive are refused."""
    model = ArmModel(load_arm(find_config('arm_2dof')))
    with pytest.raises(NatoscError, match='gravity_factors'):
        model.update(factors=Factors(np.ones(3), np.ones(2)))
    with pytest.raises(NatoscError, match='inertia_factors'):
        model.update(factors=Factors(np.ones(2), np.array([1.0, -1.0])))
