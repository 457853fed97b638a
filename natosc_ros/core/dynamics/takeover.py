"""
A move's takeover of a swinging arm, without the kick of the model's error.

When a record ends the arm is still swinging under the experiment's law, and a move takes it
over. The move's torque is the model's, ``A~ u + c~ + g~``; whatever the true arm needs beyond
that (the prior's gravity error, friction) was until then carried by the law's own torque, and
at the takeover it is gone in one step. The arm then accelerates by that torque over its
inertia until the move's PD has built the error that replaces it: on the light link of the
off-axis 2-DOF arm under its prior, 25 rad/s^2 for 15 ms, against a move planned at 2. A
critically damped PD answers a step of torque with an acceleration overshoot of ``e^-2`` of
it whatever its gain, so a stiffer hold does not help.

Two things take the kick off. The move waits for the swing to turn (:class:`SwingTurn`), so
that it starts from rest: it has no swing to brake, and goes no further than the swing did.
And the missing torque is measured from the last states before the takeover, by the momentum
observer's balance over about a swing's period: what the arm was given, less what the
model's momentum gained. The move feeds it forward and fades it out over its own duration,
so that the PD takes it up as slowly as the move goes. The friction the controller models is
left out of it: the move compensates friction itself, as its plan says.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np
import pinocchio as pin

from .model import ArmModel

#: The shortest and longest spans of states the missing torque is averaged over [s]: the
#: span ends at the takeover and starts where the arm's velocity was closest to the
#: velocity it ends with (about a swing's period), so that the model's inertia error times
#: the swing's acceleration cancels. A fixed 50 ms span measured that too: with the
#: inertias 15 % off it was wrong by more than the push it had to find (0.3 N.m on a swinging
#: 2-DOF arm), over 0.2-0.6 s by 0.02 (median).
SHORTEST_WINDOW = 0.2
LONGEST_WINDOW = 0.6

#: Fewest states the estimate needs [-].
LEAST_STATES = 5

#: Longest a move waits for the swing it takes over to turn [s]: beyond half a swing's
#: period at the laws' gains (0.2-0.4 s).
LONGEST_WAIT = 0.5

#: A swing turns where its kinetic energy passes a minimum under this share of its peak over
#: the last states [-]: the noise of the velocities makes small minima elsewhere.
TURN_SHARE = 0.1

#: An arm whose joints all stay within this range over :data:`STILL_SPAN` of the wait is
#: not swinging (stiction holds it), and the move starts then [rad], [s].
STILL_MOTION = 1e-3
STILL_SPAN = 0.1


def missing_torque(model: ArmModel, t: np.ndarray, q: np.ndarray, dq: np.ndarray,
                   tau: np.ndarray, friction: Optional[np.ndarray] = None
                   ) -> Optional[np.ndarray]:
    """
    Estimate the torque the model misses on the arm, from its last states.

    The arm's generalized momentum ``p = A(q) dq`` changes at ``dp/dt = tau + C^T dq - g -
    d`` (the momentum observer's identity, exact for a rigid arm, with ``C`` the Coriolis
    matrix): over a span of the last states, what the model's momentum did not gain of what
    the arm was given is ``d``, the torque the model misses (its gravity error, friction),
    as a mean over the span. The span starts where the arm's momentum (in the model) was
    closest to its last, between :data:`SHORTEST_WINDOW` and :data:`LONGEST_WINDOW` back: on
    a swing, about a period, over which the acceleration, and with it the model's inertia
    error, averages out.

    :param model: The controller's model.
    :param t: State stamps, oldest first [s].
    :param q: Positions, one row per stamp [rad].
    :param dq: Velocities the arm reported, one row per stamp [rad/s].
    :param tau: The torque each state was answered with, one row per stamp [N.m]: it acts
        until the next state.
    :param friction: The friction the controller models, one row per stamp [N.m], taken out
        of the estimate (the move compensates it itself); None: none.
    :return: The missing torque per joint [N.m]; None with fewer than :data:`LEAST_STATES`
        states in the span, a model whose inertia factors scale its links (the paper's
        stages), or a non-finite result.
    """
    t = np.asarray(t, dtype=float)
    if len(t) < LEAST_STATES or not np.all(model.factors.inertia == 1.0):
        return None
    q, dq, tau = (np.asarray(a, dtype=float) for a in (q, dq, tau))
    last = len(t) - 1
    inertia = model.mass_matrix(q[last])
    since = t[last] - t
    candidates = np.flatnonzero((since >= SHORTEST_WINDOW - 1e-9)
                                & (since <= LONGEST_WINDOW + 1e-9))
    if len(candidates) == 0 or last - candidates[-1] + 1 < LEAST_STATES:
        return None
    unlike = np.linalg.norm((dq[candidates] - dq[last]) @ inertia, axis=1)
    first = int(candidates[int(np.argmin(unlike))])
    gained = inertia @ dq[last] - model.mass_matrix(q[first]) @ dq[first]
    # The torque holds over each step (a zero-order hold); the model's terms change along
    # it, so they take the trapezoid rule: the left rule's bias, half a step of the gravity's
    # change, was 1 % of a 0.3 N.m push.
    terms = np.array([pin.computeCoriolisMatrix(model.model, model.data, q[k], dq[k]).T @ dq[k]
                      - model.gravity(q[k]) for k in range(first, last + 1)])
    if friction is not None:
        terms -= np.asarray(friction, dtype=float)[first:last + 1]
    given = tau[first:last].sum(axis=0) + terms.sum(axis=0) - 0.5 * (terms[0] + terms[-1])
    missing = given / (last - first) - gained / float(t[last] - t[first])
    return missing if np.all(np.isfinite(missing)) else None


@dataclass
class SwingTurn:
    """
    Wait for the swing a move takes over to turn, where it stands still for an instant.

    There the move starts from rest: it brakes nothing, so it goes no further than the swing
    did, and the friction it finds is the static one. Taken over at the swing's centre
    instead, the 1-DOF bar at 2.8 rad/s braked over 4 rad at the move's deceleration.

    :ivar weights: Each joint's weight on its velocity: the inertia's diagonal [kg.m^2].
    :ivar deadline: The stamp by which the move takes over in any case [s].
    :ivar peak: The largest kinetic energy of the swing so far, in the weights [J].
    """

    weights: np.ndarray
    deadline: float
    peak: float = 0.0
    _energies: tuple = ()
    _since: Optional[float] = None
    _low: Optional[np.ndarray] = None
    _high: Optional[np.ndarray] = None

    def energy(self, dq: np.ndarray) -> float:
        """
        Give the swing's kinetic energy in the weights.

        :param dq: Joint velocities [rad/s].
        :return: ``sum w_j dq_j^2 / 2`` [J].
        """
        return 0.5 * float(np.dot(self.weights, np.square(dq)))

    def due(self, stamp: float, q: np.ndarray, dq: np.ndarray) -> bool:
        """
        Tell whether the move takes over at this state.

        :param stamp: The state's stamp [s].
        :param q: Joint positions [rad].
        :param dq: Joint velocities [rad/s].
        :return: True at the first state after the energy passed a minimum under
            :data:`TURN_SHARE` of the swing's peak (a share that rises to all of it by the
            deadline), once the arm has stood still for :data:`STILL_SPAN`, or at the
            deadline.
        """
        energy = self.energy(dq)
        self._energies = (*self._energies[-1:], energy)
        self.peak = max(self.peak, energy)
        if self._since is None:
            self._since, self._low, self._high = stamp, q.copy(), q.copy()
        self._low, self._high = np.minimum(self._low, q), np.maximum(self._high, q)
        still = (stamp - self._since >= STILL_SPAN
                 and float(np.max(self._high - self._low)) <= STILL_MOTION)
        if stamp >= self.deadline or still:
            return True
        if len(self._energies) < 2:
            return False
        # Where the joints do not turn together (two modes), the energy's minima stay high:
        # the bar is lowered over the wait, so that the deepest minimum comes first.
        waited = min(1.0, (stamp - self._since) / max(self.deadline - self._since, 1e-9))
        share = TURN_SHARE + (1.0 - TURN_SHARE) * waited
        before, now = self._energies
        return now > before and before <= share * self.peak


def fade(share: float) -> float:
    """
    Give how much of the missing torque a move still feeds forward, 1 at its start.

    :param share: Elapsed share of the move's duration [-].
    :return: ``1 - (10 s^3 - 15 s^4 + 6 s^5)``, from 1 to 0 with no step in the torque or its
        rate at either end [-].
    """
    s = min(1.0, max(0.0, share))
    return 1.0 - s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
