"""The identified URDF: Pinocchio and pybullet read back exactly the identified parameters."""

from pathlib import Path
import re
import sysconfig
import xml.etree.ElementTree as ET

from natosc_ros.core import find_config, load_arm, NatoscError
from natosc_ros.core.dynamics.model import build_model, link_parameters, set_link_parameters
from natosc_ros.core.identification.urdf_export import identified_urdf
import numpy as np
import pinocchio as pin
import pybullet
import pytest

# example-robot-data comes with some Pinocchio wheels, but the package does not need it.
PANDA = (Path(sysconfig.get_paths()['purelib']) / 'cmeel.prefix' / 'share'
         / 'example-robot-data' / 'robots' / 'panda_description' / 'urdf' / 'panda.urdf')

# Three revolute joints with non-parallel axes, off-axis centres of mass, a tool fixed to the
# last link with its own mass and a rotated inertial frame, a frame without an inertial fixed
# to the tool, and a plate fixed to the base (which must stay as it is).
TOOL_ARM = """<?xml version="1.0"?>
<robot name="tool_arm">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <joint name="plate_joint" type="fixed">
    <parent link="base_link"/>
    <child link="plate"/>
    <origin xyz="0 0 0.02" rpy="0 0 0.3"/>
  </joint>
  <link name="plate">
    <inertial>
      <origin xyz="0.01 0 0" rpy="0.2 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.0025"/>
    </inertial>
  </link>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="20.0" velocity="2.0"/>
  </joint>
  <link name="link_1">
    <visual>
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.25"/></geometry>
    </visual>
    <inertial>
      <origin xyz="0.02 -0.01 0.12" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.006" ixy="0.0002" ixz="-0.0003" iyy="0.0065" iyz="0.0001" izz="0.001"/>
    </inertial>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0.03 0.25" rpy="0.2 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" effort="20.0" velocity="2.0"/>
  </joint>
  <link name="link_2">
    <inertial>
      <origin xyz="0.15 0.02 -0.01" rpy="0.1 0.2 0.3"/>
      <mass value="0.9"/>
      <inertia ixx="0.0008" ixy="0" ixz="0" iyy="0.007" iyz="0" izz="0.0072"/>
    </inertial>
  </link>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0.6 0 0.8"/>
    <limit lower="-3.0" upper="3.0" effort="10.0" velocity="2.0"/>
  </joint>
  <link name="link_3">
    <collision>
      <geometry><cylinder radius="0.02" length="0.16"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.08 0.01 0.02" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0011" iyz="0" izz="0.0011"/>
    </inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="link_3"/>
    <child link="tool"/>
    <origin xyz="0.16 0 0.01" rpy="0.3 -0.4 0.5"/>
  </joint>
  <link name="tool">
    <inertial>
      <origin xyz="0.03 0.01 -0.02" rpy="0.4 0.1 -0.6"/>
      <mass value="0.3"/>
      <inertia ixx="0.0003" ixy="0.00002" ixz="0.00001" iyy="0.0002" iyz="-0.00003"
               izz="0.00025"/>
    </inertial>
  </link>
  <joint name="tcp_joint" type="fixed">
    <parent link="tool"/>
    <child link="tcp"/>
    <origin xyz="0.05 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tcp"/>
</robot>
"""

# Per arm: links fixed to a moving link (zero inertial) and links before the first joint.
MERGED = {'planar': (), 'tool': ('tool', 'tcp'),
          'panda': ('panda_link8', 'panda_hand', 'panda_hand_tcp', 'panda_leftfinger',
                    'panda_rightfinger')}
BASE = {'planar': ('base_link',), 'tool': ('base_link', 'plate'), 'panda': ('panda_link0',)}


def planar_arm(tmp_path):
    return load_arm(find_config('arm_2dof_unequal'))


def tool_arm(tmp_path):
    (tmp_path / 'tool_arm.urdf').write_text(TOOL_ARM)
    (tmp_path / 'tool_arm.yaml').write_text('urdf: tool_arm.urdf\n')
    return load_arm(tmp_path / 'tool_arm.yaml')


def panda_arm(tmp_path):
    if not PANDA.is_file():
        pytest.skip(f'example-robot-data is not installed ({PANDA} is absent)')
    text = PANDA.read_text()
    for joint in ('panda_finger_joint1', 'panda_finger_joint2'):
        text, count = re.subn(f'(<joint name="{joint}" )type="prismatic"', r'\1type="fixed"',
                              text)
        assert count == 1, joint
    (tmp_path / 'panda.urdf').write_text(text)
    (tmp_path / 'panda.yaml').write_text('urdf: panda.urdf\n')
    return load_arm(tmp_path / 'panda.yaml')


ARMS = {'planar': planar_arm, 'tool': tool_arm, 'panda': panda_arm}


@pytest.fixture(params=sorted(ARMS))
def kind(request):
    """Name the arm under test."""
    return request.param


@pytest.fixture
def arm(kind, tmp_path):
    """Load the arm under test."""
    return ARMS[kind](tmp_path)


def changed_parameters(arm, seed=0):
    """Give physically valid parameters unlike the URDF's: heavier, moved, turned links."""
    rng = np.random.default_rng(seed)
    links = []
    for pi in link_parameters(build_model(arm))[:10 * arm.dof].reshape(-1, 10):
        prior = pin.Inertia.FromDynamicParameters(pi)
        turn = pin.rpy.rpyToMatrix(*rng.uniform(-0.5, 0.5, 3))
        inertia = 1.2 * turn @ prior.inertia @ turn.T
        com = prior.lever + rng.uniform(-0.02, 0.02, 3)
        links.append(pin.Inertia(1.1 * prior.mass, com, inertia).toDynamicParameters())
    # No armature: a URDF has none to write.
    return np.concatenate(links + [np.zeros(arm.dof)])


def written_model(arm, theta):
    model = pin.buildModelFromXML(identified_urdf(arm, theta))
    model.gravity.linear = np.array([0.0, 0.0, -arm.gravity])
    return model


def model_with(arm, theta):
    model = build_model(arm)
    set_link_parameters(model, theta)
    return model


def random_poses(arm, count=10, seed=1):
    return np.random.default_rng(seed).uniform(-1.5, 1.5, size=(count, arm.dof))


def inertials(urdf):
    root = ET.fromstring(urdf.encode())
    return {link.get('name'): link.find('inertial') for link in root.findall('link')}


class Bullet:
    """The written URDF loaded in pybullet, answering in the arm's joint order."""

    def __init__(self, arm, urdf, tmp_path):
        self.arm = arm
        path = tmp_path / 'identified.urdf'
        path.write_text(without_meshes(urdf))
        self.client = pybullet.connect(pybullet.DIRECT)
        pybullet.setGravity(0.0, 0.0, -arm.gravity, physicsClientId=self.client)
        self.body = pybullet.loadURDF(str(path), useFixedBase=True,
                                      flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
                                      physicsClientId=self.client)
        infos = [pybullet.getJointInfo(self.body, i, physicsClientId=self.client)
                 for i in range(pybullet.getNumJoints(self.body, physicsClientId=self.client))]
        # pybullet's vectors hold every non-fixed joint, in its own joint order.
        self.names = [info[1].decode() for info in infos if info[2] != pybullet.JOINT_FIXED]
        self.order = [self.names.index(name) for name in arm.joint_names]

    def close(self):
        pybullet.disconnect(self.client)

    def positions(self, q):
        by_name = dict(zip(self.arm.joint_names, q))
        return [float(by_name.get(name, 0.0)) for name in self.names]

    def gravity(self, q):
        zeros = [0.0] * len(self.names)
        tau = pybullet.calculateInverseDynamics(self.body, self.positions(q), zeros, zeros,
                                                physicsClientId=self.client)
        return np.array(tau)[self.order]

    def mass_matrix(self, q):
        matrix = np.array(pybullet.calculateMassMatrix(self.body, self.positions(q),
                                                       physicsClientId=self.client))
        return matrix[np.ix_(self.order, self.order)]


@pytest.fixture
def bullet(arm, tmp_path):
    """Load the URDF written with the changed parameters in pybullet."""
    world = Bullet(arm, identified_urdf(arm, changed_parameters(arm)), tmp_path)
    yield world
    world.close()


def without_meshes(urdf):
    # pybullet fails to load a URDF whose package:// meshes it cannot find; inertias come
    # from the file, so the geometry does not matter here.
    if 'package://' not in urdf:
        return urdf
    root = ET.fromstring(urdf.encode())
    for link in root.findall('link'):
        for element in link.findall('visual') + link.findall('collision'):
            if element.find('geometry/mesh') is not None:
                link.remove(element)
    return ET.tostring(root, encoding='unicode')


def test_changed_parameters_differ_from_the_urdf(arm):
    """The test parameters are not the URDF's, so reading back the URDF's would fail."""
    prior = link_parameters(build_model(arm))
    theta = changed_parameters(arm)
    masses = slice(0, 10 * arm.dof, 10)
    assert np.all(np.abs(theta[masses] - prior[masses]) > 1e-3)
    assert np.abs(theta - prior).max() > 1e-3


def test_pinocchio_reads_back_the_parameters(arm):
    """Pinocchio's link parameters of the written URDF are the identified ones."""
    theta = changed_parameters(arm)
    np.testing.assert_allclose(link_parameters(written_model(arm, theta)), theta,
                               rtol=1e-9, atol=1e-12)


def test_urdf_parameters_written_back_are_unchanged(arm):
    """Writing the URDF's own parameters gives a URDF with the same parameters."""
    prior = link_parameters(build_model(arm))
    np.testing.assert_allclose(link_parameters(written_model(arm, prior)), prior,
                               rtol=1e-9, atol=1e-12)


def test_gravity_torques_equal_the_model_with_the_parameters(arm):
    """Pinocchio's g(q) on the written URDF is the original model's with theta set."""
    theta = changed_parameters(arm)
    written, expected = written_model(arm, theta), model_with(arm, theta)
    written_data, expected_data = written.createData(), expected.createData()
    for q in random_poses(arm):
        np.testing.assert_allclose(
            pin.computeGeneralizedGravity(written, written_data, q),
            pin.computeGeneralizedGravity(expected, expected_data, q), rtol=1e-9, atol=1e-9)


def test_mass_matrices_equal_the_model_with_the_parameters(arm):
    """Pinocchio's A(q) on the written URDF is the original model's with theta set."""
    theta = changed_parameters(arm)
    written, expected = written_model(arm, theta), model_with(arm, theta)
    written_data, expected_data = written.createData(), expected.createData()
    for q in random_poses(arm):
        np.testing.assert_allclose(pin.crba(written, written_data, q),
                                   pin.crba(expected, expected_data, q), rtol=1e-9, atol=1e-9)


def test_pybullet_gravity_torque_equals_pinocchio(arm, bullet):
    """At rest, pybullet's inverse dynamics on the written URDF is Pinocchio's g(q) with theta."""
    expected = model_with(arm, changed_parameters(arm))
    data = expected.createData()
    for q in random_poses(arm):
        tau = pin.computeGeneralizedGravity(expected, data, q)
        np.testing.assert_allclose(bullet.gravity(q), tau, rtol=1e-6,
                                   atol=1e-6 * np.abs(tau).max())


def test_pybullet_mass_matrix_equals_pinocchio(arm, bullet):
    """The mass matrix pybullet finds on the written URDF is Pinocchio's A(q) with theta."""
    expected = model_with(arm, changed_parameters(arm))
    data = expected.createData()
    for q in random_poses(arm):
        upper = pin.crba(expected, data, q)
        matrix = np.triu(upper) + np.triu(upper, 1).T
        np.testing.assert_allclose(bullet.mass_matrix(q), matrix, rtol=1e-6,
                                   atol=1e-6 * np.abs(matrix).max())


def test_links_fixed_to_a_moving_link_hold_zero(arm, kind):
    """Every link merged into a moving body gets mass 0, inertia 0 and a zero origin."""
    written = inertials(identified_urdf(arm, changed_parameters(arm)))
    for name in MERGED[kind]:
        inertial = written[name]
        assert inertial is not None, name
        assert float(inertial.find('mass').get('value')) == 0.0, name
        assert [float(value) for value in inertial.find('inertia').attrib.values()] == [0.0] * 6
        origin = inertial.find('origin')
        assert origin.get('xyz') == origin.get('rpy') == '0.0 0.0 0.0', name


def test_moving_links_hold_the_whole_body_without_rotation(arm):
    """The child link of each joint gets theta's mass and centre of mass, with rpy 0."""
    theta = changed_parameters(arm)
    written = inertials(identified_urdf(arm, theta))
    children = {joint.get('name'): joint.find('child').get('link')
                for joint in ET.fromstring(arm.urdf.encode()).findall('joint')}
    for k, name in enumerate(arm.joint_names):
        body = pin.Inertia.FromDynamicParameters(theta[10 * k:10 * (k + 1)])
        inertial = written[children[name]]
        assert float(inertial.find('mass').get('value')) == pytest.approx(body.mass, rel=1e-12)
        xyz = [float(value) for value in inertial.find('origin').get('xyz').split()]
        np.testing.assert_allclose(xyz, body.lever, rtol=1e-12, atol=1e-15)
        assert inertial.find('origin').get('rpy') == '0.0 0.0 0.0'


def test_links_before_the_first_joint_stay_untouched(arm, kind):
    """The base and the links fixed to it keep their inertials exactly."""
    original = inertials(arm.urdf)
    written = inertials(identified_urdf(arm, changed_parameters(arm)))
    for name in BASE[kind]:
        assert ET.tostring(written[name]) == ET.tostring(original[name]), name


def test_only_the_inertials_change(arm):
    """Outside the inertials and the added comment the text is the original byte for byte."""
    written = identified_urdf(arm, changed_parameters(arm))

    def rest(text):
        text = re.sub(r'\n\s*<inertial>.*?</inertial>', '', text, flags=re.DOTALL)
        text = re.sub(r'\n<!-- Inertials identified by natosc_ros.*?-->', '', text)
        # A link written as <link .../> opens up to hold its new inertial.
        return re.sub(r'<link ([^>]*)>\s*</link>', r'<link \1/>', text)

    assert rest(written) == rest(arm.urdf)
    assert written.count('<inertial>') >= arm.dof


def test_comment_names_natosc_ros_and_the_arm(arm):
    """A comment before the robot says the inertials are natosc_ros's and for which arm."""
    written = identified_urdf(arm, changed_parameters(arm))
    head = written[:written.index('<robot')]
    comment = re.search(r'<!--(.*?)-->', head, flags=re.DOTALL)
    assert comment is not None
    assert 'natosc_ros' in comment.group(1) and arm.name in comment.group(1)
    assert written.startswith(arm.urdf[:5])


@pytest.mark.parametrize('change, problem', [
    (lambda theta: theta[:-1], 'shape'),
    (lambda theta: np.concatenate([theta, theta]), 'shape'),
    (lambda theta: theta.reshape(-1, 11), 'shape'),
    (lambda theta: theta[:-theta.size // 11], 'shape'),
    (lambda theta: np.where(np.arange(theta.size) == 3, np.nan, theta), 'finite'),
    (lambda theta: np.where(np.arange(theta.size) == 4, np.inf, theta), 'finite'),
    (lambda theta: np.where(np.arange(theta.size) == 10, 0.0, theta), 'mass'),
    (lambda theta: np.where(np.arange(theta.size) == 0, -1.0, theta), 'mass'),
    (lambda theta: ['heavy'] * theta.size, 'numbers'),
])
def test_bad_parameters_raise(change, problem, tmp_path):
    """A wrong size, a non-finite value or a non-positive mass raises NatoscError."""
    arm = tool_arm(tmp_path)
    with pytest.raises(NatoscError, match=problem):
        identified_urdf(arm, change(link_parameters(build_model(arm))))
