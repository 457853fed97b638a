"""The model strategy's planning on its own: the torque cap, the retry after a fall, bad fits."""

import math
import re

from natosc_ros.core import arm_from_dict, default_initial_positions, find_config
from natosc_ros.core.control import control_torque
from natosc_ros.core.model import ArmModel, Factors
from natosc_ros.core.model_strategy import ModelIdentification, ModelSettings, StrategyError
import numpy as np
from physics import planar_bar_base_parameters
import pytest
from sim_node.world import ArmWorld
import yaml

G = 9.81
#: The identifier's fall guard: a free joint this far from the centre has fallen [rad].
FALL_LIMIT = 1.0
TRUTH, PRIOR = 'arm_2dof_unequal.yaml', 'arm_2dof_unequal_prior.yaml'
NAMES = ('MZR_1', 'ZZR_1', 'MZR_2', 'ZZR_2')


def arm_data(name, mass=1.0, effort=None):
    """Read a planar arm file: its masses scaled by ``mass``, its effort limits replaced."""
    data = yaml.safe_load(find_config(name).read_text())
    for k, link in enumerate(data['links']):
        # No inertia key in these files: the slender bar's inertia follows the mass.
        link['mass'] *= mass
        if effort is not None:
            link['effort_limit'] = effort[k]
    return data


def arm(data):
    """Build the arm description of a parsed arm file."""
    return arm_from_dict(data, source=data['name'])


def strategy(prior, layout='all_free'):
    """Plan on the prior from the identifier's default displacement, about the upright."""
    return ModelIdentification(prior, default_initial_positions(prior.dof),
                               np.zeros(prior.dof), ModelSettings(layout=layout))


def record(truth, prior, experiment):
    """Run an experiment on pybullet's truth with the controller's law on the prior."""
    model = ArmModel(prior, factors=Factors(experiment.gravity_factors,
                                            experiment.inertia_factors))
    config, free = experiment.config(), experiment.free_mask()
    with ArmWorld(truth) as world:
        limits = world.effort_limits
        state = world.reset(experiment.start)
        t, q, dq = [state.time], [state.position], [state.velocity]
        fell = False
        for _ in range(experiment.updates):
            state = world.step(control_torque(model, config, state.position, state.velocity,
                                              experiment.center, limits))
            t.append(state.time)
            q.append(state.position)
            dq.append(state.velocity)
            if np.any(np.abs(state.position - experiment.center)[free] > FALL_LIMIT):
                fell = True
                break
    return np.array(t) - t[0], np.array(q), np.array(dq), fell


def run_stage(plan, truth, prior, stage):
    """Run a stage's experiments on the truth until it has them; give them and their falls."""
    done = []
    while (experiment := plan.propose(stage)) is not None:
        t, q, dq, fell = record(truth, prior, experiment)
        plan.tell(experiment, t, q, dq, fell)
        done.append((experiment, fell))
    return done


def release_torque(links, experiment):
    """
    Compute the law's torque at the release of a 2-link bar arm from its equations [N.m].

    The gravity factor f_k scales the lumped first moment h_k = MZR_k; the tip's own first
    moment m_2 c_2 is its h_2, so ``A~ = [[Z1 + Z2 + 2 c, Z2 + c], [Z2 + c, Z2]]`` with
    ``c = L_1 f_2 h_2 cos q_2``, and ``g~_j = -g sum_{k >= j} f_k h_k sin(phi_k)``.
    """
    assert len(links) == 2 and np.all(experiment.inertia_factors == 1.0)
    base = planar_bar_base_parameters(links)
    h = experiment.gravity_factors * np.array([base['MZR_1'], base['MZR_2']])
    z1, z2 = base['ZZR_1'], base['ZZR_2']
    q = np.asarray(experiment.start, dtype=float)
    phi = np.cumsum(q)
    gravity = -G * np.array([h[0] * math.sin(phi[0]) + h[1] * math.sin(phi[1]),
                             h[1] * math.sin(phi[1])])
    c = links[0]['length'] * h[1] * math.cos(q[1])
    mass = np.array([[z1 + z2 + 2.0 * c, z2 + c], [z2 + c, z2]])
    free, offset = experiment.free_mask(), q - experiment.center
    u = -experiment.kp * offset if experiment.mode == 'proportional' else np.zeros(2)
    tau = mass @ np.where(free, u, 0.0) + gravity
    # Held joints: their PD through their own block of the inertia only.
    held = ~free
    tau[held] += mass[np.ix_(held, held)] @ (-experiment.hold_kp * offset[held])
    return tau


def assert_truth_found(plan, truth_data, tolerance):
    """Assert every MZR and ZZR of the estimate within a relative tolerance of the file's."""
    truth = planar_bar_base_parameters(truth_data['links'])
    values = plan.base_values()
    for name in NAMES:
        assert values[name] == pytest.approx(truth[name], rel=tolerance), name


def test_every_planned_release_stays_within_the_torque_share():
    """On 0.9 N.m motors each release, by the bar equations, is within 60 %, the second at it."""
    effort = (0.9, 0.9)
    prior_data = arm_data(PRIOR, effort=effort)
    prior, truth = arm(prior_data), arm(arm_data(TRUTH))
    plan = strategy(prior)
    allowed = plan.settings.torque_share * np.array(effort)
    for stage in ('gravity', 'inertia'):
        done = run_stage(plan, truth, prior, stage)
        assert len(done) == 2 and not any(fell for _, fell in done)
        # Their target omegas ask 0.60 and 0.73 N.m of joint_1 on 10 N.m motors.
        shares = [np.max(np.abs(release_torque(prior_data['links'], e)) / allowed)
                  for e, _ in done]
        assert max(shares) <= 1.0 + 1e-9, stage
        assert shares[1] >= 0.97, stage


def test_one_free_release_of_the_tip_is_capped_by_its_own_motor():
    """one_free on a 0.5 N.m tip motor: both tip releases within 60 % of it, the second at it."""
    effort = (10.0, 0.5)
    prior_data = arm_data(PRIOR, effort=effort)
    prior, truth = arm(prior_data), arm(arm_data(TRUTH))
    plan = strategy(prior, layout='one_free')
    allowed = plan.settings.torque_share * np.array(effort)
    shares = []
    for _ in range(2):
        experiment = plan.propose('gravity')
        assert experiment.joint == 1 and list(experiment.free_mask()) == [False, True]
        t, q, dq, fell = record(truth, prior, experiment)
        assert not fell
        plan.tell(experiment, t, q, dq, fell)
        shares.append(np.abs(release_torque(prior_data['links'], experiment)) / allowed)
    assert np.max(shares) <= 1.0 + 1e-9
    # The tip's second target omega asks 0.305 N.m of it, above the 0.30 allowed.
    assert shares[1][1] >= 0.97
    assert plan.propose('gravity').joint == 0


def test_a_release_beyond_the_share_at_the_safe_floor_is_refused():
    """When even the lowest safe factor needs more torque, propose says how much and where."""
    effort = (0.6, 0.6)
    prior_data = arm_data(PRIOR, effort=effort)
    plan = strategy(arm(prior_data))
    s = plan.settings
    # all_free releases at release_share of the displacement, every link compensated
    # 1 + prior_uncertainty times at least: joint_1 holds both links, the forearm upright.
    start = s.release_share * default_initial_positions(2)
    mzr = planar_bar_base_parameters(prior_data['links'])['MZR_1']
    needed = (1.0 + s.prior_uncertainty) * G * mzr * math.sin(start[0])
    allowed = s.torque_share * effort[0]
    assert needed > allowed
    with pytest.raises(StrategyError) as error:
        plan.propose('gravity')
    message = str(error.value)
    assert f'needs {needed:.2f} N.m on joint_1, above {allowed:.2f} N.m' in message
    assert 'lower gravity_omega' in message


@pytest.mark.parametrize('layout', ['all_free', 'one_free'])
def test_a_fall_is_retried_with_more_compensation_of_the_same_joints(layout):
    """After a real fall the next experiment frees the same joints, over-compensates, stands."""
    # The truth's forearm first moment is 48 % above the prior's: 1.25 times it falls.
    prior_data, truth_data = arm_data(PRIOR), arm_data(TRUTH, mass=1.3)
    prior, truth = arm(prior_data), arm(truth_data)
    plan = strategy(prior, layout)
    fallen = plan.propose('gravity')
    t, q, dq, fell = record(truth, prior, fallen)
    assert fell
    plan.tell(fallen, t, q, dq, fell)
    retry = plan.propose('gravity')
    assert retry.stage == 'gravity' and retry.joint == fallen.joint
    np.testing.assert_array_equal(retry.free_mask(), fallen.free_mask())
    np.testing.assert_array_equal(retry.start, fallen.start)
    free = np.flatnonzero(retry.free_mask())
    assert np.all(retry.gravity_factors[free] > fallen.gravity_factors[free])
    # Safer by the physics: the compensated first moments f_k MZR_k (prior) of the free
    # links, one below the truth's at the fall, are all above it now.
    prior_base = planar_bar_base_parameters(prior_data['links'])
    truth_base = planar_bar_base_parameters(truth_data['links'])
    prior_mzr = np.array([prior_base[f'MZR_{k + 1}'] for k in free])
    truth_mzr = np.array([truth_base[f'MZR_{k + 1}'] for k in free])
    assert np.any(fallen.gravity_factors[free] * prior_mzr < truth_mzr)
    assert np.all(retry.gravity_factors[free] * prior_mzr > truth_mzr)
    assert not record(truth, prior, retry)[3]


def test_the_gravity_stage_completes_after_a_fall_and_finds_the_truth():
    """A fall, then two standing experiments: the stage ends with the truth's MZR and ZZR."""
    truth_data = arm_data(TRUTH, mass=1.3)
    prior = arm(arm_data(PRIOR))
    plan = strategy(prior)
    done = run_stage(plan, arm(truth_data), prior, 'gravity')
    assert [fell for _, fell in done] == [True, False, False]
    plan.finish('gravity')
    assert_truth_found(plan, truth_data, 1e-4)


@pytest.mark.parametrize('layout', ['all_free', 'one_free'])
def test_a_second_fall_ends_the_stage_with_the_reason(layout):
    """With 2.5 times the masses the arm falls twice: propose refuses and says why."""
    prior, truth = arm(arm_data(PRIOR)), arm(arm_data(TRUTH, mass=2.5))
    plan = strategy(prior, layout)
    for _ in range(2):
        experiment = plan.propose('gravity')
        t, q, dq, fell = record(truth, prior, experiment)
        assert fell
        plan.tell(experiment, t, q, dq, fell)
    with pytest.raises(StrategyError, match='fell twice in the gravity stage: the prior is '
                                            'further off than prior_uncertainty allows'):
        plan.propose('gravity')


def test_an_inertia_fall_is_retried_with_a_stiffer_gain():
    """An inertia experiment that fell (a payload added) is retried with a higher kp."""
    prior, truth = arm(arm_data(PRIOR)), arm(arm_data(TRUTH))
    plan = strategy(prior)
    run_stage(plan, truth, prior, 'gravity')
    fallen = plan.propose('inertia')
    t, q, dq, fell = record(arm(arm_data(TRUTH, mass=1.5)), prior, fallen)
    assert fell, 'the heavier arm did not fall at the planned kp'
    plan.tell(fallen, t, q, dq, fell)
    retry = plan.propose('inertia')
    assert retry.kp > fallen.kp


def test_a_record_with_a_position_jump_is_rejected():
    """An encoder jump of 0.2 rad mid-record is reproduced by no candidate: tell refuses."""
    prior_data = arm_data(PRIOR)
    prior, truth = arm(prior_data), arm(arm_data(TRUTH))
    plan = strategy(prior)
    first = plan.propose('gravity')
    plan.tell(first, *record(truth, prior, first))
    second = plan.propose('gravity')
    t, q, dq, fell = record(truth, prior, second)
    assert not fell
    q = q.copy()
    q[len(q) // 2:, 0] += 0.2
    with pytest.raises(StrategyError, match='the records are not reproduced') as error:
        plan.tell(second, t, q, dq, fell)
    rms = float(re.search(r'([0-9.e-]+) rad rms', str(error.value)).group(1))
    assert rms > 1e-2
    # The rejected fit leaves the estimate at the prior.
    prior_base = planar_bar_base_parameters(prior_data['links'])
    for name in NAMES:
        assert plan.base_values()[name] == pytest.approx(prior_base[name], rel=1e-12)


def test_records_of_two_different_arms_are_rejected():
    """A second record from an arm of 60 % the masses fits no candidate with the first's."""
    prior, truth = arm(arm_data(PRIOR)), arm(arm_data(TRUTH))
    plan = strategy(prior)
    first = plan.propose('gravity')
    plan.tell(first, *record(truth, prior, first))
    second = plan.propose('gravity')
    t, q, dq, fell = record(arm(arm_data(TRUTH, mass=0.6)), prior, second)
    assert not fell
    with pytest.raises(StrategyError, match=r'the records are not reproduced: .* rad rms'):
        plan.tell(second, t, q, dq, fell)


def test_an_arm_swapped_between_the_stages_is_rejected():
    """One joint: inertia swings of a bar with the same MZR, 12 % less ZZR, fit no ZZR_1."""
    prior_data = arm_data('arm_1dof.yaml')
    other = arm_data('arm_1dof.yaml', mass=2.0)
    other['links'][0]['com'] = [0.0625, 0.0]
    same, changed = (planar_bar_base_parameters(d['links']) for d in (prior_data, other))
    assert same['MZR_1'] == pytest.approx(changed['MZR_1'])
    assert changed['ZZR_1'] < 0.9 * same['ZZR_1']
    prior = arm(prior_data)
    plan = strategy(prior)
    run_stage(plan, prior, prior, 'gravity')
    first = plan.propose('inertia')
    plan.tell(first, *record(arm(other), prior, first))
    second = plan.propose('inertia')
    with pytest.raises(StrategyError, match='the fit of ZZR_1 does not reproduce the measured '
                                            r'omegas \(worst'):
        plan.tell(second, *record(arm(other), prior, second))
