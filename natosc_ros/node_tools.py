"""What every node of the package shares: parameter descriptors and the Jazzy main()."""

import difflib
import sys
import time
from typing import Callable, List, Optional, Sequence

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType
import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
import rclpy.logging
from rclpy.node import Node

from .core import ArmDescription, find_config, NatoscError
from .core.dynamics.interface import load_interface, TorqueInterface

RCLError = rclpy_implementation.RCLError


def describe(text: str, read_only: bool = True, low: Optional[float] = None,
             high: Optional[float] = None) -> ParameterDescriptor:
    """
    Describe a parameter.

    :param text: What it is, with its unit.
    :param read_only: Whether it is fixed after start-up.
    :param low: Smallest value of a double parameter, if it has a range.
    :param high: Largest value of a double parameter.
    :return: The descriptor.
    """
    descriptor = ParameterDescriptor(description=text, read_only=read_only)
    if low is not None:
        descriptor.type = ParameterType.PARAMETER_DOUBLE
        descriptor.floating_point_range = [
            FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    return descriptor


def torque_interface(node: Node, arm: ArmDescription) -> TorqueInterface:
    """
    Build the arm's torque interface from ``command_interface`` and ``vendor_model``.

    :param node: A node that declares both (sim_node, the controller, the identifier).
    :param arm: The arm the interface drives.
    :return: The interface.
    :raises NatoscError: If the vendor model is unreadable, of other joints, or does not
        fit the interface.
    """
    p = node.get_parameter
    return load_interface(p('command_interface').value, p('vendor_model').value, arm,
                          find=find_config)


def quiet_publisher() -> PublisherEventCallbacks:
    """Give a publisher's QoS-event callbacks for a topic of the 1 kHz loop: none."""
    # Each default callback (incompatible QoS, incompatible type) is one more entity in the
    # wait set that rclpy's executor rebuilds on every spin, i.e. on every cycle of the loop.
    return PublisherEventCallbacks(use_default_callbacks=False)


def quiet_subscription() -> SubscriptionEventCallbacks:
    """Give a subscription's QoS-event callbacks for a topic of the 1 kHz loop: none."""
    return SubscriptionEventCallbacks(use_default_callbacks=False)


def warn_unknown_parameters(node: Node) -> List[str]:
    """
    Warn about overrides (``--params-file``, ``-p``) of parameters the node never declared.

    rclpy ignores them silently, so a misspelt name (``model_layot``) would change nothing
    without a word.

    :param node: The node, after it declared all its parameters.
    :return: The unknown names.
    """
    # rclpy keeps the node's overrides only in this attribute; it has no public getter.
    overrides = getattr(node, '_parameter_overrides', {})
    known = list(node.list_parameters([], 0).names)
    unknown = sorted(name for name in overrides if name not in known)
    for name in unknown:
        close = difflib.get_close_matches(name, known, n=3)
        hint = f'; did you mean {", ".join(close)}?' if close else ''
        node.get_logger().warning(f'unknown parameter {name!r} is ignored{hint}')
    return unknown


def run_node(make_node: Callable[[], Node], name: str, args=None) -> int:
    """
    Run a node until interrupted: the Jazzy ``main()`` pattern.

    ``rclpy.init``; construct; ``spin`` until Ctrl-C or an external shutdown; then destroy the
    node and ``try_shutdown``. A node that cannot start (bad arm file, bad parameter) logs
    why, without a traceback.

    :param make_node: Builds the node (after ``rclpy.init``).
    :param name: Logger name for a start-up failure.
    :param args: Command line arguments for rclpy.
    :return: Process exit code: 0, or 1 if the node could not start.
    """
    return run_nodes([make_node], name, args)


def run_nodes(makers: Sequence[Callable[[], Node]], name: str, args=None,
              make_executor: Optional[Callable[[], Executor]] = None,
              connect: Optional[Callable[[Sequence[Node]], None]] = None) -> int:
    """
    Run nodes in this process on one executor until interrupted (the Jazzy pattern).

    :param makers: Build the nodes (after ``rclpy.init``), in order.
    :param name: Logger name for a start-up failure.
    :param args: Command line arguments for rclpy (a parameter file may hold every node's).
    :param make_executor: Builds the executor; default: rclpy's single-threaded one.
    :param connect: Called with the nodes once all are built, before they spin.
    :return: Process exit code: 0, or 1 if a node could not start.
    """
    try:
        rclpy.init(args=args)
    except RCLError as err:
        # A parameter file that does not parse, or a malformed --ros-args.
        print(f'[{name}] cannot start: {str(err).split(", at ")[0]}', file=sys.stderr)
        return 1
    nodes: List[Node] = []
    try:
        for make_node in makers:
            nodes.append(make_node())
        if connect is not None:
            connect(nodes)
        executor = make_executor() if make_executor is not None else SingleThreadedExecutor()
    except (NatoscError, ParameterException) as err:
        # A bad arm file, or a parameter override outside its range or of the wrong type.
        rclpy.logging.get_logger(name).fatal(f'cannot start: {err}')
        _destroy(nodes)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        # Ctrl-C while a node or the executor was still being built (seen: a test's
        # interrupt sent on the first joint state): a clean stop, as during spin. A node
        # destroys itself on a failed setup.
        _destroy(nodes)
        return 0
    try:
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if not _shut_down_soon(nodes[0].context):
            raise
        # Ctrl-C shut the context down while a callback was publishing or taking a message:
        # that callback's error is the shutdown itself, not a fault.
    finally:
        executor.shutdown()
        _destroy(nodes)
    return 0


def _destroy(nodes: Sequence[Node]) -> None:
    for node in reversed(nodes):
        node.destroy_node()
    try:
        rclpy.try_shutdown()
    except RCLError:
        # rclpy's signal handler shuts the context down from its own thread, between
        # try_shutdown's check and its shutdown (seen in CI on a Ctrl-C at start-up): the
        # context is down either way.
        if rclpy.ok():
            raise


def _shut_down_soon(context, wait: float = 1.0) -> bool:
    """Tell whether the context shuts down within ``wait`` [s] (a Ctrl-C in progress)."""
    # rclpy's signal handler shuts the contexts down a moment after the interrupt; an error
    # it caused in a message being taken can surface before that.
    deadline = time.monotonic() + wait
    while rclpy.ok(context=context):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True
