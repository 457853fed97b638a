r"""
Physical consistency: a full link parameter set that realises the identified base parameters.

The fit determines base parameters ``theta_b = P theta`` only; many link sets realise them and
the least-norm one (:func:`..base.nearest_parameters`) can have a negative mass or an inertia
no body has. A link is physically consistent (Wensing, Kim, Slotine 2017) iff its
pseudo-inertia

.. math::

    J = \begin{bmatrix} \Sigma & h \\ h^T & m \end{bmatrix}, \qquad
    \Sigma = \tfrac12 \operatorname{tr}(I) 1_3 - I,

is positive semidefinite (``I`` about the joint frame origin, ``h = m c``): ``J`` is then the
second moment ``int [r; 1] [r; 1]^T dm`` of some mass distribution, which implies ``m >= 0``,
``I >= 0`` and the triangle inequality. ``J`` is linear in Pinocchio's ten dynamic parameters,
so the nearest consistent link set is a small semidefinite program
(:func:`physically_consistent`). A joint's armature (the parameters after the links',
:mod:`..dynamics.model`) is physical if it is not negative.
"""

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple, TYPE_CHECKING
import warnings

import numpy as np

from ..dynamics.base import BaseParameters
from ..dynamics.model import LINK_SIZE
from ..exceptions import NatoscError

if TYPE_CHECKING:
    import cvxpy as cp

#: Default margin of the projection on each link's scaled pseudo-inertia [-] (see
#: :func:`physically_consistent`). Well below the smallest scaled eigenvalue of real links
#: (a slender bar of radius L/100 has about 2.5e-5), well above the solver's tolerance.
DEFAULT_MARGIN = 1e-6

#: Default tolerance of :func:`is_physically_consistent` on each link's pseudo-inertia
#: normalised by its diagonal [-].
DEFAULT_TOLERANCE = 1e-9

# J = sum_i pi_i _BASIS[i] for pi = [m, hx, hy, hz, xx, xy, yy, xz, yz, zz].
_BASIS = np.zeros((10, 4, 4))
_BASIS[0, 3, 3] = 1.0
for _i, _axis in ((1, 0), (2, 1), (3, 2)):
    _BASIS[_i, _axis, 3] = _BASIS[_i, 3, _axis] = 1.0
for _i, _axis in ((4, 0), (6, 1), (9, 2)):
    _BASIS[_i, :3, :3] = 0.5 * np.eye(3)
    _BASIS[_i, _axis, _axis] = -0.5
for _i, (_row, _col) in ((5, (0, 1)), (7, (0, 2)), (8, (1, 2))):
    _BASIS[_i, _row, _col] = _BASIS[_i, _col, _row] = -1.0

# Weights of the penalties that replace equality constraints when those cannot hold, on
# scaled residuals against the scaled distance to the prior (a relative miss of 1e-3 on a
# determined base parameter costs as much as changing one link parameter by its scale).
_DETERMINED_WEIGHT = 1e6
_UNDETERMINED_WEIGHT = 1e2

# Scaled residual below which the prior already realises the targets (round-off of P prior).
_EXACT = 1e-12


@dataclass(frozen=True, eq=False)
class ConsistencyReport:
    """
    The outcome of :func:`physically_consistent`.

    :ivar theta: Model parameters, 11 per joint: 10 per link ([kg], [kg.m], [kg.m^2] about
        each joint frame), then the armatures [kg.m^2]; read-only.
    :ivar status: ``'consistent'`` if the nearest realisation of the base parameters already
        was physical and is returned as is, ``'projected'`` if the semidefinite program moved
        it, ``'failed'`` if the solver gave no answer (``theta`` is then that realisation).
    :ivar message: One line for the user.
    :ivar base_residual: Largest ``|P theta - theta_b|`` over the determined base parameters,
        relative to each one's scale [-].
    :ivar min_eigenvalue: Smallest eigenvalue of each link's pseudo-inertia (mixed units, of
        the order of [kg.m^2] or [kg]), read-only.
    """

    theta: np.ndarray
    status: str
    message: str
    base_residual: float
    min_eigenvalue: np.ndarray

    def __post_init__(self):
        """Freeze the arrays, so that the report cannot change after the fact."""
        for name in ('theta', 'min_eigenvalue'):
            value = np.array(getattr(self, name), dtype=float)
            value.setflags(write=False)
            object.__setattr__(self, name, value)


def pseudo_inertia(pi: np.ndarray) -> np.ndarray:
    """
    Build the pseudo-inertia matrix of one link.

    :param pi: Pinocchio's dynamic parameters of the link, ``[m, m c, I_xx, I_xy, I_yy,
        I_xz, I_yz, I_zz]`` with ``I`` about the joint frame origin ([kg], [kg.m], [kg.m^2]).
    :return: ``J = [[0.5 tr(I) 1 - I, m c], [m c^T, m]]``, 4 x 4 ([kg.m^2], [kg.m], [kg]).
    :raises NatoscError: If ``pi`` is not 10 finite values.
    """
    pi = _vector(pi, 10, 'link parameters')
    return np.tensordot(pi, _BASIS, axes=1)


def is_physically_consistent(theta: np.ndarray, tolerance: float = DEFAULT_TOLERANCE) -> bool:
    """
    Tell whether every link of a set has a positive semidefinite pseudo-inertia.

    Each ``J`` is first normalised by its diagonal, ``W J W`` with ``W = diag(J)^(-1/2)``,
    so the test does not depend on the units; a massless link (``J = 0``) is consistent.

    :param theta: Link parameters, 10 per joint ([kg], [kg.m], [kg.m^2]).
    :param tolerance: Most negative eigenvalue allowed of the normalised ``J`` [-].
    :return: True if all links are physically consistent.
    :raises NatoscError: If ``theta`` is not a finite multiple of 10 values.
    """
    theta = _link_set(theta, 'link parameters')
    if not (np.isfinite(tolerance) and tolerance >= 0.0):
        raise NatoscError(f'tolerance must be finite and >= 0, got {tolerance}')
    for pi in theta.reshape(-1, 10):
        j = pseudo_inertia(pi)
        diagonal = np.diag(j)
        top = diagonal.max()
        if top <= 0.0:
            if np.any(j != 0.0):
                return False
            continue
        weight = 1.0 / np.sqrt(np.maximum(diagonal, tolerance * top + 1e-300))
        if np.linalg.eigvalsh(weight[:, None] * j * weight[None, :])[0] < -tolerance:
            return False
    return True


def is_physical_model(theta: np.ndarray, tolerance: float = DEFAULT_TOLERANCE) -> bool:
    """
    Tell whether a model set's links are physically consistent and its armatures >= 0.

    :param theta: Model parameters, 11 per joint (10 per link, then the armatures).
    :param tolerance: Most negative eigenvalue allowed of each normalised ``J`` [-], and
        armature allowed, relative to the largest link parameter [-].
    :return: True if the set is physical.
    :raises NatoscError: If ``theta`` is not a finite multiple of 11 values.
    """
    theta = _array(theta, 'model parameters')
    if theta.ndim != 1 or not theta.size or theta.size % (LINK_SIZE + 1):
        raise NatoscError(f'model parameters: expected 11 values per joint, got shape '
                          f'{theta.shape}')
    theta = _vector(theta, theta.size, 'model parameters')
    links = theta[:LINK_SIZE * (theta.size // (LINK_SIZE + 1))]
    physical_links = is_physically_consistent(links, tolerance)
    return bool(theta[links.size:].min() >= -_round_off(links, tolerance)) and physical_links


def _round_off(links: np.ndarray, tolerance: float) -> float:
    """Give how far below zero an armature may be by round-off alone [kg.m^2]."""
    return tolerance * max(float(np.abs(links).max(initial=0.0)), 1e-300)


def physically_consistent(base: BaseParameters, theta_b: np.ndarray, prior: np.ndarray,
                          determined: Optional[np.ndarray] = None,
                          scales: Optional[np.ndarray] = None,
                          margin: float = DEFAULT_MARGIN) -> ConsistencyReport:
    r"""
    Find the physically consistent link set nearest to the prior that realises the base set.

    With ``theta = prior + s d`` (``s`` the scales) this solves

    .. math::

        \min_d |d|^2 \;\text{s.t.}\; P_d \theta = \theta_{b,d}, \;
        P_u \theta = P_u \mathit{prior}, \;
        D_k^{-1} J_k(\theta) D_k^{-1} \succeq \mathit{margin}\, 1_4 \;\forall k,

    where ``d`` are the determined base parameters, ``u`` the others and
    ``D_k = diag(sqrt(s_I), sqrt(s_I), sqrt(s_I), sqrt(s_m))`` from link k's mass scale ``s_m``
    and mean inertia scale ``s_I``: the margin keeps every mass at least ``margin s_m`` and
    every link strictly inside the physical set, so that solver round-off cannot leave it.
    The undetermined base parameters stay at the prior's values if that is possible; if not,
    they become a penalty (they follow the prior as near as consistency allows). If the
    determined ones cannot be realised physically either (noise, a bad fit), they become a
    heavy penalty too and the report says by how much they are missed. If the least-norm
    realisation of the targets is already consistent, it is returned without an SDP.

    :param base: The base parameter set (``P``, nb x 11 n).
    :param theta_b: Base parameters to realise, in the order of ``base.names`` ([kg], [kg.m],
        [kg.m^2]); entries of undetermined ones are ignored and may be NaN.
    :param prior: Model parameters to stay near, 11 per joint ([kg], [kg.m], [kg.m^2]); it
        need not be physical.
    :param determined: Which base parameters the data determined (boolean mask over
        ``base.names``); default all.
    :param scales: Typical size of each model parameter (e.g. ``link_scales(model)``, [kg],
        [kg.m], [kg.m^2]), all > 0; default ones.
    :param margin: Smallest eigenvalue required of each scaled pseudo-inertia [-], >= 0.
    :return: The model set, how it was found and how well it realises ``theta_b``.
    :raises NatoscError: On wrong shapes, non-finite values or non-positive scales.
    """
    projection = _array(getattr(base, 'projection', None), 'base parameters: projection')
    size = projection.shape[-1] if projection.ndim else 0
    if projection.ndim != 2 or size % (LINK_SIZE + 1) or not size:
        raise NatoscError(f'base parameters: projection must be nb x 11 n, got shape '
                          f'{projection.shape}')
    nb, size = projection.shape
    prior = _vector(prior, size, 'prior link parameters')
    mask = _mask(determined, nb)
    theta_b = _array(theta_b, 'base parameters')
    if theta_b.shape != (nb,):
        raise NatoscError(f'base parameters: expected {nb} values, got shape {theta_b.shape}')
    if not np.all(np.isfinite(theta_b[mask])):
        bad = [base.names[b] for b in np.flatnonzero(mask & ~np.isfinite(theta_b))]
        raise NatoscError(f'determined base parameters must be finite, got {bad}')
    s = np.ones(size) if scales is None else _vector(scales, size, 'scales')
    if not np.all(s > 0.0):
        raise NatoscError(f'scales must be > 0, got minimum {s.min()}')
    if not (np.isfinite(margin) and margin >= 0.0):
        raise NatoscError(f'margin must be finite and >= 0, got {margin}')

    problem = _Problem(projection, theta_b, prior, mask, s, margin)
    if problem.exact:
        return problem.report(prior.copy(), 'consistent',
                              'the prior realises the base parameters and is physical')
    theta0 = problem.least_norm()
    if is_physical_model(theta0):
        return problem.report(theta0, 'consistent',
                              'the nearest realisation of the base parameters is physical')
    theta, status = problem.solve(hard_determined=True, hard_undetermined=True)
    if theta is None and not mask.all():
        theta, status = problem.solve(hard_determined=True, hard_undetermined=False)
        note = '; undetermined base parameters moved off the prior to allow it'
    else:
        note = ''
    if theta is not None:
        links = _links(problem.inconsistent(theta0))
        return problem.report(theta, 'projected', 'projected to the nearest physical link set '
                              f'(the least-norm one has {links} non-physical){note}')
    theta, status = problem.solve(hard_determined=False, hard_undetermined=False)
    if theta is not None:
        misses = np.where(mask, problem.misses(theta), -1.0)
        return problem.report(
            theta, 'projected',
            'no physical link set realises the determined base parameters; the nearest '
            f'misses them by up to {misses.max():.3g} of their scale '
            f'({base.names[int(np.argmax(misses))]})')
    return problem.report(theta0, 'failed', f'the consistency projection failed ({status}); '
                          'returned the nearest realisation, which is not physical')


class _Problem:
    """The scaled data of one projection, shared by its attempts."""

    def __init__(self, projection: np.ndarray, theta_b: np.ndarray, prior: np.ndarray,
                 mask: np.ndarray, scales: np.ndarray, margin: float):
        self.prior, self.mask, self.scales, self.margin = prior, mask, scales, margin
        self.projection = projection
        # A base parameter's size is the sum of the typical sizes of what it combines.
        self.row_scales = np.maximum(np.abs(projection) @ scales, 1e-300)
        self.target = np.where(mask, theta_b, projection @ prior)
        self.a = projection * scales[None, :] / self.row_scales[:, None]
        self.r = (self.target - projection @ prior) / self.row_scales
        self.exact = bool(np.all(np.abs(self.r) <= _EXACT)) and is_physical_model(prior)
        self.links = LINK_SIZE * (prior.size // (LINK_SIZE + 1))

    def least_norm(self) -> np.ndarray:
        """Realise all targets with the least scaled change (link parameters)."""
        return self.prior + self.scales * np.linalg.lstsq(self.a, self.r, rcond=None)[0]

    def misses(self, theta: np.ndarray) -> np.ndarray:
        """Give each base parameter's miss of its target relative to its scale [-]."""
        return np.abs(self.projection @ theta - self.target) / self.row_scales

    def inconsistent(self, theta: np.ndarray) -> List[int]:
        """List the links (from 1) whose pseudo-inertia is not PSD or armature < 0."""
        armature = theta[self.links:]
        return [k + 1 for k, pi in enumerate(theta[:self.links].reshape(-1, 10))
                if not is_physically_consistent(pi) or armature[k] < 0.0]

    def solve(self, hard_determined: bool,
              hard_undetermined: bool) -> Tuple[Optional[np.ndarray], str]:
        """Solve one variant of the SDP: the link parameters (or None) and the status."""
        # Here, not at the top: cvxpy takes a second to import, and every process that
        # plans or fits imports this module (the identifier's workers among them).
        import cvxpy as cp
        d = cp.Variable(self.prior.size)
        objective = cp.sum_squares(d)
        constraints = []
        for rows, hard, weight in ((self.mask, hard_determined, _DETERMINED_WEIGHT),
                                   (~self.mask, hard_undetermined, _UNDETERMINED_WEIGHT)):
            if not rows.any():
                continue
            residual = self.a[rows] @ d - self.r[rows]
            if hard:
                constraints.append(residual == 0)
            else:
                objective = objective + weight * cp.sum_squares(residual)
        constraints += self._psd(d)
        problem = cp.Problem(cp.Minimize(objective), constraints)
        try:
            # cvxpy warns of inaccurate answers; they are checked below instead.
            with warnings.catch_warnings():
                warnings.simplefilter('ignore', UserWarning)
                problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as error:
            return None, f'solver error: {error}'
        if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or d.value is None:
            return None, problem.status
        theta = self.prior + self.scales * d.value
        # An inaccurate answer is kept only if it does what was asked of it.
        if problem.status == cp.OPTIMAL_INACCURATE:
            hard_rows = (self.mask & hard_determined) | (~self.mask & hard_undetermined)
            if (np.any(self.misses(theta)[hard_rows] > 1e-6)
                    or not is_physical_model(theta)):
                return None, problem.status
        return theta, problem.status

    def _psd(self, d: 'cp.Variable') -> list:
        """Give the margin constraints on each link's scaled pseudo-inertia, armatures >= 0."""
        import cvxpy as cp
        links = self.links
        constraints = [self.prior[links:] + cp.multiply(self.scales[links:], d[links:]) >= 0.0]
        for k in range(links // 10):
            block = slice(10 * k, 10 * (k + 1))
            s = self.scales[block]
            inverse = 1.0 / np.sqrt(np.array([s[4:].mean()] * 3 + [s[0]]))
            basis = _BASIS * inverse[None, :, None] * inverse[None, None, :]
            constant = np.tensordot(self.prior[block], basis, axes=1) - self.margin * np.eye(4)
            # A sum of symmetric constants times scalars is known to cvxpy to be symmetric.
            expression = constant + sum(d[10 * k + i] * (s[i] * basis[i]) for i in range(10))
            constraints.append(expression >> 0)
        return constraints

    def report(self, theta: np.ndarray, status: str, message: str) -> ConsistencyReport:
        """Wrap a link set with its residual and eigenvalues."""
        theta = np.array(theta, dtype=float)
        armature = theta[self.links:]
        # The solver meets armature >= 0 to its round-off (seen: -8e-12 kg.m^2), which a
        # file of the result would then refuse: a round-off below zero is zero.
        floor = _round_off(theta[:self.links], DEFAULT_TOLERANCE)
        armature[(armature < 0.0) & (armature >= -floor)] = 0.0
        residual = float(self.misses(theta)[self.mask].max()) if self.mask.any() else 0.0
        eigenvalues = [np.linalg.eigvalsh(pseudo_inertia(pi))[0]
                       for pi in theta[:self.links].reshape(-1, 10)]
        return ConsistencyReport(theta=theta, status=status, message=message,
                                 base_residual=residual, min_eigenvalue=np.array(eigenvalues))


def _links(links: Sequence[int]) -> str:
    return ('link ' if len(links) == 1 else 'links ') + ', '.join(str(k) for k in links)


def _array(value, what: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise NatoscError(f'{what}: expected numbers, got {type(value).__name__}') from error


def _vector(value, size: int, what: str) -> np.ndarray:
    array = _array(value, what)
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise NatoscError(f'{what}: expected {size} finite values, got shape {array.shape}'
                          + ('' if array.shape != (size,) else ' with non-finite entries'))
    return array


def _link_set(value, what: str) -> np.ndarray:
    array = _array(value, what)
    if array.ndim != 1 or not array.size or array.size % 10:
        raise NatoscError(f'{what}: expected 10 values per joint, got shape {array.shape}')
    return _vector(array, array.size, what)


def _mask(determined, nb: int) -> np.ndarray:
    if determined is None:
        return np.ones(nb, dtype=bool)
    mask = np.asarray(determined)
    # An index list would be silently read as booleans; insist on a mask.
    if mask.shape != (nb,) or mask.dtype != bool:
        raise NatoscError(f'determined: expected a boolean mask of {nb} entries, got '
                          f'{mask.dtype} of shape {mask.shape}')
    return mask
