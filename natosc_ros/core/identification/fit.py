r"""
The fit: base parameters and friction that make the replayed records the measured ones.

Every record is cut into pieces; each piece is replayed on the candidate (:mod:`.replay`)
from a start state of its own, fitted with the rest (multiple shooting): an error early in a
record does not pile up along it, and no piece relies on a measured velocity, which a real
arm's driver differences and filters. The unknowns ``x = (theta_b, b, c[, o])`` and the starts
``s`` minimise

.. math::

    \sum_{pieces} |q_{replay}(x, s) - q_{measured}|^2 / \sigma^2
    + \sum_i (x_i - x_{prior,i})^2 / \sigma_{prior,i}^2,

by Gauss-Newton on the replay's own sensitivities, the starts eliminated piece by piece, in
passes of ever narrower Coulomb friction (a smooth misfit first, then a friction that holds
a stuck joint nearly as the arm's does). The prior term is what keeps a combination the
records do not see at the prior's value; with it, the posterior covariance
``C = (J^T J / (sigma^2 tau) + diag(sigma_prior^-2))^-1`` says, per base parameter, whether
the experiments determined it (its standard deviation well below the prior's) or not.
``tau`` is the residuals' integrated autocorrelation time in samples: what the model leaves
(torque ripple no replay has, a stiction it smooths) is not white noise, and ``tau``
correlated samples carry about as much as one.
"""

from dataclasses import dataclass
from functools import partial
import math
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np

from .experiments import Record, STILL_WINDOW
from .replay import (answered_velocities, ClosedLoop, compensation_of, COULOMB_WIDTH,
                     piece_bounds, Shot)
from .workers import default_workers, LoopWorkers
from ..dynamics.interface import TorqueInterface
from ..exceptions import NatoscError


class FitError(NatoscError):
    """The fit cannot reproduce the records."""


#: Smallest standard deviation of an unknown, as a share of its prior's, a fit may report:
#: the noise of a record bounds what it can tell, far above this [-].
CREDIBLE_STD = 1e-12


@dataclass(frozen=True)
class FitSettings:
    """
    How the records are fitted.

    :ivar segment: Length of a replayed piece [s].
    :ivar warm_segment: Length of the pieces the fit starts with [s]; 0: none.
    :ivar noise_floor: Smallest position noise the weights assume [rad].
    :ivar prior_uncertainty: Prior standard deviation of a base parameter, relative to its
        scale [-].
    :ivar friction_scale: Prior standard deviation of a viscous friction [N.m.s/rad].
    :ivar coulomb_scale: Prior standard deviation of a Coulomb friction [N.m].
    :ivar offset_scale: Prior standard deviation of a torque offset [N.m].
    :ivar most_delay: Longest loop delay looked for in the records [steps].
    :ivar still: A record is fitted up to where no joint moves more than this in 0.1 s: the
        arm held by stiction [rad].
    :ivar determined_ratio: A parameter is determined when the records shrink its standard
        deviation below this share of the prior's [-].
    :ivar iterations: Most Gauss-Newton iterations of the first pass (and the warm one).
    :ivar refine_iterations: Most Gauss-Newton iterations of each narrower pass, which starts
        near its answer.
    :ivar coulomb_widths: Widths of the replay's Coulomb friction, one pass each, widest first
        (:attr:`.replay.ClosedLoop.coulomb_width`): the wide one gives a smooth misfit to
        descend from the prior, the narrow one holds a stuck joint as the arm's friction does,
        where the wide one lets it creep [rad/s]. A narrower pass is kept only if it leaves
        no more misfit than the one before.
    :ivar narrow_above: A narrower pass runs only if some joint's fitted Coulomb friction is
        larger than this: without friction to hold a joint, the width changes nothing but the
        fit's time [N.m].
    :ivar tolerance: Stop when no scaled step is larger [-].
    :ivar converged: Stop when no step is larger than this share of its unknown's posterior
        standard deviation (before the residuals' correlation time, which makes the reported
        ones about 7 times larger): more iterations would move the estimate by less than a
        tenth of its reported uncertainty [-].
    :ivar worst_rms: A fit that leaves more than this is refused [rad].
    :ivar workers: Processes the replays are split over; 0: as many as pay for the arm
        (:func:`.workers.default_workers`); 1: none (the replays in this process).
    """

    segment: float = 0.25
    warm_segment: float = 0.25
    noise_floor: float = 1e-6
    prior_uncertainty: float = 0.3
    friction_scale: float = 0.1
    coulomb_scale: float = 0.1
    offset_scale: float = 0.5
    most_delay: int = 10
    still: float = 1e-3
    determined_ratio: float = 0.1
    iterations: int = 12
    refine_iterations: int = 6
    coulomb_widths: Tuple[float, ...] = (0.01, 0.004)
    narrow_above: float = 1e-3
    tolerance: float = 1e-9
    converged: float = 0.5
    worst_rms: float = 5e-3
    workers: int = 0


@dataclass(frozen=True, eq=False)
class FitResult:
    """
    The fitted base parameters, friction and their uncertainty.

    :ivar theta_b: Base parameters ([kg], [kg.m], [kg.m^2]).
    :ivar friction: Viscous friction per joint [N.m.s/rad].
    :ivar coulomb: Coulomb friction per joint [N.m].
    :ivar offset: Torque offset per joint the arm adds to every command [N.m]; None if the
        loop has no offsets.
    :ivar std: Standard deviation of each unknown (base parameters, viscous then Coulomb
        frictions, then the offsets).
    :ivar prior_std: The prior's standard deviation of each unknown.
    :ivar determined: Which unknowns the records determined.
    :ivar rms: Position residual after the fit [rad].
    :ivar iterations: Gauss-Newton iterations taken.
    :ivar samples: Residual samples (joints times samples).
    :ivar delay: The loop's delay the replay assumed [steps].
    :ivar starts: Each piece's fitted start state (``q [rad], dq [rad/s]``), in the order of
        :func:`cut_pieces` with ``segment``.
    :ivar segment: Length of the pieces of the last pass [s].
    :ivar correlation: The residuals' integrated autocorrelation time, which ``std``
        accounts for [samples].
    :ivar coulomb_width: Width of the replay's Coulomb friction the fit ended with [rad/s].
    """

    theta_b: np.ndarray
    friction: np.ndarray
    coulomb: np.ndarray
    std: np.ndarray
    prior_std: np.ndarray
    determined: np.ndarray
    rms: float
    iterations: int
    samples: int
    delay: int = 0
    starts: Tuple[np.ndarray, ...] = ()
    segment: float = 0.0
    correlation: float = 1.0
    coulomb_width: float = COULOMB_WIDTH
    offset: Optional[np.ndarray] = None

    @property
    def drive(self) -> np.ndarray:
        """
        Stack the fitted drive terms as the replay takes them.

        :return: Viscous [N.m.s/rad] then Coulomb [N.m] frictions, then the offsets [N.m]
            if fitted.
        """
        return np.concatenate([self.friction, self.coulomb]
                              + ([] if self.offset is None else [self.offset]))


def parameter_scales(loop: ClosedLoop, scales: np.ndarray) -> np.ndarray:
    """
    Give a typical size per base parameter.

    :param loop: The closed loop (its base parameters).
    :param scales: Typical size of each link parameter (``link_scales``).
    :return: ``|P| scales`` per base parameter ([kg], [kg.m], [kg.m^2]).
    """
    return np.abs(loop.base.projection) @ np.asarray(scales, dtype=float)


def lower_bounds(loop: ClosedLoop) -> np.ndarray:
    """
    Give each unknown's physical floor: no armature and no friction is below zero.

    Left free, a light joint's viscous friction went to -0.08 N.m.s/rad on an iiwa's records:
    its replay then grows a swing by itself, the sensitivities overflow (1e60 and more, at a
    misfit still small) and the fit stops there, its standard deviations 0.

    :param loop: The closed loop (its base parameters, joints and offsets).
    :return: Per unknown (base parameters, viscous then Coulomb frictions, then the offsets):
        0 for an armature (``IA_j``) and each friction, else ``-inf``.
    """
    nb, n = len(loop.base.names), loop.dof
    low = np.full(loop.unknowns, -np.inf)
    low[[i for i, name in enumerate(loop.base.names) if name.startswith('IA_')]] = 0.0
    low[nb:nb + 2 * n] = 0.0
    return low


@dataclass(frozen=True, eq=False)
class Piece:
    """
    A stretch of a record replayed from a start state of its own.

    :ivar record: Index of its record.
    :ivar first: Index of its first sample in the record.
    :ivar last: Index of its last sample.
    :ivar steps: Time steps it spans.
    :ivar index: Step of each of its samples, from ``first`` to ``last``.
    :ivar applied: Motor torques of its first ``delay`` steps, from the record's efforts
        [N.m], or None (the record has none).
    :ivar compensation: The law's Coulomb compensation of each step, from the measured
        velocities [N.m], or None (the law has none).
    :ivar velocity: The measured velocities the law's damping answered at each step
        [rad/s], or None (the law has none).
    """

    record: int
    first: int
    last: int
    steps: int
    index: np.ndarray
    applied: Optional[np.ndarray]
    compensation: Optional[np.ndarray] = None
    velocity: Optional[np.ndarray] = None


def moving_until(record: Record, still: float, window: float = STILL_WINDOW) -> int:
    """
    Find where a record's motion ends.

    Coulomb friction stops a swing and then holds the arm: a smooth friction model would
    creep where the arm sticks, and a still arm says nothing about its inertia.

    :param record: The record.
    :param still: A motion smaller than this over ``window`` is standing still [rad].
    :param window: The span motion is looked for over [s].
    :return: Index of the last sample of the moving part (the last, if it never stops).
    """
    if still <= 0.0:
        return len(record.t) - 1
    # For each sample, the widest swing of any joint in the window that starts there.
    width = max(2, int(np.searchsorted(record.t, record.t[0] + window)))
    if width >= len(record.t):
        return len(record.t) - 1
    views = np.lib.stride_tricks.sliding_window_view(record.q, width, axis=0)
    swing = np.ptp(views, axis=-1).max(axis=-1)
    moving = np.flatnonzero(swing > still)
    if not len(moving):
        return min(width, len(record.t) - 1)
    return min(int(moving[-1]) + width, len(record.t) - 1)


def cut_pieces(records: Sequence[Record], segment: float, dt: float, delay: int,
               still: float = 0.0, window: float = STILL_WINDOW,
               added: Optional[TorqueInterface] = None) -> Tuple[Piece, ...]:
    """
    Cut records into pieces, each up to where it stops moving.

    :param records: The records.
    :param segment: Length of a piece [s].
    :param dt: Time step [s].
    :param delay: Steps between the state a command answers and the step it acts in.
    :param still: A motion smaller than this over ``window`` is standing still [rad];
        0: keep every sample.
    :param window: The span motion is looked for over [s].
    :param added: What the robot added to the commands (a gravity compensated one's own
        gravity): the first steps' torques are taken less it, at the recorded poses, as the
        commands that were sent; None: nothing.
    :return: The pieces of every record, in order.
    """
    pieces = []
    for r, record in enumerate(records):
        end = moving_until(record, still, window)
        for a, b in piece_bounds(record.t[:end + 1], segment, dt):
            steps = int(round((record.t[b] - record.t[a]) / dt))
            index = np.clip(np.round((record.t[a:b + 1] - record.t[a]) / dt).astype(int),
                            0, steps)
            applied = None
            # A state's effort is the torque of the step that ended at it: the piece's k-th
            # step is told by sample a + 1 + k.
            if delay and record.effort is not None and a + 1 + delay <= len(record.effort):
                applied = np.array(record.effort[a + 1:a + 1 + delay])
                if added is not None:
                    # The robot's gravity over each step, about its midpoint, as it followed
                    # the arm.
                    middle = 0.5 * (record.q[a:a + delay] + record.q[a + 1:a + 1 + delay])
                    applied = applied - np.array([added.gravity(q) for q in middle])
            compensation = compensation_of(record.experiment, record.dq[a:b + 1], index,
                                           steps)
            velocity = (answered_velocities(record.dq[a:b + 1], index, steps)
                        if record.experiment.kv > 0.0 else None)
            pieces.append(Piece(r, a, b, steps, index, applied, compensation, velocity))
    return tuple(pieces)


def initial_starts(records: Sequence[Record], pieces: Sequence[Piece]) -> list:
    """
    Take each piece's start state from its first measured sample.

    :param records: The records.
    :param pieces: Their pieces.
    :return: ``(q [rad], dq [rad/s])`` per piece, concatenated.
    """
    return [np.concatenate([records[p.record].q[p.first], records[p.record].dq[p.first]])
            for p in pieces]


@dataclass(frozen=True, eq=False)
class Normal:
    r"""
    The normal equations of the records, the pieces' start states eliminated.

    Each piece starts from a state of its own, an unknown beside the global ones (multiple
    shooting): a measured velocity is too poor a start (differenced, filtered, late) and a
    measured position carries the noise. The starts are eliminated piece by piece (the
    Schur complement), so ``hessian`` is the global unknowns' information with every start
    free.

    :ivar hessian: ``J^T J`` of the global unknowns, starts eliminated.
    :ivar gradient: ``J^T r``, starts eliminated.
    :ivar cost: ``r^T r`` [rad^2].
    :ivar count: Residual samples.
    :ivar starts: Each piece's start state the residual was taken at.
    :ivar local: Per piece ``(H_ll, H_lg, g_l)``, to step the starts.
    :ivar direct: ``(J_g^T J_g, J_g^T r)`` of the global unknowns with the starts held.
    :ivar residuals: Per piece, the replay less the record, one row per sample [rad].
    """

    hessian: np.ndarray
    gradient: np.ndarray
    cost: float
    count: int
    starts: list
    local: list
    direct: Tuple[np.ndarray, np.ndarray] = (np.zeros((0, 0)), np.zeros(0))
    residuals: Tuple[np.ndarray, ...] = ()

    def damped(self, damping: float) -> Tuple[np.ndarray, np.ndarray, list]:
        """
        Eliminate the starts from the normal equations with the starts' own steps damped.

        A Levenberg damping of the global step alone leaves each start its full Gauss-Newton
        step, which can raise the misfit however short the global step is (a stiction the
        model smooths, a start far off): then no damping finds a step at all.

        :param damping: Levenberg factor on the diagonal of each start's block [-].
        :return: (hessian, gradient, per piece the inverse of its damped start block).
        """
        hessian, gradient = (m.copy() for m in self.direct)
        inverses = []
        for h_ll, h_lg, g_l in self.local:
            inverse = _local_inverse(h_ll, damping)
            hessian -= h_lg.T @ inverse @ h_lg
            gradient -= h_lg.T @ inverse @ g_l
            inverses.append(inverse)
        return hessian, gradient, inverses

    def start_steps(self, step: np.ndarray, inverses: Optional[list] = None) -> list:
        """
        Step each piece's start state along with a step of the global unknowns.

        :param step: The global step.
        :param inverses: The damped start blocks' inverses (:meth:`damped`); default:
            undamped.
        :return: The best start states for it, per piece.
        """
        if inverses is None:
            inverses = [_local_inverse(h_ll, 0.0) for h_ll, _, _ in self.local]
        return [start - inverse @ (g + coupling @ step)
                for start, inverse, (_, coupling, g) in zip(self.starts, inverses, self.local)]


def _local_inverse(h_ll: np.ndarray, damping: float) -> np.ndarray:
    # A start the piece does not see (a joint at rest) is held by a whisker.
    return np.linalg.inv(h_ll + damping * np.diag(np.diag(h_ll))
                         + 1e-12 * (np.trace(h_ll) + 1.0) * np.eye(len(h_ll)))


def piece_terms(loop: ClosedLoop, records: Sequence[Record], pieces: Sequence[Piece],
                starts: Sequence[np.ndarray], x: np.ndarray, dt: float,
                delay: int = 0) -> list:
    """
    Replay pieces from their starts and give each piece's terms of the normal equations.

    :param loop: The closed loop.
    :param records: The records the pieces are cut from.
    :param pieces: The pieces.
    :param starts: Each piece's start state (``q [rad], dq [rad/s]``).
    :param x: Base parameters, viscous then Coulomb frictions.
    :param dt: Time step [s].
    :param delay: Steps between the state a command answers and the step it acts in.
    :return: Per piece ``(residual [rad], J_l^T J_l, J_l^T J_g, J_l^T r, J_g^T J_g,
        J_g^T r)``, with ``J_g`` the sensitivities to ``x`` and ``J_l`` to the start.
    """
    nb, n, p = len(loop.base.names), loop.dof, len(x)
    loop.set_candidate(x[:nb])
    shots = [Shot(records[piece.record].experiment, start[:n], start[n:], piece.steps,
                  piece.applied, piece.compensation, piece.velocity)
             for piece, start in zip(pieces, starts)]
    trajectories = loop.run_many(shots, dt, x[nb:], sensitivity=True, delay=delay,
                                 start_sensitivity=True)
    terms = []
    for piece, trajectory in zip(pieces, trajectories):
        record = records[piece.record]
        residuals = trajectory.q[piece.index] - record.q[piece.first:piece.last + 1]
        residual = residuals.reshape(-1)
        jacobian = trajectory.sensitivity[piece.index].reshape(residual.size, -1)
        j_g, j_l = jacobian[:, :p], jacobian[:, p:]
        terms.append((residuals, j_l.T @ j_l, j_l.T @ j_g, j_l.T @ residual, j_g.T @ j_g,
                      j_g.T @ residual))
    return terms


def _piece_terms(loop: ClosedLoop, records: Sequence[Record], items: Sequence[tuple],
                 x: np.ndarray, width: float, dt: float, delay: int) -> list:
    # A worker's share of the pieces (LoopWorkers.each): the width is the caller's pass's.
    loop.coulomb_width = width
    pieces, starts = zip(*items)
    return piece_terms(loop, records, pieces, starts, x, dt, delay)


def information(loop: ClosedLoop, records: Sequence[Record], x: np.ndarray,
                segment: float, dt: float, delay: int = 0,
                starts: Optional[list] = None, still: float = 0.0,
                workers: Optional[LoopWorkers] = None,
                pieces: Optional[Sequence[Piece]] = None) -> Normal:
    """
    Accumulate the normal equations of the records at ``x``.

    :param loop: The closed loop.
    :param records: The records (measured, or predicted for planning).
    :param x: Base parameters, viscous then Coulomb frictions.
    :param segment: Length of a replayed piece [s].
    :param dt: Time step [s].
    :param delay: Steps between the state a command answers and the step it acts in.
    :param starts: Start state of each piece (``q [rad], dq [rad/s]``); default: the
        measured ones.
    :param still: A record is used up to where it moves less than this in 0.1 s [rad].
    :param workers: Worker processes for the replays, their context these records; None:
        the replays here.
    :param pieces: The records cut already (:func:`cut_pieces` with ``segment``, ``delay``
        and ``still``); default: cut here.
    :return: The normal equations.
    """
    nb = len(loop.base.names)
    p = len(x)
    if pieces is None:
        pieces = cut_pieces(records, segment, dt, delay, still, added=loop.vendor)
    if starts is None:
        starts = initial_starts(records, pieces)
    if workers is None:
        terms = piece_terms(loop, records, pieces, starts, x, dt, delay)
    else:
        terms = workers.shares(partial(_piece_terms, x=x, width=loop.coulomb_width, dt=dt,
                                       delay=delay), list(zip(pieces, starts)))
        # The callers read the candidate off the loop (the planner's next checks).
        loop.set_candidate(x[:nb])
    hessian, gradient, cost, count, local = np.zeros((p, p)), np.zeros(p), 0.0, 0, []
    direct_hessian, direct_gradient = np.zeros((p, p)), np.zeros(p)
    for residuals, h_ll, h_lg, g_l, a_gg, b_g in terms:
        inverse = _local_inverse(h_ll, 0.0)
        direct_hessian += a_gg
        direct_gradient += b_g
        hessian += a_gg - h_lg.T @ inverse @ h_lg
        gradient += b_g - h_lg.T @ inverse @ g_l
        cost += float(np.sum(residuals ** 2))
        count += residuals.size
        local.append((h_ll, h_lg, g_l))
    return Normal(hessian=hessian, gradient=gradient, cost=cost, count=count,
                  starts=list(starts), local=local, direct=(direct_hessian, direct_gradient),
                  residuals=tuple(t[0] for t in terms))


def information_each(loop: ClosedLoop, records: Sequence[Record], x: np.ndarray,
                     segment: float, dt: float, delay: int = 0) -> List[np.ndarray]:
    """
    Give each record's own information at ``x``, every record's pieces replayed at once.

    :param loop: The closed loop.
    :param records: The records (predicted, for planning).
    :param x: Base parameters, viscous then Coulomb frictions.
    :param segment: Length of a replayed piece [s].
    :param dt: Time step [s].
    :param delay: Steps between the state a command answers and the step it acts in.
    :return: Per record, ``J^T J`` of the global unknowns with its pieces' starts
        eliminated, as :func:`information` gives for that record alone.
    """
    p = len(x)
    pieces = cut_pieces(records, segment, dt, delay, added=loop.vendor)
    terms = piece_terms(loop, records, pieces, initial_starts(records, pieces), x, dt, delay)
    hessians = [np.zeros((p, p)) for _ in records]
    for piece, (_, h_ll, h_lg, _, a_gg, _) in zip(pieces, terms):
        hessians[piece.record] += a_gg - h_lg.T @ _local_inverse(h_ll, 0.0) @ h_lg
    return hessians


def _gauss_newton(loop: ClosedLoop, records: Sequence[Record], x: np.ndarray,
                  x_prior: np.ndarray, weight: np.ndarray, dt: float, delay: int,
                  segment: float, most: int, settings: FitSettings,
                  progress: Optional[Callable[[int, float], None]],
                  starts: Optional[list] = None,
                  workers: Optional[LoopWorkers] = None) -> Tuple[np.ndarray, Normal, int]:
    """
    Minimise the misfit from ``x`` with pieces of ``segment`` seconds (Levenberg steps).

    Each step is projected onto :func:`lower_bounds`: a bound the step would cross holds the
    unknown at it, and the rest of the step is taken.
    """
    iterations, damping = 0, 0.0
    low = lower_bounds(loop)
    x = np.maximum(x, low)
    # Where each record stops moving is the records', not the candidate's: cut them once.
    pieces = cut_pieces(records, segment, dt, delay, settings.still, added=loop.vendor)

    def normal_at(point, starts=None):
        return information(loop, records, point, segment, dt, delay, starts,
                           settings.still, workers, pieces)

    current = normal_at(x, starts)
    for iterations in range(1, most + 1):
        # The weights follow the residual: early on the prior's own misfit, at the end the
        # noise (never below the floor, so a clean record does not erase the prior term).
        sigma2 = max(current.cost / current.count, settings.noise_floor ** 2)
        total = current.cost / sigma2 + float(weight @ (x - x_prior) ** 2)
        while True:
            # The damping shortens the starts' steps as well as the global one.
            hessian, gradient, inverses = ((current.hessian, current.gradient, None)
                                           if damping == 0.0 else current.damped(damping))
            normal = hessian / sigma2 + np.diag(weight)
            rhs = -(gradient / sigma2 + weight * (x - x_prior))
            step = np.linalg.solve(normal + damping * np.diag(np.diag(normal)), rhs)
            step = np.maximum(x + step, low) - x
            # The posterior standard deviations without the residuals' correlation time:
            # smaller than the reported ones, so the test is the stricter for it. (With the
            # starts eliminated undamped, rounding can leave a diagonal a hair below zero.)
            posterior = np.sqrt(np.abs(np.diag(np.linalg.inv(normal))))
            trial = x + step
            candidate = normal_at(trial, current.start_steps(step, inverses))
            trial_total = candidate.cost / sigma2 + float(weight @ (trial - x_prior) ** 2)
            if math.isfinite(trial_total) and trial_total <= total * (1.0 + 1e-12):
                damping = damping / 10.0 if damping > 1e-6 else 0.0
                break
            if np.max(np.abs(step) / posterior) < settings.converged:
                # A step this small, refused, is the misfit's roughness at the answer: more
                # damping would only shorten it further (up to 12 more replays of every
                # piece, for nothing).
                damping = math.inf
                break
            damping = max(1e-4, 10.0 * damping)
            if damping > 1e8:
                break
        if damping > 1e8:
            # No step lowers the misfit: this is as close as the model gets (a record the
            # model cannot follow exactly, e.g. stiction), or the answer. The residual
            # judges it.
            damping = 0.0
            break
        x, current = trial, candidate
        if progress is not None:
            progress(iterations, math.sqrt(current.cost / current.count))
        if np.max(np.abs(step) * np.sqrt(weight)) < settings.tolerance or \
                np.max(np.abs(step) / posterior) < settings.converged:
            break
    return x, current, iterations


def fit_records(loop: ClosedLoop, records: Sequence[Record], x_prior: np.ndarray,
                prior_std: np.ndarray, dt: float, settings: FitSettings = FitSettings(),
                x_start: Optional[np.ndarray] = None,
                progress: Optional[Callable[[int, float], None]] = None,
                delay: int = 0) -> FitResult:
    """
    Fit base parameters and friction to records by Gauss-Newton on the replay.

    The fit starts with short pieces (``settings.warm_segment``), on which a prior far from
    the truth still predicts each piece's motion, and ends with the full ``segment``.

    :param loop: The closed loop (the controller's law, the candidate arm).
    :param records: The records to reproduce.
    :param x_prior: Prior base parameters, viscous then Coulomb frictions.
    :param prior_std: Prior standard deviation of each unknown.
    :param dt: Time step of the arm's interface [s].
    :param settings: The fit's settings.
    :param x_start: Where to start; default: the prior.
    :param progress: Called with (iteration, rms [rad]) after each iteration.
    :param delay: Steps between the state a command answers and the step it acts in.
    :return: The fit.
    :raises FitError: If the records are not reproduced.
    """
    if not records:
        raise FitError('nothing to fit: no record')
    nb, n = len(loop.base.names), loop.dof
    x_prior = np.asarray(x_prior, dtype=float)
    weight = 1.0 / np.asarray(prior_std, dtype=float) ** 2
    x = np.array(x_prior if x_start is None else x_start, dtype=float)
    if not settings.coulomb_widths or min(settings.coulomb_widths) <= 0.0:
        raise FitError(f'the Coulomb widths must be > 0 rad/s, got {settings.coulomb_widths}')
    widths = settings.coulomb_widths
    segments = [settings.segment]
    if 0.0 < settings.warm_segment < settings.segment:
        segments.insert(0, settings.warm_segment)
    iterations, width = 0, widths[0]
    count = settings.workers or default_workers(loop.dof)
    workers = LoopWorkers(loop, tuple(records), count) if count > 1 else None
    try:
        with loop.coulomb_width_of(width):
            for segment in segments:
                x, current, taken = _gauss_newton(
                    loop, records, x, x_prior, weight, dt, delay, segment,
                    settings.iterations, settings, progress, workers=workers)
                iterations += taken
        for narrower in widths[1:]:
            if np.max(np.abs(x[nb + n:nb + 2 * n]), initial=0.0) <= settings.narrow_above:
                # No friction to hold a joint (a clean arm): a narrower tanh only costs time.
                break
            # Narrowing the friction changes the replay, not the pieces: their fitted starts
            # stay the best guess (a measured velocity is a poor one).
            with loop.coulomb_width_of(narrower):
                trial_x, trial, taken = _gauss_newton(
                    loop, records, x, x_prior, weight, dt, delay, settings.segment,
                    settings.refine_iterations, settings, progress, current.starts,
                    workers=workers)
            iterations += taken
            if trial.cost > current.cost:
                # The narrow tanh's misfit is rougher; where its descent ends higher than the
                # wide one's, the wide one is the better model of these records.
                break
            x, current, width = trial_x, trial, narrower
    finally:
        if workers is not None:
            workers.close()
    rms = math.sqrt(current.cost / current.count)
    if not math.isfinite(rms) or rms > settings.worst_rms:
        raise FitError(f'the records are not reproduced: {rms:.3g} rad rms after the fit')
    sigma2 = max(current.cost / current.count, settings.noise_floor ** 2)
    tau = correlation_time(current.residuals)
    prior_std = np.asarray(prior_std, dtype=float)
    finite = bool(np.all(np.isfinite(current.hessian)))
    covariance = (np.linalg.inv(current.hessian / (sigma2 * tau) + np.diag(weight)) if finite
                  else np.zeros((len(x), len(x))))
    std = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    if not finite or np.any(std < CREDIBLE_STD * prior_std):
        # Sensitivities that overflow (a replay that grows a swing by itself) make a
        # parameter look known to 1e-90 of its prior: an answer no noisy record can give.
        worst = int(np.argmin(std / prior_std))
        kinds = ('viscous friction', 'Coulomb friction', 'torque offset')
        name = (loop.base.names[worst] if worst < nb else
                f'the {kinds[(worst - nb) // n]} of joint {(worst - nb) % n + 1}')
        raise FitError(f'the replays diverge at the fitted parameters (their sensitivities '
                       f'overflow; {name} would be known to {std[worst] / prior_std[worst]:.1g} '
                       'of its prior): the records are not reproduced by a stable model')
    determined = std < settings.determined_ratio * prior_std
    for array in (std, determined):
        array.setflags(write=False)
    return FitResult(theta_b=x[:nb].copy(), friction=x[nb:nb + n].copy(),
                     coulomb=x[nb + n:nb + 2 * n].copy(),
                     offset=x[nb + 2 * n:].copy() if loop.offsets else None,
                     std=std, prior_std=prior_std,
                     determined=determined, rms=rms, iterations=iterations,
                     samples=current.count, delay=delay, starts=tuple(current.starts),
                     segment=settings.segment, correlation=tau, coulomb_width=width)


def correlation_time(residuals: Sequence[np.ndarray], most: int = 1000) -> float:
    """
    Give the integrated autocorrelation time of the residuals, pooled over pieces and joints.

    ``1 + 2 sum_k rho_k`` over the lags before the pooled autocorrelation ``rho`` first
    turns negative (or ``most``): the number of samples that carry about as much as one
    independent sample.

    :param residuals: Per piece, one row per sample, one column per joint [rad].
    :param most: Longest lag summed [samples].
    :return: The time [samples], at least 1.
    """
    longest = max((len(r) for r in residuals), default=0)
    lags = min(most, longest - 1)
    if lags < 1:
        return 1.0
    products = np.zeros(lags + 1)
    for residual in residuals:
        # Not centred: a piece's mean misfit is an error the whole piece shares, and taking
        # it out would shrink the estimate for pieces not much longer than the time itself.
        spectrum = np.fft.rfft(residual, n=2 * len(residual), axis=0)
        # Sums of x_i x_(i+k) for every lag at once, each piece on its own.
        sums = np.fft.irfft(np.abs(spectrum) ** 2, axis=0)[:len(residual)].sum(axis=1)
        products[:min(lags + 1, len(sums))] += sums[:lags + 1]
    if products[0] <= 0.0:
        return 1.0
    rho = products / products[0]
    negative = np.flatnonzero(rho < 0.0)
    end = int(negative[0]) if len(negative) else lags + 1
    return max(1.0, float(1.0 + 2.0 * rho[1:end].sum()))


def fitted_traces(loop: ClosedLoop, records: Sequence[Record], fit: FitResult, dt: float,
                  still: float) -> Tuple[Tuple[np.ndarray, np.ndarray], ...]:
    """
    Replay each record's pieces on the fit, each from its fitted start.

    :param loop: The closed loop.
    :param records: The records the fit was made on.
    :param fit: The fit.
    :param dt: Time step [s].
    :param still: As the fit's ``still`` [rad].
    :return: Per record, (times [s], positions [rad]) with NaN rows between pieces.
    """
    n = loop.dof
    loop.set_candidate(fit.theta_b)
    frictions = fit.drive
    pieces = cut_pieces(records, fit.segment, dt, fit.delay, still, added=loop.vendor)
    times = [[] for _ in records]
    positions = [[] for _ in records]
    shots = [Shot(records[piece.record].experiment, start[:n], start[n:], piece.steps,
                  piece.applied, piece.compensation, piece.velocity)
             for piece, start in zip(pieces, fit.starts)]
    with loop.coulomb_width_of(fit.coulomb_width):
        trajectories = loop.run_many(shots, dt, frictions, delay=fit.delay)
    for piece, trajectory in zip(pieces, trajectories):
        record = records[piece.record]
        times[piece.record] += [record.t[piece.first] + dt * np.arange(piece.steps + 1),
                                [np.nan]]
        positions[piece.record] += [trajectory.q, np.full((1, n), np.nan)]
    return tuple((np.concatenate(t), np.concatenate(q)) if t else
                 (np.empty(0), np.empty((0, n))) for t, q in zip(times, positions))
