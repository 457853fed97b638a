"""The simulator node over real rclpy topics and services, in-process."""

import math

from natosc_ros.conversions import effort_command_message, from_time
import numpy as np
from physics import bar_inertia_about_joint, planar_holding_torque
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from sim_node.node import SimulatorNode
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

DT = 0.01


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
    arm.ros.spin_for(0.1)
    assert all(from_time(s.header.stamp) == first for s in arm.states[-1:])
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
    arm.ros.spin_until(lambda: len(arm.states) > 50)
    arm.reset()
    count = len(arm.states)
    arm.ros.spin_until(lambda: len(arm.states) > count + 50)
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


def test_applied_effort_is_the_command_clamped_to_its_limit(ros):
    """joint_states reports the torque actually applied: the command clamped to the limit."""
    sim, arm = start_sim(ros, arm='arm_2dof.yaml')
    state = arm.step([1e9, -3.0])
    np.testing.assert_array_equal(state.effort, [sim.arm.effort_limits[0], -3.0])


def test_watchdog_resends_the_state_when_no_command_comes(ros):
    """In lockstep, without commands the last state is re-sent, unchanged, and time stands."""
    sim, arm = start_sim(ros)
    count = len(arm.states)
    assert arm.ros.spin_until(lambda: len(arm.states) >= count + 3, timeout=5.0)
    assert len({from_time(s.header.stamp) for s in arm.states[count:]}) == 1


def test_realtime_mode_steps_on_a_timer_holding_the_last_command(ros):
    """In realtime the arm advances without commands, stamps one time step apart."""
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
