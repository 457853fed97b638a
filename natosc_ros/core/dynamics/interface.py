r"""
The arm's torque interface: what the robot adds to the command it is sent.

A vendor's torque interface rarely applies the command as it comes. Franka's (franka_ros2),
KUKA's FRI in joint impedance mode and the UR e-series' direct torque control add the
robot's own gravity model ``g_v(q)`` to every command, inside the robot's loop; only a bare
torque interface applies the command alone. So the arm's motors apply

.. math::

    \tau = u + g_v(q) \quad \text{(gravity compensated)}, \qquad \tau = u
    \quad \text{(full)},

and a law that wants ``tau`` sends ``u = tau - g_v(q)``. The vendor's model is an arm file
like any other (the nominal URDF the robot's firmware believes); it is not the truth. Where
the user cannot give it, the prior stands in for it (``known`` false) until the records'
measured torques tell the robot's gravity (:meth:`TorqueInterface.with_parameters`).
"""

from pathlib import Path
from typing import Optional

import numpy as np
import pinocchio as pin

from .arm import ArmDescription, load_arm
from .model import build_model
from ..exceptions import NatoscError

#: The ways an arm applies a command: as it comes, or with its own gravity model added.
COMMAND_INTERFACES = ('full', 'gravity_compensated')


class TorqueInterface:
    """
    What the robot adds to a command: nothing, or its vendor model's gravity torque.

    :ivar kind: ``full`` or ``gravity_compensated``.
    :ivar vendor: The arm description of the model whose gravity the robot adds (the
        vendor's, or the prior standing in for it), or None (a full interface).
    :ivar known: The vendor model is the robot's own (given by the user); False: the prior
        stands in for an unknown one.
    :ivar parameters: The link parameters the gravity is computed with, if not the vendor
        file's (an estimate of an unknown model, 11 per joint), or None.
    :ivar offset: A constant torque per joint the robot adds beside its gravity (an
        estimate's) [N.m], or None.
    """

    def __init__(self, kind: str = 'full', vendor: Optional[ArmDescription] = None,
                 known: bool = True, parameters: Optional[np.ndarray] = None,
                 offset: Optional[np.ndarray] = None):
        """
        Check the interface against its vendor model.

        :param kind: ``full`` or ``gravity_compensated``.
        :param vendor: The robot's own model (gravity compensated only), or the prior that
            stands in for it (``known`` False).
        :param known: Whether ``vendor`` is the robot's own model.
        :param parameters: Link parameters to compute the gravity with instead of the
            vendor file's (11 per joint: [kg], [kg.m], [kg.m^2]); not checked for physical
            consistency, as an estimate of a gravity need not be.
        :param offset: A constant torque per joint the robot adds too [N.m]; None: none.
        :raises NatoscError: If the kind is unknown, or a vendor model is missing or given
            without the gravity compensated interface.
        """
        if kind not in COMMAND_INTERFACES:
            raise NatoscError(f'command_interface must be one of {COMMAND_INTERFACES}, got '
                              f'{kind!r}')
        if kind == 'gravity_compensated' and vendor is None:
            raise NatoscError('command_interface gravity_compensated needs the model the '
                              'robot compensates gravity with, or the prior for it')
        if kind == 'full' and vendor is not None:
            raise NatoscError(f'vendor_model {vendor.source} is given, but command_interface '
                              'is full: a full torque interface adds no model of its own')
        self.kind = kind
        self.vendor = vendor
        self.known = bool(known)
        self.parameters = None if parameters is None else np.array(parameters, dtype=float)
        self.offset = None if offset is None else np.array(offset, dtype=float)
        self._model = build_model(vendor) if vendor is not None else None
        self._data = self._model.createData() if vendor is not None else None
        if self.parameters is not None:
            for j in range(1, self._model.njoints):
                self._model.inertias[j] = pin.Inertia.FromDynamicParameters(
                    self.parameters[10 * (j - 1):10 * j])

    def __getstate__(self) -> dict:
        """
        Give what rebuilds the interface in another process (the fit's workers).

        :return: The kind, the vendor's arm description, ``known``, and the estimated
            parameters and offset (or None).
        """
        return {'kind': self.kind, 'vendor': self.vendor, 'known': self.known,
                'parameters': self.parameters, 'offset': self.offset}

    def __setstate__(self, state: dict) -> None:
        """
        Rebuild the interface from :meth:`__getstate__`'s state (its Pinocchio model anew).

        :param state: What :meth:`__getstate__` gave.
        """
        self.__init__(state['kind'], state['vendor'], state['known'], state['parameters'],
                      state['offset'])

    @property
    def compensates(self) -> bool:
        """
        Tell whether the robot adds its gravity model to every command.

        :return: True for ``gravity_compensated``.
        """
        return self._model is not None

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """
        Give the torque the robot adds to a command at a pose.

        :param q: Joint positions [rad].
        :return: ``g_v(q)``, zeros on a full interface [N.m].
        """
        if self._model is None:
            return np.zeros(len(q))
        gravity = pin.computeGeneralizedGravity(self._model, self._data, q).copy()
        return gravity if self.offset is None else gravity + self.offset

    def gravity_derivative(self, q: np.ndarray) -> np.ndarray:
        """
        Give how the added torque changes with the pose.

        :param q: Joint positions [rad].
        :return: ``d g_v / d q``, zeros on a full interface [N.m/rad].
        """
        n = len(q)
        if self._model is None:
            return np.zeros((n, n))
        return pin.computeGeneralizedGravityDerivatives(self._model, self._data, q).copy()

    def command(self, tau: np.ndarray, q: np.ndarray) -> np.ndarray:
        """
        Give the command that makes the motors apply a torque.

        :param tau: The joint torque wanted [N.m].
        :param q: Joint positions the command answers [rad].
        :return: ``tau - g_v(q)`` [N.m].
        """
        return tau - self.gravity(q) if self._model is not None else tau

    def with_parameters(self, parameters: np.ndarray,
                        offset: Optional[np.ndarray] = None) -> 'TorqueInterface':
        """
        Give the same interface with the robot's gravity from other link parameters.

        :param parameters: 11 per joint ([kg], [kg.m], [kg.m^2]): an estimate of the robot's
            own model (only the masses and first moments act in gravity).
        :param offset: A constant torque per joint the robot adds too [N.m].
        :return: The interface, its vendor model still unknown.
        """
        return TorqueInterface(self.kind, self.vendor, known=False, parameters=parameters,
                               offset=offset)

    def describe(self) -> str:
        """
        Say what the robot adds, for logs and result files.

        :return: One line.
        """
        if self.vendor is None:
            return 'full: the command is the joint torque'
        if not self.known:
            return ('gravity_compensated: the robot adds its own gravity model, unknown; '
                    + ('as estimated from measured torques' if self.parameters is not None
                       else f'assumed {self.vendor.source} until identified'))
        return f'gravity_compensated: the robot adds the gravity of {self.vendor.source}'


def load_interface(kind: str, vendor_model: str, arm: ArmDescription,
                   find=None) -> TorqueInterface:
    """
    Build an arm's torque interface from the parameters that name it.

    :param kind: ``full`` or ``gravity_compensated``.
    :param vendor_model: The vendor model's arm file (planar or URDF); empty: none (a
        gravity compensated robot's model is then unknown, and ``arm``, the prior, stands
        in for it).
    :param arm: The arm the interface drives: the vendor model must have its joints.
    :param find: Resolves a file name (the package's config search); default: as given.
    :return: The interface.
    :raises NatoscError: If the vendor model cannot be read, its joints differ from the
        arm's, or it does not fit the interface.
    """
    vendor = None
    if vendor_model:
        path = find(vendor_model) if find is not None else Path(vendor_model)
        vendor = load_arm(path)
        if vendor.joint_names != arm.joint_names:
            raise NatoscError(f'vendor_model {vendor.source}: its joints '
                              f"{list(vendor.joint_names)} are not the arm's "
                              f'{list(arm.joint_names)}')
    if kind == 'gravity_compensated' and vendor is None:
        return TorqueInterface(kind, arm, known=False)
    return TorqueInterface(kind, vendor)
