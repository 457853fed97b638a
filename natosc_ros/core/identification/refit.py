"""
Fit records again, offline: the records a bag holds, with the fit and settings of a run.

The online fit (:func:`.strategy.identify_records`) takes the plan and the records that did
not fall. Offline the plan is rebuilt from the records' own experiments (their laws are in
each entry) with the run's rank and condition number, so the same records give the same
identification.
"""

import math
from typing import List, Sequence, Tuple

import numpy as np

from .experiments import PoseExperiment, Record
from .planning import Plan
from .strategy import applied_records, Identification, identify_records, PoseSettings
from ..dynamics.arm import ArmDescription
from ..exceptions import NatoscError
from ..results.bag import BagRecord


def fitted_records(records: Sequence[BagRecord], dof: int
                   ) -> Tuple[List[Record], List[Record]]:
    """
    Give the records the fit takes and the validation records: those that did not fall.

    :param records: A bag's records, with their log entries.
    :param dof: The arm's joints.
    :return: (fitted records, validation records), each in the order they ran.
    :raises NatoscError: If an entry is not a pose experiment's, or is for another arm, or no
        record is left to fit.
    """
    kept, validation = [], []
    for record in records:
        entry = record.entry
        if entry.get('strategy', 'poses') != 'poses' or 'q0' not in entry:
            raise NatoscError(f'{entry.get("label", "a record")}: not a pose experiment; '
                              "identify_offline refits the pose strategy's records")
        if entry.get('fell'):
            continue
        experiment = PoseExperiment.from_dict(entry)
        if len(experiment.q0) != dof:
            raise NatoscError(f'{experiment.label}: its pose has {len(experiment.q0)} '
                              f'joints, the arm {dof}')
        (validation if entry.get('validation') else kept).append(
            Record(experiment, record.t, record.q, record.dq, effort=record.effort,
                   cause=str(entry.get('kept_after_guard', ''))))
    if not kept:
        raise NatoscError('no record to fit: every experiment fell or validates')
    return kept, validation


def refit(arm: ArmDescription, settings: PoseSettings, records: Sequence[BagRecord],
          rank: int = 0, condition: float = math.nan) -> Identification:
    """
    Fit a bag's records as the run that recorded them did.

    :param arm: The arm; its inertials are the prior, its ``time_step`` the interface
        period the run planned for [s].
    :param settings: The pose strategy's settings.
    :param records: The records, with their log entries (``validation: true`` for a record
        that is predicted, not fitted).
    :param rank: The run's plan rank (reported only).
    :param condition: The run's plan condition number (reported only) [-].
    :return: The identification.
    :raises NatoscError: If the records cannot be fitted (:class:`.fit.FitError` among them).
    """
    kept, validation = fitted_records(records, arm.dof)
    # A gravity compensated arm's efforts as the run took them: the motors' torque.
    applied, reading = applied_records(arm, settings, kept + validation)
    kept, validation = applied[:len(kept)], applied[len(kept):]
    plan = Plan(experiments=tuple(r.experiment for r in kept), reserve=(), rank=int(rank),
                condition=float(condition), predicted_std=np.zeros(0),
                validation=tuple(r.experiment for r in validation))
    return identify_records(arm, settings, plan, kept, validation, reading)
