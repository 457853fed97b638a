"""What a run of the identifier leaves and says: repeatable logs, progress, plots, refusals."""

import json

from natosc_ros.core import default_initial_positions
from natosc_ros.core.results.files import read_jsonl
import numpy as np
from rclpy.parameter import Parameter
from std_msgs.msg import String
from test_identifier import results_dir, Rig

UNEQUAL = {'arm': 'arm_2dof_unequal_prior.yaml', 'truth': 'arm_2dof_unequal.yaml'}
#: The paper's sweep of two over-compensated gravity factors: two short records, no fit.
SWEEP = dict(UNEQUAL, quick={'strategy': 'paper', 'settle_updates': 50, 'gravity_updates': 300,
                             'sweep_factors': [1.05, 1.02]})
#: The pose strategy, as short as it plans on this arm: a plan, three records, a fit (no
#: validation record).
POSES = {'arm': 'arm_2dof_offaxis_prior.yaml', 'truth': 'arm_2dof_offaxis.yaml',
         'quick': {'settle_updates': 50, 'poses_experiments': 3, 'poses_duration': 2.0,
                   'poses_validation': 0}}
WALL = ('wall_seconds', 'record_wall_seconds')


def without_wall_times(log):
    return [{k: v for k, v in entry.items() if k not in WALL} for entry in log]


def folder_of(tmp_path, response):
    return tmp_path / results_dir(response).split('/')[-1]


def test_two_lockstep_runs_give_the_same_log_and_traces(ros, tmp_path):
    """In lockstep a second call repeats the first to the last bit, wall times apart."""
    rig = Rig(ros, tmp_path, **SWEEP)
    folders = []
    for _ in range(2):
        response = rig.call('sweep')
        assert response.success, response.message
        folders.append(folder_of(tmp_path, response))
    first, second = (read_jsonl(folder / 'experiments.jsonl') for folder in folders)
    assert len(first) == 2 and without_wall_times(first) == without_wall_times(second)
    for k in range(1, 3):
        a, b = (np.loadtxt(folder / 'traces' / f'experiment_{k:03d}.csv', delimiter=',',
                           skiprows=1) for folder in folders)
        # The arm's clock differs (the second run starts later); the motion does not.
        np.testing.assert_array_equal(a[:, 1:], b[:, 1:])
        np.testing.assert_allclose(a[:, 0] - a[0, 0], b[:, 0] - b[0, 0], atol=1e-9)


def test_every_record_starts_at_rest_at_its_start(ros, tmp_path):
    """The first sample of each trace is the reset's: the displacement, zero velocity."""
    rig = Rig(ros, tmp_path, **SWEEP)
    response = rig.call('sweep')
    assert response.success, response.message
    folder = folder_of(tmp_path, response)
    for k in range(1, 3):
        data = np.loadtxt(folder / 'traces' / f'experiment_{k:03d}.csv', delimiter=',',
                          skiprows=1)
        np.testing.assert_allclose(data[0, 1:3], default_initial_positions(2), atol=1e-12)
        np.testing.assert_array_equal(data[0, 3:5], [0.0, 0.0])


def test_progress_counts_the_planned_experiments_to_done(ros, tmp_path):
    """~/progress says experiment k of the n planned, in order, then done with its phases."""
    rig = Rig(ros, tmp_path, **POSES)
    progress = []
    rig.client.create_subscription(String, '/identifier/progress',
                                   lambda m: progress.append(json.loads(m.data)), 100)
    response = rig.call('identify')
    assert response.success, response.message
    assert rig.ros.spin_until(lambda: progress and progress[-1]['phase'] == 'done', 10.0)
    running = [p for p in progress if p['phase'] == 'experiment']
    assert [(p['experiment'], p['planned']) for p in running] == [(1, 3), (2, 3), (3, 3)]
    assert {p['stage'] for p in running} == {'poses'}
    assert progress[-1]['experiment'] == 3 and progress[-1]['simulated_seconds'] > 0.0
    phases = progress[-1]['phase_seconds']
    assert all(phases[name] > 0.0 for name in ('planning', 'experiment', 'fitting'))
    assert sum(phases.values()) <= progress[-1]['wall_seconds']
    log = read_jsonl(folder_of(tmp_path, response) / 'experiments.jsonl')
    assert [entry['planned'] for entry in log] == [3, 3, 3]


def test_the_plots_show_each_record_with_its_fit_and_the_parameters(ros, tmp_path):
    """plots/ has one fit plot per experiment and the parameters, and no empty plot."""
    rig = Rig(ros, tmp_path, **POSES)
    response = rig.call('identify')
    assert response.success, response.message
    plots = folder_of(tmp_path, response) / 'plots'
    names = sorted(path.name for path in plots.iterdir())
    assert names == [f'experiment_{k:03d}_fit.png' for k in range(1, 4)] + ['parameters.png']
    # An axes with lines on it is tens of kB; an empty one a few.
    assert all((plots / name).stat().st_size > 15000 for name in names)


def test_plots_turned_off_at_run_time_apply_to_the_next_call(ros, tmp_path):
    """A writable parameter set between calls is used by the next call."""
    rig = Rig(ros, tmp_path, **SWEEP)
    assert rig.identifier.set_parameters([Parameter('plots', value=False)])[0].successful
    response = rig.call('sweep')
    assert response.success, response.message
    assert not (folder_of(tmp_path, response) / 'plots').exists()


def test_a_setting_the_next_call_could_not_use_is_refused_at_run_time(ros, tmp_path):
    """poses_experiments = 0 is refused with the reason, and the old value stays."""
    rig = Rig(ros, tmp_path, **UNEQUAL)
    result = rig.identifier.set_parameters([Parameter('poses_experiments', value=0)])[0]
    assert not result.successful and 'experiments' in result.reason
    assert rig.identifier.get_parameter('poses_experiments').value == 8


def test_a_read_only_parameter_is_refused_at_run_time(ros, tmp_path):
    """The arm cannot be swapped under a running node: set_parameters says so."""
    rig = Rig(ros, tmp_path, **UNEQUAL)
    result = rig.identifier.set_parameters([Parameter('arm', value='arm_1dof.yaml')])[0]
    assert not result.successful and 'read-only' in result.reason
    assert rig.identifier.arm.dof == 2


def test_a_stage_without_an_answer_fails_the_call_and_keeps_serving(ros, tmp_path):
    """Under-compensated, the arm falls at the first factor: the call says so, the next runs."""
    rig = Rig(ros, tmp_path, **SWEEP, gravity_start=0.6)
    for _ in range(2):
        response = rig.call('identify_gravity')
        assert not response.success and 'fell at every factor' in response.message
        assert '1 experiments kept in' in response.message
    assert rig.controller.get_parameter('mode').value == 'hold'
