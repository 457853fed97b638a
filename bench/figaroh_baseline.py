#!/usr/bin/env python3
"""
Fit FIGAROH 1.0.2 to the least-squares baseline's records: the same data, another toolbox.

Each record (``results/records/<arm>_<condition>.npz``, written by ``make bench-identify``
through :func:`baseline_runner.run_least_squares`) holds what a user has: the measured
positions ``q`` [rad] (with the position noise, if any), the measured velocities ``dq``
[rad/s] and the applied torques ``tau`` [N.m], sample ``k`` pairing ``q[k]`` with the torque
applied after it. The accelerations [rad/s^2] are differences of ``dq`` after a zero-phase
4th-order Butterworth low-pass at the record's ``cutoff``: by default the forward difference
``(dq[k+1] - dq[k]) / dt``, which is in step with that pairing (the simulator steps by
semi-implicit Euler; it equals the central second difference of ``q`` that the project's
least squares uses); ``--difference central`` gives ``(dq[k+1] - dq[k-1]) / (2 dt)``, half
a sample late, which shows up as a spurious viscous term (``-A w^2 dt / 2`` at frequency
``w``). ``q``, ``dq`` and ``tau`` are used as recorded, and ``3 / cutoff`` seconds are
dropped at either end (the filter's start-up, as the project's least squares does).

FIGAROH's low-level functions then run on these arrays with the prior URDF's kinematics:
``build_regressor_basic`` (standard regressor; with viscous ``fv`` and Coulomb ``fs``
friction columns on a record whose name contains ``noisy``: FIGAROH's ``has_friction`` adds
both), ``get_index_eliminate`` and ``build_regressor_reduced`` (unexcited columns),
``QRDecomposer.double_decomposition`` (base parameters by least squares), and
``physical_fit.build_problem`` with ``solve_exact_reconstruction``: the standard parameters
nearest to the prior (scaled norm) that reproduce the least-squares base parameters exactly,
every link's pseudo-inertia positive semidefinite (an SDP, PICOS with CVXOPT). If that is
not accepted, ``solve_direct_effort_fit`` (the same constraints, the torque residual instead
of the equality) is tried and named in the note. The estimate is judged with Pinocchio alone,
as ``natosc_ros.core.identification.metrics.pose_errors`` does it: over 200 random poses
within the joint limits (seed 0, 5 % off either stop), the RMS of
``|g_est - g_true| / |g_true|`` and ``|A_est - A_true|_F / |A_true|_F`` against the truth
URDF, for the prior and for FIGAROH's estimate.

Run it with a Python that has ``requirements-figaroh.txt`` (``make bench-figaroh`` makes
``.venv-figaroh``); it imports neither natosc_ros nor rclpy nor pybullet. A planar arm has
no URDF file; write one from the project side
(``load_arm(find_config('arm_2dof_offaxis.yaml')).urdf``) and pass it with ``--record``.
Prints one Markdown row per record, in the columns of ``bench_identify.ANY_HEADER``, and
writes them to ``results/bench_figaroh.md``.
"""

import argparse
import logging
from pathlib import Path
import sys
import time
import warnings

from figaroh.identification import physical_fit
from figaroh.identification.parameter import add_standard_additional_parameters
from figaroh.identification.parameter import get_standard_parameters
from figaroh.tools.qrdecomposition import QRDecomposer
from figaroh.tools.regressor import build_regressor_basic, build_regressor_reduced
from figaroh.tools.regressor import get_index_eliminate
import numpy as np
import pinocchio as pin
from scipy import signal

HERE = Path(__file__).resolve().parent
#: The columns of ``ANY_HEADER`` in bench/bench_identify.py.
HEADER = ('| arm | condition | method | gravity-torque err | mass-matrix err | '
          'planar MZR,MXR / ZZR err | experiments | simulated s | wall s | note |\n'
          '|---|---|---|---|---|---|---|---|---|---|')
METHOD = 'figaroh (least squares, physical fit)'
#: FIGAROH's order of a link's 10 parameters (Pinocchio's dynamic parameters).
INERTIAL_KEYS = ('m', 'mx', 'my', 'mz', 'Ixx', 'Ixy', 'Iyy', 'Ixz', 'Iyz', 'Izz')
#: Squared column norm below which ``get_index_eliminate`` drops a column [N.m^2, ...].
ELIMINATE_TOLERANCE = 1e-3
#: Rank tolerance of FIGAROH's QR decompositions [-].
QR_TOLERANCE = 1e-6
#: Filter edge dropped at each end of a record, in periods of the cut-off [-].
EDGE_PERIODS = 3.0
#: A pose where the true gravity torque is this small relative to the largest is balanced
#: and left out of the gravity error (as in the project's metrics).
BALANCED = 1e-9


def load_model(path: str) -> pin.Model:
    """
    Build a fixed-base Pinocchio model from a URDF file, gravity 9.81 m/s^2 along -z.

    :param path: The URDF file.
    :return: The model with the URDF's inertial parameters.
    """
    model = pin.buildModelFromUrdf(str(path))
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    return model


def standard_parameters(model: pin.Model, config: dict) -> dict:
    """
    Give FIGAROH's standard parameters of a model, in its regressor's column order.

    :param model: The Pinocchio model.
    :param config: FIGAROH's identification settings (``has_friction``, ``fv``, ``fs``).
    :return: Name to value ([kg], [kg.m], [kg.m^2], friction [N.m.s/rad], [N.m]).
    """
    params = get_standard_parameters(model, config)
    params.update(add_standard_additional_parameters(model, config))
    return params


def with_parameters(model: pin.Model, names: list, theta: np.ndarray) -> pin.Model:
    """
    Copy a model and set every link's inertia from a standard parameter vector.

    :param model: The model whose kinematics are kept.
    :param names: The parameter names (FIGAROH's, ``<key>_<joint>``).
    :param theta: Their values ([kg], [kg.m], [kg.m^2] about each joint frame).
    :return: The copy.
    """
    out = model.copy()
    for k, joint in enumerate(model.names[1:]):
        p10 = np.array([theta[names.index(f'{key}_{joint}')] for key in INERTIAL_KEYS])
        out.inertias[k + 1] = pin.Inertia.FromDynamicParameters(p10)
    return out


def sample_poses(model: pin.Model, count: int = 200, seed: int = 0,
                 margin: float = 0.05) -> np.ndarray:
    """
    Draw joint positions uniformly within the limits, as the project's ``sample_poses``.

    :param model: The model (its position limits [rad], clipped to +-pi).
    :param count: Number of poses.
    :param seed: Seed of the draw.
    :param margin: Share of each range left out at either end [-].
    :return: Joint positions, shape (count, nq) [rad].
    """
    lower = np.clip(np.asarray(model.lowerPositionLimit, dtype=float), -np.pi, np.pi)
    upper = np.clip(np.asarray(model.upperPositionLimit, dtype=float), -np.pi, np.pi)
    width = upper - lower
    rng = np.random.default_rng(seed)
    return rng.uniform(lower + margin * width, upper - margin * width,
                       size=(count, model.nq))


def pose_errors(truth: pin.Model, estimate: pin.Model, poses: np.ndarray) -> tuple:
    """
    Compare the gravity torque and the mass matrix of two models over poses.

    :param truth: The true model.
    :param estimate: The estimated model (same kinematics).
    :param poses: Joint positions, shape (k, nq) [rad].
    :return: (RMS of ``|g_est - g_true| / |g_true|``, RMS of
        ``|A_est - A_true|_F / |A_true|_F``) [-].
    """
    true_data, est_data = truth.createData(), estimate.createData()
    g_norm, g_diff, mass = [], [], []
    for q in poses:
        g_true = pin.computeGeneralizedGravity(truth, true_data, q).copy()
        g_est = pin.computeGeneralizedGravity(estimate, est_data, q).copy()
        a_true = pin.crba(truth, true_data, q).copy()
        a_est = pin.crba(estimate, est_data, q).copy()
        a_true = np.triu(a_true) + np.triu(a_true, 1).T
        a_est = np.triu(a_est) + np.triu(a_est, 1).T
        g_norm.append(np.linalg.norm(g_true))
        g_diff.append(np.linalg.norm(g_est - g_true))
        mass.append(np.linalg.norm(a_est - a_true, 'fro') / np.linalg.norm(a_true, 'fro'))
    g_norm, g_diff = np.array(g_norm), np.array(g_diff)
    loaded = g_norm > BALANCED * g_norm.max()
    gravity = g_diff[loaded] / g_norm[loaded] if loaded.any() else np.zeros(1)
    return float(np.sqrt(np.mean(gravity ** 2))), float(np.sqrt(np.mean(np.square(mass))))


def accelerations(dq: np.ndarray, dt: float, cutoff: float,
                  difference: str = 'forward') -> np.ndarray:
    """
    Differentiate measured velocities after a zero-phase low-pass filter.

    :param dq: Velocities at uniform times, shape (m, n) [rad/s].
    :param dt: Sampling interval [s].
    :param cutoff: Cut-off of the 4th-order Butterworth filter, run forward and back [Hz].
    :param difference: ``forward``: ``(dq[k+1] - dq[k]) / dt``, in step with the record's
        pairing (the simulator's semi-implicit Euler step; the central second difference of
        q); ``central``: ``(dq[k+1] - dq[k-1]) / (2 dt)``, half a sample late.
    :return: The accelerations at samples 1..m-2, shape (m-2, n) [rad/s^2].
    """
    b, a = signal.butter(4, cutoff / (0.5 / dt))
    smooth = signal.filtfilt(b, a, dq, axis=0)
    if difference == 'central':
        return (smooth[2:] - smooth[:-2]) / (2.0 * dt)
    return (smooth[2:] - smooth[1:-1]) / dt


def identify(record: Path, prior_urdf: str, truth_urdf: str,
             difference: str = 'forward') -> tuple:
    """
    Fit one record with FIGAROH and judge the estimate against the truth.

    :param record: The ``.npz`` record (``t`` [s], ``q`` [rad], ``dq`` [rad/s], ``tau``
        [N.m], ``dt`` [s], ``cutoff`` [Hz]), named ``<arm>_<condition>.npz``.
    :param prior_urdf: The URDF the identification starts from (kinematics and prior).
    :param truth_urdf: The simulated arm's URDF (only for the errors).
    :param difference: How ddq comes from the filtered dq (:func:`accelerations`).
    :return: (one Markdown row, a summary: ``objective``, ``accepted``, ``errors`` of the
        estimate or None and ``prior`` errors, each (gravity, mass matrix) [-]).
    """
    arm, _, condition = record.stem.rpartition('_')
    data = np.load(record)
    t, q, dq, tau = data['t'], data['q'], data['dq'], data['tau']
    dt, cutoff = float(data['dt']), float(data['cutoff'])
    prior, truth = load_model(prior_urdf), load_model(truth_urdf)
    if list(prior.names) != list(truth.names) or prior.nv != q.shape[1]:
        raise ValueError(f'{record.name}: joints of {prior_urdf}, {truth_urdf} and the '
                         f'record differ')
    n = prior.nv
    joints = list(prior.names[1:])
    friction = 'noisy' in record.stem
    start = time.perf_counter()

    # The data: measured q, dq; ddq from the filtered dq; applied tau; filter edges dropped.
    ddq = accelerations(dq, dt, cutoff, difference)
    keep = np.arange(1, t.size - 1)
    edge = EDGE_PERIODS / cutoff
    keep = keep[(t[keep] >= t[0] + edge) & (t[keep] <= t[-1] - edge)]
    config = {'act_idxv': list(range(n)), 'has_friction': friction,
              'has_actuator_inertia': False, 'has_joint_offset': False,
              'is_joint_torques': True, 'is_external_wrench': False,
              'fv': [0.0] * n, 'fs': [0.0] * n}
    robot = pin.RobotWrapper(prior)
    regressor = build_regressor_basic(robot, q[keep], dq[keep], ddq[keep - 1], config)
    effort = tau[keep].T.reshape(-1)  # joint-major, as FIGAROH stacks the rows
    prior_params = standard_parameters(prior, config)
    truth_params = standard_parameters(truth, config)  # friction: 0, not compared
    names = list(prior_params)

    # FIGAROH's base parameters by least squares.
    eliminated, remaining = get_index_eliminate(regressor, prior_params,
                                                tol_e=ELIMINATE_TOLERANCE)
    decomposer = QRDecomposer(tolerance=QR_TOLERANCE)
    w_base, _, expressions, phi_b, phi_true = decomposer.double_decomposition(
        effort, build_regressor_reduced(regressor, eliminated), remaining, truth_params)
    residual = float(np.sqrt(np.mean((effort - w_base @ phi_b) ** 2)))
    inertial = np.array([not e.startswith(('fv_', 'fs_')) for e in expressions])
    base_error = (np.linalg.norm((phi_b - phi_true)[inertial])
                  / np.linalg.norm(np.asarray(phi_true)[inertial]))

    # FIGAROH's physically consistent standard parameters nearest to the prior.
    problem = physical_fit.build_problem(
        regressor, effort, names, joints,
        prior=np.array([prior_params[k] for k in names]), qr_tol=QR_TOLERANCE)
    fit = physical_fit.solve_exact_reconstruction(problem, solver='cvxopt')
    objective = 'exact_reconstruction'
    if not fit.accepted:
        failed = f'exact_reconstruction {fit.solver_status} ({fit.exception})'
        fit = physical_fit.solve_direct_effort_fit(problem, solver='cvxopt')
        objective = f'{failed}, so direct_effort_fit'
    wall = time.perf_counter() - start

    poses = sample_poses(truth)
    prior_errors = pose_errors(truth, prior, poses)
    note = (f'{len(phi_b)} base params, base LS rel. err {base_error:.1e}, torque resid. '
            f'{residual:.1e} N.m; {objective} {fit.solver_status}, '
            f'{"accepted" if fit.accepted else "not accepted"}')
    if friction and fit.theta is not None:
        theta = dict(zip(problem.params_std, fit.theta))
        viscous = np.array([theta[f'fv_{j}'] for j in joints])
        coulomb = np.array([theta[f'fs_{j}'] for j in joints])
        note += (f'; fv {viscous.min():.4f}..{viscous.max():.4f} N.m.s/rad, '
                 f'max |fs| {np.abs(coulomb).max():.1e} N.m')
    note += f'; prior: {prior_errors[0]:.1e}, {prior_errors[1]:.1e}'
    errors, gravity, mass = None, '-', '-'
    if fit.theta is not None:
        estimate = with_parameters(prior, list(problem.params_std), fit.theta)
        errors = pose_errors(truth, estimate, poses)
        gravity, mass = (f'{e:.1e}' for e in errors)
    row = (f'| {arm} | {condition} | {METHOD} | {gravity} | {mass} | | 1 | '
           f'{(t.size * dt):.1f} | {wall:.0f} | {note} |')
    return row, {'objective': fit.objective, 'accepted': fit.accepted, 'errors': errors,
                 'prior': prior_errors}


def summary(results: list, failed: int) -> str:
    """
    Say in one sentence what the fits got.

    :param results: The summaries :func:`identify` gave.
    :param failed: Number of records whose fit raised.
    :return: The sentence.
    """
    fitted = [r for r in results if r['errors'] is not None]
    text = f'Got, on {len(results) + failed} records'
    if fitted:
        gravity = [r['errors'][0] for r in fitted]
        mass = [r['errors'][1] for r in fitted]
        text += (f': gravity-torque errors {min(gravity):.1e} to {max(gravity):.1e} and '
                 f'mass-matrix errors {min(mass):.1e} to {max(mass):.1e} (the prior: '
                 f'{min(r["prior"][0] for r in fitted):.1e} to '
                 f'{max(r["prior"][0] for r in fitted):.1e} and '
                 f'{min(r["prior"][1] for r in fitted):.1e} to '
                 f'{max(r["prior"][1] for r in fitted):.1e})')
    exact = sum(r['accepted'] and r['objective'] == 'exact_reconstruction' for r in results)
    direct = sum(r['accepted'] and r['objective'] == 'direct_effort_fit' for r in results)
    text += f'; solve_exact_reconstruction accepted on {exact}'
    if direct:
        text += f', solve_direct_effort_fit on {direct}'
    if failed:
        text += f'; {failed} failed (the row says why)'
    return text + '.'


PARAGRAPH = (
    'FIGAROH {version} (Pinocchio {pin}) on the records of `make bench-identify`: the '
    'measured q and dq, ddq from the {difference} differences of dq after a zero-phase '
    "4th-order Butterworth low-pass at the record's cut-off (scipy `filtfilt`; {why}), the "
    'applied torques unfiltered, 3 / cut-off seconds dropped at either end. What ran: '
    '`tools.regressor.build_regressor_basic` on the prior URDF (noisy records with '
    '`has_friction`, which adds a viscous fv and a Coulomb fs column per joint; the truth '
    'has only viscous friction), `get_index_eliminate` and `build_regressor_reduced` '
    '(squared column norm < {tol_e:g}), `tools.qrdecomposition.QRDecomposer.'
    'double_decomposition` (base parameters by unweighted least squares, tolerance '
    "{tol_qr:g}; the note gives their relative error against the truth's inertial base "
    'parameters and the torque residual), then `identification.physical_fit.build_problem` '
    'and `solve_exact_reconstruction` (PICOS + CVXOPT): the standard parameters nearest to '
    "the prior that reproduce the least-squares base parameters exactly with every link's "
    'pseudo-inertia positive semidefinite (`solve_direct_effort_fit` when that is not '
    'accepted; the note says which). Errors: Pinocchio alone, the same 200 poses (seed 0) '
    'and formulas as the any-arm table of bench_identify.md, against the truth URDF; the '
    "prior's errors end the note. Wall s is FIGAROH's time from the record to the fit; "
    "simulated s is the record's length (the simulation ran in `make bench-identify`). "
    "Where the API did not take our data: FIGAROH's own differentiation "
    '(`calculate_first_second_order_differentiation`) uses forward differences of q, half a '
    'sample out of step with q, and drops two samples, so it was not used; its class pipeline '
    '(`BaseIdentification`) needs a YAML file and a subclass to load arrays, and filters the '
    'kinematics but not the torques, so the low-level functions were called instead; its '
    'friction model has no viscous-only option, so fs was identified too; the planar arms '
    'have no URDF file and are left out.')

WHY = {'forward': "(dq[k+1] - dq[k]) / dt, in step with the record's pairing of q[k] and "
                  "tau[k] under the simulator's semi-implicit Euler step; central "
                  'differences, half a sample late, gave 6 to 23 times the errors on the '
                  'panda and iiwa records and a '
                  'spurious viscous term',
       'central': "(dq[k+1] - dq[k-1]) / (2 dt), half a sample late against the record's "
                  'pairing: a spurious viscous term of -A w^2 dt / 2'}


def main(argv=None) -> int:
    """
    Fit every record given and write the table.

    :param argv: Command line arguments; default ``sys.argv[1:]``.
    :return: Exit status: 0, or 1 if no record was found.
    """
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('records', nargs='*', help='records fitted with --prior-urdf and '
                        '--truth-urdf')
    parser.add_argument('--prior-urdf', help='prior URDF of the positional records')
    parser.add_argument('--truth-urdf', help='truth URDF of the positional records')
    parser.add_argument('--record', nargs=3, action='append', default=[],
                        metavar=('NPZ', 'PRIOR_URDF', 'TRUTH_URDF'),
                        help='a record with its own URDFs (repeatable)')
    parser.add_argument('--difference', choices=('forward', 'central'), default='forward',
                        help='ddq from the filtered dq: forward (in step with the record) '
                        'or central (half a sample late)')
    parser.add_argument('--out', default=str(HERE.parent / 'results' / 'bench_figaroh.md'))
    args = parser.parse_args(argv)
    if args.records and not (args.prior_urdf and args.truth_urdf):
        parser.error('positional records need --prior-urdf and --truth-urdf')
    jobs = [(r, args.prior_urdf, args.truth_urdf) for r in args.records] + args.record
    if not jobs:
        parser.error('no record given')
    warnings.filterwarnings('ignore')
    logging.basicConfig(level=logging.ERROR)
    import figaroh

    print(HEADER, flush=True)
    rows, results, failed = [], [], 0
    for path, prior_urdf, truth_urdf in jobs:
        record = Path(path)
        if not record.is_file():
            print(f'{record}: missing; run make bench-identify first', file=sys.stderr)
            continue
        try:
            row, result = identify(record, prior_urdf, truth_urdf, args.difference)
            results.append(result)
        except Exception as err:  # noqa: B902 (a failed row is a result too)
            arm, _, condition = record.stem.rpartition('_')
            row = f'| {arm} | {condition} | {METHOD} | - | - | | 1 | - | - | failed: {err} |'
            failed += 1
        print(row, flush=True)
        rows.append(row)
    if not rows:
        return 1
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    paragraph = PARAGRAPH.format(version=getattr(figaroh, '__version__', '1.0.2'),
                                 pin=pin.__version__, tol_e=ELIMINATE_TOLERANCE,
                                 tol_qr=QR_TOLERANCE, difference=args.difference,
                                 why=WHY[args.difference])
    out.write_text('# FIGAROH on the least-squares records\n\n' + paragraph + ' '
                   + summary(results, failed) + '\n\n'
                   + HEADER + '\n' + '\n'.join(rows) + '\n')
    print(f'\nwritten to {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
