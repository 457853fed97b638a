"""
One protocol for every strategy's stage, and the loop that drives it.

A stage proposes :class:`Run` s (what the arm must do: placed at rest at ``start`` under the
controller's ``hold``, released into a mode about ``q0``, recorded for ``seconds``), is told
each run's :class:`~natosc_ros.core.identification.experiments.Record`, and gives its result::

    job = stage.prepare_job()                   # heavy set-up (pose planning), or None
    while (run := stage.propose()) is not None:
        entry, line = stage.tell(run, execute(run))
    summary = stage.result()                    # or finished(result_job()) where heavy

The identifier node drives it over ROS (each wait an ``await``, the heavy jobs in a worker
process), the benchmark in-process (:func:`drive`); the strategies themselves are the paper's
searches (:class:`PaperStage`) and the pose strategy (:class:`PoseStage`).
"""

from dataclasses import dataclass, field
import math
from typing import Any, Callable, Optional, Tuple

import numpy as np

from .arm import ArmDescription
from .exceptions import NatoscError
from .identification.experiments import PoseExperiment, Record
from .identification.report import report_rows, summary_table
from .identification.strategy import (Identification, identify_records, Plan, plan_for,
                                      PoseSettings, PoseStrategy)
from .oscillation import analyse
from .strategy import PaperGravitySearch, PaperInertiaSearch, Trial

#: A job for a worker process: a module-level function and its arguments.
Job = Tuple[Callable, tuple]


@dataclass(frozen=True, eq=False)
class FittedRecord:
    """
    A record with the fitted model's replay of it, for the plots.

    :ivar label: The run's label.
    :ivar t: Sample times [s].
    :ivar q: Measured positions, one row per sample [rad].
    :ivar fitted_t: Times of the replay [s], NaN between its pieces.
    :ivar fitted_q: The replay's positions [rad], NaN rows between its pieces.
    """

    label: str
    t: np.ndarray
    q: np.ndarray
    fitted_t: np.ndarray
    fitted_q: np.ndarray


@dataclass(frozen=True, eq=False)
class ParameterValues:
    """
    The base parameters a stage ended with, for the plots.

    :ivar names: Base parameter names.
    :ivar units: Their units.
    :ivar prior: The prior's values ([kg], [kg.m], [kg.m^2]).
    :ivar identified: The values the stage ended with.
    :ivar std: Their standard deviations, where the strategy gives them.
    :ivar from_prior: The names the experiments did not determine.
    """

    names: Tuple[str, ...]
    units: Tuple[str, ...]
    prior: np.ndarray
    identified: np.ndarray
    std: Optional[np.ndarray]
    from_prior: Tuple[str, ...]


class StageFailed(NatoscError):
    """A stage ended without an answer (every trial fell, no bracket, a failed fit)."""


@dataclass(frozen=True, eq=False)
class Run:
    """
    One experiment as the arm runs it.

    :ivar label: For the log.
    :ivar stage: The stage it belongs to.
    :ivar mode: The controller's mode at the release.
    :ivar q0: The law's centre or pose [rad].
    :ivar start: Where the arm is placed at rest and released [rad].
    :ivar seconds: Length of the record, in the arm's time [s].
    :ivar kp: The law's gain [1/s^2].
    :ivar gravity_factors: The controller's gravity factors [-].
    :ivar inertia_factors: The controller's inertia factors [-].
    :ivar free: The free joints (a mask); the others are held at ``q0``.
    :ivar fall_center: The pose a fall is measured from [rad].
    :ivar fall_limit: Excursion of a free joint from ``fall_center`` that is a fall [rad].
    :ivar hold_gains: ``(hold_kp [1/s^2], hold_kv [1/s])`` of the held joints, or None.
    :ivar hold_after_fall: Where the arm is held after a fall; None: where the controller's
        fall guard caught it.
    :ivar experiment: The strategy's own experiment object.
    :ivar coulomb_compensation: Coulomb friction the law compensates per joint [N.m], or
        None.
    :ivar coulomb_velocity: Width of that compensation [rad/s].
    """

    label: str
    stage: str
    mode: str
    q0: np.ndarray
    start: np.ndarray
    seconds: float
    kp: float
    gravity_factors: np.ndarray
    inertia_factors: np.ndarray
    free: np.ndarray
    fall_center: np.ndarray
    fall_limit: float = 1.0
    hold_gains: Optional[Tuple[float, float]] = None
    hold_after_fall: Optional[np.ndarray] = None
    experiment: Any = field(default=None)
    coulomb_compensation: Optional[np.ndarray] = None
    coulomb_velocity: float = 0.05

    def record(self, t: np.ndarray, q: np.ndarray, dq: np.ndarray, fell: bool,
               effort: Optional[np.ndarray] = None) -> Record:
        """
        Wrap what the arm did in this run as the record its stage is told.

        :param t: Sample times [s].
        :param q: Joint positions, one row per sample [rad].
        :param dq: Joint velocities, one row per sample [rad/s].
        :param fell: The fall guard ended the run.
        :param effort: Motor torque of the step that ended at each sample [N.m], if the arm
            reports it.
        :return: The record; a pose experiment's record carries the pose experiment, the
            pose strategy's own bookkeeping key.
        """
        experiment = self.experiment if isinstance(self.experiment, PoseExperiment) else self
        return Record(experiment, t, q, dq, fell=fell, effort=effort)


class Stage:
    """The protocol; a stage needs no heavy job unless it says so."""

    #: The stage's name, for the log and the plots.
    name = 'stage'
    #: Whether the node plots the stage's periods against its factors (a paper search).
    plots = False

    @property
    def planned(self) -> Optional[int]:
        """
        Give how many experiments the stage plans, for the progress report.

        :return: The count, or None where the stage searches until it knows.
        """
        return None

    def fitted_records(self) -> Tuple[FittedRecord, ...]:
        """
        Give each record with the fitted model's replay of it (after the result).

        :return: The records a fit was made on; none for a stage without a fit.
        """
        return ()

    def parameter_values(self) -> Optional[ParameterValues]:
        """
        Give the base parameters the stage ended with (after the result).

        :return: The values, or None for a stage of factors.
        """
        return None

    def prepare_job(self) -> Optional[Job]:
        """
        Give the heavy set-up to run before the first proposal, if any.

        :return: (function, args) for a worker process, or None.
        """
        return None

    def prepared(self, value: Any) -> None:
        """
        Take the result of :meth:`prepare_job`.

        :param value: What the job returned.
        """

    def propose(self) -> Optional[Run]:
        """
        Give the next run.

        :return: The run, or None when the stage is done.
        """
        raise NotImplementedError

    def tell(self, run: Run, record: Record) -> Tuple[dict, str]:
        """
        Hand back what a run recorded.

        :param run: The run.
        :param record: What it recorded.
        :return: (the strategy's fields of the log entry, one line for the log).
        """
        raise NotImplementedError

    def result_job(self) -> Optional[Job]:
        """
        Give the heavy final computation, if any.

        :return: (function, args) for a worker process, or None (then :meth:`result`).
        """
        return None

    def finished(self, value: Any) -> str:
        """
        Take the result of :meth:`result_job`.

        :param value: What the job returned.
        :return: The stage's summary line.
        """
        raise NotImplementedError

    def result(self) -> str:
        """
        Finish the stage (when it has no result job).

        :return: The stage's summary line.
        :raises StageFailed: If the stage found no answer.
        """
        raise NotImplementedError


def drive(stage: Stage, execute: Callable[[Run], Record]) -> str:
    """
    Run a stage in-process: the benchmark's loop, the node's without the awaits.

    :param stage: The stage.
    :param execute: Runs one run on an arm and gives its record.
    :return: The stage's summary line.
    """
    job = stage.prepare_job()
    if job is not None:
        stage.prepared(job[0](*job[1]))
    while (run := stage.propose()) is not None:
        stage.tell(run, execute(run))
    job = stage.result_job()
    return stage.finished(job[0](*job[1])) if job is not None else stage.result()


def analysis(record: Record, center: np.ndarray, fall_limit: float, tolerance: float) -> list:
    """
    Measure every joint's oscillation in a record.

    :param record: The record.
    :param center: The oscillation centre [rad].
    :param fall_limit: Excursion that is a fall [rad].
    :param tolerance: Motion below this is standing still [rad].
    :return: One :class:`~natosc_ros.core.oscillation.Oscillation` per joint.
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


class PoseStage(Stage):
    """The pose strategy: every base parameter of any arm, in one stage."""

    name = 'poses'

    def __init__(self, arm: ArmDescription, settings: PoseSettings):
        """
        Set the stage up (the plan is the prepare job).

        :param arm: The arm (the prior).
        :param settings: The pose strategy's settings.
        """
        self.arm, self.settings = arm, settings
        self.strategy = PoseStrategy(arm, settings)
        self.identification: Optional[Identification] = None

    def prepare_job(self) -> Job:
        """
        Plan in a worker: replaying every candidate on the prior takes seconds on 7 joints.

        :return: (:func:`plan_for`, its arguments).
        """
        return plan_for, (self.arm, self.settings)

    def prepared(self, value: Plan) -> None:
        """
        Take the plan.

        :param value: The plan.
        """
        self.strategy.adopt(value)

    @property
    def plan(self) -> Optional[Plan]:
        """
        Give the plan, once prepared.

        :return: The plan or None.
        """
        return self.strategy.plan

    def propose(self) -> Optional[Run]:
        """
        Give the next pose experiment.

        :return: The run, or None when every planned pose has a record.
        """
        experiment: Optional[PoseExperiment] = self.strategy.propose()
        if experiment is None:
            return None
        n = self.arm.dof
        return Run(label=experiment.label, stage='poses', mode=experiment.mode,
                   q0=experiment.q0, start=experiment.start, seconds=experiment.duration,
                   kp=experiment.kp, gravity_factors=np.ones(n), inertia_factors=np.ones(n),
                   free=np.ones(n, dtype=bool), fall_center=experiment.q0,
                   fall_limit=experiment.fall_limit, experiment=experiment,
                   coulomb_compensation=experiment.compensation(),
                   coulomb_velocity=experiment.coulomb_velocity)

    def tell(self, run: Run, record: Record) -> Tuple[dict, str]:
        """
        Hand the record to the strategy (a fall is replaced by the next candidate).

        :param run: The run.
        :param record: What it recorded.
        :return: (log fields, log line).
        :raises StageFailed: If the arm fell too often.
        """
        experiment = run.experiment
        try:
            self.strategy.tell(record)
        except NatoscError as err:
            raise StageFailed(str(err)) from None
        entry = {'strategy': 'poses', **experiment.to_dict(),
                 'mean_offset': (np.mean(record.q, axis=0) - experiment.q0).tolist()}
        line = (f'kp {experiment.kp:.3g} 1/s^2: '
                + ('fell' if record.fell else f'{record.t[-1] - record.t[0]:.2f} s recorded'))
        return entry, line

    def result_job(self) -> Job:
        """
        Fit in a worker: every base parameter from every record.

        :return: (:func:`identify_records`, its arguments).
        """
        return identify_records, (self.arm, self.settings, self.strategy.plan,
                                  tuple(self.strategy.records))

    def finished(self, value: Identification) -> str:
        """
        Take the identification.

        :param value: The fit's result.
        :return: The summary line: how many base parameters the records determined.
        :raises StageFailed: If no physically consistent link set was found: a controller
            could not run on the estimate (the records stay for a refit).
        """
        if value.consistency.status == 'failed':
            raise StageFailed(f'the estimate has no physical link set: '
                              f'{value.consistency.message}')
        self.identification = value
        fit = value.fit
        nb = len(value.base.names)
        return (f'poses: {int(fit.determined[:nb].sum())} of {nb} base parameters determined,'
                f' fit {fit.rms:.2g} rad rms ({len(value.records)} experiments, '
                f'{value.simulated_seconds:.1f} s simulated)')

    def table(self) -> str:
        """
        Give the identifiability report as text.

        :return: One line per base parameter.
        """
        return summary_table(self.identification) if self.identification else ''

    @property
    def planned(self) -> Optional[int]:
        """
        Give the plan's experiments, once planned.

        :return: The count (a fall adds a replacement), or None before the plan.
        """
        plan = self.strategy.plan
        return None if plan is None else len(plan.experiments)

    def fitted_records(self) -> Tuple[FittedRecord, ...]:
        """
        Give each fitted record with the fit's replay of its pieces.

        :return: One per record fitted.
        """
        if self.identification is None:
            return ()
        return tuple(FittedRecord(r.experiment.label, r.t, r.q, t, q) for r, (t, q)
                     in zip(self.identification.records, self.identification.fitted))

    def parameter_values(self) -> Optional[ParameterValues]:
        """
        Give the report's base parameters with their standard deviations.

        :return: The values, or None before the fit.
        """
        if self.identification is None:
            return None
        rows = report_rows(self.identification)
        return ParameterValues(
            names=tuple(r.name for r in rows), units=tuple(r.unit for r in rows),
            prior=np.array([r.prior for r in rows]),
            identified=np.array([r.estimate for r in rows]),
            std=np.array([r.std for r in rows]),
            from_prior=tuple(r.name for r in rows if not r.determined))
