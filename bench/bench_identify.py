#!/usr/bin/env python3
"""
Benchmark the identification methods: accuracy, experiments, simulated and wall seconds.

Every row identifies one arm under one condition with one method, in-process on the same
pybullet arm the ROS rig uses in lockstep (:mod:`direct`), and compares the identified base
parameters with the truth of the simulated arm file. ``poses`` is the identifier's default
strategy (oscillations about planned poses, every base parameter fitted); ``least squares``
tracks a Fourier excitation for the pose strategy's simulated seconds and solves on
Pinocchio's base regressor
(:mod:`baseline_runner`); ``paper`` is the identifier's ``strategy: paper`` with
``config/identifier_paper.yaml``, two common factors scaling the prior
(:func:`direct.identify_paper`). Writes a Markdown table to ``results/bench_identify.md``
and prints it.
"""

import argparse
import dataclasses
from pathlib import Path
import sys
import time

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from baseline_runner import (run_least_squares)  # noqa: E402 (beside this script)
from direct import identify_paper, identify_poses  # noqa: E402
from natosc_ros.core import ArmDescription, find_config, load_arm  # noqa: E402
from natosc_ros.core.dynamics.base import base_parameters, link_scales  # noqa: E402
from natosc_ros.core.dynamics.base import nearest_parameters  # noqa: E402
from natosc_ros.core.dynamics.model import build_model, link_parameters  # noqa: E402
from natosc_ros.core.dynamics.model import planar_base_parameters  # noqa: E402
from natosc_ros.core.identification.metrics import planar_goal_errors  # noqa: E402
from natosc_ros.core.identification.metrics import pose_errors  # noqa: E402
from natosc_ros.core.identification.planning import PlanSettings  # noqa: E402
from natosc_ros.core.identification.strategy import PoseSettings  # noqa: E402
from sim_node.world import WorldOptions  # noqa: E402

ARMS = [('arm_1dof.yaml', 'arm_1dof.yaml'), ('arm_2dof.yaml', 'arm_2dof.yaml'),
        ('arm_2dof_unequal.yaml', 'arm_2dof_unequal_prior.yaml'),
        ('arm_3dof.yaml', 'arm_3dof.yaml'),
        ('arm_3dof_unequal.yaml', 'arm_3dof_unequal_prior.yaml')]
#: Arms of the any-arm table (the pose strategy): off-axis planar bars and 7-DOF URDF arms.
ANY_ARMS = [('arm_2dof_unequal.yaml', 'arm_2dof_unequal_prior.yaml'),
            ('arm_2dof_offaxis.yaml', 'arm_2dof_offaxis_prior.yaml'),
            ('arm_3dof_unequal.yaml', 'arm_3dof_unequal_prior.yaml'),
            ('arm_3dof_offaxis.yaml', 'arm_3dof_offaxis_prior.yaml'),
            ('iiwa.yaml', 'iiwa_prior.yaml'), ('panda.yaml', 'panda_prior.yaml')]
#: The any-arm table's conditions: a 1 kHz interface on physics ten times finer (the truth is
#: never the replay's own integrator); ``real arm`` is config/real_arm.yaml in lockstep with
#: one step of delay, and the identifier told the Coulomb friction to expect.
FINE = {'physics_substeps': 10}
REAL_ARM = dict(FINE, velocity_source='difference', velocity_cutoff=100.0,
                encoder_resolution=2e-5, position_noise=5e-5, effort_noise=0.01,
                viscous_friction=[0.02], coulomb_friction=[0.05], command_delay=1)
ANY_CONDITIONS = {
    'clean': {'options': FINE},
    'noisy': {'options': dict(FINE, position_noise=1e-4, viscous_friction=[0.02])},
    'real arm': {'options': REAL_ARM, 'coulomb': 0.05},
    'real arm, compensated': {'options': REAL_ARM, 'coulomb': 0.05, 'compensate': True},
    # Slower interfaces, physics still at 0.1 ms under them.
    'real arm, 500 Hz': {'options': dict(REAL_ARM, physics_substeps=20), 'coulomb': 0.05,
                         'time_step': 0.002},
    'real arm, 100 Hz': {'options': dict(REAL_ARM, physics_substeps=100), 'coulomb': 0.05,
                         'time_step': 0.01}}
CONDITIONS = {'clean': {}, 'noise': {'position_noise': 1e-4},
              'friction': {'viscous_friction': 0.02},
              'both': {'position_noise': 1e-4, 'viscous_friction': 0.02}}


def worst(identified: dict, truth: dict, prefix: str) -> float:
    """Give the worst relative error of the base parameters named ``prefix_k``."""
    return max(abs(identified[n] / truth[n] - 1.0) for n in truth
               if n.startswith(prefix) and abs(truth[n]) > 1e-12)


def paper_row(truth: ArmDescription, prior: ArmDescription, condition: str, exact: dict,
              options: WorldOptions) -> str:
    """
    Run the paper strategy on one arm and condition and format its row.

    :param truth: The simulated arm.
    :param prior: What the controller believes.
    :param condition: The condition's name.
    :param exact: The truth's base parameters ([kg.m], [kg.m^2]).
    :param options: Noise and friction of the simulated arm.
    :return: One Markdown table row; a stage that found no factor, or an error, is the note.
    """
    try:
        result = identify_paper(truth, prior, options)
    except Exception as err:  # noqa: B902 (a failed row is a result too)
        return (f'| {truth.name} | {condition} | paper | - | - | - | - | - | '
                f'failed: {str(err)[:90]} |')
    counts = (f'{result["experiments"]} | {result["simulated_seconds"]:.1f} | '
              f'{result["wall_seconds"]:.1f}')
    gravity, inertia = result['factors']
    fell = 'no fall' if result['fell_at'] is None else f'fell at {result["fell_at"]:.4f}'
    found = '' if gravity is None else f'fm {gravity:.4f} ({fell})'
    if result['failure']:
        # The gravity factor stays in the note: a failed inertia stage had found one.
        prefix = f'{found}; ' if found else ''
        return (f'| {truth.name} | {condition} | paper | - | - | {counts} | '
                f'{prefix}failed: {result["failure"][:90]} |')
    note = f'{found}, fi {inertia:.4f}'
    return (f'| {truth.name} | {condition} | paper | '
            f'{worst(result["base"], exact, "MZR"):.1e} | '
            f'{worst(result["base"], exact, "ZZR"):.1e} | {counts} | {note} |')


def pose_row(truth, prior, condition: str, exact: dict, options: WorldOptions):
    """
    Run the pose strategy on a planar arm; give its table row and simulated seconds.

    The pose strategy replays the continuous arm, so the truth is finer than its model: a
    1 kHz interface on pybullet at 10 substeps (0.1 ms), whatever the arm file's step.
    """
    fine = dataclasses.replace(options, **FINE)
    try:
        result = identify_poses(dataclasses.replace(truth, time_step=0.001),
                                dataclasses.replace(prior, time_step=0.001), fine)
    except Exception as err:  # noqa: B902 (a failed row is a result too)
        return (f'| {truth.name} | {condition} | poses | - | - | - | - | - | '
                f'failed: {str(err)[:90]} |'), None
    identification = result['identification']
    values = identification.base.as_dict(identification.fit.theta_b)
    seconds = result['simulated_seconds']
    return (f'| {truth.name} | {condition} | poses | '
            f'{worst(values, exact, "MZR"):.1e} | {worst(values, exact, "ZZR"):.1e} | '
            f'{result["experiments"]} | {seconds:.1f} | {result["wall_seconds"]:.1f} | '
            f'1 kHz, 0.1 ms physics |'), seconds


def any_arm_rows(truth_name: str, prior_name: str, condition: str, values: dict) -> list:
    """
    Identify one arm under one condition with the pose strategy and least squares.

    :param truth_name: The simulated arm file.
    :param prior_name: The controller's and the identifier's arm file.
    :param condition: The condition's name.
    :param values: The simulator's ``options``, the ``coulomb`` friction the identifier
        is told to expect [N.m], whether its law ``compensate``-s it, and the interface's
        ``time_step`` [s] (default 1 ms).
    :return: Markdown rows: prior, pose strategy, least squares at the same seconds.
    """
    dt = values.get('time_step', 0.001)
    truth = dataclasses.replace(load_arm(find_config(truth_name)), time_step=dt)
    prior = dataclasses.replace(load_arm(find_config(prior_name)), time_step=dt)
    options = WorldOptions(seed=1, **values['options'])
    settings = PoseSettings(plan=PlanSettings(coulomb=values.get('coulomb', 0.0),
                                              compensate=values.get('compensate', False)))
    model = build_model(truth)
    true_theta = link_parameters(model)
    prior_model = build_model(prior)
    prior_theta = link_parameters(prior_model)
    base = base_parameters(prior_model, planar=prior.is_planar)
    planar_truth = planar_base_parameters(truth) if truth.is_planar else None
    rows = []

    def row(method, theta, theta_b=None, counts='- | - | -', note=''):
        errors = pose_errors(model, true_theta, theta)
        goals = ''
        if planar_truth is not None and theta_b is not None:
            first, second = planar_goal_errors(base.as_dict(theta_b), planar_truth)
            goals = f'{first:.1e} / {second:.1e}'
        return (f'| {truth.name} | {condition} | {method} | {errors.gravity:.1e} | '
                f'{errors.mass_matrix:.1e} | {goals} | {counts} | {note} |')

    rows.append(row('prior', prior_theta))
    seconds = 24.0
    try:
        result = identify_poses(truth, prior, options, settings)
        identification = result['identification']
        fit = identification.fit
        nb = len(base.names)
        determined = fit.determined[:nb]
        relative = fit.std[:nb] / abs(fit.theta_b).clip(1e-12)
        seconds = result['simulated_seconds']
        note = (f'{int(determined.sum())}/{nb} determined, worst rel. std '
                f'{relative[determined].max():.1e}; rank {identification.plan.rank}, cond '
                f'{identification.plan.condition:.1e}; {identification.consistency.status}; '
                f'wall: plan {result["plan_seconds"]:.0f} s, fit {result["fit_seconds"]:.0f} s')
        validation = identification.validation
        if validation is not None:
            # The figure a real arm can show, beside the truth's errors of this row.
            note += (f'; validation {validation.identified.position_rms:.1e} rad rms, prior '
                     f'{validation.prior.position_rms:.1e}')
        rows.append(row('poses', identification.theta, fit.theta_b,
                        f'{result["experiments"]} | {seconds:.1f} | '
                        f'{result["wall_seconds"]:.0f}', note))
    except Exception as err:  # noqa: B902 (a failed row is a result too)
        rows.append(f'| {truth.name} | {condition} | poses | - | - | - | - | - | - | '
                    f'failed: {str(err)[:90]} |')
    try:
        start = time.monotonic()
        records = HERE.parent / 'results' / 'records'
        records.mkdir(parents=True, exist_ok=True)
        ls = run_least_squares(truth, prior, options, seconds,
                               record=str(records / f'{truth.name}_{condition}.npz'))
        theta = nearest_parameters(base, ls['theta_b'], prior_theta, link_scales(prior_model))
        rows.append(row('least squares', theta, ls['theta_b'],
                        f'1 | {ls["simulated_seconds"]:.1f} | {time.monotonic() - start:.0f}',
                        f'saturated {ls["saturated"]:.0%} of steps'))
    except Exception as err:  # noqa: B902
        rows.append(f'| {truth.name} | {condition} | least squares | - | - | - | - | - | - | '
                    f'failed: {str(err)[:90]} |')
    return rows


ANY_HEADER = ('| arm | condition | method | gravity-torque err | mass-matrix err | '
              'planar MZR,MXR / ZZR err | experiments | simulated s | wall s | note |\n'
              '|---|---|---|---|---|---|---|---|---|---|')


def main() -> int:
    """Run the table; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', default=str(HERE.parent / 'results' / 'bench_identify.md'))
    parser.add_argument('--arms', nargs='*', default=[a for a, _ in ARMS + ANY_ARMS])
    parser.add_argument('--conditions', nargs='*', default=list(ANY_CONDITIONS),
                        help='conditions of the any-arm table')
    parser.add_argument('--tables', nargs='*', default=['any', 'planar'],
                        help='any: the pose strategy on any arm; planar: the planar bars')
    args = parser.parse_args()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = '# Identification benchmark\n\n'
    if 'any' in args.tables:
        print(ANY_HEADER)
        any_rows = []
        for truth_name, prior_name in ANY_ARMS:
            if truth_name not in args.arms:
                continue
            for condition, values in ANY_CONDITIONS.items():
                if condition not in args.conditions:
                    continue
                for line in any_arm_rows(truth_name, prior_name, condition, values):
                    print(line, flush=True)
                    any_rows.append(line)
        text += ('## Any arm: the pose strategy against least squares\n\n'
                 'Errors of what a controller sees, against the simulated truth, over 200 '
                 'random poses within the joint limits (RMS of the per-pose relative error): '
                 'gravity torque |g~ - g| / |g| and mass matrix |A~ - A|_F / |A|_F. Planar '
                 'arms also give the worst base-parameter errors (MXR relative to max |MZR|). '
                 'Every arm runs a 1 kHz interface on pybullet at 10 substeps (0.1 ms) unless '
                 'the condition names a slower one (physics still at 0.1 ms): the '
                 'truth is finer than the replay. Noisy: 1e-4 rad on positions and viscous '
                 'friction 0.02 N.m.s/rad per joint. Real arm: config/real_arm.yaml in '
                 'lockstep (velocities differenced and filtered at 100 Hz, encoder 2e-5 rad, '
                 'noise 5e-5 rad, torque ripple 0.01 N.m, viscous 0.02 N.m.s/rad and Coulomb '
                 '0.05 N.m per joint) with one step of command delay; the identifier is told '
                 'to expect 0.05 N.m of Coulomb friction (compensated: its law also '
                 'compensates it, poses_coulomb_compensation). Least squares tracks a Fourier '
                 'excitation for as many simulated seconds as the pose strategy took, pairs '
                 'the measured positions with the efforts the arm reports and differentiates '
                 'them (with Coulomb columns where the arm has Coulomb friction).\n\n'
                 + ANY_HEADER + '\n' + '\n'.join(any_rows) + '\n\n')
        out.write_text(text)
    if 'planar' not in args.tables:
        print(f'\nwritten to {out}')
        return 0
    rows = []
    header = ('| arm | condition | method | gravity err | inertia err | experiments | '
              'simulated s | wall s | note |\n|---|---|---|---|---|---|---|---|---|')
    print(header)
    for truth_name, prior_name in ARMS:
        if truth_name not in args.arms:
            continue
        truth, prior = load_arm(find_config(truth_name)), load_arm(find_config(prior_name))
        exact = planar_base_parameters(truth)
        for condition, values in CONDITIONS.items():
            options = WorldOptions(
                position_noise=values.get('position_noise', 0.0), seed=1,
                viscous_friction=[values['viscous_friction']] * truth.dof
                if 'viscous_friction' in values else ())
            row, used = pose_row(truth, prior, condition, exact, options)
            print(row, flush=True)
            rows.append(row)
            # Least squares gets the pose strategy's seconds.
            seconds = used or 24.0
            start = time.monotonic()
            ls = run_least_squares(truth, prior, options, seconds)
            row = (f'| {truth.name} | {condition} | least squares | '
                   f'{worst(ls["base"], exact, "MZR"):.1e} | '
                   f'{worst(ls["base"], exact, "ZZR"):.1e} | 1 | '
                   f'{ls["simulated_seconds"]:.1f} | {time.monotonic() - start:.1f} | |')
            print(row, flush=True)
            rows.append(row)
            row = paper_row(truth, prior, condition, exact, options)
            print(row, flush=True)
            rows.append(row)
    out.write_text(text + '## Planar bars\n\nWorst relative error of the gravity (MZR) '
                   'and inertia (ZZR) base parameters against the simulated arm file. '
                   'Noise: 1e-4 rad on positions; friction: viscous 0.02 N.m.s/rad per '
                   'joint. Paper: fm and fi are the common gravity and inertia factors found, '
                   '"fell at" the highest gravity factor that fell.\n\n'
                   + header + '\n' + '\n'.join(rows) + '\n')
    print(f'\nwritten to {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
