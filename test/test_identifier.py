"""The identifier end to end: real sim_node, controller and identifier, through services."""

import difflib
import json

from natosc_ros.controller import ControllerNode
from natosc_ros.core import find_config, load_arm
from natosc_ros.core.dynamics.control import control_torque, ControlConfig
from natosc_ros.core.dynamics.model import (ArmModel, Factors, load_estimates,
                                            planar_base_parameters)
from natosc_ros.core.results.files import read_jsonl
from natosc_ros.identifier import IdentifierNode
from natosc_ros.node_tools import warn_unknown_parameters
from natosc_ros.rig import Rig as ProcessRig
import numpy as np
from physics import planar_bar_base_parameters
import pinocchio as pin
from pose_rig import assert_planar_goals
import pytest
from rclpy.parameter import Parameter
from sim_node.node import SimulatorNode
from std_msgs.msg import String
from std_srvs.srv import Trigger
import yaml

# Short records keep the suite fast: 2,000 updates hold two to four periods down to
# fm = 1.01, and the interpolated period needs no more.
QUICK = {'strategy': 'paper', 'gravity_updates': 2000, 'gravity_start': 1.02,
         'inertia_updates': 2000, 'inertia_start': 1.10, 'inertia_step': 0.05,
         'settle_updates': 200}


def true_base_parameters(arm_name):
    """Compute the base parameters from the arm file's own bar values (m c + L m_beyond)."""
    links = yaml.safe_load(find_config(arm_name).read_text())['links']
    result = {}
    for k, link in enumerate(links):
        beyond = sum(other['mass'] for other in links[k + 1:])
        length, mass, com = link['length'], link['mass'], link['com'][0]
        result[f'MZR_{k + 1}'] = mass * com + length * beyond
        # A slender bar about its centre of mass (m L^2 / 12), moved to the joint.
        result[f'ZZR_{k + 1}'] = mass * (length ** 2 / 12.0 + com ** 2) + length ** 2 * beyond
    return result


class Rig:
    """The three nodes in this test's executor, and a client of the identifier."""

    def __init__(self, ros, tmp_path, arm, truth=None, sim=(), quick=QUICK, controller=(),
                 **identifier):
        self.ros = ros
        overrides = [Parameter('arm', value=arm)]
        ros.add(SimulatorNode(context=ros.context, parameter_overrides=[
            Parameter('arm', value=truth or arm), *sim]))
        self.controller = ros.add(ControllerNode(context=ros.context, parameter_overrides=[
            *overrides, Parameter('mode', value='hold'), *controller]))
        # The simulator's reset places the arm: the shortcut keeps these tests of other things
        # short; test_placement.py runs the planned moves a real arm needs.
        values = {'poses_placement': 'reset', **quick, 'results_dir': str(tmp_path),
                  **identifier}
        self.identifier = ros.add(IdentifierNode(context=ros.context, parameter_overrides=[
            *overrides, *[Parameter(k, value=v) for k, v in values.items()]]))
        self.client = ros.node('client')
        self.messages = []
        self.client.create_subscription(
            String, '/identifier/experiments', lambda m: self.messages.append(json.loads(m.data)),
            100)
        self.clients = {}

    def call_async(self, service):
        if service not in self.clients:
            self.clients[service] = self.client.create_client(Trigger, f'/identifier/{service}')
        client = self.clients[service]
        assert client.wait_for_service(timeout_sec=10.0)
        return client.call_async(Trigger.Request())

    def call(self, service, timeout=600.0):
        future = self.call_async(service)
        assert self.ros.spin_until(future.done, timeout), f'{service} did not answer'
        return future.result()


#: sim_node as a 1 kHz torque interface on pybullet steps of 0.1 ms.
FINE_PHYSICS = (Parameter('time_step', value=0.001), Parameter('physics_substeps', value=10))


def results_dir(response):
    return response.message.rsplit(' in ', 1)[-1]


@pytest.mark.parametrize('arm', ['arm_1dof.yaml', 'arm_2dof.yaml'])
def test_identify_brackets_gravity_and_finds_inertia(ros, tmp_path, arm):
    """Both stages: gravity within the paper's +-0.002, inertia within its 5 %, as files."""
    rig = Rig(ros, tmp_path, arm)
    response = rig.call('identify')
    assert response.success, response.message
    folder = tmp_path / results_dir(response).split('/')[-1]
    identified = yaml.safe_load((folder / 'identified.yaml').read_text())
    gravity, inertia = identified['factors']['gravity'][0], identified['factors']['inertia'][0]
    assert abs(gravity - 1.0) <= 0.002 and abs(inertia - 1.0) <= 0.05
    truth = true_base_parameters(arm)
    for name, value in truth.items():
        tolerance = 0.002 if name.startswith('MZR') else 0.05
        assert identified['base_parameters'][name] == pytest.approx(value, rel=tolerance)
    log = read_jsonl(folder / 'experiments.jsonl')
    assert [r['experiment'] for r in log] == list(range(1, len(log) + 1))
    assert rig.ros.spin_until(lambda: len(rig.messages) == len(log), 5.0)
    assert any(r['fell'] for r in log if r['stage'] == 'gravity')
    assert rig.controller.get_parameter('mode').value == 'hold'


def test_identified_file_matches_the_base_parameters_written_by_hand():
    """The test's own truth agrees with the model's planar base parameters (the oracle)."""
    arm = load_arm(find_config('arm_3dof.yaml'))
    model = planar_base_parameters(arm)
    for name, value in true_base_parameters('arm_3dof.yaml').items():
        assert model[name] == pytest.approx(value, rel=1e-12)


def test_busy_call_is_refused_and_abort_keeps_the_results(ros, tmp_path):
    """While a stage runs a second call is refused; abort ends it held, results kept."""
    rig = Rig(ros, tmp_path, 'arm_1dof.yaml', gravity_updates=3000)
    running = rig.call_async('identify_gravity')
    assert rig.ros.spin_until(lambda: len(rig.messages) >= 1, 120.0)
    busy = rig.call('identify')
    assert not busy.success and busy.message.startswith('busy: identify_gravity')
    abort = rig.call('abort')
    assert abort.success
    assert rig.ros.spin_until(running.done, 60.0)
    result = running.result()
    assert not result.success and result.message.startswith('aborted after')
    folder = tmp_path / result.message.rsplit(' in ', 1)[-1].split('/')[-1]
    log = read_jsonl(folder / 'experiments.jsonl')
    assert len(log) == len(rig.messages) >= 1
    assert len((folder / 'experiments.jsonl').read_text().splitlines()) == len(log)
    assert rig.controller.get_parameter('mode').value == 'hold'
    assert not rig.call('abort').success


@pytest.mark.parametrize('factors, problem', [(None, 'empty'), ([1.0, float('nan')], 'finite')])
def test_sweep_with_a_bad_factor_list_is_refused(ros, tmp_path, factors, problem):
    """~/sweep refuses an empty or non-finite factor list and runs nothing."""
    extra = {} if factors is None else {'sweep_factors': factors}
    rig = Rig(ros, tmp_path, 'arm_1dof.yaml', **extra)
    response = rig.call('sweep')
    assert not response.success and problem in response.message
    assert not list(tmp_path.iterdir())


def test_sweep_logs_one_line_per_factor(ros, tmp_path):
    """~/sweep runs the factors in order, one log line and one message each."""
    rig = Rig(ros, tmp_path, 'arm_1dof.yaml', sweep_factors=[1.02, 1.01, 0.99],
              gravity_updates=1500)
    response = rig.call('sweep')
    assert response.success, response.message
    folder = tmp_path / results_dir(response).split('/')[-1]
    log = read_jsonl(folder / 'experiments.jsonl')
    assert [r['factor'] for r in log] == [1.02, 1.01, 0.99]
    assert [r['fell'] for r in log] == [False, False, True]
    assert log[0]['omega'] > log[1]['omega']


def test_every_trace_is_the_true_arm_under_the_experiment_law(tmp_path):
    """Each saved trace, from its first sample on, is the truth's closed loop to 1e-9 rad."""
    # Separate processes, as `make identify` runs them: there the identifier reads the
    # states later than the loop makes them, and must still cut each record at the release.
    rig = ProcessRig('arm_2dof_unequal_prior.yaml', [
        '-p', 'strategy:=paper', '-p', 'settle_updates:=50', '-p', f'results_dir:={tmp_path}',
        '-p', 'gravity_updates:=400', '-p', 'sweep_factors:=[1.3, 1.1, 1.2, 1.4]'],
        log_level='warn', truth='arm_2dof_unequal.yaml')
    try:
        response = rig.call('/identifier/sweep', timeout=300.0)
    finally:
        rig.close()
    assert response.success, response.message
    folder = tmp_path / results_dir(response).split('/')[-1]
    truth = ArmModel(load_arm(find_config('arm_2dof_unequal.yaml')))
    controller = ArmModel(load_arm(find_config('arm_2dof_unequal_prior.yaml')))
    log = read_jsonl(folder / 'experiments.jsonl')
    assert len(log) == 4
    for k, record in enumerate(log):
        data = np.loadtxt(folder / 'traces' / f'experiment_{k + 1:03d}.csv', delimiter=',',
                          skiprows=1)
        t, q, dq = data[:, 0], data[:, 1:3], data[:, 3:5]
        simulated = closed_loop(truth, controller, record, q[0], dq[0], len(t))
        steps = np.round((t - t[0]) / 0.01).astype(int)
        np.testing.assert_allclose(q, simulated[steps], rtol=0.0, atol=1e-9)


def closed_loop(truth, controller, record, q, dq, samples, dt=0.01):
    """Integrate the truth (Pinocchio, semi-implicit Euler as pybullet) under the law."""
    controller.update(None, Factors(np.array(record['gravity_factors']),
                                    np.array(record['inertia_factors'])))
    center = np.zeros(len(q))
    config = ControlConfig(mode=record['mode'], kp=record['kp'] or 0.0, kv=0.0,
                           hold_kp=0.0, hold_kv=0.0, q0=center,
                           free=np.ones(len(q), dtype=bool), fall_limit=1.0)
    data = truth.model.createData()
    limits = np.array(controller.arm.effort_limits)
    out = [q]
    for _ in range(samples - 1):
        tau = control_torque(controller, config, q, dq, center, limits)
        dq = dq + dt * pin.aba(truth.model, data, q, dq, tau)
        q = q + dt * dq
        out.append(q)
    return np.array(out)


def test_pose_strategy_identifies_an_offaxis_arm_through_the_service(ros, tmp_path):
    """Centres of mass off the links, prior on them: every MZR, MXR and ZZR found."""
    # A 1 kHz interface on physics ten times finer: the truth is not the replay's integrator.
    rig = Rig(ros, tmp_path, 'arm_2dof_offaxis_prior.yaml', truth='arm_2dof_offaxis.yaml',
              sim=FINE_PHYSICS, quick={'settle_updates': 50}, strategy='poses',
              poses_experiments=4)
    response = rig.call('identify')
    assert response.success, response.message
    folder = tmp_path / results_dir(response).split('/')[-1]
    identified = yaml.safe_load((folder / 'identified.yaml').read_text())
    truth = offaxis_base_parameters('arm_2dof_offaxis.yaml')
    largest = max(abs(v) for k, v in truth.items() if k.startswith('MZR'))
    for name, value in truth.items():
        scale = max(abs(value), largest) if name.startswith('MXR') else abs(value)
        bound = 1e-3 if name.startswith('ZZR') else 1e-4
        assert abs(identified['base_parameters'][name] - value) <= bound * scale, name
        assert identified['report'][name]['determined']
    assert identified['from_prior'] == []
    log = read_jsonl(folder / 'experiments.jsonl')
    # The four fitted records, then the validation record (predicted, not fitted).
    assert [r.get('validation', False) for r in log] == [False] * 4 + [True]
    assert not any(r['fell'] for r in log)
    assert rig.controller.get_parameter('estimates_file').value.endswith('identified.yaml')


def test_identified_urdf_has_the_links_of_identified_yaml(ros, tmp_path):
    """identified.urdf loads in Pinocchio and gives the gravity torques of the yaml links."""
    rig = Rig(ros, tmp_path, 'arm_2dof_offaxis_prior.yaml', truth='arm_2dof_offaxis.yaml',
              quick={'settle_updates': 50}, strategy='poses', poses_experiments=3,
              poses_duration=2.0)
    response = rig.call('identify')
    assert response.success, response.message
    folder = tmp_path / results_dir(response).split('/')[-1]
    arm = load_arm(find_config('arm_2dof_offaxis_prior.yaml'))
    from_yaml = ArmModel(arm, load_estimates(folder / 'identified.yaml', arm))
    from_urdf = pin.buildModelFromXML((folder / 'identified.urdf').read_text())
    from_urdf.gravity.linear = np.array([0.0, 0.0, -arm.gravity])
    data = from_urdf.createData()
    for q in np.random.default_rng(0).uniform(-1.5, 1.5, (10, 2)):
        np.testing.assert_allclose(pin.computeGeneralizedGravity(from_urdf, data, q),
                                   from_yaml.gravity(q), rtol=1e-9, atol=1e-12)


def offaxis_base_parameters(arm_name):
    """Compute MZR, MXR and ZZR from the arm file's bar values, by hand."""
    return planar_bar_base_parameters(yaml.safe_load(find_config(arm_name).read_text())['links'])


@pytest.mark.spatial
@pytest.mark.slow
def test_pose_strategy_identifies_the_panda_without_the_reset(ros, tmp_path):
    """From Franka's ready pose, moved to each release: gravity 1e-3, mass matrix 3e-3 (RMS)."""
    # sim_node starts the arm at the arm file's park, the ready pose; no reset is offered.
    rig = Rig(ros, tmp_path, 'panda_prior.yaml', truth='panda.yaml', sim=FINE_PHYSICS,
              quick={}, strategy='poses', sim_node='', poses_placement='move')
    response = rig.call('identify')
    assert response.success, response.message
    folder = tmp_path / results_dir(response).split('/')[-1]
    identified = yaml.safe_load((folder / 'identified.yaml').read_text())
    # The truth from the URDF with Pinocchio alone (the fingers are fixed in the file).
    truth = pin.buildModelFromUrdf(str(find_config('panda.urdf')))
    estimate = pin.buildModelFromUrdf(str(folder / 'identified.urdf'))
    truth_data, estimate_data = truth.createData(), estimate.createData()
    gravity, mass = [], []
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.uniform(truth.lowerPositionLimit, truth.upperPositionLimit)
        g = pin.computeGeneralizedGravity(truth, truth_data, q)
        gravity.append(np.linalg.norm(pin.computeGeneralizedGravity(
            estimate, estimate_data, q) - g) / np.linalg.norm(g))
        a = pin.crba(truth, truth_data, q)
        mass.append(np.linalg.norm(np.triu(pin.crba(estimate, estimate_data, q) - a))
                    / np.linalg.norm(np.triu(a)))
    assert np.sqrt(np.mean(np.square(gravity))) <= 1e-3
    assert np.sqrt(np.mean(np.square(mass))) <= 3e-3
    gravity_names = [n for n, r in identified['report'].items() if r['gravity']]
    assert gravity_names and all(identified['report'][n]['determined'] for n in gravity_names)
    log = read_jsonl(folder / 'experiments.jsonl')
    assert sum(r['simulated_seconds'] for r in log) <= 60.0


def test_an_unplannable_arm_is_refused_before_any_experiment(ros, tmp_path):
    """Effort limits below what a release needs: the call fails with the reason, no folder."""
    links = ''.join(
        f'<link name="l{k}"><inertial><origin xyz="0.02 0.01 0.15"/><mass value="1.5"/>'
        '<inertia ixx="0.012" ixy="0" ixz="0" iyy="0.011" iyz="0" izz="0.002"/></inertial>'
        '</link>' for k in (1, 2))
    joints = ''.join(
        f'<joint name="j{k + 1}" type="revolute"><parent link="{parent}"/>'
        f'<child link="l{k + 1}"/><origin xyz="0 0 {z}"/><axis xyz="{axis}"/>'
        '<limit lower="-1.5" upper="1.5" effort="0.05" velocity="2"/></joint>'
        for k, (parent, axis, z) in enumerate((('base', '0 0 1', 0.1), ('l1', '0 1 0', 0.3))))
    (tmp_path / 'weak.urdf').write_text(
        f'<robot name="weak"><link name="base"/>{links}{joints}</robot>')
    arm = tmp_path / 'weak.yaml'
    arm.write_text('urdf: weak.urdf\ntime_step: 0.005\n')
    rig = Rig(ros, tmp_path, str(arm), quick={}, strategy='poses', poses_experiments=2)
    response = rig.call('identify')
    assert not response.success
    assert 'no experiment plan' in response.message and 'release needs' in response.message
    assert response.message.endswith('nothing kept')
    assert not list(tmp_path.glob('identify-*'))


def test_a_paper_stage_under_the_pose_strategy_is_refused_naming_the_call(ros, tmp_path):
    """By default (poses) identify_gravity is refused, naming ~/identify; nothing runs."""
    rig = Rig(ros, tmp_path, 'arm_1dof.yaml', quick={})
    assert rig.identifier.get_parameter('strategy').value == 'poses'
    response = rig.call('identify_gravity')
    assert not response.success and 'call ~/identify' in response.message
    assert not list(tmp_path.iterdir())


def test_an_unknown_parameter_name_is_named_with_the_closest_known_ones(ros, tmp_path):
    """A misspelt override (poses_experiment) is reported with poses_experiments beside it."""
    node = ros.add(IdentifierNode(context=ros.context, parameter_overrides=[
        Parameter('arm', value='arm_2dof.yaml'), Parameter('poses_experiment', value=4),
        Parameter('results_dir', value=str(tmp_path))]))
    assert warn_unknown_parameters(node) == ['poses_experiment']
    assert node.get_parameter('poses_experiments').value == 8
    assert 'poses_experiments' in difflib.get_close_matches(
        'poses_experiment', node.list_parameters([], 0).names)


@pytest.mark.slow
@pytest.mark.wallclock
def test_realtime_arm_at_1khz_is_identified_within_the_goals(tmp_path):
    """The real-arm preset on the 1 kHz wall clock, controller in its cycle: the goals hold."""
    preset = str(find_config('real_arm.yaml'))
    # Twelve experiments, not the default eight: with eight, MZR_1 came out within 6e-4 in the
    # twelve runs read here (four more passed) but 9.2e-4 and 1.06e-3 off in two CI runs
    # (2026-12-25); four left it 6e-4 low on average. Without the armatures the preset
    # identifies: pybullet has none, and with them the first moments sat at the goal (MXR_1
    # 1.15e-3 of MZR_1 in one of two runs).
    rig = ProcessRig('arm_2dof_unequal_prior.yaml', [
        '--params-file', preset, '-p', f'results_dir:={tmp_path}', '-p',
        'poses_armature:=false', '-p', 'poses_experiments:=12'],
        log_level='warn', truth='arm_2dof_unequal.yaml', sim_args=['--params-file', preset],
        combined=True)
    try:
        response = rig.call('/identifier/identify', timeout=900.0)
    finally:
        rig.close()
    assert response.success, response.message
    folder = tmp_path / results_dir(response).split('/')[-1]
    identified = yaml.safe_load((folder / 'identified.yaml').read_text())
    # On the wall clock a run cannot be repeated: a miss says how each record went.
    records = '; '.join(
        f"{r['label']} {r['simulated_seconds']:.3f} s{' fell' if r['fell'] else ''}"
        for r in read_jsonl(folder / 'experiments.jsonl') if 'simulated_seconds' in r)
    assert_planar_goals(identified['base_parameters'],
                        offaxis_base_parameters('arm_2dof_unequal.yaml'), 1e-3, 5e-3,
                        f'; records: {records}; {identified["fit"]}')
    # The controller answers in the arm's cycle: the command acts in the next step.
    assert identified['fit']['delay_steps'] == 0
