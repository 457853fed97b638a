#!/usr/bin/env python3
"""
Benchmark the simulated arm: the pybullet world alone, and the lockstep loop over ROS 2.

Prints a Markdown table and writes it to ``results/bench_sim.md``:

- steps per second of :class:`sim_node.world.ArmWorld` (1/2/3-DOF bars and kuka_iiwa);
- updates per second of ``sim_node`` (lockstep) with a trivial controller in another process
  (one zero-torque command per state received), and with the real ``controller`` in gravity
  mode (timed from two sampled stamps, no listener in between), each run paired with a bare
  JointState ping-pong between two processes run just before it, with as many joints as the
  arm: the ceiling of any lockstep loop over ROS 2;
- the real-arm preset (``config/real_arm.yaml``) on the 1 kHz wall clock, with the controller
  in the arm's cycle (``sim_with_controller``) and as a second process: steps on time, late,
  missed, and wall over simulated time;
- the controller's compute time per command, in-process.
"""

import argparse
import os
from pathlib import Path
import platform
import random
import signal
import subprocess
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parents[1]


def world_rate(arm_file: str, steps: int):
    """Return (dof, steps per second, simulated seconds, wall seconds) of the bare world."""
    from natosc_ros.core import find_config, load_arm
    import numpy as np
    from sim_node.world import ArmWorld

    arm = load_arm(find_config(arm_file))
    with ArmWorld(arm) as world:
        zeros = np.zeros(arm.dof)
        start = time.perf_counter()
        for _ in range(steps):
            world.step(zeros)
        wall = time.perf_counter() - start
    return arm.dof, steps / wall, steps * world.time_step, wall


def kuka_arm_file() -> str:
    """Write an arm file for pybullet's kuka_iiwa and return its path."""
    import pybullet_data
    urdf = Path(pybullet_data.getDataPath()) / 'kuka_iiwa' / 'model.urdf'
    handle = tempfile.NamedTemporaryFile('w', suffix='_kuka_iiwa.yaml', delete=False)
    handle.write(f'name: kuka_iiwa\nurdf: {urdf}\ntime_step: 0.001\n')
    handle.close()
    return handle.name


def spin_until(executor, done, timeout):
    """Spin until done() or the timeout [s]; return done()."""
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return done()


def role_controller(updates: int) -> None:
    """Answer every joint state with a zero command; print updates/s over `updates`."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = Node('bench_controller')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    publisher = node.create_publisher(Float64MultiArray, '/effort_controller/commands', 10)
    count = [0, 0.0]

    def on_state(msg):
        if count[0] == 0:
            count[1] = time.perf_counter()
        count[0] += 1
        publisher.publish(Float64MultiArray(data=[0.0] * len(msg.name)))

    node.create_subscription(JointState, '/joint_states', on_state, 10)
    # The sim re-sends its state on its watchdog until a subscriber answers.
    spin_until(executor, lambda: count[0] > updates, timeout=600.0)
    wall = time.perf_counter() - count[1]
    print(f'RESULT {count[0] - 1} {wall}', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def role_pong() -> None:
    """Echo /ping JointState messages on /pong until interrupted."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = Node('bench_pong')
    publisher = node.create_publisher(JointState, '/pong', 10)
    node.create_subscription(JointState, '/ping', publisher.publish, 10)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def ping_pong(round_trips: int, dof: int = 3):
    """Return (round trips per second, wall seconds) of JointState ping-pong across processes."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    pong = subprocess.Popen([sys.executable, __file__, '--role', 'pong'],
                            start_new_session=True)
    rclpy.init()
    node = Node('bench_ping')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    publisher = node.create_publisher(JointState, '/ping', 10)
    received = [0]
    node.create_subscription(JointState, '/pong', lambda msg: received.__setitem__(
        0, received[0] + 1), 10)
    msg = JointState(name=[f'joint_{i + 1}' for i in range(dof)], position=[0.0] * dof,
                     velocity=[0.0] * dof, effort=[0.0] * dof)
    try:
        assert spin_until(executor, lambda: publisher.get_subscription_count() > 0
                          and node.count_publishers('/pong') > 0, 30.0), 'pong did not come up'
        # Discovery done does not mean the pong's subscription matched yet: warm up first.
        while received[0] == 0:
            publisher.publish(msg)
            spin_until(executor, lambda: received[0] > 0, 0.2)
        start = time.perf_counter()
        for k in range(round_trips):
            target = received[0] + 1
            publisher.publish(msg)
            if not spin_until(executor, lambda: received[0] >= target, 5.0):
                raise RuntimeError(f'ping-pong lost a message at round trip {k}')
        wall = time.perf_counter() - start
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        os.killpg(pong.pid, signal.SIGINT)
        pong.wait(timeout=20)
    return round_trips / wall, wall


def lockstep_loop(arm_file: str, updates: int):
    """Return (updates per second, simulated s, wall s) of sim_node + controller processes."""
    from natosc_ros.core import find_config, load_arm
    time_step = load_arm(find_config(arm_file)).time_step
    bindir = os.path.dirname(sys.executable)
    sim = subprocess.Popen([os.path.join(bindir, 'sim_node'), '--ros-args', '-p',
                            f'arm:={arm_file}', '-p', 'watchdog_period:=0.1',
                            '--log-level', 'warn'], start_new_session=True)
    try:
        controller = subprocess.run(
            [sys.executable, __file__, '--role', 'controller', '--updates', str(updates)],
            capture_output=True, text=True, timeout=900)
    finally:
        os.killpg(sim.pid, signal.SIGINT)
        sim.wait(timeout=20)
    line = [s for s in controller.stdout.splitlines() if s.startswith('RESULT')]
    if not line:
        raise RuntimeError(f'controller failed: {controller.stdout} {controller.stderr}')
    count, wall = line[0].split()[1:]
    return int(count) / float(wall), int(count) * time_step, float(wall)


def controller_loop(arm_file: str, updates: int):
    """Return updates per second of sim_node + controller (gravity mode), two processes."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from natosc_ros.core import find_config, load_arm
    time_step = load_arm(find_config(arm_file)).time_step
    bindir = os.path.dirname(sys.executable)
    rclpy.init()
    node = Node('bench_listener')
    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def sample():
        # Listen only for one message: a listener that stayed would be a third busy process
        # on two cores and a second subscriber for the simulator to serve.
        got = []
        subscription = node.create_subscription(
            JointState, '/joint_states', lambda msg: got.append(
                (time.perf_counter(), msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)),
            10)
        spin_until(executor, lambda: got, 60.0)
        node.destroy_subscription(subscription)
        return got[0]

    processes = [subprocess.Popen(
        [os.path.join(bindir, name), '--ros-args', '-p', f'arm:={arm_file}', *extra,
         '--log-level', 'warn'], start_new_session=True)
        for name, extra in (('sim_node', []), ('controller', ['-p', 'mode:=gravity']))]
    try:
        wall0, sim0 = sample()
        time.sleep(max(updates / 1000.0, 2.0))
        wall1, sim1 = sample()
    finally:
        for process in processes:
            os.killpg(process.pid, signal.SIGINT)
        for process in processes:
            process.wait(timeout=20)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    count = round((sim1 - sim0) / time_step)
    return count / (wall1 - wall0), sim1 - sim0, wall1 - wall0


def compute_time(arm_file: str, repeats: int = 20000):
    """Return the controller's compute time per command [us]: state in, torque out."""
    from natosc_ros.conversions import (EffortCommandWriter, joint_state_message,
                                        JointStateReader)
    from natosc_ros.core import find_config, load_arm
    from natosc_ros.core.dynamics.control import control_torque, ControlConfig, fallen_joint
    from natosc_ros.core.dynamics.model import ArmModel
    import numpy as np

    arm = load_arm(find_config(arm_file))
    model = ArmModel(arm)
    n = arm.dof
    config = ControlConfig('gravity', 1.25, 0.0, 100.0, 20.0, np.zeros(n),
                           np.ones(n, dtype=bool), 0.5)
    msg = joint_state_message(arm.joint_names, 1.0, np.full(n, 0.1), np.zeros(n), np.zeros(n))
    reader, writer = JointStateReader(arm.joint_names), EffortCommandWriter()
    limits = np.array(arm.effort_limits)
    start = time.perf_counter()
    for _ in range(repeats):
        _, q, dq, _ = reader.read(msg)
        fallen_joint(config, q)
        writer.write(control_torque(model, config, q, dq, q, limits), msg.header.stamp)
    return 1e6 * (time.perf_counter() - start) / repeats


def realtime_loop(seconds: float, combined: bool):
    """Return (steps, late, missed, wall s) of the real-arm preset on the 1 kHz wall clock."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from diagnostic_msgs.msg import DiagnosticArray

    bindir = os.path.dirname(sys.executable)
    preset = str(ROOT / 'config' / 'real_arm.yaml')
    arms = ['arm:=arm_2dof_unequal.yaml', 'arm:=arm_2dof_unequal_prior.yaml']
    if combined:
        commands = [[os.path.join(bindir, 'sim_with_controller'), '--ros-args',
                     '--params-file', preset, '-p', f'sim:{arms[0]}', '-p',
                     f'controller:{arms[1]}', '-p', 'controller:mode:=hold']]
    else:
        commands = [[os.path.join(bindir, 'sim_node'), '--ros-args', '--params-file', preset,
                     '-p', arms[0]],
                    [os.path.join(bindir, 'controller'), '--ros-args', '-p', arms[1],
                     '-p', 'mode:=hold']]
    processes = [subprocess.Popen(c + ['--log-level', 'warn'], start_new_session=True)
                 for c in commands]
    rclpy.init()
    node = Node('bench_diagnostics')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    reports = []
    node.create_subscription(DiagnosticArray, '/diagnostics', lambda msg: reports.append(
        {kv.key: float(kv.value) for kv in msg.status[0].values}), 10)
    try:
        # From the second report on: the first second holds the start-up.
        spin_until(executor, lambda: len(reports) >= 2, 60.0)
        first = reports[-1]
        started = time.perf_counter()
        spin_until(executor, lambda: time.perf_counter() - started >= seconds, seconds + 5.0)
        last = reports[-1]
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for process in processes:
            os.killpg(process.pid, signal.SIGINT)
        for process in processes:
            process.wait(timeout=20)
    steps, late, missed = (int(last[k] - first[k]) for k in ('steps', 'late', 'missed'))
    return steps, late, missed, time.perf_counter() - started


def held_cpu(seconds: float, rate: float):
    """
    Measure what a lockstep arm held by the controller costs, as during a plan or a fit.

    :param seconds: Wall seconds to measure over [s].
    :param rate: sim_node's ``lockstep_rate`` (0: as fast as commands come) [1/s].
    :return: (sim_node's, the controller's CPU use [cores]).
    """
    bindir = os.path.dirname(sys.executable)
    preset = str(ROOT / 'config' / 'real_arm.yaml')
    commands = [[os.path.join(bindir, 'sim_node'), '--ros-args', '--params-file', preset,
                 '-p', 'step_mode:=lockstep', '-p', 'command_delay:=1', '-p',
                 f'lockstep_rate:={float(rate)}', '-p', 'arm:=arm_2dof_unequal.yaml'],
                [os.path.join(bindir, 'controller'), '--ros-args', '-p',
                 'arm:=arm_2dof_unequal_prior.yaml', '-p', 'mode:=hold']]
    processes = [subprocess.Popen(c + ['--log-level', 'warn'], start_new_session=True)
                 for c in commands]

    def cpu(process):
        # utime and stime, the 14th and 15th fields of /proc/<pid>/stat [clock ticks].
        fields = Path(f'/proc/{process.pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')

    try:
        # Start-up and discovery first: the loop runs once the controller answers.
        time.sleep(5.0)
        before, started = [cpu(p) for p in processes], time.perf_counter()
        time.sleep(seconds)
        used = [cpu(p) - b for p, b in zip(processes, before)]
        wall = time.perf_counter() - started
    finally:
        for process in processes:
            os.killpg(process.pid, signal.SIGINT)
        for process in processes:
            process.wait(timeout=20)
    return used[0] / wall, used[1] / wall


def median_run(runs):
    """Return the run with the median rate (runs are tuples, rate first)."""
    return sorted(runs, key=lambda run: run[0])[len(runs) // 2]


def spread(runs) -> str:
    """Format the range of the rates of several runs."""
    rates = [run[0] for run in runs]
    return f'[{min(rates):,.0f}-{max(rates):,.0f}]' if len(rates) > 1 else ''


def main() -> int:
    """Run the benchmark (or one of its helper roles)."""
    parser = argparse.ArgumentParser(description='Benchmark the simulated arm.')
    parser.add_argument('--role', choices=['controller', 'pong'], help=argparse.SUPPRESS)
    parser.add_argument('--updates', type=int, default=3000,
                        help='lockstep updates and ping-pong round trips per row')
    parser.add_argument('--world-steps', type=int, default=20000,
                        help='world steps per planar arm (kuka: a quarter)')
    parser.add_argument('--repeats', type=int, default=9, help='runs per ROS row (median)')
    parser.add_argument('--realtime-seconds', type=float, default=20.0,
                        help='wall seconds of each realtime row')
    parser.add_argument('--output', default=str(ROOT / 'results' / 'bench_sim.md'))
    args = parser.parse_args()
    if args.role == 'controller':
        role_controller(args.updates)
        return 0
    if args.role == 'pong':
        role_pong()
        return 0

    os.environ.setdefault('ROS_DOMAIN_ID', str(random.Random(os.getpid()).randint(100, 200)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['PATH'] = os.path.dirname(sys.executable) + os.pathsep + os.environ['PATH']
    kuka = kuka_arm_file()
    arms = [('arm_1dof.yaml', '1-DOF bars'), ('arm_2dof.yaml', '2-DOF bars'),
            ('arm_3dof.yaml', '3-DOF bars'), (kuka, 'kuka_iiwa (7)')]
    rows = ['| what | arm | steps or updates | simulated [s] | wall [s] | per second |',
            '|---|---|---|---|---|---|']
    dofs = {}
    for arm_file, label in arms:
        steps = args.world_steps if 'bars' in label else args.world_steps // 4
        dof, rate, simulated, wall = world_rate(arm_file, steps)
        dofs[label] = dof
        rows.append(f'| world alone (pybullet DIRECT) | {label} | {steps} | {simulated:.1f} '
                    f'| {wall:.2f} | {rate:,.0f} steps/s |')
        print(rows[-1], flush=True)
    # Two processes on two cores, on a machine whose speed drifts from minute to minute: each
    # loop run is paired with a ping-pong run just before it, and a row gives the median
    # rate and the median of the paired ratios over `repeats` pairs, with the range. The
    # ping-pong carries the arm's own JointState (as many joints): serialising and sending
    # seven names and arrays costs more than three, in the loop and in its ceiling alike.
    # Each loop gets a ping-pong of its own just before it: with one ping-pong for both loops
    # the controller's loop, run second, read 76-79 % on the iiwa where 9 direct pairs read
    # 86 %; the machine's speed drifts within seconds.
    pongs, zero, real = {}, {}, {}
    for arm_file, label in arms:
        for _ in range(args.repeats):
            for runs, loop in ((zero, lockstep_loop), (real, controller_loop)):
                pong = ping_pong(args.updates, dofs[label])
                pongs.setdefault(label, []).append(pong)
                run = loop(arm_file, args.updates)
                runs.setdefault(label, []).append((*run, run[0] / pong[0]))
        print(f'{label}: paired runs done', flush=True)
    for arm_file, label in arms:
        pong_rate, pong_wall = median_run(pongs[label])
        rows.append(f'| bare JointState ping-pong, 2 processes | {label} | {args.updates} | - '
                    f'| {pong_wall:.2f} | {pong_rate:,.0f} round trips/s '
                    f'{spread(pongs[label])} |')
    for runs, what in ((zero, 'zero-torque controller'), (real, 'controller (gravity mode)')):
        for arm_file, label in arms:
            rate, simulated, wall, _ = median_run(runs[label])
            count = round(rate * wall)
            ratios = sorted(run[3] for run in runs[label])
            rows.append(
                f'| lockstep sim_node + {what}, 2 processes | {label} | {count} '
                f'| {simulated:.1f} | {wall:.2f} | {rate:,.0f} updates/s {spread(runs[label])} '
                f'({100.0 * ratios[len(ratios) // 2]:.0f} % of the paired ping-pong '
                f'[{100.0 * ratios[0]:.0f}-{100.0 * ratios[-1]:.0f}]) |')
            print(rows[-1], flush=True)
    for combined, what in ((True, 'sim_with_controller (controller in the cycle)'),
                           (False, 'sim_node + controller, 2 processes')):
        steps, late, missed, wall = realtime_loop(args.realtime_seconds, combined)
        rows.append(f'| realtime 1 kHz, config/real_arm.yaml, {what} | 2-DOF unequal | {steps} '
                    f'| {steps * 1e-3:.1f} | {wall:.2f} | {steps / wall:,.0f} steps/s: '
                    f'{100.0 * (1.0 - late / max(steps, 1)):.1f} % on time, {late} late, '
                    f'{missed} missed, wall / simulated {(steps + missed) / max(steps, 1):.3f} |')
        print(rows[-1], flush=True)
    # What holding the arm costs while the identifier plans or fits in its worker: the loop
    # as fast as it goes, and paced as the identifier asks (IDLE_RATE).
    for rate in (0.0, 100.0):
        sim_cores, controller_cores = held_cpu(10.0, rate)
        pace = 'as fast as commands come' if rate == 0.0 else f'lockstep_rate {rate:g}'
        rows.append(f'| lockstep arm held (hold mode), real_arm.yaml, {pace} | 2-DOF unequal '
                    f'| - | - | 10.0 | CPU: sim_node {sim_cores:.2f} cores, controller '
                    f'{controller_cores:.2f} cores |')
        print(rows[-1], flush=True)
    for arm_file, label in arms:
        micros = compute_time(arm_file)
        rows.append(f'| controller compute per command (read, fall guard, rnea, clamp, write) '
                    f'| {label} | 20000 | - | {micros * 0.02:.2f} | {micros:.1f} us each |')
        print(rows[-1], flush=True)
    os.unlink(kuka)
    header = (f'# sim_node benchmark\n\n{time.strftime("%Y-%m-%d %H:%M")}, '
              f'{platform.processor() or platform.machine()}, {os.cpu_count()} cores, '
              f'Python {platform.python_version()}, `make bench`\n\n')
    table = header + '\n'.join(rows) + '\n'
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(table)
    print('\n' + table + f'\nwritten to {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
