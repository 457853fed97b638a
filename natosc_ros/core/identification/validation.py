r"""
Validation on records the fit never saw: how well a model predicts them.

On a real arm there is no truth to compare with; what a user can check is the prediction of
a record that was not fitted. Each validation record is replayed whole, from its first
measured state, under the experiment's own law, on a candidate arm (the identified model, or
the prior): the position RMS says how far the predicted swing drifts from the measured one.
Where the arm reports its torques, the torque RMS compares them with the model's inverse
dynamics along the measured motion, step by step,

.. math::

    \tau_k = A(\bar q) \bar{\ddot q} + c(\bar q, \bar{\dot q}) + g(\bar q)
    + b \bar{\dot q} + c_C \tanh(\bar{\dot q} / w) - o,

at the step's midpoint, the positions, their derivatives and the efforts smoothed alike,
against the effort the arm reported for that step (Gaz et al. report this torque prediction
error).
"""

from dataclasses import dataclass, field
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np
import pinocchio as pin
from scipy.signal import savgol_filter

from .experiments import Record
from .fit import cut_pieces
from .replay import ClosedLoop, Shot


@dataclass(frozen=True)
class Prediction:
    """
    How well one model predicts the validation records.

    :ivar position_rms: Replayed against measured positions, over every joint and sample
        [rad].
    :ivar torque_rms: Inverse dynamics against the reported efforts [N.m]; NaN if the arm
        reports none.
    :ivar replays: Per record, the model's replayed positions at its samples (to where the
        arm stood still) [rad].
    """

    position_rms: float
    torque_rms: float
    replays: Tuple[np.ndarray, ...] = field(default=(), repr=False, compare=False)

    def to_dict(self) -> dict:
        """
        Give the figures for ``identified.yaml``.

        :return: ``position_rms`` [rad] and ``torque_rms`` [N.m] (None if unknown).
        """
        return {'position_rms': self.position_rms,
                'torque_rms': None if math.isnan(self.torque_rms) else self.torque_rms}


@dataclass(frozen=True)
class Validation:
    """
    The identified model and the prior on the validation records.

    :ivar records: Validation records replayed.
    :ivar identified: The identified model's prediction.
    :ivar prior: The prior's.
    :ivar labels: The records' experiment labels.
    :ivar measured: Per record, (times [s], measured positions [rad]) over its replay.
    """

    records: int
    identified: Prediction
    prior: Prediction
    labels: Tuple[str, ...] = ()
    measured: Tuple[Tuple[np.ndarray, np.ndarray], ...] = field(default=(), repr=False,
                                                                compare=False)

    def to_dict(self) -> dict:
        """
        Give the ``validation`` section of ``identified.yaml``.

        :return: ``records``, and per model ``position_rms`` [rad] and ``torque_rms`` [N.m].
        """
        return {'records': self.records, 'identified': self.identified.to_dict(),
                'prior': self.prior.to_dict()}

    def summary(self) -> str:
        """
        Say it in a line.

        :return: For example ``validation (1 record): 1.2e-05 rad rms identified, 0.0031
            prior``.
        """
        records = f'{self.records} record{"s" if self.records != 1 else ""}'
        line = (f'validation ({records}): {self.identified.position_rms:.2g} rad rms '
                f'identified, {self.prior.position_rms:.2g} prior')
        if not math.isnan(self.identified.torque_rms):
            line += (f'; torque {self.identified.torque_rms:.2g} N.m rms identified, '
                     f'{self.prior.torque_rms:.2g} prior')
        return line


def replayed(loop: ClosedLoop, records: Sequence[Record], theta_b: np.ndarray,
             drive: np.ndarray, dt: float, delay: int, still: float = 0.0):
    """
    Replay each record whole, from its first measured state, on a candidate arm.

    :param loop: The closed loop (the controller's law and the candidate).
    :param records: The records.
    :param theta_b: The candidate's base parameters.
    :param drive: Its viscous [N.m.s/rad] and Coulomb [N.m] frictions (then the offsets
        [N.m], on a loop with offsets).
    :param dt: Time step [s].
    :param delay: The loop's delay [steps].
    :param still: Records end where the arm stands still, as the fit's do [rad].
    :return: Per record, (its pieces' first and last sample, replayed positions at its
        samples [rad]).
    """
    pieces = cut_pieces(records, math.inf, dt, delay, still, added=loop.vendor)
    loop.set_candidate(theta_b)
    shots = [Shot(records[p.record].experiment, records[p.record].q[p.first],
                  records[p.record].dq[p.first], p.steps, p.applied, p.compensation,
                  p.velocity) for p in pieces]
    trajectories = loop.run_many(shots, dt, drive, delay=delay)
    return [((p.first, p.last), trajectory.q[p.index])
            for p, trajectory in zip(pieces, trajectories)]


#: Span [s] and order of the Savitzky-Golay filter the torque comparison smooths and
#: differentiates with. Measured on 1 kHz records of the 2-DOF arms, the true model against
#: pybullet's arm: a cubic over 51 ms took 5 % off a 4 Hz swing's acceleration (0.047 N.m
#: rms where the model is exact); a quintic over 81 ms left 0.003 N.m on a clean arm and
#: 0.018 N.m under the real-arm preset (encoder, noise, Coulomb friction), a cubic 0.14.
SMOOTHING = 0.081
ORDER = 5


def torque_residuals(loop: ClosedLoop, record: Record, theta_b: np.ndarray,
                     drive: np.ndarray, coulomb_width: float) -> Optional[np.ndarray]:
    """
    Compare a model's inverse dynamics along a record with the efforts the arm reported.

    Positions, their first two derivatives and the efforts go through one Savitzky-Golay
    filter (:data:`SMOOTHING`): an acceleration differenced from encoder counts is noise.
    The filter's span at each end is left out: the release steps the torque, which no
    smooth fit follows.

    :param loop: The closed loop.
    :param record: The record.
    :param theta_b: The model's base parameters.
    :param drive: Its frictions (and offsets).
    :param coulomb_width: Width of its Coulomb friction [rad/s].
    :return: Reported minus predicted torque, one row per step but those of the ends
        [N.m]; None without efforts or with too few samples to filter.
    """
    dt = float(np.median(np.diff(record.t)))
    window = int(round(SMOOTHING / dt)) | 1
    if record.effort is None or window <= ORDER or len(record.t) <= 3 * window:
        return None
    n = loop.dof
    drive = np.asarray(drive, dtype=float)
    b, c = drive[:n], drive[n:2 * n]
    o = drive[2 * n:3 * n] if len(drive) > 2 * n else np.zeros(n)
    plant, data = loop.plant_of(theta_b)
    q, dq, ddq, effort = (savgol_filter(signal, window, ORDER, deriv=k, delta=dt, axis=0)
                          [window:-window]
                          for signal, k in ((record.q, 0), (record.q, 1), (record.q, 2),
                                            (record.effort, 0)))
    # A state's effort is the torque of the step that ended at it: the step's midpoint.
    q_mid, dq_mid, ddq_mid = (0.5 * (x[1:] + x[:-1]) for x in (q, dq, ddq))
    predicted = np.array([pin.rnea(plant, data, qk, dqk, ak) for qk, dqk, ak
                          in zip(q_mid, dq_mid, ddq_mid)])
    # The drive's friction acts against the motion; its offset adds to what was applied.
    predicted += b * dq_mid + c * np.tanh(dq_mid / coulomb_width) - o
    return effort[1:] - predicted


def predict(loop: ClosedLoop, records: Sequence[Record], theta_b: np.ndarray,
            drive: np.ndarray, dt: float, delay: int, coulomb_width: float,
            still: float = 0.0) -> Prediction:
    """
    Say how well a model predicts records.

    :param loop: The closed loop.
    :param records: The records.
    :param theta_b: The model's base parameters.
    :param drive: Its frictions (and offsets).
    :param dt: Time step [s].
    :param delay: The loop's delay [steps].
    :param coulomb_width: Width of its Coulomb friction [rad/s].
    :param still: Records end where the arm stands still [rad].
    :return: Position and torque RMS, and the replays.
    """
    with loop.coulomb_width_of(coulomb_width):
        replays = replayed(loop, records, theta_b, drive, dt, delay, still)
    errors = [records[k].q[a:b + 1] - q for k, ((a, b), q) in enumerate(replays)]
    position = float(np.sqrt(np.mean(np.concatenate([e.ravel() for e in errors]) ** 2)))
    torques = [torque_residuals(loop, r, theta_b, drive, coulomb_width) for r in records]
    torque = (math.nan if any(t is None for t in torques) else
              float(np.sqrt(np.mean(np.concatenate([t.ravel() for t in torques]) ** 2))))
    return Prediction(position, torque, tuple(q for _, q in replays))


def validation_of(loop: ClosedLoop, records: Sequence[Record], identified: Tuple,
                  prior: Tuple, dt: float, delay: int, coulomb_width: float,
                  still: float = 0.0) -> Validation:
    """
    Predict validation records with the identified model and with the prior.

    :param loop: The closed loop.
    :param records: The validation records.
    :param identified: The identified model: (base parameters, frictions and offsets).
    :param prior: The prior: (base parameters, frictions and offsets).
    :param dt: Time step [s].
    :param delay: The loop's delay [steps].
    :param coulomb_width: Width of the Coulomb friction [rad/s].
    :param still: Records end where the arm stands still [rad].
    :return: Both predictions, with the measured positions they are compared with.
    """
    mine = predict(loop, records, *identified, dt, delay, coulomb_width, still)
    theirs = predict(loop, records, *prior, dt, delay, coulomb_width, still)
    measured: List[Tuple[np.ndarray, np.ndarray]] = []
    for record, replay in zip(records, mine.replays):
        span = len(replay)
        measured.append((record.t[:span], record.q[:span]))
    return Validation(len(records), mine, theirs,
                      tuple(str(getattr(r.experiment, 'label', '')) for r in records),
                      tuple(measured))
