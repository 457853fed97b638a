r"""
The fit: base parameters and viscous friction that make the replayed records the measured ones.

Every record is cut into pieces; each piece is replayed on the candidate from its own first
measured state (:mod:`.replay`), so that an error early in a record does not pile up along it.
The unknowns ``x = (theta_b, b)`` minimise

.. math::

    \sum_{pieces} |q_{replay}(x) - q_{measured}|^2 / \sigma^2
    + \sum_i (x_i - x_{prior,i})^2 / \sigma_{prior,i}^2,

by Gauss-Newton on the replay's own sensitivities. The prior term is what keeps a
combination the records do not see at the prior's value; with it, the posterior covariance
``C = (J^T J / sigma^2 + diag(sigma_prior^-2))^-1`` says, per base parameter, whether the
experiments determined it (its standard deviation well below the prior's) or not.
"""

from dataclasses import dataclass
import math
from typing import Callable, Optional, Sequence, Tuple

import numpy as np

from .experiments import Record
from .replay import ClosedLoop, piece_bounds
from ..exceptions import NatoscError


class FitError(NatoscError):
    """The fit cannot reproduce the records."""


@dataclass(frozen=True)
class FitSettings:
    """
    How the records are fitted.

    :ivar segment: Length of a replayed piece [s].
    :ivar noise_floor: Smallest position noise the weights assume [rad].
    :ivar prior_uncertainty: Prior standard deviation of a base parameter, relative to its
        scale [-].
    :ivar friction_scale: Prior standard deviation of a viscous friction [N.m.s/rad].
    :ivar determined_ratio: A parameter is determined when the records shrink its standard
        deviation below this share of the prior's [-].
    :ivar iterations: Most Gauss-Newton iterations.
    :ivar tolerance: Stop when no scaled step is larger [-].
    :ivar worst_rms: A fit that leaves more than this is refused [rad].
    """

    segment: float = 1.0
    noise_floor: float = 1e-6
    prior_uncertainty: float = 0.3
    friction_scale: float = 0.1
    determined_ratio: float = 0.1
    iterations: int = 12
    tolerance: float = 1e-9
    worst_rms: float = 5e-3


@dataclass(frozen=True, eq=False)
class FitResult:
    """
    The fitted base parameters, friction and their uncertainty.

    :ivar theta_b: Base parameters ([kg], [kg.m], [kg.m^2]).
    :ivar friction: Viscous friction per joint [N.m.s/rad].
    :ivar std: Standard deviation of each unknown (base parameters, then frictions).
    :ivar prior_std: The prior's standard deviation of each unknown.
    :ivar determined: Which unknowns the records determined.
    :ivar rms: Position residual after the fit [rad].
    :ivar iterations: Gauss-Newton iterations taken.
    :ivar samples: Residual samples (joints times samples).
    """

    theta_b: np.ndarray
    friction: np.ndarray
    std: np.ndarray
    prior_std: np.ndarray
    determined: np.ndarray
    rms: float
    iterations: int
    samples: int


def parameter_scales(loop: ClosedLoop, scales: np.ndarray) -> np.ndarray:
    """
    Give a typical size per base parameter.

    :param loop: The closed loop (its base parameters).
    :param scales: Typical size of each link parameter (``link_scales``).
    :return: ``|P| scales`` per base parameter ([kg], [kg.m], [kg.m^2]).
    """
    return np.abs(loop.base.projection) @ np.asarray(scales, dtype=float)


def information(loop: ClosedLoop, records: Sequence[Record], x: np.ndarray,
                segment: float, dt: float) -> Tuple[np.ndarray, np.ndarray, float, int]:
    """
    Accumulate the normal equations of the records at ``x``.

    :param loop: The closed loop.
    :param records: The records (measured, or predicted for planning).
    :param x: Base parameters then frictions.
    :param segment: Length of a replayed piece [s].
    :param dt: Time step [s].
    :return: (``J^T J``, ``J^T r``, ``r^T r`` [rad^2], residual count).
    """
    nb = len(loop.base.names)
    loop.set_candidate(x[:nb])
    p = len(x)
    hessian, gradient, cost, count = np.zeros((p, p)), np.zeros(p), 0.0, 0
    for record in records:
        for a, b in piece_bounds(record.t, segment, dt):
            steps = int(round((record.t[b] - record.t[a]) / dt))
            trajectory = loop.run(record.experiment, record.q[a], record.dq[a], steps, dt,
                                  x[nb:], sensitivity=True)
            index = np.clip(np.round((record.t[a + 1:b + 1] - record.t[a]) / dt).astype(int),
                            0, steps)
            residual = (trajectory.q[index] - record.q[a + 1:b + 1]).reshape(-1)
            jacobian = trajectory.sensitivity[index].reshape(-1, p)
            hessian += jacobian.T @ jacobian
            gradient += jacobian.T @ residual
            cost += float(residual @ residual)
            count += residual.size
    return hessian, gradient, cost, count


def fit_records(loop: ClosedLoop, records: Sequence[Record], x_prior: np.ndarray,
                prior_std: np.ndarray, dt: float, settings: FitSettings = FitSettings(),
                x_start: Optional[np.ndarray] = None,
                progress: Optional[Callable[[int, float], None]] = None) -> FitResult:
    """
    Fit base parameters and viscous friction to records by Gauss-Newton on the replay.

    :param loop: The closed loop (the controller's law, the candidate arm).
    :param records: The records to reproduce.
    :param x_prior: Prior base parameters then frictions.
    :param prior_std: Prior standard deviation of each unknown.
    :param dt: Time step of the arm's interface [s].
    :param settings: The fit's settings.
    :param x_start: Where to start; default: the prior.
    :param progress: Called with (iteration, rms [rad]) after each iteration.
    :return: The fit.
    :raises FitError: If the records are not reproduced.
    """
    if not records:
        raise FitError('nothing to fit: no record')
    nb = len(loop.base.names)
    x_prior = np.asarray(x_prior, dtype=float)
    weight = 1.0 / np.asarray(prior_std, dtype=float) ** 2
    x = np.array(x_prior if x_start is None else x_start, dtype=float)
    sigma2 = None
    iterations = 0
    damping = 0.0
    hessian, gradient, cost, count = information(loop, records, x, settings.segment, dt)
    for iterations in range(1, settings.iterations + 1):
        # The weights follow the residual: early on the prior's own misfit, at the end the
        # noise (never below the floor, so a clean record does not erase the prior term).
        sigma2 = max(cost / count, settings.noise_floor ** 2)
        total = cost / sigma2 + float(weight @ (x - x_prior) ** 2)
        normal = hessian / sigma2 + np.diag(weight)
        rhs = -(gradient / sigma2 + weight * (x - x_prior))
        while True:
            step = np.linalg.solve(normal + damping * np.diag(np.diag(normal)), rhs)
            trial = x + step
            h2, g2, c2, n2 = information(loop, records, trial, settings.segment, dt)
            trial_total = c2 / sigma2 + float(weight @ (trial - x_prior) ** 2)
            if math.isfinite(trial_total) and trial_total <= total * (1.0 + 1e-12):
                damping = damping / 10.0 if damping > 1e-6 else 0.0
                break
            damping = max(1e-4, 10.0 * damping)
            if damping > 1e8:
                raise FitError('the fit does not converge: no step lowers the misfit '
                               f'({math.sqrt(cost / count):.3g} rad rms)')
        x, hessian, gradient, cost, count = trial, h2, g2, c2, n2
        if progress is not None:
            progress(iterations, math.sqrt(cost / count))
        if np.max(np.abs(step) * np.sqrt(weight)) < settings.tolerance:
            break
    rms = math.sqrt(cost / count)
    if not math.isfinite(rms) or rms > settings.worst_rms:
        raise FitError(f'the records are not reproduced: {rms:.3g} rad rms after the fit')
    sigma2 = max(cost / count, settings.noise_floor ** 2)
    covariance = np.linalg.inv(hessian / sigma2 + np.diag(weight))
    std = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    prior_std = np.asarray(prior_std, dtype=float)
    determined = std < settings.determined_ratio * prior_std
    for array in (std, determined):
        array.setflags(write=False)
    return FitResult(theta_b=x[:nb].copy(), friction=x[nb:].copy(), std=std,
                     prior_std=prior_std, determined=determined, rms=rms,
                     iterations=iterations, samples=count)
