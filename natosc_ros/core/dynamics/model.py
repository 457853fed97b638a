r"""
The estimated dynamics model: Pinocchio, built from the arm's URDF, with estimated parameters.

The inverse dynamics of a serial arm is linear in the inertial parameters of its links,

.. math::

    \tau = A(q) \ddot q + c(q, \dot q) + g(q) = Y(q, \dot q, \ddot q) \theta,

with ``theta`` the stacked 10-vectors of Pinocchio's dynamic parameters per link
``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` (inertia about the joint
frame origin, [kg], [kg.m], [kg.m^2]), followed by each joint's armature ``I_a`` [kg.m^2]:
the rotor's inertia through the gearbox, which adds ``I_a,j ddq_j`` to joint j's torque (the
mass matrix's diagonal; Pinocchio's ``model.armature``). So ``theta`` has 11 values per
joint, the links' ``10 n`` first (:data:`LINK_SIZE`).

The paper's factors (eq. 23-25) act on the lumped moments of each link ``k``: its first moment
``h_k = m_k c_k + t_k M_k`` and its second moment ``K_k = I_k + M_k (|t_k|^2 1 - t_k t_k^T)``,
where ``t_k`` is the position of the next joint in link k's frame and ``M_k`` the mass of all
links beyond it. For the planar bars these are exactly the base parameters
``MZR_k = m_k c_k + L_k sum_{i>k} m_i`` and ``ZZR_k = I_k,joint + L_k^2 sum_{i>k} m_i``
(DESIGN.md section 4). A gravity factor ``fm_k`` scales ``h_k`` (the link masses stay as
they are). An inertia factor ``fi_k`` scales link k's share of the inertial forces
``A(q) u + c(q, dq)`` in the controller (:meth:`ArmModel.inverse_dynamics`); written out as
parameters (:func:`apply_factors`) it scales ``K_k``.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Optional, Tuple

import numpy as np
import pinocchio as pin
import yaml

from .arm import ArmDescription
from ..exceptions import ArmFileError, NatoscError

#: Dynamic parameters of one link in ``theta`` [-]; the joints' armatures follow all links.
LINK_SIZE = 10


@dataclass(frozen=True, eq=False)
class Factors:
    """
    The paper's per joint factors on the estimated parameters.

    :ivar gravity: Scales each link's lumped first moment (gravity terms) [-].
    :ivar inertia: Scales each link's lumped second moment (inertia terms) [-].
    """

    gravity: np.ndarray
    inertia: np.ndarray

    @staticmethod
    def ones(dof: int) -> 'Factors':
        """
        Give the neutral factors.

        :param dof: Number of joints.
        :return: All factors 1.0.
        """
        return Factors(np.ones(dof), np.ones(dof))


def build_model(arm: ArmDescription) -> pin.Model:
    """
    Build the Pinocchio model of an arm from its URDF (fixed base).

    :param arm: The arm description.
    :return: The model, with the URDF's inertial parameters, the arm file's armatures
        (``model.armature``) and ``arm.gravity`` along -z.
    """
    model = pin.buildModelFromXML(arm.urdf)
    if tuple(model.names[1:]) != arm.joint_names:
        raise NatoscError(f'model joints {list(model.names[1:])} differ from the arm '
                          f'description {list(arm.joint_names)}')
    model.gravity.linear = np.array([0.0, 0.0, -arm.gravity])
    model.armature = np.array(arm.armature, dtype=float)
    return model


def parameter_count(dof: int) -> int:
    """
    Count the model's parameters.

    :param dof: Number of joints.
    :return: ``11 dof``: 10 per link, then one armature per joint.
    """
    return (LINK_SIZE + 1) * dof


def armature_of(theta: np.ndarray) -> np.ndarray:
    """
    Give the joints' armatures of a parameter set.

    :param theta: Model parameters, 11 per joint (:func:`link_parameters`).
    :return: One armature per joint [kg.m^2] (a view).
    """
    theta = np.asarray(theta)
    return theta[LINK_SIZE * (theta.size // (LINK_SIZE + 1)):]


def joint_torque_regressor(model: pin.Model, data: pin.Data, q: np.ndarray, dq: np.ndarray,
                           ddq: np.ndarray) -> np.ndarray:
    """
    Compute the regressor of the whole model: ``tau = Y(q, dq, ddq) theta``.

    Pinocchio's regressor covers the links; each joint's armature adds the column
    ``ddq_j e_j``.

    :param model: The Pinocchio model.
    :param data: Its data.
    :param q: Joint positions [rad].
    :param dq: Joint velocities [rad/s].
    :param ddq: Joint accelerations [rad/s^2].
    :return: ``Y``, dof x 11 dof.
    """
    # A one-joint model gives a flat row.
    links = np.atleast_2d(pin.computeJointTorqueRegressor(model, data, q, dq, ddq))
    return np.hstack([links, np.diag(np.atleast_1d(np.asarray(ddq, dtype=float)))])


def link_parameters(model: pin.Model) -> np.ndarray:
    """
    Stack the dynamic parameters of the model's links, then its joints' armatures.

    :param model: A Pinocchio model.
    :return: ``theta``: 10 per link ([kg], [kg.m], [kg.m^2] about each joint frame), then one
        armature per joint [kg.m^2].
    """
    return np.concatenate([model.inertias[j].toDynamicParameters()
                           for j in range(1, model.njoints)] + [model.armature])


def set_link_parameters(model: pin.Model, theta: np.ndarray) -> None:
    """
    Overwrite the model's link inertias and joint armatures.

    :param model: The model to change in place.
    :param theta: 11 per joint, as :func:`link_parameters` returns them.
    :raises NatoscError: If the size is wrong, a mass is not positive, an armature negative
        or a value not finite.
    """
    theta = np.asarray(theta, dtype=float)
    expected = parameter_count(model.nv)
    if theta.shape != (expected,) or not np.all(np.isfinite(theta)):
        raise NatoscError(f'model parameters: expected {expected} finite values (10 per link, '
                          f'then an armature per joint), got shape {theta.shape}')
    armature = armature_of(theta)
    for j in range(1, model.njoints):
        pi = theta[10 * (j - 1):10 * j]
        if not pi[0] > 0.0:
            raise NatoscError(f'link of {model.names[j]}: mass must be > 0, got {pi[0]}')
        if armature[j - 1] < 0.0:
            raise NatoscError(f'joint {model.names[j]}: armature must be >= 0, got '
                              f'{armature[j - 1]}')
        model.inertias[j] = pin.Inertia.FromDynamicParameters(pi)
    model.armature = armature.copy()


def _chain_geometry(model: pin.Model):
    """For each joint: position of the next joint in its frame [m] and the mass beyond [kg]."""
    n = model.njoints - 1
    offsets = np.zeros((n, 3))
    for j in range(2, model.njoints):
        if model.parents[j] != j - 1:
            raise NatoscError("the paper's factors need a serial chain; "
                              f'{model.names[j]} is not the child of {model.names[j - 1]}')
        offsets[j - 2] = model.jointPlacements[j].translation
    return offsets


def lumped_moments(model: pin.Model, theta: np.ndarray):
    """
    Compute each link's lumped first and second moments about its joint frame.

    ``h_k = m_k c_k + t_k M_k`` [kg.m] and ``K_k = I_k + M_k (|t_k|^2 1 - t_k t_k^T)``
    [kg.m^2], with ``t_k`` the next joint's position in link k's frame and ``M_k`` the mass
    of all links beyond (module docstring). On the planar bars ``h_k = (MXR_k, 0, MZR_k)``
    and ``K_k[1, 1] = ZZR_k``.

    :param model: The Pinocchio model (for the joint placements).
    :param theta: Model parameters (11 per joint, :func:`link_parameters`).
    :return: (list of h_k, list of K_k).
    """
    offsets = _chain_geometry(model)
    masses = np.asarray(theta)[:LINK_SIZE * model.nv:LINK_SIZE]
    beyond = np.concatenate([np.cumsum(masses[::-1])[::-1][1:], [0.0]])
    first, second = [], []
    for k in range(model.njoints - 1):
        pi = np.asarray(theta)[10 * k:10 * (k + 1)]
        first.append(pi[1:4] + beyond[k] * offsets[k])
        second.append(_unpack_inertia(pi[4:10]) + beyond[k] * _point_inertia(offsets[k]))
    return first, second


def apply_factors(model: pin.Model, theta: np.ndarray, factors: Factors) -> np.ndarray:
    """
    Scale the lumped first and second moments of each link by the paper's factors.

    ``h_k -> fm_k h_k`` and ``K_k -> fi_k K_k`` (see :func:`lumped_moments`), realised by
    changing each link's own first moment and inertia; the masses are kept. Joint k's
    armature, which acts with link k's inertia, is scaled by ``fi_k`` too.

    :param model: The Pinocchio model (for the joint placements).
    :param theta: Model parameters to start from (11 per joint).
    :param factors: Per joint gravity and inertia factors [-].
    :return: The scaled parameters.
    """
    theta = np.array(theta, dtype=float)
    armature_of(theta)[:] *= factors.inertia
    first, second = lumped_moments(model, theta)
    for k, (h, inertia) in enumerate(zip(first, second)):
        pi = theta[10 * k:10 * (k + 1)]
        carried_first = h - pi[1:4]
        carried_second = inertia - _unpack_inertia(pi[4:10])
        pi[1:4] = factors.gravity[k] * h - carried_first
        pi[4:10] = _pack_inertia(factors.inertia[k] * inertia - carried_second)
    return theta


def _point_inertia(t: np.ndarray) -> np.ndarray:
    return np.dot(t, t) * np.eye(3) - np.outer(t, t)


def _unpack_inertia(v: np.ndarray) -> np.ndarray:
    ixx, ixy, iyy, ixz, iyz, izz = v
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def _pack_inertia(m: np.ndarray) -> np.ndarray:
    return np.array([m[0, 0], m[0, 1], m[1, 1], m[0, 2], m[1, 2], m[2, 2]])


class ArmModel:
    """
    The controller's model: Pinocchio with the estimated parameters and the factors.

    Every dynamics call takes joint-space numpy arrays in the arm's joint order.

    :ivar offset: The torque each joint's drive adds to every command, as estimated (the arm
        file's ``torque_offset``, or an identification's): the law subtracts it [N.m].
    """

    def __init__(self, arm: ArmDescription, theta: Optional[np.ndarray] = None,
                 factors: Optional[Factors] = None):
        """
        Build the model.

        :param arm: The arm description (its URDF gives the kinematics and the prior).
        :param theta: Estimated parameters (11 per joint, :func:`link_parameters`); default:
            the URDF's links and the arm file's armatures.
        :param factors: The paper's factors; default: all 1.
        """
        self.arm = arm
        self.model = build_model(arm)
        self.prior = link_parameters(self.model)
        self.data = self.model.createData()
        self.offset = np.array(arm.torque_offset, dtype=float)
        self.update(theta, factors)

    @property
    def dof(self) -> int:
        """
        Count the joints.

        :return: Number of joints.
        """
        return self.model.nv

    def update(self, theta: Optional[np.ndarray] = None,
               factors: Optional[Factors] = None, offset: Optional[np.ndarray] = None) -> None:
        """
        Set new estimates and factors; the next dynamics call uses them.

        :param theta: Estimated parameters (11 per joint); None keeps the current ones.
        :param factors: The paper's factors; None keeps the current ones.
        :param offset: Estimated torque offset per joint [N.m]; None keeps the current one.
        :raises NatoscError: If the offset is not one finite value per joint.
        """
        if offset is not None:
            offset = np.array(offset, dtype=float)
            if offset.shape != (self.dof,) or not np.all(np.isfinite(offset)):
                raise NatoscError(f'torque offset: expected {self.dof} finite values, got '
                                  f'{offset.tolist()}')
            self.offset = offset
        if theta is not None:
            self.estimate = np.array(theta, dtype=float)
        elif not hasattr(self, 'estimate'):
            self.estimate = self.prior.copy()
        if factors is not None:
            _check_factors(factors, self.dof)
            self.factors = factors
        elif not hasattr(self, 'factors'):
            self.factors = Factors.ones(self.dof)
        # Gravity factors change the parameters; inertia factors scale each link's inertial
        # forces in inverse_dynamics (see there), so that a common factor f gives exactly
        # A~ = f A, as the paper's eq. 24 (its fm3 multiplies every m2 term, coupling too).
        ones = np.ones(self.dof)
        self.theta = apply_factors(self.model, self.estimate, Factors(self.factors.gravity,
                                                                      ones))
        set_link_parameters(self.model, self.theta)
        self._scaled = not np.array_equal(self.factors.inertia, ones)
        self._link_scale = np.concatenate([np.repeat(self.factors.inertia, LINK_SIZE),
                                           self.factors.inertia])

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, u: np.ndarray) -> np.ndarray:
        """
        Compute ``tau = A~(q) u + c~(q, dq) + g~(q)`` (paper eq. 9, 14, 20).

        With inertia factors ``fi_k``, link k's share of the inertial forces is scaled:
        ``tau = g~(q) + sum_k fi_k (Y_k(q, dq, u) - Y_k(q, 0, 0)) theta_k``.

        :param q: Joint positions [rad].
        :param dq: Joint velocities [rad/s].
        :param u: Commanded joint accelerations [rad/s^2].
        :return: Joint torques [N.m].
        """
        if not self._scaled:
            return pin.rnea(self.model, self.data, q, dq, u).copy()
        zeros = np.zeros(self.dof)
        inertial = (self.regressor(q, dq, u) - self.regressor(q, zeros, zeros))
        return inertial @ (self._link_scale * self.theta) + self.gravity(q)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """
        Compute the estimated gravity torque ``g~(q)``.

        :param q: Joint positions [rad].
        :return: The torque that holds the arm still at q [N.m].
        """
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """
        Compute the estimated joint-space inertia matrix ``A~(q)``.

        :param q: Joint positions [rad].
        :return: Symmetric positive definite matrix [kg.m^2].
        """
        if not self._scaled:
            upper = pin.crba(self.model, self.data, q)
            return np.triu(upper) + np.triu(upper, 1).T
        zeros = np.zeros(self.dof)
        return np.column_stack([self.inverse_dynamics(q, zeros, e) - self.gravity(q)
                                for e in np.eye(self.dof)])

    def coriolis(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """
        Compute the estimated Coriolis and centrifugal torque ``c~(q, dq)``.

        :param q: Joint positions [rad].
        :param dq: Joint velocities [rad/s].
        :return: ``c~`` [N.m].
        """
        return self.inverse_dynamics(q, dq, np.zeros(self.dof)) - self.gravity(q)

    def regressor(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """
        Compute the joint-torque regressor: ``tau = Y(q, dq, ddq) theta``.

        :param q: Joint positions [rad].
        :param dq: Joint velocities [rad/s].
        :param ddq: Joint accelerations [rad/s^2].
        :return: ``Y``, dof x 11 dof (:func:`joint_torque_regressor`).
        """
        return joint_torque_regressor(self.model, self.data, q, dq, ddq)


def _check_factors(factors: Factors, dof: int) -> None:
    for name, values in (('gravity_factors', factors.gravity),
                         ('inertia_factors', factors.inertia)):
        values = np.asarray(values)
        if values.shape != (dof,) or not np.all(np.isfinite(values)) or np.any(values <= 0):
            raise NatoscError(f'{name}: expected {dof} finite values > 0, got '
                              f'{np.asarray(values).tolist()}')


def load_estimates(path: str | Path, arm: ArmDescription) -> np.ndarray:
    """
    Read estimated model parameters from a YAML file.

    The file has a mapping ``links:`` from joint name to ``mass`` [kg], ``com`` (3 values in
    the joint frame) [m] and ``inertia`` about the centre of mass (``[ixx, ixy, ixz, iyy,
    iyz, izz]``) [kg.m^2]; joints it does not name keep the URDF's values. An optional
    mapping ``joints:`` from joint name to the drive's terms gives each joint's ``armature``
    [kg.m^2] (joints it does not give keep the arm file's) and ``offset`` [N.m]
    (:func:`load_offsets`); its other entries (``viscous``, ``coulomb``, the standard
    deviations) are for people and are ignored here, as are other top-level keys
    (``base_parameters``, a report).

    :param path: The file.
    :param arm: The arm it is for.
    :return: Model parameters (11 per joint, :func:`link_parameters`).
    :raises ArmFileError: Naming the file, the key and what is wrong.
    """
    source, data = _read_estimates(path)
    if not isinstance(data, Mapping) or not isinstance(data.get('links'), Mapping):
        raise ArmFileError(source, 'links', 'expected a mapping of joint name to parameters')
    model = build_model(arm)
    for name, values in data['links'].items():
        key = f'links.{name}'
        if name not in arm.joint_names:
            raise ArmFileError(source, key, f'no such joint; the arm has {list(arm.joint_names)}')
        if not isinstance(values, Mapping) or set(values) != {'mass', 'com', 'inertia'}:
            raise ArmFileError(source, key, 'expected exactly mass, com and inertia')
        mass = _finite(values['mass'], 1, source, key + '.mass')[0]
        if mass <= 0.0:
            raise ArmFileError(source, key + '.mass', f'must be > 0, got {mass}')
        com = _finite(values['com'], 3, source, key + '.com')
        inertia = _finite(values['inertia'], 6, source, key + '.inertia')
        ixx, ixy, ixz, iyy, iyz, izz = inertia
        tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        if np.linalg.eigvalsh(tensor).min() < 0.0:
            raise ArmFileError(source, key + '.inertia', 'is not positive semi-definite')
        model.inertias[arm.joint_names.index(name) + 1] = pin.Inertia(mass, com, tensor)
    model.armature = _joint_terms(data.get('joints'), arm, 'armature', model.armature, source,
                                  negative=False)
    return link_parameters(model)


def load_offsets(path: str | Path, arm: ArmDescription) -> np.ndarray:
    """
    Read the estimated torque offsets of an estimates file's ``joints:`` section.

    :param path: The file (:func:`load_estimates` reads the rest of it).
    :param arm: The arm it is for.
    :return: Per joint ``joints.<name>.offset`` [N.m]; joints without one keep the arm
        file's ``torque_offset``.
    :raises ArmFileError: Naming the file, the key and what is wrong.
    """
    source, data = _read_estimates(path)
    joints = data.get('joints') if isinstance(data, Mapping) else None
    return _joint_terms(joints, arm, 'offset', arm.torque_offset, source, negative=True)


def load_vendor_estimate(path: str | Path, arm: ArmDescription
                         ) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """
    Read the gravity a robot adds, as an identification estimated it where it was not given.

    :param path: An estimates file (``identified.yaml``).
    :param arm: The arm it is for.
    :return: ``command_interface.vendor_estimate``'s link parameters (11 per joint) and
        offset per joint [N.m], or None if the file has none.
    :raises ArmFileError: Naming the file, the key and what is wrong.
    """
    source, data = _read_estimates(path)
    interface = data.get('command_interface') if isinstance(data, Mapping) else None
    estimate = interface.get('vendor_estimate') if isinstance(interface, Mapping) else None
    if estimate is None:
        return None
    key = 'command_interface.vendor_estimate'
    if not isinstance(estimate, Mapping):
        raise ArmFileError(source, key, 'expected parameters and offset')
    return (_finite(estimate.get('parameters'), parameter_count(arm.dof), source,
                    key + '.parameters'),
            _finite(estimate.get('offset'), arm.dof, source, key + '.offset'))


def _read_estimates(path: str | Path):
    """Give an estimates file's name and its parsed YAML, or raise ArmFileError."""
    source = str(path)
    try:
        return source, yaml.safe_load(Path(path).read_text())
    except OSError as err:
        raise ArmFileError(source, '', f'cannot read the estimates ({err.strerror})') from None
    except yaml.YAMLError:
        raise ArmFileError(source, '', 'not valid YAML') from None


def _joint_terms(joints, arm: ArmDescription, term: str, default: np.ndarray, source: str,
                 negative: bool) -> np.ndarray:
    """Read one drive term per joint from a ``joints:`` section, over the defaults."""
    values = np.array(default, dtype=float)
    if joints is None:
        return values
    if not isinstance(joints, Mapping):
        raise ArmFileError(source, 'joints', 'expected a mapping of joint name to drive terms')
    for name, entry in joints.items():
        key = f'joints.{name}'
        if name not in arm.joint_names:
            raise ArmFileError(source, key, f'no such joint; the arm has {list(arm.joint_names)}')
        if not isinstance(entry, Mapping):
            raise ArmFileError(source, key, 'expected a mapping (armature, viscous, ...)')
        if term not in entry:
            continue
        value = _finite(entry[term], 1, source, f'{key}.{term}')[0]
        if value < 0.0 and not negative:
            raise ArmFileError(source, f'{key}.{term}', f'must be >= 0, got {value}')
        values[arm.joint_names.index(name)] = value
    return values


def _finite(raw, size: int, source: str, key: str) -> np.ndarray:
    values = np.atleast_1d(np.asarray(raw if raw is not None else [], dtype=object))
    try:
        array = values.astype(float)
    except (TypeError, ValueError):
        raise ArmFileError(source, key, f'must be {size} numbers, got {raw!r}') from None
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ArmFileError(source, key, f'must be {size} finite numbers, got {raw!r}')
    return array


def planar_base_parameters(arm: ArmDescription) -> Mapping[str, float]:
    """
    Compute the planar bars' base parameters from the arm description's own link values.

    ``MZR_k = m_k c_k + L_k sum_{i>k} m_i`` [kg.m], ``MXR_k = m_k c_across_k`` [kg.m],
    ``ZZR_k = I_k,joint + L_k^2 sum_{i>k} m_i`` [kg.m^2] (DESIGN.md section 4).

    :param arm: A planar arm.
    :return: Name to value, joints numbered from 1 at the base.
    """
    if not arm.is_planar:
        raise NatoscError('planar base parameters need a planar arm')
    result = {}
    links = arm.links
    for k, link in enumerate(links):
        beyond = sum(other.mass for other in links[k + 1:])
        result[f'MZR_{k + 1}'] = link.mass * link.com[0] + link.length * beyond
        result[f'MXR_{k + 1}'] = link.mass * link.com[1]
        result[f'ZZR_{k + 1}'] = link.inertia_about_joint + link.length ** 2 * beyond
    return result
