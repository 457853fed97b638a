#!/usr/bin/env python3
"""
Measure what a third process on the lockstep loop's topics costs the loop's pace.

sim_node in lockstep (config/real_arm.yaml, the unequal 2-DOF arm) and the controller holding
the arm, each a process of its own on a ROS domain of its own; beside them, in turn: nothing,
a listener on ``/joint_states`` and the commands (as the identifier is), one on the states
only, and one taking both raw (no deserialisation). The pace is the arm's simulated seconds
per wall second, read from the states' stamps by a probe that subscribes only for a moment
at each end of the window, so that it does not slow the loop itself. Prints one line per
run, the variants alternated.
"""

import argparse
import os
from pathlib import Path
import subprocess
import sys
import time

from natosc_ros.core.stamps import seconds as stamp_seconds
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState

ROOT = Path(__file__).resolve().parents[1]

#: What each listener variant subscribes to, as a script for a process of its own.
LISTENERS = {
    'none': None,
    'states and commands': ('JointState', 'Float64MultiArray', False),
    'states only': ('JointState', None, False),
    'states and commands, raw': ('JointState', 'Float64MultiArray', True),
}


def listener_script(states: str, commands, raw: bool) -> str:
    """Give the Python of a listener process: subscriptions that keep what they take."""
    keep = 'lambda m: kept.append(m)'
    lines = ['import rclpy', 'from rclpy.node import Node',
             'from sensor_msgs.msg import JointState',
             'from std_msgs.msg import Float64MultiArray',
             'rclpy.init()', "node = Node('pace_listener')", 'kept = []',
             f"node.create_subscription({states}, '/joint_states', {keep}, 1000, raw={raw})"]
    if commands:
        lines.append(f"node.create_subscription({commands}, '/effort_controller/commands', "
                     f'{keep}, 1000, raw={raw})')
    # Terminated at the end of its run: a clean stop, not a traceback.
    lines += ['from rclpy.executors import ExternalShutdownException', 'try:',
              '    rclpy.spin(node)', 'except (KeyboardInterrupt, ExternalShutdownException):',
              '    pass']
    return '\n'.join(lines)


def latest_stamp(node: Node, seconds: float = 0.3) -> tuple:
    """Subscribe for a moment; give the last state's stamp [s] and the wall time [s]."""
    stamps = []
    subscription = node.create_subscription(
        JointState, '/joint_states',
        lambda m: stamps.append(stamp_seconds(m.header.stamp.sec, m.header.stamp.nanosec)), 100)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_subscription(subscription)
    if not stamps:
        raise RuntimeError('no joint state: the loop did not start')
    return stamps[-1], time.monotonic()


def pace(variant: str, window: float, domain: int) -> float:
    """Run the loop with one listener variant; give its steps per wall second."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    venv = Path(sys.executable).parent
    preset = str(ROOT / 'config' / 'real_arm.yaml')
    processes = [
        subprocess.Popen([str(venv / 'sim_node'), '--ros-args', '--params-file', preset,
                          '-p', 'step_mode:=lockstep', '-p', 'arm:=arm_2dof_unequal.yaml',
                          '--log-level', 'warn'], env=env),
        subprocess.Popen([str(venv / 'controller'), '--ros-args', '--params-file', preset,
                          '-p', 'arm:=arm_2dof_unequal_prior.yaml', '-p', 'mode:=hold',
                          '--log-level', 'warn'], env=env)]
    if LISTENERS[variant] is not None:
        processes.append(subprocess.Popen(
            [sys.executable, '-c', listener_script(*LISTENERS[variant])], env=env))
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    rclpy.init()
    node = Node('pace_probe')
    try:
        time.sleep(6.0)
        first, begun = latest_stamp(node)
        time.sleep(window)
        last, ended = latest_stamp(node)
        # One step is 1 ms of the arm's time (the preset's 1 kHz interface).
        return (last - first) / (ended - begun) * 1000.0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for process in processes:
            process.terminate()
        for process in processes:
            process.wait(timeout=10)


def main() -> int:
    """Alternate the variants; print each run's pace."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--rounds', type=int, default=2, help='runs of each variant')
    parser.add_argument('--window', type=float, default=10.0, help='wall seconds measured')
    parser.add_argument('--domain', type=int, default=77, help='ROS_DOMAIN_ID of the loop')
    args = parser.parse_args()
    for _ in range(args.rounds):
        for variant in LISTENERS:
            steps = pace(variant, args.window, args.domain)
            print(f'{variant:28s} {steps:6.0f} steps per wall second', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
