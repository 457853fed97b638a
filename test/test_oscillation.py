"""Oscillation analysis on synthetic signals with known answers."""

import math

from natosc_ros.core.paper.oscillation import analyse, crossing_period, crossing_times
import numpy as np
import pytest

T = np.arange(0.0, 50.0, 0.01)


def damped(t, omega, zeta=0.0, amplitude=0.26, center=0.0, phase=0.0):
    """x(t) = c + a exp(-zeta omega t) cos(omega sqrt(1 - zeta^2) t + phase)."""
    return center + amplitude * np.exp(-zeta * omega * t) * np.cos(
        omega * math.sqrt(1.0 - zeta * zeta) * t + phase)


def test_clean_sine_frequency_is_exact():
    """A clean sine gives its frequency to 1e-9 and the duration / period count."""
    result = analyse(T, damped(T, 1.085))
    assert result.enough and not result.fell and not result.still
    assert result.omega == pytest.approx(1.085, rel=1e-9)
    assert result.periods == pytest.approx(50.0 * 1.085 / (2 * math.pi), rel=1e-3)


def test_paper_count_is_half_the_zero_crossings():
    """The paper's metric counts half a period per zero crossing about the centre."""
    result = analyse(T, damped(T, 1.085))
    assert result.crossings == 17 and result.periods_crude == 8.5


def test_damping_ratio_and_centre_are_recovered():
    """A damped oscillation about an offset centre gives zeta, omega and the centre."""
    x = damped(T, 0.9, zeta=0.02, center=0.05)
    result = analyse(T, x, center=0.05)
    assert result.omega == pytest.approx(0.9, rel=1e-6)
    assert result.damping == pytest.approx(0.02, rel=1e-4)
    assert result.center == pytest.approx(0.05, abs=1e-8)


@pytest.mark.parametrize('periods', [1.2, 2.0, 5.0])
def test_noisy_short_record_reaches_a_tenth_of_a_percent(periods):
    """With 1e-4 rad of noise, 1.2 to 5 periods give omega within 0.1 %, std reported."""
    omega = 0.8
    t = np.arange(0.0, periods * 2 * math.pi / omega, 0.01)
    x = damped(t, omega) + np.random.default_rng(7).normal(0.0, 1e-4, t.size)
    result = analyse(t, x, still_tolerance=1e-3)
    assert result.omega == pytest.approx(omega, rel=1e-3)
    assert 0.0 < result.omega_std < 1e-3 * omega


def test_too_short_record_says_not_enough_periods():
    """Fewer than two zero crossings: no number, a reason that says so."""
    t = np.arange(0.0, 10.0, 0.01)
    result = analyse(t, damped(t, 0.3))
    assert not result.enough and math.isnan(result.omega)
    assert 'not enough periods' in result.reason


def test_arm_standing_still_has_zero_frequency():
    """A record that does not move is exact compensation: omega = 0."""
    result = analyse(T, np.full(T.size, 0.2618))
    assert result.still and result.enough and result.omega == 0.0


def test_divergence_beyond_the_limit_is_a_fall():
    """A record that leaves the excursion limit is a fall, with no frequency."""
    result = analyse(T, 0.26 * np.cosh(0.2 * T), fall_limit=0.5)
    assert result.fell and not result.enough


def test_crossings_are_interpolated_between_samples():
    """Zero crossings of a sampled sine fall within 1e-5 s of the true ones."""
    t = np.arange(0.0, 10.0, 0.01)
    times = crossing_times(t, np.sin(2.0 * t + 0.1))
    expected = ((np.arange(times.size) + 1) * math.pi - 0.1) / 2.0
    np.testing.assert_allclose(times, expected, atol=1e-5)
    assert crossing_period(times) == pytest.approx(math.pi, rel=1e-6)
