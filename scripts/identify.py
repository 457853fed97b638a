#!/usr/bin/env python3
"""
The main job: identify an arm end to end and print the result.

Starts sim_node (the simulated arm: the only process that knows the true parameters),
controller and identifier as separate processes on a ROS domain of their own, calls
``/identifier/identify`` (the pose strategy) and prints the identified base parameters with
their standard deviations beside the true ones (read here from the arm file sim_node
simulates, as only a simulation allows), the gravity-torque and mass-matrix errors of the
prior and of the estimate over 200 random poses within the joint limits, and where the
results are. sim_node shows the arm as a real arm's driver would (config/real_arm.yaml in
lockstep, every command one step late; ``--rate`` sets the interface's rate, 1 kHz by
default); ``--ideal`` runs it without those effects. The
default is the unequal 2-DOF arm; ``--arm panda`` (or ``iiwa``, or any ``NAME`` with
``NAME.yaml`` and ``NAME_prior.yaml`` in config/) another pair.
"""

import argparse
import json
from pathlib import Path
import shutil
import sys
import time
from typing import Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from natosc_ros.conversions import step_timing
from natosc_ros.core import find_config, load_arm, NatoscError
from natosc_ros.core.dynamics.base import base_parameters
from natosc_ros.core.dynamics.model import (armature_of, build_model, link_parameters,
                                            load_estimates)
from natosc_ros.core.dynamics.moves import move_limits, stated_velocity_limits
from natosc_ros.core.identification.metrics import planar_goal_errors, pose_errors, PoseErrors
from natosc_ros.core.identification.report import errors_line
from natosc_ros.core.results.progress import describe
from natosc_ros.core.stages import ParameterValues
from natosc_ros.identified_files import write_plots
from natosc_ros.rig import Rig, RigError
import numpy as np
from rclpy.executors import ExternalShutdownException
import yaml


ROOT = Path(__file__).resolve().parents[1]


def resolve(arm: str, truth: str) -> tuple:
    """
    Give the prior and truth files of a named arm pair.

    :param arm: ``--arm`` as given (a file, or a pair name such as ``panda``).
    :param truth: ``--truth`` as given, or empty.
    :return: (prior file, truth file).
    """
    stem = arm[:-5] if arm.endswith('.yaml') else arm
    if not truth and find_config(f'{stem}_prior.yaml').is_file() and \
            find_config(f'{stem}.yaml').is_file():
        return f'{stem}_prior.yaml', f'{stem}.yaml'
    if not truth and stem.endswith('_prior') and find_config(f'{stem[:-6]}.yaml').is_file():
        return arm, f'{stem[:-6]}.yaml'
    return arm, truth or arm


def main() -> int:
    """Run the identification; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--arm', default='arm_2dof_unequal_prior.yaml',
                        help='arm file of the controller and identifier (the prior), or the '
                             'name of a pair in config/ (panda, iiwa, arm_2dof_offaxis: '
                             'NAME_prior.yaml is the prior, NAME.yaml the truth)')
    parser.add_argument('--truth', default='',
                        help="arm file sim_node simulates; default: the pair's truth, or "
                             'the --arm file')
    parser.add_argument('--params', default='',
                        help='identifier parameter file; default: config/identifier.yaml')
    parser.add_argument('--results', default=str(ROOT / 'results'), help='results folder')
    conditions = parser.add_mutually_exclusive_group()
    conditions.add_argument('--ideal', action='store_true',
                            help='sim_node without the real-arm effects: exact velocities, '
                                 'no noise, no friction, no delay (lockstep, --rate on 0.1 ms '
                                 'physics)')
    conditions.add_argument('--realtime', action='store_true',
                            help='sim_node as config/real_arm.yaml on the wall clock (--rate), '
                                 'with the controller in its cycle (sim_with_controller)')
    parser.add_argument('--speed', type=float, default=1.0,
                        help='with --realtime: simulated seconds per wall second (sim_node '
                             "real_time_factor; the controller is in the arm's cycle, so the "
                             'dynamics do not depend on it); default 1')
    parser.add_argument('--rate', type=float, default=0.0,
                        help="the interface's rate [Hz] (joint states and commands), physics "
                             "at 0.1 ms under it; default the preset's (1000; 500 for "
                             'kuka_like and ur_like)')
    parser.add_argument('--preset', default='real_arm',
                        help='the real-arm preset in config/ sim_node, controller and '
                             'identifier run with: real_arm (a full torque interface), or a '
                             "vendor's, whose robot adds its own gravity model to every "
                             'command: franka_like, kuka_like, ur_like')
    parser.add_argument('--vendor', default='',
                        help="with a vendor's preset: the arm file of the robot's own gravity "
                             'model (vendor_model); default the prior (--arm)')
    parser.add_argument('--vendor-unknown', action='store_true',
                        help="with a vendor's preset: only sim_node has the robot's model; "
                             'the controller assumes the prior for it and the identifier '
                             'estimates it from the measured torques')
    parser.add_argument('--start', default='',
                        help='where sim_node starts the arm, comma-separated [rad]; default '
                             "the arm file's park, else +-15 deg alternating")
    parser.add_argument('--reset', action='store_true',
                        help="place each release by sim_node's reset (a simulator's shortcut) "
                             'instead of a planned move')
    parser.add_argument('--preview', action='store_true',
                        help='call /identifier/preview instead: the planned moves through every '
                             'release and back, nothing released, and their measured peaks')
    parser.add_argument('--sim-param', action='append', default=[], metavar='NAME:=VALUE',
                        help="a sim_node parameter, after the preset's (repeat it for more), "
                             'e.g. command_delay:=0 to take one real-arm effect away')
    parser.add_argument('--summary', default='',
                        help='also write the figures printed at the end to this JSON file')
    args = parser.parse_args()
    if args.speed != 1.0 and not args.realtime:
        print('--speed needs --realtime (in lockstep the loop runs as fast as it can)',
              file=sys.stderr)
        return 2
    preset = str(find_config(args.preset if args.preset.endswith('.yaml')
                             else f'{args.preset}.yaml'))
    try:
        sections = yaml.safe_load(Path(preset).read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        print(f'--preset {args.preset}: {err}', file=sys.stderr)
        return 2
    preset_sim = (sections.get('sim') or {}).get('ros__parameters') or {}
    if args.ideal and args.preset != 'real_arm':
        print('--ideal runs sim_node without a preset: leave --preset out', file=sys.stderr)
        return 2
    if not args.rate:
        args.rate = 1.0 / float(preset_sim.get('time_step', 0.001))
    substeps = round(1e4 / args.rate)
    if not 1 <= substeps <= 1000 or abs(substeps - 1e4 / args.rate) > 1e-6 * substeps:
        print(f'--rate {args.rate:g}: must divide 10 kHz into 1 to 1,000 physics steps of '
              '0.1 ms (e.g. 1000, 500, 125, 100)', file=sys.stderr)
        return 2
    rate_args = ['-p', f'time_step:={substeps * 1e-4:.4g}', '-p',
                 f'physics_substeps:={substeps}']
    if args.start:
        try:
            start_pose = [float(x) for x in args.start.split(',')]
        except ValueError:
            print(f'--start {args.start}: comma-separated joint positions [rad]',
                  file=sys.stderr)
            return 2
        rate_args += ['-p', f'initial_positions:={start_pose!r}']
    prior_file, truth_file = resolve(args.arm, args.truth)
    arm = load_arm(find_config(truth_file))
    prior_arm = load_arm(find_config(prior_file))
    params = args.params or str(find_config('identifier.yaml'))
    strategy = ((yaml.safe_load(Path(params).read_text()) or {}).get('identifier', {})
                .get('ros__parameters', {}).get('strategy', 'poses'))
    if strategy != 'poses':
        print(f'{params}: strategy {strategy}: this script runs the pose strategy; the '
              "paper's search runs with make reproduce, or the nodes by hand (README)",
              file=sys.stderr)
        return 2
    identifier_args = ['--params-file', params, '-p', f'results_dir:={args.results}']
    if args.reset:
        identifier_args += ['-p', 'poses_placement:=reset']
    controller_args = ['--params-file', preset]
    vendor_args = []
    if preset_sim.get('command_interface', 'full') != 'full':
        # Every node adds (or expects) the same robot model: the nominal arm, not the truth.
        vendor_args = ['-p', f'vendor_model:={args.vendor or prior_file}']
        if not args.vendor_unknown:
            controller_args += vendor_args
            identifier_args += vendor_args
    elif args.vendor:
        print(f'--vendor needs a gravity compensated preset; {args.preset} is a full torque '
              'interface', file=sys.stderr)
        return 2
    if args.ideal:
        # The pose strategy replays the continuous arm: the truth is finer than its model
        # even here, the interface on 0.1 ms physics.
        sim_args = rate_args
    else:
        # A real arm's driver in lockstep, every command one step late; the identifier is
        # told the Coulomb friction to expect, as a datasheet would.
        sim_args = ['--params-file', preset, '-p', 'step_mode:=lockstep', '-p',
                    'command_delay:=1'] + rate_args
        # The user's parameter file after the preset's, so that it has the last word.
        identifier_args[0:0] = ['--params-file', preset]
    if args.realtime:
        # The preset as it is, realtime: the loop's own latency is the delay.
        sim_args = ['--params-file', preset, '-p',
                    f'real_time_factor:={float(args.speed)!r}'] + rate_args
    sim_args += vendor_args
    for value in args.sim_param:
        if ':=' not in value:
            print(f'--sim-param {value}: NAME:=VALUE, e.g. position_noise:=0.0', file=sys.stderr)
            return 2
        sim_args += ['-p', value]
    start = time.monotonic()
    # The progress line replaces the identifier's log on the terminal (the log of every
    # experiment is in experiments.jsonl); warnings and errors still show.
    try:
        rig = Rig(prior_file, identifier_args, truth=truth_file, sim_args=sim_args,
                  log_level='warn', combined=args.realtime, controller_args=controller_args)
    except NatoscError as err:
        print(f'not started: {err}', file=sys.stderr)
        return 2
    progress = ProgressLine(sys.stdout)
    rig.watch('/identifier/progress', progress.show)
    timing = {}
    if args.realtime:
        rig.listen(DiagnosticArray, '/diagnostics', lambda msg: timing.update(
            step_timing(msg)))
    service = '/identifier/preview' if args.preview else '/identifier/identify'
    try:
        response = rig.call(service)
    except RigError as err:
        print(f'\nnot identified: {err}; the records so far are in {args.results}',
              file=sys.stderr)
        return 1
    finally:
        progress.end()
        rig.close()
    wall = time.monotonic() - start
    print(f'\n{service}: {"ok" if response.success else "FAILED"}: {response.message}')
    if not response.success:
        return 1
    if args.preview:
        moves = moves_line(Path(response.message.rsplit(' in ', 1)[-1]), prior_arm)
        print(f'{wall:.0f} s wall' + (f'; {moves[0]}' if moves else ''))
        return 0
    folder = Path(response.message.rsplit(' in ', 1)[-1])
    identified = yaml.safe_load((folder / 'identified.yaml').read_text())
    log = [line for line in (folder / 'experiments.jsonl').read_text().splitlines() if line]
    phases = progress.last.get('phase_seconds', {})
    split = ', '.join(f'{name} {phases[key]:.0f} s' for key, name in (
        ('planning', 'plan'), ('moving', 'moves'), ('experiment', 'experiments'),
        ('fitting', 'fit and plots'))
        if key in phases)
    print(f'\n{arm.name}: {len(log)} experiments, {wall:.0f} s wall ({split})\n')
    if args.realtime:
        print(realtime_line(timing, [json.loads(line) for line in log]) + '\n')
    errors = print_report(identified, arm, prior_arm, folder)
    moves = moves_line(folder, prior_arm)
    if moves:
        print(moves[0])
    swings = swings_line(folder, prior_arm)
    if swings:
        print(swings[0])
    plot_with_truth(identified, arm, prior_arm, folder)
    if args.summary:
        Path(args.summary).write_text(json.dumps({
            'arm': arm.name, 'experiments': len(log), 'wall_seconds': wall,
            'phase_seconds': phases,
            'falls': sum(1 for line in log if json.loads(line).get('fell')),
            **record_figures([json.loads(line) for line in log]),
            'max_error': max_errors(identified, arm, prior_arm), 'planar': arm.is_planar,
            'gravity_rms': errors.gravity, 'mass_matrix_rms': errors.mass_matrix,
            'fit_rms': identified['fit']['rms_rad'],
            'validation': identified.get('validation'),
            **(moves[1] if moves else {}), **(swings[1] if swings else {})}, indent=1))
    print(f'\ntrue values from {truth_file} (sim_node); prior {prior_file}')
    kept = [name for name in ('experiments.jsonl', 'identified.yaml', 'identified.urdf',
                              'records', 'traces', 'plots') if (folder / name).exists()]
    print(f'results: {folder} ({", ".join(kept)})')
    print(f'use them: controller --ros-args -p arm:={prior_file} '
          f'-p estimates_file:={folder / "identified.yaml"}')
    return 0


def realtime_line(timing: dict, log: list) -> str:
    """
    Say how the 1 kHz loop kept time: over the whole run and over each record.

    :param timing: sim_node's last step timing (``natosc_ros.conversions.step_timing``).
    :param log: The experiments' log entries (``experiments.jsonl``).
    :return: The line.
    """
    ratios = [e['record_wall_seconds'] / e['simulated_seconds'] for e in log
              if e.get('record_wall_seconds') and e.get('simulated_seconds')]
    records = (f'each record took {min(ratios):.3f} to {max(ratios):.3f} times its simulated '
               'time in wall time' if ratios else 'no record timed')
    if not timing.get('steps'):
        return f'realtime: no step timing from sim_node on /diagnostics; {records}'
    steps, late = timing['steps'], timing.get('late', 0)
    return (f'realtime: sim_node ran {steps} steps, {100.0 * (1.0 - late / steps):.1f} % on '
            f'time ({late} late, {timing.get("missed", 0)} missed), planning and fit '
            f'included; {records}')


class ProgressLine:
    """The identifier's progress: one line updated in place on a terminal, lines otherwise."""

    def __init__(self, stream):
        """
        Show progress on a stream.

        :param stream: Where (``sys.stdout``).
        """
        self.stream, self.tty, self.shown = stream, stream.isatty(), ''
        self.last: dict = {}

    def show(self, text: str) -> None:
        """
        Show one ``/identifier/progress`` message.

        :param text: The message (JSON).
        """
        self.last = json.loads(text)
        line = describe(self.last)
        if line == self.shown:
            return
        if self.tty:
            width = shutil.get_terminal_size().columns - 1
            self.stream.write('\r' + line[:width].ljust(min(width, len(self.shown))))
        else:
            self.stream.write(line + '\n')
        self.stream.flush()
        self.shown = line

    def end(self) -> None:
        """End the line (on a terminal)."""
        if self.tty and self.shown:
            self.stream.write('\n')
            self.stream.flush()


def relative(value: float, true: float) -> str:
    """Give an error relative to the truth, or absolute where the truth is zero."""
    if abs(true) < 1e-12:
        return f'{value - true:+.1e} abs'
    return f'{(value - true) / abs(true):+.1e}'


def identified_base(identified: dict, prior_arm):
    """Give the base parameter set the identifier used (with the armatures if it had them)."""
    armature = any(entry.get('armature_source') != 'arm file'
                   for entry in (identified.get('joints') or {}).values())
    return base_parameters(build_model(prior_arm), planar=prior_arm.is_planar,
                           armature=armature)


def plot_with_truth(identified: dict, arm, prior_arm, folder: Path) -> None:
    """Redraw plots/parameters.png with the true values, which only a simulation knows."""
    names = list(identified['base_parameters'])
    rows = identified['report']
    base = identified_base(identified, prior_arm)
    truth = base.as_dict(base.of(link_parameters(build_model(arm))))
    units = [rows[n]['unit'] for n in names]
    prior = [rows[n]['prior'] for n in names]
    std = [rows[n]['std'] for n in names]
    values = ParameterValues(tuple(names), tuple(units), prior,
                             [identified['base_parameters'][n] for n in names],
                             std, tuple(identified.get('from_prior', [])))
    write_plots(folder, arm.name, tuple(arm.joint_names), 'truth', [], [], values,
                true=[truth[n] for n in names], caption='with the true values (sim_node)')


def print_report(identified: dict, arm, prior_arm, folder: Path) -> PoseErrors:
    """Print the report with the truth beside it, and the pose errors; give the estimate's."""
    model = build_model(arm)
    truth = link_parameters(model)
    base = identified_base(identified, prior_arm)
    true_base = base.as_dict(base.of(truth))
    print(f'{"parameter":<10} {"unit":<7} {"prior":>11} {"identified":>11} {"std":>8} '
          f'{"true":>11} {"rel. error":>12}  source')
    for name, row in identified['report'].items():
        source = 'identified' if row['determined'] else 'prior (undetermined)'
        print(f'{name:<10} {row["unit"]:<7} {row["prior"] + 0.0:11.5g} '
              f'{row["estimate"] + 0.0:11.5g} {row["std"]:8.2g} {true_base[name] + 0.0:11.5g} '
              f'{relative(row["estimate"], true_base[name]):>12}  {source}')
    count = len(identified['identified'])
    print(f'\n{count} of {len(identified["report"])} base parameters determined; fit '
          f'{identified["fit"]["rms_rad"]:.2g} rad rms over {identified["fit"]["experiments"]} '
          f'experiments ({identified["fit"]["simulated_seconds"]:.1f} s simulated)')
    true_armature = armature_of(truth)
    for j, (joint, entry) in enumerate((identified.get('joints') or {}).items()):
        source = entry['armature_source']
        if source.startswith('merged'):
            print(f'armature of {joint}: {source}, which holds it (true {true_armature[j]:.5g} '
                  'kg.m^2)')
        elif source != 'identified':
            print(f'armature of {joint}: {entry["armature"]:.5g} kg.m^2 from the {source}, '
                  f'not identified (true {true_armature[j]:.5g})')
        if 'offset' in entry:
            print(f'torque offset of {joint}: {entry["offset"]:+.4f} N.m identified, std '
                  f'{entry["offset_std"]:.2g} (true {arm.torque_offset[j]:+.4f})')
    estimate = load_estimates(folder / 'identified.yaml', prior_arm)
    prior = link_parameters(build_model(prior_arm))
    print('\nwhat a controller sees, against the truth:')
    print(errors_line('prior', pose_errors(model, truth, prior)))
    errors = pose_errors(model, truth, estimate)
    print(errors_line('estimate', errors))
    validation = identified.get('validation')
    if validation:
        print(validation_line(validation))
    return errors


def validation_line(validation: dict) -> str:
    """Say how the identified model and the prior predict the records the fit never saw."""
    mine, prior = validation['identified'], validation['prior']
    line = (f'\nwhat a real arm can show, on {validation["records"]} validation record(s) the '
            f'fit never saw: positions {mine["position_rms"]:.2e} rad rms predicted by the '
            f'estimate, {prior["position_rms"]:.2e} by the prior')
    if mine.get('torque_rms') is not None:
        line += (f'; torques {mine["torque_rms"]:.2e} N.m rms, prior '
                 f'{prior["torque_rms"]:.2e}')
    return line


def swings_line(folder: Path, prior_arm) -> Optional[Tuple[str, dict]]:
    """
    Say how fast the records swung, against the velocity limits the arm states.

    :param folder: The results folder (its ``traces/``).
    :param prior_arm: The arm file the identifier used.
    :return: The line and its figures (``swing_velocity`` per joint [rad/s],
        ``swing_share`` of the stated limits or None), or None without traces.
    """
    peaks = None
    for trace in sorted((folder / 'traces').glob('experiment_*.csv')):
        data = np.genfromtxt(trace, delimiter=',', names=True)
        speeds = np.array([np.abs(data[f'dq_{name}']).max() for name in prior_arm.joint_names])
        peaks = speeds if peaks is None else np.maximum(peaks, speeds)
    if peaks is None:
        return None
    limits = stated_velocity_limits(prior_arm)
    if limits is None:
        j = int(np.argmax(peaks))
        return (f'records: fastest swing {peaks[j]:.2f} rad/s ({prior_arm.joint_names[j]}); '
                'the arm states no velocity limits', {'swing_velocity': peaks.tolist(),
                                                      'swing_share': None})
    share = peaks / limits
    j = int(np.argmax(share))
    return (f'records: fastest swing {share[j]:.2f} of the stated velocity limit '
            f'({prior_arm.joint_names[j]}, {peaks[j]:.2f} rad/s)',
            {'swing_velocity': peaks.tolist(), 'swing_share': float(share[j])})


def record_figures(log: list) -> dict:
    """Give the records' simulated seconds and the arm's steps per wall second while recording."""
    wall = sum(e.get('record_wall_seconds') or 0.0 for e in log)
    return {'simulated_seconds': sum(e['simulated_seconds'] for e in log),
            'steps_per_second': sum(e['updates'] for e in log) / wall if wall > 0.0 else None}


def max_errors(identified: dict, arm, prior_arm) -> dict:
    """Give a planar arm's worst first- and second-moment errors, the drive terms' worst."""
    base = identified_base(identified, prior_arm)
    truth = base.as_dict(base.of(link_parameters(build_model(arm))))
    values = identified['base_parameters']
    # Relative where the truth has a rotor; a rotorless truth (pybullet) has none to divide by.
    armatures = [abs(values[k] / v - 1.0) for k, v in truth.items()
                 if k.startswith('IA_') and v > 0.0]
    armature = max(armatures) if armatures else None
    joints = identified.get('joints') or {}
    offsets = [abs(entry['offset'] - arm.torque_offset[j])
               for j, entry in enumerate(joints.values()) if 'offset' in entry]
    figures = {'armature': armature, 'offset': max(offsets) if offsets else None}
    if not arm.is_planar:
        return {'first': None, 'second': None, **figures}
    first, second = planar_goal_errors(values, truth)
    return {'first': first, 'second': second, **figures}


def moves_line(folder: Path, prior_arm) -> Optional[Tuple[str, dict]]:
    """Say how fast the planned moves went, measured, against the limits times move_speed."""
    path = folder / 'moves.jsonl'
    if not path.is_file():
        return None
    moves = [json.loads(line) for line in path.read_text().splitlines() if line]
    if not moves:
        return None
    model = build_model(prior_arm)
    limits = move_limits(prior_arm, model.lowerPositionLimit, model.upperPositionLimit)
    velocity = np.max([m['peak_velocity'] for m in moves], axis=0) / limits.velocity
    acceleration = (np.max([m['peak_acceleration'] for m in moves], axis=0)
                    / limits.acceleration)
    brakes = [m['peak_brake_acceleration'] for m in moves if m.get('peak_brake_acceleration')]
    brake = (float(np.max(np.max(brakes, axis=0) / limits.acceleration)) if brakes
             else None)
    figures = {'moves': len(moves), 'move_seconds': sum(m['seconds'] for m in moves),
               'peak_velocity_share': float(velocity.max()),
               'peak_acceleration_share': float(acceleration.max()),
               'brake_acceleration_share': brake, 'brakes': len(brakes),
               'move_speed': limits.speed}
    braking = ('' if brake is None else
               f'; {len(brakes)} braked a swing first, at {brake:.2f} of the acceleration limit')
    return (f'placements: {len(moves)}, {figures["move_seconds"]:.0f} s of moves in the arm\'s '
            'time; '
            f'measured peaks {velocity.max():.2f} of the velocity limit, '
            f'{acceleration.max():.2f} of the acceleration limit (move_speed '
            f'{limits.speed:g}){braking}'), figures


if __name__ == '__main__':
    try:
        sys.exit(main())
    except (KeyboardInterrupt, ExternalShutdownException):
        # Ctrl-C: the nodes were stopped by Rig.close(); the results so far are on disk.
        print('interrupted', file=sys.stderr)
        sys.exit(130)
