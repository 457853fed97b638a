"""
What the records say about the arm's control loop: its period and its delay.

A torque interface answers a state with a command that acts some steps later (the network,
the driver's cycle, the controller's own computation). The records tell how many: each
state's ``joint_states.effort`` is the torque of the step that ended at it, and the
controller's law, known exactly, gives the command every measured state asked for. The
delay is the shift that matches them best.
"""

from typing import Optional, Sequence, Tuple

import numpy as np

from .experiments import PoseExperiment, Record
from ..dynamics.control import control_torque
from ..dynamics.model import ArmModel


def sample_interval(records: Sequence[Record]) -> float:
    """
    Give the interval of the records' samples: the interface's period.

    :param records: The records.
    :return: The median interval between consecutive samples [s].
    """
    # To the nanosecond of a stamp: the float noise of the arm's clock is no information.
    return float(np.round(np.median(np.concatenate([np.diff(r.t) for r in records])), 9))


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
