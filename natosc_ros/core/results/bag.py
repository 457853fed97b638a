"""
A run's records as a rosbag2 bag (MCAP storage), written and read without a ROS install.

A bag holds what passed during the records: ``/joint_states`` (``sensor_msgs/JointState``,
stamped with the arm's own stamps), the controller's effort commands
(``std_msgs/Float64MultiArray``) and one ``std_msgs/String`` per experiment on
``/identifier/experiments``: the experiment's log entry as JSON, with its ``release`` and
``end`` stamps [s], which say which states are its record. The storage and the message types
are the standard ones (Foxglove's MCAP reader decodes them); :mod:`rosbags` (pure Python)
writes and reads it.

A bag recorded elsewhere (``ros2 bag record /joint_states``) has no experiments topic: the
experiments, with their release and end stamps, then come from a list of the same entries
(:func:`read_records` takes either).
"""

from dataclasses import dataclass, field
import json
from pathlib import Path
from typing import List, Mapping, Optional, Sequence, Tuple

import numpy as np
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from .files import to_json
from ..exceptions import NatoscError
from ..stamps import nanoseconds, seconds

#: The topics a run's bag holds.
STATES_TOPIC = '/joint_states'
COMMANDS_TOPIC = '/effort_controller/commands'
EXPERIMENTS_TOPIC = '/identifier/experiments'

JOINT_STATE = 'sensor_msgs/msg/JointState'
COMMAND = 'std_msgs/msg/Float64MultiArray'
STRING = 'std_msgs/msg/String'

#: A gap between two states of a record longer than this many of its median intervals is a
#: gap in the states (a recorder that dropped messages), not the arm's clock [-].
GAP_INTERVALS = 5.0

_TYPES = get_typestore(Stores.ROS2_JAZZY)


@dataclass(frozen=True, eq=False)
class BagRecord:
    """
    One experiment's states and commands, as a bag holds them.

    :ivar entry: The experiment's log entry (its law, label, and ``release`` and ``end``
        stamps [s]).
    :ivar t: State stamps [s].
    :ivar q: Joint positions, one row per state [rad].
    :ivar dq: Joint velocities, one row per state [rad/s].
    :ivar effort: Joint torques as the arm reports them [N.m], or None.
    :ivar command_t: Stamps of the commands (of the state each answers) [s].
    :ivar commands: The effort commands, one row per command [N.m].
    """

    entry: dict
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    effort: Optional[np.ndarray] = None
    command_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    commands: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


def _stamp(t: float):
    ns = nanoseconds(t)
    return _TYPES.types['builtin_interfaces/msg/Time'](sec=ns // 1_000_000_000,
                                                       nanosec=ns % 1_000_000_000)


def write_records(path: str | Path, joint_names: Sequence[str],
                  records: Sequence[BagRecord]) -> Path:
    """
    Write records as a rosbag2 bag with MCAP storage.

    :param path: The bag's folder (it must not exist).
    :param joint_names: The arm's joints, in the records' column order.
    :param records: The records, in the order they ran.
    :return: The bag's folder.
    :raises NatoscError: If the folder exists.
    """
    path = Path(path)
    if path.exists():
        raise NatoscError(f'{path} exists: a bag is never written over')
    types = _TYPES.types
    state_type, header_type = types[JOINT_STATE], types['std_msgs/msg/Header']
    array_type, layout_type = types[COMMAND], types['std_msgs/msg/MultiArrayLayout']
    dim_type, string_type = types['std_msgs/msg/MultiArrayDimension'], types[STRING]
    names = list(joint_names)
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        states = writer.add_connection(STATES_TOPIC, JOINT_STATE, typestore=_TYPES)
        commands = writer.add_connection(COMMANDS_TOPIC, COMMAND, typestore=_TYPES)
        experiments = writer.add_connection(EXPERIMENTS_TOPIC, STRING, typestore=_TYPES)
        empty = np.zeros(0)
        for record in records:
            for k, t in enumerate(record.t):
                effort = record.effort[k] if record.effort is not None else empty
                message = state_type(
                    header=header_type(stamp=_stamp(t), frame_id=''), name=names,
                    position=np.asarray(record.q[k], dtype=float),
                    velocity=np.asarray(record.dq[k], dtype=float),
                    effort=np.asarray(effort, dtype=float))
                writer.write(states, nanoseconds(t),
                             _TYPES.serialize_cdr(message, JOINT_STATE))
            for t, values in zip(record.command_t, record.commands):
                ns = nanoseconds(t)
                # The label says which state the command answers, as the controller's does.
                label = f'effort@{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}'
                message = array_type(
                    layout=layout_type(dim=[dim_type(label=label, size=len(values),
                                                     stride=len(values))], data_offset=0),
                    data=np.asarray(values, dtype=float))
                writer.write(commands, ns, _TYPES.serialize_cdr(message, COMMAND))
            text = to_json(record.entry)
            writer.write(experiments, nanoseconds(record.entry['end']),
                         _TYPES.serialize_cdr(string_type(data=text), STRING))
    except BaseException:
        writer.close()
        raise
    writer.close()
    return path


def _joint_order(names: Sequence[str], joint_names: Sequence[str], topic: str) -> np.ndarray:
    index = {name: k for k, name in enumerate(names)}
    missing = [name for name in joint_names if name not in index]
    if missing:
        raise NatoscError(f"{topic} has joints {list(names)}, not the arm's "
                          f'{list(joint_names)} (missing {missing})')
    return np.array([index[name] for name in joint_names])


def _states(reader: Reader, topic: str, joint_names: Sequence[str]
            ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    connections = [c for c in reader.connections if c.topic == topic]
    if not connections:
        raise NatoscError(f'the bag has no {topic} topic (it has '
                          f'{sorted({c.topic for c in reader.connections})})')
    if any(c.msgtype != JOINT_STATE for c in connections):
        raise NatoscError(f'{topic} is not a {JOINT_STATE} topic')
    t, q, dq, effort = [], [], [], []
    orders = {}
    for connection, _, raw in reader.messages(connections=connections):
        message = _TYPES.deserialize_cdr(raw, connection.msgtype)
        names = tuple(message.name)
        if names not in orders:
            orders[names] = _joint_order(names, joint_names, topic)
        order = orders[names]
        if len(message.position) != len(message.name) or \
                len(message.velocity) != len(message.name):
            stamp = seconds(message.header.stamp.sec, message.header.stamp.nanosec)
            raise NatoscError(f'a state on {topic} at {stamp:.6f} s '
                              'has no position or velocity for every joint')
        t.append(seconds(message.header.stamp.sec, message.header.stamp.nanosec))
        q.append(message.position[order])
        dq.append(message.velocity[order])
        effort.append(message.effort[order] if len(message.effort) == len(message.name)
                      else None)
    if not t:
        raise NatoscError(f'{topic} has no states')
    order = np.argsort(np.array(t), kind='stable')
    n = len(joint_names)
    # A state without efforts has NaN ones: a record whose states all report them keeps them.
    efforts = np.array([np.full(n, np.nan) if e is None else e for e in effort])
    return np.array(t)[order], np.array(q)[order], np.array(dq)[order], efforts[order]


def _commands(reader: Reader, topic: str) -> Tuple[np.ndarray, np.ndarray]:
    connections = [c for c in reader.connections if c.topic == topic and c.msgtype == COMMAND]
    if not connections:
        # Not reader.messages(connections=[]): no connections reads every topic.
        return np.zeros(0), np.zeros((0, 0))
    t, values = [], []
    for connection, stamp, raw in reader.messages(connections=connections):
        message = _TYPES.deserialize_cdr(raw, connection.msgtype)
        t.append(seconds(*divmod(stamp, 1_000_000_000)))
        values.append(np.array(message.data, dtype=float))
    if not t or len({len(v) for v in values}) != 1:
        return np.zeros(0), np.zeros((0, 0))
    return np.array(t), np.array(values)


def _experiments(reader: Reader, topic: str) -> List[dict]:
    connections = [c for c in reader.connections if c.topic == topic and c.msgtype == STRING]
    if not connections:
        raise NatoscError(f'the bag has no {topic} topic: give the experiments, each with its '
                          'release and end stamps')
    entries = []
    for connection, _, raw in reader.messages(connections=connections):
        try:
            entries.append(json.loads(_TYPES.deserialize_cdr(raw, connection.msgtype).data))
        except ValueError as err:
            raise NatoscError(f'an entry on {topic} is not JSON: {err}') from None
    return entries


def _check_gaps(label: str, t: np.ndarray) -> None:
    steps = np.diff(t)
    median = float(np.median(steps))
    worst = int(np.argmax(steps))
    if steps[worst] > GAP_INTERVALS * median:
        raise NatoscError(f'{label}: the states have a gap of {steps[worst]:.4g} s at '
                          f'{t[worst]:.6f} s ({steps[worst] / median:.0f} of their '
                          f'{median:.4g} s intervals): a record must have every state')


def read_records(path: str | Path, joint_names: Sequence[str],
                 experiments: Optional[Sequence[Mapping]] = None,
                 states_topic: str = STATES_TOPIC,
                 commands_topic: str = COMMANDS_TOPIC) -> List[BagRecord]:
    """
    Read a bag's records: the states of each experiment, from its release to its end.

    :param path: The bag's folder (a rosbag2 bag, MCAP or SQLite 3 storage).
    :param joint_names: The arm's joints; the states' columns come in this order.
    :param experiments: The experiments' entries, each with ``release`` and ``end`` stamps
        [s]; None: the bag's own ``/identifier/experiments``.
    :param states_topic: The joint states' topic.
    :param commands_topic: The effort commands' topic (a bag without it has none).
    :return: One record per experiment, in the entries' order.
    :raises NatoscError: If the bag cannot be read, lacks a topic, has other joints than the
        arm's, or a record has fewer than 3 states or a gap in them.
    """
    path = Path(path)
    if not (path / 'metadata.yaml').is_file():
        raise NatoscError(f'{path} is not a rosbag2 bag (no metadata.yaml)')
    try:
        with Reader(path) as reader:
            entries = list(experiments) if experiments is not None else \
                _experiments(reader, EXPERIMENTS_TOPIC)
            t, q, dq, effort = _states(reader, states_topic, joint_names)
            command_t, commands = _commands(reader, commands_topic)
    except NatoscError:
        raise
    except Exception as err:  # noqa: B902 (rosbags raises its own kinds for a broken bag)
        raise NatoscError(f'{path}: cannot read the bag: {err}') from None
    if not entries:
        raise NatoscError(f'{path}: no experiment to read')
    records = []
    for entry in entries:
        label = str(entry.get('label', 'experiment'))
        try:
            release, end = float(entry['release']), float(entry['end'])
        except (KeyError, TypeError, ValueError):
            raise NatoscError(f'{label}: an experiment needs its release and end stamps '
                              '[s]') from None
        # To the nanosecond: the stamps are the states' own.
        inside = (t >= release - 5e-10) & (t <= end + 5e-10)
        if inside.sum() < 3:
            raise NatoscError(f'{label}: {int(inside.sum())} states on {states_topic} between '
                              f'its release {release:.6f} s and end {end:.6f} s; a record '
                              'needs 3 or more')
        _check_gaps(label, t[inside])
        answered = (command_t >= release - 5e-10) & (command_t <= end + 5e-10)
        reported = effort[inside]
        records.append(BagRecord(
            entry=dict(entry), t=t[inside], q=q[inside], dq=dq[inside],
            effort=reported if np.all(np.isfinite(reported)) else None,
            command_t=command_t[answered],
            commands=commands[answered] if len(commands) else np.zeros((0, 0))))
    return records
