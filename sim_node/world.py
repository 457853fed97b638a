"""
The simulated torque-controlled arm: pybullet, no ROS.

This is the only place that knows the true parameters of the arm. Each :meth:`ArmWorld.step`
applies the commanded joint torques, clamped to the effort limits, plus the friction a real
arm has, and advances one fixed time step.
"""

from dataclasses import dataclass
import os
import tempfile
from typing import Optional, Sequence

from natosc_ros.core import ArmDescription, CommandError, default_initial_positions
import numpy as np
import pybullet


@dataclass(frozen=True)
class WorldOptions:
    """
    What a real arm adds to the rigid-body model.

    :ivar position_noise: Standard deviation of the measured joint positions [rad].
    :ivar viscous_friction: Per joint viscous friction [N.m.s/rad] (empty: none).
    :ivar coulomb_friction: Per joint Coulomb friction [N.m] (empty: none).
    :ivar seed: Seed of the position noise.
    :ivar gui: Open pybullet's GUI instead of DIRECT (needs a display).
    """

    position_noise: float = 0.0
    viscous_friction: Sequence[float] = ()
    coulomb_friction: Sequence[float] = ()
    seed: int = 0
    gui: bool = False


@dataclass(frozen=True)
class ArmState:
    """
    One read-out of the arm, as a joint-state publisher would report it.

    :ivar time: Simulated time since the world was created; resets do not rewind it [s].
    :ivar position: Measured joint positions (with noise, if any) [rad].
    :ivar velocity: Joint velocities [rad/s].
    :ivar effort: Motor torque applied during the last step (the clamped command) [N.m].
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
        :param options: Noise and friction.
        :raises CommandError: If a friction vector has the wrong length or a negative entry.
        """
        self.arm = arm
        self.time_step = float(time_step if time_step is not None else arm.time_step)
        n = arm.dof
        self._viscous = _per_joint(options.viscous_friction, n, 'viscous_friction')
        self._coulomb = _per_joint(options.coulomb_friction, n, 'coulomb_friction')
        if not (np.isfinite(options.position_noise) and options.position_noise >= 0.0):
            raise CommandError(f'position_noise must be >= 0 rad, got {options.position_noise}')
        self._noise = float(options.position_noise)
        self._rng = np.random.default_rng(options.seed)
        self._limits = np.array(arm.effort_limits, dtype=float)
        self._client = pybullet.connect(pybullet.GUI if options.gui else pybullet.DIRECT)
        try:
            self._body, self._joints = self._load(arm)
        except Exception:
            pybullet.disconnect(self._client)
            raise
        self._effort = np.zeros(n)
        self._steps = -1
        self.reset(default_initial_positions(n))

    def _load(self, arm: ArmDescription):
        c = self._client
        pybullet.resetSimulation(physicsClientId=c)
        pybullet.setGravity(0.0, 0.0, -arm.gravity, physicsClientId=c)
        pybullet.setPhysicsEngineParameter(fixedTimeStep=self.time_step, numSubSteps=0,
                                           physicsClientId=c)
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
            # friction: it resists motion up to that torque.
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

    def reset(self, positions: Sequence[float]) -> ArmState:
        """
        Put the arm at rest at the given joint positions.

        The clock goes on: simulated time never runs backwards for ``/clock`` users, and a
        reset takes one time step, so that no two different states share a stamp.

        :param positions: Joint positions [rad].
        :return: The state after the reset.
        :raises CommandError: If the vector has the wrong length or non-finite entries.
        """
        q = _check_vector(positions, self.dof, 'initial positions')
        for j, qj in zip(self._joints, q):
            pybullet.resetJointState(self._body, j, float(qj), 0.0, physicsClientId=self._client)
        self._effort = np.zeros(self.dof)
        self._steps += 1
        return self.state()

    def clamp(self, effort: Sequence[float]) -> np.ndarray:
        """
        Clamp a torque command to the effort limits.

        :param effort: Commanded joint torques [N.m].
        :return: The torques the motors can apply [N.m].
        :raises CommandError: If the vector has the wrong length or non-finite entries.
        """
        tau = _check_vector(effort, self.dof, 'effort command')
        return np.clip(tau, -self._limits, self._limits)

    def step(self, effort: Sequence[float]) -> ArmState:
        """
        Apply a torque command for one time step.

        The motor torque is the command clamped to the effort limits; viscous friction
        ``-b dq`` (explicit, from the velocity at the start of the step) and Coulomb friction
        (implicit, in pybullet's joint motor) act on top of it.

        :param effort: Commanded joint torques [N.m].
        :return: The state after the step.
        :raises CommandError: If the vector has the wrong length or non-finite entries; the
            arm does not move then.
        """
        tau = self.clamp(effort)
        total = tau
        if self._viscous.any():
            total = tau - self._viscous * self._velocity()
        pybullet.setJointMotorControlArray(self._body, self._joints, pybullet.TORQUE_CONTROL,
                                           forces=total.tolist(),
                                           physicsClientId=self._client)
        pybullet.stepSimulation(physicsClientId=self._client)
        self._effort = tau
        self._steps += 1
        return self.state()

    def state(self) -> ArmState:
        """
        Read the arm's state.

        :return: Time [s], measured positions [rad], velocities [rad/s], applied effort
            [N.m] and step count; the arrays are read-only copies.
        """
        states = pybullet.getJointStates(self._body, self._joints, physicsClientId=self._client)
        q = np.array([s[0] for s in states])
        dq = np.array([s[1] for s in states])
        if self._noise > 0.0:
            q = q + self._rng.normal(0.0, self._noise, size=q.shape)
        effort = self._effort.copy()
        for array in (q, dq, effort):
            array.setflags(write=False)
        return ArmState(time=self._steps * self.time_step, position=q, velocity=dq, effort=effort,
                        steps=self._steps)

    def true_positions(self) -> np.ndarray:
        """
        Read the joint positions without measurement noise.

        :return: Joint positions [rad].
        """
        states = pybullet.getJointStates(self._body, self._joints, physicsClientId=self._client)
        return np.array([s[0] for s in states])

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
    if not np.all(np.isfinite(array)):
        raise CommandError(f'{what}: non-finite value in {array.tolist()}')
    return array


def _per_joint(values: Sequence[float], size: int, what: str) -> np.ndarray:
    if len(values) == 0:
        return np.zeros(size)
    array = _check_vector(values, size, what)
    if np.any(array < 0.0):
        raise CommandError(f'{what}: must be >= 0, got {array.tolist()}')
    return array
