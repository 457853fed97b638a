"""Base parameters of the URDF arms (Panda, iiwa): they reproduce the full regressor's torques."""

from natosc_ros.core import find_config, load_arm
from natosc_ros.core.dynamics.base import base_parameters, link_scales, nearest_parameters
from natosc_ros.core.dynamics.model import build_model, joint_torque_regressor, link_parameters
import numpy as np
import pinocchio as pin
import pytest

ARMS = ['panda', 'iiwa']
#: Relative round-off allowed in a torque: the base set's beta comes from a least squares.
ROUND_OFF = 1e-9


@pytest.fixture(scope='module', params=[(arm, armature) for arm in ARMS
                                        for armature in (False, True)],
                ids=lambda p: f'{p[0]}{"-armature" if p[1] else ""}')
def urdf_arm(request):
    """Give a URDF arm's model, base set and parameters, and its prior file's."""
    arm, armature = request.param
    model = build_model(load_arm(find_config(arm)))
    prior = link_parameters(build_model(load_arm(find_config(f'{arm}_prior'))))
    if armature:
        # A rotor behind every joint, as on the real arms.
        model.armature = np.linspace(0.05, 0.2, model.nv)
    return model, base_parameters(model, armature=armature), link_parameters(model), prior


def full_regressor(model, data, base, q, dq, ddq):
    """Give the regressor of what the base set covers: the armatures only if identified."""
    full = joint_torque_regressor(model, data, q, dq, ddq)
    if not base.armature:
        full[:, 10 * model.nv:] = 0.0
    return full


def random_states(model, count=20, seed=11):
    """Draw states unlike base_parameters' own: q over the URDF's limits, faster dq and ddq."""
    assert np.all(np.isfinite(model.lowerPositionLimit))
    assert np.all(np.isfinite(model.upperPositionLimit))
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (rng.uniform(model.lowerPositionLimit, model.upperPositionLimit),
               rng.uniform(-3.0, 3.0, model.nv), rng.uniform(-10.0, 10.0, model.nv))


def assert_same_torques(expected, actual):
    """Assert two torque vectors equal to round-off of the larger torque."""
    np.testing.assert_allclose(actual, expected, rtol=0.0,
                               atol=ROUND_OFF * max(np.abs(expected).max(), 1.0))


def test_base_torques_equal_the_urdf_inverse_dynamics(urdf_arm):
    """Y_b(q, dq, ddq) P theta equals Pinocchio's rnea of the URDF arm itself."""
    model, base, theta, _ = urdf_arm
    data = model.createData()
    theta_b = base.of(theta)
    for q, dq, ddq in random_states(model):
        expected = pin.rnea(model, data, q, dq, ddq).copy()
        known = 0.0 if base.armature else model.armature * ddq
        assert_same_torques(expected, base.regressor(model, data, q, dq, ddq) @ theta_b + known)


def test_base_torques_equal_the_full_regressor_for_any_parameters(urdf_arm):
    """Y theta equals Y_b P theta for the URDF's, the prior's and random parameters."""
    model, base, theta, prior = urdf_arm
    data = model.createData()
    rng = np.random.default_rng(5)
    # Random in every direction, each parameter at its link's typical size.
    candidates = [theta, prior] + [rng.standard_normal(theta.size) * link_scales(model)
                                   for _ in range(3)]
    for q, dq, ddq in random_states(model):
        full = full_regressor(model, data, base, q, dq, ddq)
        reduced = base.regressor(model, data, q, dq, ddq)
        for candidate in candidates:
            assert_same_torques(full @ candidate, reduced @ base.of(candidate))


def test_other_parameters_with_the_same_base_parameters_give_the_same_torques(urdf_arm):
    """The prior's nearest set with the URDF's base parameters differs, but not in torque."""
    model, base, theta, prior = urdf_arm
    data = model.createData()
    scales = link_scales(model)
    other = nearest_parameters(base, base.of(theta), prior, scales)
    np.testing.assert_allclose(base.of(other), base.of(theta), rtol=0.0,
                               atol=ROUND_OFF * np.abs(base.of(theta)).max())
    assert np.max(np.abs(other - theta) / scales) > 0.1
    for q, dq, ddq in random_states(model):
        full = joint_torque_regressor(model, data, q, dq, ddq)
        assert_same_torques(full @ theta, full @ other)


def test_base_parameters_are_fewer_than_the_link_parameters_and_all_identifiable(urdf_arm):
    """Fewer than 10 n, as many as the stacked regressor's rank, their columns independent."""
    model, base, _, _ = urdf_arm
    data = model.createData()
    stacked = np.vstack([full_regressor(model, data, base, *state)
                         for state in random_states(model, count=60, seed=3)])
    count = len(base.names)
    assert base.projection.shape == (count, 11 * model.nv)
    assert count < 10 * model.nv
    values = np.linalg.svd(stacked, compute_uv=False)
    assert np.count_nonzero(values > 1e-9 * values[0]) == count
    kept = np.linalg.svd(stacked[:, base.kept], compute_uv=False)
    assert kept[-1] > 1e-9 * kept[0]


def test_gravity_base_parameters_give_the_gravity_torque(urdf_arm):
    """g(q) = Y_b(q, 0, 0) theta_b over the gravity set alone; the others have no column."""
    model, base, theta, _ = urdf_arm
    data = model.createData()
    theta_b = base.of(theta)
    zeros = np.zeros(model.nv)
    for q, _, _ in random_states(model):
        static = base.regressor(model, data, q, zeros, zeros)
        expected = pin.computeGeneralizedGravity(model, data, q).copy()
        assert_same_torques(expected, static[:, base.gravity] @ theta_b[base.gravity])
        np.testing.assert_array_equal(static[:, ~base.gravity], 0.0)


def test_the_armature_columns_are_the_torque_a_rotor_adds():
    """Each armature column is the finite difference of rnea in that joint's armature."""
    model = build_model(load_arm(find_config('panda')))
    data = model.createData()
    for q, dq, ddq in random_states(model, count=5):
        columns = joint_torque_regressor(model, data, q, dq, ddq)[:, 10 * model.nv:]
        base_torque = pin.rnea(model, data, q, dq, ddq).copy()
        for j in range(model.nv):
            model.armature[j] += 1e-3
            difference = (pin.rnea(model, data, q, dq, ddq) - base_torque) / 1e-3
            model.armature[j] -= 1e-3
            np.testing.assert_allclose(columns[:, j], difference, rtol=0.0, atol=1e-6)


def test_the_panda_armatures_of_joints_1_and_2_merge_into_link_inertias():
    """Joint 1's fixed vertical axis folds IA_1 into ZZR_1; IA_2 folds too; IA_3-7 stay."""
    base = base_parameters(build_model(load_arm(find_config('panda'))), armature=True)
    assert [j for j, _ in base.merged] == [0, 1]
    assert base.merged[0][1] == ('ZZR_1',)
    assert 'YYR_2' in base.merged[1][1]
    assert [name for name in base.names if name.startswith('IA_')] == [
        f'IA_{j}' for j in range(3, 8)]


def test_a_planar_arm_keeps_the_armature_of_every_joint_but_the_first():
    """A planar arm's first axis is fixed in space: IA_1 folds into ZZR_1, IA_2, IA_3 stay."""
    base = base_parameters(build_model(load_arm(find_config('arm_3dof'))), planar=True,
                           armature=True)
    assert base.merged == ((0, ('ZZR_1',)),)
    assert base.names[-2:] == ('IA_2', 'IA_3')
    assert base.units[-2:] == ('kg.m^2', 'kg.m^2')
