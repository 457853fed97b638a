"""
When a held arm has arrived at its release: near the pose, and still, for a window of states.

A count of updates after a move says nothing about where the arm is. Here the arm has settled
when, over the last :data:`SETTLE_WINDOW` of its states, every joint's mean position is within
a tolerance of the pose and its positions spread less than a motion tolerance. Both follow the
measured noise (the encoder's, read from the states themselves) and the release amplitude:
the hold's steady error (the model's error over the hold gain) stays in the record's start,
which the fit estimates, so the position tolerance is a share of the release, not of the
noise. The spread of positions over a window, not the velocity: a differenced velocity is
many times noisier than the positions it comes from.
"""

from dataclasses import dataclass
import math
from typing import Optional, Sequence

import numpy as np

#: The span of states over which the arm must stay near the pose and still [s].
SETTLE_WINDOW = 0.1

#: Least position tolerance, whatever the release [rad].
POSITION_FLOOR = 0.02

#: Share of the release amplitude the arm may settle away from the pose [-].
POSITION_SHARE = 0.5

#: Least motion tolerance: the spread of a joint's positions over the window [rad].
MOTION_FLOOR = 2e-3

#: Noise standard deviations the tolerances keep clear of [-].
NOISE_MULTIPLE = 10.0


@dataclass(frozen=True)
class SettleTolerance:
    """
    When a joint counts as arrived and still.

    :ivar position: Largest distance of a joint's mean position from the pose [rad].
    :ivar motion: Largest spread of a joint's positions over the window [rad].
    :ivar window: The window [s].
    """

    position: float
    motion: float
    window: float = SETTLE_WINDOW


def position_noise(q: np.ndarray) -> float:
    """
    Estimate the positions' noise from their second differences, robustly.

    A smooth motion adds ``ddq dt^2`` to a second difference (1e-6 rad at 1 kHz), the noise
    ``sqrt(6)`` times its deviation: the estimate holds on a moving arm too.

    :param q: Positions, one row per state [rad].
    :return: The largest joint's standard deviation [rad]; 0 with fewer than 3 states.
    """
    q = np.asarray(q, dtype=float)
    if len(q) < 3:
        return 0.0
    second = np.diff(q, n=2, axis=0)
    # The median absolute value of a normal variable is 0.6745 of its deviation.
    return float(np.max(np.median(np.abs(second), axis=0)) / 0.6745 / math.sqrt(6.0))


def settle_tolerance(noise: float, amplitude: float) -> SettleTolerance:
    """
    Size the tolerances from the noise and the release.

    :param noise: Standard deviation of the measured positions [rad].
    :param amplitude: The release's largest joint displacement from the law's centre [rad].
    :return: The tolerances.
    """
    return SettleTolerance(
        position=max(POSITION_FLOOR, POSITION_SHARE * amplitude, NOISE_MULTIPLE * noise),
        motion=max(MOTION_FLOOR, NOISE_MULTIPLE * noise))


def settled(t: np.ndarray, q: np.ndarray, pose: np.ndarray,
            tolerance: SettleTolerance) -> bool:
    """
    Tell whether the last window of states is near the pose and still.

    :param t: Stamps of the latest states, oldest first [s].
    :param q: Their positions, one row per state [rad].
    :param pose: Where the arm should be [rad].
    :param tolerance: The tolerances.
    :return: True if they span the window and every joint is within both tolerances.
    """
    window = _window(t, q, tolerance.window)
    if window is None:
        return False
    offset, spread = window_figures(window, pose)
    return bool(np.all(offset <= tolerance.position) and np.all(spread <= tolerance.motion))


def window_figures(q: np.ndarray, pose: np.ndarray):
    """
    Give each joint's distance from the pose (mean over the window) and spread.

    :param q: Positions over the window, one row per state [rad].
    :param pose: Where the arm should be [rad].
    :return: (|mean q - pose| [rad], max q - min q [rad]) per joint.
    """
    return np.abs(q.mean(axis=0) - pose), q.max(axis=0) - q.min(axis=0)


def unsettled(t: np.ndarray, q: np.ndarray, pose: np.ndarray, tolerance: SettleTolerance,
              names: Sequence[str]) -> str:
    """
    Say which joint has not settled, with its figures.

    :param t: Stamps of the latest states [s].
    :param q: Their positions [rad].
    :param pose: Where the arm should be [rad].
    :param tolerance: The tolerances.
    :param names: Joint names.
    :return: One sentence.
    """
    window = _window(t, q, tolerance.window)
    if window is None:
        return f'fewer than {tolerance.window} s of joint states came'
    offset, spread = window_figures(window, pose)
    # The joint furthest outside either tolerance, in shares of it.
    j = int(np.argmax(np.maximum(offset / tolerance.position, spread / tolerance.motion)))
    return (f'{names[j]} is {offset[j]:.4f} rad from its release pose ({tolerance.position:.4f} '
            f'allowed) and moves {spread[j]:.4f} rad over {tolerance.window} s '
            f'({tolerance.motion:.4f} allowed)')


def _window(t: np.ndarray, q: np.ndarray, span: float) -> Optional[np.ndarray]:
    t = np.asarray(t, dtype=float)
    if len(t) < 2 or t[-1] - t[0] < span - 1e-9:
        return None
    return np.asarray(q, dtype=float)[t >= t[-1] - span - 1e-9]
