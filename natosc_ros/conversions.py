"""
Conversions between ROS messages and numpy arrays; no rclpy, so they are unit tested alone.

Joint states are matched by name, never by position in the message: a real driver may
publish its joints in any order, or more joints than the arm description has.
"""

from typing import Dict, Optional, Sequence, Tuple

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .core.checks import all_finite
from .core.exceptions import CommandError
from .core.stamps import nanoseconds, seconds as stamp_seconds


def to_time(seconds: float) -> Time:
    """
    Convert a time to a ROS stamp.

    :param seconds: Time [s], >= 0.
    :return: The stamp.
    """
    sec, nanosec = stamp_key(seconds)
    return Time(sec=sec, nanosec=nanosec)


def from_time(stamp: Time) -> float:
    """
    Convert a ROS stamp to seconds.

    :param stamp: The stamp.
    :return: Time [s].
    """
    return stamp_seconds(stamp.sec, stamp.nanosec)


def clock_message(seconds: float) -> Clock:
    """
    Build a ``/clock`` message.

    :param seconds: Simulated time [s].
    :return: The message.
    """
    return Clock(clock=to_time(seconds))


def joint_state_message(names: Sequence[str], seconds: float, position: np.ndarray,
                        velocity: np.ndarray, effort: np.ndarray) -> JointState:
    """
    Build a ``JointState``.

    :param names: Joint names, in the order of the arrays.
    :param seconds: Stamp [s] (simulated time on the simulator).
    :param position: Joint positions [rad].
    :param velocity: Joint velocities [rad/s].
    :param effort: Applied joint torques [N.m].
    :return: The message.
    """
    return JointStateWriter(names).write(seconds, position, velocity, effort)


def joint_index(msg_names: Sequence[str], joint_names: Sequence[str]) -> np.ndarray:
    """
    Map the joints of an arm to their places in a ``JointState``.

    :param msg_names: The ``name`` field of a message.
    :param joint_names: The arm's joints, in model order.
    :return: For each arm joint, its index in the message.
    :raises CommandError: If a joint of the arm is not in the message.
    """
    where: Dict[str, int] = {name: i for i, name in enumerate(msg_names)}
    missing = [name for name in joint_names if name not in where]
    if missing:
        raise CommandError(f'joint_states lacks joints {missing} (it has {list(msg_names)})')
    return np.array([where[name] for name in joint_names], dtype=int)


def joint_state_arrays(msg: JointState,
                       index: np.ndarray) -> Tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """
    Read a ``JointState`` into arrays in model order.

    :param msg: The message.
    :param index: From :func:`joint_index` for this message's ``name`` field.
    :return: Stamp [s], positions [rad], velocities [rad/s], efforts [N.m] (zeros where the
        message carries no effort).
    :raises CommandError: If positions or velocities are missing or not finite: every law
        of the controller and every record of the identifier needs the velocities.
    """
    position = np.asarray(msg.position, dtype=float)
    if position.size != len(msg.name):
        raise CommandError(f'joint_states has {len(msg.name)} names but '
                           f'{position.size} positions')
    q = position[index]
    if not all_finite(q):
        raise CommandError(f'joint_states has non-finite positions {q.tolist()}')
    velocity = np.asarray(msg.velocity, dtype=float)
    if velocity.size != len(msg.name):
        # Reading them as zeros would damp nothing and record a motionless arm.
        raise CommandError(f'joint_states has {len(msg.name)} names but {velocity.size} '
                           'velocities: a driver must publish the joint velocities')
    dq = velocity[index]
    if not all_finite(dq):
        raise CommandError(f'joint_states has non-finite velocities {dq.tolist()}')
    effort = np.asarray(msg.effort, dtype=float)
    tau = effort[index] if effort.size == len(msg.name) else np.zeros(index.size)
    return from_time(msg.header.stamp), q, dq, tau


def stamp_key(seconds: float) -> Tuple[int, int]:
    """
    Give the exact (sec, nanosec) of a time, for comparing stamps without rounding.

    :param seconds: Time [s].
    :return: The stamp as integers.
    """
    return divmod(nanoseconds(seconds), 1_000_000_000)


class JointStateReader:
    """Read joint states of one arm, re-matching names only when a message's names change."""

    def __init__(self, joint_names: Sequence[str]):
        """
        Read for these joints.

        :param joint_names: The arm's joints, in model order.
        """
        self.joint_names = tuple(joint_names)
        self._names = None
        self._index = None

    def read(self, msg: JointState) -> Tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """
        Read a message in model order.

        :param msg: The joint state.
        :return: Stamp [s], positions [rad], velocities [rad/s], efforts [N.m].
        :raises CommandError: If the message lacks a joint or has non-finite positions.
        """
        if self._names != msg.name:
            self._index = joint_index(msg.name, self.joint_names)
            self._names = list(msg.name)
        return joint_state_arrays(msg, self._index)


def effort_command_message(effort: np.ndarray,
                           answers: Optional[Time] = None) -> Float64MultiArray:
    """
    Build a JointGroupEffortController command.

    The one dimension of its layout is labelled ``effort@<sec>.<nanosec>`` with the stamp of
    the joint state it answers; ros2_control ignores the layout, the lockstep simulator uses
    it to step exactly once per state.

    :param effort: Joint torques in the controller's joint order [N.m].
    :param answers: Stamp of the joint state the torques were computed from.
    :return: The message.
    """
    return EffortCommandWriter().write(effort, answers)


class JointStateWriter:
    """
    Fill one ``JointState`` for every state an arm's driver publishes.

    The same message each time: rclpy serialises it in ``publish``, and building a new one
    (its header, its stamp, a check of every field) costs more than a 1 kHz loop can spare.
    One writer per publishing thread, or under the publisher's lock.
    """

    def __init__(self, names: Sequence[str]):
        """
        Write for these joints.

        :param names: The joints, in the order of the arrays to write.
        """
        self._msg = JointState(name=list(names))

    def write(self, seconds: float, position: np.ndarray, velocity: np.ndarray,
              effort: np.ndarray) -> JointState:
        """
        Fill the message, as :func:`joint_state_message` builds one.

        :param seconds: Stamp [s].
        :param position: Joint positions [rad].
        :param velocity: Joint velocities [rad/s].
        :param effort: Applied joint torques [N.m].
        :return: The message, valid until the next call.
        """
        msg = self._msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_key(seconds)
        msg.position = position.tolist()
        msg.velocity = velocity.tolist()
        msg.effort = effort.tolist()
        return msg


class EffortCommandWriter:
    """Fill one command for every state a controller answers (see JointStateWriter)."""

    def __init__(self):
        """Write commands; each is labelled with the stamp it answers."""
        self._dim = MultiArrayDimension()
        self._msg = Float64MultiArray()
        self._msg.layout.dim = [self._dim]

    def write(self, effort: np.ndarray, answers: Optional[Time] = None) -> Float64MultiArray:
        """
        Fill the command, as :func:`effort_command_message` builds one.

        :param effort: Joint torques [N.m].
        :param answers: Stamp of the joint state the torques were computed from; None: the
            command does not say.
        :return: The message, valid until the next call.
        """
        msg = self._msg
        msg.data = effort.tolist()
        self._dim.label = ('effort' if answers is None
                           else f'effort@{answers.sec}.{answers.nanosec:09d}')
        self._dim.size = self._dim.stride = len(effort)
        return msg


def command_stamp(msg: Float64MultiArray) -> Optional[Tuple[int, int]]:
    """
    Read which joint state a command answers.

    :param msg: A command.
    :return: (sec, nanosec) of the state, or None if the command does not say.
    """
    if not msg.layout.dim:
        return None
    label = msg.layout.dim[0].label
    if not label.startswith('effort@'):
        return None
    try:
        sec, nanosec = label[7:].split('.')
        return int(sec), int(nanosec)
    except ValueError:
        return None


def effort_command_array(msg: Float64MultiArray, dof: int) -> np.ndarray:
    """
    Read a JointGroupEffortController command.

    :param msg: The message.
    :param dof: Number of joints expected.
    :return: Joint torques [N.m].
    :raises CommandError: On a wrong length or a non-finite entry; the message says which.
    """
    tau = np.asarray(msg.data, dtype=float)
    if tau.size != dof:
        raise CommandError(f'effort command has {tau.size} values, expected {dof}')
    if not all_finite(tau):
        raise CommandError(f'effort command has non-finite values {tau.tolist()}')
    return tau


def step_timing(msg: DiagnosticArray) -> Dict[str, int]:
    """
    Read a realtime sim_node's (or driver's) step counts from a ``/diagnostics`` message.

    :param msg: The message.
    :return: ``steps``, ``late`` and ``missed`` since it started, or nothing if the message
        has no step timing.
    """
    for status in msg.status:
        if status.name.endswith('realtime step timing'):
            values = {v.key: v.value for v in status.values}
            return {key: int(float(values[key])) for key in ('steps', 'late', 'missed')
                    if key in values}
    return {}
