"""
How fast a move really went: each joint's peak velocity, acceleration and effort, measured.

A planned move stays within the velocity and acceleration limits times the move speed by
construction; what the arm did is in its joint states. The velocities a real arm reports are
differenced encoder counts, and a second difference of them is noise: both rates here come
from the positions, by a Savitzky-Golay fit over :data:`WINDOW` of the arm's time (a cubic,
whose first and second derivatives at each sample are the rates). A move's reference is a
smooth trapezoid whose ramps last 0.45 s at the default move speed, which a cubic over 50 ms
follows to well under a percent. The first window of a move
is left out: there the arm still has the acceleration of the swing it was in (24 rad/s^2 on a
light link at the end of a record, against the move's 2), which the move inherits and does
not make. While the move brakes a swing to rest it is as fast as the swing left it, and it
decelerates at the arm's own limit (as a robot stops): the brake's acceleration is its own
figure, against the limits, and the move's peaks are the rest of it.
"""

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
from scipy.signal import savgol_filter

from .moves import MoveLimits

#: The span of states each rate is fitted over [s].
WINDOW = 0.05

#: Fewest states a window holds: a cubic needs more than four [-].
LEAST_SAMPLES = 5


@dataclass(frozen=True)
class MotionPeaks:
    """
    A joint's largest measured rates and effort over a stretch of states.

    :ivar seconds: How long the stretch lasted, in the arm's time [s].
    :ivar velocity: Peak |velocity| per joint [rad/s].
    :ivar acceleration: Peak |acceleration| per joint [rad/s^2].
    :ivar effort: Peak |effort| per joint [N.m]; None if the arm reports none.
    :ivar brake_acceleration: Peak |acceleration| per joint while the move braked a swing
        [rad/s^2]; None if it braked none.
    """

    seconds: float
    velocity: np.ndarray
    acceleration: np.ndarray
    effort: Optional[np.ndarray] = None
    brake_acceleration: Optional[np.ndarray] = None

    def to_dict(self) -> dict:
        """
        Give the peaks as plain lists, for a log.

        :return: ``seconds``, ``peak_velocity``, ``peak_acceleration``, ``peak_effort``,
            ``peak_brake_acceleration``.
        """
        return {'seconds': round(self.seconds, 6),
                'peak_velocity': np.round(self.velocity, 4).tolist(),
                'peak_acceleration': np.round(self.acceleration, 4).tolist(),
                'peak_effort': (None if self.effort is None
                                else np.round(self.effort, 4).tolist()),
                'peak_brake_acceleration': (None if self.brake_acceleration is None else
                                            np.round(self.brake_acceleration, 4).tolist())}


def motion_peaks(t: np.ndarray, q: np.ndarray, effort: Optional[np.ndarray] = None,
                 brake: float = 0.0, start: Optional[float] = None) -> Optional[MotionPeaks]:
    """
    Measure the peak rates of a stretch of joint states.

    :param t: Stamps, increasing [s].
    :param q: Positions, one row per stamp [rad].
    :param effort: Efforts the arm reported, one row per stamp [N.m], or None.
    :param brake: How long the move braked a swing first [s]: the velocity and the
        acceleration are the move's own only after it (braking, it is no faster than the
        swing it stops, and decelerates at the arm's own limit).
    :param start: The stamp the move started at [s] (earlier states are the law before it);
        default: the first state's.
    :return: The peaks from :data:`WINDOW` after the start (what the arm brought into the
        move is not the move's) and after the brake, the brake's acceleration apart, and the
        seconds from the start; or None with fewer than :data:`LEAST_SAMPLES` states after
        the window.
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    if len(t) < LEAST_SAMPLES:
        return None
    # The median step: a late or dropped state (a wall clock's) shows as a spike, which
    # over-states a peak rather than hiding one.
    dt = float(np.median(np.diff(t)))
    window = max(LEAST_SAMPLES, int(round(WINDOW / dt)) | 1)
    if window > len(t):
        window = len(t) if len(t) % 2 else len(t) - 1
    velocity = savgol_filter(q, window, 3, deriv=1, delta=dt, axis=0)
    acceleration = savgol_filter(q, window, 3, deriv=2, delta=dt, axis=0)
    begin = float(t[0]) if start is None else max(float(start), float(t[0]))
    after = t >= begin + WINDOW - 1e-9
    if np.count_nonzero(after) < LEAST_SAMPLES:
        return None
    peak_effort = (None if effort is None
                   else np.abs(np.asarray(effort, dtype=float)[after]).max(axis=0))
    own = t >= begin + max(WINDOW, brake) - 1e-9
    zeros = np.zeros(q.shape[1])
    peak_velocity = np.abs(velocity[own]).max(axis=0) if own.any() else zeros
    peak_acceleration = np.abs(acceleration[own]).max(axis=0) if own.any() else zeros
    braking = after & ~own
    peak_brake = np.abs(acceleration[braking]).max(axis=0) if braking.any() else None
    return MotionPeaks(float(t[-1] - begin), peak_velocity, peak_acceleration, peak_effort,
                       peak_brake)


def largest(peaks: Sequence[Optional[MotionPeaks]]) -> Optional[MotionPeaks]:
    """
    Combine the peaks of several stretches: each joint's largest, the seconds summed.

    :param peaks: Peaks, or None for a stretch too short to measure.
    :return: The combined peaks, or None if none was measured.
    """
    measured = [p for p in peaks if p is not None]
    if not measured:
        return None
    efforts = [p.effort for p in measured]
    brakes = [p.brake_acceleration for p in measured if p.brake_acceleration is not None]
    return MotionPeaks(sum(p.seconds for p in measured),
                       np.max([p.velocity for p in measured], axis=0),
                       np.max([p.acceleration for p in measured], axis=0),
                       None if any(e is None for e in efforts) else np.max(efforts, axis=0),
                       np.max(brakes, axis=0) if brakes else None)


def preview_summary(moves: int, peaks: Optional[MotionPeaks], limits: MoveLimits) -> str:
    """
    Say what a dry run through the planned poses measured, against the arm's limits.

    :param moves: How many placements it made (each a move and its corrections).
    :param peaks: Their combined peaks, or None if none was measured.
    :param limits: The arm's move limits.
    :return: The summary: the moves' seconds, each joint's peak velocity and effort, and the
        largest share of a limit.
    """
    if peaks is None:
        return f'preview: {moves} placements, none long enough to measure'
    names = limits.names
    share = peaks.velocity / limits.velocity
    j = int(np.argmax(share))
    text = (f'preview: {moves} placements, {peaks.seconds:.1f} s of moves; peak velocity '
            f'{np.round(peaks.velocity, 3).tolist()} rad/s, at most {share[j]:.2f} of the '
            f'limit ({names[j]}; move_speed {limits.speed:g})')
    if peaks.effort is not None:
        effort = peaks.effort / limits.effort
        k = int(np.argmax(effort))
        text += (f'; peak effort {np.round(peaks.effort, 3).tolist()} N.m, at most '
                 f'{effort[k]:.2f} of the limit ({names[k]})')
    return text + '; each move in moves.jsonl'
