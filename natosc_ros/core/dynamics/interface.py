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
like any other (the nominal URDF the robot's firmware believes); it is not the truth.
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
    :ivar vendor: The vendor's arm description, or None (a full interface).
    """

    def __init__(self, kind: str = 'full', vendor: Optional[ArmDescription] = None):
        """
        Check the interface against its vendor model.

        :param kind: ``full`` or ``gravity_compensated``.
        :param vendor: The robot's own model (gravity compensated only).
        :raises NatoscError: If the kind is unknown, or a vendor model is missing or given
            without the gravity compensated interface.
        """
        if kind not in COMMAND_INTERFACES:
            raise NatoscError(f'command_interface must be one of {COMMAND_INTERFACES}, got '
                              f'{kind!r}')
        if kind == 'gravity_compensated' and vendor is None:
            raise NatoscError(
                'command_interface gravity_compensated needs vendor_model: the arm file of '
                'the model the robot compensates gravity with (its nominal URDF); '
                'identifying the correction without it is not supported yet')
        if kind == 'full' and vendor is not None:
            raise NatoscError(f'vendor_model {vendor.source} is given, but command_interface '
                              'is full: a full torque interface adds no model of its own')
        self.kind = kind
        self.vendor = vendor
        self._model = build_model(vendor) if vendor is not None else None
        self._data = self._model.createData() if vendor is not None else None

    def __getstate__(self) -> dict:
        """
        Give what rebuilds the interface in another process (the fit's workers).

        :return: The kind and the vendor's arm description.
        """
        return {'kind': self.kind, 'vendor': self.vendor}

    def __setstate__(self, state: dict) -> None:
        """
        Rebuild the interface from :meth:`__getstate__`'s state.

        :param state: The kind and the vendor's arm description.
        """
        self.__init__(state['kind'], state['vendor'])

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
        return pin.computeGeneralizedGravity(self._model, self._data, q).copy()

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

    def describe(self) -> str:
        """
        Say what the robot adds, for logs and result files.

        :return: One line.
        """
        if self.vendor is None:
            return 'full: the command is the joint torque'
        return f'gravity_compensated: the robot adds the gravity of {self.vendor.source}'


def load_interface(kind: str, vendor_model: str, arm: ArmDescription,
                   find=None) -> TorqueInterface:
    """
    Build an arm's torque interface from the parameters that name it.

    :param kind: ``full`` or ``gravity_compensated``.
    :param vendor_model: The vendor model's arm file (planar or URDF); empty: none.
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
    return TorqueInterface(kind, vendor)
