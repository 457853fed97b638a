"""The pose strategy's core on a real pybullet arm: replay, planning, fit, consistency."""

import dataclasses
import pickle

from natosc_ros.core import arm_from_dict, find_config, load_arm, NatoscError
from natosc_ros.core.dynamics.control import control_torque
from natosc_ros.core.dynamics.model import ArmModel, build_model, link_parameters
from natosc_ros.core.identification.consistency import is_physical_model
from natosc_ros.core.identification.experiments import PoseExperiment, Record
from natosc_ros.core.identification.fit import (correlation_time, fit_records, FitError,
                                                FitSettings, information, information_each,
                                                lower_bounds)
from natosc_ros.core.identification.metrics import pose_errors
from natosc_ros.core.identification.planning import (Overspeed, plan_choices, PlanningError,
                                                     PlanSettings)
from natosc_ros.core.identification.replay import answered_velocities, compensation_of, Shot
from natosc_ros.core.identification.stage import PoseStage
from natosc_ros.core.identification.strategy import PoseSettings, PoseStrategy
from natosc_ros.core.identification.timing import estimate_delay, sample_interval
from natosc_ros.core.stages import drive, StageFailed
import numpy as np
from physics import planar_bar_base_parameters
from pose_rig import (assert_planar_goals, assert_sensitivities, identify, planar_truth,
                      run_on)
import pytest
from sim_node.world import ArmWorld, WorldOptions
import yaml


def test_replay_of_the_truth_follows_the_continuous_arm():
    """The closed loop replayed on the truth follows pybullet at 10 us steps within 2e-3 rad."""
    truth = load_arm(find_config('arm_2dof_offaxis.yaml'))
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    strategy = PoseStrategy(prior)
    experiment = PoseExperiment('test', [0.4, -0.9], [0.45, -0.95], 40.0, 3.0)
    # pybullet's semi-implicit Euler is first order: 1000 substeps of the arm's 10 ms step
    # bring it within about 5e-4 rad of the continuous arm over this 3 s, 0.3 rad swing; at
    # one substep it is 0.3 rad away, which the replay must not copy.
    with ArmWorld(truth, options=WorldOptions(physics_substeps=1000)) as world:
        record = run_on(world, ArmModel(prior), experiment)
    loop = strategy.loop
    loop.set_candidate(strategy.base.of(link_parameters(build_model(truth))))
    replayed = loop.run(experiment, record.q[0], record.dq[0], len(record.t) - 1,
                        truth.time_step, np.zeros(2))
    assert np.abs(record.q).max() > 0.3
    np.testing.assert_allclose(replayed.q, record.q, rtol=0.0, atol=2e-3)


@pytest.mark.parametrize('kv, drive', [(0.0, False), (3.0, False), (0.0, True)])
def test_sensitivities_equal_finite_differences(kv, drive):
    """The replay's sensitivities (parameters, friction, start) equal finite differences."""
    prior = load_arm(find_config('arm_3dof_offaxis_prior.yaml'))
    # With the drive: the armatures among the base parameters, the offsets after friction.
    strategy = PoseStrategy(prior, PoseSettings(armature=drive, offsets=drive))
    experiment = PoseExperiment('test', [0.3, -0.6, 0.8], [0.35, -0.65, 0.85], 40.0, 1.0,
                                kv=kv)
    assert_sensitivities(strategy, experiment)


def test_a_damped_law_is_replayed_from_the_velocities_the_controller_measured():
    """A law damped on differenced velocities follows pybullet closer replayed from them."""
    truth = dataclasses.replace(load_arm(find_config('arm_2dof_offaxis.yaml')),
                                time_step=0.001)
    prior = dataclasses.replace(load_arm(find_config('arm_2dof_offaxis_prior.yaml')),
                                time_step=0.001)
    strategy = PoseStrategy(prior)
    # Velocities differenced from 2e-5 rad encoder counts, low-passed at 40 Hz: a damping
    # on them is not one on the arm's own velocities.
    options = WorldOptions(physics_substeps=100, velocity_source='difference',
                           velocity_cutoff=40.0, encoder_resolution=2e-5)
    experiment = PoseExperiment('test', [0.4, -0.9], [0.5, -1.0], 100.0, 2.0, kv=4.0)
    with ArmWorld(truth, options=options) as world:
        record = run_on(world, ArmModel(prior), experiment)
    loop = strategy.loop
    loop.set_candidate(strategy.base.of(link_parameters(build_model(truth))))
    steps = len(record.t) - 1
    index = np.arange(len(record.t))
    measured = Shot(experiment, record.q[0], record.dq[0], steps,
                    velocity=answered_velocities(record.dq, index, steps))
    own = Shot(experiment, record.q[0], record.dq[0], steps)
    from_record, from_itself = loop.run_many([measured, own], 0.001, np.zeros(2))
    assert np.abs(record.q - experiment.q0).max() > 0.05
    # What is left is the model's Coriolis term, which the controller too computes from the
    # measured velocities (1e-3 rad over these 2 s with no damping at all).
    off = np.abs(from_record.q - record.q).max()
    assert off < 1e-3
    assert np.abs(from_itself.q - record.q).max() > 1.6 * off


def test_pieces_replayed_side_by_side_are_each_the_piece_replayed_alone():
    """Pieces of other lengths, laws, starts and arms replayed at once are each replayed alone."""
    prior = load_arm(find_config('arm_3dof_offaxis_prior.yaml'))
    strategy = PoseStrategy(prior)
    loop = strategy.loop
    nb = len(strategy.base.names)
    heavier = strategy.x_prior[:nb] * 1.2
    shots = [Shot(PoseExperiment('a', [0.3, -0.6, 0.8], [0.35, -0.65, 0.85], 40.0, 1.0),
                  np.array([0.35, -0.65, 0.85]), np.zeros(3), 120, np.full((2, 3), 0.1)),
             Shot(PoseExperiment('b', [-0.5, 0.4, 0.2], [-0.45, 0.35, 0.3], 60.0, 1.0, 2.0,
                                 0.3), np.array([-0.45, 0.35, 0.3]), np.array([0.1, 0, -0.1]),
                  70, None, np.full((70, 3), 0.05)),
             Shot(PoseExperiment('c', [0.1, 0.2, -0.3], [0.15, 0.25, -0.35], 50.0, 1.0, 2.0,
                                 0.3), np.array([0.15, 0.25, -0.35]), np.zeros(3), 100)]
    friction = np.full(6, 0.05)
    loop.set_candidate(strategy.x_prior[:nb])
    plants = [(loop.plant, loop.data), loop.plant_of(heavier), (loop.plant, loop.data)]
    together = loop.run_many(shots, 0.01, friction, sensitivity=True, delay=2,
                             start_sensitivity=True, plants=plants)
    for shot, theta_b, replayed in zip(shots, [strategy.x_prior[:nb], heavier,
                                               strategy.x_prior[:nb]], together):
        loop.set_candidate(theta_b)
        alone = loop.run(shot.experiment, shot.q, shot.dq, shot.steps, 0.01, friction,
                         sensitivity=True, delay=2, applied=shot.applied,
                         start_sensitivity=True, compensation=shot.compensation)
        assert replayed.q.shape == (shot.steps + 1, 3)
        np.testing.assert_allclose(replayed.q, alone.q, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(replayed.sensitivity, alone.sensitivity, rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(replayed.tau, alone.tau, rtol=1e-12, atol=1e-14)


@pytest.fixture(scope='module')
def clean_offaxis():
    """Identify the 2-DOF off-axis arm, clean, with 4 experiments (once for the module)."""
    return identify('arm_2dof_offaxis.yaml', 'arm_2dof_offaxis_prior.yaml',
                    settings=PoseSettings(plan=PlanSettings(experiments=4)))


def test_the_fit_split_over_worker_processes_is_the_fit_in_one(clean_offaxis):
    """The same records fitted in two worker processes and in this one agree to 1e-9."""
    strategy, result = clean_offaxis
    dt = sample_interval(strategy.records)
    fits = [fit_records(strategy.loop, strategy.records, strategy.x_prior, strategy.prior_std,
                        dt, FitSettings(workers=count, iterations=3, coulomb_widths=(0.01,)))
            for count in (1, 2)]
    np.testing.assert_allclose(fits[1].theta_b, fits[0].theta_b, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fits[1].std, fits[0].std, rtol=1e-9)
    assert fits[1].rms == pytest.approx(fits[0].rms, rel=1e-9)


def test_a_plan_judged_in_worker_processes_is_the_plan_judged_in_one():
    """Two workers choose the same poses, releases and gains as this process alone."""
    prior = load_arm(find_config('arm_2dof_unequal_prior.yaml'))
    plans = [PoseStrategy(prior, PoseSettings(plan=PlanSettings(
        experiments=4, candidates=6, workers=count))).planned() for count in (1, 2)]
    pairs = list(zip(plans[0].experiments + plans[0].reserve,
                     plans[1].experiments + plans[1].reserve))
    assert len(pairs) == len(plans[0].experiments + plans[0].reserve) >= 4
    for one, two in pairs:
        np.testing.assert_array_equal(one.q0, two.q0)
        np.testing.assert_array_equal(one.start, two.start)
        assert one.kp == two.kp
    assert plans[0].rejected == plans[1].rejected


@pytest.fixture(scope='module')
def one_joint():
    """Identify the paper's 1-DOF bar with 2 short experiments (once for the module)."""
    return identify('arm_1dof.yaml', 'arm_1dof.yaml', settings=PoseSettings(
        plan=PlanSettings(experiments=2, duration=1.0)))


def test_a_one_joint_bar_is_identified(one_joint):
    """The paper's 1-DOF bar (one joint: Pinocchio's regressor is a vector) within 1e-4."""
    strategy, result = one_joint
    values = strategy.base.as_dict(result.fit.theta_b)
    truth = planar_truth('arm_1dof.yaml')
    for name in ('MZR_1', 'ZZR_1'):
        assert values[name] == pytest.approx(truth[name], rel=1e-4)


def test_an_estimate_without_a_physical_link_set_fails_the_stage_with_the_reason(one_joint):
    """A failed consistency projection ends the stage with its message, not a result."""
    strategy, result = one_joint
    failed = dataclasses.replace(result, consistency=dataclasses.replace(
        result.consistency, status='failed', message='the consistency projection failed'))
    stage = PoseStage(strategy.arm, strategy.settings)
    with pytest.raises(StageFailed, match='no physical link set: the consistency projection'):
        stage.finished(failed)
    assert stage.identification is None


def test_planar_offaxis_arm_is_identified_within_the_clean_goals(clean_offaxis):
    """Every MZR and MXR within 1e-4 and every ZZR within 1e-3 of the arm file's values."""
    strategy, result = clean_offaxis
    values = strategy.base.as_dict(result.fit.theta_b)
    truth = planar_truth('arm_2dof_offaxis.yaml')
    assert set(values) == set(truth)
    assert_planar_goals(values, truth, first=1e-4, second=1e-3)
    assert result.fit.determined.all()
    assert result.simulated_seconds <= 4 * 3.0 + 1e-9


def test_a_fit_without_coulomb_friction_skips_the_narrower_friction(clean_offaxis):
    """On an arm without Coulomb friction the fit ends at its first, widest Coulomb width."""
    _, result = clean_offaxis
    assert np.abs(result.fit.coulomb).max() < FitSettings().narrow_above
    assert result.fit.coulomb_width == FitSettings().coulomb_widths[0]


def test_no_friction_is_fitted_below_zero_on_an_arm_without_friction(clean_offaxis):
    """Clean records leave a friction near zero; the fit holds it at zero, never below."""
    _, result = clean_offaxis
    assert result.fit.friction.min() >= 0.0
    assert result.fit.coulomb.min() >= 0.0


def test_the_fit_floors_are_zero_for_frictions_and_armatures_only():
    """Frictions and the armature IA_2 are bounded below by zero; the links are unbounded."""
    prior = load_arm(find_config('arm_2dof_unequal_prior.yaml'))
    strategy = PoseStrategy(prior, PoseSettings(armature=True))
    names = strategy.base.names
    low = lower_bounds(strategy.loop)
    assert len(low) == len(strategy.x_prior) == len(names) + 4
    assert dict(zip(names, low)) == {**{name: -np.inf for name in names}, 'IA_2': 0.0}
    np.testing.assert_array_equal(low[len(names):], 0.0)


def test_a_fit_claiming_more_than_any_record_can_tell_is_refused(one_joint):
    """A parameter known to under 1e-12 of its prior is no answer: the fit fails, naming it."""
    strategy, _ = one_joint
    dt = sample_interval(strategy.records)
    # A prior this vague leaves the records' own information, 1e-20 of it.
    with pytest.raises(FitError, match='would be known to .* of its prior'):
        fit_records(strategy.loop, strategy.records, strategy.x_prior,
                    np.full(len(strategy.x_prior), 1e16), dt,
                    FitSettings(workers=1, iterations=2, coulomb_widths=(0.01,)))


def test_identified_links_are_physically_consistent_and_match_the_base_parameters(
        clean_offaxis):
    """The link set handed to the controller is physical and has the fitted base values."""
    strategy, result = clean_offaxis
    assert is_physical_model(result.theta)
    np.testing.assert_allclose(strategy.base.of(result.theta), result.fit.theta_b,
                               rtol=1e-6, atol=1e-9)


def test_replayed_compensation_is_what_the_controller_added():
    """The replay's compensation of a record is the controller's torque with it less without."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    model = ArmModel(prior)
    experiment = PoseExperiment('test', [0.4, -0.9], [0.45, -0.95], 40.0, 0.1, 1.0, 0.05)
    bare = dataclasses.replace(experiment, coulomb=0.0)
    rng = np.random.default_rng(0)
    q = experiment.q0 + 0.05 * rng.standard_normal((11, 2))
    dq = 0.1 * rng.standard_normal((11, 2))
    compensation = compensation_of(experiment, dq, np.arange(11), 10)
    limits = np.full(2, np.inf)
    for k in range(10):
        added = (control_torque(model, experiment.config(), q[k], dq[k], experiment.q0, limits)
                 - control_torque(model, bare.config(), q[k], dq[k], bare.q0, limits))
        np.testing.assert_allclose(compensation[k], added, rtol=1e-12, atol=1e-15)


def test_damped_elimination_is_exact_undamped_and_holds_the_starts_when_stiff():
    """Damping 0 gives the undamped normal equations; a large damping barely moves a start."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    strategy = PoseStrategy(prior)
    experiment = PoseExperiment('test', [0.4, -0.9], [0.45, -0.95], 40.0, 0.5)
    with ArmWorld(load_arm(find_config('arm_2dof_offaxis.yaml'))) as world:
        record = run_on(world, ArmModel(prior), experiment)
    normal = information(strategy.loop, [record], strategy.x_prior, 0.25, prior.time_step)
    hessian, gradient, inverses = normal.damped(0.0)
    np.testing.assert_allclose(hessian, normal.hessian, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(gradient, normal.gradient, rtol=1e-9, atol=1e-15)
    step = np.zeros(len(strategy.x_prior))
    free = normal.start_steps(step, inverses)
    stiff = normal.start_steps(step, normal.damped(1e8)[2])
    for start, moved, held in zip(normal.starts, free, stiff):
        assert np.abs(moved - start).max() > 0.0
        assert np.abs(held - start).max() <= 1e-6 * np.abs(moved - start).max()


def test_each_records_information_side_by_side_is_its_information_alone():
    """Records replayed together give each the information it gives on its own."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    strategy = PoseStrategy(prior)
    experiments = [PoseExperiment('a', [0.4, -0.9], [0.45, -0.95], 40.0, 0.6),
                   PoseExperiment('b', [-0.3, 0.5], [-0.25, 0.6], 60.0, 0.4)]
    with ArmWorld(load_arm(find_config('arm_2dof_offaxis.yaml'))) as world:
        records = [run_on(world, ArmModel(prior), e) for e in experiments]
    together = information_each(strategy.loop, records, strategy.x_prior, 0.25,
                                prior.time_step)
    for record, hessian in zip(records, together):
        alone = information(strategy.loop, [record], strategy.x_prior, 0.25, prior.time_step)
        np.testing.assert_allclose(hessian, alone.hessian, rtol=1e-10,
                                   atol=1e-12 * np.abs(alone.hessian).max())


@pytest.mark.parametrize('phi', [0.0, 0.9])
def test_correlation_time_of_an_ar1_residual_is_1_plus_phi_over_1_minus_phi(phi):
    """The residuals' correlation time of AR(1) noise is (1 + phi) / (1 - phi) samples."""
    rng = np.random.default_rng(3)
    pieces = []
    for _ in range(200):
        x = np.zeros((250, 2))
        x[0] = rng.standard_normal(2) / np.sqrt(1.0 - phi ** 2)
        for k in range(1, 250):
            x[k] = phi * x[k - 1] + rng.standard_normal(2)
        pieces.append(x)
    expected = (1.0 + phi) / (1.0 - phi)
    assert correlation_time(pieces) == pytest.approx(expected, rel=0.15, abs=0.15)


def test_records_without_efforts_leave_the_delay_unknown():
    """A record without joint_states.effort says nothing about the delay."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    strategy = PoseStrategy(prior)
    experiment = PoseExperiment('test', [0.4, -0.9], [0.45, -0.95], 40.0, 0.1)
    record = Record(experiment, np.arange(11) * 0.01, np.tile(experiment.start, (11, 1)),
                    np.zeros((11, 2)))
    delay, mismatch = estimate_delay(strategy.controller, strategy.loop.limits, [record], 3)
    assert delay is None and np.isnan(mismatch)


@pytest.mark.slow
def test_panda_pose_errors_within_the_clean_goals():
    """On the Panda, gravity torques within 1e-3 and mass matrices within 1e-2 (RMS)."""
    strategy, result = identify('panda.yaml', 'panda_prior.yaml')
    model = build_model(load_arm(find_config('panda.yaml')))
    truth = link_parameters(model)
    errors = pose_errors(model, truth, result.theta)
    prior = pose_errors(model, truth, strategy.prior_theta)
    assert errors.gravity <= 1e-3 and errors.mass_matrix <= 1e-2
    assert prior.gravity > 0.05 and prior.mass_matrix > 0.05
    assert result.fit.determined[:len(strategy.base.names)][strategy.base.gravity].all()
    assert result.simulated_seconds <= 60.0


def narrow_arm(lower: float, upper: float, effort: float) -> str:
    """Write a 2-joint spatial URDF with the given joint range [rad] and effort [N.m]."""
    inertial = ('<inertial><origin xyz="0.02 0.01 0.15"/><mass value="1.5"/>'
                '<inertia ixx="0.012" ixy="0" ixz="0" iyy="0.011" iyz="0" izz="0.002"/>'
                '</inertial>')
    joints = []
    for k, (parent, axis, z) in enumerate((('base', '0 0 1', 0.1), ('l1', '0 1 0', 0.3))):
        joints.append(
            f'<joint name="j{k + 1}" type="revolute"><parent link="{parent}"/>'
            f'<child link="l{k + 1}"/><origin xyz="0 0 {z}"/><axis xyz="{axis}"/>'
            f'<limit lower="{lower}" upper="{upper}" effort="{effort}" velocity="2"/>'
            '</joint>')
    links = ''.join(f'<link name="l{k}">{inertial}</link>' for k in (1, 2))
    return (f'<robot name="narrow"><link name="base"/>{links}{"".join(joints)}</robot>')


@pytest.mark.parametrize('lower, upper, effort, words', [
    (-0.05, 0.05, 50.0, 'joint limits of j1'),
    (-1.5, 1.5, 0.05, 'release needs'),
])
def test_an_arm_that_cannot_be_planned_is_refused_before_any_experiment(
        tmp_path, lower, upper, effort, words):
    """Joint limits too narrow, or efforts below the gravity torque: refused, with why."""
    (tmp_path / 'narrow.urdf').write_text(narrow_arm(lower, upper, effort))
    arm = arm_from_dict({'urdf': 'narrow.urdf', 'time_step': 0.005}, base_dir=tmp_path)
    strategy = PoseStrategy(arm, PoseSettings(plan=PlanSettings(experiments=2,
                                                                candidates=4)))
    with pytest.raises(PlanningError, match=words):
        strategy.propose()
    assert strategy.records == []


def test_a_fall_is_replaced_by_the_next_admissible_pose():
    """A record that fell is not fitted; the next proposal is a reserve candidate."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    strategy = PoseStrategy(prior, PoseSettings(plan=PlanSettings(experiments=2)))
    first = strategy.propose()
    reserve = strategy.plan.reserve[0]
    t = np.arange(3) * prior.time_step
    strategy.tell(Record(first, t, np.tile(first.start, (3, 1)), np.zeros((3, 2)), fell=True))
    assert strategy.records == []
    strategy.propose()
    replacement = strategy._queue[-1]
    np.testing.assert_array_equal(replacement.q0, reserve.q0)


def test_the_validation_pose_is_a_candidate_the_plan_did_not_choose():
    """The validation experiment is an admissible candidate of its own, not in the plan."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    plan = PoseStrategy(prior, PoseSettings(plan=PlanSettings(experiments=2))).planned()
    assert [e.label for e in plan.validation] == ['validation 1']
    chosen = plan.validation[0]
    assert not any(np.allclose(chosen.q0, e.q0) for e in plan.experiments + plan.reserve)


def test_a_plan_that_leaves_no_candidate_validates_a_mirrored_release():
    """With every candidate planned, the validation releases a planned pose the other way."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    # The margin these two draws were chosen at: both admissible, both planned.
    plan = PoseStrategy(prior, PoseSettings(plan=PlanSettings(experiments=2, candidates=2,
                                                              margin=0.15))).planned()
    assert plan.reserve == () and len(plan.validation) == 1
    chosen = plan.validation[0]
    mirrored_of = [e for e in plan.experiments if np.allclose(e.q0, chosen.q0)]
    assert mirrored_of and np.allclose(chosen.start - chosen.q0,
                                       mirrored_of[0].q0 - mirrored_of[0].start)


def test_a_validation_record_is_kept_apart_from_the_fitted_ones():
    """Told a validation record, the strategy keeps it for the prediction, not the fit."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    strategy = PoseStrategy(prior, PoseSettings(plan=PlanSettings(experiments=2)))
    t = np.arange(3) * prior.time_step
    labels = []
    while (experiment := strategy.propose(np.zeros(2))) is not None:
        labels.append(experiment.label)
        strategy.tell(Record(experiment, t, np.tile(experiment.start, (3, 1)),
                             np.zeros((3, 2))))
    assert sorted(labels) == ['pose 1', 'pose 2', 'validation 1']
    assert [r.experiment.label for r in strategy.validation_records] == ['validation 1']
    assert sorted(r.experiment.label for r in strategy.records) == ['pose 1', 'pose 2']


def test_a_plan_keeps_every_predicted_swing_within_the_stated_velocity_limits():
    """Limits of 0.8 rad/s on the unequal 2-DOF arm at 1 kHz: every swing under 80 %."""
    prior = dataclasses.replace(load_arm(find_config('arm_2dof_unequal_prior.yaml')),
                                time_step=0.001)
    limits = (0.8, 0.8)
    strategy = PoseStrategy(prior, PoseSettings(plan=PlanSettings(
        experiments=4, candidates=12, velocity_limits=limits)))
    plan = strategy.planned()
    assert len(plan.experiments) >= 2
    shots = [Shot(e, np.asarray(e.start, dtype=float), np.zeros(2),
                  int(round(e.duration / prior.time_step))) for e in plan.experiments]
    for trajectory in strategy.loop.run_many(shots, prior.time_step,
                                             np.zeros(4)):
        assert np.all(np.abs(trajectory.dq).max(axis=0) <= 0.8 * np.array(limits) + 1e-9)


def test_the_iiwa_gets_a_plan_whose_swings_stay_within_its_velocity_limits():
    """The iiwa (its URDF's limits, real-arm friction, a step late): 8 poses, within 80 %."""
    prior = dataclasses.replace(load_arm(find_config('iiwa_prior.yaml')), time_step=0.001)
    strategy = PoseStrategy(prior, PoseSettings(plan=PlanSettings(coulomb=0.05, delay=1,
                                                                  workers=1), armature=True))
    plan = strategy.planned()
    assert len(plan.experiments) == 8
    assert plan.settings.slow_down and not plan.settings.compensate
    limits = np.asarray(plan.settings.velocity_limits)
    assert np.all(limits < 3.0)
    shots = [Shot(e, np.asarray(e.start, dtype=float), np.zeros(7),
                  int(round(e.duration / prior.time_step))) for e in plan.experiments]
    for trajectory in strategy.loop.run_many(shots, prior.time_step, np.zeros(14), delay=1):
        assert np.all(np.abs(trajectory.dq).max(axis=0) <= 0.8 * limits + 1e-9)


def test_a_plan_made_by_a_fallback_says_how():
    """The default laws say nothing; a damped, slowed plan with weaker pulls says so."""
    assert plan_choices(PlanSettings(coulomb=0.05)) == ''
    said = plan_choices(PlanSettings(coulomb=0.05, friction_ratio=15.0, lag_damping=True,
                                     slow_down=True))
    assert all(words in said for words in ('damped for the lag', 'pulls of 15 times',
                                           'slowed for the velocity limits'))


def test_a_refusal_for_a_fast_swing_keeps_its_ratio_through_a_worker():
    """The planning workers pickle the refusal back: its words and its ratio arrive."""
    refusal = pickle.loads(pickle.dumps(Overspeed('joint_2 too fast', 1.5)))
    assert isinstance(refusal, Overspeed)
    assert (str(refusal), refusal.ratio) == ('joint_2 too fast', 1.5)


def test_a_swing_faster_than_the_velocity_limit_is_refused_with_the_figures():
    """Limits of 0.01 rad/s: no pose can swing that slowly, and the refusal says so."""
    prior = load_arm(find_config('arm_2dof_unequal_prior.yaml'))
    strategy = PoseStrategy(prior, PoseSettings(plan=PlanSettings(
        experiments=2, candidates=4, velocity_limits=(0.01, 0.01))))
    with pytest.raises(PlanningError, match=r'rad/s, above 80% of its 0.01 rad/s velocity'):
        strategy.planned()


def test_a_record_the_velocity_guard_ended_says_the_guards_words():
    """A fall with the guard's cause is told by it, not by the excursion."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    first = PoseStrategy(prior, PoseSettings(plan=PlanSettings(experiments=2))).propose()
    t = np.arange(3) * prior.time_step
    cause = 'joint_2 at 2.100 rad/s is faster than the velocity guard 1.9 rad/s'
    record = Record(first, t, np.tile(first.q0, (3, 1)), np.zeros((3, 2)), fell=True,
                    cause=cause)
    assert record.fall(prior.joint_names) == cause


def test_a_record_the_velocity_guard_ended_late_is_kept_and_fitted():
    """Tripped 60 % into its record: kept as a record, not a fall to replace."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    stage = PoseStage(prior, PoseSettings(plan=PlanSettings(experiments=2)))
    run = stage.propose()
    experiment = run.experiment
    n = int(0.6 * experiment.duration / prior.time_step)
    record = Record(experiment, np.arange(n) * prior.time_step,
                    np.tile(experiment.start, (n, 1)), np.zeros((n, 2)), fell=True,
                    cause='joint_2 at 2.100 rad/s is faster than the velocity guard 1.9 rad/s')
    entry, line = stage.tell(run, record)
    assert len(stage.strategy.records) == 1 and stage.strategy.falls == 0
    assert line.endswith('and kept') and 'velocity guard' in entry['kept_after_guard']


def fallen_record(strategy):
    """Propose an experiment and give a record of it that ends with joint 2 1.2 rad off q0."""
    first = strategy.propose()
    t = np.arange(3) * strategy.arm.time_step
    q = np.tile(first.q0, (3, 1))
    q[-1, 1] += 1.2
    return Record(first, t, q, np.zeros((3, 2)), fell=True)


def test_a_fall_names_the_joint_that_left_and_how_far_from_q0():
    """The second joint 1.2 rad from q0 at the end: the record says joint_2 and 1.2 rad."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    record = fallen_record(PoseStrategy(prior, PoseSettings(plan=PlanSettings(experiments=2))))
    assert record.fall(prior.joint_names).startswith('joint_2 went 1.2 rad from the centre q0')


def test_more_falls_than_max_falls_fail_listing_each_fall():
    """max_falls 0: the first fall fails the strategy, naming the joint and the excursion."""
    prior = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    strategy = PoseStrategy(prior, PoseSettings(plan=PlanSettings(experiments=2), max_falls=0))
    record = fallen_record(strategy)
    with pytest.raises(NatoscError, match='joint_2 went 1.2 rad from the centre q0'):
        strategy.tell(record)


def test_a_fall_after_the_first_records_plans_the_rest_from_them():
    """Links 50 % heavier than the prior: a pose falls, the rest is re-planned, identified."""
    spec = yaml.safe_load(find_config('arm_2dof_offaxis.yaml').read_text())
    for link in spec['links']:
        link['mass'] *= 1.5
    truth = dataclasses.replace(arm_from_dict(spec), time_step=0.001)
    prior = dataclasses.replace(load_arm(find_config('arm_2dof_offaxis_prior.yaml')),
                                time_step=0.001)
    # At this margin's plan the pose that falls comes after a record, which the re-plan
    # learns from (a first pose that falls is replaced from the reserve instead).
    stage = PoseStage(prior, PoseSettings(plan=PlanSettings(margin=0.15)))
    model = ArmModel(prior)
    with ArmWorld(truth, options=WorldOptions(physics_substeps=10)) as world:
        drive(stage, lambda run: run_on(world, model, run.experiment))
    strategy = stage.strategy
    assert strategy.falls >= 1, 'no pose fell: this arm no longer tests a re-plan'
    replanned = [r for r in strategy.records if 're-planned' in r.experiment.label]
    assert replanned
    values = dict(zip(strategy.base.names, stage.identification.fit.theta_b))
    assert_planar_goals(values, planar_bar_base_parameters(spec['links']), 1e-3, 5e-3)
