"""Physics of the simulated arm (pybullet, no ROS) against analytic results."""

import math

from natosc_ros.core import arm_from_dict, CommandError, find_config, load_arm
import numpy as np
from physics import (bar_inertia_about_joint, crossing_times, measured_period,
                     planar_holding_torque)
import pytest
from scipy.special import ellipk
from sim_node.world import ArmWorld, WorldOptions

G = 9.81
ARMS = ['arm_1dof', 'arm_2dof', 'arm_3dof']


def paper_arm(name):
    return load_arm(find_config(name))


def weightless_bar():
    """Give the 1-DOF bar without gravity: the command and friction are its only torques."""
    return arm_from_dict({'gravity': 0.0, 'links': [
        {'length': 0.25, 'mass': 1.0, 'effort_limit': 10.0}]})


def bar_truth(arm):
    return ([0.25] * arm.dof, [1.0] * arm.dof, [(0.125, 0.0)] * arm.dof)


def discrete_period(period, dt=0.01):
    """Period [s] of a harmonic oscillator under pybullet's semi-implicit Euler at step dt."""
    # Symplectic Euler oscillates at 2 asin(omega dt / 2) / dt: 2.5e-4 fast for omega dt = 0.08.
    omega = 2.0 * math.pi / period
    return math.pi * dt / math.asin(omega * dt / 2.0)


def run(world, steps, torque):
    t, q = [], []
    state = world.state()
    for _ in range(steps):
        state = world.step(torque(state))
        t.append(state.time)
        q.append(state.position.copy())
    return np.array(t), np.array(q)


@pytest.mark.parametrize('name', ARMS)
def test_static_gravity_matches_independent_formula(name):
    """The holding torque of pybullet equals the textbook planar gravity torque at random poses."""
    arm = paper_arm(name)
    lengths, masses, coms = bar_truth(arm)
    rng = np.random.default_rng(1)
    with ArmWorld(arm) as world:
        for q in rng.uniform(-math.pi, math.pi, size=(20, arm.dof)):
            np.testing.assert_allclose(world.holding_torque(q),
                                       planar_holding_torque(q, lengths, masses, coms),
                                       rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize('name', ARMS)
def test_compensated_arm_stays_put(name):
    """An arm whose gravity is exactly compensated stays at +-15 deg for 5,000 steps."""
    arm = paper_arm(name)
    lengths, masses, coms = bar_truth(arm)
    with ArmWorld(arm) as world:
        q0 = world.state().position.copy()
        _, q = run(world, 5000,
                   lambda s: planar_holding_torque(s.position, lengths, masses, coms))
    assert np.max(np.abs(q - q0)) < 1e-6


def test_small_oscillation_period_of_hanging_bar():
    """A hanging bar swinging 0.01 rad has the period 2 pi sqrt(I / (m g c))."""
    with ArmWorld(paper_arm('arm_1dof')) as world:
        world.reset([math.pi + 0.01])
        t, q = run(world, 2000, lambda s: [0.0])
    expected = 2.0 * math.pi * math.sqrt(bar_inertia_about_joint(1.0, 0.25) / (G * 0.125))
    assert measured_period(t, q[:, 0] - math.pi) == pytest.approx(discrete_period(expected),
                                                                  rel=2e-5)


def test_finite_amplitude_period_of_hanging_bar():
    """A bar swinging 15 deg has the exact pendulum period 4 sqrt(I / (m g c)) K(sin^2 7.5)."""
    amplitude = math.radians(15.0)
    with ArmWorld(paper_arm('arm_1dof')) as world:
        world.reset([math.pi + amplitude])
        t, q = run(world, 2000, lambda s: [0.0])
    scale = math.sqrt(bar_inertia_about_joint(1.0, 0.25) / (G * 0.125))
    expected = 4.0 * scale * ellipk(math.sin(amplitude / 2.0) ** 2)
    assert measured_period(t, q[:, 0] - math.pi) == pytest.approx(discrete_period(expected),
                                                                  rel=5e-5)


def test_overcompensated_upright_bar_oscillates_at_predicted_frequency():
    """Upright, gravity over-compensated by 2 %: omega^2 = 0.02 m g c / I (paper eq. 6)."""
    with ArmWorld(paper_arm('arm_1dof')) as world:
        world.reset([0.01])
        t, q = run(world, 3000, lambda s: [-1.02 * 1.0 * G * 0.125 * math.sin(s.position[0])])
    omega = math.sqrt(0.02 * G * 0.125 / bar_inertia_about_joint(1.0, 0.25))
    assert measured_period(t, q[:, 0]) == pytest.approx(discrete_period(2.0 * math.pi / omega),
                                                        rel=2e-5)


def test_applied_effort_is_clamped_to_the_limit():
    """A command beyond the limit is applied as the limit, with its sign."""
    arm = paper_arm('arm_2dof')
    with ArmWorld(arm) as world:
        state = world.step([1e6, -1e6])
    np.testing.assert_array_equal(state.effort, [arm.effort_limits[0], -arm.effort_limits[1]])


@pytest.mark.parametrize('substeps', [1, 10])
def test_viscous_friction_damps_at_b_over_2i(substeps):
    """Viscous friction b makes a small swing decay as exp(-b t / (2 I)), substepped or not."""
    b = 0.002
    inertia = bar_inertia_about_joint(1.0, 0.25)
    options = WorldOptions(viscous_friction=[b], physics_substeps=substeps)
    with ArmWorld(paper_arm('arm_1dof'), options=options) as world:
        world.reset([math.pi + 0.01])
        t, q = run(world, 4000, lambda s: [0.0])
    x = q[:, 0] - math.pi
    peaks = [i for i in range(1, len(x) - 1) if x[i - 1] < x[i] >= x[i + 1]]
    rate = -np.polyfit(t[peaks], np.log(x[peaks]), 1)[0]
    assert rate == pytest.approx(b / (2.0 * inertia), rel=0.02)


def test_coulomb_friction_holds_below_and_slips_above():
    """Coulomb friction f holds a torque below f; above it the bar accelerates at (tau-f)/I."""
    f = 0.05
    with ArmWorld(weightless_bar(), options=WorldOptions(coulomb_friction=[f])) as world:
        world.reset([0.0])
        held = [world.step([0.8 * f]).position[0] for _ in range(50)]
        assert max(abs(p) for p in held) < 1e-9
        t, q = run(world, 20, lambda s: [1.5 * f])
    acceleration = 0.5 * f / bar_inertia_about_joint(1.0, 0.25)
    dt = 0.01
    expected = acceleration * dt * dt * 20 * 21 / 2.0  # semi-implicit Euler from rest
    assert q[-1, 0] == pytest.approx(expected, rel=1e-3)


def test_coulomb_friction_holds_and_slips_with_substeps():
    """With 10 substeps Coulomb friction still holds below f and lets (tau - f) / I act above."""
    f = 0.05
    with ArmWorld(weightless_bar(),
                  options=WorldOptions(coulomb_friction=[f], physics_substeps=10)) as world:
        world.reset([0.0])
        held = [world.step([0.8 * f]).position[0] for _ in range(50)]
        assert max(abs(p) for p in held) < 1e-9
        t, q = run(world, 20, lambda s: [1.5 * f])
    acceleration = 0.5 * f / bar_inertia_about_joint(1.0, 0.25)
    h, substeps = 0.001, 200  # semi-implicit Euler from rest at the substep
    assert q[-1, 0] == pytest.approx(acceleration * h * h * substeps * (substeps + 1) / 2.0,
                                     rel=1e-3)


def test_substeps_shrink_the_period_error_as_n_squared():
    """10 substeps bring a hanging bar's period 100 times closer to the exact pendulum period."""
    amplitude = 0.01
    scale = math.sqrt(bar_inertia_about_joint(1.0, 0.25) / (G * 0.125))
    exact = 4.0 * scale * ellipk(math.sin(amplitude / 2.0) ** 2)
    errors = []
    for substeps in (1, 10):
        with ArmWorld(paper_arm('arm_1dof'),
                      options=WorldOptions(physics_substeps=substeps)) as world:
            world.reset([math.pi + amplitude])
            t, q = run(world, 2000, lambda s: [0.0])
        errors.append(measured_period(t, q[:, 0] - math.pi) / exact - 1.0)
    # Semi-implicit Euler's error, (omega h)^2 / 24 = 2.5e-4 at h = 10 ms, scales as h^2.
    assert errors[0] == pytest.approx(discrete_period(exact) / exact - 1.0, rel=0.01)
    assert errors[1] == pytest.approx(errors[0] / 100.0, rel=0.05)


def test_single_friction_value_applies_to_every_joint():
    """A one-value viscous or Coulomb friction moves a 2-DOF arm as the same value per joint."""
    arm = paper_arm('arm_2dof')
    paths = []
    for viscous, coulomb in (([0.02], [0.05]), ([0.02, 0.02], [0.05, 0.05])):
        with ArmWorld(arm, options=WorldOptions(viscous_friction=viscous,
                                                coulomb_friction=coulomb)) as world:
            paths.append(run(world, 300, lambda s: [0.0, 0.0])[1])
    assert np.max(np.abs(paths[0][-1] - paths[0][0])) > 0.1
    np.testing.assert_array_equal(paths[0], paths[1])


def test_encoder_positions_are_multiples_of_the_resolution():
    """With encoder_resolution r every measured position is k r, within r / 2 of the truth."""
    r = 1e-3
    with ArmWorld(paper_arm('arm_2dof'), options=WorldOptions(encoder_resolution=r)) as world:
        for _ in range(300):
            q = world.step([0.0, 0.0]).position
            np.testing.assert_allclose(q / r, np.round(q / r), rtol=0.0, atol=1e-9)
            assert np.all(np.abs(q - world.true_positions()) <= r / 2.0 + 1e-12)


def test_velocity_cutoff_lags_a_velocity_ramp_by_the_filter_time_constant():
    """A first-order low-pass at fc lags a ramp by dt / (exp(2 pi fc dt) - 1) ~ 1 / (2 pi fc)."""
    fc, dt, torque = 5.0, 0.01, 0.01
    options = WorldOptions(velocity_source='difference', velocity_cutoff=fc)
    with ArmWorld(weightless_bar(), options=options) as world:
        world.reset([0.0])
        run(world, 300, lambda s: [torque])
        # Semi-implicit Euler: the backward difference of the positions is the exact velocity.
        error = world.true_velocities()[0] - world.state().velocity[0]
    lag = error / (torque / bar_inertia_about_joint(1.0, 0.25))
    assert lag == pytest.approx(dt / math.expm1(2.0 * math.pi * fc * dt), rel=1e-6)
    assert lag == pytest.approx(1.0 / (2.0 * math.pi * fc), abs=dt)


def test_effort_noise_changes_the_motion_but_not_the_reported_effort():
    """Torque ripple moves the arm differently; the state still reports the clamped command."""
    arm = paper_arm('arm_2dof')
    command = lambda s: [20.0, -0.5]  # noqa: E731 (the first beyond its limit)
    records = []
    for sigma in (0.0, 0.01):
        with ArmWorld(arm, options=WorldOptions(effort_noise=sigma, seed=2)) as world:
            efforts = [world.step(command(None)).effort for _ in range(100)]
            records.append((world.true_positions(), np.array(efforts)))
    assert np.max(np.abs(records[0][0] - records[1][0])) > 1e-4
    np.testing.assert_array_equal(records[1][1], records[0][1])
    np.testing.assert_array_equal(records[1][1][-1], [arm.effort_limits[0], -0.5])


def test_effort_noise_has_the_configured_deviation():
    """The ripple on the applied torque, read back as I dv / dt from rest, has deviation sigma."""
    sigma, dt = 0.01, 0.01
    inertia = bar_inertia_about_joint(1.0, 0.25)
    with ArmWorld(weightless_bar(), options=WorldOptions(effort_noise=sigma, seed=5)) as world:
        ripple = []
        for _ in range(4000):
            world.reset([0.0])
            ripple.append(inertia * world.step([0.0]).velocity[0] / dt)
    assert np.std(ripple) == pytest.approx(sigma, rel=0.05)
    assert abs(np.mean(ripple)) < 5 * sigma / math.sqrt(4000)


@pytest.mark.parametrize('options, name', [
    ({'physics_substeps': 0}, 'physics_substeps'),
    ({'command_delay': -1}, 'command_delay'),
    ({'velocity_source': 'estimated'}, 'velocity_source'),
    ({'velocity_cutoff': -1.0}, 'velocity_cutoff'),
    ({'encoder_resolution': math.nan}, 'encoder_resolution'),
    ({'effort_noise': -0.1}, 'effort_noise'),
    ({'viscous_friction': [0.1, 0.1, 0.1]}, 'viscous_friction'),
])
def test_bad_option_is_refused_by_name(options, name):
    """An option out of range, unknown or of the wrong length is refused, naming it."""
    with pytest.raises(CommandError, match=name):
        ArmWorld(paper_arm('arm_2dof'), options=WorldOptions(**options))


def test_position_noise_has_the_configured_deviation():
    """Measured positions scatter about the true ones with the configured deviation."""
    sigma = 1e-4
    with ArmWorld(paper_arm('arm_1dof'),
                  options=WorldOptions(position_noise=sigma, seed=3)) as world:
        world.reset([math.pi])
        # The hanging bar stays at rest; each step is one read-out, with a fresh draw.
        errors = [world.step([0.0]).position[0] - world.true_positions()[0]
                  for _ in range(4000)]
    assert np.std(errors) == pytest.approx(sigma, rel=0.05)
    assert abs(np.mean(errors)) < 5 * sigma / math.sqrt(4000)


def test_reset_puts_the_arm_at_rest():
    """After a reset the arm is at the given positions with zero velocity."""
    with ArmWorld(paper_arm('arm_3dof')) as world:
        run(world, 100, lambda s: [0.0, 0.0, 0.0])
        state = world.reset([0.1, -0.2, 0.3])
    np.testing.assert_allclose(state.position, [0.1, -0.2, 0.3], atol=1e-12)
    np.testing.assert_array_equal(state.velocity, [0.0, 0.0, 0.0])


def test_crossing_helper_is_exact_on_a_sine():
    """The test's own zero-crossing helper recovers a known sine period (sanity of the oracle)."""
    t = np.arange(0.0, 20.0, 0.01)
    assert np.diff(crossing_times(t, np.sin(1.3 * t + 0.2))).mean() == pytest.approx(
        math.pi / 1.3, rel=1e-6)


def test_brake_stops_a_falling_arm_and_holds_it_against_gravity():
    """Engaged, the brake brings the falling 2-DOF arm to rest and holds it there exactly."""
    arm = paper_arm('arm_2dof')
    with ArmWorld(arm, options=WorldOptions(physics_substeps=10)) as world:
        run(world, 30, lambda s: [0.0, 0.0])
        assert np.max(np.abs(world.true_velocities())) > 1.0
        world.set_brake(True)
        run(world, 10, lambda s: [5.0, -5.0])
        held = world.true_positions()
        _, q = run(world, 1000, lambda s: [5.0, -5.0])
        velocity = world.true_velocities()
        effort = world.state().effort
    gravity = planar_holding_torque(held, *bar_truth(arm))
    assert np.max(np.abs(gravity)) > 0.5
    assert np.max(np.abs(q - held)) < 1e-12
    np.testing.assert_allclose(velocity, [0.0, 0.0], rtol=0.0, atol=1e-12)
    np.testing.assert_array_equal(effort, [0.0, 0.0])


def test_brake_slips_where_gravity_exceeds_its_torque():
    """A bar whose gravity torque exceeds the effort limit slips at (m g c - limit) / I."""
    limit = 0.5
    bar = arm_from_dict({'links': [{'length': 0.25, 'mass': 1.0, 'effort_limit': limit}]})
    with ArmWorld(bar) as world:
        world.reset([math.pi / 2.0])
        world.set_brake(True)
        velocity = world.step([0.0]).velocity[0]
    acceleration = (1.0 * G * 0.125 - limit) / bar_inertia_about_joint(1.0, 0.25)
    assert velocity == pytest.approx(acceleration * 0.01, rel=1e-9)


def test_released_brake_leaves_the_coulomb_friction_as_it_was():
    """After a brake and its release, Coulomb friction still holds below f and slips above."""
    f = 0.05
    with ArmWorld(weightless_bar(), options=WorldOptions(coulomb_friction=[f])) as world:
        world.reset([0.0])
        world.set_brake(True)
        run(world, 5, lambda s: [1.0])
        world.set_brake(False)
        held = [world.step([0.8 * f]).position[0] for _ in range(50)]
        assert max(abs(p) for p in held) < 1e-9
        t, q = run(world, 20, lambda s: [1.5 * f])
    acceleration = 0.5 * f / bar_inertia_about_joint(1.0, 0.25)
    assert q[-1, 0] == pytest.approx(acceleration * 0.01 ** 2 * 20 * 21 / 2.0, rel=1e-3)


def test_brake_drops_the_delayed_commands():
    """Commands queued by command_delay before the brake never act after its release."""
    delay = 3
    with ArmWorld(weightless_bar(), options=WorldOptions(command_delay=delay)) as world:
        world.reset([0.0])
        for _ in range(delay):
            world.step([1.0])
        world.set_brake(True)
        world.step([1.0])
        world.set_brake(False)
        efforts = [world.step([0.2]).effort[0] for _ in range(delay + 1)]
    assert efforts == [0.0] * delay + [0.2]
