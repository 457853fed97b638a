"""The arm description: paper arms, URDF arms, and a clear error for every bad file."""

import math
from pathlib import Path

from natosc_ros.core import ArmFileError, default_initial_positions, find_config, load_arm
import numpy as np
import pinocchio as pin
import pybullet_data
import pytest

GOOD_LINK = '{length: 0.25, mass: 1.0, effort_limit: 5.0}'


@pytest.mark.parametrize('dof', [1, 2, 3])
def test_paper_arms_are_bars_of_one_kilogram_and_quarter_metre(dof):
    """config/arm_Ndof.yaml hold the paper's arms: N bars of 1 kg, 0.25 m, dt 0.01 s."""
    arm = load_arm(find_config(f'arm_{dof}dof.yaml'))
    assert arm.dof == dof and arm.time_step == 0.01 and arm.gravity == 9.81
    for link in arm.links:
        assert (link.length, link.mass, link.com) == (0.25, 1.0, (0.125, 0.0))
        assert link.inertia_about_joint == pytest.approx(1.0 * 0.25 ** 2 / 3.0, rel=1e-12)


def test_generated_urdf_has_the_described_inertia():
    """The URDF a planar arm turns into carries its masses, centres of mass and inertias."""
    arm = load_arm(find_config('arm_2dof'))
    model = pin.buildModelFromXML(arm.urdf)
    for inertia, link in zip(model.inertias[1:], arm.links):
        assert inertia.mass == link.mass
        np.testing.assert_allclose(inertia.lever, [link.com[1], 0.0, link.com[0]])
        np.testing.assert_allclose(np.diag(inertia.inertia), link.inertia)
    np.testing.assert_allclose(model.jointPlacements[2].translation, [0.0, 0.0, 0.25])


def test_urdf_arm_takes_joints_and_limits_from_the_urdf(tmp_path):
    """An arm file naming a URDF (kuka_iiwa) gets its joint names and effort limits."""
    urdf = Path(pybullet_data.getDataPath()) / 'kuka_iiwa' / 'model.urdf'
    path = tmp_path / 'kuka.yaml'
    path.write_text(f'urdf: {urdf}\ntime_step: 0.001\n')
    arm = load_arm(path)
    assert arm.dof == 7 and arm.joint_names[0] == 'lbr_iiwa_joint_1'
    assert arm.urdf_path == str(urdf) and np.all(arm.effort_limits > 0.0)


def test_relative_urdf_resolves_against_the_arm_file(tmp_path):
    """A relative urdf path is read from the arm file's directory, not the cwd."""
    (tmp_path / 'robots').mkdir()
    (tmp_path / 'robots' / 'one.urdf').write_text(load_arm(find_config('arm_1dof')).urdf)
    (tmp_path / 'one.yaml').write_text('urdf: robots/one.urdf\n')
    assert load_arm(tmp_path / 'one.yaml').joint_names == ('joint_1',)


def test_effort_limits_are_read_only():
    """The arm's arrays cannot be changed by whoever holds it."""
    arm = load_arm(find_config('arm_1dof'))
    with pytest.raises(ValueError):
        arm.effort_limits[0] = 1e9


def test_optional_keys_override_the_slender_bar(tmp_path):
    """com, inertia (a scalar or three moments), names and gravity are taken as given."""
    path = tmp_path / 'custom.yaml'
    path.write_text(
        'gravity: 0.0\nlinks:\n'
        '  - {length: 0.3, mass: 2.0, com: [0.1, 0.02], inertia: 0.01, effort_limit: 5,'
        ' name: upper, joint: shoulder}\n'
        '  - {length: 0.2, mass: 1.0, inertia: [0.004, 0.003, 0.002], effort_limit: 5}\n')
    arm = load_arm(path)
    assert arm.joint_names == ('shoulder', 'joint_2') and arm.gravity == 0.0
    assert arm.links[0].inertia[1] == 0.01 and arm.links[0].com == (0.1, 0.02)
    assert arm.links[1].inertia == (0.004, 0.003, 0.002)


BAD_FILES = [
    ('', '', 'empty'),
    ('links: [', '', 'not valid YAML'),
    ('- 1\n- 2\n', '', 'expected a mapping'),
    ('name: x\n', '', 'exactly one of'),
    (f'links: [{GOOD_LINK}]\nurdf: x.urdf\n', '', 'exactly one of'),
    (f'links: [{GOOD_LINK}]\ncolour: red\n', 'colour', 'unknown key'),
    ('links: []\n', 'links', 'non-empty list'),
    ('links: {a: 1}\n', 'links', 'non-empty list'),
    ('links: [3]\n', r'links\[0\]', 'must be a mapping'),
    ('links: [{mass: 1.0, effort_limit: 5.0}]\n', r'links\[0\]\.length', 'missing'),
    ('links: [{length: 0.25, effort_limit: 5.0}]\n', r'links\[0\]\.mass', 'missing'),
    ('links: [{length: 0.25, mass: 1.0}]\n', r'links\[0\]\.effort_limit', 'missing'),
    ('links: [{length: 0.25, mass: -1.0, effort_limit: 5}]\n', r'links\[0\]\.mass', '> 0'),
    ('links: [{length: 0.25, mass: 0, effort_limit: 5}]\n', r'links\[0\]\.mass', '> 0'),
    ('links: [{length: .nan, mass: 1, effort_limit: 5}]\n', r'links\[0\]\.length', 'finite'),
    ('links: [{length: .inf, mass: 1, effort_limit: 5}]\n', r'links\[0\]\.length', 'finite'),
    ('links: [{length: "a", mass: 1, effort_limit: 5}]\n', r'links\[0\]\.length', 'a number'),
    ('links: [{length: true, mass: 1, effort_limit: 5}]\n', r'links\[0\]\.length', 'a number'),
    ('links: [{length: 1, mass: 1, effort_limit: -5}]\n', r'links\[0\]\.effort_limit', '> 0'),
    ('links: [{length: 1, mass: 1, effort_limit: 5, com: [1]}]\n', r'links\[0\]\.com',
     'list of 2'),
    ('links: [{length: 1, mass: 1, effort_limit: 5, com: [1, .nan]}]\n',
     r'links\[0\]\.com\[1\]', 'finite'),
    ('links: [{length: 1, mass: 1, effort_limit: 5, inertia: -0.1}]\n',
     r'links\[0\]\.inertia', '> 0'),
    ('links: [{length: 1, mass: 1, effort_limit: 5, inertia: [1, 1, 3]}]\n',
     r'links\[0\]\.inertia', 'triangle inequality'),
    ('links: [{length: 1, mass: 1, effort_limit: 5, inertia: [1, 0, 1]}]\n',
     r'links\[0\]\.inertia\[1\]', '> 0'),
    (f'links: [{GOOD_LINK}, {{length: 1, mass: 1, effort_limit: 5, name: link_1}}]\n',
     r'links\[1\]', 'used twice'),
    ('links: [{length: 1, mass: 1, effort_limit: 5, joint: "a b"}]\n',
     r'links\[0\]\.joint', 'plain name'),
    (f'time_step: 0\nlinks: [{GOOD_LINK}]\n', 'time_step', '> 0'),
    (f'time_step: 1.0\nlinks: [{GOOD_LINK}]\n', 'time_step', 'at most 0.1'),
    (f'gravity: -9.81\nlinks: [{GOOD_LINK}]\n', 'gravity', '>= 0'),
    (f'name: ""\nlinks: [{GOOD_LINK}]\n', 'name', 'non-empty string'),
    ('urdf: missing.urdf\n', 'urdf', 'cannot read'),
    ('urdf: 3\n', 'urdf', 'a path'),
    (f'links: [{GOOD_LINK}]\narmature: -0.1\n', 'armature', r'must be >= 0, got -0\.1'),
    (f'links: [{GOOD_LINK}, {GOOD_LINK}]\ndamping: [0.1, -0.2]\n', 'damping',
     r'must be >= 0, got \[0\.1, -0\.2\]'),
    (f'links: [{GOOD_LINK}]\nfrictionloss: .nan\n', 'frictionloss', 'finite'),
    (f'links: [{GOOD_LINK}, {GOOD_LINK}]\ntorque_offset: [0.1, .nan]\n',
     r'torque_offset\[1\]', 'finite'),
    (f'links: [{GOOD_LINK}]\narmature: [0.1, 0.1]\n', 'armature', 'list of 1 numbers'),
    (f'links: [{GOOD_LINK}]\ndamping: lots\n', 'damping', 'a number or a list'),
    (f'links: [{GOOD_LINK}]\nfrictionloss: [x]\n', r'frictionloss\[0\]', 'a number'),
]


@pytest.mark.parametrize('text, key, problem', BAD_FILES)
def test_bad_arm_file_names_file_key_and_problem(tmp_path, text, key, problem):
    """Every kind of bad arm file is refused with the file, the key and what is wrong."""
    path = tmp_path / 'arm.yaml'
    path.write_text(text)
    with pytest.raises(ArmFileError, match=rf'arm\.yaml: {key}{": " if key else ""}.*{problem}'):
        load_arm(path)


def test_missing_arm_file_is_a_clear_error(tmp_path):
    """A file that does not exist is named, with where it was looked for and the arms shipped."""
    with pytest.raises(ArmFileError, match='nope.yaml: no such file') as error:
        load_arm(tmp_path / 'nope.yaml')
    assert 'config' in str(error.value)
    assert 'arm_2dof_unequal' in str(error.value) and 'panda' in str(error.value)


def test_urdf_that_is_not_xml_is_refused(tmp_path):
    """A URDF file with garbage in it is refused, naming the urdf key."""
    (tmp_path / 'bad.urdf').write_text('<robot name="x"><link')
    (tmp_path / 'arm.yaml').write_text('urdf: bad.urdf\n')
    with pytest.raises(ArmFileError, match='urdf: .*not a valid URDF'):
        load_arm(tmp_path / 'arm.yaml')


def test_find_config_accepts_a_bare_name():
    """'arm_3dof' and 'arm_3dof.yaml' both find the installed or source config file."""
    assert find_config('arm_3dof') == find_config('arm_3dof.yaml')
    assert find_config('arm_3dof').is_file()


def test_default_displacement_alternates_fifteen_degrees():
    """The paper's initial displacement: +15, -15, +15 deg on consecutive joints."""
    np.testing.assert_allclose(default_initial_positions(3),
                               [math.radians(15), -math.radians(15), math.radians(15)])


def test_every_problem_of_a_file_is_reported_at_once(tmp_path):
    """A file with several mistakes names each, not only the first."""
    path = tmp_path / 'arm.yaml'
    path.write_text('time_step: 0\ncolour: red\nlinks:\n'
                    '  - {length: 0.25, mass: -1.0, effort_limit: 5}\n'
                    '  - {length: .nan, mass: 1.0}\n')
    with pytest.raises(ArmFileError) as error:
        load_arm(path)
    message = str(error.value)
    for part in ('colour: unknown key', 'time_step: must be > 0', 'links[0].mass: must be > 0',
                 'links[1].length: must be finite', 'links[1].effort_limit: missing'):
        assert part in message, part


def test_drive_keys_default_to_zero_on_every_joint():
    """An arm file without armature, damping, frictionloss or torque_offset has zeros."""
    arm = load_arm(find_config('arm_2dof'))
    for key in ('armature', 'damping', 'frictionloss', 'torque_offset'):
        np.testing.assert_array_equal(getattr(arm, key), [0.0, 0.0])
        assert not getattr(arm, key).flags.writeable, key


def test_drive_keys_take_one_number_or_one_per_joint(tmp_path):
    """A drive key's single number applies to every joint; a list gives each its own."""
    path = tmp_path / 'arm.yaml'
    path.write_text(f'links: [{GOOD_LINK}, {GOOD_LINK}]\narmature: 0.1\ndamping: [0.2, 0.3]\n'
                    'frictionloss: 0\ntorque_offset: [-0.5, 0.25]\n')
    arm = load_arm(path)
    np.testing.assert_array_equal(arm.armature, [0.1, 0.1])
    np.testing.assert_array_equal(arm.damping, [0.2, 0.3])
    np.testing.assert_array_equal(arm.frictionloss, [0.0, 0.0])
    np.testing.assert_array_equal(arm.torque_offset, [-0.5, 0.25])


def test_urdf_arm_reads_the_drive_keys(tmp_path):
    """A URDF arm takes the drive keys too, one value per URDF joint."""
    urdf = Path(find_config('panda')).parent / 'panda.urdf'
    path = tmp_path / 'panda.yaml'
    path.write_text(f'urdf: {urdf}\narmature: 0.1\ntorque_offset: [0, 0, 0, 0, 0, 0, 0.3]\n')
    arm = load_arm(path)
    np.testing.assert_array_equal(arm.armature, [0.1] * 7)
    np.testing.assert_array_equal(arm.torque_offset, [0.0] * 6 + [0.3])
    with pytest.raises(ArmFileError, match=r'panda\.yaml: damping: must be a list of 7'):
        path.write_text(f'urdf: {urdf}\ndamping: [1, 2]\n')
        load_arm(path)
