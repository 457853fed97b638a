#!/usr/bin/env python3
"""
Bring up the simulated arm and the controller as two processes and watch the arm.

Until the identifier exists this is the main job: ``sim_node`` (lockstep) and ``controller``
on the default 2-DOF arm, the controller in gravity mode with its gravity factors 2 % high
(the paper's first row, fm = 1.020), so the released arm oscillates about the upright pose
instead of falling. Prints the joint states once per simulated second and the measured
period, then stops both nodes with SIGINT.
"""

import argparse
import os
import signal
import subprocess
import sys
import time

from natosc_ros.rig import claim_domain
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState


def main() -> int:
    """Run the demo; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--arm', default='arm_2dof.yaml', help='arm file or config name')
    parser.add_argument('--factor', type=float, default=1.02, help='gravity factor [-]')
    parser.add_argument('--seconds', type=float, default=30.0, help='simulated time [s]')
    args = parser.parse_args()
    bindir = os.path.dirname(sys.executable)
    os.environ['PATH'] = f'{bindir}{os.pathsep}{os.environ["PATH"]}'
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # A domain of this demo's own: another run's arm on the same one would answer it too.
    os.environ.setdefault('ROS_DOMAIN_ID', str(claim_domain()))
    rclpy.init()
    node = Node('demo')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    states = []
    node.create_subscription(JointState, '/joint_states', states.append, 100)
    processes = []
    try:
        # The listener first, so that it sees the loop from its first update.
        processes.append(subprocess.Popen(
            ['sim_node', '--ros-args', '-p', f'arm:={args.arm}', '--log-level', 'warn'],
            start_new_session=True))
        deadline = time.monotonic() + 30.0
        while not states and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not states:
            print('sim_node did not come up', file=sys.stderr)
            return 1
        dof = len(states[-1].name)
        factors = '[' + ', '.join([str(args.factor)] * dof) + ']'
        processes.append(subprocess.Popen(
            ['controller', '--ros-args', '-p', f'arm:={args.arm}', '-p', 'mode:=gravity',
             '-p', f'gravity_factors:={factors}'], start_new_session=True))
        names = states[-1].name
        print(f'{"t [s]":>8} ' + ' '.join(f'{n + " [rad]":>14}' for n in names))
        printed, start = -1, time.monotonic()
        while True:
            executor.spin_once(timeout_sec=0.05)
            stamp = states[-1].header.stamp.sec + states[-1].header.stamp.nanosec * 1e-9
            if int(stamp) > printed:
                printed = int(stamp)
                print(f'{stamp:8.2f} ' + ' '.join(f'{q:14.6f}' for q in states[-1].position))
            if stamp >= args.seconds:
                break
            if time.monotonic() - start > 300.0:
                print('the loop did not advance', file=sys.stderr)
                return 1
        wall = time.monotonic() - start
        q = np.array([s.position[0] for s in states])
        t = np.array([s.header.stamp.sec + s.header.stamp.nanosec * 1e-9 for s in states])
        crossings = t[1:][np.signbit(q[1:]) != np.signbit(q[:-1])]
        if crossings.size >= 3:
            period = 2.0 * (crossings[-1] - crossings[0]) / (crossings.size - 1)
            print(f'joint_1 oscillates about upright with a period of {period:.3f} s '
                  f'(gravity over-compensated by {100 * (args.factor - 1):.1f} %)')
        print(f'{len(states)} lockstep updates, {stamp:.1f} s simulated in {wall:.1f} s wall')
        return 0
    finally:
        for process in processes:
            os.killpg(process.pid, signal.SIGINT)
        for process in processes:
            process.wait(timeout=20)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
