r"""
The closed loop of an experiment replayed on a candidate arm, with its sensitivities.

The controller's law is known exactly (its model, mode, gains and effort limits), the arm's
dynamics only through the candidate base parameters ``theta_b`` and its joint friction,
viscous ``b`` and Coulomb ``c``:

.. math::

    A(q) \ddot q + h(q, \dot q) = \tau_c(q_{k-d}, \dot q_{k-d}) - b \circ \dot q + f,
    \qquad Y_b(q, \dot q, \ddot q)\, \theta_b = A \ddot q + h,

stepped as the arm's interface does: a command held over one time step (a zero-order hold),
acting ``d`` steps after the state it answers (the loop's delay), the arm integrated by
velocity Verlet over the step (or over substeps of it), which is exact for the held torque's
constant acceleration and second order for the arm's own forces: the continuous arm, not any
simulator's integrator. The Coulomb friction ``f`` is solved for in each of Verlet's half
kicks as a joint's friction acts: it stops a joint within the kick if ``|f_j| <= c_j`` can,
and then holds it, or else slips, ``f_j = -c_j sign(v_j)`` (:func:`coulomb_friction`). A
smooth ``-c tanh(dq / v_c)`` in its place let a stopped joint creep and took less than ``c``
from every slow swing; on a 3-DOF arm under real-arm conditions its replay of the true arm
was 4 to 10 times further from the records. Beside the positions the replay propagates their
sensitivities ``S = dq / d(theta_b, b, c)`` (and, if asked, to the piece's start state)
through the same steps: with the forward dynamics ``a``, ``da/dtheta_b = -A^-1 Y_b``,
``da/db_j = -A^-1 e_j dq_j``, a slipping joint's ``da/dc_j = -A^-1 e_j sign(dq_j)``, a held
joint's velocity fixed at zero, the plant's ``da/dq`` from Pinocchio's ABA derivatives and the
command's ``dtau_c/dq`` from its RNEA derivatives taken at the state the command answers, so
one pass gives the Jacobian a Gauss-Newton fit needs, with no finite differences.
"""

from collections import deque
from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np
import pinocchio as pin

from .experiments import PoseExperiment
from ..base import BaseParameters
from ..control import control_torque, coulomb_compensation
from ..exceptions import NatoscError
from ..model import ArmModel


#: Longest integration step of the replay [s]: 1 ms keeps its error at the arms' oscillations
#: (1-5 Hz) far below a 1e-4 rad encoder noise.
MAX_SUBSTEP = 1e-3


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

        :return: Base parameters plus a viscous and a Coulomb friction per joint.
        """
        return len(self.base.names) + 2 * self.dof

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
        # The Coulomb friction of the last kick: where each joint's friction starts from.
        held = np.zeros(n)
        frictional = bool(np.any(c > 0.0))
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
                acceleration, s_acceleration, held = self._acceleration(
                    q, dq, tau, b, c, gain, s_q, s_v, sensitivity, 0.5 * h, held, frictional)
                dq = dq + 0.5 * h * acceleration
                q = q + h * dq
                if sensitivity:
                    s_v = s_v + 0.5 * h * s_acceleration
                    s_q = s_q + h * s_v
                acceleration, s_acceleration, held = self._acceleration(
                    q, dq, tau, b, c, gain, s_q, s_v, sensitivity, 0.5 * h, held, frictional)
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
                      s_v: Optional[np.ndarray], sensitivity: bool, half: float,
                      last: np.ndarray, frictional: bool):
        """
        Give the candidate's ``ddq`` [rad/s^2] over a kick of ``half`` [s] under ``tau``.

        The Coulomb friction acts as the arm's does (:func:`coulomb_friction`): it stops a
        joint within the kick if it can, and holds it. Returns the acceleration, its
        sensitivity, and the friction torque [N.m] (where the next kick's starts from).
        """
        pm, pd = self.plant, self.data
        n, nb = self.dof, len(self.base.names)
        torque = tau - b * dq + last
        # Pinocchio (4.1, pinned) gives the full symmetric A^-1 from both calls.
        if sensitivity:
            ddq_dq, ddq_dv, minv = pin.computeABADerivatives(pm, pd, q, dq, torque)
            ddq = pd.ddq.copy()
        else:
            ddq, minv = pin.aba(pm, pd, q, dq, torque).copy(), None
        velocity = dq + half * ddq
        # The friction of the last kick still opposes every joint's motion in the common
        # case (no joint stopped or started within this kick): then no solve is needed.
        direction = np.where(velocity > 0.0, -1.0, 1.0)
        friction, stuck = direction * c, np.zeros(n, dtype=bool)
        if frictional and ((friction != last).any() or (velocity == 0.0).any()):
            if minv is None:
                minv = pin.computeMinverse(pm, pd, q)
            free = velocity - half * minv @ last
            # A joint the last kick held (inside its friction) is first guessed held still.
            friction, stuck, direction = coulomb_friction(minv, free, c, half,
                                                          np.abs(last) < c)
            ddq = ddq + minv @ (friction - last)
        elif (friction != last).any():
            # No friction to solve for (none positive), but the sign of a candidate's
            # (unphysical) negative one turned with the motion.
            ddq = (pin.aba(pm, pd, q, dq, tau - b * dq + friction).copy() if minv is None
                   else ddq + minv @ (friction - last))
        if not sensitivity:
            return ddq, None, friction
        y = pin.computeJointTorqueRegressor(pm, pd, q, dq, ddq)[:, self.base.kept]
        # The derivatives are taken at the last kick's friction; where this kick's differs (a
        # joint that stopped or started), its change with q is left out, as small.
        s_acceleration = ddq_dq @ s_q + (ddq_dv - minv * b) @ s_v
        s_acceleration[:, :nb] -= minv @ y
        s_acceleration[:, nb:nb + n] -= minv * dq
        held = stuck.any()
        # A slipping joint's friction is -c sign(dq): it follows its c alone.
        s_acceleration[:, nb + n:nb + 2 * n] += minv * (np.where(stuck, 0.0, direction)
                                                        if held else direction)
        if gain is not None:
            s_acceleration += minv @ gain
        if held:
            # A held joint's friction is whatever keeps it still: its velocity after the kick
            # is zero whatever the parameters, and the friction's sensitivity follows.
            columns = minv[:, stuck]
            s_acceleration -= columns @ _solve(half * columns[stuck],
                                               s_v[stuck] + half * s_acceleration[stuck])
        return ddq, s_acceleration, friction


def coulomb_friction(minv: np.ndarray, free: np.ndarray, c: np.ndarray, half: float,
                     stuck: Optional[np.ndarray] = None
                     ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Solve for the Coulomb friction over one kick, as an arm's joints have it.

    A joint with friction ``c_j > 0`` either stops within the kick (stuck: its velocity after
    it is zero, with a friction ``|f_j| <= c_j``) or slips, ``f_j = -c_j sign(v_j)`` with
    ``v`` the velocity after the kick, ``v = free + half A^-1 f``: the velocity-level
    friction of a physics engine's joint motor, found here by active sets (a few joints).

    :param minv: The inverse mass matrix ``A^-1`` [1/(kg.m^2)].
    :param free: The velocity after the kick without Coulomb friction [rad/s].
    :param c: Coulomb friction per joint [N.m]; a joint with ``c_j <= 0`` slips.
    :param half: The kick's length [s].
    :param stuck: The joints first guessed stuck (those of the last kick); default: none.
    :return: (the friction torque [N.m], which joints are stuck, the direction each
        slipping joint's friction acts in, +-1).
    """
    n = len(c)
    sticky = c > 0.0
    stuck = np.zeros(n, dtype=bool) if stuck is None else stuck & sticky
    # The direction each slipping joint's friction acts in.
    direction = np.where(free > 0.0, -1.0, 1.0)
    for _ in range(2 * n + 2):
        friction = direction * c
        held = stuck.any()
        if held:
            friction[stuck] = 0.0
            rows = minv[stuck]
            friction[stuck] = -_solve(half * rows[:, stuck],
                                      free[stuck] + half * (rows @ friction))
        velocity = free + half * (minv @ friction)
        # A slipping joint that its friction turned round stops instead; a stuck joint that
        # needs more than its friction can give slips the way it is pushed.
        turned = (velocity * direction > 0.0) & sticky & ~stuck
        beyond = (np.abs(friction) > c) & stuck if held else None
        if not turned.any() and (beyond is None or not beyond.any()):
            return friction, stuck, direction
        if beyond is None:
            stuck = turned
        else:
            direction[beyond] = np.sign(friction[beyond])
            stuck = (stuck & ~beyond) | turned
    return np.where(stuck, np.clip(friction, -c, c), friction), stuck, direction


def _solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    # One held joint is the common case: numpy's solve costs more than the division.
    if len(matrix) == 1:
        return rhs / matrix[0, 0]
    return np.linalg.solve(matrix, rhs)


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
