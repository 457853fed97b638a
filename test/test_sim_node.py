"""The simulator node over real rclpy topics and services, in-process."""

import math
from pathlib import Path
import time

from diagnostic_msgs.msg import DiagnosticArray
from natosc_ros.controller import ControllerNode
from natosc_ros.conversions import effort_command_message, from_time, step_timing
from natosc_ros.core import find_config, load_arm, NatoscError
from natosc_ros.core.dynamics.control import control_torque, ControlConfig
from natosc_ros.core.dynamics.model import ArmModel
import numpy as np
from physics import bar_inertia_about_joint, planar_holding_torque
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from sim_node.node import SimulatorNode, StepTiming
from sim_node.with_controller import couple
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
import yaml

DT = 0.01
WEIGHTLESS_BAR = 'gravity: 0.0\nlinks:\n  - {length: 0.25, mass: 1.0, effort_limit: 10.0}\n'


class ArmClient:
    """The test's side of the arm: states in, effort commands out, the reset service."""

    def __init__(self, ros):
        self.ros = ros
        self.node = ros.node('arm_client')
        self.states = []
        self.node.create_subscription(JointState, '/joint_states', self.states.append, 100)
        self.commands = self.node.create_publisher(
            Float64MultiArray, '/effort_controller/commands', 10)
        self.reset_client = self.node.create_client(Trigger, '/sim/reset')

    def wait_connected(self, sim):
        assert self.ros.spin_until(
            lambda: self.commands.get_subscription_count() > 0
            and sim.joint_state_publisher.get_subscription_count() > 0)

    def send(self, values):
        self.commands.publish(Float64MultiArray(data=[float(v) for v in values]))

    def step(self, values):
        """Send one command for the latest state and wait for the state it produces."""
        answered = self.states[-1].header.stamp
        self.commands.publish(effort_command_message(np.asarray(values, dtype=float), answered))
        # The watchdog may re-send the answered state meanwhile: wait for a newer one.
        assert self.ros.spin_until(
            lambda: from_time(self.states[-1].header.stamp) > from_time(answered)), \
            'no state came back'
        return self.states[-1]

    def reset(self):
        """Reset and wait for the reset state (a reset takes one time step)."""
        before = from_time(self.states[-1].header.stamp) if self.states else -1.0
        response = self.ros.call(self.reset_client, Trigger.Request())
        assert response.success
        assert self.ros.spin_until(
            lambda: from_time(self.states[-1].header.stamp) > before), 'no reset state'
        return response


def start_sim(ros, arm='arm_1dof.yaml', **parameters):
    parameters.setdefault('watchdog_period', 0.05)
    overrides = [Parameter('arm', value=arm)]
    overrides += [Parameter(name, value=value) for name, value in parameters.items()]
    sim = ros.add(SimulatorNode(context=ros.context, parameter_overrides=overrides))
    client = ArmClient(ros)
    client.wait_connected(sim)
    assert ros.spin_until(lambda: client.states), 'no first state'
    return sim, client


def test_commanded_acceleration_moves_the_arm_as_predicted(ros):
    """Commands of g(q) + I alpha accelerate the bar uniformly: q_N = alpha dt^2 N (N+1) / 2."""
    sim, arm = start_sim(ros, initial_positions=[0.0])
    arm.reset()
    alpha = 0.5  # [rad/s^2]
    inertia = bar_inertia_about_joint(1.0, 0.25)
    state = arm.states[-1]
    for _ in range(50):
        tau = planar_holding_torque(state.position, [0.25], [1.0], [(0.125, 0.0)])
        state = arm.step(tau + inertia * alpha)
    assert state.position[0] == pytest.approx(alpha * DT * DT * 50 * 51 / 2.0, rel=1e-9)


def test_stamps_advance_by_time_step_in_lockstep(ros):
    """Each command advances the stamp of the next state by exactly one time step."""
    sim, arm = start_sim(ros)
    stamps = [from_time(arm.step([0.0]).header.stamp) for _ in range(20)]
    np.testing.assert_allclose(np.diff(stamps), DT, atol=1e-9)


def test_reset_restores_initial_positions_at_rest(ros):
    """~/reset puts the arm at initial_positions with zero velocity."""
    sim, arm = start_sim(ros, arm='arm_2dof.yaml', initial_positions=[0.2, -0.1])
    for _ in range(30):
        arm.step([0.0, 0.0])
    arm.reset()
    assert arm.ros.spin_until(lambda: arm.states[-1].velocity[0] == 0.0)
    state = arm.states[-1]
    np.testing.assert_allclose(state.position, [0.2, -0.1], atol=1e-12)
    np.testing.assert_array_equal(state.velocity, [0.0, 0.0])


def test_default_initial_positions_are_the_papers_displacement(ros):
    """Unset initial_positions start the arm at +15, -15, +15 deg."""
    sim, arm = start_sim(ros, arm='arm_3dof.yaml')
    arm.reset()
    np.testing.assert_allclose(arm.states[-1].position, np.radians([15.0, -15.0, 15.0]))


def test_initial_positions_can_be_changed_at_run_time(ros):
    """A new initial_positions takes effect at the next reset; a wrong length is refused."""
    sim, arm = start_sim(ros)
    assert sim.set_parameters([Parameter('initial_positions', value=[0.3])])[0].successful
    result = sim.set_parameters([Parameter('initial_positions', value=[0.3, 0.4])])[0]
    assert not result.successful and 'initial_positions' in result.reason
    arm.reset()
    assert arm.states[-1].position[0] == pytest.approx(0.3)


@pytest.mark.parametrize('bad', [[0.1, 0.2], [], [math.nan], [math.inf]])
def test_bad_command_is_rejected_and_the_sim_goes_on(ros, bad):
    """A command of the wrong length or non-finite advances nothing; the next good one does."""
    sim, arm = start_sim(ros)
    first = from_time(arm.step([0.0]).header.stamp)
    arm.send(bad)
    assert arm.ros.spin_until(lambda: sim.rejected_commands == 1)
    # Had the bad command stepped the arm, the good one's state would be two steps on.
    assert from_time(arm.step([0.0]).header.stamp) == pytest.approx(first + DT)


def test_reset_during_a_running_loop_keeps_one_command_per_state(ros):
    """A reset while a command is in flight drops it: every step then answers the latest state."""
    # A watchdog shorter than an in-process stall would itself start a second pair.
    sim, arm = start_sim(ros, initial_positions=[math.pi], watchdog_period=1.0)

    def echo(state):
        # A command that says which state it answers, and 1e-4 N.m per second of its stamp.
        arm.commands.publish(effort_command_message(
            np.array([1e-4 * from_time(state.header.stamp)]), state.header.stamp))

    arm.node.create_subscription(JointState, '/joint_states', echo, 100)
    assert arm.ros.spin_until(lambda: len(arm.states) > 50)
    arm.reset()
    count = len(arm.states)
    assert arm.ros.spin_until(lambda: len(arm.states) > count + 50)
    for before, after in zip(arm.states[count:-1], arm.states[count + 1:]):
        if from_time(after.header.stamp) > from_time(before.header.stamp):
            assert after.effort[0] == pytest.approx(1e-4 * from_time(before.header.stamp))


def test_command_answering_an_older_state_is_dropped(ros):
    """In lockstep a command stamped for a state that is not the latest advances nothing."""
    sim, arm = start_sim(ros)
    old = arm.step([0.0])
    new = arm.step([0.0])
    arm.commands.publish(effort_command_message(np.array([0.0]), old.header.stamp))
    assert arm.ros.spin_until(lambda: sim.stale_commands == 1)
    arm.commands.publish(effort_command_message(np.array([0.0]), new.header.stamp))
    assert arm.ros.spin_until(lambda: from_time(arm.states[-1].header.stamp) > from_time(
        new.header.stamp))
    assert from_time(arm.states[-1].header.stamp) == pytest.approx(
        from_time(new.header.stamp) + DT)


@pytest.mark.parametrize('effort_noise', [0.0, 0.01])
def test_applied_effort_is_the_command_clamped_to_its_limit(ros, effort_noise):
    """joint_states reports the command clamped to the limit, without any torque ripple."""
    sim, arm = start_sim(ros, arm='arm_2dof.yaml', effort_noise=effort_noise)
    state = arm.step([1e9, -3.0])
    np.testing.assert_array_equal(state.effort, [sim.arm.effort_limits[0], -3.0])


def test_watchdog_resends_the_state_when_no_command_comes(ros):
    """In lockstep, without commands the last state is re-sent, unchanged, and time stands."""
    sim, arm = start_sim(ros)
    count = len(arm.states)
    assert arm.ros.spin_until(lambda: len(arm.states) >= count + 3, timeout=5.0)
    assert len({from_time(s.header.stamp) for s in arm.states[count:]}) == 1


def test_realtime_mode_steps_on_a_timer_holding_the_last_command(ros):
    """In realtime the arm's clock advances without commands, stamps one time step apart."""
    sim, arm = start_sim(ros, step_mode='realtime')
    count = len(arm.states)
    assert arm.ros.spin_until(lambda: len(arm.states) >= count + 20)
    stamps = [from_time(s.header.stamp) for s in arm.states[count:]]
    np.testing.assert_allclose(np.diff(stamps), DT, atol=1e-9)


def test_a_bad_arm_file_stops_the_node_with_a_clear_error(ros, tmp_path):
    """A malformed arm file refuses to start, naming the file and the key."""
    path = tmp_path / 'bad.yaml'
    path.write_text('links:\n  - {length: 0.25, mass: -1.0, effort_limit: 5.0}\n')
    with pytest.raises(ValueError, match=r'bad\.yaml: links\[0\]\.mass: must be > 0'):
        SimulatorNode(context=ros.context, parameter_overrides=[Parameter('arm', value=str(path))])


def test_difference_velocities_are_backward_differences_of_published_positions(ros):
    """velocity_source difference: each velocity is (q_k - q_(k-1)) / dt of the positions sent."""
    sim, arm = start_sim(ros, arm='arm_2dof.yaml', velocity_source='difference',
                         encoder_resolution=1e-5, position_noise=1e-4)
    states = [arm.step([0.0, 0.0]) for _ in range(30)]
    q = np.array([s.position for s in states])
    dq = np.array([s.velocity for s in states])
    np.testing.assert_allclose(dq[1:], np.diff(q, axis=0) / DT, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(dq)) > 0.1


def test_command_delay_acts_d_steps_after_the_state_it_answers(ros, tmp_path):
    """With command_delay d a torque answering the state at step k first acts in step k + d."""
    delay, torque = 3, 1.0
    path = tmp_path / 'weightless.yaml'
    path.write_text(WEIGHTLESS_BAR)
    sim, arm = start_sim(ros, arm=str(path), initial_positions=[0.0], command_delay=delay)
    arm.reset()
    for _ in range(2):
        arm.step([0.0])
    answered = from_time(arm.states[-1].header.stamp)
    after = [arm.step([torque])] + [arm.step([0.0]) for _ in range(delay + 2)]
    # after[i] is the state at step k + 1 + i: the one step k + d produced is after[d].
    velocities = [s.velocity[0] for s in after]
    assert velocities[:delay] == [0.0] * delay
    assert velocities[delay] == pytest.approx(torque * DT / bar_inertia_about_joint(1.0, 0.25),
                                              rel=1e-9)
    assert [s.effort[0] for s in after] == [0.0] * delay + [torque] + [0.0] * 2
    assert from_time(after[delay].header.stamp) == pytest.approx(answered + (delay + 1) * DT)


def test_real_arm_preset_loads_and_sets_every_option(ros):
    """config/real_arm.yaml is a parameter file for sim, and every option in it takes effect."""
    # This tree's file, not an installed copy that find_config would prefer.
    path = Path(__file__).resolve().parents[1] / 'config' / 'real_arm.yaml'
    preset = yaml.safe_load(path.read_text())['sim']['ros__parameters']
    sim = ros.add(SimulatorNode(
        context=ros.context, cli_args=['--ros-args', '--params-file', str(path)],
        parameter_overrides=[Parameter('arm', value='arm_2dof_unequal.yaml'),
                             Parameter('step_mode', value='lockstep'),
                             Parameter('time_step', value=0.001)]))
    assert sim.step_mode == 'lockstep' and sim.world.time_step == 0.001
    options = {name: value for name, value in preset.items()
               if name not in ('step_mode', 'time_step')}
    assert len(options) == 8
    for name, value in options.items():
        assert getattr(sim.world.options, name) == value, name
    assert sim.world.options.physics_substeps == 10
    np.testing.assert_array_equal(sim.world._viscous, [0.02, 0.02])
    np.testing.assert_array_equal(sim.world._coulomb, [0.05, 0.05])


def test_step_timing_counts_late_and_missed_periods():
    """A step more than a period late is late, and the periods it started past are missed."""
    timing = StepTiming(0.001, start=0.0)
    for now in (0.0010, 0.0022, 0.0030, 0.0065, 0.0071):
        timing.tick(now)
    report = timing.report()
    # 0.0065 s was due at 0.004 s: 2.5 periods late, past the ticks due at 0.005 and 0.006 s.
    assert (report['steps'], report['late'], report['missed']) == (5, 1, 2)
    assert report['mean_period'] == pytest.approx((0.0071 - 0.0010) / 4)
    assert 0.0034 < report['p99_period'] <= 0.0035


def test_realtime_mode_reports_step_timing_on_diagnostics(ros):
    """In realtime the timer's steps, late and missed steps and periods reach /diagnostics."""
    sim, arm = start_sim(ros, step_mode='realtime')
    reports = []
    arm.node.create_subscription(DiagnosticArray, '/diagnostics', reports.append, 10)
    assert ros.spin_until(lambda: reports, timeout=5.0), 'no diagnostics'
    status = reports[0].status[0]
    values = {kv.key: float(kv.value) for kv in status.values}
    assert set(values) == {'steps', 'late', 'missed', 'mean_period', 'p99_period',
                           'command_timeouts', 'braked'}
    assert values['steps'] >= 10 and values['missed'] >= 0
    assert values['mean_period'] == pytest.approx(DT, rel=0.5)
    assert values['p99_period'] >= values['mean_period']
    counts = {key: int(values[key]) for key in ('steps', 'late', 'missed')}
    assert step_timing(reports[0]) == counts


def command_until(arm, values, done, timeout=10.0):
    """Keep sending a command (realtime applies it between them) until done() is true."""
    return arm.ros.spin_until(lambda: arm.send(values) or done(), timeout)


def test_realtime_arm_without_commands_is_braked_against_gravity(ros):
    """Commands stop for longer than command_timeout: the falling arm stops and stays."""
    sim, arm = start_sim(ros, arm='arm_2dof.yaml', step_mode='realtime', command_timeout=0.2)
    # Zero torque: the arm released at +-15 deg falls, on this command, until the brake.
    assert command_until(arm, [0.0, 0.0], lambda: not sim.world.braked)
    assert ros.spin_until(lambda: sim.command_timeouts >= 1)
    steps = sim.world.state().steps
    # The brake stops it within its torque (the effort limit), then holds it.
    assert ros.spin_until(lambda: sim.world.state().steps >= steps + 10)
    held = sim.world.true_positions()
    steps = sim.world.state().steps
    assert ros.spin_until(lambda: sim.world.state().steps >= steps + 100)
    np.testing.assert_allclose(sim.world.true_positions(), held, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(sim.world.true_velocities(), [0.0, 0.0], rtol=0.0, atol=1e-9)
    assert np.max(np.abs(held - np.radians([15.0, -15.0]))) > 0.01, 'it did not fall first'
    gravity = planar_holding_torque(held, [0.25] * 2, [1.0] * 2, [(0.125, 0.0)] * 2)
    assert np.max(np.abs(gravity)) > 0.5, 'gravity pulls where it is held'
    assert list(arm.states[-1].effort) == [0.0, 0.0]


def test_realtime_command_after_a_brake_releases_it_and_acts(ros):
    """The first command after a timeout releases the brake; joint_states report its effort."""
    sim, arm = start_sim(ros, arm='arm_2dof.yaml', step_mode='realtime', command_timeout=0.2)
    assert command_until(arm, [0.0, 0.0], lambda: not sim.world.braked)
    assert ros.spin_until(lambda: sim.command_timeouts >= 1)
    assert command_until(arm, [0.5, -0.3], lambda: list(arm.states[-1].effort) == [0.5, -0.3])
    assert np.max(np.abs(arm.states[-1].velocity)) > 0.0


def test_realtime_with_no_command_timeout_keeps_the_last_command(ros):
    """command_timeout 0: the arm runs on the last command (zero torque: it falls)."""
    sim, arm = start_sim(ros, step_mode='realtime', command_timeout=0.0)
    assert ros.spin_until(lambda: sim.world.state().steps >= 50)
    assert not sim.world.braked and sim.command_timeouts == 0
    assert abs(sim.world.true_positions()[0] - math.radians(15.0)) > 0.01


def test_a_controller_in_the_arms_cycle_answers_every_state(ros):
    """Attached in realtime, the controller's answer to state k is the effort of step k+1."""
    sim, arm = start_sim(ros, arm='arm_2dof.yaml', step_mode='realtime')
    controller = ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        Parameter('arm', value='arm_2dof.yaml'), Parameter('mode', value='hold'),
        Parameter('q0', value=[0.0, 0.0])]))
    couple([sim, controller])
    # The states from the fifth on: the earlier ones may predate the coupling.
    count = len(arm.states) + 5
    assert arm.ros.spin_until(lambda: len(arm.states) >= count + 30)
    states = arm.states[count:]
    # The hold's law on each state, computed here from the arm file alone (upright, q0 = 0).
    model = ArmModel(load_arm(find_config('arm_2dof.yaml')))
    config = ControlConfig(mode='hold', kp=1.25, kv=0.0, hold_kp=100.0, hold_kv=20.0,
                           q0=np.zeros(2), free=np.ones(2, dtype=bool), fall_limit=0.5)
    for before, after in zip(states[:-1], states[1:]):
        q, dq = np.array(before.position), np.array(before.velocity)
        expected = control_torque(model, config, q, dq, np.zeros(2), np.full(2, 10.0))
        np.testing.assert_allclose(after.effort, expected, rtol=1e-12, atol=1e-12)
    assert controller._subscription is None


def test_a_paced_lockstep_arm_answers_every_command_at_most_at_its_rate(ros):
    """With lockstep_rate 20 ten steps take at least 0.45 s of wall time; 0 lifts the limit."""
    sim, arm = start_sim(ros, initial_positions=[0.0], watchdog_period=5.0)
    sim.set_parameters([Parameter('lockstep_rate', value=20.0)])
    start = time.monotonic()
    for _ in range(10):
        arm.step([0.0])
    # Ten steps at 20 per second take at least 9 periods of 50 ms, whatever the machine.
    assert time.monotonic() - start >= 0.45
    sim.set_parameters([Parameter('lockstep_rate', value=0.0)])
    assert sim._pace_timer is None
    arm.step([0.0])


def test_mujoco_engine_publishes_states_and_moves_under_commands(ros):
    """On MuJoCo, g(q) + I alpha commands over the topics accelerate the bar uniformly."""
    sim, arm = start_sim(ros, engine='mujoco', initial_positions=[0.0])
    assert sim.world.engine == 'mujoco'
    arm.reset()
    alpha = 0.5  # [rad/s^2]
    inertia = bar_inertia_about_joint(1.0, 0.25)
    state = arm.states[-1]
    assert list(state.name) == ['joint_1']
    for _ in range(50):
        tau = planar_holding_torque(state.position, [0.25], [1.0], [(0.125, 0.0)])
        state = arm.step(tau + inertia * alpha)
    assert state.position[0] == pytest.approx(alpha * DT * DT * 50 * 51 / 2.0, rel=1e-9)


def test_mujoco_engine_runs_in_realtime_and_brakes(ros):
    """On MuJoCo in realtime the timer steps the arm, and without commands it is braked."""
    sim, arm = start_sim(ros, arm='arm_2dof.yaml', engine='mujoco', step_mode='realtime')
    count = len(arm.states)
    assert arm.ros.spin_until(lambda: len(arm.states) >= count + 20)
    assert sim.world.braked
    np.testing.assert_array_equal(arm.states[-1].velocity, [0.0, 0.0])


def test_an_unknown_engine_stops_the_node_with_a_clear_error(ros):
    """An engine other than pybullet or mujoco refuses to start, naming the parameter."""
    with pytest.raises(NatoscError, match=r"engine must be one of \('pybullet', 'mujoco'\)"):
        SimulatorNode(context=ros.context, parameter_overrides=[
            Parameter('arm', value='arm_1dof.yaml'), Parameter('engine', value='ode')])


def test_pybullet_engine_refuses_an_arm_with_armature(ros, tmp_path):
    """The default engine refuses an arm file with an armature, pointing to engine mujoco."""
    path = tmp_path / 'heavy.yaml'
    path.write_text(WEIGHTLESS_BAR + 'armature: 0.01\n')
    with pytest.raises(NatoscError, match=r'heavy\.yaml: armature: .*engine: mujoco'):
        SimulatorNode(context=ros.context, parameter_overrides=[Parameter('arm', value=str(path))])
