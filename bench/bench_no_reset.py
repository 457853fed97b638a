#!/usr/bin/env python3
"""
Benchmark the real-arm route without a reset: the main job's own nodes, moves between poses.

Each row is one ``scripts/identify.py`` run (sim_node, controller and identifier as separate
processes on a domain of their own): the arm starts where a row says, far from every planned
pose, and the identifier moves it to each release on planned moves and parks it, as on a
real arm. ``lockstep`` is config/real_arm.yaml in lockstep with one step of delay (the main
job); ``1 kHz`` is the same preset on the wall clock with the controller in the arm's cycle
(``--realtime``); ``reset`` rows place every release by sim_node's reset instead, the
shortcut only a simulator has, for comparison. ``franka_like``, ``kuka_like`` and
``ur_like`` run the vendors' presets in lockstep with one step of delay: the robot adds its
own gravity model (the prior, as a nominal URDF is) to every command, at the preset's rate
(1 kHz, 500 Hz, 500 Hz), and reports measured torques (Franka, KUKA) or the commands (UR). Each
row reports the largest relative error of
the first and second moments (planar arms), the records' simulated seconds and the arm's
steps per wall second while recording, the gravity-torque and mass-matrix errors over
200 poses within the joint limits, falls, the measured peak velocity and acceleration as a
share of the limits (the moves are planned at ``move_speed`` of them), the records' fastest
swing against the velocity limits the arm states, and the wall time split into plan, moves,
records and fit. Writes ``results/bench_no_reset.md`` and prints it.
"""

import argparse
import json
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Sequence

ROOT = Path(__file__).resolve().parents[1]

#: (arm, start [rad], route): each planar arm folded, the Panda at Franka's ready pose.
ROWS = [
    ('arm_2dof_unequal', '1.0,-1.3', 'lockstep'),
    ('arm_2dof_offaxis', '1.0,-1.3', 'lockstep'),
    ('arm_3dof_unequal', '0.9,-1.2,1.1', 'lockstep'),
    ('arm_3dof_offaxis', '0.9,-1.2,1.1', 'lockstep'),
    ('panda', '0,-0.785,0,-2.356,0,1.571,0.785', 'lockstep'),
    ('panda', '0,-0.785,0,-2.356,0,1.571,0.785', 'reset'),
    ('arm_2dof_unequal', '1.0,-1.3', '1 kHz'),
    ('arm_3dof_unequal', '0.9,-1.2,1.1', '1 kHz'),
    # The vendors' interfaces: the robot adds its own gravity model (the prior) to every
    # command; each against the lockstep row of its arm above.
    ('panda', '0,-0.785,0,-2.356,0,1.571,0.785', 'franka_like'),
    ('iiwa', '0,0.5,0,-1.2,0,0.8,0', 'kuka_like'),
    ('iiwa', '0,0.5,0,-1.2,0,0.8,0', 'lockstep'),
    ('arm_2dof_unequal', '1.0,-1.3', 'ur_like'),
    # The robot's model not given: only sim_node has it; the identifier estimates it.
    ('arm_2dof_unequal', '1.0,-1.3', 'franka_like, model not given'),
]

ROUTE_ARGS = {'lockstep': [], 'reset': ['--reset'], '1 kHz': ['--realtime'],
              'franka_like': ['--preset', 'franka_like'],
              'kuka_like': ['--preset', 'kuka_like'], 'ur_like': ['--preset', 'ur_like'],
              'franka_like, model not given': [
                  '--preset', 'franka_like', '--vendor', 'arm_2dof_unequal_vendor.yaml',
                  '--vendor-unknown']}


def identify_summary(arguments: Sequence[str]) -> dict:
    """
    Run scripts/identify.py once; give its summary, or the failure's last line.

    :param arguments: The script's arguments, ``--summary`` left out.
    :return: The summary's figures, or ``failed`` (the last line printed) and
        ``wall_seconds``.
    """
    with tempfile.NamedTemporaryFile(suffix='.json', delete=False) as out:
        summary = Path(out.name)
    command = [sys.executable, str(ROOT / 'scripts' / 'identify.py'), *arguments,
               '--summary', str(summary)]
    begun = time.monotonic()
    done = subprocess.run(command, capture_output=True, text=True)
    try:
        if done.returncode != 0 or not summary.read_text().strip():
            lines = (done.stderr or done.stdout).strip().splitlines()
            return {'failed': lines[-1] if lines else f'exit {done.returncode}',
                    'wall_seconds': time.monotonic() - begun}
        return json.loads(summary.read_text())
    finally:
        summary.unlink(missing_ok=True)


def run_row(arm: str, start: str, route: str, results: Path) -> dict:
    """Run one row; give its summary, or the failure's last line."""
    return identify_summary(['--arm', arm, '--start', start, '--results', str(results),
                             *ROUTE_ARGS[route]])


def write_table(out: str, title: str, legend: str, lines: Sequence[str]) -> int:
    """
    Write a benchmark's table to a file and print it.

    :param out: The file.
    :param title: Its heading.
    :param legend: What the columns mean.
    :param lines: The table's lines, header first.
    :return: Exit code: 0, or 1 if a row failed.
    """
    table = '\n'.join([f'# {title}', '', legend, '', *lines, ''])
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(table)
    print('\n' + table)
    return 0 if all('FAILED' not in line for line in lines) else 1


def row_line(arm: str, route: str, figures: dict) -> str:
    """Format one table row."""
    if 'failed' in figures:
        return f'| {arm} | {route} | FAILED: {figures["failed"][:120]} |' + ' |' * 12
    phases = figures.get('phase_seconds', {})
    split = ' / '.join(f'{phases.get(key, 0.0):.0f}' for key in
                       ('planning', 'moving', 'experiment', 'fitting'))
    worst = figures['max_error']
    # A spatial arm's small parameters make relative errors of nothing: its figures are the
    # gravity torque and the mass matrix.
    first, second = ((f'{worst["first"]:.1e}', f'{worst["second"]:.1e}')
                     if figures.get('planar') else ('-', '-'))
    velocity = figures.get('peak_velocity_share')
    acceleration = figures.get('peak_acceleration_share')
    shares = ('-' if velocity is None else
              f'{velocity:.2f} / {acceleration:.2f} (of {figures["move_speed"]:g})')
    brake = figures.get('brake_acceleration_share')
    if brake is not None:
        shares += f'; {figures["brakes"]} brakes {brake:.2f} (of 1)'

    rate = figures.get('steps_per_second')
    swing = figures.get('swing_share')
    fastest = max(figures.get('swing_velocity') or [0.0])
    swings = f'{fastest:.2f} rad/s' if swing is None else f'{swing:.2f} of the limit'
    return (f'| {arm} | {route} | {figures["experiments"]} | '
            f'{figures.get("simulated_seconds", 0.0):.1f} | '
            f'{"-" if rate is None else f"{rate:.0f}"} | {first} | {second} | '
            f'{figures["gravity_rms"]:.1e} | '
            f'{figures["mass_matrix_rms"]:.1e} | {validation_cell(figures)} | '
            f'{figures["falls"]} | {shares} | {swings} | '
            f'{figures["wall_seconds"]:.0f} | {split} |')


def validation_cell(figures: dict) -> str:
    """Give the validation records' position rms, identified against the prior."""
    validation = figures.get('validation')
    if not validation:
        return '-'
    return (f'{validation["identified"]["position_rms"]:.1e} / '
            f'{validation["prior"]["position_rms"]:.1e}')


def main() -> int:
    """Run the rows; print and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--only', default='', help='run only the rows of this arm')
    parser.add_argument('--route', default='', help='run only the rows of this route')
    parser.add_argument('--out', default=str(ROOT / 'results' / 'bench_no_reset.md'))
    args = parser.parse_args()
    results = Path(tempfile.mkdtemp(prefix='bench_no_reset_'))
    lines = ['| arm | route | experiments | simulated [s] | steps/s recording | first moments '
             '| second moments | gravity torque '
             '| mass matrix | validation: identified / prior [rad] | falls '
             '| moves: peak velocity / acceleration; brakes '
             '| records: fastest swing | wall [s] | plan / moves / records / fit [s] |',
             '|' + '---|' * 15]
    for arm, start, route in ROWS:
        if (args.only and arm != args.only) or (args.route and route != args.route):
            continue
        figures = run_row(arm, start, route, results)
        lines.append(row_line(arm, route, figures))
        print(lines[-1], flush=True)
    return write_table(
        args.out, 'Without the reset: scripts/identify.py from a far start',
        'Relative errors: the largest over the first (kg.m) and the second (kg.m^2) '
        'moments; gravity torque and mass matrix rms over 200 poses within the limits, '
        'relative to the truth. Validation: the position rms of the records the fit never '
        'saw (the poses_validation experiment), replayed from their first state by the '
        'identified model and by the prior: what a real arm can show. Peaks measured on '
        '/joint_states, as a share of the '
        'velocity and acceleration limits; moves are planned at move_speed of them. '
        "The records' fastest swing: as a share of the velocity limits the arm states, "
        'or in rad/s where it states none (the planar arms). The vendor routes '
        "(franka_like, kuka_like, ur_like): the robot adds the prior's gravity to every "
        "command; the identified parameters are the arm's own. 'model not given': the "
        "robot's model is config/arm_2dof_unequal_vendor.yaml, which only sim_node knows; "
        'the identifier estimates it from the measured torques.', lines)


if __name__ == '__main__':
    sys.exit(main())
