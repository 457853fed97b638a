"""Physics of the simulated arm (pybullet, no ROS) against analytic results."""

import math

from natosc_ros.core import arm_from_dict, find_config, load_arm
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


def test_viscous_friction_damps_at_b_over_2i():
    """Viscous friction b makes a small swing decay as exp(-b t / (2 I))."""
    b = 0.002
    inertia = bar_inertia_about_joint(1.0, 0.25)
    with ArmWorld(paper_arm('arm_1dof'), options=WorldOptions(viscous_friction=[b])) as world:
        world.reset([math.pi + 0.01])
        t, q = run(world, 4000, lambda s: [0.0])
    x = q[:, 0] - math.pi
    peaks = [i for i in range(1, len(x) - 1) if x[i - 1] < x[i] >= x[i + 1]]
    rate = -np.polyfit(t[peaks], np.log(x[peaks]), 1)[0]
    assert rate == pytest.approx(b / (2.0 * inertia), rel=0.02)


def test_coulomb_friction_holds_below_and_slips_above():
    """Coulomb friction f holds a torque below f; above it the bar accelerates at (tau-f)/I."""
    f = 0.05
    # Without gravity, so that the friction is the only torque besides the command.
    arm = arm_from_dict({'gravity': 0.0, 'links': [
        {'length': 0.25, 'mass': 1.0, 'effort_limit': 10.0}]})
    with ArmWorld(arm, options=WorldOptions(coulomb_friction=[f])) as world:
        world.reset([0.0])
        held = [world.step([0.8 * f]).position[0] for _ in range(50)]
        assert max(abs(p) for p in held) < 1e-9
        t, q = run(world, 20, lambda s: [1.5 * f])
    acceleration = 0.5 * f / bar_inertia_about_joint(1.0, 0.25)
    dt = 0.01
    expected = acceleration * dt * dt * 20 * 21 / 2.0  # semi-implicit Euler from rest
    assert q[-1, 0] == pytest.approx(expected, rel=1e-3)


def test_position_noise_has_the_configured_deviation():
    """Measured positions scatter about the true ones with the configured deviation."""
    sigma = 1e-4
    with ArmWorld(paper_arm('arm_1dof'),
                  options=WorldOptions(position_noise=sigma, seed=3)) as world:
        world.reset([math.pi])
        errors = [world.state().position[0] - world.true_positions()[0] for _ in range(4000)]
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
