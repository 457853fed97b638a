"""The paper's searches as stages of the one protocol (:mod:`natosc_ros.core.stages`)."""

import math
from typing import Optional, Tuple

import numpy as np

from .oscillation import analyse
from .search import PaperGravitySearch, PaperInertiaSearch, Trial
from ..dynamics.arm import ArmDescription
from ..identification.experiments import Record
from ..stages import Run, Stage, StageFailed


def analysis(record: Record, center: np.ndarray, fall_limit: float, tolerance: float) -> list:
    """
    Measure every joint's oscillation in a record.

    :param record: The record.
    :param center: The oscillation centre [rad].
    :param fall_limit: Excursion that is a fall [rad].
    :param tolerance: Motion below this is standing still [rad].
    :return: One :class:`~natosc_ros.core.paper.oscillation.Oscillation` per joint.
    """
    return [analyse(record.t, record.q[:, j], center[j], fall_limit, tolerance,
                    fell=record.fell) for j in range(record.q.shape[1])]


class PaperStage(Stage):
    """The paper's search (section III-C): one common factor, every joint free."""

    plots = True

    def __init__(self, arm: ArmDescription, stage: str, search, seconds: float, kp: float,
                 gravity_factors: np.ndarray, inertia_factors: np.ndarray,
                 displacement: np.ndarray, center: np.ndarray, fall_limit: float,
                 tolerance: float, name: Optional[str] = None):
        """
        Set the stage up.

        :param arm: The arm.
        :param stage: ``gravity`` or ``inertia``.
        :param search: A :class:`PaperGravitySearch`, :class:`PaperInertiaSearch`, or a list
            of factors (a sweep).
        :param seconds: Record length of each experiment [s].
        :param kp: Gain of the inertia stage [1/s^2].
        :param gravity_factors: Gravity factors the inertia stage uses [-].
        :param inertia_factors: Inertia factors the gravity stage uses [-].
        :param displacement: Release position [rad].
        :param center: Oscillation centre [rad].
        :param fall_limit: Excursion that is a fall [rad].
        :param tolerance: Motion below this is standing still [rad].
        :param name: The stage's name (default: ``stage``).
        """
        self.arm, self.stage, self.search = arm, stage, search
        self.name = name or stage
        self.seconds, self.kp = seconds, kp
        self.gravity_factors = np.asarray(gravity_factors, dtype=float)
        self.inertia_factors = np.asarray(inertia_factors, dtype=float)
        self.displacement, self.center = displacement, center
        self.fall_limit, self.tolerance = fall_limit, tolerance
        self.count = 0
        #: The highest gravity factor that fell, once the gravity search has its result [-].
        self.fell_at: Optional[float] = None
        self._sweep = list(search) if isinstance(search, (list, tuple)) else None

    def propose(self) -> Optional[Run]:
        """
        Give the next factor's run.

        :return: The run, or None when the search (or the sweep) is done.
        """
        if self._sweep is not None:
            if self.count >= len(self._sweep):
                return None
            factor = float(self._sweep[self.count])
            label = f'sweep {self.count + 1} of {len(self._sweep)}'
        else:
            factor = self.search.propose()
            if factor is None:
                return None
            label = f'{self.stage} {self.count + 1}'
        n = self.arm.dof
        gravity, inertia, mode = ((np.full(n, factor), self.inertia_factors, 'gravity')
                                  if self.stage == 'gravity' else
                                  (self.gravity_factors, np.full(n, factor), 'proportional'))
        return Run(label=label, stage=self.stage, mode=mode, q0=self.center,
                   start=self.displacement, seconds=self.seconds, kp=self.kp,
                   gravity_factors=gravity, inertia_factors=inertia,
                   free=np.ones(n, dtype=bool), fall_center=self.center,
                   fall_limit=self.fall_limit, experiment=factor)

    def tell(self, run: Run, record: Record) -> Tuple[dict, str]:
        """
        Measure joint 1's oscillation (and every joint's, for the log); tell the search.

        :param run: The run.
        :param record: What it recorded.
        :return: (log fields, log line).
        """
        self.count += 1
        joints = analysis(record, self.center, self.fall_limit, self.tolerance)
        first = joints[0]
        factor = run.experiment
        if self._sweep is None:
            self.search.tell(Trial(factor, record.fell,
                                   math.nan if first.omega is None else float(first.omega)))
        entry = {
            'mode': run.mode, 'factor': factor, 'gravity_factors': run.gravity_factors,
            'inertia_factors': run.inertia_factors,
            'kp': run.kp if run.mode == 'proportional' else None,
            'updates_asked': int(round(run.seconds / self.arm.time_step)),
            'omega': first.omega, 'omega_std': first.omega_std, 'damping': first.damping,
            'period': first.period, 'periods': first.periods,
            'periods_crude': first.periods_crude, 'still': first.still,
            'reason': first.reason,
            'joints': {name: o.to_dict() for name, o in zip(self.arm.joint_names, joints)}}
        omega = 'fell' if record.fell else (
            'still' if first.still else f'omega {first.omega:.4f} rad/s, '
            f'{first.periods:.2f} periods ({first.periods_crude:.1f} counted)'
            if first.enough else first.reason)
        return entry, f'factor {factor:.4f}: {omega}'

    def result(self) -> str:
        """
        Give the factor found.

        :return: The summary line; :attr:`gravity_factors` or :attr:`inertia_factors` hold
            the factor found.
        :raises StageFailed: If the search found none.
        """
        n = self.arm.dof
        if self._sweep is not None:
            return f'sweep of {self.count} {self.stage} factors'
        if self.stage == 'gravity':
            best, fell_at = self.search.result()
            self.fell_at = fell_at
            if best is None:
                raise StageFailed(f'the arm fell at every factor down from {self.search.start}')
            self.gravity_factors = np.full(n, best)
            bracket = f'fell at {fell_at:.4f}' if fell_at is not None else 'no fall seen'
            return f'gravity factor {best:.4f} ({bracket}; {self.count} experiments)'
        best = self.search.result()
        if best is None:
            raise StageFailed(self.search.reason or 'omega^2 = kp was not bracketed '
                              '(see experiments.jsonl)')
        self.inertia_factors = np.full(n, best)
        return f'inertia factor {best:.4f} ({self.count} experiments)'


def paper_search(stage: str, kp: float, start: float, coarse: float, fine: float,
                 inertia_start: float, inertia_step: float):
    """
    Build the paper's search of a stage.

    :param stage: ``gravity`` or ``inertia``.
    :param kp: Gain of the inertia stage [1/s^2].
    :param start: First gravity factor [-].
    :param coarse: Coarse gravity step [-].
    :param fine: Fine gravity step [-].
    :param inertia_start: First inertia factor [-].
    :param inertia_step: Inertia step [-].
    :return: The search.
    """
    if stage == 'gravity':
        return PaperGravitySearch(start=start, coarse=coarse, fine=fine)
    return PaperInertiaSearch(kp=kp, start=inertia_start, step=inertia_step)
