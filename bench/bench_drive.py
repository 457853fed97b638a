#!/usr/bin/env python3
"""
Benchmark the joint's drive: arms with rotors behind their joints, simulated on MuJoCo.

Each row is two ``scripts/identify.py`` runs on the same truth (sim_node on MuJoCo, which
simulates a joint's armature; pybullet cannot), under config/real_arm.yaml in lockstep with
one step of delay, from a far start with no reset: once with the identifier's
``poses_armature: true`` (each joint's armature identified, and with ``poses_offsets: true``
its torque offset where the truth has one) and once without (the prior's armature, zero,
taken as known, and no offset), to show what leaving the drive out costs. The truth files
are the shipped arm files with drive keys added (``armature``, ``damping``,
``torque_offset``); the priors are the shipped ``_prior.yaml`` files, which know of no
drive. Each line reports the largest
relative errors of the first and second moments (planar arms) and of the identified
armatures, the gravity-torque and mass-matrix errors over 200 poses within the joint limits
(the truth's mass matrix with its armature), the fit's residual, the experiments and the wall
seconds. Writes ``results/bench_drive.md`` and prints it.
"""

import argparse
from pathlib import Path
import sys
import tempfile

from bench_no_reset import identify_summary, validation_cell, write_table
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'

#: (arm, start [rad], drive keys of the truth).
ROWS = [
    ('arm_2dof_unequal', '1.0,-1.3', {'armature': [0.01, 0.005]}),
    ('arm_3dof_unequal', '0.9,-1.2,1.1', {'armature': 0.01}),
    ('arm_3dof_unequal', '0.9,-1.2,1.1', {'armature': 0.01, 'torque_offset': [0.5, -0.3, 0.1]}),
    # MuJoCo Menagerie's Panda: armature 0.1 kg.m^2 and damping 1 N.m.s/rad on every joint.
    ('panda', '0,-0.785,0,-2.356,0,1.571,0.785', {'armature': 0.1, 'damping': 1.0}),
]


def truth_file(arm: str, drive: dict, folder: Path) -> Path:
    """Write the shipped truth file with the drive keys added; give its path."""
    spec = yaml.safe_load((CONFIG / f'{arm}.yaml').read_text())
    if 'urdf' in spec:
        spec['urdf'] = str((CONFIG / spec['urdf']).resolve())
    spec.update(drive)
    path = folder / f'{arm}_{"_".join(drive)}.yaml'
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def params_file(armature: bool, offsets: bool, folder: Path) -> Path:
    """Write config/identifier.yaml with poses_armature and poses_offsets set; give its path."""
    spec = yaml.safe_load((CONFIG / 'identifier.yaml').read_text())
    spec['identifier']['ros__parameters'].update(poses_armature=armature, poses_offsets=offsets)
    path = folder / f'identifier_{str(armature).lower()}_{str(offsets).lower()}.yaml'
    path.write_text(yaml.safe_dump(spec))
    return path


def run(arm: str, start: str, truth: Path, params: Path, results: Path) -> dict:
    """Run scripts/identify.py once on MuJoCo; give its summary, or the failure's last line."""
    return identify_summary(['--arm', str(CONFIG / f'{arm}_prior.yaml'), '--truth', str(truth),
                             '--params', str(params), '--start', start, '--results',
                             str(results), '--sim-param', 'engine:=mujoco'])


def row_line(arm: str, drive: dict, armature: bool, figures: dict) -> str:
    """Format one table row."""
    keys = ', '.join(f'{k} {v}' for k, v in drive.items())
    label = 'identified' if armature else 'left out'
    if 'failed' in figures:
        return f'| {arm} | {keys} | {label} | FAILED: {figures["failed"][:120]} |' + ' |' * 9
    worst = figures['max_error']

    def figure(value):
        return '-' if value is None else f'{value:.1e}'
    first, second = ((figure(worst['first']), figure(worst['second']))
                     if figures.get('planar') else ('-', '-'))
    return (f'| {arm} | {keys} | {label} | {first} | {second} | '
            f'{figure(worst.get("armature"))} | {figure(worst.get("offset"))} | '
            f'{figures["gravity_rms"]:.1e} | '
            f'{figures["mass_matrix_rms"]:.1e} | {validation_cell(figures)} | '
            f'{figures.get("fit_rms", 0.0):.1e} | '
            f'{figures["experiments"]} | {figures["wall_seconds"]:.0f} |')


def main() -> int:
    """Run the rows; print and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--only', default='', help='run only the rows of this arm')
    parser.add_argument('--rows', default='', help='run only these rows (from 1, comma-separated)')
    parser.add_argument('--out', default=str(ROOT / 'results' / 'bench_drive.md'))
    args = parser.parse_args()
    results = Path(tempfile.mkdtemp(prefix='bench_drive_'))
    lines = ["| arm | truth's drive |"
             ' armatures | first moments | second moments '
             '| armatures (worst) | offsets (worst) [N.m] | gravity torque | mass matrix '
             '| validation: identified / prior [rad] | fit [rad rms] | experiments | wall [s] |',
             '|' + '---|' * 13]
    chosen = {int(r) for r in args.rows.split(',') if r}
    for number, (arm, start, drive) in enumerate(ROWS, start=1):
        if (args.only and arm != args.only) or (chosen and number not in chosen):
            continue
        truth = truth_file(arm, drive, results)
        offsets = 'torque_offset' in drive
        for armature in (True, False):
            params = params_file(armature, armature and offsets, results)
            figures = run(arm, start, truth, params, results)
            lines.append(row_line(arm, drive, armature, figures))
            print(lines[-1], flush=True)
    return write_table(
        args.out, "The joint's drive: rotors on MuJoCo, identified or left out",
        'scripts/identify.py on MuJoCo under config/real_arm.yaml in lockstep (one step of '
        'delay), from a far start, no reset. Relative errors: the largest over the first '
        '(kg.m) and second (kg.m^2) moments and over the identified armatures; gravity '
        'torque and mass matrix (the armatures on its diagonal) rms over 200 poses within '
        'the limits, relative to the truth; offsets: the largest absolute error. '
        'Validation: the position rms of the record the fit never saw, replayed by the '
        'identified model and by the prior.', lines)


if __name__ == '__main__':
    sys.exit(main())
