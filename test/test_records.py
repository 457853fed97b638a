"""A run's records as a rosbag2 bag, and identify_offline's refit of them."""

import json
import os
import shutil
import subprocess
import sys

from conftest import RosHarness
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from natosc_ros.core import NatoscError
from natosc_ros.core.results.bag import BagRecord, read_records, write_records
from natosc_ros.core.results.files import read_jsonl
from natosc_ros.rig import BIN
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rosbags.rosbag2 import Writer
from rosbags.typesys import get_typestore, Stores
from test_identifier import FINE_PHYSICS, results_dir, Rig
from test_identifier_runs import POSES
import yaml

NAMES = ('joint_1', 'joint_2')


def stamps(first_ns, count, step_ns=1_000_000):
    """Give stamps as the recorder reads them: sec + nanosec * 1e-9 [s]."""
    ns = first_ns + step_ns * np.arange(count)
    return np.array([n // 10 ** 9 + (n % 10 ** 9) * 1e-9 for n in ns])


def a_record(label, t, seed=0, effort=True):
    rng = np.random.default_rng(seed)
    q, dq, tau = (rng.normal(size=(len(t), 2)) for _ in range(3))
    entry = {'label': label, 'q0': [0.1, -0.2], 'start': [0.15, -0.2], 'kp': 40.0,
             'duration': float(t[-1] - t[0]), 'fell': False,
             'release': float(t[0]), 'end': float(t[-1])}
    return BagRecord(entry, t, q, dq, tau if effort else None, t, tau)


@pytest.fixture(scope='module')
def run_folder(tmp_path_factory):
    """Run the pose strategy through the identifier once: three records, a fit, a validation."""
    tmp_path = tmp_path_factory.mktemp('run')
    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    ros = RosHarness(context)
    try:
        # A 1 kHz interface on physics ten times finer: the truth is not the replay.
        response = Rig(ros, tmp_path, sim=FINE_PHYSICS,
                       **dict(POSES, quick={**POSES['quick'], 'poses_validation': 1})
                       ).call('identify')
    finally:
        ros.close()
        rclpy.try_shutdown(context=context)
    assert response.success, response.message
    return tmp_path / results_dir(response).split('/')[-1]


def identify_offline(*args):
    return subprocess.run([os.path.join(BIN, 'identify_offline'), *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def folder_contents(folder):
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob('*')}


def test_records_come_back_from_the_bag_bit_for_bit(tmp_path):
    """States, efforts and commands read back equal; columns in the order asked for."""
    records = [a_record('pose 1', stamps(12_345_000_000, 500)),
               a_record('pose 2', stamps(1_766_000_000 * 10 ** 9 + 17, 400, 1_000_317), 1,
                        effort=False)]
    write_records(tmp_path / 'bag', NAMES, records)
    back = read_records(tmp_path / 'bag', NAMES[::-1])
    assert [b.entry for b in back] == [r.entry for r in records]
    for wrote, read in zip(records, back):
        np.testing.assert_array_equal(read.t, wrote.t)
        np.testing.assert_array_equal(read.q, wrote.q[:, ::-1])
        np.testing.assert_array_equal(read.dq, wrote.dq[:, ::-1])
        np.testing.assert_array_equal(read.commands, wrote.commands)
    np.testing.assert_array_equal(back[0].effort, records[0].effort[:, ::-1])
    assert back[1].effort is None


def test_the_reference_mcap_reader_decodes_the_bag(tmp_path):
    """Foxglove's MCAP reader decodes every topic with its standard ROS 2 message type."""
    write_records(tmp_path / 'bag', NAMES, [a_record('pose 1', stamps(0, 10))])
    with open(next((tmp_path / 'bag').glob('*.mcap')), 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        types = {channel.topic: reader.get_summary().schemas[channel.schema_id].name
                 for channel in reader.get_summary().channels.values()}
        states = [m.decoded_message for m in reader.iter_decoded_messages(
            topics=['/joint_states'])]
    assert types == {'/joint_states': 'sensor_msgs/msg/JointState',
                     '/effort_controller/commands': 'std_msgs/msg/Float64MultiArray',
                     '/identifier/experiments': 'std_msgs/msg/String'}
    assert len(states) == 10 and list(states[0].name) == list(NAMES)


def test_a_bag_is_never_written_over(tmp_path):
    """A second bag into the same folder is refused, naming it."""
    write_records(tmp_path / 'bag', NAMES, [a_record('pose 1', stamps(0, 10))])
    with pytest.raises(NatoscError, match='never written over'):
        write_records(tmp_path / 'bag', NAMES, [a_record('pose 1', stamps(0, 10))])


def test_a_bag_without_the_states_topic_is_refused_naming_the_topics_it_has(tmp_path):
    """The topic asked for is named with those the bag has."""
    write_records(tmp_path / 'bag', NAMES, [a_record('pose 1', stamps(0, 10))])
    with pytest.raises(NatoscError, match=r'no /arm/joint_states topic .*/joint_states'):
        read_records(tmp_path / 'bag', NAMES, states_topic='/arm/joint_states')


def test_a_bag_of_other_joints_is_refused_naming_both(tmp_path):
    """States of joints that are not the arm's are refused with both sets of names."""
    write_records(tmp_path / 'bag', NAMES, [a_record('pose 1', stamps(0, 10))])
    with pytest.raises(NatoscError, match=r"not the arm's .*missing \['elbow'\]"):
        read_records(tmp_path / 'bag', ('joint_1', 'elbow'))


def test_a_record_with_a_gap_in_its_states_is_refused_with_the_gap(tmp_path):
    """Ten missing states inside a record are refused, with where and how long."""
    t = np.delete(stamps(0, 100), range(40, 50))
    write_records(tmp_path / 'bag', NAMES, [a_record('pose 1', t)])
    with pytest.raises(NatoscError, match=r'pose 1: the states have a gap of 0.011 s'):
        read_records(tmp_path / 'bag', NAMES)


def test_an_experiment_without_its_stamps_is_refused(tmp_path):
    """An experiment of a foreign bag needs its release and end."""
    write_records(tmp_path / 'bag', NAMES, [a_record('pose 1', stamps(0, 10))])
    with pytest.raises(NatoscError, match='release and end stamps'):
        read_records(tmp_path / 'bag', NAMES, experiments=[{'label': 'swing'}])


def test_a_run_keeps_its_states_and_commands_in_a_bag(run_folder):
    """records/ holds each experiment's states (the traces) and the commands answering them."""
    records = read_records(run_folder / 'records', NAMES)
    log = read_jsonl(run_folder / 'experiments.jsonl')
    assert [r.entry['label'] for r in records] == [e['label'] for e in log]
    for k, record in enumerate(records, 1):
        trace = np.loadtxt(run_folder / 'traces' / f'experiment_{k:03d}.csv', delimiter=',',
                           skiprows=1)
        np.testing.assert_array_equal(record.t, trace[:, 0])
        np.testing.assert_array_equal(record.q, trace[:, 1:3])
        assert record.effort is not None and record.effort.shape == record.q.shape
        # Each command answers a state of the record; the arm applies it over the next step,
        # and reports it with the state that step ends at.
        index = np.searchsorted(record.t, record.command_t)
        assert len(index) >= len(record.t) - 2
        np.testing.assert_array_equal(record.t[index], record.command_t)
        inside = index < len(record.t) - 1
        np.testing.assert_allclose(record.effort[index[inside] + 1], record.commands[inside],
                                   rtol=1e-12, atol=1e-12)


def test_the_offline_refit_gives_the_online_identification(run_folder, tmp_path):
    """identify_offline on a run's folder writes its identified.yaml again (relative 1e-9)."""
    before = folder_contents(run_folder)
    done = identify_offline(run_folder, '--out', tmp_path / 'refit')
    assert done.returncode == 0, done.stderr
    online = yaml.safe_load((run_folder / 'identified.yaml').read_text())
    offline = yaml.safe_load((tmp_path / 'refit' / 'identified.yaml').read_text())
    for name, value in online['base_parameters'].items():
        assert offline['base_parameters'][name] == pytest.approx(value, rel=1e-9, abs=1e-15)
    for joint, link in online['links'].items():
        np.testing.assert_allclose(offline['links'][joint]['com'], link['com'], rtol=1e-9,
                                   atol=1e-15)
    assert offline['plan'] == online['plan']
    assert folder_contents(run_folder) == before


def test_the_validation_record_is_predicted_far_better_by_the_estimate(run_folder):
    """The record the fit never saw: the estimate's replay is 10 times closer than the prior's."""
    log = read_jsonl(run_folder / 'experiments.jsonl')
    assert [entry.get('validation', False) for entry in log] == [False] * 3 + [True]
    validation = yaml.safe_load((run_folder / 'identified.yaml').read_text())['validation']
    assert validation['records'] == 1
    for figure in ('position_rms', 'torque_rms'):
        assert 10.0 * validation['identified'][figure] < validation['prior'][figure], figure


def test_the_validation_record_is_plotted_with_both_predictions(run_folder):
    """plots/ has the validation record with the estimate's and the prior's replays."""
    plot = run_folder / 'plots' / 'experiment_004_validation.png'
    # An axes with lines on it is tens of kB; an empty one a few.
    assert plot.is_file() and plot.stat().st_size > 15000


def record_states_only(path, records):
    """Write a bag as `ros2 bag record /joint_states` would: the states alone, SQLite 3."""
    types = get_typestore(Stores.ROS2_JAZZY)
    state, header = types.types['sensor_msgs/msg/JointState'], types.types['std_msgs/msg/Header']
    stamp = types.types['builtin_interfaces/msg/Time']
    with Writer(path, version=8) as writer:
        connection = writer.add_connection('/joint_states', state.__msgtype__, typestore=types)
        for record in records:
            for t, q, dq, effort in zip(record.t, record.q, record.dq, record.effort):
                ns = round(t * 1e9)
                message = state(header=header(stamp=stamp(sec=ns // 10 ** 9,
                                                          nanosec=ns % 10 ** 9), frame_id=''),
                                name=list(NAMES), position=q, velocity=dq, effort=effort)
                writer.write(connection, ns, types.serialize_cdr(message, state.__msgtype__))


def test_a_bag_from_elsewhere_is_refitted_from_its_experiments_file(run_folder, tmp_path):
    """The states alone, in a bag of ros2 bag record's layout, refit to the run's result."""
    records = read_records(run_folder / 'records', NAMES)
    record_states_only(tmp_path / 'recorded', records)
    (tmp_path / 'experiments.yaml').write_text(yaml.safe_dump(
        [json.loads(json.dumps(r.entry)) for r in records]))
    arm = yaml.safe_load((run_folder / 'run.yaml').read_text())['arm_file']
    done = identify_offline(tmp_path / 'recorded', '--arm', arm, '--experiments',
                            tmp_path / 'experiments.yaml', '--out', tmp_path / 'refit')
    assert done.returncode == 0, done.stderr
    online = yaml.safe_load((run_folder / 'identified.yaml').read_text())
    offline = yaml.safe_load((tmp_path / 'refit' / 'identified.yaml').read_text())
    for name, value in online['base_parameters'].items():
        assert offline['base_parameters'][name] == pytest.approx(value, rel=1e-9, abs=1e-15)


def test_a_foreign_bag_finds_its_arm_and_experiments_in_the_yaml_beside_it(run_folder,
                                                                           tmp_path):
    """experiments.yaml in the bag's folder, naming the arm, is all a foreign bag needs."""
    bag = tmp_path / 'bag'
    shutil.copytree(run_folder / 'records', bag)
    entries = [r.entry for r in read_records(bag, NAMES)]
    arm = yaml.safe_load((run_folder / 'run.yaml').read_text())['arm_file']
    (bag / 'experiments.yaml').write_text(yaml.safe_dump({'arm': arm, 'experiments': entries}))
    done = identify_offline(bag, '--out', tmp_path / 'refit')
    assert done.returncode == 0, done.stderr
    assert (tmp_path / 'refit' / 'identified.yaml').is_file()


def test_a_refit_with_another_arm_is_refused_and_writes_nothing(run_folder, tmp_path):
    """An arm file whose joints are not the run's is refused, naming both; no folder made."""
    done = identify_offline(run_folder, '--arm', 'arm_3dof.yaml', '--out', tmp_path / 'refit')
    assert done.returncode == 1
    assert "records are of arm 'arm_2dof_offaxis' with joints" in done.stderr, done.stderr
    assert not (tmp_path / 'refit').exists()


def test_a_refit_into_its_own_input_is_refused(run_folder):
    """--out inside the run's folder is refused: a refit never writes into its input."""
    done = identify_offline(run_folder, '--out', run_folder / 'refit')
    assert done.returncode == 1 and 'never writes there' in done.stderr, done.stderr
    assert not (run_folder / 'refit').exists()


def test_a_folder_without_records_is_refused_with_what_it_needs(tmp_path):
    """A folder that is neither a run with records nor a bag is refused with the reason."""
    done = identify_offline(tmp_path)
    assert done.returncode == 1 and 'neither a results folder' in done.stderr, done.stderr


def test_identify_offline_runs_as_a_module_too():
    """The module runs with python -m, and its --help describes the refit."""
    done = subprocess.run([sys.executable, '-m', 'natosc_ros.identify_offline', '--help'],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and 'Fit the records' in done.stdout
