"""
The simulated torque-controlled arm: pybullet, no ROS.

This is the only place that knows the true parameters of the arm. Each :meth:`ArmWorld.step`
applies the commanded joint torques, clamped to the effort limits, plus the friction a real
arm has, and advances one fixed time step. Optionally (:class:`WorldOptions`, all off by
default) it also behaves as a real arm's driver does: the physics runs finer than the command
rate, the command acts some steps late and with torque ripple, and the positions are
quantised by the encoder, noisy, and differentiated into velocities. Its joints also have
brakes (:meth:`ArmWorld.set_brake`), which a driver applies when the commands stop.
"""

from collections import deque
from dataclasses import dataclass
import math
import os
import tempfile
from typing import Optional, Sequence

from natosc_ros.core import (all_finite, ArmDescription, CommandError,
                             default_initial_positions)
import numpy as np
import pybullet

VELOCITY_SOURCES = ('exact', 'difference')


@dataclass(frozen=True)
class WorldOptions:
    """
    What a real arm adds to the rigid-body model.

    :ivar position_noise: Standard deviation of the measured joint positions [rad].
    :ivar viscous_friction: Per joint viscous friction [N.m.s/rad] (empty: none; one value:
        the same on every joint).
    :ivar coulomb_friction: Per joint Coulomb friction [N.m] (empty: none; one value: the
        same on every joint).
    :ivar seed: Seed of the position and effort noise.
    :ivar gui: Open pybullet's GUI instead of DIRECT (needs a display).
    :ivar physics_substeps: pybullet steps per time step, the command held over them.
    :ivar velocity_source: ``exact`` (pybullet's joint velocities) or ``difference`` (the
        backward difference of the measured positions over the time step).
    :ivar velocity_cutoff: Cutoff of the first-order low-pass on the differenced velocities
        [Hz] (0: none; ``difference`` only).
    :ivar encoder_resolution: Quantum of the measured positions [rad] (0: none).
    :ivar effort_noise: Standard deviation of the torque ripple added to the applied torque
        [N.m] (0: none).
    :ivar command_delay: Steps between a command and the step it acts in (0: the next step).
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


@dataclass(frozen=True)
class ArmState:
    """
    One read-out of the arm, as a joint-state publisher would report it.

    :ivar time: Simulated time since the world was created; resets do not rewind it [s].
    :ivar position: Measured joint positions (quantised and noisy, if so configured) [rad].
    :ivar velocity: Joint velocities, exact or differenced from the measured positions
        [rad/s].
    :ivar effort: Motor torque applied during the last step (the clamped command, without
        the ripple) [N.m].
    :ivar steps: Physics steps since the world was created.
    """

    time: float
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    steps: int


class ArmWorld:
    """A pybullet arm under pure torque control with a fixed time step."""

    def __init__(self, arm: ArmDescription, time_step: Optional[float] = None,
                 options: WorldOptions = WorldOptions()):
        """
        Load the arm and configure the physics so that only gravity and torques act.

        :param arm: The arm to simulate (its URDF carries the true parameters).
        :param time_step: Physics time step [s]; default: the arm file's.
        :param options: Substeps, noise, friction, delay and the velocity read-out.
        :raises CommandError: If an option is out of range or a friction vector has the
            wrong length or a negative entry.
        """
        self.arm = arm
        self.options = options
        self.time_step = float(time_step if time_step is not None else arm.time_step)
        n = arm.dof
        self._viscous = _per_joint(options.viscous_friction, n, 'viscous_friction')
        # Plain floats for the substep loop, None without viscous friction.
        self._viscous_list = self._viscous.tolist() if self._viscous.any() else None
        self._coulomb = _per_joint(options.coulomb_friction, n, 'coulomb_friction')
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
        self._client = pybullet.connect(pybullet.GUI if options.gui else pybullet.DIRECT)
        try:
            self._body, self._joints = self._load(arm)
        except Exception:
            pybullet.disconnect(self._client)
            raise
        self._effort = np.zeros(n)
        self._measured = None
        self._velocity_estimate = np.zeros(n)
        self._state = None
        self._steps = -1
        self._braked = False
        self.reset(default_initial_positions(n))

    def _load(self, arm: ArmDescription):
        c = self._client
        pybullet.resetSimulation(physicsClientId=c)
        pybullet.setGravity(0.0, 0.0, -arm.gravity, physicsClientId=c)
        # Substeps are explicit stepSimulation calls, not numSubSteps: pybullet clears a
        # TORQUE_CONTROL torque after every stepSimulation call (not every internal substep),
        # so this is what lets the viscous friction be re-evaluated on every substep.
        pybullet.setPhysicsEngineParameter(fixedTimeStep=self.time_step / self._substeps,
                                           numSubSteps=0, physicsClientId=c)
        if arm.urdf_path is not None:
            body = pybullet.loadURDF(arm.urdf_path, useFixedBase=True,
                                     flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
                                     physicsClientId=c)
        else:
            # pybullet loads URDF from files only.
            with tempfile.NamedTemporaryFile('w', suffix='.urdf', delete=False) as f:
                f.write(arm.urdf)
            try:
                # Without URDF_USE_INERTIA_FROM_FILE pybullet would recompute the inertia
                # from the collision shapes and the true arm would not be the one described.
                body = pybullet.loadURDF(f.name, useFixedBase=True,
                                         flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
                                         physicsClientId=c)
            finally:
                os.unlink(f.name)
        by_name = {}
        for j in range(pybullet.getNumJoints(body, physicsClientId=c)):
            info = pybullet.getJointInfo(body, j, physicsClientId=c)
            # pybullet adds linear and angular damping of 0.04 by default: none on a real arm.
            pybullet.changeDynamics(body, j, linearDamping=0.0, angularDamping=0.0,
                                    jointDamping=0.0, physicsClientId=c)
            by_name[info[1].decode()] = j
        pybullet.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0,
                                physicsClientId=c)
        joints = [by_name[name] for name in arm.joint_names]
        for j, coulomb in zip(joints, self._coulomb):
            # The default velocity motors hold the joints; a force of 0 disables them.
            # A nonzero force turns the same motor into implicit (chatter-free) Coulomb
            # friction: it resists motion up to that torque. The motor persists across
            # stepSimulation calls, so it acts on every substep.
            pybullet.setJointMotorControl2(body, j, pybullet.VELOCITY_CONTROL,
                                           targetVelocity=0.0, force=float(coulomb),
                                           physicsClientId=c)
        return body, joints

    @property
    def dof(self) -> int:
        """
        Count the simulated joints.

        :return: Number of actuated joints.
        """
        return len(self._joints)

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

        While engaged the motors are off (the commands given to :meth:`step` do nothing and
        ``effort`` reads zero) and each joint's brake resists its motion with up to its
        effort limit: within that it brings the joint to rest in one substep and holds it
        there, against gravity; beyond it the joint slips. The friction acts as always.
        Engaging drops the commands queued by ``command_delay``, as a driver that stops its
        motors does; after the release the delay starts again with zero torque.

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
        for j, qj in zip(self._joints, q):
            pybullet.resetJointState(self._body, j, float(qj), 0.0, physicsClientId=self._client)
        self._effort = np.zeros(self.dof)
        self._steps += 1
        self._measured = None
        self._velocity_estimate = np.zeros(self.dof)
        return self._sample()

    def clamp(self, effort: Sequence[float]) -> np.ndarray:
        """
        Clamp a torque command to the effort limits.

        :param effort: Commanded joint torques [N.m].
        :return: The torques the motors can apply [N.m].
        :raises CommandError: If the vector has the wrong length or non-finite entries.
        """
        tau = _check_vector(effort, self.dof, 'effort command')
        # Not np.clip: its Python wrapper costs twice the two ufuncs on a few joints.
        return np.minimum(np.maximum(tau, -self._limits), self._limits)

    def step(self, effort: Sequence[float]) -> ArmState:
        """
        Apply a torque command for one time step.

        The motor torque is the command clamped to the effort limits; with ``command_delay``
        d it is the command given d calls earlier (zero torque before there was one). The
        torque ripple (``effort_noise``: Gaussian, drawn once per time step) is added to it,
        and viscous friction ``-b dq`` (explicit, from the velocity at the start of each
        substep) and Coulomb friction (implicit, in pybullet's joint motor) act on top. The
        torque is held over the ``physics_substeps`` pybullet steps of ``time_step /
        physics_substeps`` each. While the brakes are engaged (:meth:`set_brake`) the command
        is checked but not applied.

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
        if self._effort_noise > 0.0 and not self._braked:
            applied = tau + self._effort_rng.normal(0.0, self._effort_noise, size=tau.shape)
        # Plain floats in the substep loop: at 1 kHz with 10 substeps, numpy's per-call cost
        # on arrays of a few joints was most of the step (the same IEEE arithmetic).
        forces = applied.tolist()
        viscous = self._viscous_list
        body, joints, client = self._body, self._joints, self._client
        for _ in range(self._substeps):
            total = forces
            if viscous is not None or self._braked:
                speeds = [s[1] for s in pybullet.getJointStates(body, joints,
                                                                physicsClientId=client)]
                if viscous is not None:
                    total = [f - b * v for f, b, v in zip(forces, viscous, speeds)]
                if self._braked:
                    velocity = np.array(speeds)
                    total = (np.array(total)
                             + self._brake_torque(velocity, np.array(total))).tolist()
            # Set on every substep: pybullet forgets a TORQUE_CONTROL torque after each step.
            pybullet.setJointMotorControlArray(body, joints, pybullet.TORQUE_CONTROL,
                                               forces=total, physicsClientId=client)
            pybullet.stepSimulation(physicsClientId=client)
        # What the driver knows it applied: the ripple is not measured.
        self._effort = tau
        self._steps += 1
        return self._sample()

    def _brake_torque(self, velocity: np.ndarray, acting: np.ndarray) -> np.ndarray:
        # The torque that, with the others acting, leaves the joints at rest after this
        # substep (pybullet integrates semi-implicitly: v' = v + h A^-1 (tau - c - g)), as a
        # friction brake does up to its capacity. Explicit, not pybullet's velocity motor:
        # on a 2-DOF arm that motor, solved with one non-contact iteration, lets the joints
        # creep at about 1e-3 rad/s.
        h = self.time_step / self._substeps
        states = pybullet.getJointStates(self._body, self._joints, physicsClientId=self._client)
        q = [s[0] for s in states]
        stop = pybullet.calculateInverseDynamics(
            self._body, q, velocity.tolist(), (-velocity / h).tolist(),
            physicsClientId=self._client)
        return np.clip(np.array(stop) - acting, -self._limits, self._limits)

    def _sample(self) -> ArmState:
        # One read-out per time step, as a driver samples its encoders once per cycle.
        states = pybullet.getJointStates(self._body, self._joints, physicsClientId=self._client)
        q = np.array([s[0] for s in states])
        dq = np.array([s[1] for s in states])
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
        states = pybullet.getJointStates(self._body, self._joints, physicsClientId=self._client)
        return np.array([s[0] for s in states])

    def true_velocities(self) -> np.ndarray:
        """
        Read the joint velocities of the physics, whatever the velocity source.

        :return: Joint velocities [rad/s].
        """
        return self._velocity()

    def _velocity(self) -> np.ndarray:
        states = pybullet.getJointStates(self._body, self._joints, physicsClientId=self._client)
        return np.array([s[1] for s in states])

    def holding_torque(self, positions: Sequence[float]) -> np.ndarray:
        """
        Compute the torque that holds the arm still at a pose (pybullet's inverse dynamics).

        :param positions: Joint positions [rad].
        :return: ``g(q)``, the static holding torque [N.m].
        """
        q = _check_vector(positions, self.dof, 'positions')
        zeros = [0.0] * self.dof
        return np.array(pybullet.calculateInverseDynamics(
            self._body, q.tolist(), zeros, zeros, physicsClientId=self._client))

    def mass_matrix(self, positions: Sequence[float]) -> np.ndarray:
        """
        Compute the joint-space inertia matrix of the true arm.

        :param positions: Joint positions [rad].
        :return: ``A(q)`` [kg.m^2].
        """
        q = _check_vector(positions, self.dof, 'positions')
        return np.array(pybullet.calculateMassMatrix(self._body, q.tolist(),
                                                     physicsClientId=self._client))

    def close(self) -> None:
        """Disconnect from pybullet; the world cannot be used afterwards."""
        if self._client is not None and pybullet.isConnected(self._client):
            pybullet.disconnect(self._client)
        self._client = None

    def __enter__(self) -> 'ArmWorld':
        """
        Use the world as a context manager.

        :return: The world.
        """
        return self

    def __exit__(self, *exc) -> None:
        """Disconnect on leaving the context."""
        self.close()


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
