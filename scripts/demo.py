#!/usr/bin/env python3
"""
Bring up the simulated arm as its own process and drive it from this one.

Until the controller and identifier exist this is the main job: it starts ``sim_node`` on the
default 2-DOF arm, resets it to the paper's initial displacement and applies zero torque in
lockstep, printing the state as the unsupported arm falls, then stops the node with SIGINT.
"""

import argparse
import os
import signal
import subprocess
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger


def main() -> int:
    """Run the demo; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--arm', default='arm_2dof.yaml', help='arm file or config name')
    parser.add_argument('--steps', type=int, default=100, help='lockstep updates to run')
    args = parser.parse_args()
    env = dict(os.environ, PATH=f'{os.path.dirname(sys.executable)}{os.pathsep}'
               f'{os.environ["PATH"]}')
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.update(env)
    sim = subprocess.Popen(['sim_node', '--ros-args', '-p', f'arm:={args.arm}'], env=env,
                           start_new_session=True)
    rclpy.init()
    node = Node('demo')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    states = []
    node.create_subscription(JointState, '/joint_states', states.append, 10)
    commands = node.create_publisher(Float64MultiArray, '/effort_controller/commands', 10)
    reset = node.create_client(Trigger, '/sim/reset')

    def spin_until(done, timeout=20.0):
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        return done()

    try:
        if not reset.wait_for_service(timeout_sec=20.0) or not spin_until(
                lambda: commands.get_subscription_count() > 0 and states):
            print('sim_node did not come up', file=sys.stderr)
            return 1
        future = reset.call_async(Trigger.Request())
        spin_until(future.done)
        print(future.result().message)
        print(f'{"t [s]":>8} ' + ' '.join(f'{n + " [rad]":>14}' for n in states[-1].name))
        start = time.monotonic()
        for k in range(args.steps + 1):
            state = states[-1]
            if k % 10 == 0:
                stamp = state.header.stamp.sec + state.header.stamp.nanosec * 1e-9
                print(f'{stamp:8.2f} ' + ' '.join(f'{q:14.6f}' for q in state.position))
            count = len(states)
            commands.publish(Float64MultiArray(data=[0.0] * len(state.name)))
            if not spin_until(lambda: len(states) > count, timeout=5.0):
                print('no state came back', file=sys.stderr)
                return 1
        elapsed = time.monotonic() - start
        print(f'{args.steps} lockstep updates over ROS 2 in {elapsed:.2f} s wall '
              f'({args.steps / elapsed:.0f} updates/s); zero torque: the arm falls, '
              'as an uncompensated arm must.')
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        os.killpg(sim.pid, signal.SIGINT)
        sim.wait(timeout=20)


if __name__ == '__main__':
    sys.exit(main())
