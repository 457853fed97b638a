"""The vendors' torque interfaces: a robot that adds its own gravity model to every command."""

import dataclasses
import os
import subprocess

from natosc_ros.controller import ControllerNode
from natosc_ros.core import find_config, load_arm, NatoscError
from natosc_ros.core.dynamics.control import control_torque
from natosc_ros.core.dynamics.interface import load_interface
from natosc_ros.core.dynamics.model import ArmModel
from natosc_ros.core.identification.experiments import PoseExperiment, Record
from natosc_ros.core.identification.strategy import PoseSettings, PoseStrategy
from natosc_ros.core.identification.timing import applied_efforts, effort_reading
from natosc_ros.core.identification.vendor import estimate_vendor_gravity
from natosc_ros.core.results.files import write_identified
from natosc_ros.rig import BIN, Rig as ProcessRig
import numpy as np
from physics import planar_holding_torque
from pose_rig import assert_planar_goals, assert_sensitivities, planar_truth
import pytest
from rclpy.parameter import Parameter
from sim_node.engines import open_world
from sim_node.node import SimulatorNode
from sim_node.world import WorldOptions
from test_identifier import FINE_PHYSICS, results_dir, Rig
from test_identifier_runs import POSES
import yaml

PRIOR = 'arm_2dof_unequal_prior.yaml'
TRUTH = 'arm_2dof_unequal.yaml'
#: A robot's own model of the 2-DOF arm that is neither the truth nor the prior.
VENDOR = 'arm_2dof_unequal_vendor.yaml'


def planar_gravity(arm_name, q):
    """Give a planar arm file's holding torque [N.m] from its bars, by hand."""
    links = yaml.safe_load(find_config(arm_name).read_text())['links']
    return planar_holding_torque(q, [k['length'] for k in links], [k['mass'] for k in links],
                                 [k['com'] for k in links])


def compensated(vendor, arm, **options):
    """Give world options of a gravity compensated arm whose robot believes ``vendor``."""
    interface = load_interface('gravity_compensated', vendor, arm, find=find_config)
    return WorldOptions(interface=interface, physics_substeps=10, **options)


@pytest.mark.parametrize('engine', ['pybullet', 'mujoco'])
@pytest.mark.parametrize('arm_name', [TRUTH, 'panda.yaml'])
def test_a_zero_command_holds_the_arm_where_the_vendor_model_is_the_truth(engine, arm_name):
    """The robot's own gravity, its model the truth, holds the arm still at any pose."""
    arm = load_arm(find_config(arm_name))
    rng = np.random.default_rng(3)
    model = ArmModel(arm).model
    # Within the joint limits: MuJoCo enforces them.
    low = np.maximum(model.lowerPositionLimit, -2.5) + 0.1
    high = np.minimum(model.upperPositionLimit, 2.5) - 0.1
    with open_world(engine, arm, time_step=0.001, options=compensated(arm_name, arm)) as world:
        for _ in range(3):
            pose = rng.uniform(low, high)
            world.reset(pose)
            for _ in range(500):
                state = world.step(np.zeros(arm.dof))
            np.testing.assert_allclose(state.position, pose, atol=1e-9)


def test_the_measured_effort_is_the_joint_torque_the_robot_applied():
    """effort_state measured: a zero command reads the vendor's gravity, by hand."""
    arm = load_arm(find_config(TRUTH))
    pose = np.array([0.7, -1.1])
    options = compensated(PRIOR, arm, effort_state='measured')
    with open_world('pybullet', arm, time_step=0.001, options=options) as world:
        world.reset(pose)
        state = world.step(np.zeros(2))
    np.testing.assert_allclose(state.effort, planar_gravity(PRIOR, pose), atol=1e-3)


def test_the_robot_limits_the_torque_it_applies_not_the_command():
    """A command within the limits that the robot's gravity pushes past them is clamped."""
    arm = load_arm(find_config(TRUTH))
    pose = np.array([1.2, 0.0])
    gravity = planar_gravity(PRIOR, pose)
    command = np.where(gravity > 0, 9.0, -9.0)
    options = compensated(PRIOR, arm, effort_state='measured')
    with open_world('pybullet', arm, time_step=0.001, options=options) as world:
        world.reset(pose)
        state = world.step(command)
    # The robot's gravity follows the arm over the step: 1e-4 N.m of it here.
    np.testing.assert_allclose(np.abs(state.effort), np.minimum(
        np.abs(command + gravity), arm.effort_limits), atol=1e-3)
    assert np.abs(state.effort).max() == pytest.approx(max(arm.effort_limits), abs=1e-12)


def test_a_vendor_model_of_other_joints_is_refused_before_the_arm_moves(ros):
    """sim_node and the controller refuse a vendor model of another arm, naming its joints."""
    for node in (SimulatorNode, ControllerNode):
        with pytest.raises(NatoscError, match=r"its joints \['joint_1'\] are not the arm's"):
            node(context=ros.context, parameter_overrides=[
                Parameter('arm', value=TRUTH),
                Parameter('command_interface', value='gravity_compensated'),
                Parameter('vendor_model', value='arm_1dof.yaml')])


def test_a_simulated_robot_without_its_model_is_refused(ros):
    """sim_node's gravity compensated robot needs the model it compensates with."""
    with pytest.raises(NatoscError, match='needs vendor_model'):
        SimulatorNode(context=ros.context, parameter_overrides=[
            Parameter('arm', value=TRUTH),
            Parameter('command_interface', value='gravity_compensated')])


def test_an_interface_and_vendor_model_that_do_not_fit_are_refused():
    """A full interface takes no vendor model; an unknown kind is named."""
    arm = load_arm(find_config(TRUTH))
    with pytest.raises(NatoscError, match='command_interface is full'):
        load_interface('full', PRIOR, arm, find=find_config)
    with pytest.raises(NatoscError, match='must be one of'):
        load_interface('vendor', PRIOR, arm, find=find_config)


def test_the_same_total_torque_reaches_the_arm_under_either_interface(ros):
    """The controller's command plus the vendor's gravity is its full-interface command."""
    common = [Parameter('arm', value=PRIOR), Parameter('mode', value='proportional'),
              Parameter('kp', value=30.0), Parameter('q0', value=[0.4, -0.6])]
    full = ros.add(ControllerNode(context=ros.context, parameter_overrides=common))
    vendor = ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        *common, Parameter('command_interface', value='gravity_compensated'),
        Parameter('vendor_model', value=TRUTH)]))
    for k, q in enumerate(([0.5, -0.7], [1.3, 0.2], [-0.4, 1.1])):
        q, dq = np.array(q), np.array([0.3, -0.2])
        total = vendor.answer(0.01 * (k + 1), q, dq) + planar_gravity(TRUTH, q)
        np.testing.assert_allclose(total, full.answer(0.01 * (k + 1), q, dq), atol=1e-9)


def _records(reading, vendor=PRIOR, known=True, delay=0):
    """Give two pose records of the 2-DOF arm under a gravity compensated interface."""
    prior = dataclasses.replace(load_arm(find_config(PRIOR)), time_step=0.001)
    truth = dataclasses.replace(load_arm(find_config(TRUTH)), time_step=0.001)
    interface = load_interface('gravity_compensated', vendor if known else '', prior,
                               find=find_config)
    model = ArmModel(prior)
    records = []
    options = compensated(vendor, truth, effort_state=reading, command_delay=delay)
    with open_world('pybullet', truth, options=options) as world:
        for q0 in ([0.3, -0.4], [-0.5, 0.8]):
            experiment = PoseExperiment(q0=np.array(q0), start=np.array(q0) + 0.05, kp=40.0,
                                        duration=0.5, fall_limit=1.0, label='pose')
            state = world.reset(experiment.start)
            rows = [state]
            for _ in range(500):
                tau = control_torque(model, experiment.config(), state.position,
                                     state.velocity, experiment.q0, truth.effort_limits)
                state = world.step(interface.command(tau, state.position))
                rows.append(state)
            records.append(Record(experiment, np.array([s.time for s in rows]),
                                  [s.position for s in rows], [s.velocity for s in rows],
                                  effort=[s.effort for s in rows]))
    return prior, interface, model, records


@pytest.mark.parametrize('reading', ['command', 'measured'])
def test_the_records_tell_whether_the_efforts_are_commands_or_measured(reading):
    """Echoed commands and measured torques are told apart, and both become the torque."""
    prior, interface, model, records = _records(reading)
    assert effort_reading(model, np.array(prior.effort_limits), records, interface,
                          10) == reading
    applied = applied_efforts(records[0], interface, reading)
    # The law's torque, which the motors applied a step after the state it answered.
    law = np.array([control_torque(model, records[0].experiment.config(), q, dq,
                                   records[0].experiment.q0, prior.effort_limits)
                    for q, dq in zip(records[0].q, records[0].dq)])
    np.testing.assert_allclose(applied.effort[1:], law[:-1], atol=0.02)


def _identify(prior, truth, interface, robot):
    """Run the pose strategy on a robot that adds ``robot``'s gravity; give its result."""
    strategy = PoseStrategy(prior, PoseSettings(interface=interface))
    model = ArmModel(prior)
    options = compensated(robot, truth, effort_state='measured')
    with open_world('pybullet', truth, options=options) as world:
        while (experiment := strategy.propose()) is not None:
            state = world.reset(experiment.start)
            rows = [state]
            for _ in range(int(round(experiment.duration / 0.001))):
                tau = control_torque(model, experiment.config(), state.position,
                                     state.velocity, experiment.q0, truth.effort_limits)
                state = world.step(interface.command(tau, state.position))
                rows.append(state)
            strategy.tell(Record(experiment, np.array([s.time for s in rows]),
                                 [s.position for s in rows], [s.velocity for s in rows],
                                 effort=[s.effort for s in rows]))
    return strategy.result()


def test_the_pose_strategy_identifies_the_arm_through_a_gravity_compensated_interface():
    """The robot's gravity model known (the prior): the arm's own parameters, to 1e-4."""
    prior = dataclasses.replace(load_arm(find_config(PRIOR)), time_step=0.001)
    truth = dataclasses.replace(load_arm(find_config(TRUTH)), time_step=0.001)
    interface = load_interface('gravity_compensated', PRIOR, prior, find=find_config)
    result = _identify(prior, truth, interface, PRIOR)
    assert result.effort_reading == 'measured'
    assert_planar_goals(dict(zip(result.base.names, result.fit.theta_b)), planar_truth(TRUTH),
                        1e-4, 1e-4)


def test_the_pose_strategy_identifies_the_arm_whose_robot_model_was_not_given():
    """The robot's gravity from measured torques, then the arm's own parameters: 1e-3."""
    vendor = find_config(VENDOR)
    prior = dataclasses.replace(load_arm(find_config(PRIOR)), time_step=0.001)
    truth = dataclasses.replace(load_arm(find_config(TRUTH)), time_step=0.001)
    # The controller and the identifier assume the prior's gravity for the robot's model.
    interface = load_interface('gravity_compensated', '', prior)
    result = _identify(prior, truth, interface, str(vendor))
    assert result.vendor is not None and not result.interface.known
    assert_planar_goals(dict(zip(result.base.names, result.fit.theta_b)), planar_truth(TRUTH),
                        1e-3, 1e-3)


@pytest.mark.parametrize('estimated', [False, True])
def test_the_replay_sensitivities_through_the_robot_gravity_equal_finite_differences(estimated):
    """With the robot's gravity sent less of and added back, dq/dx is the finite difference."""
    prior = load_arm(find_config('arm_3dof_offaxis_prior.yaml'))
    interface = load_interface('gravity_compensated', 'arm_3dof_offaxis.yaml', prior,
                               find=find_config)
    strategy = PoseStrategy(prior, PoseSettings(interface=interface))
    if estimated:
        # The robot adds another gravity than the one the law was sent less of.
        strategy.loop.vendor = interface.with_parameters(ArmModel(load_arm(find_config(
            'arm_3dof_unequal.yaml'))).prior, np.array([0.1, -0.05, 0.02]))
    experiment = PoseExperiment('test', [0.3, -0.6, 0.8], [0.35, -0.65, 0.85], 40.0, 1.0)
    assert_sensitivities(strategy, experiment)


def test_a_controller_of_another_interface_is_refused_before_the_arm_moves(ros, tmp_path):
    """The identifier compares the controller's interface with its own: no experiment runs."""
    rig = Rig(ros, tmp_path, PRIOR, truth=TRUTH, quick={}, controller=[
        Parameter('command_interface', value='gravity_compensated'),
        Parameter('vendor_model', value=PRIOR)])
    response = rig.call('identify')
    assert not response.success
    assert 'the command interface differs' in response.message
    assert "/controller has 'gravity_compensated'" in response.message
    assert rig.messages == []


def test_measured_torques_tell_the_gravity_of_a_robot_model_not_given():
    """The robot's gravity fitted to its measured torques is its model's, by hand: 1e-3."""
    vendor = find_config(VENDOR)
    prior, interface, model, records = _records('measured', str(vendor), known=False,
                                                delay=1)
    assert not interface.known
    estimate = estimate_vendor_gravity(model, np.array(prior.effort_limits), records,
                                       interface, 10)
    assert estimate.delay == 1
    robot = estimate.interface(interface)
    # About the poses the records swung at: two short records tell no more.
    for q in ([0.3, -0.4], [-0.5, 0.8], [-0.1, 0.2]):
        np.testing.assert_allclose(robot.gravity(np.array(q)),
                                   planar_gravity(str(vendor), q), atol=1e-3)


def test_echoed_commands_cannot_tell_a_robot_model_not_given():
    """Efforts that are the commands are refused, asking for the vendor model."""
    vendor = find_config(VENDOR)
    prior, interface, model, records = _records('command', str(vendor), known=False)
    with pytest.raises(NatoscError, match='Give vendor_model'):
        estimate_vendor_gravity(model, np.array(prior.effort_limits), records, interface, 10)


def test_the_controller_sends_its_torque_less_the_estimated_robot_gravity(ros, tmp_path):
    """An estimates file's vendor_estimate is what the controller's command leaves out."""
    vendor = load_arm(find_config(TRUTH))
    parameters = ArmModel(vendor).prior
    estimates = tmp_path / 'identified.yaml'
    write_identified(estimates, {'links': {}, 'command_interface': {'vendor_estimate': {
        'parameters': parameters.tolist(), 'offset': [0.1, -0.2]}}})
    common = [Parameter('arm', value=PRIOR), Parameter('mode', value='proportional'),
              Parameter('kp', value=30.0), Parameter('q0', value=[0.4, -0.6])]
    full = ros.add(ControllerNode(context=ros.context, parameter_overrides=common))
    unknown = ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        *common, Parameter('command_interface', value='gravity_compensated'),
        Parameter('estimates_file', value=str(estimates))]))
    q, dq = np.array([0.9, -0.3]), np.array([0.2, 0.1])
    total = unknown.answer(0.01, q, dq) + planar_gravity(TRUTH, q) + np.array([0.1, -0.2])
    np.testing.assert_allclose(total, full.answer(0.01, q, dq), atol=1e-9)


def test_a_refit_of_echoed_commands_gives_the_online_identification(ros, tmp_path):
    """identify_offline adds the robot's gravity to a UR-like bag's efforts as online did."""
    vendor = 'arm_2dof_offaxis_prior.yaml'
    interface = [Parameter('command_interface', value='gravity_compensated'),
                 Parameter('vendor_model', value=vendor)]
    response = Rig(ros, tmp_path, sim=(*FINE_PHYSICS, *interface,
                                       Parameter('effort_state', value='command')),
                   controller=interface, command_interface='gravity_compensated',
                   vendor_model=vendor, **POSES).call('identify')
    assert response.success, response.message
    folder = tmp_path / results_dir(response).split('/')[-1]
    done = subprocess.run([os.path.join(BIN, 'identify_offline'), str(folder), '--out',
                           str(tmp_path / 'refit')], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    online = yaml.safe_load((folder / 'identified.yaml').read_text())
    offline = yaml.safe_load((tmp_path / 'refit' / 'identified.yaml').read_text())
    assert online['command_interface']['efforts'] == 'command'
    assert offline['command_interface'] == online['command_interface']
    for name, value in online['base_parameters'].items():
        assert offline['base_parameters'][name] == pytest.approx(value, rel=1e-9, abs=1e-15)


@pytest.mark.slow
def test_the_franka_like_preset_identifies_the_arm_within_the_planar_goals(tmp_path):
    """Through config/franka_like.yaml, the vendor model the prior: first 1e-3, second 5e-3."""
    preset = str(find_config('franka_like.yaml'))
    vendor = ['-p', f'vendor_model:={PRIOR}']
    # Lockstep with a step of delay, as the main job runs the real-arm preset; the reset
    # places the releases (test_placement.py runs the moves).
    rig = ProcessRig(PRIOR, ['--params-file', preset, '-p', f'results_dir:={tmp_path}',
                             '-p', 'poses_placement:=reset', *vendor],
                     log_level='warn', truth=TRUTH,
                     sim_args=['--params-file', preset, '-p', 'step_mode:=lockstep', '-p',
                               'command_delay:=1', *vendor],
                     controller_args=['--params-file', preset, *vendor])
    try:
        response = rig.call('/identifier/identify', timeout=900.0)
    finally:
        rig.close()
    assert response.success, response.message
    folder = tmp_path / results_dir(response).split('/')[-1]
    identified = yaml.safe_load((folder / 'identified.yaml').read_text())
    assert identified['command_interface']['kind'] == 'gravity_compensated'
    assert identified['command_interface']['efforts'] == 'measured'
    assert_planar_goals(identified['base_parameters'], planar_truth(TRUTH), 1e-3, 5e-3)
