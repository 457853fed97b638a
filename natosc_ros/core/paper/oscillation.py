"""
Measuring a natural oscillation from a sampled joint trajectory.

Three measures, from crude to precise:

- the paper's metric: periods counted in the record, half a period per zero crossing about
  the oscillation centre (needs hundreds of periods for 0.1 %);
- the period from linearly interpolated zero-crossing times;
- a damped-sinusoid least-squares fit ``x(t) = c + a exp(-zeta omega t) cos(omega_d t + phi)``
  (frequency, damping ratio, amplitude, centre, with standard deviations), which reaches
  0.1 % from one to five periods, also with 1e-4 rad of noise.

A record that leaves the excursion limit is a fall; one that does not move is an arm standing
still (omega = 0, exact compensation); one with fewer than two zero crossings has not enough
periods and says so instead of giving a number.
"""

from dataclasses import asdict, dataclass
import math
from typing import Optional

import numpy as np
# At the top, not where it is used: a first import of scipy in the identifier's worker thread,
# beside the executor's, hung the paper's stage for minutes (measured 2026-12-24).
from scipy import optimize


@dataclass(frozen=True)
class Oscillation:
    """
    What one joint did during one experiment.

    :ivar fell: The joint left the excursion limit.
    :ivar still: The joint did not move beyond the noise (omega = 0).
    :ivar enough: At least two zero crossings: the frequency is measured.
    :ivar reason: Why a frequency is missing, or empty.
    :ivar duration: Length of the record [s].
    :ivar crossings: Zero crossings about the centre.
    :ivar periods_crude: The paper's count: crossings / 2 [-].
    :ivar periods: Duration / period, with the interpolated period [-].
    :ivar period: Period from the interpolated zero crossings [s].
    :ivar omega: Natural frequency from the fit (or the crossings) [rad/s].
    :ivar omega_std: Standard deviation of omega from the fit [rad/s].
    :ivar damping: Damping ratio zeta [-].
    :ivar amplitude: Initial amplitude of the fit [rad].
    :ivar center: Oscillation centre of the fit [rad].
    """

    fell: bool
    still: bool
    enough: bool
    reason: str
    duration: float
    crossings: int
    periods_crude: float
    periods: float
    period: float
    omega: float
    omega_std: float
    damping: float
    amplitude: float
    center: float

    def to_dict(self) -> dict:
        """
        Give the fields as a JSON-ready mapping (NaN becomes None).

        :return: Field name to value.
        """
        return {key: (None if isinstance(value, float) and not math.isfinite(value) else value)
                for key, value in asdict(self).items()}


def crossing_times(t: np.ndarray, x: np.ndarray, center: float = 0.0) -> np.ndarray:
    """
    Find the times at which x crosses the centre, linearly interpolated.

    :param t: Sample times [s].
    :param x: Samples [rad].
    :param center: Level of the crossings [rad].
    :return: Crossing times [s].
    """
    y = np.asarray(x, dtype=float) - center
    t = np.asarray(t, dtype=float)
    idx = np.nonzero(np.signbit(y[1:]) != np.signbit(y[:-1]))[0]
    dy = y[idx + 1] - y[idx]
    safe = np.where(dy == 0.0, 1.0, dy)
    return t[idx] - y[idx] * (t[idx + 1] - t[idx]) / safe


def crossing_period(times: np.ndarray) -> float:
    """
    Compute the mean period from successive zero-crossing times.

    :param times: Crossing times [s], at least two.
    :return: Period [s] (two crossings per period); NaN with fewer than two.
    """
    if len(times) < 2:
        return math.nan
    return 2.0 * (times[-1] - times[0]) / (len(times) - 1)


def fit_damped_sinusoid(t: np.ndarray, x: np.ndarray, omega0: float):
    """
    Fit ``x = c + a exp(-zeta omega t) cos(omega sqrt(1 - zeta^2) t + phi)``.

    :param t: Sample times [s].
    :param x: Samples [rad].
    :param omega0: Starting guess of the natural frequency [rad/s].
    :return: (omega [rad/s], omega_std [rad/s], zeta, a [rad], c [rad]), or None if the fit
        does not converge.
    """
    t = np.asarray(t, dtype=float) - t[0]
    x = np.asarray(x, dtype=float)
    c0 = 0.5 * (x.max() + x.min())
    a0 = x[0] - c0
    p0 = np.array([c0, abs(a0) if a0 else np.ptp(x) / 2.0, 0.0 if a0 >= 0 else math.pi,
                   omega0, 0.0])

    def residual(p):
        c, a, phi, omega, zeta = p
        damped = omega * math.sqrt(max(1.0 - zeta * zeta, 1e-12))
        return c + a * np.exp(-zeta * omega * t) * np.cos(damped * t + phi) - x

    try:
        fit = optimize.least_squares(residual, p0, x_scale='jac', method='lm')
    except (ValueError, np.linalg.LinAlgError):
        return None
    if not fit.success:
        return None
    c, a, phi, omega, zeta = fit.x
    dof = max(len(x) - len(p0), 1)
    sigma2 = 2.0 * fit.cost / dof
    try:
        covariance = np.linalg.inv(fit.jac.T @ fit.jac) * sigma2
        omega_std = float(math.sqrt(max(covariance[3, 3], 0.0)))
    except np.linalg.LinAlgError:
        omega_std = math.nan
    if a < 0.0:
        a = -a
    return abs(float(omega)), omega_std, float(zeta), float(a), float(c)


def since_first(t: np.ndarray) -> np.ndarray:
    """
    Give sample times from the first sample on, to the nanosecond of a ROS stamp.

    The arm's clock at the release depends on how long everything before it took; a
    measurement from the times since the release does not, so that a lockstep run repeats
    to the last bit.

    :param t: Sample times [s].
    :return: ``t - t[0]``, rounded to 1 ns [s].
    """
    t = np.asarray(t, dtype=float)
    return np.round(t - t[0], 9) if t.size else t


def analyse(t: np.ndarray, x: np.ndarray, center: float = 0.0, fall_limit: float = 0.5,
            still_tolerance: float = 1e-5, fell: Optional[bool] = None) -> Oscillation:
    """
    Measure one joint's oscillation.

    :param t: Sample times [s].
    :param x: Joint positions [rad].
    :param center: Expected oscillation centre (the zero crossings' level) [rad].
    :param fall_limit: Largest excursion from the centre that is not a fall [rad].
    :param still_tolerance: Motion below this is standing still [rad] (raise it above the
        position noise).
    :param fell: Whether the controller reported a fall; None: judge from the record.
    :return: The measured oscillation.
    """
    t = since_first(t)
    x = np.asarray(x, dtype=float)
    duration = float(t[-1] - t[0]) if t.size > 1 else 0.0
    nan = math.nan
    if fell is None:
        fell = bool(np.any(np.abs(x - center) > fall_limit))
    common = {'duration': duration, 'periods_crude': nan, 'periods': nan, 'period': nan,
              'omega': nan, 'omega_std': nan, 'damping': nan, 'amplitude': nan,
              'center': nan}
    if t.size < 10:
        return Oscillation(fell=fell, still=False, enough=False, crossings=0,
                           reason=f'only {t.size} samples', **common)
    if fell:
        return Oscillation(fell=True, still=False, enough=False, crossings=0,
                           reason='fell: beyond the excursion limit', **common)
    if np.ptp(x) < still_tolerance:
        common.update(omega=0.0, periods=0.0, periods_crude=0.0, amplitude=0.0,
                      center=float(np.mean(x)))
        return Oscillation(fell=False, still=True, enough=True, crossings=0,
                           reason='', **common)
    times = crossing_times(t, x, center)
    crossings = len(times)
    common['periods_crude'] = crossings / 2.0
    if crossings < 2:
        return Oscillation(
            fell=False, still=False, enough=False, crossings=crossings,
            reason=f'{crossings} zero crossing(s) in {duration:.1f} s: not enough periods '
                   '(record longer, or the oscillation is slower than the record)', **common)
    period = crossing_period(times)
    fit = fit_damped_sinusoid(t, x, 2.0 * math.pi / period)
    common.update(period=period, periods=duration / period, omega=2.0 * math.pi / period)
    if fit is not None and abs(fit[0] * period / (2.0 * math.pi) - 1.0) < 0.2:
        common.update(omega=fit[0], omega_std=fit[1], damping=fit[2], amplitude=fit[3],
                      center=fit[4])
    return Oscillation(fell=False, still=False, enough=True, crossings=crossings, reason='',
                       **common)
