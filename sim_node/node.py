"""
The simulated arm as a ROS 2 node: what a real arm's driver would offer.

Publishes ``/joint_states`` (and ``/clock`` when asked), applies the torques received on
``/effort_controller/commands`` (ros2_control's JointGroupEffortController convention) and
offers ``~/reset`` (``/sim/reset``) to put the arm at rest at ``initial_positions``. In
``realtime`` it brakes the joints when no valid command came for ``command_timeout``, as a
real arm's driver stops on a communication loss, and publishes how well the wall-clock timer
keeps its period on ``/diagnostics``, once a second. The physics is pybullet's or MuJoCo's
(``engine``), behind one world interface: nothing else here depends on the engine.
"""

import os
import sys
import threading
import time
from typing import Callable, Dict, List

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from natosc_ros.conversions import (clock_message, command_stamp, effort_command_array,
                                    JointStateWriter)
from natosc_ros.core import (ArmDescription, CommandError, default_initial_positions,
                             find_config, load_arm, NatoscError)
from natosc_ros.node_tools import (describe, quiet_publisher, quiet_subscription, run_node,
                                   torque_interface, warn_unknown_parameters)
import numpy as np
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header
from std_srvs.srv import Trigger

from .engines import ENGINES, open_world
from .world import WorldOptions

STEP_MODES = ('lockstep', 'realtime')
# Wall-clock period of the /diagnostics report [s].
DIAGNOSTICS_PERIOD = 1.0


#: Real-time priority of the realtime cycle thread, where the system allows it [1-99].
CYCLE_PRIORITY = 40


class StepTiming:
    """
    How well a periodic wall-clock step keeps its period.

    A step is late when it runs more than one period after its due time. The periods it
    started past are missed steps: rcl's timer skips them (it keeps its phase rather than
    catch up), so the simulated arm falls behind the wall clock by one time step per missed
    step.
    """

    def __init__(self, period: float, start: float):
        """
        Start counting.

        :param period: Step period [s].
        :param start: Wall time the timer started at; the first step is due a period later
            [s].
        """
        self.period = float(period)
        self.steps = 0
        self.late = 0
        self.missed = 0
        self._due = start + self.period
        self._last = None
        self._periods: List[float] = []

    @property
    def due(self) -> float:
        """
        Give the wall time the next step is due at.

        :return: Monotonic time [s].
        """
        return self._due

    def tick(self, now: float) -> None:
        """
        Count one step.

        :param now: Wall time the step ran at (monotonic) [s].
        """
        lateness = now - self._due
        skipped = 0
        if lateness > self.period:
            self.late += 1
            skipped = int(lateness // self.period)
            self.missed += skipped
        self._due += (skipped + 1) * self.period
        if self._last is not None:
            self._periods.append(now - self._last)
        self._last = now
        self.steps += 1

    def report(self) -> Dict[str, float]:
        """
        Summarise, and start a new window for the period statistics.

        :return: ``steps``, ``late``, ``missed`` since the start; ``mean_period`` and
            ``p99_period`` [s] of the steps since the last report (NaN if none).
        """
        periods = np.array(self._periods)
        self._periods = []
        return {'steps': self.steps, 'late': self.late, 'missed': self.missed,
                'mean_period': float(periods.mean()) if periods.size else float('nan'),
                'p99_period': (float(np.percentile(periods, 99.0)) if periods.size
                               else float('nan'))}


class SimulatorNode(Node):
    """A simulated arm (pybullet or MuJoCo) behind the topics and services of a real one."""

    def __init__(self, **kwargs):
        """
        Declare the parameters, load the arm and start publishing.

        :param kwargs: Forwarded to :class:`rclpy.node.Node` (``context``,
            ``parameter_overrides``, ...).
        :raises NatoscError: If the arm file or a parameter is invalid.
        """
        super().__init__('sim', **kwargs)
        self.world = None
        try:
            self._setup()
        except Exception:
            # A node that could not start must not linger in the graph.
            self.destroy_node()
            raise

    def _setup(self) -> None:
        self._declare_parameters()
        get = self.get_parameter
        self.arm: ArmDescription = load_arm(find_config(get('arm').value))
        time_step = get('time_step').value or self.arm.time_step
        self.step_mode = get('step_mode').value
        if self.step_mode not in STEP_MODES:
            raise NatoscError(f'step_mode must be one of {STEP_MODES}, '
                              f'got {self.step_mode!r}')
        self.engine = get('engine').value
        if self.engine not in ENGINES:
            raise NatoscError(f'engine must be one of {tuple(ENGINES)}, got {self.engine!r}')
        #: What the arm adds to every command (the identifier checks the controller's is this).
        self.interface = torque_interface(self, self.arm)
        if self.interface.compensates and not self.interface.known:
            raise NatoscError('command_interface gravity_compensated needs vendor_model: the '
                              'arm file of the model the simulated robot compensates gravity '
                              'with (a nominal one, not the truth)')
        options = WorldOptions(
            position_noise=get('position_noise').value,
            viscous_friction=self._array('viscous_friction'),
            coulomb_friction=self._array('coulomb_friction'),
            seed=get('noise_seed').value, gui=get('gui').value,
            physics_substeps=get('physics_substeps').value,
            velocity_source=get('velocity_source').value,
            velocity_cutoff=get('velocity_cutoff').value,
            encoder_resolution=get('encoder_resolution').value,
            effort_noise=get('effort_noise').value,
            command_delay=get('command_delay').value,
            interface=self.interface,
            effort_state=get('effort_state').value)
        self._initial_positions = self._check_initial(self._array('initial_positions'))
        self.world = open_world(self.engine, self.arm, time_step=time_step, options=options)
        self._state = self.world.reset(self._initial_positions)
        self._command = np.zeros(self.arm.dof)
        self._local = None
        # The cycle thread (realtime) and the executor's callbacks share the world.
        self.lock = threading.RLock()
        self._cycle = None
        self._watchdog_period = get('watchdog_period').value
        self._last_command_wall = time.monotonic()
        self.rejected_commands = 0
        # Lockstep steps once per state: a command that names the stamp of the state it
        # answers (natosc_ros.conversions.effort_command_message) is taken only for the
        # latest state sent; a late or duplicate one is dropped. Without that, a reset or a
        # re-sent state would start a second state-command pair, and every command would
        # then be applied one step late. Commands without a stamp are taken as they come.
        self._sent_stamp = None
        self.stale_commands = 0
        # realtime: the last command acts for at most this many steps of the arm, then the
        # brakes hold the joints until a valid command comes; 0: no limit. Counted in steps,
        # not wall time: a stall of the whole process stops the arm's clock too, and then
        # the arm does not run on the stale command.
        timeout = get('command_timeout').value
        self._timeout_steps = (max(1, round(timeout / self.world.time_step))
                               if timeout > 0.0 else 0)
        self._steps_uncommanded = 0
        self._commanded = False
        self._braked_at = None
        self.command_timeouts = 0
        self.add_on_set_parameters_callback(self._on_set_parameters)
        warn_unknown_parameters(self)

        self._state_writer = JointStateWriter(self.arm.joint_names)
        self.joint_state_publisher = self.create_publisher(
            JointState, '/joint_states', 10, event_callbacks=quiet_publisher())
        self.clock_publisher = (self.create_publisher(Clock, '/clock', 10)
                                if get('publish_clock').value else None)
        self.command_subscription = self.create_subscription(
            Float64MultiArray, '/effort_controller/commands', self._on_effort_command, 10,
            event_callbacks=quiet_subscription())
        self.reset_service = self.create_service(Trigger, '~/reset', self._on_reset)
        self.timing = None
        self._reported_late = 0
        # Wall seconds per step in realtime: the time step, or less for an arm run faster.
        self._fast_period = self.world.time_step / get('real_time_factor').value
        if self.step_mode == 'realtime':
            self.diagnostics_publisher = self.create_publisher(
                DiagnosticArray, '/diagnostics', 10)
            if self._timeout_steps:
                # Like a real arm's, the brakes are on until its controller commands it.
                self.world.set_brake(True)
            self.timing = StepTiming(self._fast_period, time.monotonic())
            # The driver's cycle runs in a thread of its own, as ros2_control's control loop
            # does: an rclpy timer would rebuild the executor's wait set of every service,
            # timer and subscription on each step, half of a 1 kHz step's time on 2 cores.
            self._stop = threading.Event()
            self._cycle = threading.Thread(target=self._run_cycle, name='sim_cycle',
                                           daemon=True)
            self.diagnostics_timer = self.create_timer(DIAGNOSTICS_PERIOD,
                                                       self._publish_diagnostics)
        else:
            # The loop runs on commands. This timer re-sends the state when a controller
            # (re)appears, whose first state was lost with the old one or sent before it
            # subscribed, and when no command came for watchdog_period (a lost message).
            self._peers = (0, 0)
            self.timer = self.create_timer(min(0.1, self._watchdog_period),
                                           self._on_watchdog_timer)
            # lockstep_rate > 0: the state of a step goes out when this one-shot timer ends.
            self._pace_timer = None
            self._pace(get('lockstep_rate').value)
        self.get_logger().info(
            f'arm {self.arm.name!r} ({self.arm.dof} joints {list(self.arm.joint_names)}) '
            f'from {self.arm.source}, time step {self.world.time_step} s, {self.step_mode}, '
            f'{self.engine}, command interface {self.interface.describe()}')
        self._publish_state()
        if self._cycle is not None:
            self._cycle.start()

    def _declare_parameters(self) -> None:
        self.declare_parameter('arm', 'arm_2dof.yaml', describe(
            'Arm description: a YAML path, or a file name in the package config/'))
        self.declare_parameter('engine', 'pybullet', describe(
            "Physics engine: pybullet or mujoco (MuJoCo also simulates the arm file's "
            'armature)'))
        self.declare_parameter('time_step', 0.0, describe(
            "Physics and control time step [s]; 0 takes the arm file's", low=0.0, high=0.1))
        self.declare_parameter('step_mode', 'lockstep', describe(
            'lockstep: one physics step per command received; realtime: a wall-clock timer '
            'at 1/time_step holding the last command (up to command_timeout)'))
        self.declare_parameter('command_timeout', 0.05, describe(
            'realtime: after this long (in steps of the arm) without a valid command the '
            'joints are braked until one comes [s]; 0: never, the last command stays',
            low=0.0, high=10.0))
        self.declare_parameter('initial_positions', Parameter.Type.DOUBLE_ARRAY, describe(
            'Joint positions [rad] the arm starts at and ~/reset puts it at, at rest; unset: '
            "the arm file's park, else +-15 deg alternating (the paper's initial "
            'displacement)', read_only=False))
        self.declare_parameter('position_noise', 0.0, describe(
            'Standard deviation of the measured joint positions [rad]', low=0.0, high=0.1))
        self.declare_parameter('noise_seed', 0, describe('Seed of the position noise'))
        self.declare_parameter('viscous_friction', Parameter.Type.DOUBLE_ARRAY, describe(
            "Per joint viscous friction [N.m.s/rad], added to the arm file's damping; unset: "
            'none'))
        self.declare_parameter('coulomb_friction', Parameter.Type.DOUBLE_ARRAY, describe(
            "Per joint Coulomb friction [N.m], added to the arm file's frictionloss; unset: "
            'none'))
        self.declare_parameter('watchdog_period', 2.0, describe(
            'lockstep: re-send the state after this long without a command [s]',
            low=0.01, high=10.0))
        self.declare_parameter('publish_clock', False, describe(
            'Publish the simulated time on /clock (for use_sim_time nodes)'))
        self.declare_parameter('gui', False, describe(
            'Open the pybullet GUI (needs a display; pybullet only)'))
        self.declare_parameter('physics_substeps', 1, _integers(describe(
            'Engine steps per time step, the command held over them'), 1, 1000))
        self.declare_parameter('velocity_source', 'exact', describe(
            "exact: the engine's joint velocities; difference: backward difference of the "
            'measured positions over the time step'))
        self.declare_parameter('velocity_cutoff', 0.0, describe(
            'difference: cutoff of a first-order low-pass on the velocities [Hz]; 0: none',
            low=0.0, high=1e6))
        self.declare_parameter('encoder_resolution', 0.0, describe(
            'Quantum of the measured positions [rad], before the noise; 0: none',
            low=0.0, high=0.1))
        self.declare_parameter('effort_noise', 0.0, describe(
            'Standard deviation of the torque ripple on the applied torque [N.m] (not in '
            'joint_states.effort); 0: none', low=0.0, high=100.0))
        self.declare_parameter('lockstep_rate', 0.0, describe(
            'lockstep: most steps per second of wall time; 0: a step per command, as fast as '
            'they come. A client that only holds the arm for a while (the identifier while '
            'it plans or fits) sets it low, so that the loop leaves the cores to it [1/s]',
            read_only=False, low=0.0, high=1e6))
        self.declare_parameter('real_time_factor', 1.0, describe(
            'realtime: simulated seconds per wall second; above 1 the arm runs faster than '
            'real time (a simulator only: with the controller in its cycle, '
            'sim_with_controller, the dynamics do not depend on it) [-]', low=0.01, high=100.0))
        self.declare_parameter('command_interface', 'full', describe(
            'full: the command is the joint torque; gravity_compensated: the arm adds '
            "vendor_model's gravity torque to every command, at every physics substep, as "
            "Franka's, KUKA's FRI and the UR e-series' torque interfaces add the robot's own"))
        self.declare_parameter('vendor_model', '', describe(
            'gravity_compensated: the arm file (planar or URDF) of the model the robot '
            "compensates gravity with, its joints the arm's (the nominal URDF, not the "
            'truth); a YAML path, or a file name in the package config/'))
        self.declare_parameter('effort_state', 'command', describe(
            'What joint_states.effort reports: command (the command the driver applied, '
            'clamped on a full interface) or measured (the joint torque a torque sensor '
            "measures: the motors' torque with what the robot adds, the ripple and the "
            'offset, averaged over the step)'))
        self.declare_parameter('command_delay', 0, _integers(describe(
            'Steps a command waits before it acts (lockstep: commands; realtime: timer '
            'ticks); 0: the next step'), 0, 1000))

    def _array(self, name: str) -> List[float]:
        # Arrays are declared typed without a default (an empty list would type as bytes).
        empty = Parameter(name, Parameter.Type.DOUBLE_ARRAY, [])
        return list(self.get_parameter_or(name, empty).value or [])

    def _check_initial(self, values) -> np.ndarray:
        values = list(values or [])
        if not values:
            if self.arm.park is not None:
                return np.array(self.arm.park, dtype=float)
            return default_initial_positions(self.arm.dof)
        q = np.asarray(values, dtype=float)
        if q.size != self.arm.dof or not np.all(np.isfinite(q)):
            raise CommandError(f'initial_positions must be {self.arm.dof} finite values [rad], '
                               f'got {values}')
        return q

    def _on_set_parameters(self, parameters: List[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name == 'lockstep_rate' and self.step_mode == 'lockstep':
                self._pace(parameter.value)
            elif parameter.name == 'lockstep_rate' and \
                    self._fast_period != self.world.time_step:
                # An arm that does not keep real time anyway (a simulator run faster) is
                # slowed down while a client only holds it, as lockstep is.
                with self.lock:
                    self.timing.period = max(self._fast_period, 1.0 / parameter.value
                                             if parameter.value > 0.0 else 0.0)
            if parameter.name == 'initial_positions':
                try:
                    self._initial_positions = self._check_initial(parameter.value)
                except CommandError as err:
                    return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _publish_state(self) -> None:
        with self.lock:
            state = self._state
            msg = self._state_writer.write(state.time, state.position, state.velocity,
                                           state.effort)
            self._sent_stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            self.joint_state_publisher.publish(msg)
            if self.clock_publisher is not None:
                self.clock_publisher.publish(clock_message(state.time))

    def _read_command(self, msg: Float64MultiArray):
        try:
            return effort_command_array(msg, self.arm.dof)
        except CommandError as err:
            self.rejected_commands += 1
            self.get_logger().warning(f'rejected: {err}', throttle_duration_sec=1.0)
            return None

    def _on_effort_command(self, msg: Float64MultiArray) -> None:
        with self.lock:
            self._on_command(msg)

    def _on_command(self, msg: Float64MultiArray) -> None:
        tau = self._read_command(msg)
        if tau is None:
            return
        answers = command_stamp(msg)
        if (self.step_mode == 'lockstep' and answers is not None
                and answers != self._sent_stamp):
            self.stale_commands += 1
            return
        self._take(tau)
        if self.step_mode == 'lockstep':
            self._state = self.world.step(tau)
            if self._pace_timer is None:
                self._publish_state()
            else:
                self._pace_timer.reset()

    def _pace(self, rate: float) -> None:
        """
        Publish each lockstep state at most ``rate`` times per wall second.

        :param rate: Steps per second of wall time [1/s]; 0: at once.
        """
        if self._pace_timer is not None:
            waiting = not self._pace_timer.is_canceled()
            self.destroy_timer(self._pace_timer)
            self._pace_timer = None
            if waiting:
                # The step is done: its state must not wait for a timer that is gone.
                self._publish_state()
        if rate > 0.0:
            self._pace_timer = self.create_timer(1.0 / rate, self._on_pace_timer)
            self._pace_timer.cancel()

    def _on_pace_timer(self) -> None:
        self._pace_timer.cancel()
        self._publish_state()

    def _run_cycle(self) -> None:
        _raise_priority(self.get_logger())
        while not self._stop.is_set():
            wait = self.timing.due - time.monotonic()
            if wait > 0.0 and self._stop.wait(wait):
                break
            try:
                with self.lock:
                    self._on_step_timer()
            except Exception:  # noqa: B902 (a shut-down context ends the cycle, nothing else)
                if self.context.ok() and not self._stop.is_set():
                    raise
                break

    def _on_step_timer(self) -> None:
        self.timing.tick(time.monotonic())
        if self._timeout_steps:
            self._watch_commands()
        self._state = self.world.step(self._command)
        self._steps_uncommanded += 1
        self._publish_state()
        if self._local is not None:
            state = self._state
            self._take(self._local(state.time, state.position, state.velocity))

    def attach(self, answer: Callable[[float, np.ndarray, np.ndarray], np.ndarray]) -> None:
        """
        Call a controller in this process with every state, in the step's own callback.

        Its answer is the command of the next step, as a command answering this state from
        the topic would be. Commands from ``/effort_controller/commands`` still apply until
        the next answer.

        :param answer: ``(stamp [s], q [rad], dq [rad/s]) -> torques [N.m]``.
        :raises NatoscError: Outside ``realtime`` (lockstep is paced by the topic).
        """
        if self.step_mode != 'realtime':
            raise NatoscError("a controller in the driver's cycle needs step_mode realtime")
        self._local = answer

    def _take(self, tau) -> None:
        try:
            tau = self.world.clamp(tau)
        except CommandError as err:
            self.rejected_commands += 1
            self.get_logger().warning(f'rejected: {err}', throttle_duration_sec=1.0)
            return
        self._command = tau
        self._last_command_wall = time.monotonic()
        self._steps_uncommanded = 0
        self._commanded = True

    def _watch_commands(self) -> None:
        # ros2_control would keep applying the last command of a controller that died: on a
        # torque-controlled arm that is a constant torque on a moving arm. A real driver
        # stops (Franka: a communication violation) and its brakes hold the arm.
        timed_out = self._steps_uncommanded >= self._timeout_steps
        if timed_out and not self.world.braked:
            self.world.set_brake(True)
            self.command_timeouts += 1
            self._braked_at = self.world.state().time
            self.get_logger().warning(
                f'no valid command for {self._steps_uncommanded} steps '
                f'({self._steps_uncommanded * self.world.time_step:.3f} s): braking the joints '
                f'until commands resume ({self.command_timeouts} times so far)',
                throttle_duration_sec=5.0)
        elif not timed_out and self.world.braked and self._commanded:
            self.world.set_brake(False)
            if self._braked_at is not None:
                self.get_logger().info(
                    f'commands resumed after {self.world.state().time - self._braked_at:.3f} '
                    's braked: brakes released', throttle_duration_sec=5.0)

    def _publish_diagnostics(self) -> None:
        figures = self.timing.report()
        window_late = figures['late'] - self._reported_late
        self._reported_late = figures['late']
        figures.update(command_timeouts=self.command_timeouts,
                       braked=int(self.world.braked))
        problems = []
        if window_late:
            problems.append(f'{window_late} late steps in the last {DIAGNOSTICS_PERIOD:g} s')
        if self.world.braked:
            problems.append('braked: no valid command')
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if problems else DiagnosticStatus.OK,
            name=f'{self.get_name()}: realtime step timing', hardware_id=self.arm.name,
            message='; '.join(problems) or f'period {self.world.time_step:g} s kept',
            values=[KeyValue(key=key, value=repr(value)) for key, value in figures.items()])
        self.diagnostics_publisher.publish(DiagnosticArray(
            header=Header(stamp=self.get_clock().now().to_msg()), status=[status]))

    def _on_watchdog_timer(self) -> None:
        peers = (self.joint_state_publisher.get_subscription_count(),
                 self.count_publishers('/effort_controller/commands'))
        idle = time.monotonic() - self._last_command_wall
        # A running loop needs no help when a listener comes or goes.
        if (peers != self._peers and idle > 0.05) or idle >= self._watchdog_period:
            if peers == self._peers and peers[1] > 0:
                self.get_logger().warning(f'no command for {idle:.2f} s: re-sending the state',
                                          throttle_duration_sec=5.0)
            self._peers = peers
            self._last_command_wall = time.monotonic()
            self._publish_state()

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        with self.lock:
            self._state = self.world.reset(self._initial_positions)
            self._command = np.zeros(self.arm.dof)
            self._publish_state()
        response.success = True
        # The stamp, exact, last: the identifier records from this state on.
        sec, nanosec = self._sent_stamp
        response.message = (f'arm at rest at {np.round(self._initial_positions, 6).tolist()} '
                            f'rad, t = {self._state.time:.3f} s, stamp {sec}.{nanosec:09d}')
        return response

    def destroy_node(self) -> None:
        """Stop the cycle, close the physics engine, then destroy the node."""
        if getattr(self, '_cycle', None) is not None and self._cycle.is_alive():
            self._stop.set()
            self._cycle.join()
        if self.world is not None:
            with self.lock:
                self.world.close()
        super().destroy_node()


def _raise_priority(logger) -> None:
    """Ask the kernel to run the calling thread first, as a real arm's driver does."""
    # Best effort: SCHED_FIFO needs the privilege (root, or CAP_SYS_NICE / an rtprio limit);
    # without it the cycle runs at normal priority and /diagnostics shows what that costs.
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(CYCLE_PRIORITY))
    except (AttributeError, OSError) as err:
        logger.info(f'the cycle runs at normal priority ({err})')
    # The executor's thread must give the interpreter lock back within a fraction of a
    # step, not Python's default 5 ms.
    sys.setswitchinterval(min(sys.getswitchinterval(), 1e-4))


def _integers(descriptor: ParameterDescriptor, low: int, high: int) -> ParameterDescriptor:
    # node_tools.describe gives ranges to doubles only.
    descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    return descriptor


def main(args=None) -> int:
    """
    Run the simulated arm until interrupted.

    :param args: Command line arguments for rclpy.
    :return: Process exit code: 0, or 1 if the arm or a parameter is invalid.
    """
    return run_node(SimulatorNode, 'sim', args)
