#!/usr/bin/env python3
"""
Call a std_srvs/Trigger service and print its answer (ros2cli is not on PyPI).

Usage: ``python3 scripts/call.py /identifier/identify`` (waits for the service to appear
and for its answer, which for a stage takes minutes).
"""

import sys

import rclpy
from rclpy.node import Node
from std_srvs.srv import Trigger


def main() -> int:
    """Call the service named on the command line; exit 0 if it answered success."""
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    rclpy.init()
    node = Node('natosc_call')
    try:
        client = node.create_client(Trigger, sys.argv[1])
        if not client.wait_for_service(timeout_sec=30.0):
            print(f'{sys.argv[1]} is not available', file=sys.stderr)
            return 1
        future = client.call_async(Trigger.Request())
        # One wait for one future: the spin_until_future_complete task leak needs a loop.
        rclpy.spin_until_future_complete(node, future)
        response = future.result()
        print(f'{"ok" if response.success else "failed"}: {response.message}')
        return 0 if response.success else 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
