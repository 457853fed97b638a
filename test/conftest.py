"""
Shared fixtures: a free ROS domain per test session, a Context per test, nodes torn down.

DESIGN.md section 8: isolate with ROS_DOMAIN_ID and localhost discovery, give every test its
own Context, and destroy every node explicitly (a stale service stays discoverable otherwise).
"""

import os
import time
from typing import Callable, List

from natosc_ros.rig import claim_domain
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node


def pytest_configure(config):
    """Choose the session's domain before any test (and any subprocess) starts rclpy."""
    # Each pytest-xdist worker is a session of its own: it inherits the controller's
    # environment, so it claims a domain of its own rather than share one with its peers.
    if 'NATOSC_TEST_DOMAIN' not in os.environ or 'PYTEST_XDIST_WORKER' in os.environ:
        os.environ['NATOSC_TEST_DOMAIN'] = str(claim_domain())
    os.environ['ROS_DOMAIN_ID'] = os.environ['NATOSC_TEST_DOMAIN']
    if 'PYTEST_XDIST_WORKER' in os.environ:
        # Every core runs a test already: fits and plans stay in their own process.
        os.environ.setdefault('NATOSC_WORKERS', '1')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    config.addinivalue_line('markers', 'linter: the ament linters')


class RosHarness:
    """An executor and the nodes of one test, all destroyed at the end."""

    def __init__(self, context: Context):
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes: List[Node] = []

    def add(self, node: Node) -> Node:
        """Spin a node in this test's executor and destroy it at teardown."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, name: str, **kwargs) -> Node:
        """Create a plain helper node in this test's context."""
        return self.add(Node(name, context=self.context, **kwargs))

    def spin_until(self, done: Callable[[], bool], timeout: float = 10.0) -> bool:
        """Spin until ``done()`` is true or the timeout [s] passes; say which."""
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                return False
            # spin_once in a loop, not spin_until_future_complete (it leaks tasks in Jazzy).
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def spin_for(self, seconds: float) -> None:
        """Spin for a while, for negative checks (nothing should happen)."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, client, request, timeout: float = 10.0):
        """Call a service and return its response; fail the test on a timeout."""
        assert client.wait_for_service(timeout_sec=timeout), f'{client.srv_name} not available'
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout), f'{client.srv_name} did not answer'
        return future.result()

    def close(self) -> None:
        """Destroy every node, then the executor."""
        for node in reversed(self.nodes):
            self.executor.remove_node(node)
            node.destroy_node()
        self.nodes.clear()
        self.executor.shutdown()


@pytest.fixture
def ros_context():
    """Give the test its own initialised rclpy Context."""
    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture
def ros(ros_context):
    """Give the test an executor whose nodes are destroyed at teardown."""
    harness = RosHarness(ros_context)
    yield harness
    harness.close()
