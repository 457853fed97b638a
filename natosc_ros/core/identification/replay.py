r"""
The closed loop of an experiment replayed on a candidate arm, with its sensitivities.

The controller's law is known exactly (its model, mode, gains and effort limits), the arm's
dynamics only through the candidate base parameters ``theta_b`` and viscous friction ``b``:

.. math::

    A(q) \ddot q + h(q, \dot q) = \tau_c(q, \dot q) - b \circ \dot q,
    \qquad Y_b(q, \dot q, \ddot q)\, \theta_b = A \ddot q + h,

stepped as the arm's interface does (a command held over one time step; semi-implicit Euler
``dq += dt ddq``, ``q += dt dq``). Beside the positions it propagates their sensitivities
``S = dq / d(theta_b, b)`` through the same steps: with the forward dynamics ``f``,
``df/dtheta_b = -A^-1 Y_b``, ``df/db_j = -A^-1 e_j dq_j`` and the closed loop's
``df/dq = dABA/dq + A^-1 dtau_c/dq`` (Pinocchio's ABA and RNEA derivatives), so one pass
gives the Jacobian a Gauss-Newton fit needs, with no finite differences.
"""

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np
import pinocchio as pin

from .experiments import PoseExperiment
from ..base import BaseParameters
from ..control import control_torque
from ..exceptions import NatoscError
from ..model import ArmModel


@dataclass(frozen=True, eq=False)
class Trajectory:
    """
    A replayed piece of an experiment.

    :ivar q: Joint positions, one row per step, the start included [rad].
    :ivar dq: Joint velocities, one row per step [rad/s].
    :ivar tau: Commanded torque of each step (the last row repeats) [N.m].
    :ivar sensitivity: ``dq / d(theta_b, b)`` per step, shape (steps + 1, n, nb + n), or
        None when not asked for ([rad] per unit of each parameter).
    :ivar saturated: True if a command reached an effort limit.
    """

    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    sensitivity: Optional[np.ndarray]
    saturated: bool


class ClosedLoop:
    """The controller's law and a candidate arm, stepped as the arm's interface steps."""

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

        :return: Base parameters plus one viscous friction per joint.
        """
        return len(self.base.names) + self.dof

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
            steps: int, dt: float, friction: np.ndarray,
            sensitivity: bool = False) -> Trajectory:
        """
        Replay an experiment on the current candidate (:meth:`set_candidate`).

        :param experiment: The experiment (the controller's law).
        :param q_start: Positions the piece starts from [rad].
        :param dq_start: Velocities the piece starts from [rad/s].
        :param steps: Time steps to take.
        :param dt: Time step [s].
        :param friction: Viscous friction per joint [N.m.s/rad].
        :param sensitivity: Propagate ``dq/d(theta_b, b)`` too.
        :return: The trajectory.
        """
        if self.controller._scaled:
            raise NatoscError('the replay needs the controller without inertia factors')
        n, nb = self.dof, len(self.base.names)
        config = experiment.config()
        kp = experiment.kp
        q, dq = np.array(q_start, dtype=float), np.array(dq_start, dtype=float)
        b = np.asarray(friction, dtype=float)
        qs, dqs, taus = np.empty((steps + 1, n)), np.empty((steps + 1, n)), \
            np.empty((steps + 1, n))
        qs[0], dqs[0] = q, dq
        sens = None
        if sensitivity:
            sens = np.zeros((steps + 1, n, nb + n))
            s_q, s_v = np.zeros((n, nb + n)), np.zeros((n, nb + n))
        saturated = False
        cm, cd = self.controller.model, self.controller.data
        pm, pd = self.plant, self.data
        kept = self.base.kept
        for k in range(steps):
            tau = control_torque(self.controller, config, q, dq, experiment.q0, self.limits)
            clipped = np.abs(tau) >= self.limits
            saturated = saturated or bool(clipped.any())
            taus[k] = tau
            applied = tau - b * dq
            if sensitivity:
                ddq_dq, ddq_dv, minv = pin.computeABADerivatives(pm, pd, q, dq, applied)
                ddq = pd.ddq.copy()
                ddq_dq, ddq_dv, minv = ddq_dq.copy(), ddq_dv.copy(), minv.copy()
                u = -kp * (q - experiment.q0)
                dtau_dq, dtau_dv, mass = pin.computeRNEADerivatives(cm, cd, q, dq, u)
                dtau_dq = dtau_dq - kp * mass
                dtau_dv = dtau_dv.copy()
                # A clamped command no longer follows the state.
                dtau_dq[clipped] = 0.0
                dtau_dv[clipped] = 0.0
                y = pin.computeJointTorqueRegressor(pm, pd, q, dq, ddq)[:, kept]
                f_q = ddq_dq + minv @ dtau_dq
                f_v = ddq_dv + minv @ (dtau_dv - np.diag(b))
                f_p = np.hstack([-minv @ y, -minv * dq])
                s_v = s_v + dt * (f_q @ s_q + f_v @ s_v + f_p)
                s_q = s_q + dt * s_v
                sens[k + 1] = s_q
            else:
                ddq = pin.aba(pm, pd, q, dq, applied)
            dq = dq + dt * ddq
            q = q + dt * dq
            qs[k + 1], dqs[k + 1] = q, dq
        taus[steps] = taus[steps - 1] if steps else 0.0
        return Trajectory(q=qs, dq=dqs, tau=taus, sensitivity=sens, saturated=saturated)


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
