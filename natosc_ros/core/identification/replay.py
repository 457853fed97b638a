r"""
The closed loop of an experiment replayed on a candidate arm, with its sensitivities.

The controller's law is known exactly (its model, mode, gains and effort limits), the arm's
dynamics only through the candidate base parameters ``theta_b`` and its joint friction,
viscous ``b`` and Coulomb ``c``:

.. math::

    A(q) \ddot q + h(q, \dot q) = \tau_c(q_{k-d}, \dot q_{k-d}) - b \circ \dot q
    - c \circ \tanh(\dot q / v_c),
    \qquad Y_b(q, \dot q, \ddot q)\, \theta_b = A \ddot q + h,

stepped as the arm's interface does: a command held over one time step (a zero-order hold),
acting ``d`` steps after the state it answers (the loop's delay), the arm integrated by
velocity Verlet over the step (or over substeps of it), which is exact for the held torque's
constant acceleration and second order for the arm's own forces: the continuous arm, not any
simulator's integrator. The smooth ``tanh`` of width ``v_c`` stands for the sign of Coulomb
friction, so that its sensitivities exist; where a real joint sticks it creeps, the less the
narrower ``v_c`` (the fit narrows it pass by pass). Beside the positions the replay
propagates their sensitivities ``S = dq / d(theta_b, b, c)`` (and, if asked, to the piece's
start state) through the same steps: with the forward dynamics ``f``,
``df/dtheta_b = -A^-1 Y_b``, ``df/db_j = -A^-1 e_j dq_j``,
``df/dc_j = -A^-1 e_j tanh(dq_j / v_c)``, the plant's ``df/dq`` from Pinocchio's ABA
derivatives and the command's ``dtau_c/dq`` from its RNEA derivatives taken at the state the
command answers, so one pass gives the Jacobian a Gauss-Newton fit needs, with no finite
differences.
"""

from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
import math
from typing import Iterator, Optional, Tuple

import numpy as np
import pinocchio as pin

from .experiments import PoseExperiment
from ..dynamics.base import BaseParameters
from ..dynamics.control import control_torque, coulomb_compensation
from ..dynamics.model import ArmModel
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
    :ivar tau: Motor torque acting in each step (the last row repeats) [N.m].
    :ivar sensitivity: ``dq / d(theta_b, b, c)`` per step, shape (steps + 1, n, nb + 2 n),
        then ``dq / d(q_start, dq_start)`` (2 n more columns) if asked for, or None
        ([rad] per unit of each parameter).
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
                 prior: np.ndarray, scales: np.ndarray):
        """
        Build the candidate's model from the controller's kinematics.

        :param controller: The controller's model (its estimate is what the arm is commanded
            with; its factors must be 1).
        :param base: The arm's base parameters.
        :param limits: Effort limits [N.m].
        :param prior: Link parameters a candidate's base parameters are realised from
            (10 per joint).
        :param scales: Typical size of each link parameter, to spread a change over them.
        """
        self.controller = controller
        self.base = base
        self.limits = np.asarray(limits, dtype=float)
        self.plant = controller.model.copy()
        self.data = self.plant.createData()
        self.prior = np.asarray(prior, dtype=float)
        self.scales = np.asarray(scales, dtype=float)
        self.dof = self.plant.nv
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

        :return: Base parameters plus a viscous and a Coulomb friction per joint.
        """
        return len(self.base.names) + 2 * self.dof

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
        Realise base parameters as a full link set (not necessarily physical).

        :param theta_b: Base parameters ([kg], [kg.m], [kg.m^2]).
        :return: Link parameters with ``P theta = theta_b`` (10 per joint).
        """
        return self.prior + self._right_inverse @ (np.asarray(theta_b) - self.base.of(
            self.prior))

    def set_candidate(self, theta_b: np.ndarray) -> None:
        """
        Make the candidate arm have these base parameters.

        :param theta_b: Base parameters.
        """
        theta = self.link_parameters(theta_b)
        for j in range(1, self.plant.njoints):
            self.plant.inertias[j] = pin.Inertia.FromDynamicParameters(
                theta[10 * (j - 1):10 * j])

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
            Coulomb friction per joint [N.m].
        :param sensitivity: Propagate ``dq/d(theta_b, b, c)`` too.
        :param delay: Steps between the state a command answers and the step it acts in.
        :param applied: Motor torques of the first ``delay`` steps, whose commands answered
            states before the piece, one row per step [N.m]; default: the law at the start.
        :param start_sensitivity: Propagate ``dq/d(q_start, dq_start)`` too (with
            ``sensitivity``).
        :param substeps: Integration steps per time step, the command held over them;
            default: as many as keep each within :data:`MAX_SUBSTEP`.
        :param compensation: The law's Coulomb compensation of each step, as the controller
            computed it from the measured velocities (:func:`compensation_of`), one row per
            step [N.m]; default: computed from the replay's own velocities.
        :return: The trajectory.
        """
        if self.controller._scaled:
            raise NatoscError('the replay needs the controller without inertia factors')
        n, nb = self.dof, len(self.base.names)
        config = experiment.config()
        kp = experiment.kp
        q, dq = np.array(q_start, dtype=float), np.array(dq_start, dtype=float)
        friction = np.asarray(friction, dtype=float)
        b = friction[:n]
        c = friction[n:] if len(friction) > n else np.zeros(n)
        qs, dqs, taus = np.empty((steps + 1, n)), np.empty((steps + 1, n)), \
            np.empty((steps + 1, n))
        qs[0], dqs[0] = q, dq
        p = nb + 2 * n
        width = p + (2 * n if start_sensitivity else 0)
        sens = s_q = s_v = None
        if sensitivity:
            sens = np.zeros((steps + 1, n, width))
            s_q, s_v = np.zeros((n, width)), np.zeros((n, width))
            if start_sensitivity:
                s_q[:, p:p + n] = np.eye(n)
                s_v[:, p + n:] = np.eye(n)
                sens[0] = s_q
        head = None
        if delay:
            head = np.asarray(applied, dtype=float) if applied is not None else np.tile(
                control_torque(self.controller, config, q, dq, experiment.q0, self.limits),
                (delay, 1))
            if head.shape != (delay, n):
                raise NatoscError(f'the first {delay} applied torques must be ({delay}, {n}), '
                                  f'got {head.shape}')
        # Commands on their way to the motors, oldest first, with their sensitivities.
        pending = deque()
        saturated = False
        cm, cd = self.controller.model, self.controller.data
        if substeps is None:
            substeps = math.ceil(dt / MAX_SUBSTEP - 1e-9)
        substeps = max(1, int(substeps))
        h = dt / substeps
        if compensation is not None and np.shape(compensation) != (steps, n):
            raise NatoscError(f'the compensation must be ({steps}, {n}), got '
                              f'{np.shape(compensation)}')
        # The law's own compensation follows the replay's velocities (planning); a record's
        # is what the controller computed from the velocities it measured.
        own = config.coulomb is not None and compensation is None
        for k in range(steps):
            command = control_torque(self.controller, config, q, dq, experiment.q0,
                                     self.limits,
                                     None if compensation is None else compensation[k])
            clipped = np.abs(command) >= self.limits
            saturated = saturated or bool(clipped.any())
            gain = None
            if sensitivity:
                u = -kp * (q - experiment.q0)
                dtau_dq, dtau_dv, mass = pin.computeRNEADerivatives(cm, cd, q, dq, u)
                dtau_dq = dtau_dq - kp * mass
                dtau_dv = dtau_dv.copy()
                if own:
                    slip = np.tanh(dq / config.coulomb_velocity)
                    dtau_dv[np.diag_indices(n)] += (config.coulomb * (1.0 - slip ** 2)
                                                    / config.coulomb_velocity)
                # A clamped command no longer follows the state.
                dtau_dq[clipped] = 0.0
                dtau_dv[clipped] = 0.0
                gain = dtau_dq @ s_q + dtau_dv @ s_v
            if delay:
                pending.append((command, gain))
                tau, gain = (head[k], None) if k < delay else pending.popleft()
            else:
                tau = command
            taus[k] = tau
            # The motors hold the torque over the step while the arm moves on (a zero-order
            # hold): velocity Verlet integrates that exactly for a constant acceleration, and
            # the arm's own forces (gravity, Coriolis, friction) to second order.
            for _ in range(substeps):
                acceleration, s_acceleration = self._acceleration(
                    q, dq, tau, b, c, gain, s_q, s_v, sensitivity)
                dq = dq + 0.5 * h * acceleration
                q = q + h * dq
                if sensitivity:
                    s_v = s_v + 0.5 * h * s_acceleration
                    s_q = s_q + h * s_v
                acceleration, s_acceleration = self._acceleration(
                    q, dq, tau, b, c, gain, s_q, s_v, sensitivity)
                dq = dq + 0.5 * h * acceleration
                if sensitivity:
                    s_v = s_v + 0.5 * h * s_acceleration
            if sensitivity:
                sens[k + 1] = s_q
            qs[k + 1], dqs[k + 1] = q, dq
        taus[steps] = taus[steps - 1] if steps else 0.0
        return Trajectory(q=qs, dq=dqs, tau=taus, sensitivity=sens, saturated=saturated)

    def _acceleration(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, b: np.ndarray,
                      c: np.ndarray, gain: Optional[np.ndarray], s_q: Optional[np.ndarray],
                      s_v: Optional[np.ndarray], sensitivity: bool):
        """Give the candidate's ``ddq`` [rad/s^2] under ``tau``, and its sensitivity."""
        pm, pd = self.plant, self.data
        n, nb = self.dof, len(self.base.names)
        width = self.coulomb_width
        slip = np.tanh(dq / width)
        torque = tau - b * dq - c * slip
        if not sensitivity:
            return pin.aba(pm, pd, q, dq, torque), None
        ddq_dq, ddq_dv, minv = pin.computeABADerivatives(pm, pd, q, dq, torque)
        ddq = pd.ddq.copy()
        # One joint's regressor comes back as a vector: it is a row.
        y = np.atleast_2d(pin.computeJointTorqueRegressor(pm, pd, q, dq, ddq))[:, self.base.kept]
        # The friction torque follows the velocity the plant moves at.
        f_v = ddq_dv - minv * (b + c * (1.0 - slip ** 2) / width)
        s_acceleration = ddq_dq @ s_q + f_v @ s_v
        s_acceleration[:, :nb] -= minv @ y
        s_acceleration[:, nb:nb + n] -= minv * dq
        s_acceleration[:, nb + n:nb + 2 * n] -= minv * slip
        if gain is not None:
            s_acceleration += minv @ gain
        return ddq, s_acceleration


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
    answered = np.clip(np.searchsorted(index, np.arange(steps), side='right') - 1, 0,
                       len(index) - 1)
    return coulomb_compensation(config, dq[answered])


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
