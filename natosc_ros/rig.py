"""
Start sim_node, controller and identifier as processes and call their services (scripts).

Separate processes, not composition: it is how they run against a real arm (the driver
replaces sim_node) and a slow identifier (analysis, plots) then never stalls the loop. Each
rig's nodes run on a ROS domain of their own (:func:`claim_domain`), so that two runs on one
machine never call each other's nodes.
"""

import fcntl
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import time
from typing import Callable, Dict, IO, List, Optional, Sequence

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from .core import NatoscError


class RigError(NatoscError, RuntimeError):
    """A node of the rig exited, or a service did not come up or answer in time."""


BIN = os.path.dirname(sys.executable)
#: The lock file a run holds for its ROS domain, by domain id.
DOMAIN_LOCK = '/tmp/natosc_ros_domain_{}.lock'
#: The domains this process holds, with their open lock files.
_HELD: Dict[int, IO] = {}
#: The node names of a run: another run's on the same domain would answer its calls.
RUN_NODES = ('sim', 'controller', 'identifier')


def claim_domain(domain: Optional[int] = None) -> int:
    """
    Take a ROS domain that no other run or test session on this machine holds.

    The claim is a lock on a file per domain (:data:`DOMAIN_LOCK`), held until
    :func:`release_domain` or the process ends.

    :param domain: The domain wanted; None: any free one in 1-232.
    :return: The domain id, held by this process.
    :raises NatoscError: If the domain wanted is held by another process, or none is free.
    """
    if domain is not None and domain in _HELD:
        return domain
    ids = [domain] if domain is not None else list(range(1, 233))
    random.Random(os.getpid()).shuffle(ids)
    for candidate in ids:
        handle = open(DOMAIN_LOCK.format(candidate), 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _HELD[candidate] = handle
        return candidate
    if domain is not None:
        raise NatoscError(
            f'ROS_DOMAIN_ID {domain} is in use by another natosc_ros run on this machine '
            f'({DOMAIN_LOCK.format(domain)} is locked): stop that run, or unset ROS_DOMAIN_ID '
            'to run on a free domain')
    raise NatoscError('no free ROS_DOMAIN_ID in 1-232 on this machine')


def release_domain(domain: int) -> None:
    """
    Give a claimed domain back.

    :param domain: A domain :func:`claim_domain` gave.
    """
    handle = _HELD.pop(domain, None)
    if handle is not None:
        handle.close()


class Rig:
    """sim_node, controller and identifier processes, and a client node in this one."""

    def __init__(self, arm: str, identifier_args: List[str], log_level: str = 'info',
                 truth: str = '', sim_args: Sequence[str] = (), combined: bool = False,
                 controller_args: Sequence[str] = ()):
        """
        Start the processes.

        :param arm: Arm file of the controller and the identifier (the prior).
        :param identifier_args: Extra ROS arguments of the identifier.
        :param log_level: The identifier's log level.
        :param truth: Arm file sim_node simulates; default: ``arm``.
        :param sim_args: Extra ROS arguments of sim_node (``-p name:=value``,
            ``--params-file``).
        :param combined: sim_node and the controller as one process (``sim_with_controller``:
            in ``realtime`` the controller answers in the arm's own cycle).
        :param controller_args: Extra ROS arguments of the controller.
        :raises NatoscError: If the domain in ``ROS_DOMAIN_ID`` is another run's, or has
            nodes of a run's names on it.
        """
        os.environ['PATH'] = f'{BIN}{os.pathsep}{os.environ["PATH"]}'
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.processes = []
        wanted = os.environ.get('ROS_DOMAIN_ID')
        # A domain this process already holds (a test session's) is known to be ours.
        foreign = bool(wanted) and int(wanted) not in _HELD
        self._domain = claim_domain(int(wanted) if wanted else None)
        self._claimed = not wanted
        os.environ['ROS_DOMAIN_ID'] = str(self._domain)
        # The script's own arguments are not ROS arguments (a --sim-param engine:=mujoco would
        # read as an old-style remap rule).
        rclpy.init(args=[])
        self.node = Node('natosc_script')
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        if foreign:
            self._refuse_other_runs()
        prior = ['-p', f'arm:={arm}']
        sim = [*sim_args, '-p', f'arm:={truth or arm}']
        controller = [*controller_args, *prior, '-p', 'mode:=hold']
        if combined:
            # One process, two nodes: each -p names its node.
            arm_side = [('sim_with_controller', [*_for_node('sim', sim),
                                                 *_for_node('controller', controller)])]
        else:
            arm_side = [('sim_node', sim), ('controller', controller)]
        for name, extra in (*[(n, e + ['--log-level', 'warn']) for n, e in arm_side],
                            ('identifier', prior + identifier_args
                             + ['--log-level', log_level])):
            self.processes.append(subprocess.Popen(
                [os.path.join(BIN, name), '--ros-args', *extra], start_new_session=True))

    def _refuse_other_runs(self) -> None:
        # Nodes started by hand on the user's domain are not locked: look for them.
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.1)
        found = sorted(set(RUN_NODES) & set(self.node.get_node_names()))
        if found:
            self.close()
            raise NatoscError(
                f'ROS_DOMAIN_ID {self._domain} already has {", ".join("/" + n for n in found)}:'
                " another run would answer this one's calls; stop it, or unset "
                'ROS_DOMAIN_ID to run on a free domain')

    def watch(self, topic: str, callback: Callable[[str], None]) -> None:
        """
        Hand each message of a ``std_msgs/String`` topic to a callback while a call waits.

        :param topic: The topic (e.g. ``/identifier/progress``).
        :param callback: Gets each message's text.
        """
        self.listen(String, topic, lambda msg: callback(msg.data))

    def listen(self, msg_type, topic: str, callback: Callable) -> None:
        """
        Hand each message of a topic to a callback while a call waits.

        :param msg_type: The message type (e.g. ``diagnostic_msgs.msg.DiagnosticArray``).
        :param topic: The topic (e.g. ``/diagnostics``).
        :param callback: Gets each message.
        """
        self.node.create_subscription(msg_type, topic, callback, 10)

    def call(self, service: str, timeout: float = 7200.0) -> Trigger.Response:
        """Call a Trigger service and wait for its answer, spinning this process's node."""
        client = self.node.create_client(Trigger, service)
        deadline = time.monotonic() + 60.0
        while not client.service_is_ready():
            self._check_alive()
            if time.monotonic() > deadline:
                raise RigError(f'{service} did not come up in 60 s')
            self.executor.spin_once(timeout_sec=0.1)
        future = client.call_async(Trigger.Request())
        deadline = time.monotonic() + timeout
        while not future.done():
            self._check_alive()
            if time.monotonic() > deadline:
                raise RigError(f'{service} did not answer in {timeout} s')
            self.executor.spin_once(timeout_sec=0.1)
        return future.result()

    def _check_alive(self) -> None:
        for process in self.processes:
            if process.poll() is not None:
                raise RigError(f'{Path(process.args[0]).name} exited with {process.returncode} '
                               'before the call was answered (its log is above)')

    def close(self) -> None:
        """Stop the processes (SIGINT to each process group) and this node."""
        for process in self.processes:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGINT)
        for process in self.processes:
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()
        if self._claimed:
            release_domain(self._domain)
            os.environ.pop('ROS_DOMAIN_ID', None)


def _for_node(node: str, args: Sequence[str]) -> List[str]:
    """Address each ``-p name:=value`` of a node's arguments to that node by name."""
    out, pending = [], False
    for arg in args:
        out.append(f'{node}:{arg}' if pending else arg)
        pending = arg == '-p'
    return out
