"""The off-axis planar arms, the Panda and the iiwa: their files, their truth and the metrics."""

from importlib import metadata
from pathlib import Path
import re
import subprocess
import sys
import xml.etree.ElementTree as ET

from natosc_ros.core import load_arm
from natosc_ros.core.dynamics.model import build_model, link_parameters
from natosc_ros.core.identification.metrics import pose_errors, PoseErrors, sample_poses
import numpy as np
import pinocchio as pin
import pytest
from sim_node.world import ArmWorld

ROOT = Path(__file__).resolve().parents[1]
# The source tree's files: an installed share/config holds the yaml files but not the URDFs.
CONFIG = ROOT / 'config'
PAIRS = ['arm_2dof_offaxis', 'arm_3dof_offaxis', 'panda', 'iiwa']
PLANAR = ['arm_2dof_offaxis', 'arm_3dof_offaxis']
DOF = {'arm_2dof_offaxis': 2, 'arm_3dof_offaxis': 3, 'panda': 7, 'iiwa': 7}
URDFS = ['panda.urdf', 'panda_prior.urdf', 'iiwa.urdf', 'iiwa_prior.urdf']
ERD_PANDA = 'cmeel.prefix/share/example-robot-data/robots/panda_description/urdf/panda.urdf'


def arm(name):
    return load_arm(CONFIG / f'{name}.yaml')


def model(name):
    return build_model(arm(name))


def mass_matrix(m, data, q):
    upper = pin.crba(m, data, q)
    return np.triu(upper) + np.triu(upper, 1).T


def urdf_inertials(name):
    """Per URDF link with mass: (mass [kg], com [m], inertia about the com [kg.m^2])."""
    result = {}
    for link in ET.parse(CONFIG / name).getroot().iter('link'):
        inertial = link.find('inertial')
        mass = float(inertial.find('mass').get('value'))
        if mass <= 0.0:
            continue
        i = {k: float(v) for k, v in inertial.find('inertia').attrib.items()}
        tensor = np.array([[i['ixx'], i['ixy'], i['ixz']], [i['ixy'], i['iyy'], i['iyz']],
                           [i['ixz'], i['iyz'], i['izz']]])
        com = np.array([float(x) for x in inertial.find('origin').get('xyz').split()])
        result[link.get('name')] = (mass, com, tensor)
    return result


def erd_panda_path():
    try:
        path = Path(metadata.distribution('example-robot-data').locate_file(ERD_PANDA))
    except metadata.PackageNotFoundError:
        path = None
    if path is None or not path.is_file():
        pytest.skip('example-robot-data is not installed')
    return path


@pytest.mark.parametrize('name', PAIRS + [f'{p}_prior' for p in PAIRS])
def test_arm_file_loads(name):
    """Every new arm file loads, with its joints and finite positive effort limits."""
    loaded = arm(name)
    assert loaded.dof == DOF[name.replace('_prior', '')]
    assert np.all(np.isfinite(loaded.effort_limits)) and np.all(loaded.effort_limits > 0.0)


@pytest.mark.parametrize('name', PAIRS)
def test_truth_and_prior_share_joints_limits_and_kinematics(name):
    """Truth and prior have the same joints, limits, joint placements and frames."""
    truth, prior = arm(name), arm(f'{name}_prior')
    mt, mp = build_model(truth), build_model(prior)
    assert truth.joint_names == prior.joint_names
    np.testing.assert_array_equal(truth.effort_limits, prior.effort_limits)
    np.testing.assert_array_equal(mt.lowerPositionLimit, mp.lowerPositionLimit)
    np.testing.assert_array_equal(mt.upperPositionLimit, mp.upperPositionLimit)
    assert [j.shortname() for j in mt.joints] == [j.shortname() for j in mp.joints]
    for a, b in zip(mt.jointPlacements, mp.jointPlacements):
        assert a.isApprox(b, 1e-12)
    assert [f.name for f in mt.frames] == [f.name for f in mp.frames]
    for a, b in zip(mt.frames, mp.frames):
        assert a.placement.isApprox(b.placement, 1e-12)


def test_iiwa_effort_limits_are_the_rated_ones():
    """The iiwa files replace the URDF's 300 N.m everywhere by the rated joint torques."""
    for name in ('iiwa', 'iiwa_prior'):
        np.testing.assert_array_equal(arm(name).effort_limits,
                                      [320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0])


@pytest.mark.parametrize('name', PLANAR)
def test_planar_truth_has_centres_of_mass_2_to_4_cm_across_with_both_signs(name):
    """The off-axis truth puts every centre of mass 2-4 cm across its link, on both sides."""
    across = np.array([link.com[1] for link in arm(name).links])
    assert np.all((np.abs(across) >= 0.02) & (np.abs(across) <= 0.04))
    assert across.min() < 0.0 < across.max()


@pytest.mark.parametrize('name', PLANAR)
def test_planar_prior_is_on_the_links_with_masses_10_to_20_percent_off(name):
    """The planar prior has across = 0, masses 10-20 % off and along-offsets at most 2 cm off."""
    truth, prior = arm(name).links, arm(f'{name}_prior').links
    for t, p in zip(truth, prior):
        assert p.com[1] == 0.0 and p.length == t.length
        assert 0.10 <= abs(p.mass / t.mass - 1.0) <= 0.20
        assert 0.0 < abs(p.com[0] - t.com[0]) <= 0.02


def test_panda_prior_is_15_percent_heavier_with_centres_1_to_2_cm_off():
    """Every massive Panda link of the prior is 15 % heavier, its com 1-2 cm off, I x 1.15."""
    truth, prior = urdf_inertials('panda.urdf'), urdf_inertials('panda_prior.urdf')
    assert truth.keys() == prior.keys() and len(truth) == 11
    for link, (mass, com, tensor) in truth.items():
        p_mass, p_com, p_tensor = prior[link]
        assert p_mass == pytest.approx(1.15 * mass, rel=1e-9)
        assert 0.01 - 1e-9 <= np.linalg.norm(p_com - com) <= 0.02 + 1e-9
        np.testing.assert_allclose(p_tensor, 1.15 * tensor, rtol=1e-9, atol=1e-15)


def test_iiwa_truth_is_10_to_20_percent_off_the_prior():
    """Every iiwa link of the truth is 10-20 % heavier, its com and moments 10-20 % off."""
    truth, prior = urdf_inertials('iiwa.urdf'), urdf_inertials('iiwa_prior.urdf')
    assert truth.keys() == prior.keys() and len(truth) == 7
    margin = 1e-6
    for link, (mass, com, tensor) in truth.items():
        p_mass, p_com, p_tensor = prior[link]
        assert 0.10 - margin <= mass / p_mass - 1.0 <= 0.20 + margin
        shift = np.linalg.norm(com - p_com) / np.linalg.norm(p_com)
        assert 0.10 - margin <= shift <= 0.20 + margin
        # The prior's tensors are diagonal, so the truth's diagonal holds its moments.
        ratios = np.abs(np.diag(tensor) / np.diag(p_tensor) - 1.0)
        assert np.all((ratios >= 0.10 - margin) & (ratios <= 0.20 + margin))


@pytest.mark.parametrize('urdf', URDFS)
def test_every_link_is_physical(urdf):
    """Every massive link has a positive definite inertia within the triangle inequality."""
    for mass, _, tensor in urdf_inertials(urdf).values():
        moments = np.linalg.eigvalsh(tensor)
        assert mass > 0.0 and moments.min() > 0.0
        assert moments.max() <= moments.sum() - moments.max()


@pytest.mark.parametrize('urdf', URDFS)
def test_urdf_has_no_geometry(urdf):
    """The committed URDFs carry no visual, collision or mesh: the repository needs no meshes."""
    text = (CONFIG / urdf).read_text()
    assert not re.search(r'<(visual|collision|mesh)\b', text)


@pytest.mark.parametrize('urdf', URDFS)
def test_pybullet_loads_urdf_without_warnings(urdf):
    """Each URDF loads in pybullet, which prints nothing but its build time."""
    code = ('import pybullet as p; c = p.connect(p.DIRECT); '
            f'p.loadURDF({str(CONFIG / urdf)!r}, useFixedBase=True, '
            'flags=p.URDF_USE_INERTIA_FROM_FILE)')
    run = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 0, run.stderr
    lines = [line for line in (run.stdout + run.stderr).splitlines()
             if line.strip() and not line.startswith('pybullet build time')]
    assert lines == []


@pytest.mark.parametrize('name', PAIRS)
def test_pybullet_holding_torque_equals_pinocchio_gravity(name):
    """The simulated truth's holding torque is Pinocchio's g(q) at 20 poses (1e-9 relative)."""
    truth = arm(name)
    m = build_model(truth)
    data = m.createData()
    with ArmWorld(truth) as world:
        for q in sample_poses(m, count=20, seed=7):
            expected = pin.computeGeneralizedGravity(m, data, q)
            np.testing.assert_allclose(world.holding_torque(q), expected, rtol=0,
                                       atol=1e-9 * np.linalg.norm(expected))


@pytest.mark.parametrize('name', PAIRS)
def test_pybullet_mass_matrix_equals_crba(name):
    """The simulated truth's mass matrix is Pinocchio's crba at 20 poses (1e-9 relative)."""
    truth = arm(name)
    m = build_model(truth)
    data = m.createData()
    with ArmWorld(truth) as world:
        for q in sample_poses(m, count=20, seed=8):
            expected = mass_matrix(m, data, q)
            np.testing.assert_allclose(world.mass_matrix(q), expected, rtol=0,
                                       atol=1e-9 * np.linalg.norm(expected))


def test_panda_equals_example_robot_data_with_fixed_fingers():
    """panda.urdf has the link parameters of example-robot-data's Panda, fingers fixed."""
    text = erd_panda_path().read_text()
    fixed = re.sub(r'(<joint name="panda_finger_joint\d" type=")prismatic', r'\1fixed', text)
    source = pin.buildModelFromXML(fixed)
    committed = model('panda')
    assert tuple(source.names) == tuple(committed.names)
    np.testing.assert_allclose(link_parameters(committed), link_parameters(source),
                               rtol=1e-12, atol=1e-15)


def test_committed_urdfs_are_the_generator_output(tmp_path):
    """scripts/make_arms.py writes exactly the committed URDFs."""
    erd_panda_path()
    run = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'make_arms.py'), '--out',
                          str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    for urdf in URDFS:
        assert (tmp_path / urdf).read_text() == (CONFIG / urdf).read_text(), urdf


@pytest.mark.parametrize('name', ['arm_3dof_offaxis', 'panda'])
def test_pose_errors_are_zero_for_equal_sets(name):
    """Two equal link parameter sets have no gravity and no mass matrix error."""
    m = model(name)
    theta = link_parameters(m)
    errors = pose_errors(m, theta, theta.copy(), count=50)
    assert errors == PoseErrors(0.0, 0.0, 0.0, 0.0, 50)


@pytest.mark.parametrize('name', ['arm_3dof_offaxis', 'panda', 'iiwa'])
def test_pose_errors_are_a_tenth_for_every_parameter_ten_percent_high(name):
    """All masses, first moments and inertias x 1.1 give gravity and mass matrix errors 0.1."""
    m = model(name)
    theta = link_parameters(m)
    errors = pose_errors(m, theta, 1.1 * theta, count=50)
    for value in (errors.gravity, errors.mass_matrix, errors.gravity_worst,
                  errors.mass_matrix_worst):
        assert value == pytest.approx(0.1, rel=1e-9)


def test_pose_errors_leave_the_model_unchanged():
    """pose_errors works on copies: the caller's model keeps its inertias."""
    m = model('panda')
    before = link_parameters(m)
    pose_errors(m, before, 1.2 * before, count=5)
    np.testing.assert_array_equal(link_parameters(m), before)


def test_pose_errors_summary_is_one_line():
    """The summary names both errors in percent and the pose count on one line."""
    text = str(PoseErrors(0.031, 0.02, 0.079, 0.05, 200))
    assert '\n' not in text
    assert text == ('gravity 3.1 % rms (7.9 % worst), mass matrix 2 % rms (5 % worst) '
                    'over 200 poses')


@pytest.mark.parametrize('name', ['arm_2dof_offaxis', 'panda', 'iiwa'])
def test_sample_poses_stay_within_the_limits_with_the_margin(name):
    """Poses lie within the limits clipped to +-pi, shrunk by 5 % of each range per side."""
    m = model(name)
    poses = sample_poses(m, count=500, seed=3, margin=0.05)
    lower = np.clip(m.lowerPositionLimit, -np.pi, np.pi)
    upper = np.clip(m.upperPositionLimit, -np.pi, np.pi)
    width = upper - lower
    assert poses.shape == (500, m.nq)
    assert np.all(poses >= lower + 0.05 * width) and np.all(poses <= upper - 0.05 * width)
    # Uniform over the range: 500 draws come within 2 % of each shrunk end.
    assert np.all(poses.min(axis=0) < lower + 0.07 * width)
    assert np.all(poses.max(axis=0) > upper - 0.07 * width)


def test_sample_poses_are_reproducible():
    """The same seed gives the same poses, another seed others."""
    m = model('iiwa')
    np.testing.assert_array_equal(sample_poses(m, seed=4), sample_poses(m, seed=4))
    assert not np.array_equal(sample_poses(m, seed=4), sample_poses(m, seed=5))
