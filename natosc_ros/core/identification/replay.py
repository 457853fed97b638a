r"""
The closed loop of an experiment replayed on a candidate arm, with its sensitivities.

The controller's law is known exactly (its model, mode, gains and effort limits), the arm's
dynamics only through the candidate base parameters ``theta_b``, its joint friction, viscous
``b`` and Coulomb ``c``, and (if the loop has them) its drives' torque offsets ``o``, added
to every command by the arm (a torque sensor's or a current-to-torque model's error):

.. math::

    A(q) \ddot q + h(q, \dot q) = \tau_c(q_{k-d}, \dot q_{k-d}) + o - b \circ \dot q
    - c \circ \tanh(\dot q / v_c),
    \qquad Y_b(q, \dot q, \ddot q)\, \theta_b = A \ddot q + h,

stepped as the arm's interface does: a command held over one time step (a zero-order hold),
acting ``d`` steps after the state it answers (the loop's delay), the arm integrated by
velocity Verlet over the step (or over substeps of it), which is exact for the held torque's
constant acceleration and second order for the arm's own forces: the continuous arm, not any
simulator's integrator. The smooth ``tanh`` of width ``v_c`` stands for the sign of Coulomb
friction, so that its sensitivities exist; where a real joint sticks it creeps, the less the
narrower ``v_c`` (the fit narrows it pass by pass). Beside the positions the replay
propagates their sensitivities ``S = dq / d(theta_b, b, c[, o])`` (and, if asked, to the
piece's start state) through the same steps: with the forward dynamics ``f``,
``df/dtheta_b = -A^-1 Y_b``, ``df/db_j = -A^-1 e_j dq_j``,
``df/dc_j = -A^-1 e_j tanh(dq_j / v_c)``, ``df/do_j = A^-1 e_j``, the plant's ``df/dq``
from Pinocchio's ABA derivatives and the command's ``dtau_c/dq`` from its RNEA derivatives
taken at the state the command answers, so one pass gives the Jacobian a Gauss-Newton fit
needs, with no finite differences.
"""

from contextlib import contextmanager
from dataclasses import dataclass
import math
from typing import Iterator, List, Optional, Sequence, Tuple

import numpy as np
import pinocchio as pin

from .experiments import PoseExperiment
from ..dynamics.base import BaseParameters
from ..dynamics.control import control_torque, coulomb_compensation
from ..dynamics.interface import TorqueInterface
from ..dynamics.model import armature_of, ArmModel, LINK_SIZE
from ..exceptions import NatoscError


#: Longest integration step of the replay [s]: 1 ms keeps its error at the arms' oscillations
#: (1-5 Hz) far below a 1e-4 rad encoder noise.
MAX_SUBSTEP = 1e-3

#: Velocity over which the model's Coulomb friction reaches 76 % of its level (tanh 1), unless
#: the loop is told another (:attr:`ClosedLoop.coulomb_width`) [rad/s].
COULOMB_WIDTH = 0.01


@dataclass(frozen=True, eq=False)
class Trajectory:
    """
    A replayed piece of an experiment.

    :ivar q: Joint positions, one row per step, the start included [rad].
    :ivar dq: Joint velocities, one row per step [rad/s].
    :ivar tau: The command acting in each step (the motor torque, less what a gravity
        compensated robot adds) (the last row repeats) [N.m].
    :ivar sensitivity: ``dq / d(theta_b, b, c[, o])`` per step, shape (steps + 1, n,
        :attr:`ClosedLoop.unknowns`), then ``dq / d(q_start, dq_start)`` (2 n more columns)
        if asked for, or None ([rad] per unit of each parameter).
    :ivar saturated: True if a command reached an effort limit.
    """

    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    sensitivity: Optional[np.ndarray]
    saturated: bool


class ClosedLoop:
    """
    The controller's law and a candidate arm, stepped as the arm's interface steps.

    :ivar coulomb_width: Velocity over which the candidate's Coulomb friction reaches 76 % of
        its level [rad/s]: the narrower, the closer to a joint that sticks, the rougher the
        misfit for a fit to descend (the fit narrows it in steps).
    """

    def __init__(self, controller: ArmModel, base: BaseParameters, limits: np.ndarray,
                 prior: np.ndarray, scales: np.ndarray, offsets: bool = False,
                 interface: Optional[TorqueInterface] = None):
        """
        Build the candidate's model from the controller's kinematics.

        :param controller: The controller's model (its estimate is what the arm is commanded
            with; its factors must be 1).
        :param base: The arm's base parameters.
        :param limits: Effort limits [N.m].
        :param prior: Model parameters a candidate's base parameters are realised from
            (11 per joint: the links', then the armatures).
        :param scales: Typical size of each model parameter, to spread a change over them.
        :param offsets: The candidate has a torque offset per joint, an unknown after the
            frictions.
        :param interface: What the arm adds to every command; None: nothing. A gravity
            compensated arm adds its vendor model's ``g_v(q)`` as it moves, the law sends its
            torque less ``g_v`` at the state it answers.
        """
        self.controller = controller
        self.base = base
        self.limits = np.asarray(limits, dtype=float)
        self.plant = controller.model.copy()
        self.data = self.plant.createData()
        self.prior = np.asarray(prior, dtype=float)
        self.scales = np.asarray(scales, dtype=float)
        self.dof = self.plant.nv
        self.offsets = bool(offsets)
        #: The gravity model the controller sends its torque less of, or None (a full
        #: interface).
        self.sent = interface if interface is not None and interface.compensates else None
        #: The gravity the robot adds as the arm moves: the same model where it is known, an
        #: estimate of it where not (the strategy sets it), or None.
        self.vendor = self.sent
        self.coulomb_width = COULOMB_WIDTH
        p = base.projection
        weighted = p * scales
        # A right inverse of P: any theta with P theta = theta_b has the same dynamics, so
        # the candidate is the prior moved along the smallest scaled change.
        self._right_inverse = (weighted.T @ np.linalg.inv(weighted @ weighted.T)) \
            * scales[:, None]

    @property
    def unknowns(self) -> int:
        """
        Count the replay's parameters.

        :return: Base parameters plus a viscous and a Coulomb friction per joint, and a
            torque offset per joint if the loop has them.
        """
        return len(self.base.names) + (3 if self.offsets else 2) * self.dof

    @contextmanager
    def coulomb_width_of(self, width: float) -> Iterator[None]:
        """
        Replay with another Coulomb width for a while, then go back to the loop's own.

        :param width: The width [rad/s] (:attr:`coulomb_width`).
        """
        kept, self.coulomb_width = self.coulomb_width, width
        try:
            yield
        finally:
            self.coulomb_width = kept

    def link_parameters(self, theta_b: np.ndarray) -> np.ndarray:
        """
        Realise base parameters as a full model set (not necessarily physical).

        :param theta_b: Base parameters ([kg], [kg.m], [kg.m^2]).
        :return: Model parameters with ``P theta = theta_b`` (11 per joint).
        """
        return self.prior + self._right_inverse @ (np.asarray(theta_b) - self.base.of(
            self.prior))

    def set_candidate(self, theta_b: np.ndarray) -> None:
        """
        Make the candidate arm have these base parameters.

        :param theta_b: Base parameters.
        """
        _realise(self.plant, self.link_parameters(theta_b))

    def plant_of(self, theta_b: np.ndarray) -> Tuple[pin.Model, pin.Data]:
        """
        Give a candidate arm of its own, beside the loop's (to replay several at once).

        :param theta_b: Base parameters ([kg], [kg.m], [kg.m^2]).
        :return: Its Pinocchio model and data.
        """
        plant = self.plant.copy()
        _realise(plant, self.link_parameters(theta_b))
        return plant, plant.createData()

    def run(self, experiment: PoseExperiment, q_start: np.ndarray, dq_start: np.ndarray,
            steps: int, dt: float, friction: np.ndarray, sensitivity: bool = False,
            delay: int = 0, applied: Optional[np.ndarray] = None,
            start_sensitivity: bool = False, substeps: Optional[int] = None,
            compensation: Optional[np.ndarray] = None) -> Trajectory:
        """
        Replay an experiment on the current candidate (:meth:`set_candidate`).

        :param experiment: The experiment (the controller's law).
        :param q_start: Positions the piece starts from [rad].
        :param dq_start: Velocities the piece starts from [rad/s].
        :param steps: Time steps to take.
        :param dt: Time step [s].
        :param friction: Viscous friction per joint [N.m.s/rad], optionally followed by
            Coulomb friction per joint [N.m], then the torque offsets [N.m] (a loop with
            offsets).
        :param sensitivity: Propagate ``dq/d(theta_b, b, c)`` too.
        :param delay: Steps between the state a command answers and the step it acts in.
        :param applied: Commands of the first ``delay`` steps, which answered states before
            the piece, one row per step (the motor torques less what a gravity compensated
            robot added) [N.m]; default: the law at the start.
        :param start_sensitivity: Propagate ``dq/d(q_start, dq_start)`` too (with
            ``sensitivity``).
        :param substeps: Integration steps per time step, the command held over them;
            default: as many as keep each within :data:`MAX_SUBSTEP`.
        :param compensation: The law's Coulomb compensation of each step, as the controller
            computed it from the measured velocities (:func:`compensation_of`), one row per
            step [N.m]; default: computed from the replay's own velocities.
        :return: The trajectory.
        """
        shot = Shot(experiment, np.asarray(q_start, dtype=float),
                    np.asarray(dq_start, dtype=float), int(steps), applied, compensation)
        return self.run_many([shot], dt, friction, sensitivity, delay, start_sensitivity,
                             substeps)[0]

    def run_many(self, shots: Sequence['Shot'], dt: float, friction: np.ndarray,
                 sensitivity: bool = False, delay: int = 0, start_sensitivity: bool = False,
                 substeps: Optional[int] = None,
                 plants: Optional[Sequence[Tuple[pin.Model, pin.Data]]] = None
                 ) -> List[Trajectory]:
        """
        Replay several pieces side by side, each as :meth:`run` would on its own.

        The pieces step together, so the numpy work of a step is done once for all of them;
        only the dynamics (Pinocchio) is called piece by piece. Each piece's trajectory is
        the one it would have alone.

        :param shots: The pieces: law, start state, steps, first applied torques,
            compensation.
        :param dt: Time step [s].
        :param friction: Viscous friction per joint [N.m.s/rad], optionally followed by
            Coulomb friction per joint [N.m], then the torque offsets [N.m] (a loop with
            offsets).
        :param sensitivity: Propagate ``dq/d(theta_b, b, c)`` too.
        :param delay: Steps between the state a command answers and the step it acts in.
        :param start_sensitivity: Propagate ``dq/d(q_start, dq_start)`` too.
        :param substeps: Integration steps per time step (:meth:`run`).
        :param plants: Per piece, the candidate arm it runs on (:meth:`plant_of`); default:
            the loop's candidate for all.
        :return: One trajectory per piece, in their order.
        """
        if self.controller._scaled:
            raise NatoscError('the replay needs the controller without inertia factors')
        if not shots:
            return []
        n = self.dof
        count = len(shots)
        friction = np.asarray(friction, dtype=float)
        b = friction[:n]
        c = friction[n:2 * n] if len(friction) > n else np.zeros(n)
        # The arm adds its offset to every command; a zero adds nothing.
        o = friction[2 * n:3 * n] if len(friction) > 2 * n else np.zeros(n)
        if plants is None:
            plants = [(self.plant, self.data)] * count
        if substeps is None:
            substeps = math.ceil(dt / MAX_SUBSTEP - 1e-9)
        substeps = max(1, int(substeps))
        h = dt / substeps
        # Longest first: the pieces still running at a step are always the first ones.
        order = sorted(range(count), key=lambda i: -shots[i].steps)
        shots = [shots[i] for i in order]
        plants = [plants[i] for i in order]
        lengths = np.array([s.steps for s in shots])
        longest = int(lengths[0])
        running = np.searchsorted(-lengths, -np.arange(longest), side='left').tolist()
        batch = _Law(self, shots, longest, delay)
        q = np.array([s.q for s in shots], dtype=float).reshape(count, n)
        dq = np.array([s.dq for s in shots], dtype=float).reshape(count, n)
        qs, dqs = np.empty((count, longest + 1, n)), np.empty((count, longest + 1, n))
        taus = np.zeros((count, longest + 1, n))
        qs[:, 0], dqs[:, 0] = q, dq
        p = self.unknowns
        width = p + (2 * n if start_sensitivity else 0)
        sens = s_q = s_v = None
        if sensitivity:
            sens = np.zeros((count, longest + 1, n, width))
            s_q, s_v = np.zeros((count, n, width)), np.zeros((count, n, width))
            if start_sensitivity:
                s_q[:, :, p:p + n] = np.eye(n)
                s_v[:, :, p + n:] = np.eye(n)
                sens[:, 0] = s_q
        saturated = np.zeros((count, n), dtype=bool)
        # Commands on their way to the motors, with their sensitivities, by step.
        sent = []
        for k in range(longest):
            m = running[k]
            command, gain, clipped = batch.command(k, q[:m], dq[:m],
                                                   s_q[:m] if sensitivity else None,
                                                   s_v[:m] if sensitivity else None)
            saturated[:m] |= clipped
            if delay:
                sent.append((command, gain))
                if k < delay:
                    tau, gain = batch.head[:m, k], None
                else:
                    tau, gain = sent[k - delay]
                    tau = tau[:m]
                    gain = None if gain is None else gain[:m]
                    sent[k - delay] = None
            else:
                tau = command
            taus[:m, k] = tau
            acting = tau + o
            qm, dqm = q[:m], dq[:m]
            sqm = s_q[:m] if sensitivity else None
            svm = s_v[:m] if sensitivity else None
            # The motors hold the torque over the step while the arm moves on (a zero-order
            # hold): velocity Verlet integrates that exactly for a constant acceleration, and
            # the arm's own forces (gravity, Coriolis, friction) to second order.
            for _ in range(substeps):
                acceleration, s_acceleration = self._accelerations(
                    plants, qm, dqm, acting, b, c, gain, sqm, svm, sensitivity)
                dqm = dqm + 0.5 * h * acceleration
                qm = qm + h * dqm
                if sensitivity:
                    svm = svm + 0.5 * h * s_acceleration
                    sqm = sqm + h * svm
                acceleration, s_acceleration = self._accelerations(
                    plants, qm, dqm, acting, b, c, gain, sqm, svm, sensitivity)
                dqm = dqm + 0.5 * h * acceleration
                if sensitivity:
                    svm = svm + 0.5 * h * s_acceleration
            q[:m], dq[:m] = qm, dqm
            qs[:m, k + 1], dqs[:m, k + 1] = qm, dqm
            if sensitivity:
                s_q[:m], s_v[:m] = sqm, svm
                sens[:m, k + 1] = sqm
        trajectories = [None] * count
        for i, length in enumerate(lengths):
            tau = taus[i, :length + 1]
            tau[length] = tau[length - 1] if length else 0.0
            trajectories[order[i]] = Trajectory(
                q=qs[i, :length + 1], dq=dqs[i, :length + 1], tau=tau,
                sensitivity=None if sens is None else sens[i, :length + 1],
                saturated=bool(saturated[i].any()))
        return trajectories

    def _accelerations(self, plants: Sequence[Tuple[pin.Model, pin.Data]], q: np.ndarray,
                       dq: np.ndarray, tau: np.ndarray, b: np.ndarray, c: np.ndarray,
                       gain: Optional[np.ndarray], s_q: Optional[np.ndarray],
                       s_v: Optional[np.ndarray], sensitivity: bool):
        """Give each piece's ``ddq`` [rad/s^2] under ``tau``, and its sensitivity."""
        m, n, nb = len(q), self.dof, len(self.base.names)
        width = self.coulomb_width
        slip = np.tanh(dq / width)
        torque = tau - b * dq - c * slip
        vendor = self.vendor
        if vendor is not None:
            # The robot adds its gravity model at the pose the arm is at, in its own loop.
            torque = torque + np.array([vendor.gravity(qi) for qi in q])
        acceleration = np.empty((m, n))
        if not sensitivity:
            for i in range(m):
                acceleration[i] = pin.aba(*plants[i], q[i], dq[i], torque[i])
            return acceleration, None
        ddq_dq, ddq_dv, minv = np.empty((m, n, n)), np.empty((m, n, n)), np.empty((m, n, n))
        links = LINK_SIZE * n
        regressor = np.zeros((m, n, links + n))
        for i in range(m):
            model, data = plants[i]
            ddq_dq[i], ddq_dv[i], minv[i] = pin.computeABADerivatives(
                model, data, q[i], dq[i], torque[i])
            acceleration[i] = data.ddq
            if vendor is not None:
                ddq_dq[i] += minv[i] @ vendor.gravity_derivative(q[i])
            # joint_torque_regressor's columns, written in place: its numpy wrapping cost five
            # times Pinocchio's own call here, the fit's innermost loop (two calls per substep).
            regressor[i, :, :links] = pin.computeJointTorqueRegressor(
                model, data, q[i], dq[i], acceleration[i]).reshape(n, links)
        # Each joint's armature column, ddq_j e_j.
        joints = np.arange(n)
        regressor[:, joints, links + joints] = acceleration
        y = regressor[:, :, self.base.kept]
        # The friction torque follows the velocity the plant moves at.
        f_v = ddq_dv - minv * (b + c * (1.0 - slip ** 2) / width)[:, None, :]
        s_acceleration = ddq_dq @ s_q + f_v @ s_v
        s_acceleration[:, :, :nb] -= minv @ y
        s_acceleration[:, :, nb:nb + n] -= minv * dq[:, None, :]
        s_acceleration[:, :, nb + n:nb + 2 * n] -= minv * slip[:, None, :]
        if self.offsets:
            s_acceleration[:, :, nb + 2 * n:nb + 3 * n] += minv
        if gain is not None:
            s_acceleration += minv @ gain
        return acceleration, s_acceleration


def _realise(plant: pin.Model, theta: np.ndarray) -> None:
    """Give a candidate arm model parameters, unchecked (a candidate may be unphysical)."""
    for j in range(1, plant.njoints):
        plant.inertias[j] = pin.Inertia.FromDynamicParameters(theta[10 * (j - 1):10 * j])
    plant.armature = armature_of(theta).copy()


@dataclass(frozen=True, eq=False)
class Shot:
    """
    A piece of an experiment to replay (:meth:`ClosedLoop.run_many`).

    :ivar experiment: The experiment (the controller's law).
    :ivar q: Positions the piece starts from [rad].
    :ivar dq: Velocities the piece starts from [rad/s].
    :ivar steps: Time steps to take.
    :ivar applied: The commands of the first ``delay`` steps (the motor torques less what a
        gravity compensated robot added, :func:`.fit.cut_pieces`), one row per step [N.m];
        None: the law at the start.
    :ivar compensation: The law's Coulomb compensation of each step, one row per step
        [N.m]; None: computed from the replay's own velocities.
    :ivar velocity: The velocities the law's damping ``kv`` answered at each step, as the
        controller measured them (:func:`answered_velocities`), one row per step [rad/s];
        None: the replay's own.
    """

    experiment: PoseExperiment
    q: np.ndarray
    dq: np.ndarray
    steps: int
    applied: Optional[np.ndarray] = None
    compensation: Optional[np.ndarray] = None
    velocity: Optional[np.ndarray] = None


class _Law:
    """The controller's law of several pieces (each about its pose, all free, maybe damped)."""

    def __init__(self, loop: ClosedLoop, shots: Sequence[Shot], longest: int, delay: int):
        n = loop.dof
        count = len(shots)
        self.model, self.data = loop.controller.model, loop.controller.data
        self.vendor = loop.sent
        # The law sends the controller's own offset less (control_torque).
        self.offset = loop.controller.offset
        self.limits = loop.limits
        configs = [s.experiment.config() for s in shots]
        for config in configs:
            if config.mode not in ('proportional', 'tracking') or config.any_held:
                raise NatoscError('the replay runs pose experiments: proportional or '
                                  'tracking, every joint free')
        self.kp = np.array([s.experiment.kp for s in shots], dtype=float)
        self.kv = np.array([cf.kv if cf.mode == 'tracking' else 0.0 for cf in configs])
        self.damped = bool(np.any(self.kv > 0.0))
        # The damping answers the measured velocities where a record gives them (the
        # controller's), the replay's own elsewhere (planning).
        self.own_velocity = np.array([s.velocity is None for s in shots])[:, None]
        self.measured = (_per_step(shots, 'velocity', 'velocities', longest, n)
                         if self.damped else None)
        self.q0 = np.array([s.experiment.q0 for s in shots], dtype=float).reshape(count, n)
        # The law's own compensation follows the replay's velocities (planning); a record's
        # is what the controller computed from the velocities it measured.
        own = np.array([cf.coulomb is not None and s.compensation is None
                        for cf, s in zip(configs, shots)])
        self.level = np.array([cf.coulomb if o else np.zeros(n)
                               for cf, o in zip(configs, own)], dtype=float).reshape(count, n)
        self.velocity = np.array([cf.coulomb_velocity for cf in configs])[:, None]
        self.own = bool(own.any())
        # Only records carry a compensation; planning's many long pieces need no array.
        self.given = _per_step(shots, 'compensation', 'compensation', longest, n)
        self.compensates = self.own or self.given is not None
        self.head = None
        if delay:
            self.head = np.empty((count, delay, n))
            for i, s in enumerate(shots):
                if s.applied is None:
                    # As sent: the law's torque less the gravity the controller leaves to
                    # the robot.
                    self.head[i] = control_torque(loop.controller, configs[i], s.q, s.dq,
                                                  s.experiment.q0, self.limits) \
                        - (0.0 if loop.sent is None else loop.sent.gravity(s.q))
                    continue
                applied = np.asarray(s.applied, dtype=float)
                if applied.shape != (delay, n):
                    raise NatoscError(f'the first {delay} applied torques must be ({delay}, '
                                      f'{n}), got {applied.shape}')
                self.head[i] = applied

    def command(self, k: int, q: np.ndarray, dq: np.ndarray, s_q: Optional[np.ndarray],
                s_v: Optional[np.ndarray]):
        """Give the first pieces' clamped commands [N.m] of step ``k``, sensitivities, clamps."""
        rows = slice(0, len(q))
        kp, q0 = self.kp[rows], self.q0[rows]
        u = -kp[:, None] * (q - q0)
        if self.damped:
            velocity = dq if self.measured is None else np.where(
                self.own_velocity[rows], dq, self.measured[rows, k])
            u -= self.kv[rows, None] * velocity
        m, n = q.shape
        tau = np.empty_like(q)
        if s_q is None:
            for i in range(m):
                tau[i] = pin.rnea(self.model, self.data, q[i], dq[i], u[i])
        else:
            dtau_dq, dtau_dv, mass = (np.empty((m, n, n)) for _ in range(3))
            for i in range(m):
                dtau_dq[i], dtau_dv[i], mass[i] = pin.computeRNEADerivatives(
                    self.model, self.data, q[i], dq[i], u[i])
                # The derivatives' own pass gives the torque too.
                tau[i] = self.data.tau
        if self.compensates:
            # Pieces without a compensation add zeros, which changes no torque.
            slip = np.tanh(dq / self.velocity[rows])
            tau += self.level[rows] * slip + (0.0 if self.given is None
                                              else self.given[rows, k])
        tau -= self.offset
        command = np.minimum(np.maximum(tau, -self.limits), self.limits)
        clipped = np.abs(command) >= self.limits
        vendor = self.vendor
        if vendor is not None:
            # Sent less the robot's gravity at the state answered (the controller's interface).
            command = command - np.array([vendor.gravity(qi) for qi in q])
        if s_q is None:
            return command, None, clipped
        dtau_dq -= kp[:, None, None] * mass
        if self.damped:
            # Only a damping on the replay's own velocities follows its state.
            own = self.kv[rows] * self.own_velocity[rows, 0]
            dtau_dv -= own[:, None, None] * mass
        if self.own:
            diagonal = self.level[rows] * (1.0 - slip ** 2) / self.velocity[rows]
            dtau_dv[:, np.arange(n), np.arange(n)] += diagonal
        # A clamped command no longer follows the state.
        dtau_dq[clipped] = 0.0
        dtau_dv[clipped] = 0.0
        if vendor is not None:
            dtau_dq -= np.array([vendor.gravity_derivative(qi) for qi in q])
        return command, dtau_dq @ s_q + dtau_dv @ s_v, clipped


def _per_step(shots: Sequence[Shot], field: str, what: str, longest: int, n: int
              ) -> Optional[np.ndarray]:
    """Stack the shots' per-step rows of ``field`` (zeros past a shot's end), or None."""
    if all(getattr(s, field) is None for s in shots):
        return None
    stacked = np.zeros((len(shots), max(longest, 1), n))
    for i, s in enumerate(shots):
        rows = getattr(s, field)
        if rows is None:
            continue
        if np.shape(rows) != (s.steps, n):
            raise NatoscError(f'the {what} must be ({s.steps}, {n}), got {np.shape(rows)}')
        stacked[i, :s.steps] = rows
    return stacked


def answered_velocities(dq: np.ndarray, index: np.ndarray, steps: int) -> np.ndarray:
    """
    Give the measured velocities each step of a recorded piece answered.

    :param dq: The piece's measured velocities, one row per sample [rad/s].
    :param index: Step of each sample.
    :param steps: Steps of the piece.
    :return: One row per step: the latest sample at or before it [rad/s].
    """
    answered = np.clip(np.searchsorted(index, np.arange(steps), side='right') - 1, 0,
                       len(index) - 1)
    return np.asarray(dq)[answered]


def compensation_of(experiment: PoseExperiment, dq: np.ndarray, index: np.ndarray,
                    steps: int) -> Optional[np.ndarray]:
    """
    Give the Coulomb compensation the controller sent in each step of a recorded piece.

    The controller computes it from the velocities it measured, which are the record's: a
    replay from its own (exact, undelayed) velocities would switch the compensation at
    other instants than the arm's driver did.

    :param experiment: The experiment (its law's compensation).
    :param dq: The piece's measured velocities, one row per sample [rad/s].
    :param index: Step of each sample.
    :param steps: Steps of the piece.
    :return: One row per step [N.m] (each step answers the latest sample at or before it),
        or None if the law compensates nothing.
    """
    config = experiment.config()
    if config.coulomb is None:
        return None
    return coulomb_compensation(config, answered_velocities(dq, index, steps))


def piece_bounds(t: np.ndarray, segment: float, dt: float) -> Tuple[Tuple[int, int], ...]:
    """
    Cut a record into pieces of about ``segment`` seconds.

    :param t: Sample times [s].
    :param segment: Length of a piece [s].
    :param dt: Time step [s].
    :return: (first, last) sample index of each piece; consecutive pieces share a sample.
    """
    bounds, a = [], 0
    while a < len(t) - 1:
        b = int(np.searchsorted(t, t[a] + segment - 0.5 * dt, side='left'))
        b = min(max(b, a + 1), len(t) - 1)
        bounds.append((a, b))
        a = b
    return tuple(bounds)
