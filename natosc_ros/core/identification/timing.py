"""
What the records say about the arm's control loop: its period and its delay.

A torque interface answers a state with a command that acts some steps later (the network,
the driver's cycle, the controller's own computation). The records tell how many: each
state's ``joint_states.effort`` is the torque of the step that ended at it, and the
controller's law, known exactly, gives the command every measured state asked for. The
delay is the shift that matches them best.

On a gravity compensated interface the efforts are either the commands (the law's torque
less the robot's gravity model) or the joint torque a sensor measures; the records tell
which, and :func:`applied_efforts` makes them the motors' torque, as everything after it
takes them.
"""

from dataclasses import replace
from typing import Optional, Sequence, Tuple

import numpy as np

from .experiments import PoseExperiment, Record
from ..dynamics.control import control_torque
from ..dynamics.interface import TorqueInterface
from ..dynamics.model import ArmModel

#: How an interface's efforts read: the commands it was sent, or the torque it applied.
EFFORT_READINGS = ('command', 'measured')


def sample_interval(records: Sequence[Record]) -> float:
    """
    Give the interval of the records' samples: the interface's period.

    :param records: The records.
    :return: The arm's step (:func:`arm_step`) [s].
    """
    return arm_step(np.concatenate([np.diff(r.t) for r in records]))


def arm_step(intervals: np.ndarray) -> float:
    """
    Give the arm's step from the intervals of its states' stamps.

    The median of the one-step intervals: those under 1.5 times the shortest regular one (the
    5th percentile). A stamp's jitter averages out as in a plain median; a lost state, which
    makes an interval of several steps, does not count (with most states lost, a plain median
    is a multiple of the step).

    :param intervals: Intervals between consecutive stamps, all positive [s].
    :return: The step, to the nanosecond of a stamp [s].
    """
    intervals = np.asarray(intervals, dtype=float)
    single = intervals[intervals < 1.5 * np.percentile(intervals, 5.0)]
    # To the nanosecond of a stamp: the float noise of the arm's clock is no information.
    return float(np.round(np.median(single if single.size else intervals), 9))


def lost_states(t: np.ndarray, step: float) -> int:
    """
    Count the states a record lacks: the arm's steps its stamps skip.

    A reader that falls behind the arm's loop loses states; the record's stamps then jump by
    several of the arm's steps.

    :param t: The record's sample times, increasing [s].
    :param step: The arm's step (:func:`sample_interval`) [s].
    :return: States lost.
    """
    return int(np.sum(np.maximum(np.round(np.diff(t) / step) - 1.0, 0.0)))


def estimate_delay(controller: ArmModel, limits: np.ndarray, records: Sequence[Record],
                   most: int) -> Tuple[Optional[int], float]:
    """
    Find the loop's delay from the efforts the arm reports.

    :param controller: The controller's model (the law's estimate).
    :param limits: Effort limits [N.m].
    :param records: The records; only pose experiments with efforts count.
    :param most: Longest delay to look for [steps].
    :return: (the delay [steps], the relative rms mismatch of the efforts against the
        delayed commands [-]); (None, nan) if no record has efforts.
    """
    usable = [r for r in records if r.effort is not None
              and isinstance(r.experiment, PoseExperiment) and len(r.t) > most + 2]
    if not usable:
        return None, float('nan')
    mismatch, scale = np.zeros(most + 1), 0.0
    for record in usable:
        experiment = record.experiment
        config = experiment.config()
        commands = np.array([control_torque(controller, config, q, dq, experiment.q0, limits)
                             for q, dq in zip(record.q, record.dq)])
        # The effort of sample i + 1 is the command of sample i - d.
        effort = record.effort[most + 1:]
        scale += float(np.sum(effort ** 2))
        for d in range(most + 1):
            answered = commands[most - d:len(commands) - 1 - d]
            mismatch[d] += float(np.sum((effort - answered) ** 2))
    best = int(np.argmin(mismatch))
    return best, float(np.sqrt(mismatch[best] / max(scale, 1e-300)))


def effort_reading(controller: ArmModel, limits: np.ndarray, records: Sequence[Record],
                   interface: TorqueInterface, most: int) -> Optional[str]:
    """
    Tell whether a gravity compensated arm's efforts are its commands or its joint torque.

    :param controller: The controller's model (the law's estimate).
    :param limits: Effort limits [N.m].
    :param records: The records (pose experiments with efforts).
    :param interface: The arm's interface; its vendor model is what a command lacks.
    :param most: Longest delay to look for [steps].
    :return: ``command`` or ``measured``, whichever the law's delayed torques match better;
        None if no record can tell (none has efforts, or all are too short).
    """
    echoes = [_with_vendor_gravity(r, interface) for r in records]
    _, as_command = estimate_delay(controller, limits, echoes, most)
    _, as_measured = estimate_delay(controller, limits, records, most)
    if not (np.isfinite(as_command) and np.isfinite(as_measured)):
        return None
    return 'command' if as_command < as_measured else 'measured'


def applied_efforts(record: Record, interface: Optional[TorqueInterface], reading: str
                    ) -> Record:
    """
    Give a record whose efforts are the torque the motors applied, as the law meant it.

    :param record: The record, its efforts as the arm reported them.
    :param interface: The arm's interface; None or full: the efforts are kept.
    :param reading: ``command`` (the arm reports the commands it was sent, without the
        gravity it adds) or ``measured`` (the torque it applied: kept).
    :return: The record, efforts the motors' torque [N.m].
    """
    if reading not in EFFORT_READINGS:
        raise ValueError(f'reading must be one of {EFFORT_READINGS}, got {reading!r}')
    if interface is None or not interface.compensates or reading == 'measured':
        return record
    return _with_vendor_gravity(record, interface)


def _with_vendor_gravity(record: Record, interface: TorqueInterface) -> Record:
    """Add to each effort the robot's gravity over the step that ended at its sample."""
    if record.effort is None:
        return record
    q = record.q
    # A state's effort is the torque of the step that ended at it: the robot's gravity
    # followed the arm over that step, about its midpoint.
    middle = np.vstack([q[:1], 0.5 * (q[:-1] + q[1:])])
    added = np.array([interface.gravity(qi) for qi in middle])
    return replace(record, effort=record.effort + added)
