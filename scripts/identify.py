#!/usr/bin/env python3
"""
The main job: identify an arm end to end and print the result.

Starts sim_node (the simulated arm: the only process that knows the true parameters),
controller and identifier as separate processes, calls ``/identifier/identify`` and prints the
identified base parameters beside the true ones (read here from the arm file sim_node
simulates, as only a simulation allows), and where the results are. The default is the
unequal 2-DOF arm with the model strategy; ``--arm panda`` (or ``iiwa``, or any ``NAME`` with
``NAME.yaml`` and ``NAME_prior.yaml`` in config/) runs the pose strategy from the prior and
prints the gravity-torque and mass-matrix errors of the prior and of the estimate over 200
random poses within the joint limits.
"""

import argparse
from pathlib import Path
import sys
import time

from natosc_ros.core import find_config, load_arm
from natosc_ros.core.base import base_parameters
from natosc_ros.core.identification.metrics import pose_errors
from natosc_ros.core.identification.report import errors_line
from natosc_ros.core.model import build_model, link_parameters, load_estimates
from natosc_ros.core.model import planar_base_parameters
from natosc_ros.rig import Rig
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
                        help='identifier parameter file; default: config/identifier.yaml '
                             '(model strategy) for the default arm, config/identifier_poses.yaml '
                             '(pose strategy) for every other arm')
    parser.add_argument('--results', default=str(ROOT / 'results'), help='results folder')
    parser.add_argument('--real-arm', action='store_true',
                        help='sim_node as config/real_arm.yaml (in lockstep, the command one '
                             'step late) and the identifier told its Coulomb friction')
    args = parser.parse_args()
    prior_file, truth_file = resolve(args.arm, args.truth)
    arm = load_arm(find_config(truth_file))
    prior_arm = load_arm(find_config(prior_file))
    default = parser.get_default('arm')
    poses = prior_file != default or args.real_arm
    params = args.params or str(find_config(
        'identifier_poses.yaml' if poses else 'identifier.yaml'))
    identifier_args = ['--params-file', params, '-p', f'results_dir:={args.results}']
    # The pose strategy replays the continuous arm: the truth must be finer than its model,
    # a 1 kHz interface on 0.1 ms physics (pybullet at one step of 10 ms is 0.3 rad off the
    # continuous arm in 3 s). The model strategy was built against the plain simulator.
    sim_args = ['-p', 'time_step:=0.001', '-p', 'physics_substeps:=10'] if poses else []
    if args.real_arm:
        preset = str(find_config('real_arm.yaml'))
        sim_args = ['--params-file', preset, '-p', 'step_mode:=lockstep', '-p',
                    'command_delay:=1']
        identifier_args[2:2] = ['--params-file', preset]
    start = time.monotonic()
    rig = Rig(prior_file, identifier_args, truth=truth_file, sim_args=sim_args)
    try:
        response = rig.call('/identifier/identify')
    finally:
        rig.close()
    wall = time.monotonic() - start
    print(f'\n/identifier/identify: {"ok" if response.success else "FAILED"}: '
          f'{response.message}')
    if not response.success:
        return 1
    folder = Path(response.message.rsplit(' in ', 1)[-1])
    identified = yaml.safe_load((folder / 'identified.yaml').read_text())
    log = [line for line in (folder / 'experiments.jsonl').read_text().splitlines() if line]
    print(f'\n{arm.name}: {len(log)} experiments, {wall:.0f} s wall\n')
    if 'report' in identified:
        print_report(identified, arm, prior_arm, folder)
    else:
        print_planar(identified, arm)
    print(f'\ntrue values from {truth_file} (sim_node); prior {prior_file}')
    print(f'results: {folder} (experiments.jsonl, identified.yaml, identified.urdf, traces)')
    print(f'use them: controller --ros-args -p arm:={prior_file} '
          f'-p estimates_file:={folder / "identified.yaml"}')
    return 0


def print_planar(identified: dict, arm) -> None:
    """Print the model strategy's base parameters beside the planar truth."""
    truth = planar_base_parameters(arm) if arm.is_planar else {}
    print(f'{"parameter":<10} {"identified":>12} {"true":>12} {"error":>10}')
    for name, value in identified['base_parameters'].items():
        true = truth.get(name)
        if true is None:
            print(f'{name:<10} {value:12.6f}')
        elif abs(true) < 1e-12:
            print(f'{name:<10} {value:12.6f} {true:12.6f} {value - true:+10.2e}')
        else:
            print(f'{name:<10} {value:12.6f} {true:12.6f} {(value - true) / true:+10.4%}')
    print('\nunits: MZR, MXR [kg.m], ZZR [kg.m^2]')


def print_report(identified: dict, arm, prior_arm, folder: Path) -> None:
    """Print the pose strategy's report and the pose-based errors of prior and estimate."""
    model = build_model(arm)
    truth = link_parameters(model)
    base = base_parameters(build_model(prior_arm), planar=prior_arm.is_planar)
    true_base = base.as_dict(base.of(truth))
    print(f'{"parameter":<10} {"unit":<7} {"prior":>11} {"identified":>11} {"std":>8} '
          f'{"true":>11} {"error":>9}  source')
    for name, row in identified['report'].items():
        error = row['estimate'] - true_base[name]
        source = 'identified' if row['determined'] else 'prior (undetermined)'
        print(f'{name:<10} {row["unit"]:<7} {row["prior"] + 0.0:11.5g} '
              f'{row["estimate"] + 0.0:11.5g} {row["std"]:8.2g} {true_base[name] + 0.0:11.5g} '
              f'{error:+9.1e}  {source}')
    count = len(identified['identified'])
    print(f'\n{count} of {len(identified["report"])} base parameters determined; fit '
          f'{identified["fit"]["rms_rad"]:.2g} rad rms over {identified["fit"]["experiments"]} '
          f'experiments ({identified["fit"]["simulated_seconds"]:.1f} s simulated)')
    estimate = load_estimates(folder / 'identified.yaml', prior_arm)
    prior = link_parameters(build_model(prior_arm))
    print('\nwhat a controller sees, against the truth:')
    print(errors_line('prior', pose_errors(model, truth, prior)))
    print(errors_line('estimate', pose_errors(model, truth, estimate)))


if __name__ == '__main__':
    try:
        sys.exit(main())
    except (KeyboardInterrupt, ExternalShutdownException):
        # Ctrl-C: the nodes were stopped by Rig.close(); the results so far are on disk.
        print('interrupted', file=sys.stderr)
        sys.exit(130)
