"""
Planned moves between poses: a brake to rest, then one smooth trapezoid, within the limits.

A real arm has no reset: it goes from pose to pose under its controller, and a step of the
hold target is a violent move (the whole effort limit, a velocity nothing bounds). A move
here starts from the arm's state (positions and velocities; the acceleration taken as zero)
and ends at rest at the goal. A moving arm (a swing just ended) first brakes to rest on the
quintic whose velocity falls as ``v0 (1 - 3x^2 + 2x^3)``: its peak deceleration is
``1.5 |v0| / T_b``, so ``T_b`` puts it at the acceleration limit (the arm's own, as a robot
stops: at the move speed's a swing of 3.9 rad/s braked over 7.6 rad), and it stops
``v0 T_b / 2`` further on. From rest every joint follows one straight line in joint space:
its velocity rises over a ramp ``T_a`` as a smoothstep (``V (3x^2 - 2x^3)``, so the
acceleration is continuous and zero at both ends, peaking at ``1.5 V / T_a``), cruises at
``V``, and falls the same way. The fastest ``V`` and the shortest ramp within the velocity
and acceleration limits times the move speed are taken, less a margin for the tracking
(:data:`REFERENCE_VELOCITY_SHARE`, :data:`REFERENCE_ACCELERATION_SHARE`); a short move has
no cruise. A long move takes about ``h / V``, against the quintic's ``15/8 h / V`` (the
quintic's peak velocity is ``15/8`` of its mean): the unequal 2-DOF arm's moves took 75 s of
the main job's 124 s on quintics. Before the move runs its effort is checked along the
path with the controller's model, and its path against the position limits: a move that
would exceed one is refused, with the joint and the figures. Where the controller
compensates a friction, the reference also rests a while at each end of the way
(:attr:`Move.dwell`), while the compensation comes in and goes out
(:meth:`Move.friction_share`).
"""

from dataclasses import dataclass
from functools import cached_property
import math
from typing import Callable, Optional, Sequence, Tuple

import numpy as np

from .arm import ArmDescription
from ..exceptions import NatoscError

#: Velocity limit of a joint the arm file and its URDF do not bound (planar arms) [rad/s]:
#: about a Franka Panda's (2.175 rad/s on joints 1-4).
DEFAULT_VELOCITY_LIMIT = 2.0

#: Acceleration limit of a joint the arm file does not bound (URDF has none) [rad/s^2]: at
#: the low end of a Panda's published 7.5-20 rad/s^2.
DEFAULT_ACCELERATION_LIMIT = 10.0

#: Share of the velocity and acceleration limits a move uses by default [-]: planned moves
#: stay far from the limits at which a robot stops with a reflex.
DEFAULT_MOVE_SPEED = 0.2

#: Shares of ``move_speed`` times the velocity and the acceleration limits a move's reference
#: peaks at [-]: the rest is the tracking's. The arm follows the reference with the error of
#: the model over the PD, which changes along the path, and on the light link of the unequal
#: 2-DOF arm under the real-arm preset the hold's PD on differenced velocities shakes it by
#: 0.02-0.04 rad/s and 0.4-0.8 rad/s^2 (what a cubic over 50 ms sees), its friction at low
#: speed by as much again. Measured against move_speed times the limits: planned at 0.95 of
#: the velocity, up to 1.04 of it; planned at 0.75 of 2 rad/s^2, up to 2.5, at 0.6, 2.2 in
#: the worst of 54 moves and 1.9 in the main job.
REFERENCE_VELOCITY_SHARE = 0.9
REFERENCE_ACCELERATION_SHARE = 0.6

#: Share of the arm's own acceleration limit a swing is braked at [-] (as a robot stops,
#: whatever the move speed): the margin is the tracking's (a brake planned at the whole limit
#: went 19 % harder).
BRAKE_ACCELERATION_SHARE = 0.75

#: A joint's URDF velocity limit above this is no limit (the generated planar URDF's 100)
#: [rad/s].
UNBOUNDED_VELOCITY = 50.0

#: Margin kept from each position limit at the goal of a move [rad].
POSITION_MARGIN = 0.02

#: Shortest move [s]: a goal where the arm already is still gets a smooth reference.
SHORTEST_MOVE = 0.1

#: Samples along a path where the effort and the position limits are checked [-].
PATH_SAMPLES = 65

#: Most of a joint's friction a move compensates, as it breaks the joint away [-]: the
#: joint's kinetic friction, and its load at rest, which holds up to as much again.
BREAKAWAY_SHARE = 1.5

#: Travel below which a joint does not move on a move, and gets no friction compensation
#: [rad].
STILL_TRAVEL = 1e-9

#: Peak acceleration of a smoothstep velocity ramp over its mean, ``V / T_a`` [-].
_RAMP_PEAK = 1.5


class MoveRefused(NatoscError):
    """A move would leave a position, velocity or effort limit."""


@dataclass(frozen=True, eq=False)
class MoveLimits:
    """
    What bounds a move, per joint.

    :ivar names: Joint names, for messages.
    :ivar lower: Lower position limits [rad].
    :ivar upper: Upper position limits [rad].
    :ivar velocity: Velocity limits [rad/s].
    :ivar acceleration: Acceleration limits [rad/s^2].
    :ivar effort: Effort limits [N.m].
    :ivar speed: Share of the velocity and acceleration limits a move may use [-].
    """

    names: Tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    effort: np.ndarray
    speed: float = DEFAULT_MOVE_SPEED

    @property
    def planned_velocity(self) -> np.ndarray:
        """
        Give the peak velocity of a move's reference per joint.

        :return: :data:`REFERENCE_VELOCITY_SHARE` x ``speed`` x the velocity limits [rad/s].
        """
        return REFERENCE_VELOCITY_SHARE * self.speed * self.velocity

    @property
    def planned_acceleration(self) -> np.ndarray:
        """
        Give the peak acceleration of a move's reference per joint.

        :return: :data:`REFERENCE_ACCELERATION_SHARE` x ``speed`` x the acceleration limits
            [rad/s^2].
        """
        return REFERENCE_ACCELERATION_SHARE * self.speed * self.acceleration


def move_limits(arm: ArmDescription, lower: np.ndarray, upper: np.ndarray) -> MoveLimits:
    """
    Gather an arm's move limits: the arm file's, else its URDF's, else the defaults.

    :param arm: The arm description.
    :param lower: Lower position limits, as the model has them [rad].
    :param upper: Upper position limits [rad].
    :return: The limits.
    """
    n = arm.dof
    stated = stated_velocity_limits(arm)
    velocity = (np.full(n, DEFAULT_VELOCITY_LIMIT) if stated is None
                else np.where(np.isinf(stated), DEFAULT_VELOCITY_LIMIT, stated))
    acceleration = (arm.acceleration_limits if arm.acceleration_limits is not None
                    else np.full(n, DEFAULT_ACCELERATION_LIMIT))
    return MoveLimits(tuple(arm.joint_names), np.asarray(lower, dtype=float),
                      np.asarray(upper, dtype=float), np.asarray(velocity, dtype=float),
                      np.asarray(acceleration, dtype=float),
                      np.asarray(arm.effort_limits, dtype=float), float(arm.move_speed))


def stated_velocity_limits(arm: ArmDescription) -> Optional[np.ndarray]:
    """
    Give the velocity limits an arm states: its arm file's, else its URDF's.

    Unlike :func:`move_limits`, no default stands in for a limit nobody stated: that default
    paces the moves of an arm without limits, and bounds nothing else.

    :param arm: The arm description.
    :return: Per joint limit [rad/s], infinite where none is stated (a URDF velocity above
        :data:`UNBOUNDED_VELOCITY` states none); None if no joint has one.
    """
    if arm.velocity_limits is not None:
        return np.asarray(arm.velocity_limits, dtype=float)
    if arm.urdf_velocity_limits is None:
        return None
    urdf = np.asarray(arm.urdf_velocity_limits, dtype=float)
    limits = np.where((urdf > 0.0) & (urdf <= UNBOUNDED_VELOCITY), urdf, math.inf)
    return None if np.all(np.isinf(limits)) else limits


@dataclass(frozen=True, eq=False)
class Move:
    """
    A move from a state to a pose at rest: a brake to rest (if moving), the way, two dwells.

    :ivar start: Positions at the start [rad].
    :ivar start_velocity: Velocities at the start [rad/s].
    :ivar goal: Positions at the end, at rest [rad].
    :ivar duration: How long it takes, the brake and the dwells included [s].
    :ivar brake: How long the brake to rest takes [s]; 0 from rest.
    :ivar ramp: How long the way from rest to rest speeds up, and slows down, over (a smooth
        trapezoid, :func:`rest_timing`) [s]; at most half its way (then it does not
        cruise). None: a quintic instead.
    :ivar dwell: How long the reference rests at the brake's stop before the way, and at the
        goal after it, while the controller brings its friction compensation in and out
        (:meth:`friction_share`) [s].
    """

    start: np.ndarray
    start_velocity: np.ndarray
    goal: np.ndarray
    duration: float
    brake: float = 0.0
    ramp: Optional[float] = None
    dwell: float = 0.0

    def __post_init__(self):
        """Check the timing: a brake and two dwells within the move, ramps within the way."""
        if not (0.0 <= self.brake and 0.0 <= self.dwell
                and self.brake + 2.0 * self.dwell < self.duration):
            raise ValueError('a move needs 0 <= brake, 0 <= dwell and brake + 2 dwell < '
                             f'duration, got brake {self.brake} s, dwell {self.dwell} s and '
                             f'duration {self.duration} s')
        rest = self.way
        if self.ramp is not None and not 0.0 < self.ramp <= 0.5 * rest * (1.0 + 1e-9):
            raise ValueError(f'a move needs 0 < ramp <= half of its {rest} s from rest, got '
                             f'{self.ramp} s')

    @property
    def way(self) -> float:
        """
        Give how long the way from rest to rest takes: the move less its brake and dwells.

        :return: The duration [s].
        """
        return self.duration - self.brake - 2.0 * self.dwell

    @cached_property
    def direction(self) -> np.ndarray:
        """
        Give which way each joint goes on the way, computed once (the controller asks per state).

        :return: Per joint +1, -1, or 0 for a joint that does not travel (a rounding's sign
            would push it) [-].
        """
        travel = self.goal - self.stop
        return np.where(np.abs(travel) > STILL_TRAVEL, np.sign(travel), 0.0)

    @property
    def stop(self) -> np.ndarray:
        """
        Give where the brake brings the arm to rest.

        :return: Positions [rad]: the start, moved on by ``v0 T_b / 2``.
        """
        return self.start + 0.5 * self.start_velocity * self.brake

    def at(self, t: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Give the reference at a time of the move.

        :param t: Time since the start [s]; before 0 the start, after the end the goal.
        :return: (positions [rad], velocities [rad/s], accelerations [rad/s^2]).
        """
        if t >= self.duration:
            return self.goal.copy(), np.zeros_like(self.goal), np.zeros_like(self.goal)
        q, dq, ddq = self.path(np.array([max(t, 0.0)]))
        return q[0], dq[0], ddq[0]

    def path(self, t: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Give the reference at several times within the move.

        :param t: Times since the start, in [0, duration] [s].
        :return: (positions [rad], velocities [rad/s], accelerations [rad/s^2]), one row per
            time.
        """
        s = np.asarray(t, dtype=float)[:, None]
        since = np.clip(s - self.brake - self.dwell, 0.0, self.way)
        if self.ramp is None:
            second = _quintic(self.stop, np.zeros_like(self.start), self.goal - self.stop,
                              self.way, since)
        else:
            second = _cruise(self.stop, self.goal - self.stop, self.way,
                             min(self.ramp, 0.5 * self.way), since)
        if self.brake <= 0.0:
            return second
        first = _quintic(self.start, self.start_velocity, self.stop - self.start, self.brake,
                         np.minimum(s, self.brake))
        braking = s < self.brake
        return tuple(np.where(braking, a, b) for a, b in zip(first, second))

    def friction_share(self, t: float, width: float) -> np.ndarray:
        """
        Give the share of each joint's friction the controller feeds forward at a time.

        A joint at rest holds its friction's load, whichever way the hold's error put it: up
        to the whole friction against the way, which the way's own compensation leaves to
        its PD. Fed forward on the reference's velocity, a light link stuck (8 mrad,
        0.14 s) and broke away at twice the reference's acceleration; fed forward whole at
        once, where the load held with the way, it jumped at 4 rad/s^2. Brought in during
        the dwell, slowly against the hold, up to :data:`BREAKAWAY_SHARE` of the friction,
        the joint creeps (by its load over the hold's stiffness) until its friction is
        loaded against the way, whichever way it was; the compensation falls back to the
        whole friction over the way's first ramp, and out during the dwell at the goal (a
        compensation dropped at once kicks a joint whose friction is less than stated).

        :param t: Time since the start [s].
        :param width: Velocity over which the brake's share follows its reference's,
            ``tanh(v / width)`` [rad/s].
        :return: Per joint, in [-1.5, 1.5] [-]: on the brake, and without a dwell,
            ``tanh(v_r / width)``; on the first dwell the way's direction times
            :data:`BREAKAWAY_SHARE` times the share of the dwell gone; back to the direction
            over the first ramp (half the way on a quintic), then the direction; on the last
            dwell the direction times the share of the dwell left; 0 after the end, and on
            a joint that does not travel.
        """
        if t < self.brake:
            return np.tanh(self.at(t)[1] / width)
        if t >= self.duration:
            return np.zeros_like(self.goal)
        if self.dwell <= 0.0:
            # No time to bring it in: on the reference's velocity, as it speeds up.
            return np.tanh(self.at(t)[1] / width)
        direction = self.direction
        since = t - self.brake - self.dwell
        if since < 0.0:
            return direction * (BREAKAWAY_SHARE * (since + self.dwell) / self.dwell)
        ramp = self.ramp if self.ramp is not None else 0.5 * self.way
        if since < ramp:
            return direction * (BREAKAWAY_SHARE - (BREAKAWAY_SHARE - 1.0) * since / ramp)
        return direction * min(1.0, (self.duration - t) / self.dwell)

    def peaks(self) -> Tuple[np.ndarray, np.ndarray]:
        """
        Give each joint's largest velocity and acceleration along the move, sampled.

        :return: (|velocity| [rad/s], |acceleration| [rad/s^2]) per joint.
        """
        _, dq, ddq = self.path(self.samples())
        return np.abs(dq).max(axis=0), np.abs(ddq).max(axis=0)

    def samples(self) -> np.ndarray:
        """
        Give times along the move where it is checked: the brake and the way, ends included.

        On the dwells the reference stands still.

        :return: Times [s].
        """
        rest = np.linspace(self.brake + self.dwell, self.duration - self.dwell, PATH_SAMPLES)
        if self.brake <= 0.0:
            return rest
        return np.concatenate([np.linspace(0.0, self.brake, PATH_SAMPLES)[:-1], rest])


def _quintic(start: np.ndarray, v0: np.ndarray, h: np.ndarray, big_t: float,
             s: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give the quintic from (start, v0, 0) to (start + h, 0, 0) in big_t at times s."""
    c3 = (20.0 * h - 12.0 * v0 * big_t) / (2.0 * big_t ** 3)
    c4 = (-30.0 * h + 16.0 * v0 * big_t) / (2.0 * big_t ** 4)
    c5 = (12.0 * h - 6.0 * v0 * big_t) / (2.0 * big_t ** 5)
    q = start + v0 * s + c3 * s ** 3 + c4 * s ** 4 + c5 * s ** 5
    dq = v0 + 3.0 * c3 * s ** 2 + 4.0 * c4 * s ** 3 + 5.0 * c5 * s ** 4
    ddq = 6.0 * c3 * s + 12.0 * c4 * s ** 2 + 20.0 * c5 * s ** 3
    return q, dq, ddq


def _cruise(start: np.ndarray, h: np.ndarray, big_t: float, ramp: float,
            s: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give the smooth trapezoid from (start, 0, 0) to (start + h, 0, 0) in big_t at s."""
    s = np.clip(s, 0.0, big_t)
    # The share of the way done, sigma(t): its rate V is reached after the ramp.
    rate = 1.0 / (big_t - ramp)

    def up(t):
        x = np.clip(t / ramp, 0.0, 1.0)
        return (rate * ramp * (x ** 3 - 0.5 * x ** 4), rate * (3.0 - 2.0 * x) * x ** 2,
                6.0 * rate * x * (1.0 - x) / ramp)

    rising, falling = s <= ramp, s >= big_t - ramp
    done_up, rate_up, change_up = up(s)
    left, rate_down, change_down = up(big_t - s)
    share = np.where(rising, done_up,
                     np.where(falling, 1.0 - left, rate * (s - 0.5 * ramp)))
    speed = np.where(rising, rate_up, np.where(falling, rate_down, rate))
    change = np.where(rising, change_up, np.where(falling, -change_down, 0.0))
    return start + h * share, h * speed, h * change


def brake_duration(v0: np.ndarray, acceleration: np.ndarray) -> float:
    """
    Give the shortest brake from v0 to rest whose deceleration stays within the limits.

    :param v0: Velocities now [rad/s].
    :param acceleration: Acceleration limits [rad/s^2].
    :return: The duration [s] (``1.5 |v0| / a`` of the joint that needs longest); 0 at rest.
    """
    return float(np.max(1.5 * np.abs(np.asarray(v0, dtype=float)) / acceleration))


def rest_timing(travel: np.ndarray, velocity: np.ndarray,
                acceleration: np.ndarray) -> Tuple[float, float]:
    """
    Give the shortest smooth trapezoid from rest to rest within the limits (analytic peaks).

    The share of the way, ``sigma``, rises at up to ``V`` per second, reached over the ramp
    ``T_a`` with a peak rate of change ``1.5 V / T_a``; joint ``j`` then peaks at
    ``|h_j| V`` and ``1.5 |h_j| V / T_a``. The duration ``1 / V + T_a`` is shortest at the
    largest ``V`` the velocities allow, or, for a short move, at ``V = sqrt(A / 1.5)`` (no
    cruise), ``A`` the largest rate of change the accelerations allow.

    :param travel: Each joint's travel [rad].
    :param velocity: Velocity limits [rad/s].
    :param acceleration: Acceleration limits [rad/s^2].
    :return: (the duration, at least :data:`SHORTEST_MOVE`; each ramp) [s].
    """
    travel = np.abs(np.asarray(travel, dtype=float))
    moving = travel > 0.0
    if not moving.any():
        return SHORTEST_MOVE, 0.5 * SHORTEST_MOVE
    most_change = float(np.min(np.asarray(acceleration, dtype=float)[moving] / travel[moving]))
    rate = min(float(np.min(np.asarray(velocity, dtype=float)[moving] / travel[moving])),
               math.sqrt(most_change / _RAMP_PEAK))
    ramp = min(_RAMP_PEAK * rate / most_change, 1.0 / rate)
    # A move too short is made longer by its cruise: its ramps kept, it is slower than the
    # limits (a longer pair of ramps would speed the cruise up).
    return max(SHORTEST_MOVE, 1.0 / rate + ramp), ramp


def rest_duration(travel: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray) -> float:
    """
    Give how long the shortest move from rest to rest within the limits takes.

    :param travel: Each joint's travel [rad].
    :param velocity: Velocity limits [rad/s].
    :param acceleration: Acceleration limits [rad/s^2].
    :return: The duration [s] (:func:`rest_timing`).
    """
    return rest_timing(travel, velocity, acceleration)[0]


def plan_move(start: np.ndarray, goal: np.ndarray, limits: MoveLimits,
              start_velocity: Optional[np.ndarray] = None,
              torque: Optional[Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]]
              = None, dwell: float = 0.0) -> Move:
    """
    Plan the move from a state to a pose: the shortest within the scaled limits, checked.

    :param start: Positions now [rad].
    :param goal: Where the move ends, at rest [rad].
    :param limits: The arm's move limits.
    :param start_velocity: Velocities now [rad/s]; default: at rest.
    :param torque: Inverse dynamics of the controller's model, ``tau(q, dq, ddq)`` [N.m]:
        the effort along the path is checked with it; None: not checked.
    :param dwell: How long the reference rests at the brake's stop before the way, and at
        the goal after it (:attr:`Move.dwell`) [s].
    :return: The move.
    :raises MoveRefused: If the goal is outside the position limits (with
        :data:`POSITION_MARGIN`), the path leaves them, or the effort exceeds a limit;
        the message names the joint and the figures.
    """
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    v0 = np.zeros_like(start) if start_velocity is None else np.asarray(start_velocity,
                                                                        dtype=float)
    names = limits.names
    for j in range(len(goal)):
        low, high = limits.lower[j] + POSITION_MARGIN, limits.upper[j] - POSITION_MARGIN
        if not low <= goal[j] <= high:
            raise MoveRefused(f'a move to {names[j]} = {goal[j]:.3f} rad leaves its range '
                              f'[{low:.3f}, {high:.3f}] rad')
    velocity, acceleration = limits.planned_velocity, limits.planned_acceleration
    # A swing is stopped as a robot stops, at its own acceleration limit less the tracking's
    # margin; only then does the move go at its speed.
    brake = brake_duration(v0, BRAKE_ACCELERATION_SHARE * limits.acceleration)
    stop = start + 0.5 * v0 * brake
    if np.any((stop < limits.lower) | (stop > limits.upper)):
        # That would carry the arm out of its range: brake at the whole limit.
        brake = brake_duration(v0, limits.acceleration)
    stop = start + 0.5 * v0 * brake
    duration, ramp = rest_timing(goal - stop, velocity, acceleration)
    move = Move(start, v0, goal, brake + 2.0 * dwell + duration, brake, ramp, dwell)
    t = move.samples()
    q, dq, ddq = move.path(t)
    outside = (q < limits.lower) | (q > limits.upper)
    if outside.any():
        k, j = np.argwhere(outside)[0]
        raise MoveRefused(f'the move to {np.round(goal, 3).tolist()} rad takes {names[j]} to '
                          f'{q[k, j]:.3f} rad, outside [{limits.lower[j]:.3f}, '
                          f'{limits.upper[j]:.3f}] rad')
    if torque is not None:
        tau = np.array([torque(q[k], dq[k], ddq[k]) for k in range(len(t))])
        ratio = np.abs(tau) / limits.effort
        k, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        if ratio[k, j] > 1.0:
            raise MoveRefused(f'the move to {np.round(goal, 3).tolist()} rad needs '
                              f'{abs(tau[k, j]):.3g} N.m on {names[j]} at {t[k]:.2f} s of '
                              f'{move.duration:.2f} s (effort limit {limits.effort[j]:.3g} N.m)')
    return move


def nearest(poses: Sequence[np.ndarray], here: np.ndarray,
            velocity: Optional[np.ndarray] = None) -> int:
    """
    Give the pose the shortest move away: the least largest joint travel over its velocity.

    :param poses: Candidate poses [rad].
    :param here: Where the arm is [rad].
    :param velocity: Each joint's move velocity, which weighs its travel [rad/s]; default
        1 rad/s on every joint.
    :return: The index of the nearest pose.
    """
    weight = 1.0 if velocity is None else 1.0 / np.asarray(velocity, dtype=float)
    times = [float(np.max(np.abs(np.asarray(p) - here) * weight)) for p in poses]
    return int(np.argmin(times))


def tour_seconds(here: np.ndarray, poses: Sequence[np.ndarray], limits: MoveLimits,
                 end: Optional[np.ndarray] = None, dwell: float = 0.0) -> float:
    """
    Give how long the moves through poses take, nearest first, from rest to rest.

    :param here: Where the arm starts [rad].
    :param poses: The poses to visit [rad].
    :param limits: The arm's move limits (their move speed applied).
    :param end: Where the arm goes after the last pose [rad]; None: it stays.
    :param dwell: Each move's rest before its way and after it (:attr:`Move.dwell`) [s].
    :return: The moves' total duration [s] (settling not included).
    """
    velocity, acceleration = limits.planned_velocity, limits.planned_acceleration
    left = [np.asarray(p, dtype=float) for p in poses]
    here = np.asarray(here, dtype=float)
    total = 0.0
    while left:
        pose = left.pop(nearest(left, here, velocity))
        total += 2.0 * dwell + rest_duration(pose - here, velocity, acceleration)
        here = pose
    if end is not None:
        total += 2.0 * dwell + rest_duration(np.asarray(end, dtype=float) - here, velocity,
                                             acceleration)
    return total
