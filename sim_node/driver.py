"""
What a simulated arm's driver does, whatever engine runs its physics; no ROS.

:class:`DriverWorld` holds the behaviour a real arm's driver adds to the rigid-body model,
the same on every engine: the command clamped to the effort limits, delayed by
``command_delay`` and given torque ripple, the joint drive's torque offset added to it, the
brakes' switching, and the read-out once per time step (encoder quantisation, noise, the
differenced and filtered velocities, :class:`ArmState`). An engine (``world.py``: pybullet,
``mujoco_world.py``: MuJoCo) fills in how the torque moves the joints: the substeps, the
friction, the brake torque, the true positions, ``g(q)`` and ``A(q)``.
"""

from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass
import math
from typing import Optional, Sequence, Tuple

from natosc_ros.core import (all_finite, ArmDescription, CommandError,
                             default_initial_positions)
from natosc_ros.core.dynamics.interface import TorqueInterface
import numpy as np

VELOCITY_SOURCES = ('exact', 'difference')

#: What ``joint_states.effort`` reports: the command the driver applied, or the joint torque
#: a torque sensor measures (the motors' torque with all the robot adds).
EFFORT_STATES = ('command', 'measured')


@dataclass(frozen=True)
class WorldOptions:
    """
    What a real arm adds to the rigid-body model.

    :ivar position_noise: Standard deviation of the measured joint positions [rad].
    :ivar viscous_friction: Per joint viscous friction [N.m.s/rad], added to the arm file's
        ``damping`` (empty: none; one value: the same on every joint).
    :ivar coulomb_friction: Per joint Coulomb friction [N.m], added to the arm file's
        ``frictionloss`` (empty: none; one value: the same on every joint).
    :ivar seed: Seed of the position and effort noise.
    :ivar gui: Open the engine's GUI (pybullet only; needs a display).
    :ivar physics_substeps: Engine steps per time step, the command held over them.
    :ivar velocity_source: ``exact`` (the engine's joint velocities) or ``difference`` (the
        backward difference of the measured positions over the time step).
    :ivar velocity_cutoff: Cutoff of the first-order low-pass on the differenced velocities
        [Hz] (0: none; ``difference`` only).
    :ivar encoder_resolution: Quantum of the measured positions [rad] (0: none).
    :ivar effort_noise: Standard deviation of the torque ripple added to the applied torque
        [N.m] (0: none).
    :ivar command_delay: Steps between a command and the step it acts in (0: the next step).
    :ivar interface: What the robot adds to every command (its vendor model's gravity, at
        every substep); None: nothing (a full torque interface).
    :ivar effort_state: ``command`` (the command, clamped on a full interface; a gravity
        compensated robot clamps the sum instead) or ``measured`` (the motors' torque, what
        the robot adds, the ripple and the offset included, averaged over the step).
    """

    position_noise: float = 0.0
    viscous_friction: Sequence[float] = ()
    coulomb_friction: Sequence[float] = ()
    seed: int = 0
    gui: bool = False
    physics_substeps: int = 1
    velocity_source: str = 'exact'
    velocity_cutoff: float = 0.0
    encoder_resolution: float = 0.0
    effort_noise: float = 0.0
    command_delay: int = 0
    interface: Optional[TorqueInterface] = None
    effort_state: str = 'command'


@dataclass(frozen=True)
class ArmState:
    """
    One read-out of the arm, as a joint-state publisher would report it.

    :ivar time: Simulated time since the world was created; resets do not rewind it [s].
    :ivar position: Measured joint positions (quantised and noisy, if so configured) [rad].
    :ivar velocity: Joint velocities, exact or differenced from the measured positions
        [rad/s].
    :ivar effort: The last step's command (``effort_state`` ``command``: clamped on a full
        interface, without the ripple, the offset or what the robot adds), or its measured
        joint torque (``measured``) [N.m].
    :ivar steps: Physics steps since the world was created.
    """

    time: float
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    steps: int


class DriverWorld(ABC):
    """
    A torque-controlled arm with a fixed time step: the driver's half, engine-independent.

    The engine's half is the abstract methods: :meth:`_open` builds the physics,
    :meth:`_advance` holds a torque over the substeps of one time step (with the friction,
    and the brake while :attr:`braked`), :meth:`_place`, :meth:`_joint_states`,
    :meth:`_gravity`, :meth:`_inertia` and :meth:`close`.
    """

    #: The engine's name, as the ``engine`` parameter spells it.
    engine = ''

    def __init__(self, arm: ArmDescription, time_step: Optional[float] = None,
                 options: WorldOptions = WorldOptions()):
        """
        Check the options, build the engine's arm and put it at the paper's displacement.

        :param arm: The arm to simulate (its URDF and drive keys carry the true parameters).
        :param time_step: Physics time step [s]; default: the arm file's.
        :param options: Substeps, noise, friction, delay and the velocity read-out.
        :raises CommandError: If an option is out of range or a friction vector has the
            wrong length or a negative entry.
        :raises ArmFileError: If the engine cannot simulate a key of the arm file.
        """
        self.arm = arm
        self.options = options
        self.time_step = float(time_step if time_step is not None else arm.time_step)
        n = arm.dof
        # The drive's friction is the arm file's plus the simulator's options.
        self._viscous = np.asarray(arm.damping, dtype=float) + _per_joint(
            options.viscous_friction, n, 'viscous_friction')
        self._coulomb = np.asarray(arm.frictionloss, dtype=float) + _per_joint(
            options.coulomb_friction, n, 'coulomb_friction')
        self._armature = np.array(arm.armature, dtype=float)
        # None without an offset, so that the step adds nothing (and costs nothing) then.
        offset = np.array(arm.torque_offset, dtype=float)
        self._offset = offset if offset.any() else None
        self._noise = _non_negative(options.position_noise, 'position_noise', 'rad')
        self._resolution = _non_negative(options.encoder_resolution, 'encoder_resolution',
                                         'rad')
        self._effort_noise = _non_negative(options.effort_noise, 'effort_noise', 'N.m')
        cutoff = _non_negative(options.velocity_cutoff, 'velocity_cutoff', 'Hz')
        self._substeps = _count(options.physics_substeps, 'physics_substeps', low=1)
        self._delay = _count(options.command_delay, 'command_delay', low=0)
        if options.velocity_source not in VELOCITY_SOURCES:
            raise CommandError(f'velocity_source must be one of {VELOCITY_SOURCES}, '
                               f'got {options.velocity_source!r}')
        self._differenced = options.velocity_source == 'difference'
        if options.effort_state not in EFFORT_STATES:
            raise CommandError(f'effort_state must be one of {EFFORT_STATES}, got '
                               f'{options.effort_state!r}')
        self._measures = options.effort_state == 'measured'
        interface = options.interface
        if interface is not None and interface.vendor is not None and \
                interface.vendor.joint_names != arm.joint_names:
            raise CommandError(f'vendor_model {interface.vendor.source}: its joints '
                               f"{list(interface.vendor.joint_names)} are not the arm's "
                               f'{list(arm.joint_names)}')
        #: The robot's own gravity model, added at every substep; None: a full interface.
        self._vendor = interface if interface is not None and interface.compensates else None
        # The matched-pole (impulse invariant) discretisation of 1 / (1 + s / (2 pi fc)):
        # its pole exp(-2 pi fc dt) is the continuous filter's, at any cutoff and step.
        self._smoothing = (1.0 - math.exp(-2.0 * math.pi * cutoff * self.time_step)
                           if cutoff > 0.0 else 1.0)
        self._rng = np.random.default_rng(options.seed)
        # A stream of its own, so that turning the ripple on leaves the position noise as it
        # was for the same seed.
        self._effort_rng = np.random.default_rng([options.seed, 1])
        # Commands not yet applied, oldest first; no torque until the first one arrives.
        self._pending = deque(np.zeros(n) for _ in range(self._delay))
        self._limits = np.array(arm.effort_limits, dtype=float)
        self._effort = np.zeros(n)
        self._measured = None
        self._velocity_estimate = np.zeros(n)
        self._state = None
        self._steps = -1
        self._braked = False
        self._open()
        self.reset(default_initial_positions(n))

    @property
    def substep(self) -> float:
        """
        Give the engine's step.

        :return: ``time_step / physics_substeps`` [s].
        """
        return self.time_step / self._substeps

    @property
    def dof(self) -> int:
        """
        Count the simulated joints.

        :return: Number of actuated joints.
        """
        return self.arm.dof

    @property
    def effort_limits(self) -> np.ndarray:
        """
        Give the torque limits applied to every command.

        :return: Per joint limit [N.m] (a copy).
        """
        return self._limits.copy()

    @property
    def braked(self) -> bool:
        """
        Tell whether the brakes hold the joints.

        :return: True between :meth:`set_brake` (True) and :meth:`set_brake` (False).
        """
        return self._braked

    def set_brake(self, engaged: bool) -> None:
        """
        Engage or release the joint brakes.

        While engaged the motors are off (the commands given to :meth:`step` do nothing, the
        torque offset is not applied and ``effort`` reads zero) and each joint's brake
        resists its motion with up to its effort limit: within that it brings the joint to
        rest and holds it there, against gravity; beyond it the joint slips. The friction
        acts as always. Engaging drops the commands queued by ``command_delay``, as a driver
        that stops its motors does; after the release the delay starts again with zero
        torque.

        :param engaged: True to brake, False to release.
        """
        engaged = bool(engaged)
        if engaged and not self._braked:
            self._pending = deque(np.zeros(self.dof) for _ in range(self._delay))
        self._braked = engaged

    def reset(self, positions: Sequence[float]) -> ArmState:
        """
        Put the arm at rest at the given joint positions.

        The clock goes on: simulated time never runs backwards for ``/clock`` users, and a
        reset takes one time step, so that no two different states share a stamp. The
        differenced velocity restarts at zero (the arm is at rest; a driver would see the
        jump, but a reset is the simulator's, not the arm's). Delayed commands stay queued,
        as they would in a real arm's command path.

        :param positions: Joint positions [rad].
        :return: The state after the reset.
        :raises CommandError: If the vector has the wrong length or non-finite entries.
        """
        q = _check_vector(positions, self.dof, 'initial positions')
        self._place(q)
        self._effort = np.zeros(self.dof)
        self._steps += 1
        self._measured = None
        self._velocity_estimate = np.zeros(self.dof)
        return self._sample()

    def clamp(self, effort: Sequence[float]) -> np.ndarray:
        """
        Clamp a torque command to the effort limits.

        A gravity compensated robot limits the sum it applies (:meth:`_motor_torque`), not
        the command alone: there the command is only checked.

        :param effort: Commanded joint torques [N.m].
        :return: The torques the motors can apply [N.m].
        :raises CommandError: If the vector has the wrong length or non-finite entries.
        """
        tau = _check_vector(effort, self.dof, 'effort command')
        if self._vendor is not None:
            return tau
        # Not np.clip: its Python wrapper costs twice the two ufuncs on a few joints.
        return np.minimum(np.maximum(tau, -self._limits), self._limits)

    def step(self, effort: Sequence[float]) -> ArmState:
        """
        Apply a torque command for one time step.

        The motor torque is the command clamped to the effort limits; with ``command_delay``
        d it is the command given d calls earlier (zero torque before there was one). The
        torque ripple (``effort_noise``: Gaussian, drawn once per time step) and the arm
        file's ``torque_offset`` are added to it, and the engine's viscous and Coulomb
        friction act on top. The torque is held over the ``physics_substeps`` engine steps of
        ``time_step / physics_substeps`` each; a gravity compensated interface adds its
        vendor model's gravity at each substep's pose, as the robot's own loop does, and the
        motors clamp the sum to the effort limits. While the brakes are engaged
        (:meth:`set_brake`) the command is checked but not applied.

        :param effort: Commanded joint torques [N.m].
        :return: The state after the step.
        :raises CommandError: If the vector has the wrong length or non-finite entries; the
            arm does not move then, and the command is not queued.
        """
        tau = self.clamp(effort)
        if self._braked:
            tau = np.zeros(self.dof)
        elif self._delay:
            self._pending.append(tau)
            tau = self._pending.popleft()
        applied = tau
        if not self._braked:
            if self._effort_noise > 0.0:
                applied = tau + self._effort_rng.normal(0.0, self._effort_noise,
                                                        size=tau.shape)
            if self._offset is not None:
                applied = applied + self._offset
        motors = self._advance(applied)
        # The driver reports the command it applied, without the ripple, the offset or the
        # robot's own gravity; a torque sensor measures what the motors applied.
        self._effort = motors if self._measures else tau
        self._steps += 1
        return self._sample()

    def _sample(self) -> ArmState:
        # One read-out per time step, as a driver samples its encoders once per cycle.
        q, dq = self._joint_states()
        # The encoder quantises the true angle; the noise (electrical, estimation) comes after.
        if self._resolution > 0.0:
            q = np.round(q / self._resolution) * self._resolution
        if self._noise > 0.0:
            q = q + self._rng.normal(0.0, self._noise, size=q.shape)
        if self._differenced:
            if self._measured is not None:
                raw = (q - self._measured) / self.time_step
                self._velocity_estimate = (self._velocity_estimate
                                           + self._smoothing * (raw - self._velocity_estimate))
            dq = self._velocity_estimate.copy()
        self._measured = q
        effort = self._effort.copy()
        q = q.copy()
        for array in (q, dq, effort):
            array.setflags(write=False)
        self._state = ArmState(time=self._steps * self.time_step, position=q, velocity=dq,
                               effort=effort, steps=self._steps)
        return self._state

    def state(self) -> ArmState:
        """
        Give the arm's latest read-out, the one the last step or reset returned.

        :return: Time [s], measured positions [rad], velocities [rad/s], applied effort
            [N.m] and step count; the arrays are read-only.
        """
        return self._state

    def true_positions(self) -> np.ndarray:
        """
        Read the joint positions without quantisation or noise.

        :return: Joint positions [rad].
        """
        return self._joint_states()[0]

    def true_velocities(self) -> np.ndarray:
        """
        Read the joint velocities of the physics, whatever the velocity source.

        :return: Joint velocities [rad/s].
        """
        return self._joint_states()[1]

    def holding_torque(self, positions: Sequence[float]) -> np.ndarray:
        """
        Compute the torque that holds the true arm still at a pose (the engine's own model).

        :param positions: Joint positions [rad].
        :return: ``g(q)``, the static holding torque, without the drive's offset [N.m].
        """
        return self._gravity(_check_vector(positions, self.dof, 'positions'))

    def mass_matrix(self, positions: Sequence[float]) -> np.ndarray:
        """
        Compute the joint-space inertia matrix of the true arm.

        :param positions: Joint positions [rad].
        :return: ``A(q)``, with the armature on its diagonal [kg.m^2].
        """
        return self._inertia(_check_vector(positions, self.dof, 'positions'))

    def __enter__(self) -> 'DriverWorld':
        """
        Use the world as a context manager.

        :return: The world.
        """
        return self

    def __exit__(self, *exc) -> None:
        """Close the engine on leaving the context."""
        self.close()

    @abstractmethod
    def _open(self) -> None:
        """Build the engine's arm from ``self.arm``; clean up after itself if it fails."""

    def _motor_torque(self, applied: np.ndarray, q: np.ndarray) -> np.ndarray:
        """
        Give the motors' torque in one substep: the command and what the robot adds to it.

        :param applied: Motor torque, ripple and offset included (zero while braked) [N.m].
        :param q: The substep's true joint positions [rad].
        :return: ``applied + g_v(q)`` within the effort limits; ``applied`` on a full
            interface or while braked (the motors are off) [N.m].
        """
        if self._vendor is None or self._braked:
            return applied
        total = applied + self._vendor.gravity(q)
        return np.minimum(np.maximum(total, -self._limits), self._limits)

    @abstractmethod
    def _advance(self, applied: np.ndarray) -> np.ndarray:
        """
        Hold a torque over the substeps of one time step, friction (and brakes) acting.

        :param applied: Motor torque, ripple and offset included (zero while braked) [N.m].
        :return: The motors' torque (:meth:`_motor_torque`) averaged over the substeps [N.m].
        """

    @abstractmethod
    def _place(self, q: np.ndarray) -> None:
        """
        Put the joints at rest at a pose.

        :param q: Joint positions [rad].
        """

    @abstractmethod
    def _joint_states(self) -> Tuple[np.ndarray, np.ndarray]:
        """
        Read the engine's joints.

        :return: True positions [rad] and velocities [rad/s], in ``arm.joint_names`` order.
        """

    @abstractmethod
    def _gravity(self, q: np.ndarray) -> np.ndarray:
        """
        Compute the true arm's gravity torque.

        :param q: Joint positions [rad].
        :return: ``g(q)`` [N.m].
        """

    @abstractmethod
    def _inertia(self, q: np.ndarray) -> np.ndarray:
        """
        Compute the true arm's joint-space inertia matrix.

        :param q: Joint positions [rad].
        :return: ``A(q)`` [kg.m^2].
        """

    @abstractmethod
    def close(self) -> None:
        """Release the engine; the world cannot be used afterwards."""


def _check_vector(values: Sequence[float], size: int, what: str) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise CommandError(f'{what}: not a vector of numbers') from None
    if array.size != size:
        raise CommandError(f'{what}: expected {size} values, got {array.size}')
    if not all_finite(array):
        raise CommandError(f'{what}: non-finite value in {array.tolist()}')
    return array


def _per_joint(values: Sequence[float], size: int, what: str) -> np.ndarray:
    if len(values) == 0:
        return np.zeros(size)
    # One value for every joint, so that a preset file fits any arm.
    array = _check_vector(values, 1 if len(values) == 1 else size, what)
    if np.any(array < 0.0):
        raise CommandError(f'{what}: must be >= 0, got {array.tolist()}')
    return np.broadcast_to(array, (size,)).copy()


def _non_negative(value: float, what: str, unit: str) -> float:
    value = float(value)
    if not (math.isfinite(value) and value >= 0.0):
        raise CommandError(f'{what} must be >= 0 {unit}, got {value}')
    return value


def _count(value: int, what: str, low: int) -> int:
    try:
        whole = not isinstance(value, bool) and int(value) == value
    except (TypeError, ValueError, OverflowError):
        whole = False
    if not whole or value < low:
        raise CommandError(f'{what} must be an integer >= {low}, got {value!r}')
    return int(value)
