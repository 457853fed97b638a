#!/usr/bin/env python3
"""
The main job: identify the default arm end to end and print the result.

Starts sim_node (the simulated arm: the only process that knows the true parameters),
controller and identifier as separate processes, calls ``/identifier/identify`` (gravity then
inertia stage, the model strategy by default) and prints the identified base parameters
beside the true ones (read here from the arm file sim_node simulates, as only a simulation
allows), and where the results are.
"""

import argparse
from pathlib import Path
import sys
import time

from natosc_ros.core import find_config, load_arm
from natosc_ros.core.model import planar_base_parameters
from natosc_ros.rig import Rig
from rclpy.executors import ExternalShutdownException
import yaml


ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    """Run the identification; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--arm', default='arm_2dof_unequal_prior.yaml',
                        help='arm file of the controller and identifier (the prior)')
    parser.add_argument('--truth', default='',
                        help='arm file sim_node simulates; default: the --arm file, or '
                             'arm_2dof_unequal.yaml for the default prior')
    parser.add_argument('--params', default=str(ROOT / 'config' / 'identifier.yaml'),
                        help='identifier parameter file')
    parser.add_argument('--results', default=str(ROOT / 'results'), help='results folder')
    args = parser.parse_args()
    truth_file = args.truth or ('arm_2dof_unequal.yaml'
                                if args.arm == 'arm_2dof_unequal_prior.yaml' else args.arm)
    arm = load_arm(find_config(truth_file))
    start = time.monotonic()
    rig = Rig(args.arm, ['--params-file', args.params, '-p', f'results_dir:={args.results}'],
              truth=truth_file)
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
    truth = planar_base_parameters(arm) if arm.is_planar else {}
    log = [line for line in (folder / 'experiments.jsonl').read_text().splitlines() if line]
    print(f'\n{arm.name}: {len(log)} experiments, {wall:.0f} s wall\n')
    print(f'{"parameter":<10} {"identified":>12} {"true":>12} {"error":>10}')
    for name, value in identified['base_parameters'].items():
        true = truth.get(name)
        if true is None:
            print(f'{name:<10} {value:12.6f}')
        elif abs(true) < 1e-12:
            print(f'{name:<10} {value:12.6f} {true:12.6f} {value - true:+10.2e}')
        else:
            print(f'{name:<10} {value:12.6f} {true:12.6f} {(value - true) / true:+10.4%}')
    print(f'\nunits: MZR, MXR [kg.m], ZZR [kg.m^2]; true values from {truth_file} '
          f'(sim_node); prior {args.arm}')
    print(f'results: {folder} (experiments.jsonl, identified.yaml, *.png)')
    print(f'use them: controller --ros-args -p arm:={args.arm} '
          f'-p estimates_file:={folder / "identified.yaml"}')
    return 0


if __name__ == '__main__':
    try:
        sys.exit(main())
    except (KeyboardInterrupt, ExternalShutdownException):
        # Ctrl-C: the nodes were stopped by Rig.close(); the results so far are on disk.
        print('interrupted', file=sys.stderr)
        sys.exit(130)
