"""The pose strategy as a stage of the one protocol (:mod:`natosc_ros.core.stages`)."""

from dataclasses import replace
from typing import Optional, Tuple

import numpy as np

from .experiments import PoseExperiment, Record
from .report import report_rows, summary_table
from .strategy import (Identification, identify_records, Plan, plan_for, PoseSettings,
                       PoseStrategy, replan_for)
from ..dynamics.arm import ArmDescription
from ..exceptions import NatoscError
from ..stages import FittedRecord, Job, ParameterValues, Run, Stage, StageFailed

#: A record the velocity guard ended after this share of its duration is kept and fitted [-].
KEPT_AFTER_GUARD = 0.5


def summary_line(value: Identification) -> str:
    """
    Say what an identification found, in the line a run's summary gives.

    :param value: The fit's result.
    :return: How many base parameters the records determined, the fit's residual, and the
        validation if there was one.
    :raises StageFailed: If no physically consistent link set was found: a controller
        could not run on the estimate (the records stay for a refit).
    """
    if value.consistency.status == 'failed':
        raise StageFailed(f'the estimate has no physical link set: '
                          f'{value.consistency.message}')
    fit = value.fit
    nb = len(value.base.names)
    line = (f'poses: {int(fit.determined[:nb].sum())} of {nb} base parameters determined,'
            f' fit {fit.rms:.2g} rad rms ({len(value.records)} experiments, '
            f'{value.simulated_seconds:.1f} s simulated)')
    if value.interface is not None and value.interface.compensates:
        line += ("; the arm's own parameters (the robot's gravity model "
                 + ('known)' if value.interface.known else 'estimated from measured torques)'))
    return line + (f'; {value.validation.summary()}' if value.validation else '')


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
        #: Where the arm is, and its move velocities [rad], [rad/s]: the next experiment is
        #: the nearest (None: the plan's order). The node sets them before each proposal.
        self.position: Optional[np.ndarray] = None
        self.move_velocity: Optional[np.ndarray] = None

    def prepare_job(self) -> Optional[Job]:
        """
        Plan in a worker: replaying every candidate on the prior takes seconds on 7 joints.

        After a fall, the experiments left are planned again there, from the records so far.

        :return: (:func:`plan_for` or :func:`replan_for`, its arguments), or None while the
            plan holds.
        """
        strategy = self.strategy
        if strategy.plan is None:
            return plan_for, (self.arm, self.settings)
        if strategy.replan_due:
            return replan_for, (self.arm, self.settings, strategy.plan,
                                tuple(strategy.records), tuple(strategy.fell_records))
        return None

    def prepared(self, value: Plan) -> None:
        """
        Take the plan, or the re-plan.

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
        experiment: Optional[PoseExperiment] = self.strategy.propose(self.position,
                                                                     self.move_velocity)
        if experiment is None:
            return None
        n = self.arm.dof
        return Run(label=experiment.label, stage='poses', mode=experiment.mode,
                   q0=experiment.q0, start=experiment.start, seconds=experiment.duration,
                   kp=experiment.kp, kv=experiment.kv, gravity_factors=np.ones(n),
                   inertia_factors=np.ones(n),
                   free=np.ones(n, dtype=bool), fall_center=experiment.q0,
                   fall_limit=experiment.fall_limit, experiment=experiment,
                   coulomb_compensation=experiment.compensation(),
                   coulomb_velocity=experiment.coulomb_velocity,
                   still=self.settings.fit.still)

    def tell(self, run: Run, record: Record) -> Tuple[dict, str]:
        """
        Hand the record to the strategy (a fall is replaced, or the rest planned again).

        :param run: The run.
        :param record: What it recorded.
        :return: (log fields, log line).
        :raises StageFailed: If the arm fell too often.
        """
        experiment = run.experiment
        validation = self.strategy.is_validation(experiment)
        span = record.t[-1] - record.t[0]
        guarded = ''
        if record.fell and record.cause and span >= KEPT_AFTER_GUARD * experiment.duration:
            # Up to the velocity guard's trip the law ran as planned: a record of a swing
            # that grew too fast late is still a record (the Panda's wrist passed 95 % of its
            # limit 2.9 s into a 3 s record), not a pose to replace.
            guarded, record = record.cause, replace(record, fell=False)
        try:
            self.strategy.tell(record)
        except NatoscError as err:
            raise StageFailed(str(err)) from None
        entry = {'strategy': 'poses', **experiment.to_dict(),
                 'mean_offset': (np.mean(record.q, axis=0) - experiment.q0).tolist()}
        if validation:
            entry['validation'] = True
        fall = record.fall(self.arm.joint_names)
        line = (f'kp {experiment.kp:.3g} 1/s^2: '
                + (f'fell: {fall}; the fall guard held the arm'
                   if record.fell else f'{span:.2f} s recorded'))
        if validation:
            line += ', a validation record (predicted, not fitted)'
        if guarded:
            line += f', ended by the velocity guard ({guarded}) and kept'
            entry['kept_after_guard'] = guarded
        if record.fell:
            entry['fall'] = fall
        return entry, line

    def result_job(self) -> Job:
        """
        Fit in a worker: every base parameter from every record.

        :return: (:func:`identify_records`, its arguments).
        """
        return identify_records, (self.arm, self.settings, self.strategy.plan,
                                  tuple(self.strategy.records),
                                  tuple(self.strategy.validation_records),
                                  self.strategy.effort_reading)

    def finished(self, value: Identification) -> str:
        """
        Take the identification.

        :param value: The fit's result.
        :return: The summary line: how many base parameters the records determined.
        :raises StageFailed: If no physically consistent link set was found: a controller
            could not run on the estimate (the records stay for a refit).
        """
        line = summary_line(value)
        self.identification = value
        return line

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

        :return: The count (each fall adds a replacement), or None before the plan.
        """
        plan = self.strategy.plan
        return None if plan is None else (len(plan.experiments) + len(plan.validation)
                                          + self.strategy.falls)

    def fitted_records(self) -> Tuple[FittedRecord, ...]:
        """
        Give each fitted record with the fit's replay of its pieces.

        :return: One per record fitted.
        """
        if self.identification is None:
            return ()
        return tuple(FittedRecord(r.experiment.label, r.t, r.q, t, q) for r, (t, q)
                     in zip(self.identification.records, self.identification.fitted))

    def validation_replays(self) -> Tuple[Tuple[str, tuple], ...]:
        """
        Give each validation record with the identified model's and the prior's replays.

        :return: (label, (times [s], measured, identified and prior positions [rad])) per
            validation record; none before the fit or without validation.
        """
        validation = self.identification.validation if self.identification else None
        if validation is None:
            return ()
        return tuple((label, (t, q, mine, prior)) for label, (t, q), mine, prior in zip(
            validation.labels, validation.measured, validation.identified.replays,
            validation.prior.replays))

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
