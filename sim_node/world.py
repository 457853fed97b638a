"""
The simulated torque-controlled arm on pybullet, no ROS.

This is the only place that knows the true parameters of the arm (with ``mujoco_world.py``,
the same arm on MuJoCo). Each :meth:`ArmWorld.step` applies the commanded joint torques,
clamped to the effort limits, plus the friction a real arm has, and advances one fixed time
step. Optionally (:class:`WorldOptions`, all off by default) it also behaves as a real arm's
driver does: the physics runs finer than the command rate, the command acts some steps late
and with torque ripple, and the positions are quantised by the encoder, noisy, and
differentiated into velocities. Its joints also have brakes (:meth:`ArmWorld.set_brake`),
which a driver applies when the commands stop. The driver's part is :mod:`.driver`'s,
shared by both engines; this module is pybullet's part.
"""

import os
import tempfile
from typing import Tuple

from natosc_ros.core import ArmDescription, ArmFileError
import numpy as np
import pybullet

# The driver's half, re-exported: callers import the world's options and state from here.
from .driver import (ArmState, DriverWorld, VELOCITY_SOURCES,  # noqa: F401
                     WorldOptions)


class ArmWorld(DriverWorld):
    """A pybullet arm under pure torque control with a fixed time step."""

    engine = 'pybullet'

    def _open(self) -> None:
        """Connect to pybullet and load the arm; refuse what pybullet cannot simulate."""
        if self._armature.any():
            # pybullet's multibody has no rotor inertia term: the arm would be lighter than
            # its file says, with nothing to show it.
            raise ArmFileError(self.arm.source, 'armature',
                               f'pybullet cannot simulate a joint armature (got '
                               f'{self._armature.tolist()} kg.m^2); run sim_node with '
                               '"engine: mujoco", or remove the key')
        # Plain floats for the substep loop, None without viscous friction.
        self._viscous_list = self._viscous.tolist() if self._viscous.any() else None
        self._client = pybullet.connect(pybullet.GUI if self.options.gui else pybullet.DIRECT)
        try:
            self._body, self._joints = self._load(self.arm)
        except Exception:
            pybullet.disconnect(self._client)
            raise

    def _load(self, arm: ArmDescription) -> Tuple[int, list]:
        c = self._client
        pybullet.resetSimulation(physicsClientId=c)
        pybullet.setGravity(0.0, 0.0, -arm.gravity, physicsClientId=c)
        # Substeps are explicit stepSimulation calls, not numSubSteps: pybullet clears a
        # TORQUE_CONTROL torque after every stepSimulation call (not every internal substep),
        # so this is what lets the viscous friction be re-evaluated on every substep.
        pybullet.setPhysicsEngineParameter(fixedTimeStep=self.substep,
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

    def _advance(self, applied: np.ndarray) -> np.ndarray:
        # Viscous friction -b dq is explicit, from the velocity at the start of each substep;
        # Coulomb friction is implicit, in pybullet's joint motor.
        # Plain floats in the substep loop: at 1 kHz with 10 substeps, numpy's per-call cost
        # on arrays of a few joints was most of the step (the same IEEE arithmetic).
        forces = applied.tolist()
        viscous = self._viscous_list
        body, joints, client = self._body, self._joints, self._client
        # The robot's gravity model follows the pose substep by substep, as in its own loop.
        vendor = self._vendor is not None and not self._braked
        motors = np.zeros(self.dof) if vendor else applied
        for _ in range(self._substeps):
            total = forces
            if viscous is not None or self._braked or vendor:
                states = pybullet.getJointStates(body, joints, physicsClientId=client)
                speeds = [s[1] for s in states]
                if vendor:
                    motor = self._motor_torque(applied, np.array([s[0] for s in states]))
                    motors = motors + motor
                    total = motor.tolist()
                if viscous is not None:
                    total = [f - b * v for f, b, v in zip(total, viscous, speeds)]
                if self._braked:
                    velocity = np.array(speeds)
                    total = (np.array(total)
                             + self._brake_torque(velocity, np.array(total))).tolist()
            # Set on every substep: pybullet forgets a TORQUE_CONTROL torque after each step.
            pybullet.setJointMotorControlArray(body, joints, pybullet.TORQUE_CONTROL,
                                               forces=total, physicsClientId=client)
            pybullet.stepSimulation(physicsClientId=client)
        return motors / self._substeps if vendor else motors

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

    def _place(self, q: np.ndarray) -> None:
        for j, qj in zip(self._joints, q):
            pybullet.resetJointState(self._body, j, float(qj), 0.0, physicsClientId=self._client)

    def _joint_states(self) -> Tuple[np.ndarray, np.ndarray]:
        states = pybullet.getJointStates(self._body, self._joints, physicsClientId=self._client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def _gravity(self, q: np.ndarray) -> np.ndarray:
        # pybullet's inverse dynamics at rest.
        zeros = [0.0] * self.dof
        return np.array(pybullet.calculateInverseDynamics(
            self._body, q.tolist(), zeros, zeros, physicsClientId=self._client))

    def _inertia(self, q: np.ndarray) -> np.ndarray:
        return np.array(pybullet.calculateMassMatrix(self._body, q.tolist(),
                                                     physicsClientId=self._client))

    def close(self) -> None:
        """Disconnect from pybullet; the world cannot be used afterwards."""
        client = getattr(self, '_client', None)
        if client is not None and pybullet.isConnected(client):
            pybullet.disconnect(client)
        self._client = None
