"""
The control laws of the experiments, on numpy arrays (paper eq. 10, 11, 17).

Every mode computes a commanded acceleration ``u`` and sends ``tau = A~(q) u + c~ + g~``
through the estimated model, so the joints that are not tested can be held (a stiff PD in
``u``) while the free ones run the experiment, without disturbing them. An experiment may also
compensate the Coulomb friction it expects on its free joints, ``c~ tanh(dq / v_c)``, from the
measured velocities: a light link then swings for many periods under a gentle law instead of
stopping after a few. A ``move`` compensates it as its plan says (:meth:`.Move.friction_share`:
brought in while the reference rests, then whole along the way).
"""

from dataclasses import dataclass, replace
from functools import cached_property
import math
from typing import Optional, Tuple

import numpy as np

from .model import ArmModel
from ..exceptions import NatoscError

#: off: no torque; gravity: u = 0 (eq. 11, the gravity stage); proportional: u = -kp (q - q0),
#: kv = 0 (eq. 17, the inertia stage); hold: stiff PD to the hold target; tracking: PD to q0
#: with kp and kv (eq. 10 with a constant desired pose); move: a planned move to q0, its
#: reference's acceleration fed forward and the hold's PD on the tracking error.
MODES = ('off', 'gravity', 'proportional', 'hold', 'tracking', 'move')

#: A reference: (positions [rad], velocities [rad/s], accelerations [rad/s^2]).
Reference = Tuple[np.ndarray, np.ndarray, np.ndarray]

#: How long a compensating move rests while its friction compensation comes in, in time
#: constants of the hold, ``1 / omega`` [-]: slow against the hold, the joint creeps instead
#: of jumping. Measured on the unequal 2-DOF arm's light link (the real-arm preset, the
#: prior's model): 3 of them left peaks of 2.3 rad/s^2 on moves planned at 1.5, 6 of them 2.1.
FRICTION_DWELL_TIME_CONSTANTS = 6.0


@dataclass(frozen=True, eq=False)
class ControlConfig:
    """
    What the controller does, as validated numbers.

    :ivar mode: One of :data:`MODES`.
    :ivar kp: Proportional gain of the experiment [1/s^2].
    :ivar kv: Derivative gain of ``tracking`` [1/s].
    :ivar hold_kp: Proportional gain of ``hold`` and of the held joints [1/s^2].
    :ivar hold_kv: Derivative gain of ``hold`` and of the held joints [1/s].
    :ivar q0: Centre of the experiment and target of held joints [rad].
    :ivar free: Which joints the experiment leaves free (the others are held at q0).
    :ivar fall_limit: Largest excursion of a free joint from q0 before the fall guard [rad].
    :ivar coulomb: Coulomb friction compensated on each free joint in ``gravity``,
        ``proportional`` and ``tracking``, and as planned in ``move`` [N.m]; None: none.
    :ivar coulomb_velocity: Velocity at which the compensation reaches 76 % of its level
        (``tanh 1``) [rad/s].
    :ivar move_tolerance: Largest tracking error of a joint during a ``move`` before the
        fall guard [rad].
    """

    mode: str
    kp: float
    kv: float
    hold_kp: float
    hold_kv: float
    q0: np.ndarray
    free: np.ndarray
    fall_limit: float
    coulomb: Optional[np.ndarray] = None
    coulomb_velocity: float = 0.05
    move_tolerance: float = 0.5

    def validated(self, dof: int) -> 'ControlConfig':
        """
        Check every field.

        :param dof: Number of joints.
        :return: This configuration.
        :raises NatoscError: Naming the field and what is wrong.
        """
        if self.mode not in MODES:
            raise NatoscError(f'mode must be one of {", ".join(MODES)}; got {self.mode!r}')
        for name in ('kp', 'kv', 'hold_kp', 'hold_kv'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise NatoscError(f'{name} must be a finite number >= 0, got {value}')
        if np.shape(self.q0) != (dof,) or not np.all(np.isfinite(self.q0)):
            raise NatoscError(f'q0 must be {dof} finite values [rad], got {list(self.q0)}')
        if np.shape(self.free) != (dof,):
            raise NatoscError(f'free joints: expected a mask of {dof}, got {list(self.free)}')
        if not (np.isfinite(self.fall_limit) and self.fall_limit > 0.0):
            raise NatoscError(f'fall_limit must be > 0 rad, got {self.fall_limit}')
        if self.coulomb is not None and (
                np.shape(self.coulomb) != (dof,) or not np.all(np.isfinite(self.coulomb))
                or np.any(np.asarray(self.coulomb) < 0.0)):
            raise NatoscError(f'coulomb_compensation must be {dof} finite values >= 0 [N.m], '
                              f'got {list(np.atleast_1d(self.coulomb))}')
        if not (np.isfinite(self.coulomb_velocity) and self.coulomb_velocity > 0.0):
            raise NatoscError(f'coulomb_velocity must be > 0 rad/s, got {self.coulomb_velocity}')
        if not (np.isfinite(self.move_tolerance) and self.move_tolerance > 0.0):
            raise NatoscError(f'move_tolerance must be > 0 rad, got {self.move_tolerance}')
        return self

    @cached_property
    def held(self) -> np.ndarray:
        """Give which joints are held: the complement of ``free``, computed once."""
        return ~np.asarray(self.free, dtype=bool)

    @cached_property
    def any_held(self) -> bool:
        """Tell whether any joint is held; read on every state, computed once."""
        return bool(self.held.any())

    def holding(self) -> 'ControlConfig':
        """
        Give the same configuration in ``hold`` mode.

        :return: A copy with mode ``hold``.
        """
        return replace(self, mode='hold')


def commanded_acceleration(config: ControlConfig, q: np.ndarray, dq: np.ndarray,
                           hold_target: np.ndarray,
                           reference: Optional[Reference] = None) -> np.ndarray:
    """
    Compute the commanded acceleration ``u`` of the current mode.

    Free joints: ``gravity`` u = 0; ``proportional`` u = -kp (q - q0); ``tracking``
    u = -kp (q - q0) - kv dq. Held joints (and all joints in ``hold``):
    u = -hold_kp (q - target) - hold_kv dq, target = q0 (``hold_target`` in ``hold``).
    ``move``: u = ddq_r - hold_kp (q - q_r) - hold_kv (dq - dq_r) on every joint.

    :param config: The control configuration.
    :param q: Joint positions [rad].
    :param dq: Joint velocities [rad/s].
    :param hold_target: Where ``hold`` mode holds the joints [rad].
    :param reference: The move's reference now (``move``); default: at rest at
        ``hold_target``.
    :return: ``u`` [rad/s^2].
    """
    if config.mode == 'move':
        q_r, dq_r, ddq_r = reference if reference is not None else (
            hold_target, np.zeros_like(q), np.zeros_like(q))
        return ddq_r - config.hold_kp * (q - q_r) - config.hold_kv * (dq - dq_r)
    if config.mode == 'hold':
        return -config.hold_kp * (q - hold_target) - config.hold_kv * dq
    if config.mode == 'gravity':
        u = np.zeros_like(q)
    elif config.mode == 'proportional':
        u = -config.kp * (q - config.q0)
    else:
        u = -config.kp * (q - config.q0) - config.kv * dq
    if config.any_held:
        held = config.held
        u[held] = (-config.hold_kp * (q[held] - config.q0[held])
                   - config.hold_kv * dq[held])
    return u


def coulomb_compensation(config: ControlConfig, dq: np.ndarray,
                         share: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
    """
    Compute the torque that compensates the expected Coulomb friction of the free joints.

    A ``move`` compensates it as its plan says, fed forward as its acceleration is: the
    arm's own velocity, noisy and crossing zero where the reference stands still, would
    chatter; a hold compensates nothing (a joint at rest needs no friction).

    :param config: The control configuration (``coulomb``, ``coulomb_velocity``).
    :param dq: Measured joint velocities [rad/s].
    :param share: The move's share of each joint's friction now (``move``,
        :meth:`.Move.friction_share`) [-].
    :return: ``c~ tanh(dq / v_c)`` on the free joints, 0 on the others, or ``c~`` times
        the share in ``move`` [N.m]; None if the mode compensates nothing.
    """
    if config.coulomb is None or config.mode in ('off', 'hold') or (
            config.mode == 'move' and share is None):
        return None
    if config.mode == 'move':
        return np.where(config.free, config.coulomb * share, 0.0)
    return np.where(config.free, config.coulomb * np.tanh(dq / config.coulomb_velocity), 0.0)


def friction_dwell(coulomb: Optional[np.ndarray], hold_kp: float) -> float:
    """
    Give how long a move rests while its friction compensation comes in.

    :param coulomb: The friction the move compensates per joint [N.m], or None.
    :param hold_kp: The move's proportional gain, ``omega^2`` [1/s^2].
    :return: :data:`FRICTION_DWELL_TIME_CONSTANTS` over ``omega`` if it compensates a
        friction, else 0 [s].
    """
    if coulomb is None or not np.any(np.asarray(coulomb) > 0.0) or hold_kp <= 0.0:
        return 0.0
    return FRICTION_DWELL_TIME_CONSTANTS / math.sqrt(hold_kp)


def control_torque(model: ArmModel, config: ControlConfig, q: np.ndarray, dq: np.ndarray,
                   hold_target: np.ndarray, limits: np.ndarray,
                   compensation: Optional[np.ndarray] = None,
                   reference: Optional[Reference] = None) -> np.ndarray:
    """
    Compute the joint torques to send: ``tau = A~(q) u + c~(q, dq) + g~(q)``, clamped.

    Held joints H (``free`` not all, mode not ``hold``) get their correction through the
    held block of the inertia, ``tau_H += A~_HH u_H``, and the free joints none of it. The
    Coulomb compensation (:func:`coulomb_compensation`) is added and the model's torque
    offset (``model.offset``, which the drive adds) subtracted before the clamp.

    :param model: The estimated model.
    :param config: The control configuration.
    :param q: Joint positions [rad].
    :param dq: Joint velocities [rad/s].
    :param hold_target: Where ``hold`` mode holds the joints [rad].
    :param limits: Effort limits [N.m].
    :param compensation: The torque to add for the friction [N.m]; default: the
        configuration's Coulomb compensation (:func:`coulomb_compensation`).
    :param reference: The move's reference now (``move``).
    :return: Joint torques within +-limits [N.m]; zeros in ``off``.
    """
    if config.mode == 'off':
        return np.zeros_like(q)
    if compensation is None:
        compensation = coulomb_compensation(config, dq)
    u = commanded_acceleration(config, q, dq, hold_target, reference)
    if config.mode in ('hold', 'move') or not config.any_held:
        tau = model.inverse_dynamics(q, dq, u)
    else:
        held = config.held
        # The held joints' corrections act on the held joints only: through the full A~
        # they would also push the free joint, and that coupling, with a model error, gives
        # the free joint's oscillation negative damping.
        correction = np.where(held, u, 0.0)
        tau = model.inverse_dynamics(q, dq, u - correction)
        tau[held] += model.mass_matrix(q)[np.ix_(held, held)] @ correction[held]
    if compensation is not None:
        tau = tau + compensation
    # The drive adds its offset to whatever is sent: the law sends that much less.
    tau = tau - model.offset
    # Not np.clip: its Python wrapper costs twice the two ufuncs on a few joints.
    return np.minimum(np.maximum(tau, -limits), limits)


def fallen_joint(config: ControlConfig, q: np.ndarray,
                 reference: Optional[np.ndarray] = None) -> Optional[int]:
    """
    Find a free joint beyond the fall limit (a falling, under-compensated arm).

    In ``move`` every joint is watched against the move's reference, with
    ``move_tolerance``.

    :param config: The control configuration (``q0``, ``free``, ``fall_limit``).
    :param q: Joint positions [rad].
    :param reference: The move's reference positions now [rad] (``move``).
    :return: The index of the joint furthest beyond the limit, or None.
    """
    if config.mode in ('off', 'hold') or (config.mode == 'move' and reference is None):
        return None
    if config.mode == 'move':
        error = np.abs(q - reference)
        worst = int(error.argmax())
        return worst if error[worst] > config.move_tolerance else None
    excursion = np.abs(q - config.q0)
    if config.any_held:
        excursion[config.held] = 0.0
    worst = int(excursion.argmax())
    return worst if excursion[worst] > config.fall_limit else None


def overspeed_joint(mode: str, dq: np.ndarray,
                    limit: Optional[np.ndarray]) -> Optional[int]:
    """
    Find a joint faster than the velocity guard allows (before the robot's own reflex).

    :param mode: The control mode: ``off`` and ``hold`` are not watched (the guard's own
        answer is a hold).
    :param dq: Measured joint velocities [rad/s].
    :param limit: The guard's speed per joint [rad/s] (infinite: not watched), or None.
    :return: The index of the joint furthest beyond its limit, in shares of it, or None.
    """
    if limit is None or mode in ('off', 'hold'):
        return None
    ratio = np.abs(dq) / limit
    worst = int(ratio.argmax())
    return worst if ratio[worst] > 1.0 else None
