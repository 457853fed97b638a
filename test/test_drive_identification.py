"""The joints' drive identified: armatures on MuJoCo (pybullet has none), torque offsets."""

from natosc_ros.core import find_config, load_arm
from natosc_ros.core.dynamics.model import build_model, link_parameters
from natosc_ros.core.identification.metrics import pose_errors
from natosc_ros.core.identification.planning import PlanSettings
from natosc_ros.core.identification.strategy import PoseSettings
import numpy as np
from pose_rig import assert_planar_goals, identify
import pytest
from sim_node.mujoco_world import MujocoWorld
from sim_node.world import ArmWorld
from test_pose_real_arm import real_arm_options
import yaml

#: The rotor inertia behind each joint of the truth [kg.m^2]: a third of the forearm's ZZR.
ARMATURE = np.array([0.01, 0.005])


def identify_2dof(engine, drive: dict, **truth_keys):
    """Identify the unequal 2-DOF arm under the real-arm preset, 1 step late, the drive asked."""
    preset = yaml.safe_load(find_config('real_arm.yaml').read_text())
    coulomb = preset['identifier']['ros__parameters']['poses_coulomb']
    settings = PoseSettings(plan=PlanSettings(coulomb=coulomb), **drive)
    return identify('arm_2dof_unequal.yaml', 'arm_2dof_unequal_prior.yaml',
                    real_arm_options(1), settings, engine=engine, **truth_keys)


@pytest.fixture(scope='module')
def identified():
    """Identify the unequal 2-DOF arm with armatures on MuJoCo."""
    return identify_2dof(MujocoWorld, {'armature': True}, armature=ARMATURE)


def truth_parameters():
    """Give the truth's model parameters: the arm file's links and the armatures."""
    model = build_model(load_arm(find_config('arm_2dof_unequal.yaml')))
    model.armature = ARMATURE.copy()
    return model, link_parameters(model)


def test_the_second_armature_is_identified_within_2_percent(identified):
    """IA_2 comes out within 2 % of the rotor's 0.005 kg.m^2."""
    strategy, result = identified
    values = strategy.base.as_dict(result.fit.theta_b)
    assert values['IA_2'] == pytest.approx(ARMATURE[1], rel=0.02)


def test_the_first_armature_is_part_of_the_first_inertia(identified):
    """ZZR_1 holds joint 1's armature: the planar goals hold against the truth with it."""
    strategy, result = identified
    _, theta = truth_parameters()
    truth = strategy.base.as_dict(strategy.base.of(theta))
    assert truth['ZZR_1'] == pytest.approx(
        strategy.base.as_dict(strategy.base.of(theta * np.r_[np.ones(20), 0.0, 1.0]))['ZZR_1']
        + ARMATURE[0])
    planar = {name: value for name, value in truth.items() if not name.startswith('IA_')}
    assert_planar_goals(strategy.base.as_dict(result.fit.theta_b), planar, first=1e-3,
                        second=5e-3)


def test_the_controller_sees_the_mass_matrix_with_the_armatures(identified):
    """Over 200 poses the estimate's mass matrix (armatures in) is within 5e-3 of the truth."""
    _, result = identified
    model, theta = truth_parameters()
    errors = pose_errors(model, theta, result.theta)
    assert errors.mass_matrix < 5e-3
    assert errors.gravity < 1e-3


#: Torque offsets of the truth's drives [N.m]: a torque sensor's bias of either sign.
OFFSET = np.array([0.3, -0.2])


@pytest.fixture(scope='module')
def offsets():
    """Identify the unequal 2-DOF arm with torque offsets on pybullet."""
    return identify_2dof(ArmWorld, {'offsets': True}, torque_offset=OFFSET)


def test_torque_offsets_are_identified_within_a_hundredth_of_a_newton_metre(offsets):
    """Each joint's offset comes out within 0.01 N.m of the drive's."""
    _, result = offsets
    np.testing.assert_allclose(result.fit.offset, OFFSET, rtol=0.0, atol=0.01)


def test_with_offsets_identified_the_planar_goals_hold(offsets):
    """The offsets do not leak into the first moments: MZR, MXR 1e-3 and ZZR 5e-3."""
    strategy, result = offsets
    model = build_model(load_arm(find_config('arm_2dof_unequal.yaml')))
    truth = strategy.base.as_dict(strategy.base.of(link_parameters(model)))
    assert_planar_goals(strategy.base.as_dict(result.fit.theta_b), truth, first=1e-3,
                        second=5e-3)
