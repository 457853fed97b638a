"""The controller node driving the real simulated arm, in-process, over real topics."""

import json
import math
import time

from natosc_ros.controller import ControllerNode
from natosc_ros.conversions import command_stamp, from_time, joint_state_message, stamp_key
from natosc_ros.core import find_config, load_arm
from natosc_ros.core.dynamics.model import Factors
from natosc_ros.core.results.files import identified_parameters, write_identified
import numpy as np
from physics import bar_inertia_about_joint, measured_period, planar_holding_torque
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from scipy.special import ellipk
from sensor_msgs.msg import JointState
from sim_node.node import SimulatorNode
from std_msgs.msg import Float64MultiArray, String
import yaml

G, C, DT = 9.81, 0.125, 0.01
INERTIA = bar_inertia_about_joint(1.0, 0.25)
Q0 = math.radians(15.0)


def discrete_period(period):
    """Period [s] under pybullet's semi-implicit Euler (see test_world.discrete_period)."""
    return math.pi * DT / math.asin(math.pi / period * DT)


class Loop:
    """sim_node and the controller in this test's executor, with a recorder of the states."""

    def __init__(self, ros, arm, sim_params=(), **controller_params):
        self.ros = ros
        overrides = [Parameter('arm', value=arm)]
        self.recorder = ros.node('recorder')
        self.states, self.commands, self.events = [], [], []
        self.recorder.create_subscription(JointState, '/joint_states', self.states.append, 1000)
        self.recorder.create_subscription(
            Float64MultiArray, '/effort_controller/commands',
            lambda msg: self.commands.append(list(msg.data)), 1000)
        events_qos = QoSProfile(depth=20, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.recorder.create_subscription(
            String, '/controller/events', lambda msg: self.events.append(json.loads(msg.data)),
            events_qos)
        self.controller = ros.add(ControllerNode(
            context=ros.context, parameter_overrides=overrides + [
                Parameter(name, value=value) for name, value in controller_params.items()]))
        self.sim = ros.add(SimulatorNode(
            context=ros.context, parameter_overrides=overrides + [
                Parameter(name, value=value) for name, value in sim_params]))

    def run(self, updates, timeout=120.0):
        """Let the lockstep loop run `updates` more updates; return times and positions."""
        target = self.sim.world.state().steps + updates
        assert self.ros.spin_until(lambda: self.sim.world.state().steps >= target, timeout)
        self.ros.spin_for(0.05)
        t = np.array([from_time(s.header.stamp) for s in self.states])
        q = np.array([list(s.position) for s in self.states])
        return t, q


@pytest.mark.parametrize('arm', ['arm_1dof.yaml', 'arm_2dof.yaml', 'arm_3dof.yaml'])
def test_exact_gravity_compensation_holds_the_displaced_arm(ros, arm):
    """With exact estimates in gravity mode, the arm released at +-15 deg stays within 1e-6."""
    loop = Loop(ros, arm, mode='gravity')
    _, q = loop.run(5000)
    assert len(q) >= 5000
    assert np.max(np.abs(q - q[0])) < 1e-6
    np.testing.assert_allclose(np.abs(q[0]), Q0)


def test_without_q0_the_hold_keeps_the_arm_where_its_first_state_finds_it(ros):
    """Started at [0.8, -0.6] rad, no q0: the hold stays there (gravity's sag aside)."""
    loop = Loop(ros, 'arm_2dof.yaml', sim_params=[('initial_positions', [0.8, -0.6])],
                mode='hold', hold_kp=900.0, hold_kv=60.0)
    _, q = loop.run(200)
    # The exact model's feed-forward: the hold stands at the start, not pulled to zeros.
    np.testing.assert_allclose(q[-1], [0.8, -0.6], atol=1e-3)
    np.testing.assert_allclose(loop.controller.get_parameter('q0').value, [0.8, -0.6])


def test_without_q0_a_hold_set_later_keeps_the_arm_where_it_is(ros):
    """Compensated at [0.8, -0.6] rad, no q0: a hold asked for later keeps it, not at zeros."""
    loop = Loop(ros, 'arm_2dof.yaml', sim_params=[('initial_positions', [0.8, -0.6])],
                mode='gravity', hold_kp=900.0, hold_kv=60.0)
    loop.run(10)
    assert loop.controller.set_parameters([Parameter('mode', value='hold')])[0].successful
    _, held = loop.run(300)
    np.testing.assert_allclose(held[-1], [0.8, -0.6], atol=1e-3)


def test_a_move_without_q0_is_refused_with_the_reason(ros):
    """A move with q0 never set is refused, naming q0; the law goes on."""
    loop = Loop(ros, 'arm_2dof.yaml', mode='gravity')
    loop.run(5)
    result = loop.controller.set_parameters([Parameter('mode', value='move')])[0]
    assert not result.successful and 'q0' in result.reason
    assert loop.controller.get_parameter('mode').value == 'gravity'


def test_overcompensated_bar_oscillates_at_the_predicted_frequency(ros):
    """Gravity factor 1.02: the exact pendulum period with k = (fm - 1) m g c, within 1 %."""
    loop = Loop(ros, 'arm_1dof.yaml', mode='gravity', gravity_factors=[1.02])
    t, q = loop.run(3000)
    stiffness = 0.02 * 1.0 * G * C
    expected = 4.0 * math.sqrt(INERTIA / stiffness) * ellipk(math.sin(Q0 / 2.0) ** 2)
    assert measured_period(t, q[:, 0]) == pytest.approx(discrete_period(expected), rel=0.01)


def test_undercompensated_bar_is_caught_by_the_fall_guard_and_held(ros):
    """Gravity factor 0.99: the fall guard trips, reports it and holds the arm still."""
    loop = Loop(ros, 'arm_1dof.yaml', mode='gravity', gravity_factors=[0.99],
                fall_limit=0.5)
    _, q = loop.run(3000)
    assert loop.controller.get_parameter('mode').value == 'hold'
    falls = [e for e in loop.events if e['event'] == 'fall']
    assert len(falls) == 1 and falls[0]['joint'] == 'joint_1'
    assert np.max(np.abs(q[:, 0])) < 0.5 + 0.1
    assert abs(loop.states[-1].velocity[0]) < 1e-3


def test_a_swing_faster_than_the_velocity_guard_is_caught_and_held(ros, tmp_path):
    """1-DOF bar limited to 0.5 rad/s, swinging at 1.6: caught past 0.475 rad/s and held."""
    spec = yaml.safe_load(find_config('arm_1dof.yaml').read_text())
    spec['velocity_limits'] = [0.5]
    (tmp_path / 'slow_bar.yaml').write_text(yaml.safe_dump(spec))
    loop = Loop(ros, str(tmp_path / 'slow_bar.yaml'), mode='proportional',
                kp=(2.0 * math.pi) ** 2, q0=[0.0])
    loop.run(300)
    falls = [e for e in loop.events if e['event'] == 'fall']
    assert len(falls) == 1 and falls[0]['velocity_guard'] == pytest.approx(0.95 * 0.5)
    assert abs(falls[0]['velocity']) > 0.475 and 'faster than the velocity guard' in \
        falls[0]['cause']
    assert loop.controller.get_parameter('mode').value == 'hold'
    assert abs(loop.states[-1].velocity[0]) < 1e-2


@pytest.mark.parametrize('factor', [1.0, 1.1])
def test_proportional_mode_oscillates_at_factor_times_kp(ros, factor):
    """Proportional mode, kp = 1.25: omega^2 = (I~ / I) kp, within 0.5 %."""
    loop = Loop(ros, 'arm_1dof.yaml', mode='proportional', kp=1.25, inertia_factors=[factor])
    t, q = loop.run(3000)
    expected = 2.0 * math.pi / math.sqrt(factor * 1.25)
    assert measured_period(t, q[:, 0]) == pytest.approx(discrete_period(expected), rel=0.005)


def test_mode_change_takes_effect_on_the_next_command(ros):
    """Setting mode to off at run time makes the next command all zeros."""
    loop = Loop(ros, 'arm_2dof.yaml', mode='gravity')
    loop.run(20)
    assert any(abs(v) > 0.1 for v in loop.commands[-1])
    assert loop.controller.set_parameters([Parameter('mode', value='off')])[0].successful
    count = len(loop.commands)
    loop.sim._on_watchdog_timer()  # nudge: the loop stalls when nothing is commanded
    loop.run(1)
    assert loop.commands[count:] and all(v == 0.0 for v in loop.commands[-1])


def test_a_change_reports_the_last_state_answered_before_it(ros):
    """The configured event's stamp splits the commands: the old mode up to it, then the new."""
    loop = Loop(ros, 'arm_2dof.yaml', mode='gravity')
    answers = []
    loop.recorder.create_subscription(
        Float64MultiArray, '/effort_controller/commands',
        lambda msg: answers.append((command_stamp(msg), list(msg.data))), 1000)
    loop.run(20)
    assert loop.controller.set_parameters([Parameter('mode', value='off')])[0].successful
    loop.sim._on_watchdog_timer()  # nudge: the loop stalls when nothing is commanded
    loop.run(1)
    events = [e for e in loop.events if e['event'] == 'configured']
    assert events and events[-1]['mode'] == 'off' and events[-1]['changed'] == ['mode']
    split = events[-1]['stamp']
    stamped = [(sec + 1e-9 * nanosec, tau) for (sec, nanosec), tau in answers]
    at_split = [tau for t, tau in stamped if abs(t - split) < 1e-9]
    # The nudge may send that state again (when it sees the graph change, as on a loaded
    # machine): answered again, in the new mode. Its first answer was the old mode's.
    assert at_split and any(abs(v) > 0.1 for v in at_split[0])
    assert all(any(abs(v) > 0.1 for v in tau) for t, tau in stamped if t < split - 1e-9)
    after = [tau for t, tau in stamped if t > split + 1e-9]
    assert after and all(v == 0.0 for tau in after for v in tau)


@pytest.mark.parametrize('name, value, problem', [
    ('mode', 'spin', 'mode must be one of'),
    ('kp', -1.0, ''),
    ('gravity_factors', [1.0], 'gravity_factors'),
    ('inertia_factors', [1.0, 0.0], 'inertia_factors'),
    ('q0', [0.0, math.nan], 'q0'),
    ('free_joints', ['elbow'], 'no such joints'),
    ('estimates_file', '/nonexistent/identified.yaml', 'cannot read'),
    ('coulomb_compensation', [0.05, -0.05], 'coulomb_compensation'),
    ('coulomb_compensation', [0.05], 'coulomb_compensation'),
])
def test_invalid_parameter_is_refused_with_a_reason(ros, name, value, problem):
    """An invalid parameter value is refused, the reason says why, nothing changes."""
    controller = ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        Parameter('arm', value='arm_2dof.yaml'), Parameter('mode', value='gravity')]))
    result = controller.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful and problem in result.reason
    assert controller.config.mode == 'gravity'
    np.testing.assert_array_equal(controller.model.factors.gravity, [1.0, 1.0])


def test_commands_never_exceed_the_effort_limits(ros):
    """A hold far from its target with stiff gains commands at most the effort limit."""
    loop = Loop(ros, 'arm_2dof.yaml', mode='hold', hold_kp=1e5, q0=[1.5, -1.5])
    loop.run(200)
    commands = np.abs(np.array(loop.commands))
    assert np.max(commands) == pytest.approx(10.0)
    assert np.all(commands <= loop.controller.limits)


def test_held_joints_stay_while_the_free_one_oscillates(ros):
    """With free_joints = [joint_2], joint_1 is held at q0 while joint_2 swings."""
    loop = Loop(ros, 'arm_2dof.yaml', sim_params=[('initial_positions', [0.0, 0.2])],
                mode='gravity', gravity_factors=[1.0, 1.05], free_joints=['joint_2'])
    _, q = loop.run(1000)
    # The held joint gives way to the free link's unmodelled reaction, A_12 q2'' ~ 0.04 N.m,
    # against a hold stiffness of A_11 hold_kp ~ 20 N.m/rad: a few mrad.
    assert np.max(np.abs(q[:, 0])) < 1e-2
    assert np.min(q[:, 1]) < -0.15


def test_stale_joint_states_are_reported(ros):
    """When joint states stop coming, the controller reports them stale."""
    ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        Parameter('arm', value='arm_1dof.yaml'), Parameter('mode', value='gravity'),
        Parameter('state_timeout', value=0.2)]))
    helper = ros.node('driver')
    events = []
    helper.create_subscription(String, '/controller/events',
                               lambda msg: events.append(json.loads(msg.data)),
                               QoSProfile(depth=20, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    publisher = helper.create_publisher(JointState, '/joint_states', 10)
    assert ros.spin_until(lambda: publisher.get_subscription_count() > 0)
    publisher.publish(JointState(name=['joint_1'], position=[0.1], velocity=[0.0]))
    assert ros.spin_until(lambda: any(e['event'] == 'stale' for e in events), timeout=5.0)


class StateSource:
    """The test as the arm: joint states of the 1-DOF bar out, the controller's answers in."""

    def __init__(self, ros, **controller_params):
        self.ros = ros
        self.controller = ros.add(ControllerNode(context=ros.context, parameter_overrides=[
            Parameter('arm', value='arm_1dof.yaml')] + [
                Parameter(name, value=value) for name, value in controller_params.items()]))
        helper = ros.node('arm')
        self.events, self.answers = [], {}
        helper.create_subscription(
            String, '/controller/events', lambda msg: self.events.append(json.loads(msg.data)),
            QoSProfile(depth=20, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        helper.create_subscription(
            Float64MultiArray, '/effort_controller/commands',
            lambda msg: self.answers.update({command_stamp(msg): list(msg.data)}), 100)
        self.publisher = helper.create_publisher(JointState, '/joint_states', 10)
        assert ros.spin_until(lambda: self.publisher.get_subscription_count() > 0)

    def state(self, t, q, dq=0.0):
        """Send the state at time t [s] and return the torque [N.m] that answers it."""
        self.publisher.publish(joint_state_message(['joint_1'], t, *np.array([[q], [dq], [0.0]])))
        assert self.ros.spin_until(lambda: stamp_key(t) in self.answers), f'no answer at {t}'
        return self.answers[stamp_key(t)][0]

    def stall(self):
        """Send nothing until the controller reports the states stale."""
        assert self.ros.spin_until(lambda: self.kinds().count('stale') == 1, timeout=10.0)

    def kinds(self):
        return [e['event'] for e in self.events]

    def resumed(self):
        assert self.ros.spin_until(lambda: 'states_resumed' in self.kinds())
        return next(e for e in self.events if e['event'] == 'states_resumed')


def bar_gravity(q):
    """Give the holding torque [N.m] of the 1-DOF bar (1 kg, 0.25 m) at q [rad]."""
    return planar_holding_torque([q], [0.25], [1.0], [(0.125, 0.0)])[0]


def test_states_resuming_after_the_arm_ran_on_hold_it_where_they_resume(ros):
    """States back after a gap in which the arm's clock ran: hold at the resumed pose."""
    source = StateSource(ros, mode='proportional', kp=1.25, state_timeout=0.2)
    for k in range(3):
        source.state(0.01 * k, 0.1)
    source.stall()
    # The arm ran on for a second, and was stopped at 0.3 rad meanwhile.
    tau = source.state(1.02, 0.3)
    event = source.resumed()
    assert event['holding'] is True and event['mode'] == 'proportional'
    assert event['positions'] == [0.3] and event['gap'] == pytest.approx(1.0)
    assert source.controller.get_parameter('mode').value == 'hold'
    # Held at rest where it is: u = 0, the torque is gravity's alone, not the law's pull to q0.
    assert tau == pytest.approx(bar_gravity(0.3), rel=1e-9)
    assert source.state(1.03, 0.3) == pytest.approx(bar_gravity(0.3), rel=1e-9)


def test_states_resuming_where_the_arm_waited_resume_the_law(ros):
    """States back with the arm's next step (lockstep waits for commands): the law goes on."""
    source = StateSource(ros, mode='proportional', kp=1.25, state_timeout=0.2)
    for k in range(3):
        source.state(0.01 * k, 0.1)
    source.stall()
    tau = source.state(0.03, 0.3)
    event = source.resumed()
    assert event['holding'] is False and event['gap'] == pytest.approx(0.01)
    assert source.controller.get_parameter('mode').value == 'proportional'
    inertia = bar_inertia_about_joint(1.0, 0.25)
    assert tau == pytest.approx(inertia * -1.25 * 0.3 + bar_gravity(0.3), rel=1e-9)


def test_states_resuming_after_a_stall_of_the_controller_itself_are_caught(ros):
    """A stall of the controller's own executor, states queued meanwhile, ends in a hold too."""
    source = StateSource(ros, mode='proportional', kp=1.25, state_timeout=0.2)
    for k in range(3):
        source.state(0.01 * k, 0.1)
    # The controller's timer gets no turn: the state waits in the queue until it is served.
    source.publisher.publish(
        joint_state_message(['joint_1'], 1.0, *np.array([[0.3], [0.0], [0.0]])))
    stalled_until = time.monotonic() + 0.5
    while time.monotonic() < stalled_until:
        time.sleep(0.05)
    assert ros.spin_until(lambda: 'states_resumed' in source.kinds())
    assert source.kinds()[-3:] == ['stale', 'configured', 'states_resumed']
    assert source.controller.get_parameter('mode').value == 'hold'


def test_fall_guard_holds_without_reading_the_estimates_file_again(ros, tmp_path):
    """The estimates file gone after loading: the fall guard still holds and mode reads hold."""
    path = tmp_path / 'identified.yaml'
    arm = load_arm(find_config('arm_1dof.yaml'))
    write_identified(path, identified_parameters(arm, Factors.ones(1)))
    loop = Loop(ros, 'arm_1dof.yaml', mode='gravity', estimates_file=str(path),
                gravity_factors=[0.99], fall_limit=0.5)
    path.unlink()
    _, q = loop.run(3000)
    assert [e['event'] for e in loop.events].count('fall') == 1
    assert loop.controller.get_parameter('mode').value == 'hold'
    assert np.max(np.abs(q[:, 0])) < 0.5 + 0.1
    assert abs(loop.states[-1].velocity[0]) < 1e-3


def test_a_move_arrives_at_its_goal_in_the_planned_time_within_the_scaled_limits(ros):
    """Exact model, 2-DOF from the hold: at the goal after the move, peaks within the limits."""
    loop = Loop(ros, 'arm_2dof.yaml', mode='hold', q0=[0.0, 0.0],
                sim_params=[('initial_positions', [0.0, 0.0])])
    loop.run(10)
    goal = [0.6, -0.4]
    assert loop.controller.set_parameters_atomically([
        Parameter('q0', value=goal), Parameter('mode', value='move')]).successful
    duration = loop.controller.move.duration
    moves = loop.controller.move_limits
    # Velocity bound at 0.2 of the default 2 rad/s, less the tracking's margin, with ramps of
    # 1.5 v' / a': T = 0.6 / v' + 1.5 v' / a'.
    fastest, hardest = moves.planned_velocity[0], moves.planned_acceleration[0]
    assert duration == pytest.approx(0.6 / fastest + 1.5 * fastest / hardest)
    t, q = loop.run(int(duration / DT) + 100)
    moved = [e for e in loop.events if e['event'] == 'moved']
    assert len(moved) == 1 and moved[0]['duration'] == pytest.approx(duration)
    np.testing.assert_allclose(q[-1], goal, atol=2e-3)
    dq = np.array([list(s.velocity) for s in loop.states])
    assert np.all(np.abs(dq).max(axis=0) <= 1.05 * moves.speed * moves.velocity)


def test_a_move_brings_its_friction_compensation_in_while_its_reference_rests(ros):
    """On its reference during the dwell: gravity plus 1.5 c times the dwell's share, then 0."""
    source = StateSource(ros, mode='hold', q0=[0.1], hold_kp=900.0, hold_kv=60.0,
                         coulomb_compensation=[0.05])
    source.state(0.0, 0.1)
    source.state(0.001, 0.1)
    assert source.controller.set_parameters_atomically([
        Parameter('q0', value=[0.4]), Parameter('mode', value='move')]).successful
    move = source.controller.move
    # 6 time constants of the hold, 1 / sqrt(900) s each; the move is timed from the last
    # state answered.
    assert move.dwell == pytest.approx(0.2)
    tau = source.state(0.001 + 0.5 * move.dwell, 0.1)
    assert tau == pytest.approx(bar_gravity(0.1) + 0.5 * 1.5 * 0.05, rel=1e-9)
    # At the goal, after the last dwell: the hold's gravity alone.
    assert source.state(0.002 + move.duration, 0.4) == pytest.approx(bar_gravity(0.4), rel=1e-9)


def test_a_move_beyond_the_range_is_refused_with_the_reason(ros):
    """A move past the planar arm's position limit: the parameter set fails, naming it."""
    loop = Loop(ros, 'arm_2dof.yaml', mode='hold')
    loop.run(5)
    result = loop.controller.set_parameters_atomically([
        Parameter('q0', value=[0.0, 12.0]), Parameter('mode', value='move')])
    assert not result.successful and 'joint_2 = 12.000 rad leaves its range' in result.reason
    assert loop.controller.get_parameter('mode').value == 'hold'


def test_an_arm_that_cannot_follow_a_move_is_caught_and_held(ros):
    """Gravity estimated at half: the tracking error passes move_tolerance, the arm is held."""
    loop = Loop(ros, 'arm_1dof.yaml', mode='hold', q0=[0.0], hold_kp=4.0, hold_kv=4.0,
                gravity_factors=[0.5], move_tolerance=0.05,
                sim_params=[('initial_positions', [0.0])])
    loop.run(10)
    assert loop.controller.set_parameters_atomically([
        Parameter('q0', value=[1.2]), Parameter('mode', value='move')]).successful
    loop.run(int(loop.controller.move.duration / DT))
    falls = [e for e in loop.events if e['event'] == 'fall']
    assert len(falls) == 1 and falls[0]['mode'] == 'move' and abs(falls[0]['excursion']) > 0.05
    assert loop.controller.get_parameter('mode').value == 'hold'
