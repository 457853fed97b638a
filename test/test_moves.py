"""Planned moves and settle detection against analytic figures (no ROS)."""

import math

from natosc_ros.core import default_initial_positions, find_config, load_arm
from natosc_ros.core.dynamics.model import ArmModel, build_model
from natosc_ros.core.dynamics.motion_peaks import motion_peaks
from natosc_ros.core.dynamics.moves import (BRAKE_ACCELERATION_SHARE as B_SHARE,
                                            BREAKAWAY_SHARE, Move, move_limits, MoveLimits,
                                            MoveRefused, plan_move, POSITION_MARGIN,
                                            REFERENCE_ACCELERATION_SHARE as A_SHARE,
                                            REFERENCE_VELOCITY_SHARE as V_SHARE,
                                            SHORTEST_MOVE, stated_velocity_limits)
from natosc_ros.core.identification.settling import (position_noise, settle_tolerance,
                                                     settled, unsettled)
import numpy as np
import pytest


def limits(n=2, velocity=1.0, acceleration=4.0, effort=100.0, speed=1.0, span=math.pi):
    """Give uniform move limits for n joints."""
    return MoveLimits(tuple(f'j{i}' for i in range(n)), np.full(n, -span), np.full(n, span),
                      np.full(n, velocity), np.full(n, acceleration), np.full(n, effort),
                      speed)


def test_a_velocity_bound_move_peaks_at_the_velocity_limit_less_the_tracking_margin():
    """A long travel: T = h / v' + 1.5 v' / a' (ramps of 1.5 v' / a'), the peak velocity v'."""
    move = plan_move(np.zeros(2), np.array([2.0, -1.0]), limits(acceleration=100.0))
    fastest, hardest = V_SHARE * 1.0, A_SHARE * 100.0
    assert move.ramp == pytest.approx(1.5 * fastest / hardest)
    assert move.duration == pytest.approx(2.0 / fastest + 1.5 * fastest / hardest)
    peak_v, _ = move.peaks()
    assert peak_v[0] == pytest.approx(V_SHARE, rel=1e-3)
    assert peak_v[1] == pytest.approx(0.5 * V_SHARE, rel=1e-3)


def test_an_acceleration_bound_move_peaks_at_the_acceleration_limit_less_the_margin():
    """A short travel: no cruise, T = sqrt(6 h / a'), the peak acceleration a' (its share)."""
    move = plan_move(np.zeros(2), np.array([0.1, 0.0]), limits(velocity=10.0))
    assert move.duration == pytest.approx(math.sqrt(6.0 * 0.1 / (A_SHARE * 4.0)))
    assert move.ramp == pytest.approx(0.5 * move.duration)
    _, peak_a = move.peaks()
    assert peak_a[0] == pytest.approx(A_SHARE * 4.0, rel=2e-3)


def test_the_move_speed_scales_the_limits():
    """At move_speed 0.2 the move less one ramp (h / v') takes five times as long."""
    full = plan_move(np.zeros(1), np.ones(1), limits(1, acceleration=100.0))
    slow = plan_move(np.zeros(1), np.ones(1), limits(1, acceleration=100.0, speed=0.2))
    assert slow.ramp == pytest.approx(full.ramp)
    assert slow.duration - slow.ramp == pytest.approx(5.0 * (full.duration - full.ramp))


def test_a_move_starts_at_the_state_and_ends_at_rest_at_the_goal():
    """Endpoints: the start state, then the goal with zero velocity and acceleration."""
    v0 = np.array([0.3, -0.2])
    move = plan_move(np.array([0.1, 0.2]), np.array([-0.5, 0.7]), limits(), start_velocity=v0)
    q, dq, ddq = move.path(np.array([0.0, move.duration]))
    np.testing.assert_allclose(q[0], [0.1, 0.2])
    np.testing.assert_allclose(dq[0], v0)
    np.testing.assert_allclose(ddq[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(q[1], [-0.5, 0.7])
    np.testing.assert_allclose(dq[1], 0.0, atol=1e-12)
    np.testing.assert_allclose(ddq[1], 0.0, atol=1e-9)


def test_a_moving_arm_brakes_to_rest_at_the_acceleration_limit_first():
    """From -0.9 rad/s: T_b = 1.5 |v0| / a', at rest v0 T_b / 2 on, peaks within the limits."""
    move = plan_move(np.zeros(1), np.array([0.2]), limits(1), start_velocity=np.array([-0.9]))
    assert move.brake == pytest.approx(1.5 * 0.9 / (B_SHARE * 4.0))
    q, dq, _ = move.path(np.array([move.brake]))
    assert q[0, 0] == pytest.approx(-0.9 * move.brake / 2.0)
    assert dq[0, 0] == pytest.approx(0.0, abs=1e-12)
    peak_v, peak_a = move.peaks()
    assert peak_v[0] <= 1.0 + 1e-6 and peak_a[0] <= 4.0 + 1e-6


def test_the_brake_hands_over_to_the_move_at_rest_without_a_step():
    """At t = T_b both segments give the stop, zero velocity and zero acceleration."""
    move = plan_move(np.zeros(2), np.array([0.5, -0.3]), limits(),
                     start_velocity=np.array([0.6, 0.2]))
    q, dq, ddq = move.path(np.array([move.brake - 1e-9, move.brake + 1e-9]))
    np.testing.assert_allclose(q, np.tile(move.stop, (2, 1)), atol=1e-8)
    np.testing.assert_allclose(dq, 0.0, atol=1e-7)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-6)


def test_a_dwell_rests_at_the_stop_and_at_the_goal_around_the_same_way():
    """With a dwell d the reference stands still for d at each end of the move without one."""
    goal = np.array([0.5, -0.3])
    plain = plan_move(np.zeros(2), goal, limits())
    move = plan_move(np.zeros(2), goal, limits(), dwell=0.2)
    assert move.duration == pytest.approx(plain.duration + 0.4)
    q, dq, ddq = move.path(np.array([0.0, 0.1, 0.2]))
    np.testing.assert_allclose(q, 0.0, atol=1e-12)
    np.testing.assert_allclose(dq, 0.0, atol=1e-12)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-12)
    t = np.linspace(0.0, plain.duration, 41)
    for later, now in zip(move.path(t + 0.2), plain.path(t)):
        np.testing.assert_allclose(later, now, atol=1e-12)
    q, dq, _ = move.path(np.array([move.duration - 0.1]))
    np.testing.assert_allclose(q[0], goal, atol=1e-12)
    np.testing.assert_allclose(dq, 0.0, atol=1e-12)
    np.testing.assert_allclose(move.peaks()[1], plain.peaks()[1], rtol=1e-9)


def test_the_friction_share_breaks_away_over_the_dwell_then_is_whole_on_the_way():
    """B times the way's direction at the dwell's end, back to it over the ramp, 0 at the end."""
    move = plan_move(np.zeros(3), np.array([0.5, -0.3, 0.0]), limits(3), dwell=0.2)
    way = np.array([1.0, -1.0, 0.0])
    np.testing.assert_allclose(move.friction_share(0.1, 0.05), 0.5 * BREAKAWAY_SHARE * way)
    np.testing.assert_allclose(move.friction_share(0.2, 0.05), BREAKAWAY_SHARE * way)
    np.testing.assert_allclose(move.friction_share(0.2 + 0.5 * move.ramp, 0.05),
                               0.5 * (BREAKAWAY_SHARE + 1.0) * way)
    np.testing.assert_allclose(move.friction_share(0.2 + 0.5 * move.way, 0.05),
                               [1.0, -1.0, 0.0])
    np.testing.assert_allclose(move.friction_share(move.duration - 0.05, 0.05),
                               [0.25, -0.25, 0.0])
    np.testing.assert_allclose(move.friction_share(move.duration, 0.05), 0.0)


def test_a_quintic_with_dwells_stands_at_its_goal_on_the_last_dwell():
    """The way's time is capped at the way: on the last dwell the goal, at rest."""
    move = Move(np.zeros(1), np.zeros(1), np.ones(1), 2.0, dwell=0.5)
    q, dq, ddq = move.path(np.array([1.5, 1.99]))
    np.testing.assert_allclose(q, 1.0, atol=1e-12)
    np.testing.assert_allclose(dq, 0.0, atol=1e-12)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-12)


def test_a_joint_that_does_not_travel_gets_no_friction_share():
    """A travel of a rounding (5.6e-17 rad) is no direction to push the joint in."""
    start = np.array([0.0, 1.3 - (1.3 - 0.45)])
    move = plan_move(start, np.array([0.5, 0.45]), limits(), dwell=0.2)
    assert move.friction_share(0.2 + 0.5 * move.way, 0.05)[1] == 0.0


def test_without_a_dwell_the_share_follows_the_references_velocity():
    """No time to bring it in: tanh(v_r / width) along the whole move."""
    move = plan_move(np.zeros(1), np.array([0.5]), limits(1))
    for t in (0.01, 0.5 * move.duration, move.duration - 0.01):
        np.testing.assert_allclose(move.friction_share(t, 0.05),
                                   np.tanh(move.at(t)[1] / 0.05))


def test_the_friction_share_follows_the_brakes_velocity():
    """Braking a swing, the share is tanh(v_r / width) of the brake's own reference."""
    move = plan_move(np.zeros(1), np.array([0.5]), limits(1), start_velocity=np.array([-0.6]),
                     dwell=0.2)
    t = 0.5 * move.brake
    np.testing.assert_allclose(move.friction_share(t, 0.05),
                               np.tanh(move.at(t)[1] / 0.05))


def test_a_move_from_faster_than_its_velocity_brakes_without_running_away():
    """Starting at twice the move velocity: no faster than the start, within the range."""
    move = plan_move(np.zeros(1), np.array([0.2]), limits(1, speed=0.5),
                     start_velocity=np.array([1.0]))
    peak_v, peak_a = move.peaks()
    q, _, _ = move.path(np.linspace(0.0, move.duration, 101))
    # Braking at the arm's own acceleration less the margin; the rest at the move speed's.
    assert peak_v[0] <= 1.0 + 1e-6 and peak_a[0] <= B_SHARE * 4.0 + 1e-6
    assert move.duration < 5.0 and np.abs(q).max() < 1.0


def test_a_swing_is_braked_at_the_arms_own_acceleration_not_the_move_speeds():
    """At 1 rad/s, move speed 0.2: T_b = 1.5 |v0| / (0.75 a), at the limit less the margin."""
    slow = limits(1, acceleration=20.0, speed=0.2, span=3.0)
    move = plan_move(np.array([0.0]), np.array([-1.0]), slow, start_velocity=np.array([1.0]))
    assert move.brake == pytest.approx(1.5 / (B_SHARE * 20.0))


def test_a_swing_towards_a_limit_brakes_at_the_full_acceleration_to_stay_in_range():
    """0.04 rad from the limit at 1 rad/s: the brake less the margin passes it, the full not."""
    slow = limits(1, acceleration=20.0, speed=0.2, span=1.0)
    move = plan_move(np.array([0.96]), np.array([0.0]), slow, start_velocity=np.array([1.0]))
    assert move.brake == pytest.approx(1.5 / 20.0)
    q, _, _ = move.path(move.samples())
    assert q.max() <= 1.0


def test_the_reference_is_the_quintic_derivative():
    """The reference velocity is the derivative of its positions (finite differences)."""
    move = Move(np.zeros(1), np.zeros(1), np.ones(1), 2.0)
    t = np.linspace(0.1, 1.9, 7)
    q_plus, _, _ = move.path(t + 1e-6)
    q_minus, _, _ = move.path(t - 1e-6)
    _, dq, _ = move.path(t)
    np.testing.assert_allclose((q_plus - q_minus) / 2e-6, dq, rtol=1e-6)


def test_the_trapezoids_reference_is_the_derivative_of_its_positions():
    """Ramps and cruise of a planned move: velocity and acceleration by finite differences."""
    move = plan_move(np.zeros(2), np.array([1.5, -0.4]), limits(acceleration=3.0))
    assert 0.0 < move.ramp < 0.5 * move.duration
    t = np.concatenate([np.linspace(0.01, move.ramp - 0.01, 5), [move.ramp],
                        np.linspace(move.ramp + 0.01, move.duration - 0.01, 9),
                        [move.duration - move.ramp]])
    q_plus, dq_plus, _ = move.path(t + 1e-6)
    q_minus, dq_minus, _ = move.path(t - 1e-6)
    _, dq, ddq = move.path(t)
    np.testing.assert_allclose((q_plus - q_minus) / 2e-6, dq, rtol=1e-6, atol=1e-9)
    # At the ramps' ends the jerk steps: a centred difference is off by about jerk h / 4.
    np.testing.assert_allclose((dq_plus - dq_minus) / 2e-6, ddq, rtol=1e-5, atol=1e-5)


def test_a_move_shorter_than_the_shortest_is_slower_not_faster_than_its_limits():
    """1 cm at 0.15 rad/s takes 0.1 s: its peaks stay within the velocity and acceleration."""
    move = plan_move(np.zeros(1), np.array([0.01]), limits(1, velocity=0.15 / V_SHARE,
                                                           acceleration=9.64 / A_SHARE))
    assert move.duration == pytest.approx(SHORTEST_MOVE)
    _, dq, ddq = move.path(np.linspace(0.0, move.duration, 2001))
    assert np.abs(dq).max() <= 0.15 + 1e-9 and np.abs(ddq).max() <= 9.64 + 1e-9


def test_a_goal_outside_the_range_is_refused_naming_the_joint():
    """A goal within POSITION_MARGIN of the upper limit is refused with the joint's name."""
    with pytest.raises(MoveRefused, match=r'j1 = 3\.132 rad leaves its range'):
        plan_move(np.zeros(2), np.array([0.0, math.pi - POSITION_MARGIN / 2]), limits())


def test_a_move_beyond_the_effort_limit_is_refused_with_the_figures():
    """The Panda's prior model lifting joint 2 to horizontal with 20 N.m limits: refused."""
    arm = load_arm(find_config('panda_prior.yaml'))
    model = ArmModel(arm)
    moves = move_limits(arm, model.model.lowerPositionLimit, model.model.upperPositionLimit)
    weak = MoveLimits(moves.names, moves.lower, moves.upper, moves.velocity,
                      moves.acceleration, np.full(arm.dof, 20.0), moves.speed)
    start = np.array([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])
    goal = start + np.array([0.0, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(MoveRefused, match=r'N\.m on panda_joint2 .*effort limit 20 N\.m'):
        plan_move(start, goal, weak,
                  torque=lambda q, dq, ddq: model.inverse_dynamics(q, dq, ddq))


def test_every_shipped_arm_gets_finite_move_limits():
    """The Panda's velocity limits come from its URDF, a planar arm's from the default."""
    panda = load_arm(find_config('panda_prior.yaml'))
    model = ArmModel(panda).model
    moves = move_limits(panda, model.lowerPositionLimit, model.upperPositionLimit)
    np.testing.assert_allclose(moves.velocity, [2.175] * 4 + [2.61] * 3)
    planar = load_arm(find_config('arm_2dof_unequal.yaml'))
    model = ArmModel(planar).model
    moves = move_limits(planar, model.lowerPositionLimit, model.upperPositionLimit)
    assert np.all(np.isfinite(moves.velocity)) and np.all(moves.velocity <= 10.0)


def noisy_rest(pose, sigma, seconds=0.3, dt=1e-3, seed=0):
    """Give stamps and positions of an arm at rest at pose with white position noise."""
    t = np.arange(0.0, seconds, dt)
    rng = np.random.default_rng(seed)
    return t, pose + sigma * rng.standard_normal((len(t), len(pose)))


def test_the_position_noise_is_measured_from_the_states():
    """White noise of 5e-5 rad is measured within 10 %, also on a smooth swing."""
    t, q = noisy_rest(np.zeros(2), 5e-5, seconds=2.0)
    swing = 0.2 * np.sin(2.0 * math.pi * t)[:, None]
    assert position_noise(q + swing) == pytest.approx(5e-5, rel=0.1)


def test_an_arm_at_rest_with_noise_under_the_tolerance_has_settled():
    """Noise of a tenth of the motion tolerance, at the pose: settled."""
    tolerance = settle_tolerance(1e-4, 0.1)
    t, q = noisy_rest(np.array([0.5, -0.3]), tolerance.motion / 20.0)
    assert settled(t, q, np.array([0.5, -0.3]), tolerance)


def test_an_arm_still_moving_has_not_settled_and_the_joint_is_named():
    """A joint creeping at 0.1 rad/s: not settled; the sentence names it and its motion."""
    tolerance = settle_tolerance(1e-5, 0.1)
    t, q = noisy_rest(np.zeros(2), 1e-5)
    q[:, 1] += 0.1 * t
    assert not settled(t, q, np.zeros(2), tolerance)
    assert unsettled(t, q, np.zeros(2), tolerance, ('a', 'b')).startswith('b is ')


def test_an_arm_standing_off_the_pose_has_not_settled():
    """Still, but off the pose by more than the position tolerance: not settled."""
    tolerance = settle_tolerance(1e-5, 0.1)
    t, q = noisy_rest(np.array([tolerance.position * 1.5, 0.0]), 1e-5)
    assert not settled(t, q, np.zeros(2), tolerance)


def test_fewer_states_than_the_window_never_settle():
    """Half a window of states at the pose is not yet settled."""
    tolerance = settle_tolerance(1e-5, 0.1)
    t, q = noisy_rest(np.zeros(1), 1e-5, seconds=tolerance.window / 2)
    assert not settled(t, q, np.zeros(1), tolerance)


@pytest.mark.parametrize('name', sorted(
    # The node parameter files (presets) beside the arm files are not arms.
    p.name for p in find_config('identifier.yaml').parent.glob('*.yaml')
    if 'ros__parameters' not in p.read_text()))
def test_every_shipped_arm_parks_and_starts_inside_its_joint_range(name):
    """The park pose (or where sim_node starts the arm without one) is a pose a move reaches."""
    arm = load_arm(find_config(name))
    model = build_model(arm)
    park = arm.park if arm.park is not None else default_initial_positions(arm.dof)
    assert np.all(park >= model.lowerPositionLimit + POSITION_MARGIN)
    assert np.all(park <= model.upperPositionLimit - POSITION_MARGIN)


def test_measured_peaks_of_a_sampled_quintic_are_its_analytic_peaks():
    """1 kHz states of a 2 s quintic of 1 rad in 2e-5 rad counts: 15/8 h/T, 10/sqrt3 h/T^2."""
    move = Move(np.zeros(1), np.zeros(1), np.ones(1), 2.0)
    t = np.arange(0.0, 2.0, 1e-3)
    q, _, _ = move.path(t)
    counts = 2e-5 * np.round(q / 2e-5)
    peaks = motion_peaks(t, counts)
    assert peaks.velocity[0] == pytest.approx(15.0 / 8.0 / 2.0, rel=0.01)
    assert peaks.acceleration[0] == pytest.approx(10.0 / math.sqrt(3.0) / 4.0, rel=0.05)


def test_the_swing_a_move_starts_from_is_not_counted_as_the_moves():
    """An arm at 20 rad/s^2 for the first 20 ms, then still: its peak is not the swing's."""
    t = np.arange(0.0, 0.5, 1e-3)
    q = np.where(t < 0.02, 10.0 * t ** 2, 10.0 * 0.02 ** 2)[:, None]
    assert motion_peaks(t, q).acceleration[0] < 1.0


def test_a_planar_arm_states_no_velocity_limit_and_the_panda_its_urdfs():
    """No limit stands in for one nobody stated; the Panda's URDF says Franka's."""
    assert stated_velocity_limits(load_arm(find_config('arm_2dof_unequal.yaml'))) is None
    panda = stated_velocity_limits(load_arm(find_config('panda.yaml')))
    np.testing.assert_allclose(panda, [2.175] * 4 + [2.61] * 3)
