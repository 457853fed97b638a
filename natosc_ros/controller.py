"""
The controller node: torques from the estimated parameters, one command per joint state.

Reads ``/joint_states``, computes ``tau = A~(q) u + c~(q, dq) + g~(q)`` with Pinocchio and the
estimated parameters, and publishes it on ``/effort_controller/commands``. Mode ``move``
takes the arm to ``q0`` on a planned smooth trapezoid within the arm's velocity, acceleration and
effort limits (refused, with the reason, if it would leave one), in the arm's time (the
states' stamps), and says ``moved`` on ``~/events`` when its reference has arrived; asked for
while an experiment's law swings the arm, it takes over where the swing turns, with the
torque the model missed there fed forward (:mod:`.core.dynamics.takeover`). Safety as on a
real arm: effort limits on every command; a watchdog on the joint states: commands only answer
states, so none goes out while they are stale, and when they resume after the arm ran on
unanswered the controller holds it where it is instead of resuming the law; and a fall guard
that switches to ``hold``. Both report on ``~/events``. Stopping the arm while no command
comes is its driver's part (sim_node's ``command_timeout``).
"""

import collections
import contextlib
from dataclasses import replace
import json
import time
from typing import Callable, List, Optional

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from .conversions import EffortCommandWriter, JointStateReader
from .core import find_config, load_arm, NatoscError
from .core.dynamics.control import (control_torque, ControlConfig, coulomb_compensation,
                                    fallen_joint, friction_dwell, MODES, overspeed_joint)
from .core.dynamics.model import (ArmModel, Factors, load_estimates, load_offsets,
                                  load_vendor_estimate)
from .core.dynamics.moves import (Move, move_limits, MoveRefused, plan_move,
                                  stated_velocity_limits)
from .core.dynamics.takeover import fade, LONGEST_WAIT, missing_torque, SwingTurn
from .node_tools import (describe, quiet_publisher, quiet_subscription, run_node,
                         torque_interface, warn_unknown_parameters)

#: The experiments' laws: a move that takes the arm over from one of these feeds forward the
#: torque the model misses (:mod:`.core.dynamics.takeover`).
LAWS = ('gravity', 'proportional', 'tracking')

#: States kept for that estimate: its longest span at 1 kHz [-].
HISTORY = 650

#: Parameters the node re-reads when they change; the others are read-only.
DYNAMIC = ('mode', 'kp', 'kv', 'hold_kp', 'hold_kv', 'q0', 'gravity_factors',
           'inertia_factors', 'estimates_file', 'free_joints', 'fall_limit',
           'coulomb_compensation', 'coulomb_velocity', 'move_tolerance')


def _compensation(values, n: int):
    """Give the compensated Coulomb friction per joint [N.m], or None for n zeros."""
    array = np.array(values, dtype=float)
    # Any other length or value is validated (and refused if wrong) with the configuration.
    return None if array.shape == (n,) and not np.any(array) else array


class ControllerNode(Node):
    """Computed-torque control from the estimated model, in the experiments' modes."""

    def __init__(self, **kwargs):
        """
        Declare the parameters, build the model and subscribe to the joint states.

        :param kwargs: Forwarded to :class:`rclpy.node.Node`.
        :raises NatoscError: If the arm, the estimates or a parameter is invalid.
        """
        super().__init__('controller', **kwargs)
        self._subscription = None
        try:
            self._setup()
        except Exception:
            self.destroy_node()
            raise

    def _setup(self) -> None:
        self.declare_parameter('arm', 'arm_2dof.yaml', describe(
            'Arm description: a YAML path, or a file name in the package config/'))
        self.arm = load_arm(find_config(self.get_parameter('arm').value))
        n = self.arm.dof
        self.declare_parameter('command_interface', 'full', describe(
            "What the arm adds to a command (sim_node's, the robot's): full, nothing; "
            "gravity_compensated, vendor_model's gravity torque, which the law's torque is "
            'sent without'))
        self.declare_parameter('vendor_model', '', describe(
            'gravity_compensated: the arm file of the model the robot compensates gravity '
            "with (its joints the arm's); a YAML path, or a file name in the package config/"))
        #: What the arm adds to every command: the law's torque is sent without it. A robot
        #: model not given is the prior's until an estimates file says what it is.
        self._given_interface = torque_interface(self, self.arm)
        self.interface = self._given_interface
        self._declare_dynamic(n)
        self.limits = np.array(self.arm.effort_limits)
        self.model = ArmModel(self.arm)
        self.move_limits = move_limits(self.arm, self.model.model.lowerPositionLimit,
                                       self.model.model.upperPositionLimit)
        self.move: Optional[Move] = None
        self._move_started: Optional[float] = None
        self._move_offset: Optional[np.ndarray] = None
        #: The torque the model missed when the move took over, fed forward and faded [N.m].
        self._move_missing: Optional[np.ndarray] = None
        #: A move asked for while a law swings the arm: it takes over where the swing turns;
        #: the law runs until then.
        self._takeover: Optional[SwingTurn] = None
        self._law: Optional[ControlConfig] = None
        self._moved = False
        #: The latest states and the torques that answered them: (stamp, q, dq, tau).
        self._history = collections.deque(maxlen=HISTORY)
        self._last_q: Optional[np.ndarray] = None
        self._last_dq: Optional[np.ndarray] = None
        #: No q0 given and holding: the hold keeps the arm where the first joint state finds
        #: it, so that a real arm is never pulled to zeros (outside the Panda's joint-4 range).
        self._hold_first = not self._values()['q0']
        self.config = self._apply(self._values())
        self.hold_target = self.config.q0.copy()
        self._reader = JointStateReader(self.arm.joint_names)
        self._writer = EffortCommandWriter()
        self._last_state_wall = None
        self._answered = None
        self._last_stamp = None
        self._interval = None
        self._stale = False
        self._following = False
        # A driver that calls answer() from its own cycle thread shares its lock here, so
        # that a parameter change never lands in the middle of a command.
        self.lock = contextlib.nullcontext()
        self.add_on_set_parameters_callback(self._on_set_parameters)

        events_qos = QoSProfile(depth=20, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # Reliable and transient local: no subscriber's request is incompatible with these, so
        # the default QoS-event callbacks would only add to every cycle's wait set.
        self.event_publisher = self.create_publisher(String, '~/events', events_qos,
                                                     event_callbacks=quiet_publisher())
        self.command_publisher = self.create_publisher(
            Float64MultiArray, '/effort_controller/commands', 10,
            event_callbacks=quiet_publisher())
        self._subscription = self.create_subscription(
            JointState, '/joint_states', self._on_joint_state, 10,
            event_callbacks=quiet_subscription())
        # Read-only: read once, not per state in the 1 kHz path.
        self._state_timeout = timeout = self.get_parameter('state_timeout').value
        share = self.get_parameter('velocity_guard').value
        stated = stated_velocity_limits(self.arm)
        #: The guard's speed per joint [rad/s], or None: off.
        self.velocity_guard = None if stated is None or share <= 0.0 else share * stated
        self.watchdog_timer = self.create_timer(timeout / 2.0, self._on_watchdog_timer)
        warn_unknown_parameters(self)
        self.get_logger().info(
            f'arm {self.arm.name!r} ({n} joints), mode {self.config.mode}, '
            f'effort limits {self.limits.tolist()} N.m, command interface '
            f'{self.interface.describe()}')

    def _declare_dynamic(self, n: int) -> None:
        self.declare_parameter('mode', 'off', describe(
            f'One of {", ".join(MODES)}', read_only=False))
        self.declare_parameter('kp', 1.25, describe(
            'Proportional gain of proportional and tracking [1/s^2]', False, 0.0, 1e4))
        self.declare_parameter('kv', 0.0, describe(
            'Derivative gain of tracking [1/s]', False, 0.0, 1e3))
        self.declare_parameter('hold_kp', 100.0, describe(
            'Proportional gain of hold and of the held joints [1/s^2]', False, 0.0, 1e5))
        self.declare_parameter('hold_kv', 20.0, describe(
            'Derivative gain of hold and of the held joints [1/s]', False, 0.0, 1e3))
        # Typed without a default: unset, a hold holds the arm where it is.
        self.declare_parameter('q0', Parameter.Type.DOUBLE_ARRAY, describe(
            'Experiment centre and target of the held joints [rad]; unset: a hold keeps the '
            'arm where it is (at start: where the first joint state finds it), the laws '
            'centre on zeros (upright), a move is refused', read_only=False))
        self.declare_parameter('gravity_factors', [1.0] * n, describe(
            "The paper's factors on each link's lumped first moment (gravity) [-]", False))
        self.declare_parameter('inertia_factors', [1.0] * n, describe(
            "The paper's factors on each link's lumped second moment (inertia) [-]", False))
        self.declare_parameter('estimates_file', '', describe(
            'YAML of estimated link parameters (identified.yaml); empty: the URDF values',
            read_only=False))
        self.declare_parameter('free_joints', Parameter.Type.STRING_ARRAY, describe(
            'Joints the experiment leaves free, the others are held; unset: all',
            read_only=False))
        self.declare_parameter('fall_limit', 0.5, describe(
            'Fall guard: largest excursion of a free joint from q0 [rad]', False, 1e-3, 10.0))
        self.declare_parameter('coulomb_compensation', [0.0] * n, describe(
            'Coulomb friction compensated on each free joint in gravity, proportional and '
            'tracking, c tanh(dq / coulomb_velocity) from the measured velocities; in move '
            'as the plan says: brought in up to 1.5 times while the reference rests '
            '6 / sqrt(hold_kp), back to it along the way, out at the goal [N.m]',
            read_only=False))
        self.declare_parameter('coulomb_velocity', 0.05, describe(
            'Width of the Coulomb compensation [rad/s]', False, 1e-6, 1e3))
        # 0.5 rad: the prior's gravity error shows as a tracking error under the hold's gains
        # (0.14 rad on the light link of the unequal 2-DOF arm, its prior 12 % off).
        self.declare_parameter('move_tolerance', 0.5, describe(
            'Fall guard of move: largest tracking error of a joint beyond the offset the move '
            'started at [rad]', False, 1e-3, 10.0))
        self.declare_parameter('velocity_guard', 0.95, describe(
            "Velocity guard: the share of each joint's velocity limit (the arm file's "
            "velocity_limits, else its URDF's; none on a joint that states none) beyond which "
            'a law or a move is stopped and the arm held where it is, before the robot stops '
            'itself with a reflex; 0: off [-]', True, 0.0, 1.0))
        self.declare_parameter('state_timeout', 1.0, describe(
            'Watchdog: no joint state for this long is stale; if the arm ran on meanwhile, '
            'the controller holds it where the states resume [s]', True, 1e-3, 60.0))

    def _values(self) -> dict:
        # free_joints is typed without a default (an empty list would type as bytes).
        return {name: self.get_parameter_or(name, Parameter(name, value=None)).value
                for name in DYNAMIC}

    def _apply(self, values: dict) -> ControlConfig:
        """Validate a full set of dynamic values, update the model, return the config."""
        n = self.arm.dof
        free_names = list(values['free_joints'] or [])
        unknown = [name for name in free_names if name not in self.arm.joint_names]
        if unknown:
            raise NatoscError(f'free_joints: no such joints {unknown}; the arm has '
                              f'{list(self.arm.joint_names)}')
        free = (np.array([name in free_names for name in self.arm.joint_names])
                if free_names else np.ones(n, dtype=bool))
        config = ControlConfig(
            mode=values['mode'], kp=float(values['kp']), kv=float(values['kv']),
            hold_kp=float(values['hold_kp']), hold_kv=float(values['hold_kv']),
            q0=self._centre(values), free=free,
            fall_limit=float(values['fall_limit']),
            coulomb=_compensation(values['coulomb_compensation'], n),
            coulomb_velocity=float(values['coulomb_velocity']),
            move_tolerance=float(values['move_tolerance'])).validated(n)
        factors = Factors(np.array(values['gravity_factors'], dtype=float),
                          np.array(values['inertia_factors'], dtype=float))
        estimates, offset = self.model.prior, np.array(self.arm.torque_offset, dtype=float)
        interface = self._given_interface
        if values['estimates_file']:
            path = find_config(values['estimates_file'])
            estimates, offset = load_estimates(path, self.arm), load_offsets(path, self.arm)
            vendor = load_vendor_estimate(path, self.arm)
            if vendor is not None and interface.compensates and not interface.known:
                # The robot's own gravity, as the identification's measured torques told it.
                interface = interface.with_parameters(*vendor)
        self.model.update(estimates, factors, offset)
        self.interface = interface
        return config

    def _centre(self, values: dict) -> np.ndarray:
        """Give q0: as set; unset, where the arm is for a hold, else upright (zeros)."""
        if values['q0']:
            return np.array(values['q0'], dtype=float)
        if values['mode'] == 'move':
            raise NatoscError('mode move needs q0, the pose to move to [rad]')
        if values['mode'] == 'hold' and self._last_q is not None:
            return self._last_q.copy()
        return np.zeros(self.arm.dof)

    def _on_set_parameters(self, parameters: List[Parameter]) -> SetParametersResult:
        with self.lock:
            return self._set(parameters)

    def _set(self, parameters: List[Parameter]) -> SetParametersResult:
        if self._following:
            # The parameter follows a hold the controller already made (_hold_here): nothing
            # to validate, and no estimates_file to re-read from disk in the state callback.
            return SetParametersResult(successful=True)
        values = self._values()
        for parameter in parameters:
            if parameter.name in DYNAMIC:
                values[parameter.name] = parameter.value
        previous = (self.model.estimate, self.model.factors, self.model.offset)
        interface = self.interface
        changed = {parameter.name for parameter in parameters}
        try:
            config = self._apply(values)
            move = None
            # The move's dwells follow its friction compensation and gain: a change of either
            # plans it again, from the reference.
            if config.mode == 'move' and (self.config.mode != 'move' or changed & {
                    'q0', 'mode', 'coulomb_compensation', 'hold_kp'}):
                move = self._plan_move(config)
        except NatoscError as err:
            self.model.update(*previous)
            self.interface = interface
            return SetParametersResult(successful=False, reason=str(err))
        if move is not None:
            # Its clock is the arm's (stamps), from the state it was planned from: the next
            # state answered is one step along it. Started at that next state instead, the
            # reference lagged the arm by a step, and the stiff hold pulled it back by
            # hold_kp v dt at the takeover.
            self.move, self._move_started, self._moved = move, self._last_stamp, False
            self._move_offset = self._move_missing = None
            law = self._law if self._takeover is not None else self.config
            if law.mode in LAWS:
                # Planned here for its limits; planned again, where the swing turns, when
                # it takes over there.
                self._law = law
                self._takeover = SwingTurn(np.diag(self.model.mass_matrix(self._last_q)),
                                           self._last_stamp + LONGEST_WAIT)
                # The swing's peak over the states already answered, not only the wait's.
                self._takeover.peak = max((self._takeover.energy(dq) for *_, dq, _
                                           in self._history), default=0.0)
        if config.mode != 'move':
            self._takeover = None
        if config.mode == 'hold' and (self.config.mode != 'hold' or 'q0' in changed):
            # A hold asked for (or moved) by a user goes to q0: the place to put the arm.
            # Only the fall guard holds elsewhere, where it caught the arm.
            self.hold_target = config.q0.copy()
        self.config = config
        # Every state after the last one answered gets the new configuration: the stamp lets
        # a recorder tell the experiment's samples from the hold's, however far behind it is.
        self._event('configured', self._answered, mode=config.mode, changed=sorted(changed))
        return SetParametersResult(successful=True)

    def _plan_move(self, config: ControlConfig) -> Move:
        """Plan the move to config's q0 from the reference now, or from the arm's state."""
        goal, hold_kp = config.q0, config.hold_kp
        if self._last_q is None:
            raise MoveRefused('no joint state yet: the arm is not there to move')
        if self.config.mode == 'move' and self.move is not None and self._takeover is None:
            elapsed = self._last_stamp - self._move_started
            reference, velocity, _ = self.move.at(elapsed)
        elif self.config.mode == 'hold':
            reference, velocity = self.hold_target, np.zeros(self.arm.dof)
        else:
            reference = None
        if reference is None:
            start, velocity = self._last_q, self._last_dq
        else:
            # Bumpless: the arm stands off its reference by the hold's steady error (the
            # model's error over the gain). The move starts where the new gain pulls as hard
            # as the old one did, so that the torque does not step: a stiffer placement hold
            # from the same reference kicked a light link to 1.2 rad/s.
            q = self._last_q
            # A softer new gain would push the start past the arm: then from the reference.
            ratio = min(1.0, self.config.hold_kp / hold_kp) if hold_kp > 0.0 else 1.0
            start = q - ratio * (q - reference)
        return plan_move(start, goal, self.move_limits, velocity,
                         torque=self.model.inverse_dynamics,
                         dwell=friction_dwell(config.coulomb, hold_kp))

    def _take_over(self, stamp: float, q: np.ndarray, dq: np.ndarray) -> None:
        """Start the asked-for move from this state, where the swing turned, with the feed."""
        law, self._takeover = self._law, None
        try:
            move = plan_move(q, self.config.q0, self.move_limits, dq,
                             torque=self.model.inverse_dynamics,
                             dwell=friction_dwell(self.config.coulomb,
                                                  self.config.hold_kp))
        except MoveRefused as err:
            # Planned from a state a swing earlier, it passed; from here it does not.
            self._hold_here(q)
            self._event('fall', stamp, mode='move', positions=q.tolist(),
                        cause=f'the move could not take over the swing: {err}')
            return
        self.move, self._move_started = move, stamp
        self._move_missing = self._missing_torque(law)

    def _missing_torque(self, law) -> Optional[np.ndarray]:
        """Estimate the torque the model misses on the arm now, from the latest states."""
        if len(self._history) < 2:
            return None
        stamps, q, dq, tau = (np.array(column) for column in zip(*self._history))
        # The law's own compensation of the friction it expects is in the torques; the move
        # compensates friction itself, as its plan says.
        friction = (None if law.coulomb is None else
                    np.array([coulomb_compensation(law, v) for v in dq]))
        return missing_torque(self.model, stamps, q, dq, tau, friction)

    def _reference(self, stamp: float, q: np.ndarray):
        """Give the move's reference at a state's stamp; say ``moved`` when it arrives."""
        if self._move_offset is None and stamp < self._move_started:
            # The arm's clock went back (a restart) since the state the move was planned from.
            self._move_started = stamp
        elapsed = stamp - self._move_started
        reference = self.move.at(elapsed)
        if self._move_offset is None:
            # Where the hold stood off its target (its steady error) is no tracking error:
            # the fall guard watches what the move adds to it.
            self._move_offset = q - reference[0]
        if elapsed >= self.move.duration and not self._moved:
            self._moved = True
            self.hold_target = self.move.goal.copy()
            self._event('moved', stamp, duration=self.move.duration, brake=self.move.brake,
                        dwell=self.move.dwell, started=self._move_started,
                        goal=self.move.goal.tolist())
        return reference

    def _on_joint_state(self, msg: JointState) -> None:
        try:
            stamp, q, dq, _ = self._reader.read(msg)
        except NatoscError as err:
            self.get_logger().error(f'ignoring joint state: {err}', throttle_duration_sec=1.0)
            return
        tau = self.answer(stamp, q, dq)
        self.command_publisher.publish(self._writer.write(tau, msg.header.stamp))

    def answer(self, stamp: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """
        Compute the command answering one joint state, with the watchdog and the fall guard.

        :param stamp: The state's stamp [s].
        :param q: Joint positions [rad].
        :param dq: Joint velocities [rad/s].
        :return: The command: the joint torques, within the effort limits, less what the
            arm adds to them (``command_interface``) [N.m].
        """
        now = time.monotonic()
        if not self._stale and self._last_state_wall is not None:
            # Also here, not only in the timer: after a stall of this node's own executor,
            # whether the queued state or the timer is served first is the executor's choice.
            self._check_stale(now)
        self._last_state_wall = now
        if self._stale:
            self._stale = False
            self._resume(stamp, q)
        if self._last_stamp is not None and stamp < self._last_stamp:
            # The arm's clock went back (a restart): its earlier states are another run's.
            self._history.clear()
        if self._last_stamp is not None and stamp > self._last_stamp:
            self._interval = stamp - self._last_stamp
        self._last_stamp = stamp
        self._last_q, self._last_dq = q, dq
        if self._hold_first:
            self._hold_first = False
            if self.config.mode == 'hold' and not self._values()['q0']:
                self._hold_at_start(q)
        if self._takeover is not None and self._takeover.due(stamp, q, dq):
            self._take_over(stamp, q, dq)
        # Until the move takes over, the law it replaces runs, with its guards.
        config = self.config if self._takeover is None else self._law
        reference = None
        if config.mode == 'move' and self.move is not None:
            reference = self._reference(stamp, q)
        watched = None if reference is None else reference[0] + self._move_offset
        joint = fallen_joint(config, q, watched)
        if joint is not None:
            self._trip(joint, stamp, q, watched, config=config)
            config, reference = self.config, None
        else:
            joint = overspeed_joint(config.mode, dq, self.velocity_guard)
            if joint is not None:
                self._trip(joint, stamp, q, speed=dq, config=config)
                config, reference = self.config, None
        compensation = None
        if reference is not None:
            elapsed = stamp - self._move_started
            if config.coulomb is not None:
                compensation = coulomb_compensation(
                    config, dq, self.move.friction_share(elapsed, config.coulomb_velocity))
            if self._move_missing is not None:
                # The torque the model missed at the takeover: the move's PD takes it up as
                # the feed fades, instead of in one step.
                compensation = fade(elapsed / self.move.duration) * self._move_missing \
                    + (0.0 if compensation is None else compensation)
        tau = control_torque(self.model, config, q, dq, self.hold_target, self.limits,
                             compensation=compensation, reference=reference)
        self._answered = stamp
        self._history.append((stamp, q, dq, tau))
        if config.mode == 'off':
            # No command at all: a gravity compensated robot then holds itself up, as its
            # own driver does with no controller.
            return tau
        return self.interface.command(tau, q)

    def answer_in_process(self, lock) -> Callable[[float, np.ndarray, np.ndarray],
                                                  np.ndarray]:
        """
        Stop listening on ``/joint_states``: the arm's driver, in this process, asks instead.

        As ros2_control's controller manager calls its controllers in the driver's cycle:
        no message, no second wake-up per cycle, at 1 kHz on a small machine.

        :param lock: The driver's cycle lock (re-entrant), held while it calls; parameter
            changes take it too.
        :return: :meth:`answer`, for the driver to call with each state it reads.
        """
        self.lock = lock
        if self._subscription is not None:
            self.destroy_subscription(self._subscription)
            self._subscription = None
        return self.answer

    def _hold_at_start(self, q: np.ndarray) -> None:
        """Hold the arm where its first state is; q0 follows, for the next user."""
        self.hold_target = q.copy()
        self.config = replace(self.config, q0=q.copy())
        self._following = True
        try:
            self.set_parameters([Parameter('q0', value=q.tolist())])
        finally:
            self._following = False

    def _hold_here(self, q: np.ndarray) -> None:
        """Switch to ``hold`` at q from this state on; the mode parameter follows."""
        self._takeover = None
        if self.config.mode != 'hold':
            self._event('configured', self._answered, mode='hold', changed=['mode'])
        self.hold_target = q.copy()
        self.config = self.config.holding()
        if self.get_parameter('mode').value != 'hold':
            self._following = True
            try:
                self.set_parameters([Parameter('mode', value='hold')])
            finally:
                self._following = False

    def _trip(self, joint: int, stamp: float, q: np.ndarray,
              reference: Optional[np.ndarray] = None,
              speed: Optional[np.ndarray] = None,
              config: Optional[ControlConfig] = None) -> None:
        name = self.arm.joint_names[joint]
        # The configuration that ran: a law awaiting its move's takeover is still the law.
        config = self.config if config is None else config
        # The mode asked for: a move's, while its law ran until the takeover.
        mode = self.config.mode
        # Hold where it was caught: driving it back to q0 from a fall would be violent.
        self._hold_here(q)
        fields = {}
        if speed is not None:
            limit = self.velocity_guard[joint]
            excursion = float(q[joint] - config.q0[joint])
            what = (f'{name} at {speed[joint]:.3f} rad/s is faster than the velocity guard '
                    f'{limit:.3g} rad/s')
            fields = {'velocity': float(speed[joint]), 'velocity_guard': float(limit)}
        elif reference is not None:
            excursion = float(q[joint] - reference[joint])
            what = (f'{name} at {q[joint]:.3f} rad is {abs(excursion):.3f} rad from the '
                    f"move's reference {reference[joint]:.3f} (with the offset it started "
                    f'at; move_tolerance {config.move_tolerance})')
        else:
            excursion = float(q[joint] - config.q0[joint])
            what = (f'{name} at {q[joint]:.3f} rad is more than {config.fall_limit} '
                    f'rad from q0 = {config.q0[joint]:.3f}')
        self.get_logger().warning(f'fall guard: {what} in {mode}; holding the arm')
        self._event('fall', stamp, joint=name, mode=mode, positions=q.tolist(),
                    excursion=excursion, cause=what, **fields)

    def _resume(self, stamp: float, q: np.ndarray) -> None:
        mode = self.config.mode
        gap = None if self._answered is None else stamp - self._answered
        # In lockstep (or when the arm stalled with this node) the arm's clock waited for the
        # command: the loop is whole in the arm's time and the law goes on. Otherwise the arm
        # ran on the last command, or on its driver's brake, or restarted (its clock went
        # back), and the law's loop is broken.
        waited = (gap is not None and self._interval is not None
                  and 0.0 <= gap <= 1.5 * self._interval)
        holding = mode != 'off' and not waited
        if holding:
            # Where the arm is now: driving it back to where the law left it would be violent.
            self._hold_here(q)
            ran = 'an unknown time' if gap is None else f'{gap:.3f} s'
            self.get_logger().warning(
                f'joint states resumed after the arm ran {ran} unanswered: holding it at '
                f'{np.round(q, 4).tolist()} rad instead of resuming {mode}')
        elif mode == 'off':
            self.get_logger().warning('joint states resumed; mode off: nothing to hold')
        else:
            self.get_logger().warning(
                f'joint states resumed; the arm waited for the commands: {mode} goes on')
        self._event('states_resumed', stamp, holding=holding, mode=mode, gap=gap,
                    positions=q.tolist())

    def _on_watchdog_timer(self) -> None:
        if self._last_state_wall is None or self._stale:
            return
        self._check_stale(time.monotonic())

    def _check_stale(self, now: float) -> None:
        age = now - self._last_state_wall
        if age > self._state_timeout:
            self._stale = True
            self.get_logger().error(f'joint states stale for {age:.2f} s: no command can go '
                                    'out until they resume')
            # The stamp is the last state answered: the loop's last whole sample.
            self._event('stale', self._answered, age=age)

    def _event(self, kind: str, stamp, **fields) -> None:
        self.event_publisher.publish(String(data=json.dumps(
            {'event': kind, 'stamp': stamp, **fields})))


def main(args=None) -> int:
    """
    Run the controller until interrupted.

    :param args: Command line arguments for rclpy.
    :return: Process exit code: 0, or 1 if the arm, estimates or a parameter is invalid.
    """
    return run_node(ControllerNode, 'controller', args)
