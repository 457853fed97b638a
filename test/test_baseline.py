"""The least-squares baseline on the simulated planar bars against their textbook values."""

import dataclasses
import importlib.util
from pathlib import Path

from natosc_ros.core import arm_from_dict, find_config, load_arm
from natosc_ros.core.baseline import fourier_excitation, least_squares, tracking_torque
from natosc_ros.core.dynamics.base import base_parameters
from natosc_ros.core.dynamics.model import ArmModel, build_model
import numpy as np
import pytest
from sim_node.world import ArmWorld, WorldOptions

ROOT = Path(__file__).resolve().parents[1]
KP, KV = 100.0, 20.0


def bar_base_parameters(arm):
    """Textbook base parameters of planar bars: MZR [kg.m], ZZR [kg.m^2] per link."""
    truth = {}
    for k, link in enumerate(arm.links):
        beyond = sum(other.mass for other in arm.links[k + 1:])
        m, length, along = link.mass, link.length, link.com[0]
        # A slender bar about its end: m L^2 / 12 about the centre plus m c^2.
        truth[f'MZR_{k + 1}'] = m * along + length * beyond
        truth[f'ZZR_{k + 1}'] = m * length ** 2 / 12.0 + m * along ** 2 + length ** 2 * beyond
        truth[f'MXR_{k + 1}'] = 0.0
    return truth


def record(arm, options, seconds, period=2.5, seed=0):
    """Track a Fourier excitation on the arm's own model; return excitation, t, q, tau."""
    excitation = fourier_excitation(arm.dof, period, seed=seed)
    model = ArmModel(arm)
    t, q, tau = [], [], []
    with ArmWorld(arm, options=options) as world:
        state = world.reset(excitation.at(0.0)[0])
        for k in range(int(round(seconds / arm.time_step))):
            qd, dqd, ddqd = excitation.at(k * arm.time_step)
            torque = world.clamp(tracking_torque(model, state.position, state.velocity,
                                                 qd, dqd, ddqd, KP, KV))
            t.append(k * arm.time_step)
            q.append(state.position)
            tau.append(torque)
            state = world.step(torque)
    return excitation, np.array(t), np.array(q), np.array(tau)


def identify(arm, t, q, tau, **kwargs):
    """Run least squares on a record; return the named estimates and the result."""
    model = build_model(arm)
    base = base_parameters(model, planar=True)
    result = least_squares(base, model, model.createData(), t, q, tau, **kwargs)
    return base.as_dict(result.theta_b), result


def worst_errors(estimate, truth):
    """Worst relative error of MZR and ZZR [-] and worst absolute MXR [kg.m]."""
    def relative(prefix):
        return max(abs(v - truth[k]) / truth[k] for k, v in estimate.items()
                   if k.startswith(prefix))
    mxr = max(abs(v) for k, v in estimate.items() if k.startswith('MXR'))
    return relative('MZR'), relative('ZZR'), mxr


@pytest.fixture(scope='module')
def arm():
    """Give the paper's 2-DOF bars."""
    return load_arm(find_config('arm_2dof'))


@pytest.fixture(scope='module')
def clean_record(arm):
    """Record 10 s of tracking on the noise-free 2-DOF arm."""
    return record(arm, WorldOptions(), 10.0)


def test_excitation_stays_within_its_amplitude():
    """Every joint stays within the amplitude of the centre and reaches it."""
    center = np.array([0.1, -0.2, 0.3])
    excitation = fourier_excitation(3, 4.0, harmonics=5, amplitude=0.4, seed=3, center=center)
    q = excitation.at(np.linspace(0.0, 8.0, 200001))[0]
    reach = np.abs(q - center).max(axis=0)
    assert np.all(reach <= 0.4 + 1e-6)
    assert np.all(reach >= 0.4 - 1e-3)


def test_excitation_derivatives_match_finite_differences():
    """The analytic dq and ddq are the central differences of q."""
    excitation = fourier_excitation(2, 3.0, seed=1)
    h = 1e-4
    t = np.linspace(0.0, 3.0, 301)
    q_minus, q_mid, q_plus = (excitation.at(t + s)[0] for s in (-h, 0.0, h))
    _, dq, ddq = excitation.at(t)
    # Central differences err by h^2 q''' / 6 and h^2 q'''' / 12: below 1e-6 here.
    np.testing.assert_allclose(dq, (q_plus - q_minus) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(ddq, (q_plus - 2 * q_mid + q_minus) / h ** 2, atol=1e-4)


def test_excitation_starts_at_rest():
    """Velocity and acceleration are zero at t = 0, where a reset leaves the arm."""
    _, dq, ddq = fourier_excitation(3, 2.0, seed=2).at(0.0)
    np.testing.assert_allclose(dq, 0.0, atol=1e-12)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-12)


def test_unfiltered_clean_data_is_exact(arm, clean_record):
    """Without a filter, noise-free positions give the base parameters to round-off."""
    _, t, q, tau = clean_record
    mzr, zzr, mxr = worst_errors(identify(arm, t, q, tau)[0], bar_base_parameters(arm))
    # Backward velocity and central acceleration are semi-implicit Euler's own (measured
    # 6e-15); a half-step misalignment would show as ~1e-2 here.
    assert max(mzr, zzr) < 1e-9 and mxr < 1e-10


def test_filtered_clean_data_recovers_the_base_parameters(arm, clean_record):
    """With the standard filter, noise-free data gives every base parameter to 3e-5."""
    excitation, t, q, tau = clean_record
    estimate, _ = identify(arm, t, q, tau, cutoff=3.0 * excitation.highest_frequency)
    mzr, zzr, mxr = worst_errors(estimate, bar_base_parameters(arm))
    # Measured: MZR 1.4e-6, ZZR 9.2e-6, MXR 2e-8 kg.m. What remains is the torque's content
    # above the cut-off (products of harmonics in g(q), A(q) ddq), which the filter removes
    # from the torque but Y_b(filtered q) keeps.
    assert mzr < 3e-5 and zzr < 3e-5 and mxr < 3e-7


def test_noisy_positions_give_the_base_parameters_to_a_few_1e4(arm):
    """With 1e-4 rad of position noise, 20 s give MZR and ZZR to a few parts in 1e4."""
    excitation, t, q, tau = record(arm, WorldOptions(position_noise=1e-4, seed=4), 20.0)
    estimate, result = identify(arm, t, q, tau, cutoff=3.0 * excitation.highest_frequency,
                                weighted=True)
    mzr, zzr, mxr = worst_errors(estimate, bar_base_parameters(arm))
    # Measured: MZR 3.7e-5, ZZR 5.1e-4 with this seed; over 16 noise seeds, 10 s or 20 s, at
    # worst MZR 8.8e-5, ZZR 5.7e-4, MXR 3.7e-6 kg.m. The bounds leave a factor of 4 or more.
    assert mzr < 5e-4 and zzr < 2e-3 and mxr < 2e-5


def test_viscous_friction_is_identified(arm):
    """With viscous friction in the simulator, its coefficient per joint is recovered."""
    friction = np.array([0.05, 0.02])
    excitation, t, q, tau = record(arm, WorldOptions(viscous_friction=friction), 10.0)
    estimate, result = identify(arm, t, q, tau, cutoff=3.0 * excitation.highest_frequency,
                                viscous=True)
    mzr, zzr, _ = worst_errors(estimate, bar_base_parameters(arm))
    # Measured: friction to 1.0e-6 N.m.s/rad, MZR 2.1e-6, ZZR 7.3e-6 (as without friction;
    # left out of the model, the friction would bias MZR and ZZR by 3e-2).
    np.testing.assert_allclose(result.viscous, friction, rtol=0.0, atol=1e-5)
    assert mzr < 3e-5 and zzr < 3e-5


def test_torque_offsets_are_identified(arm):
    """A drive that adds +0.2 and -0.1 N.m to every command: least squares finds both."""
    offset = np.array([0.2, -0.1])
    biased = dataclasses.replace(arm, torque_offset=offset)
    excitation, t, q, tau = record(biased, WorldOptions(), 10.0)
    estimate, result = identify(arm, t, q, tau, cutoff=3.0 * excitation.highest_frequency,
                                offset=True)
    mzr, zzr, _ = worst_errors(estimate, bar_base_parameters(arm))
    # Measured: 1.1e-4 and 4e-5 N.m off, MZR 1.2e-5 and ZZR 1.4e-5; the offsets left out of
    # the regressor, MZR 1.6e-2 and ZZR 2.7e-2.
    np.testing.assert_allclose(result.offset, offset, rtol=0.0, atol=5e-4)
    assert mzr < 3e-5 and zzr < 3e-5


def test_runner_identifies_the_truth_not_the_prior(arm):
    """The bench runner, knowing a 20 % heavier prior, identifies the true arm."""
    spec = importlib.util.spec_from_file_location('baseline_runner',
                                                  ROOT / 'bench' / 'baseline_runner.py')
    runner = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(runner)
    prior = arm_from_dict({'links': [{'length': 0.25, 'mass': 1.2, 'com': [0.125, 0.0],
                                      'effort_limit': 10.0}] * 2})
    report = runner.run_least_squares(arm, prior, WorldOptions(), 10.0)
    mzr, zzr, _ = worst_errors(report['base'], bar_base_parameters(arm))
    assert report['steps'] == 1000 and report['simulated_seconds'] == pytest.approx(10.0)
    # Measured: MZR 6.6e-7, ZZR 3.0e-6; the prior only worsens the tracking, the regression
    # sees the true dynamics.
    assert mzr < 3e-5 and zzr < 3e-5
