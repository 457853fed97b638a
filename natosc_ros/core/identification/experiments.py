r"""
The experiments of the pose strategy, and what one of them records.

A pose experiment is the paper's natural oscillation generalised to any pose ``q0``: the
controller runs its model-based ``proportional`` law about ``q0`` (paper eq. 17, with the
estimated ``A~``, ``c~``, ``g~``), the arm is released at rest at ``start`` and swings freely,

.. math::

    A(q) \ddot q + c(q, \dot q) + g(q) = A~(q) (-k_p (q - q_0)) + c~(q, \dot q) + g~(q).

Its centre sits where ``g(q_c) - g~(q_c) = -k_p A~(q_c) (q_c - q_0)`` (the gravity error at
the pose) and its frequencies and mode shapes are those of ``A(q0)^-1 (k_p A~(q0) + dg/dq -
dg~/dq)`` (the mass matrix against the model's); the record carries both.
"""

from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from ..dynamics.control import ControlConfig
from ..exceptions import NatoscError

#: The span over which an arm that moves less than a record's ``still`` stands still [s].
STILL_WINDOW = 0.1

#: A record is looked at for standing still every so many samples (not at every one: at
#: 1 kHz that would cost the recorder a window's worth of work per state) [-].
STILL_EVERY = 10


def stands_still(q: np.ndarray, motion: float) -> bool:
    """
    Tell whether an arm stood still over some samples: stiction holds it.

    :param q: Joint positions over the span looked at, one row per sample [rad].
    :param motion: A joint that moves less than this over the span stands still [rad].
    :return: True if no joint moved more than ``motion``.
    """
    q = np.asarray(q, dtype=float)
    return len(q) > 1 and float(np.ptp(q, axis=0).max()) <= motion


@dataclass(frozen=True, eq=False)
class PoseExperiment:
    """
    One natural oscillation about a pose.

    :ivar label: For the log.
    :ivar q0: The pose the law pulls towards [rad].
    :ivar start: Where the arm is released, at rest [rad].
    :ivar kp: The law's gain [1/s^2].
    :ivar duration: Length of the record [s].
    :ivar fall_limit: Excursion from ``q0`` that is a fall [rad].
    :ivar coulomb: Coulomb friction the law compensates on every joint [N.m]; 0: none.
    :ivar coulomb_velocity: Width of the compensation, ``c~ tanh(dq / v_c)`` [rad/s].
    :ivar kv: The law's damping, ``u = -kp (q - q0) - kv dq`` from the measured velocities,
        which cancels the energy a late command pumps into the swing (``kp`` times the
        loop's lag) [1/s]; 0: none, the paper's law.
    """

    label: str
    q0: np.ndarray
    start: np.ndarray
    kp: float
    duration: float
    fall_limit: float = 1.0
    coulomb: float = 0.0
    coulomb_velocity: float = 0.05
    kv: float = 0.0

    def __post_init__(self):
        """Check the numbers and freeze the arrays."""
        for name in ('q0', 'start'):
            array = np.array(getattr(self, name), dtype=float)
            if array.ndim != 1 or not np.all(np.isfinite(array)):
                raise NatoscError(f'{self.label}: {name} must be finite joint positions [rad]')
            array.setflags(write=False)
            object.__setattr__(self, name, array)
        if self.q0.shape != self.start.shape:
            raise NatoscError(f'{self.label}: q0 and start differ in length')
        if not (np.isfinite(self.kp) and self.kp > 0.0):
            raise NatoscError(f'{self.label}: kp must be > 0 1/s^2, got {self.kp}')
        if not (np.isfinite(self.duration) and self.duration > 0.0):
            raise NatoscError(f'{self.label}: duration must be > 0 s, got {self.duration}')
        if not (np.isfinite(self.kv) and self.kv >= 0.0):
            raise NatoscError(f'{self.label}: kv must be >= 0 1/s, got {self.kv}')
        if not (np.isfinite(self.coulomb) and self.coulomb >= 0.0
                and np.isfinite(self.coulomb_velocity) and self.coulomb_velocity > 0.0):
            raise NatoscError(f'{self.label}: the Coulomb compensation must be >= 0 N.m with a '
                              f'width > 0 rad/s, got {self.coulomb}, {self.coulomb_velocity}')

    @property
    def mode(self) -> str:
        """
        Name the controller's mode.

        :return: ``proportional``, or ``tracking`` for a law with damping.
        """
        return 'tracking' if self.kv > 0.0 else 'proportional'

    def config(self) -> ControlConfig:
        """
        Give the controller configuration of this experiment.

        :return: ``proportional`` (``tracking`` with ``kv``) about ``q0`` with every joint
            free, and the Coulomb compensation if any.
        """
        n = len(self.q0)
        return ControlConfig(mode=self.mode, kp=float(self.kp), kv=float(self.kv), hold_kp=0.0,
                             hold_kv=0.0, q0=np.array(self.q0), free=np.ones(n, dtype=bool),
                             fall_limit=float(self.fall_limit),
                             coulomb=self.compensation(),
                             coulomb_velocity=float(self.coulomb_velocity))

    def compensation(self) -> Optional[np.ndarray]:
        """
        Give the Coulomb friction the law compensates on each joint.

        :return: [N.m] per joint, or None if the law compensates none.
        """
        return np.full(len(self.q0), float(self.coulomb)) if self.coulomb > 0.0 else None

    def to_dict(self) -> dict:
        """
        Describe the experiment for the log.

        :return: Label, mode, ``q0`` and ``start`` [rad], ``kp`` [1/s^2], ``duration`` [s],
            ``fall_limit`` [rad], ``kv`` [1/s] if the law damps, and the Coulomb
            compensation [N.m] and its width [rad/s] if the law has one.
        """
        entry = {'label': self.label, 'mode': self.mode, 'q0': self.q0.tolist(),
                 'start': self.start.tolist(), 'kp': float(self.kp),
                 'duration': float(self.duration), 'fall_limit': float(self.fall_limit)}
        if self.kv > 0.0:
            entry['kv'] = float(self.kv)
        if self.coulomb > 0.0:
            entry.update(coulomb_compensation=float(self.coulomb),
                         coulomb_velocity=float(self.coulomb_velocity))
        return entry

    @classmethod
    def from_dict(cls, entry: Mapping[str, Any]) -> 'PoseExperiment':
        """
        Read an experiment back from its log entry (:meth:`to_dict`), as a bag holds it.

        :param entry: The entry.
        :return: The experiment.
        :raises NatoscError: If a key the law needs is missing or a value is wrong.
        """
        label = str(entry.get('label', 'experiment'))
        try:
            return cls(label=label, q0=entry['q0'], start=entry['start'],
                       kp=float(entry['kp']), duration=float(entry['duration']),
                       fall_limit=float(entry.get('fall_limit', 1.0)),
                       coulomb=float(entry.get('coulomb_compensation', 0.0)),
                       coulomb_velocity=float(entry.get('coulomb_velocity', 0.05)),
                       kv=float(entry.get('kv', 0.0)))
        except KeyError as err:
            raise NatoscError(f'{label}: the experiment has no {err.args[0]!r}') from None
        except (TypeError, ValueError) as err:
            raise NatoscError(f'{label}: {err}') from None


@dataclass(frozen=True, eq=False)
class Record:
    """
    What one experiment recorded.

    :ivar experiment: The experiment (a :class:`PoseExperiment`, or another strategy's).
    :ivar t: Sample times [s].
    :ivar q: Measured joint positions, one row per sample [rad].
    :ivar dq: Measured joint velocities, one row per sample [rad/s].
    :ivar fell: The fall guard ended it.
    :ivar effort: Motor torque of the step that ended at each sample, as the arm reports it
        (``joint_states.effort``) [N.m], or None if it does not.
    :ivar cause: What the controller's guard said when it ended the record (a joint faster
        than its velocity guard), or empty: the fall is told by the excursion.
    """

    experiment: Any
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    fell: bool = False
    effort: Optional[np.ndarray] = None
    cause: str = ''

    def __post_init__(self):
        """Check the shapes and freeze the arrays."""
        t = np.array(self.t, dtype=float)
        q = np.atleast_2d(np.array(self.q, dtype=float))
        dq = np.atleast_2d(np.array(self.dq, dtype=float))
        label = getattr(self.experiment, 'label', 'record')
        q0 = getattr(self.experiment, 'q0', None)
        n = len(q0) if q0 is not None else q.shape[1]
        if t.ndim != 1 or q.shape != (len(t), n) or dq.shape != (len(t), n):
            raise NatoscError(f'{label}: a record needs t (k,), q and dq (k, {n}); got '
                              f'{t.shape}, {q.shape}, {dq.shape}')
        if len(t) < 3 or np.any(np.diff(t) <= 0.0):
            raise NatoscError(f'{label}: a record needs 3 or more samples in increasing time')
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
            raise NatoscError(f'{label}: the record has non-finite states')
        arrays = [('t', t), ('q', q), ('dq', dq)]
        if self.effort is not None:
            effort = np.atleast_2d(np.array(self.effort, dtype=float))
            if effort.shape != q.shape or not np.all(np.isfinite(effort)):
                raise NatoscError(f'{label}: the efforts must be finite, one row per sample, '
                                  f'like q {q.shape}; got {effort.shape}')
            arrays.append(('effort', effort))
        for name, array in arrays:
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    def fall(self, names: Sequence[str]) -> str:
        """
        Say how a record that fell left its experiment: the joint furthest from ``q0``.

        :param names: The arm's joint names.
        :return: For example ``joint_2 went 1.02 rad from the centre q0 (fall limit 1 rad)``
            (the fall guard measures from the law's centre, not from the release), or the
            guard's :attr:`cause` if it gave one; empty if the record did not fall.
        """
        q0 = getattr(self.experiment, 'q0', None)
        if self.fell and self.cause:
            return self.cause
        if not self.fell or q0 is None:
            return ''
        excursion = np.abs(self.q - np.asarray(q0)).max(axis=0)
        j = int(np.argmax(excursion))
        limit = getattr(self.experiment, 'fall_limit', None)
        of = f' (fall limit {limit:.3g} rad)' if limit is not None else ''
        return f'{names[j]} went {excursion[j]:.3g} rad from the centre q0{of}'
