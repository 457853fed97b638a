#!/usr/bin/env python3
"""
Run the least-squares baseline on the simulated arm: excite, record, identify.

The controller knows only the prior arm; the simulator is the truth. The arm tracks a
periodic Fourier excitation with computed torque on the prior, and least squares on the
measured positions and applied torques gives the base parameters
(:mod:`natosc_ros.core.baseline`).

As a script (after ``make install``, or with the checkout on ``PYTHONPATH``) it prints the
identified base parameters beside the truth as JSON, e.g.
``bench/baseline_runner.py --arm arm_2dof --seconds 20 --noise 1e-4``.
"""

import argparse
import json
import sys
import time
from typing import Optional

from natosc_ros.core import ArmDescription, find_config, load_arm
from natosc_ros.core.baseline import (fourier_excitation, FourierExcitation, least_squares,
                                      tracking_torque)
from natosc_ros.core.dynamics.base import base_parameters
from natosc_ros.core.dynamics.model import ArmModel, build_model
import numpy as np
from sim_node.world import ArmWorld, WorldOptions

#: Tracking gains: a closed-loop natural frequency of 10 rad/s, critically damped.
KP = 100.0  # [1/s^2]
KV = 20.0  # [1/s]
#: Period the excitation aims for [s]: short enough to excite the inertias well above the
#: position noise, long enough to keep the 2-DOF bars' torques near 4 N.m of 10.
TARGET_PERIOD = 2.5
#: Filter cut-off as a multiple of the highest harmonic: lower cuts into the excitation,
#: higher lets in noise that the second difference amplifies (its rms grows as f^2.5).
CUTOFF_FACTOR = 3.0
#: Share of the effort limit the prior's feed-forward torque may use; the rest is left to
#: the feedback on the prior's error.
TORQUE_SHARE = 0.8


def planned_excitation(arm: ArmDescription, model: ArmModel, seconds: float, seed: int,
                       amplitude: float, center: Optional[np.ndarray] = None
                       ) -> FourierExcitation:
    """
    Choose a periodic excitation that fits the record and the effort limits.

    :param arm: The arm the controller knows (prior).
    :param model: Its model.
    :param seconds: Record length [s]; the period divides it.
    :param seed: Seed of the coefficients.
    :param amplitude: Largest excursion to start from [rad]; shrunk until the prior's
        feed-forward torque stays within ``TORQUE_SHARE`` of the limits.
    :param center: Mean position of each joint [rad]; default zeros (upright bars).
    :return: The excitation.
    """
    period = seconds / max(1, round(seconds / TARGET_PERIOD))
    grid = np.arange(0.0, period, arm.time_step)
    limits = np.asarray(arm.effort_limits, dtype=float)
    while True:
        excitation = fourier_excitation(arm.dof, period, amplitude=amplitude, seed=seed,
                                        center=center)
        q, dq, ddq = excitation.at(grid)
        peak = np.abs([model.inverse_dynamics(*state) for state in zip(q, dq, ddq)]).max(axis=0)
        if np.all(peak <= TORQUE_SHARE * limits) or amplitude < 0.05:
            return excitation
        amplitude *= 0.8


def run_least_squares(truth_arm: ArmDescription, prior_arm: ArmDescription,
                      options: WorldOptions, seconds: float, seed: int = 0,
                      viscous: Optional[bool] = None, amplitude: float = 0.5,
                      record: Optional[str] = None) -> dict:
    """
    Identify the base parameters of the true arm by least squares on a tracked excitation.

    :param truth_arm: The simulated arm.
    :param prior_arm: What the controller knows (same kinematics, other inertias).
    :param options: The simulator's noise and friction.
    :param seconds: Simulated time of the record [s].
    :param seed: Seed of the excitation's coefficients.
    :param viscous: Identify viscous friction too; default: when the options have some.
        Coulomb friction is identified when the options have some.
    :param amplitude: Largest excursion of each joint from its centre [rad]; on an arm with
        joint limits, at most 35 % of the narrowest half range.
    :param record: Write the record to this ``.npz`` file (``t`` [s], ``q`` [rad], ``dq``
        [rad/s] as measured, ``tau`` [N.m] applied, ``dt`` [s], ``cutoff`` [Hz]), so that
        another tool can fit the same data.
    :return: ``base`` (name to value, [kg.m], [kg.m^2]), ``theta_b`` (the same, in the base
        set's order), ``viscous`` (per joint
        [N.m.s/rad] or None), ``simulated_seconds``, ``wall_seconds``, ``steps``,
        ``rms_torque_residual`` (over all joints [N.m]), ``period`` [s], ``amplitude`` [rad],
        ``cutoff`` [Hz], ``saturated`` (share of steps with a clamped joint).
    """
    if viscous is None:
        viscous = bool(np.any(np.asarray(options.viscous_friction, dtype=float) > 0.0))
    coulomb = bool(np.any(np.asarray(options.coulomb_friction, dtype=float) > 0.0))
    start = time.perf_counter()
    model = ArmModel(prior_arm)
    pin_model = build_model(prior_arm)
    base = base_parameters(pin_model, planar=prior_arm.is_planar)
    center = None
    if not prior_arm.is_planar:
        # Around the middle of the joint ranges: an arm's q = 0 may lie outside them.
        lower, upper = pin_model.lowerPositionLimit, pin_model.upperPositionLimit
        center = 0.5 * (lower + upper)
        amplitude = min(amplitude, 0.35 * float(np.min(upper - lower)) / 2.0)
    excitation = planned_excitation(prior_arm, model, seconds, seed, amplitude, center)
    steps = int(round(seconds / truth_arm.time_step))
    times, positions, velocities, torques, clamped = [], [], [], [], 0
    with ArmWorld(truth_arm, options=options) as world:
        state = world.reset(excitation.at(0.0)[0])
        dt = world.time_step
        for k in range(steps):
            qd, dqd, ddqd = excitation.at(k * dt)
            command = tracking_torque(model, state.position, state.velocity, qd, dqd, ddqd,
                                      KP, KV)
            tau = world.clamp(command)
            clamped += int(np.any(tau != command))
            # The pair (q_k, tau_k): the torque applied after the position was measured, as
            # the arm reports it (joint_states.effort of the next state): a delayed command
            # is paired with the step it acted in.
            times.append(k * dt)
            positions.append(state.position)
            velocities.append(state.velocity)
            state = world.step(tau)
            torques.append(state.effort)
    cutoff = CUTOFF_FACTOR * excitation.highest_frequency
    if record is not None:
        np.savez(record, t=np.array(times), q=np.array(positions), dq=np.array(velocities),
                 tau=np.array(torques), dt=truth_arm.time_step, cutoff=cutoff)
    result = least_squares(base, pin_model, pin_model.createData(), np.array(times),
                           np.array(positions), np.array(torques), cutoff=cutoff,
                           viscous=viscous, weighted=True, coulomb=coulomb)
    residual = float(np.sqrt(np.mean(result.residual_rms ** 2)))
    return {
        'base': base.as_dict(result.theta_b),
        'theta_b': result.theta_b,
        'viscous': None if result.viscous is None else result.viscous.tolist(),
        'simulated_seconds': steps * truth_arm.time_step,
        'wall_seconds': time.perf_counter() - start,
        'steps': steps,
        'rms_torque_residual': residual,
        'period': excitation.period,
        'amplitude': float(np.abs(excitation.at(np.arange(0.0, excitation.period, dt))[0]
                                  - excitation.center).max()),
        'cutoff': cutoff,
        'saturated': clamped / steps,
    }


def main(argv=None) -> int:
    """
    Run the baseline once and print it beside the truth as JSON.

    :param argv: Command line arguments; default ``sys.argv[1:]``.
    :return: Exit status.
    """
    from natosc_ros.core.dynamics.model import planar_base_parameters

    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--arm', default='arm_2dof', help='arm file or config name')
    parser.add_argument('--seconds', type=float, default=20.0, help='record length [s]')
    parser.add_argument('--noise', type=float, default=0.0, help='position noise [rad]')
    parser.add_argument('--viscous', type=float, default=0.0,
                        help='viscous friction on every joint [N.m.s/rad]')
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)
    arm = load_arm(find_config(args.arm))
    options = WorldOptions(position_noise=args.noise, seed=args.seed,
                           viscous_friction=[args.viscous] * arm.dof if args.viscous else ())
    report = run_least_squares(arm, arm, options, args.seconds, seed=args.seed)
    if arm.is_planar:
        report['truth'] = dict(planar_base_parameters(arm))
    print(json.dumps(report, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
