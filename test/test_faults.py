"""
Faults and bad input: nothing crashes silently, nothing is lost, the arm stays safe.

Run alone with ``pytest -m faults``.
"""

import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
from natosc_ros.controller import ControllerNode
from natosc_ros.conversions import command_stamp, from_time, joint_state_message
from natosc_ros.core import arm_from_dict, ArmFileError, load_arm, NatoscError
from natosc_ros.core.results.files import read_jsonl
from natosc_ros.recorder import StateRecorder
import numpy as np
import pytest
import rclpy.logging
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from sim_node.node import SimulatorNode
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
import yaml

pytestmark = pytest.mark.faults

BIN = Path(sys.executable).parent
TOP_KEYS = ['name', 'time_step', 'gravity', 'links', 'urdf', 'effort_limits', 'colour']
LINK_KEYS = ['name', 'joint', 'length', 'mass', 'com', 'inertia', 'effort_limit', 'size']
SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-3, 3),
    st.floats(allow_nan=True, allow_infinity=True, width=32), st.text(max_size=4))
VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=4))
LINKS = st.lists(st.dictionaries(st.sampled_from(LINK_KEYS), VALUES, max_size=8), max_size=3)
ARMS = st.dictionaries(st.sampled_from(TOP_KEYS), st.one_of(VALUES, LINKS), max_size=6)
GOOD_LINK = st.fixed_dictionaries({
    'length': st.floats(0.05, 1.0), 'mass': st.floats(0.1, 5.0),
    'effort_limit': st.floats(1.0, 50.0)})


@settings(max_examples=400, deadline=None)
@given(ARMS)
def test_any_arm_mapping_loads_or_is_refused_naming_the_key(data):
    """Whatever the YAML holds, the arm loads or an ArmFileError names the file and key."""
    try:
        arm = arm_from_dict(data, source='fuzz.yaml')
    except ArmFileError as err:
        assert str(err).startswith('fuzz.yaml: ')
        assert err.key or 'exactly one of' in err.problem or 'mapping' in err.problem
        return
    assert arm.dof >= 1 and np.all(np.isfinite(arm.effort_limits))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=200))
def test_any_file_text_loads_or_is_refused(tmp_path_factory, text):
    """Any text in an arm file loads or is refused with an ArmFileError, never a traceback."""
    path = tmp_path_factory.mktemp('arm') / 'arm.yaml'
    path.write_text(text)
    try:
        load_arm(path)
    except ArmFileError as err:
        assert str(err).startswith(str(path))


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.lists(GOOD_LINK, min_size=1, max_size=3), st.booleans())
def test_sim_node_starts_or_refuses_every_generated_arm(ros, tmp_path, links, negative):
    """A node given a generated arm file starts, or refuses it with a NatoscError."""
    if negative:
        links = [dict(links[0], mass=-links[0]['mass'])] + links[1:]
    path = tmp_path / 'generated.yaml'
    path.write_text(yaml.safe_dump({'links': links}))
    try:
        node = SimulatorNode(context=ros.context,
                             parameter_overrides=[Parameter('arm', value=str(path))])
    except NatoscError as err:
        assert negative and 'links[0].mass' in str(err)
        return
    assert not negative and node.arm.dof == len(links)
    node.destroy_node()


@pytest.mark.parametrize('script', ['sim_node', 'controller', 'identifier'])
@pytest.mark.parametrize('content, expected', [
    (None, 'Error opening YAML file'),
    ('{name}: [\n', "Couldn't parse params file"),
    ('{name}:\n  ros__parameters:\n    {key}: -5.0\n', 'out of range'),
])
def test_bad_parameter_file_stops_with_the_reason_and_no_traceback(tmp_path, script, content,
                                                                   expected):
    """A missing or malformed parameter file, or a value out of range: exit 1, one reason."""
    node = {'sim_node': 'sim', 'controller': 'controller', 'identifier': 'identifier'}[script]
    key = {'sim_node': 'watchdog_period', 'controller': 'kp', 'identifier': 'kp'}[script]
    path = tmp_path / 'params.yaml'
    if content is not None:
        path.write_text(content.format(name=node, key=key))
    result = subprocess.run([str(BIN / script), '--ros-args', '--params-file', str(path)],
                            env=dict(os.environ), capture_output=True, text=True, timeout=60)
    output = result.stdout + result.stderr
    assert result.returncode == 1 and expected in output and 'Traceback' not in output


def test_command_storm_never_applies_more_than_the_limit(ros):
    """A storm of absurd and malformed commands: every applied effort is within the limit."""
    sim = ros.add(SimulatorNode(context=ros.context, parameter_overrides=[
        Parameter('arm', value='arm_2dof.yaml'), Parameter('watchdog_period', value=0.05)]))
    helper = ros.node('storm')
    states = []
    helper.create_subscription(JointState, '/joint_states', states.append, 1000)
    publisher = helper.create_publisher(Float64MultiArray, '/effort_controller/commands', 1000)
    assert ros.spin_until(lambda: publisher.get_subscription_count() > 0 and states)
    rng = np.random.default_rng(0)
    choices = [[1e300, -1e300], [math.nan, 0.0], [math.inf, 1.0], [1.0], [1.0, 2.0, 3.0],
               [-5e3, 5e3], [0.0, -math.inf]]
    for k in range(3000):
        values = choices[k % len(choices)] if k % 3 else list(rng.normal(0.0, 1e4, 2))
        publisher.publish(Float64MultiArray(data=[float(v) for v in values]))
        if k % 50 == 0:
            ros.executor.spin_once(timeout_sec=0.0)
    ros.spin_for(1.0)
    efforts = np.array([s.effort for s in states])
    # The subscription keeps the last 10 commands: most of a burst is dropped, as it should.
    assert len(states) > 10
    assert np.all(np.abs(efforts) <= np.array(sim.arm.effort_limits))
    assert sim.rejected_commands > 0
    last = from_time(states[-1].header.stamp)
    publisher.publish(Float64MultiArray(data=[0.0, 0.0]))
    assert ros.spin_until(lambda: from_time(states[-1].header.stamp) > last)


def test_joint_states_with_other_joints_get_no_command(ros):
    """States that lack the arm's joints are refused (logged) and not answered."""
    ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        Parameter('arm', value='arm_2dof.yaml'), Parameter('mode', value='gravity')]))
    helper = ros.node('driver')
    commands = []
    helper.create_subscription(Float64MultiArray, '/effort_controller/commands',
                               commands.append, 10)
    publisher = helper.create_publisher(JointState, '/joint_states', 10)
    assert ros.spin_until(lambda: publisher.get_subscription_count() > 0)
    foreign = JointState(name=['shoulder', 'elbow'], position=[0.1, 0.2], velocity=[0.0, 0.0])
    foreign.header.stamp.sec = 1
    publisher.publish(foreign)
    ours = JointState(name=['joint_2', 'joint_1'], position=[0.2, 0.1], velocity=[0.0, 0.0])
    ours.header.stamp.sec = 2
    publisher.publish(ours)
    # Commands come in order: an answer to the foreign state would arrive before ours.
    assert ros.spin_until(lambda: commands)
    assert [command_stamp(c) for c in commands] == [(2, 0)]


@pytest.mark.parametrize('mode', ['gravity', 'proportional', 'tracking'])
def test_fall_is_caught_and_held_in_every_mode(ros, mode):
    """A 10 % under-compensated arm is caught within a bounded excursion and held still."""
    overrides = [Parameter('arm', value='arm_2dof.yaml')]
    controller = ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        *overrides, Parameter('mode', value=mode), Parameter('kp', value=0.2),
        Parameter('kv', value=0.1), Parameter('gravity_factors', value=[0.9, 0.9]),
        Parameter('fall_limit', value=0.4)]))
    ros.add(SimulatorNode(context=ros.context, parameter_overrides=overrides))
    helper = ros.node('watch')
    states, events = [], []
    helper.create_subscription(JointState, '/joint_states', states.append, 1000)
    helper.create_subscription(String, '/controller/events',
                               lambda m: events.append(json.loads(m.data)), 10)
    assert ros.spin_until(lambda: len(states) > 1500, 120.0)
    assert controller.get_parameter('mode').value == 'hold'
    assert [e['mode'] for e in events if e['event'] == 'fall'] == [mode]
    q = np.array([s.position for s in states])
    assert np.max(np.abs(q)) < 0.4 + 0.15
    assert np.max(np.abs(states[-1].velocity)) < 1e-3


# --- processes killed mid-run ---------------------------------------------------------------

class Processes:
    """sim_node, controller and identifier as real processes, restartable one by one."""

    def __init__(self, tmp_path):
        self.env = dict(os.environ, PATH=f'{BIN}{os.pathsep}{os.environ["PATH"]}')
        self.tmp_path = tmp_path
        self.running = {}
        self.logs = {}

    def start(self, name):
        args = {'sim_node': [],
                'controller': ['-p', 'mode:=hold'],
                # The paper's gravity search, short: 1.02 down to the first fall in 5 s records.
                'identifier': ['-p', 'strategy:=paper', '-p', 'gravity_updates:=500',
                               '-p', 'gravity_start:=1.02',
                               # Twice the simulator's 2 s re-send period: a state lost
                               # while a restarted node is matched is not a dead arm.
                               '-p', 'settle_updates:=100', '-p', 'state_timeout:=4.0',
                               '-p', f'results_dir:={self.tmp_path}']}[name]
        log = open(self.tmp_path / f'{name}.log', 'a')
        self.running[name] = subprocess.Popen(
            [str(BIN / name), '--ros-args', '-p', 'arm:=arm_1dof.yaml', *args],
            env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def kill(self, name, sig=signal.SIGKILL):
        process = self.running.pop(name)
        os.killpg(process.pid, sig)
        process.wait(timeout=20)
        return process.returncode

    def close(self):
        for name in list(self.running):
            self.kill(name, signal.SIGINT)

    def explain(self, message, lines=30):
        """Add each process's last log lines to a failed call's message, to see why."""
        tails = [message]
        for log in sorted(self.tmp_path.glob('*.log')):
            tails += [f'--- {log.name}', *log.read_text().splitlines()[-lines:]]
        return '\n'.join(tails)


@pytest.fixture
def processes(tmp_path):
    """Start the three processes; stop whatever still runs at the end."""
    rig = Processes(tmp_path)
    for name in ('sim_node', 'controller', 'identifier'):
        rig.start(name)
    yield rig
    rig.close()


class Client:
    """The test's node: experiment messages and Trigger calls to the identifier."""

    def __init__(self, ros):
        self.ros = ros
        self.node = ros.node('fault_client')
        self.messages = []
        self.node.create_subscription(String, '/identifier/experiments',
                                      lambda m: self.messages.append(json.loads(m.data)), 100)
        self.identify = self.node.create_client(Trigger, '/identifier/identify_gravity')

    def start(self):
        assert self.identify.wait_for_service(timeout_sec=30.0)
        return self.identify.call_async(Trigger.Request())

    def finish(self, future, timeout=180.0):
        assert self.ros.spin_until(future.done, timeout)
        return future.result()


def folder_of(message):
    return Path(message.rsplit(' in ', 1)[-1])


def test_identifier_killed_mid_stage_leaves_whole_lines_and_restarts_cleanly(
        ros, processes, tmp_path):
    """SIGKILL of the identifier mid-stage: every logged experiment is whole; a new one runs."""
    client = Client(ros)
    client.start()
    assert ros.spin_until(lambda: len(client.messages) >= 2, 120.0)
    processes.kill('identifier')
    folders = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert len(folders) == 1
    log = folders[0] / 'experiments.jsonl'
    records = read_jsonl(log)
    assert len(records) >= 2 and len(log.read_text().splitlines()) == len(records)
    processes.start('identifier')
    # The killed identifier stays discoverable for a while and takes requests into the void:
    # wait until the new one answers a quick call before starting a stage.
    probe = client.node.create_client(Trigger, '/identifier/abort')
    for _ in range(30):
        future = probe.call_async(Trigger.Request())
        if ros.spin_until(future.done, 2.0):
            break
    assert future.done(), 'the restarted identifier does not answer'
    response = client.finish(client.start())
    assert response.success, processes.explain(response.message)
    assert folder_of(response.message) != folders[0]


def test_a_resent_state_is_not_the_arm_moving_on():
    """The state lockstep re-sends while no command comes does not hide a dead controller."""
    recorder = StateRecorder(['joint_1'], rclpy.logging.get_logger('test_faults'))

    def state(stamp):
        return joint_state_message(['joint_1'], stamp, np.zeros(1), np.zeros(1), np.zeros(1))

    recorder.on_joint_state(state(1.0))
    first = recorder.last_state_wall
    time.sleep(0.01)
    recorder.on_joint_state(state(1.0))
    assert recorder.last_state_wall == first
    recorder.on_joint_state(state(1.001))
    assert recorder.last_state_wall > first


def guard_event(stamp, mode='proportional'):
    """Give the controller's event of a velocity trip at a stamp [s]."""
    return String(data=json.dumps({
        'event': 'fall', 'stamp': stamp, 'joint': 'joint_1', 'mode': mode,
        'velocity': 2.1, 'velocity_guard': 1.9,
        'cause': 'joint_1 at 2.100 rad/s is faster than the velocity guard 1.9 rad/s'}))


def released_recorder(release):
    """Give a recorder whose release took effect at a stamp [s], recording from it."""
    recorder = StateRecorder(['joint_1'], rclpy.logging.get_logger('test_faults'))
    recorder.expect_release('proportional')
    recorder.on_controller_event(String(data=json.dumps({
        'event': 'configured', 'stamp': release, 'mode': 'proportional'})))
    recorder.start(1.0, np.ones(1, dtype=bool), np.zeros(1), 1.0)
    return recorder


def bar_state(stamp):
    """Give a joint state of a 1-DOF arm at a stamp [s]."""
    return joint_state_message(['joint_1'], stamp, np.zeros(1), np.zeros(1), np.zeros(1))


def test_a_velocity_trip_ends_the_record_at_its_state_once_that_state_has_come():
    """The event before its states: the record waits for them, ends at the trip, says why."""
    recorder = released_recorder(5.0)
    ended = recorder.wait(math.inf)
    recorder.on_joint_state(bar_state(5.001))
    recorder.on_controller_event(guard_event(5.003))
    assert not ended.done()
    for stamp in (5.002, 5.003, 5.004):
        recorder.on_joint_state(bar_state(stamp))
    assert ended.done() and ended.result() is None and recorder.fell
    assert [s[0] for s in recorder.stop()] == [5.001, 5.002, 5.003]
    assert 'faster than the velocity guard' in recorder.fall_cause


def test_a_trip_from_before_the_release_leaves_the_record_alone():
    """A late event of the law before this release: the release replaced the guard's hold."""
    recorder = released_recorder(5.0)
    ended = recorder.wait(math.inf)
    recorder.on_joint_state(bar_state(5.001))
    recorder.on_controller_event(guard_event(4.5))
    recorder.on_joint_state(bar_state(5.002))
    assert not ended.done() and not recorder.fell


def test_a_second_arm_on_the_topic_ends_the_record_with_the_reason():
    """States whose clock goes back during a record (two publishers) end it, saying so."""
    recorder = StateRecorder(['joint_1'], rclpy.logging.get_logger('test_faults'))

    def state(stamp):
        return joint_state_message(['joint_1'], stamp, np.zeros(1), np.zeros(1), np.zeros(1))

    recorder.on_joint_state(state(5.0))
    recorder.start(1.0, np.ones(1, dtype=bool), np.zeros(1), 1.0, first=5.0)
    ended = recorder.wait(math.inf)
    recorder.on_joint_state(state(5.001))
    assert not ended.done()
    recorder.on_joint_state(state(2.0))
    assert ended.done() and 'second publisher of /joint_states' in ended.result()


def test_a_record_ends_once_stiction_holds_the_arm():
    """A swing that stops ends its record within 0.1 s, every state up to then kept."""
    recorder = StateRecorder(['joint_1'], rclpy.logging.get_logger('test_faults'))

    def state(k):
        # A 2 Hz swing for 0.5 s, then the joint stuck where it stopped (encoder noise only).
        t = 0.001 * k
        q = 0.1 * np.cos(4.0 * np.pi * min(t, 0.5)) + (1e-4 if k % 2 else 0.0)
        return joint_state_message(['joint_1'], t, np.array([q]), np.zeros(1), np.zeros(1))

    recorder.on_joint_state(state(0))
    recorder.start(3.0, np.ones(1, dtype=bool), np.zeros(1), 1.0, first=0.0, still=1e-3)
    ended = recorder.wait(math.inf)
    k = 0
    while not ended.done() and k < 3000:
        k += 1
        recorder.on_joint_state(state(k))
    trace = recorder.stop()
    assert ended.result() is None and recorder.stopped_early and not recorder.fell
    # Stuck at 0.5 s (its last 10 ms of swing moved it less than 1e-3 rad already): the
    # record ends within a 0.1 s window after, looked at every 10 states.
    assert 0.5 < trace[-1][0] <= 0.611
    assert len(trace) == k + 1


@pytest.mark.parametrize('victim', ['sim_node', 'controller'])
def test_a_node_killed_mid_stage_fails_the_stage_clearly_and_keeps_the_results(
        ros, processes, victim):
    """Kill the arm or the controller mid-stage: a clear failure, results kept; restart works."""
    client = Client(ros)
    running = client.start()
    assert ros.spin_until(lambda: len(client.messages) >= 1, 120.0)
    processes.kill(victim)
    response = client.finish(running, 120.0)
    assert not response.success
    assert 'no joint states' in response.message or 'did not answer' in response.message \
        or 'is not there' in response.message
    folder = folder_of(response.message)
    assert len(read_jsonl(folder / 'experiments.jsonl')) >= 1
    processes.start(victim)
    response = client.finish(client.start())
    assert response.success, processes.explain(response.message)
