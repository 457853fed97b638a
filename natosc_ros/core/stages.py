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
process), the benchmark in-process (:func:`drive`); the strategies' stages are the paper's
searches (:class:`~natosc_ros.core.paper.stage.PaperStage`) and the pose strategy
(:class:`~natosc_ros.core.identification.stage.PoseStage`).
"""

from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Tuple

import numpy as np

from .exceptions import NatoscError
from .identification.experiments import PoseExperiment, Record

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
    :ivar kv: The law's damping (``tracking``) [1/s].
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
    :ivar still: The record ends before ``seconds`` once no free joint has moved more than
        this over the last :data:`.identification.experiments.STILL_WINDOW` (stiction holds
        the arm: the fit uses nothing after it) [rad]; 0: it never ends early.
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
    still: float = 0.0
    kv: float = 0.0

    def record(self, t: np.ndarray, q: np.ndarray, dq: np.ndarray, fell: bool,
               effort: Optional[np.ndarray] = None, cause: str = '') -> Record:
        """
        Wrap what the arm did in this run as the record its stage is told.

        :param t: Sample times [s].
        :param q: Joint positions, one row per sample [rad].
        :param dq: Joint velocities, one row per sample [rad/s].
        :param fell: The fall guard ended the run.
        :param effort: Motor torque of the step that ended at each sample [N.m], if the arm
            reports it.
        :param cause: What the controller's guard said, if it ended the run.
        :return: The record; a pose experiment's record carries the pose experiment, the
            pose strategy's own bookkeeping key.
        """
        experiment = self.experiment if isinstance(self.experiment, PoseExperiment) else self
        return Record(experiment, t, q, dq, fell=fell, effort=effort, cause=cause)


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
        Give the heavy set-up to run before the next proposal, if any (asked before each).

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
    while True:
        job = stage.prepare_job()
        if job is not None:
            stage.prepared(job[0](*job[1]))
        run = stage.propose()
        if run is None:
            break
        stage.tell(run, execute(run))
    job = stage.result_job()
    return stage.finished(job[0](*job[1])) if job is not None else stage.result()
