"""Physical consistency of identified link parameters: pseudo-inertia and the SDP projection."""

from natosc_ros.core import find_config, load_arm, NatoscError
from natosc_ros.core.dynamics.base import base_parameters, link_scales, nearest_parameters
from natosc_ros.core.dynamics.model import build_model, link_parameters
from natosc_ros.core.identification.consistency import (ConsistencyReport, is_physical_model,
                                                        is_physically_consistent,
                                                        physically_consistent, pseudo_inertia)
import numpy as np
import pinocchio as pin
import pytest


def box_tensor(rng, mass: float) -> np.ndarray:
    """Give a randomly rotated solid box's inertia about its centre [kg.m^2]."""
    a, b, c = rng.uniform(0.03, 0.2, 3)
    rotation = pin.rpy.rpyToMatrix(*rng.uniform(-np.pi, np.pi, 3))
    moments = mass / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
    return rotation @ np.diag(moments) @ rotation.T


def random_link(rng) -> np.ndarray:
    """Give the dynamic parameters of a random physical link (a box, off-centre)."""
    mass = rng.uniform(0.5, 5.0)
    return pin.Inertia(mass, rng.uniform(-0.2, 0.2, 3),
                       box_tensor(rng, mass)).toDynamicParameters()


def spatial_urdf(dof: int, seed: int = 0) -> str:
    """Write a serial arm with axes cycling z, y, x, off-axis centres of mass, full tensors."""
    rng = np.random.default_rng(seed)
    parts = ['<?xml version="1.0"?>\n<robot name="spatial">', '  <link name="base_link"/>']
    parent = 'base_link'
    for k in range(dof):
        axis = ('0 0 1', '0 1 0', '1 0 0')[k % 3]
        mass = float(rng.uniform(0.6, 5.0))
        com = ' '.join(repr(float(x)) for x in rng.uniform(-0.05, 0.05, 3) + [0, 0, 0.1])
        tensor = box_tensor(rng, mass)
        moments = ' '.join(f'i{name}="{float(tensor[i, j])!r}"' for name, (i, j) in (
            ('xx', (0, 0)), ('xy', (0, 1)), ('xz', (0, 2)), ('yy', (1, 1)), ('yz', (1, 2)),
            ('zz', (2, 2))))
        offset = '0 0 0.05' if k == 0 else '0.02 -0.01 0.2'
        parts.append(
            f'  <joint name="joint_{k + 1}" type="revolute">\n'
            f'    <parent link="{parent}"/><child link="link_{k + 1}"/>\n'
            f'    <origin xyz="{offset}" rpy="0.1 -0.2 0.3"/><axis xyz="{axis}"/>\n'
            f'    <limit lower="-3" upper="3" effort="50" velocity="5"/>\n'
            f'  </joint>\n'
            f'  <link name="link_{k + 1}"><inertial>\n'
            f'    <origin xyz="{com}" rpy="0 0 0"/><mass value="{mass!r}"/>\n'
            f'    <inertia {moments}/>\n'
            f'  </inertial></link>')
        parent = f'link_{k + 1}'
    parts.append('</robot>\n')
    return '\n'.join(parts)


def with_slide(urdf: str) -> str:
    """Append a prismatic joint along the last link's z: its link's mass is a base parameter."""
    return urdf.replace('</robot>', f"""  <joint name="slide" type="prismatic">
    <parent link="link_{urdf.count('<joint ')}"/><child link="slider"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.1" upper="0.1" effort="50" velocity="1"/>
  </joint>
  <link name="slider"><inertial><origin xyz="0.01 0 0.02" rpy="0 0 0"/><mass value="0.8"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
</robot>""")


@pytest.fixture(scope='module')
def spatial():
    """Give a 4-joint spatial arm: its model, base set, true parameters and scales."""
    model = pin.buildModelFromXML(spatial_urdf(4))
    return model, base_parameters(model), link_parameters(model), link_scales(model)


@pytest.fixture(scope='module')
def planar():
    """Give the unequal 2-joint planar arm: its model, base set, parameters and scales."""
    model = build_model(load_arm(find_config('arm_2dof_unequal')))
    return (model, base_parameters(model, planar=True), link_parameters(model),
            link_scales(model))


def relative_miss(base, theta, theta_b, scales):
    """Give each base parameter's miss relative to its scale."""
    return np.abs(base.of(theta) - theta_b) / (np.abs(base.projection) @ scales)


def test_pseudo_inertia_matches_pinocchio():
    """pseudo_inertia equals Pinocchio's PseudoInertia on random physical links."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        pi = random_link(rng)
        expected = pin.PseudoInertia.FromDynamicParameters(pi).toMatrix()
        np.testing.assert_allclose(pseudo_inertia(pi), expected, rtol=0, atol=1e-12)


def test_physical_and_massless_links_are_consistent():
    """Random physical links and an all-zero (massless) link pass the check."""
    rng = np.random.default_rng(1)
    theta = np.concatenate([random_link(rng) for _ in range(5)])
    assert is_physically_consistent(theta)
    assert is_physically_consistent(np.zeros(10))


def test_triangle_inequality_and_negative_mass_are_inconsistent():
    """A tensor breaking the triangle inequality, or a negative mass, fails the check."""
    triangle = pin.Inertia(1.0, np.zeros(3), np.diag([0.1, 0.01, 0.01])).toDynamicParameters()
    assert not is_physically_consistent(triangle)
    negative = random_link(np.random.default_rng(2))
    negative[0] = -negative[0]
    assert not is_physically_consistent(negative)


def test_consistent_set_comes_back_unchanged(spatial):
    """A physical set with its own base parameters is returned as is, status consistent."""
    _, base, theta, scales = spatial
    report = physically_consistent(base, base.of(theta), theta, scales=scales)
    assert isinstance(report, ConsistencyReport)
    assert report.status == 'consistent'
    np.testing.assert_array_equal(report.theta, theta)
    assert report.base_residual == 0.0
    assert np.all(report.min_eigenvalue > 0.0)


def test_nonphysical_realisation_is_projected(planar):
    """Base parameters whose least-norm realisation is not physical get a physical set."""
    _, base, theta, scales = planar
    theta_b = base.of(theta)
    # Moving the forearm's centre of mass across it needs a thickness the bar does not have.
    theta_b[base.names.index('MXR_2')] += 0.01
    assert not is_physical_model(nearest_parameters(base, theta_b, theta, scales))
    report = physically_consistent(base, theta_b, theta, scales=scales)
    assert report.status == 'projected'
    assert is_physical_model(report.theta)
    assert report.base_residual < 1e-6
    assert relative_miss(base, report.theta, theta_b, scales).max() < 1e-6


def test_nonphysical_prior_is_projected(spatial):
    """A prior with a negative inertia eigenvalue is made physical, base parameters kept."""
    _, base, theta, scales = spatial
    prior = theta.copy()
    prior[14] -= 2.0 * abs(prior[14]) + 0.05
    assert not is_physical_model(prior)
    theta_b = base.of(theta)
    report = physically_consistent(base, theta_b, prior, scales=scales)
    assert report.status == 'projected'
    assert is_physical_model(report.theta)
    assert np.all(report.min_eigenvalue > 0.0)
    assert relative_miss(base, report.theta, theta_b, scales).max() < 1e-6


def test_undetermined_base_parameters_stay_at_prior(spatial):
    """Undetermined base parameters keep the prior's values when that is physical."""
    _, base, theta, scales = spatial
    determined = np.arange(len(base.names)) % 2 == 0
    theta_b = base.of(theta) * (1.0 + 0.01 * np.random.default_rng(0).standard_normal(
        len(base.names)))
    theta_b[~determined] = np.nan
    report = physically_consistent(base, theta_b, theta, determined=determined, scales=scales)
    assert report.status == 'projected'
    assert is_physical_model(report.theta)
    target = np.where(determined, theta_b, base.of(theta))
    assert relative_miss(base, report.theta, target, scales).max() < 1e-6


def test_infeasible_target_is_reported_not_raised(planar):
    """A negative moment of inertia of the last link gives a 'projected' report with a miss."""
    _, base, theta, scales = planar
    theta_b = base.of(theta)
    theta_b[base.names.index('ZZR_2')] = -0.01
    report = physically_consistent(base, theta_b, theta, scales=scales)
    assert report.status == 'projected'
    assert report.base_residual > 1e-2
    assert 'ZZR_2' in report.message and '\n' not in report.message
    assert is_physical_model(report.theta)


def test_negative_mass_target_is_reported_not_raised():
    """A negative mass of a link whose mass is a base parameter gives a 'projected' report."""
    model = pin.buildModelFromXML(with_slide(spatial_urdf(2)))
    base, theta, scales = base_parameters(model), link_parameters(model), link_scales(model)
    assert base.names[-1] == 'M_3'
    theta_b = base.of(theta)
    theta_b[-1] = -0.5
    report = physically_consistent(base, theta_b, theta, scales=scales)
    assert report.status == 'projected'
    assert report.base_residual > 0.1
    assert 'M_3' in report.message
    assert is_physical_model(report.theta) and report.theta[20] > 0.0


def test_projection_keeps_a_mass_margin(planar):
    """A projected link's mass is at least the margin times its scale."""
    _, base, theta, scales = planar
    prior = theta.copy()
    prior[10] = -0.3
    report = physically_consistent(base, base.of(theta), prior, scales=scales, margin=1e-3)
    assert report.status == 'projected'
    assert report.theta[10] >= 1e-3 * scales[10] * (1.0 - 1e-6)


def test_seven_links_are_projected(spatial):
    """A noisy base set of a 7-joint spatial arm gives a physical link set."""
    model = pin.buildModelFromXML(spatial_urdf(7, seed=1))
    base, theta, scales = base_parameters(model), link_parameters(model), link_scales(model)
    theta_b = base.of(theta) * (1.0 + 0.01 * np.random.default_rng(0).standard_normal(
        len(base.names)))
    report = physically_consistent(base, theta_b, theta, scales=scales)
    assert report.status == 'projected'
    assert is_physical_model(report.theta)
    assert report.min_eigenvalue.shape == (7,)


def test_report_is_read_only(spatial):
    """The report's arrays cannot be written to."""
    _, base, theta, scales = spatial
    report = physically_consistent(base, base.of(theta), theta, scales=scales)
    with pytest.raises(ValueError):
        report.theta[0] = 1.0
    with pytest.raises(ValueError):
        report.min_eigenvalue[0] = 1.0


def test_bad_input_raises(spatial):
    """Wrong shapes, non-finite values, index lists and bad scales raise NatoscError."""
    _, base, theta, scales = spatial
    theta_b = base.of(theta)
    nb = len(base.names)
    with pytest.raises(NatoscError):
        pseudo_inertia(np.ones(9))
    with pytest.raises(NatoscError):
        is_physically_consistent(np.ones(15))
    with pytest.raises(NatoscError):
        is_physically_consistent(np.full(10, np.nan))
    with pytest.raises(NatoscError):
        physically_consistent(base, theta_b, theta[:-1])
    with pytest.raises(NatoscError):
        physically_consistent(base, theta_b[:-1], theta)
    with pytest.raises(NatoscError):
        physically_consistent(base, np.full(nb, np.nan), theta)
    with pytest.raises(NatoscError):
        physically_consistent(base, theta_b, theta, determined=[0, 1])
    with pytest.raises(NatoscError):
        physically_consistent(base, theta_b, theta, scales=-scales)
    with pytest.raises(NatoscError):
        physically_consistent(base, theta_b, theta, margin=-1.0)
    with pytest.raises(NatoscError):
        physically_consistent(object(), theta_b, theta)
    with pytest.raises(NatoscError):
        pseudo_inertia(['a'] * 10)


def test_a_negative_armature_is_not_physical_and_is_projected_to_zero(planar):
    """An armature below 0 fails the check; the projection brings it to 0, links kept."""
    model, _, theta, scales = planar
    base = base_parameters(model, planar=True, armature=True)
    theta_b = base.of(theta)
    theta_b[base.names.index('IA_2')] = -0.01
    assert not is_physical_model(nearest_parameters(base, theta_b, theta, scales))
    report = physically_consistent(base, theta_b, theta, scales=scales)
    assert is_physical_model(report.theta)
    assert report.theta[-1] >= 0.0 and report.theta[-1] < 1e-6
    assert 'IA_2' in report.message


def test_a_model_set_must_have_11_values_per_joint():
    """A links-only set (10 per joint) is refused by the model check."""
    with pytest.raises(NatoscError, match='11 values per joint'):
        is_physical_model(np.ones(20))


def test_an_armature_projected_to_zero_is_not_left_below_it(spatial):
    """The solver's round-off under armature >= 0 comes back as exactly 0, never below."""
    model, _, theta, scales = spatial
    base = base_parameters(model, armature=True)
    theta_b = base.of(theta) * (1.0 + 0.01 * np.random.default_rng(3).standard_normal(
        len(base.names)))
    for j, name in enumerate(base.names):
        if name.startswith('IA_'):
            theta_b[j] = -1e-9
    report = physically_consistent(base, theta_b, theta, scales=scales)
    assert np.all(report.theta[10 * model.nv:] >= 0.0)
