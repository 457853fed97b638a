r"""
Base parameters: the combinations of link parameters that joint-space data can identify.

The inverse dynamics is linear in the stacked link parameters, ``tau = Y(q, dq, ddq) theta``
(Pinocchio's regressor, 10 per link). Many columns of ``Y`` are zero or combinations of
others, so only ``theta_b = P theta`` is identifiable (DESIGN.md section 4). This module
finds ``P`` numerically, for any URDF arm: it stacks the regressor on random states and keeps
the columns that add rank, in a preferred order (first moments and inertias before masses, so
that on the planar bars the kept columns are each link's ``m c`` and ``I_yy`` and the masses
of the links beyond fold into them), then expresses every dropped column in the kept ones:
``Y = Y_kept [1 | beta]`` and ``theta_b = theta_kept + beta theta_dropped``.

On the planar bars (links along z, joints about y) this gives exactly, per link k,
``MZR_k = m_k c_k + L_k sum_{i>k} m_i`` [kg.m], ``MXR_k = m_k c_across_k`` [kg.m] and
``ZZR_k = I_k,joint + L_k^2 sum_{i>k} m_i`` [kg.m^2].

The joints' armatures (the parameters after the links', :mod:`.model`) are candidates too if
asked for, after every link parameter: an armature the links' columns can stand for folds
into them, as joint 1's does into ``ZZR_1`` when its axis is fixed in space (the armature
and the first link's inertia about that axis only ever act together); the others become base
parameters ``IA_j`` of their own. Left out, an armature is known: the model's value.
"""

from dataclasses import dataclass
from typing import Dict, Mapping, Optional, Tuple

import numpy as np
import pinocchio as pin

from .arm import ArmDescription
from .model import joint_torque_regressor, LINK_SIZE
from ..exceptions import NatoscError

#: Pinocchio's dynamic parameters of one link, in order.
PARAMETER_LABELS = ('M', 'MX', 'MY', 'MZ', 'XX', 'XY', 'YY', 'XZ', 'YZ', 'ZZ')

#: Names of the planar bars' base parameters by the kept column (joint axis y, link along z),
#: in the usual notation where the joint axis is z.
PLANAR_NAMES = {'MZ': 'MZR', 'MX': 'MXR', 'YY': 'ZZR'}

# Keep first moments, then inertias, then masses: a mass beyond a joint then folds into the
# first and second moments of the links before it, as MZR and ZZR do.
_PREFERENCE = (3, 1, 2, 6, 9, 4, 5, 7, 8, 0)


@dataclass(frozen=True, eq=False)
class BaseParameters:
    """
    A base parameter set of an arm: ``theta_b = projection @ theta``.

    :ivar names: One name per base parameter (``MZR_1``, ``ZZR_2`` on the planar bars;
        the kept column's label and link otherwise, ``R`` when others fold into it;
        ``IA_j`` for joint j's armature).
    :ivar projection: ``P``, shape (nb, 11 n): model parameters (:mod:`.model`) to base
        parameters; zero on the armatures if they are not identified.
    :ivar kept: Index in ``theta`` of each base parameter's kept column.
    :ivar gravity: Which base parameters act in the gravity torque ``g(q)``.
    :ivar units: Unit of each base parameter (``kg``, ``kg.m`` or ``kg.m^2``).
    :ivar armature: Whether the joints' armatures are identified (else they are known).
    :ivar merged: Per joint (from 0) whose armature folded into link parameters, the names
        of the base parameters it is part of.
    """

    names: Tuple[str, ...]
    projection: np.ndarray
    kept: np.ndarray
    gravity: np.ndarray
    units: Tuple[str, ...]
    armature: bool = False
    merged: Tuple[Tuple[int, Tuple[str, ...]], ...] = ()

    def of(self, theta: np.ndarray) -> np.ndarray:
        """
        Compute the base parameters of a full link parameter set.

        :param theta: Model parameters, 11 per joint ([kg], [kg.m], [kg.m^2]).
        :return: ``theta_b`` in the order of :attr:`names`.
        """
        return self.projection @ np.asarray(theta, dtype=float)

    def as_dict(self, theta_b: np.ndarray) -> Dict[str, float]:
        """
        Name the base parameters.

        :param theta_b: Base parameters in the order of :attr:`names`.
        :return: Name to value.
        """
        return {name: float(value) for name, value in zip(self.names, theta_b)}

    def regressor(self, model: pin.Model, data: pin.Data, q: np.ndarray, dq: np.ndarray,
                  ddq: np.ndarray) -> np.ndarray:
        """
        Compute the base regressor: ``tau = Y_b(q, dq, ddq) theta_b``.

        :param model: The Pinocchio model the set was found for.
        :param data: Its data.
        :param q: Joint positions [rad].
        :param dq: Joint velocities [rad/s].
        :param ddq: Joint accelerations [rad/s^2].
        :return: ``Y_b``, n x nb (without a known armature's torque, if any).
        """
        return joint_torque_regressor(model, data, q, dq, ddq)[:, self.kept]


def base_parameters(model: pin.Model, planar: bool = False, samples: int = 40,
                    seed: int = 0, tolerance: float = 1e-8,
                    armature: bool = False) -> BaseParameters:
    """
    Find the base parameters of an arm from its regressor on random states.

    :param model: The Pinocchio model (fixed base; its inertias do not matter).
    :param planar: Name the result as the planar bars' ``MZR``, ``MXR``, ``ZZR``.
    :param samples: Random states to stack.
    :param seed: Seed of the states (the result does not depend on it beyond round-off).
    :param tolerance: Relative size below which a column adds no rank.
    :param armature: Identify the joints' armatures too (module docstring).
    :return: The base parameter set.
    """
    rng = np.random.default_rng(seed)
    data = model.createData()
    n = model.nv
    lower = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -np.pi)
    upper = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, np.pi)
    rows, gravity_rows = [], []
    for _ in range(samples):
        q = rng.uniform(np.maximum(lower, -np.pi), np.minimum(upper, np.pi))
        dq, ddq = rng.uniform(-2.0, 2.0, n), rng.uniform(-5.0, 5.0, n)
        rows.append(joint_torque_regressor(model, data, q, dq, ddq))
        gravity_rows.append(joint_torque_regressor(model, data, q, 0 * dq, 0 * ddq))
    stacked = np.vstack(rows)
    links = LINK_SIZE * n
    # A known armature is no column of the base regressor: its torque is the model's own.
    candidates = stacked if armature else np.hstack([stacked[:, :links],
                                                     np.zeros_like(stacked[:, links:])])
    scale = max(np.linalg.norm(candidates, axis=0).max(), 1e-300)
    order = [10 * link + p for link in range(n) for p in _PREFERENCE]
    order.sort(key=lambda c: _PREFERENCE.index(c % 10))
    if armature:
        order += list(range(links, links + n))
    kept = []
    basis = np.zeros((stacked.shape[0], 0))
    for column in order:
        candidate = stacked[:, column]
        if np.linalg.norm(candidate) < tolerance * scale:
            continue
        residual = candidate - basis @ np.linalg.lstsq(basis, candidate, rcond=None)[0] \
            if basis.shape[1] else candidate
        if np.linalg.norm(residual) > tolerance * scale * 1e2:
            kept.append(column)
            basis = np.column_stack([basis, candidate])
    kept_array = np.array(sorted(kept, key=lambda c: _position(c, links)))
    y_kept = stacked[:, kept_array]
    beta = np.linalg.lstsq(y_kept, candidates, rcond=None)[0]
    # Round-off in beta would leak tiny multiples of unrelated columns into the names' sums.
    beta[np.abs(beta) < 1e-10] = 0.0
    projection = beta
    folded = (np.count_nonzero(projection, axis=1) > 1)
    names, units = [], []
    for b, column in enumerate(kept_array):
        if column >= links:
            names.append(f'IA_{column - links + 1}')
            units.append('kg.m^2')
            continue
        link, label = column // 10 + 1, PARAMETER_LABELS[column % 10]
        if planar and label in PLANAR_NAMES:
            names.append(f'{PLANAR_NAMES[label]}_{link}')
        else:
            names.append(f'{label}{"R" if folded[b] else ""}_{link}')
        units.append(('kg', 'kg.m', 'kg.m^2')[min(_kind(column % 10), 2)])
    merged = tuple((j, tuple(names[b] for b in np.flatnonzero(projection[:, links + j])))
                   for j in range(n) if armature and links + j not in kept_array)
    # The columns' dependencies hold in every state, so g(q) = Y_g,kept(q) theta_b too.
    gravity = np.linalg.norm(np.vstack(gravity_rows)[:, kept_array], axis=0)
    return BaseParameters(names=tuple(names), projection=projection, kept=kept_array,
                          gravity=gravity > tolerance * scale, units=tuple(units),
                          armature=armature, merged=merged)


def _position(column: int, links: int) -> Tuple[int, int]:
    """Order base parameters by link, each link's by preference, the armatures last."""
    if column >= links:
        return links + column, 0
    return column // 10, _PREFERENCE.index(column % 10)


def _kind(p: int) -> int:
    return 0 if p == 0 else (1 if p < 4 else 2)


def link_scales(model: pin.Model, base: Optional[BaseParameters] = None) -> np.ndarray:
    """
    Give a typical size per model parameter, to compare kg, kg.m and kg.m^2 fairly.

    :param model: The Pinocchio model (its inertias give the masses, its joints the lengths).
    :param base: The base parameters; an armature merged into link parameters (``merged``)
        then gets a scale a million times smaller, so that a change of what it is part of
        goes to the links and the armature keeps the model's value.
    :return: 10 per link: ``m``, ``m l``, ``m l^2`` with ``l`` the link's reach [m]; then one
        per joint's armature: the mean diagonal of the mass matrix at the neutral pose (a
        rotor can weigh as much as the arm it turns, through a gearbox) [kg.m^2].
    """
    upper = pin.crba(model, model.createData(), pin.neutral(model))
    joint = max(float(np.mean(np.diag(upper))), 1e-6)
    scales = []
    for j in range(1, model.njoints):
        mass = max(model.inertias[j].mass, 1e-6)
        child = [k for k in range(1, model.njoints) if model.parents[k] == j]
        reach = max([np.linalg.norm(model.jointPlacements[k].translation) for k in child]
                    + [np.linalg.norm(model.inertias[j].lever) * 2.0, 1e-3])
        scales.append(np.array([mass] + [mass * reach] * 3 + [mass * reach ** 2] * 6))
    armature = np.full(model.nv, joint)
    for j, _ in (base.merged if base is not None else ()):
        armature[j] *= 1e-6
    return np.concatenate(scales + [armature])


def nearest_parameters(base: BaseParameters, theta_b: np.ndarray, prior: np.ndarray,
                       scales: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Map base parameters back to a full link parameter set, the nearest one to the prior.

    Solves ``min |(theta - prior) / scales|`` subject to ``P theta = theta_b``: the change is
    spread over the link parameters in proportion to their typical size.

    :param base: The base parameter set.
    :param theta_b: Base parameters to realise.
    :param prior: Model parameters to stay near (11 per joint).
    :param scales: Typical size of each model parameter (:func:`link_scales`); default ones.
    :return: Model parameters with ``P theta = theta_b`` (11 per joint).
    """
    prior = np.asarray(prior, dtype=float)
    w = np.ones_like(prior) if scales is None else np.asarray(scales, dtype=float)
    p = base.projection
    weighted = p * w
    correction = weighted.T @ np.linalg.solve(weighted @ weighted.T,
                                              np.asarray(theta_b) - p @ prior)
    theta = prior + w * correction
    # Parameters no joint torque sees (a planar link's I_xx, I_zz) keep the prior's value
    # about the centre of mass, so that a link whose centre of mass moved stays physical.
    unseen = np.all(np.abs(p) < 1e-12, axis=0)
    for j in range(len(theta) // (LINK_SIZE + 1)):
        block = slice(10 * j, 10 * (j + 1))
        if not unseen[block][4:].any():
            continue
        moved = _about_com(theta[block])
        kept = _about_com(prior[block])
        moved[unseen[block][4:]] = kept[unseen[block][4:]]
        theta[block][4:] = _about_joint(theta[block], moved)
    return theta


def _about_com(pi: np.ndarray) -> np.ndarray:
    """Give a link's inertia about its centre of mass (``[xx, xy, yy, xz, yz, zz]``)."""
    return pin.Inertia.FromDynamicParameters(pi).inertia[_UPPER]


def _about_joint(pi: np.ndarray, about_com: np.ndarray) -> np.ndarray:
    """Move an inertia about the centre of mass back to the joint frame (Pinocchio order)."""
    tensor = np.zeros((3, 3))
    tensor[_UPPER] = about_com
    tensor = np.triu(tensor) + np.triu(tensor, 1).T
    mass = pi[0]
    inertia = pin.Inertia(mass, pi[1:4] / mass, tensor)
    return inertia.toDynamicParameters()[4:]


# Pinocchio's order of the inertia entries: xx, xy, yy, xz, yz, zz.
_UPPER = (np.array([0, 0, 1, 0, 1, 2]), np.array([0, 1, 1, 2, 2, 2]))


def planar_link_values(arm: ArmDescription, values: Mapping[str, float]) -> Dict[str, dict]:
    """
    Give each link's mass from ``MZR`` under the assumption of uniform slender bars.

    With the lengths known and the centre of mass in the middle of each bar,
    ``MZR_k = m_k L_k / 2 + L_k sum_{i>k} m_i`` fixes the masses from the tip down; the
    ``ZZR_k`` a bar of that mass would have is given beside the identified one, as a check
    of the assumption.

    :param arm: The planar arm (its lengths are taken as known).
    :param values: Base parameters by name (``MZR_k`` [kg.m], ``ZZR_k`` [kg.m^2]).
    :return: Per joint: ``mass`` [kg], ``zzr_if_bar`` [kg.m^2], ``zzr_identified``.
    """
    if not arm.is_planar:
        raise NatoscError('link masses from base parameters need a planar arm')
    result: Dict[str, dict] = {}
    beyond = 0.0
    masses = [0.0] * arm.dof
    for k in reversed(range(arm.dof)):
        length = arm.links[k].length
        masses[k] = (values[f'MZR_{k + 1}'] - length * beyond) / (length / 2.0)
        beyond += masses[k]
    beyond = 0.0
    for k in reversed(range(arm.dof)):
        link = arm.links[k]
        bar = masses[k] * link.length ** 2 / 3.0 + link.length ** 2 * beyond
        beyond += masses[k]
        result[link.joint] = {'mass': masses[k], 'zzr_if_bar': bar,
                              'zzr_identified': values.get(f'ZZR_{k + 1}')}
    return dict(reversed(list(result.items())))
