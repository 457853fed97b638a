r"""
The standard baseline: least-squares identification on a periodic excitation.

The arm tracks a Fourier trajectory (Swevers et al. 1997) with computed torque on the prior
model; the base parameters then follow from ordinary least squares on the stacked base
regressor, ``tau = Y_b(q, dq, ddq) theta_b`` (:mod:`natosc_ros.core.dynamics.base`), with
velocities and accelerations differentiated from the measured positions only.

Time alignment. The simulator integrates with semi-implicit Euler: from state ``k`` the torque
``tau_k`` gives ``dq_{k+1} = dq_k + dt ddq_k`` and then ``q_{k+1} = q_k + dt dq_{k+1}``, with
``tau_k = A(q_k) ddq_k + c(q_k, dq_k) + g(q_k)``. Positions alone therefore give, exactly,
``dq_k = (q_k - q_{k-1}) / dt`` (backward) and ``ddq_k = (q_{k+1} - 2 q_k + q_{k-1}) / dt^2``
(central): sample ``k`` pairs ``q_k`` with the torque applied *after* it. A continuous-time
reading (central velocity) would be off by half a step, a relative error of order
``dt omega`` in the velocity terms.
"""

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np
import pinocchio as pin
from scipy import signal

from .dynamics.base import BaseParameters
from .dynamics.model import ArmModel
from .exceptions import NatoscError

# Points per period of the highest harmonic when checking the excursion: the maximum between
# grid points then exceeds the grid's by at most amplitude * (pi / 1000)^2 / 2, 5e-6 relative.
_GRID_PER_CYCLE = 1000


@dataclass(frozen=True, eq=False)
class FourierExcitation:
    """
    A periodic excitation: per joint a finite Fourier series about a centre.

    ``q_i(t) = q0_i + sum_l a_il / (w l) sin(w l t) - b_il / (w l) cos(w l t)``, ``l = 1..H``
    (Swevers et al.): ``q0`` is the mean of ``q`` over a period.

    :ivar frequency: Base angular frequency ``w`` [rad/s]; the period is ``2 pi / w`` [s].
    :ivar a: Sine coefficients of the velocity, shape (n, H) [rad/s].
    :ivar b: Cosine coefficients of the velocity, shape (n, H) [rad/s].
    :ivar center: ``q0``, the mean position of each joint [rad].
    """

    frequency: float
    a: np.ndarray
    b: np.ndarray
    center: np.ndarray

    @property
    def period(self) -> float:
        """
        Give the period.

        :return: ``2 pi / w`` [s].
        """
        return 2.0 * np.pi / self.frequency

    @property
    def highest_frequency(self) -> float:
        """
        Give the frequency of the highest harmonic.

        :return: ``H w / (2 pi)`` [Hz].
        """
        return self.a.shape[1] * self.frequency / (2.0 * np.pi)

    def at(self, t) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Evaluate the trajectory and its analytic derivatives.

        :param t: Time, a scalar or an array of m times [s].
        :return: ``(q, dq, ddq)`` [rad], [rad/s], [rad/s^2]; shape (n,) for a scalar time,
            (m, n) for an array.
        """
        times = np.asarray(t, dtype=float)
        wl = self.frequency * np.arange(1, self.a.shape[1] + 1)
        phase = np.multiply.outer(np.atleast_1d(times), wl)
        sin, cos = np.sin(phase), np.cos(phase)
        q = self.center + sin @ (self.a / wl).T - cos @ (self.b / wl).T
        dq = cos @ self.a.T + sin @ self.b.T
        ddq = -sin @ (self.a * wl).T + cos @ (self.b * wl).T
        if times.ndim == 0:
            return q[0], dq[0], ddq[0]
        return q, dq, ddq


def fourier_excitation(dof: int, period: float, harmonics: int = 5, amplitude: float = 0.5,
                       seed: int = 0, center: Optional[np.ndarray] = None
                       ) -> FourierExcitation:
    """
    Draw a random Fourier excitation that starts at rest and stays within an amplitude.

    The coefficients are uniform in [-1, 1] weighted by ``1 / l`` (so the high harmonics do
    not dominate the accelerations), then constrained to ``sum_l a_il = 0`` and
    ``sum_l l b_il = 0``: velocity and acceleration are zero at ``t = 0``, where a reset leaves
    the arm. Each joint is then scaled so that its largest excursion from the centre, on a fine
    grid over one period, is ``amplitude``.

    :param dof: Number of joints.
    :param period: Period of the base harmonic [s].
    :param harmonics: Number of harmonics ``H`` (at least 2, for the constraints).
    :param amplitude: Largest excursion of every joint from the centre [rad].
    :param seed: Seed of the coefficients.
    :param center: Mean position of each joint [rad]; default zeros (upright bars).
    :return: The excitation.
    :raises NatoscError: On a non-positive period or amplitude, or fewer than 2 harmonics.
    """
    if not (period > 0.0 and amplitude > 0.0 and harmonics >= 2 and dof >= 1):
        raise NatoscError(f'Fourier excitation: need period > 0 s, amplitude > 0 rad, at least '
                          f'2 harmonics and 1 joint; got {period}, {amplitude}, {harmonics}, '
                          f'{dof}')
    rng = np.random.default_rng(seed)
    order = np.arange(1, harmonics + 1, dtype=float)
    a = rng.uniform(-1.0, 1.0, (dof, harmonics)) / order
    b = rng.uniform(-1.0, 1.0, (dof, harmonics)) / order
    # Project onto the rest constraints: dq(0) = sum_l a_l, ddq(0) = w sum_l l b_l.
    a -= a.mean(axis=1, keepdims=True)
    b -= np.outer(b @ order, order) / (order @ order)
    q0 = np.zeros(dof) if center is None else np.asarray(center, dtype=float).reshape(dof)
    unit = FourierExcitation(2.0 * np.pi / period, a, b, q0)
    grid = np.linspace(0.0, period, _GRID_PER_CYCLE * harmonics, endpoint=False)
    reach = np.abs(unit.at(grid)[0] - q0).max(axis=0)
    scale = (amplitude / reach)[:, None]
    return FourierExcitation(unit.frequency, a * scale, b * scale, q0)


def tracking_torque(model: ArmModel, q: np.ndarray, dq: np.ndarray, qd: np.ndarray,
                    dqd: np.ndarray, ddqd: np.ndarray, kp: float, kv: float) -> np.ndarray:
    """
    Compute the computed-torque command that tracks a trajectory on the estimated model.

    ``tau = A~(q) (ddqd + kv (dqd - dq) + kp (qd - q)) + c~(q, dq) + g~(q)``.

    :param model: The controller's model (prior or estimated parameters).
    :param q: Measured joint positions [rad].
    :param dq: Joint velocities [rad/s].
    :param qd: Desired positions [rad].
    :param dqd: Desired velocities [rad/s].
    :param ddqd: Desired accelerations [rad/s^2].
    :param kp: Position gain [1/s^2].
    :param kv: Velocity gain [1/s].
    :return: Joint torques [N.m] (not clamped).
    """
    u = ddqd + kv * (dqd - dq) + kp * (qd - q)
    return model.inverse_dynamics(q, dq, u)


@dataclass(frozen=True, eq=False)
class LeastSquaresResult:
    """
    The outcome of a least-squares identification.

    :ivar theta_b: Base parameters in the order of ``base.names`` ([kg], [kg.m], [kg.m^2]).
    :ivar std: Their standard deviations, from the residual (same units; an underestimate on
        filtered data, whose residuals are correlated over the filter's window).
    :ivar viscous: Viscous friction per joint [N.m.s/rad], or None if not identified.
    :ivar viscous_std: Its standard deviations [N.m.s/rad], or None.
    :ivar coulomb: Coulomb friction per joint [N.m], or None if not identified.
    :ivar offset: Torque offset per joint the drive adds to every command [N.m], or None if
        not identified.
    :ivar residual_rms: Root mean square of the torque residual per joint [N.m].
    :ivar samples: Number of time samples in the regression.
    """

    theta_b: np.ndarray
    std: np.ndarray
    viscous: Optional[np.ndarray]
    viscous_std: Optional[np.ndarray]
    residual_rms: np.ndarray
    samples: int
    coulomb: Optional[np.ndarray] = None
    offset: Optional[np.ndarray] = None


def low_pass(x: np.ndarray, dt: float, cutoff: float, order: int = 4) -> np.ndarray:
    """
    Filter samples with a zero-phase Butterworth low-pass (forward and backward).

    :param x: Samples along axis 0, shape (m, ...).
    :param dt: Sampling interval [s].
    :param cutoff: Cut-off frequency [Hz], below the Nyquist frequency ``1 / (2 dt)``.
    :param order: Order of the one-way filter (the two passes double it).
    :return: The filtered samples, same shape.
    :raises NatoscError: If the cut-off is not below the Nyquist frequency.
    """
    nyquist = 0.5 / dt
    if not 0.0 < cutoff < nyquist:
        raise NatoscError(f'cut-off must be in (0, {nyquist}) Hz, got {cutoff}')
    sos = signal.butter(order, cutoff / nyquist, output='sos')
    return signal.sosfiltfilt(sos, x, axis=0)


def differentiate(q: np.ndarray, dt: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Differentiate sampled positions as semi-implicit Euler does (module docstring).

    :param q: Positions at uniform times, shape (m, n) [rad].
    :param dt: Sampling interval [s].
    :return: ``(dq, ddq)`` at samples 1..m-2, shape (m-2, n): backward first difference
        [rad/s] and central second difference [rad/s^2].
    """
    dq = (q[1:-1] - q[:-2]) / dt
    ddq = (q[2:] - 2.0 * q[1:-1] + q[:-2]) / (dt * dt)
    return dq, ddq


def least_squares(base: BaseParameters, model: pin.Model, data: pin.Data, t: np.ndarray,
                  q: np.ndarray, tau: np.ndarray, cutoff: Optional[float] = None,
                  viscous: bool = False, weighted: bool = False, order: int = 4,
                  edge: Optional[float] = None, coulomb: bool = False,
                  offset: bool = False) -> LeastSquaresResult:
    """
    Identify the base parameters by least squares from measured positions and torques.

    Sample ``k`` pairs the position ``q[k]`` measured at ``t[k]`` with the torque ``tau[k]``
    applied from ``t[k]`` to ``t[k+1]`` (the effort ``ArmWorld.step`` reports in the state at
    ``t[k+1]``). Positions and torques pass the same zero-phase low-pass filter, so that the
    filter's small passband gain error cancels between the two sides; velocities and
    accelerations then come from the filtered positions by :func:`differentiate`. The samples
    within ``edge`` of either end, where the filter's start-up transient lives, are dropped.

    :param base: The base parameter set.
    :param model: The Pinocchio model it was found for (kinematics; inertias unused).
    :param data: Its data.
    :param t: Sample times, uniform, shape (m,) [s].
    :param q: Measured joint positions, shape (m, n) [rad].
    :param tau: Applied joint torques, shape (m, n) [N.m].
    :param cutoff: Filter cut-off [Hz], a few times the excitation's highest harmonic
        (``3 * excitation.highest_frequency`` is best on the 2-DOF bars with 1e-4 rad of
        noise); None: no filter, exact on noise-free data.
    :param viscous: Also identify a viscous friction ``b_i dq_i`` per joint.
    :param weighted: Weight each joint's rows by the inverse of its residual rms from a first,
        unweighted solution (joints with different torque scales count alike).
    :param order: Order of the one-way Butterworth filter.
    :param edge: Time dropped at each end [s]; default 3 / cutoff with a filter, else none.
    :param coulomb: Also identify a Coulomb friction ``c_i sign(dq_i)`` per joint.
    :param offset: Also identify a torque offset ``o_i`` per joint, which the drive adds to
        the torque given (``tau + o`` acts): its column is ``-e_i``. The base set's
        armatures (``base.armature``) are its own columns already.
    :return: The estimates, their standard deviations and the residual.
    :raises NatoscError: On inconsistent shapes, non-uniform times or too few samples.
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float).reshape(t.size, -1)
    tau = np.asarray(tau, dtype=float).reshape(t.size, -1)
    n = q.shape[1]
    if n != model.nv or t.size < 3:
        raise NatoscError(f'least squares: expected {model.nv} joints and 3 samples or more, '
                          f'got shape {q.shape}')
    steps = np.diff(t)
    dt = float(steps.mean())
    if not np.allclose(steps, dt, rtol=1e-6, atol=1e-9):
        raise NatoscError('least squares: the sample times must be uniform')
    if cutoff is not None:
        q, tau = low_pass(q, dt, cutoff, order), low_pass(tau, dt, cutoff, order)
    dq, ddq = differentiate(q, dt)
    skip = edge if edge is not None else (3.0 / cutoff if cutoff is not None else 0.0)
    keep = np.arange(1, t.size - 1)
    keep = keep[(t[keep] >= t[0] + skip) & (t[keep] <= t[-1] - skip)]
    if keep.size * n < base.projection.shape[0] + n * (viscous + coulomb + offset):
        raise NatoscError(f'least squares: {keep.size} samples are too few')
    # The regressor is not filtered again: the filter's gain error would then act twice on
    # the positions, no longer cancelling against the torque's (20 times worse, measured).
    y = np.vstack([_row(base, model, data, q[k], dq[k - 1], ddq[k - 1], viscous, coulomb,
                        offset) for k in keep])
    target = tau[keep]
    if not base.armature:
        # A known armature's torque is the model's, not the fit's.
        target = target - np.asarray(model.armature) * ddq[keep - 1]
    target = target.reshape(-1)
    weights = np.ones(y.shape[0])
    solution = np.linalg.lstsq(y, target, rcond=None)[0]
    if weighted:
        per_joint = _rms((target - y @ solution).reshape(-1, n))
        weights = np.tile(1.0 / np.maximum(per_joint, 1e-12 * max(per_joint.max(), 1e-300)),
                          keep.size)
        solution = np.linalg.lstsq(y * weights[:, None], target * weights, rcond=None)[0]
    residual = target - y @ solution
    std = _standard_deviations(y * weights[:, None], residual * weights)
    nb = base.projection.shape[0]
    nv = nb + (n if viscous else 0)
    nc = nv + (n if coulomb else 0)
    return LeastSquaresResult(
        theta_b=solution[:nb], std=std[:nb],
        viscous=solution[nb:nv] if viscous else None,
        viscous_std=std[nb:nv] if viscous else None,
        residual_rms=_rms(residual.reshape(-1, n)), samples=int(keep.size),
        coulomb=solution[nv:nc] if coulomb else None,
        offset=solution[nc:] if offset else None)


def _row(base: BaseParameters, model: pin.Model, data: pin.Data, q: np.ndarray,
         dq: np.ndarray, ddq: np.ndarray, viscous: bool, coulomb: bool = False,
         offset: bool = False) -> np.ndarray:
    columns = [base.regressor(model, data, q, dq, ddq)]
    if viscous:
        columns.append(np.diag(dq))
    if coulomb:
        columns.append(np.diag(np.sign(dq)))
    if offset:
        # The torque given is what acts less the offset.
        columns.append(-np.eye(len(q)))
    return np.hstack(columns)


def _rms(residual: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(residual * residual, axis=0))


def _standard_deviations(y: np.ndarray, residual: np.ndarray) -> np.ndarray:
    # sigma^2 (Y^T Y)^-1 with sigma^2 the unbiased residual variance; pinv tolerates a
    # column the excitation left (nearly) unexcited rather than failing on it.
    dof = max(y.shape[0] - y.shape[1], 1)
    variance = float(residual @ residual) / dof
    return np.sqrt(np.abs(np.diag(np.linalg.pinv(y.T @ y))) * variance)
