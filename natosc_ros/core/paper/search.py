"""
The paper's search (section III-C, steps 1-6), as pure decisions on measured results.

A search proposes the next factor, is told what the experiment measured, and stops when its
objective is met: the gravity stage at the smallest omega before the first fall, the inertia
stage where ``omega^2 = kp``. One common factor for all joints, as in the paper's tables.
"""

from dataclasses import dataclass, field
import math
from typing import List, Optional, Tuple


@dataclass
class Trial:
    """
    One experiment of a search.

    :ivar factor: The common factor tried [-].
    :ivar fell: The arm fell (gravity under-compensated).
    :ivar omega: Measured natural frequency [rad/s]; 0 standing still; NaN if unmeasured.
    """

    factor: float
    fell: bool
    omega: float


@dataclass
class PaperGravitySearch:
    """
    Search the gravity factor as the paper's gravity stage does.

    Step the factors down from a large value; the best is the smallest omega before the
    first fall, refined with a finer step below the last coarse success.

    :ivar start: First factor, large (over-compensated) [-].
    :ivar coarse: Coarse step [-].
    :ivar fine: Fine step near the minimum [-].
    :ivar lowest: Never try below this factor [-].
    """

    start: float = 1.10
    coarse: float = 0.01
    fine: float = 0.001
    lowest: float = 0.5
    trials: List[Trial] = field(default_factory=list)
    _phase: str = 'coarse'
    _done: bool = False

    def propose(self) -> Optional[float]:
        """
        Give the next factor to try.

        :return: The factor, or None when the search is over.
        """
        if self._done:
            return None
        if not self.trials:
            return round(self.start, 6)
        step = self.coarse if self._phase == 'coarse' else self.fine
        factor = _step_down(self._last_standing().factor, step, self.lowest)
        self._done = factor is None
        return factor

    def tell(self, trial: Trial) -> None:
        """
        Take an experiment's result.

        :param trial: What was tried and measured.
        """
        self.trials.append(trial)
        standing = [t for t in self.trials if not t.fell]
        if not trial.fell:
            # omega falls towards the first fall; a rise on the way is the measurement of a
            # multi-joint arm's mixed modes, not the minimum: go on down.
            return
        if self._phase == 'coarse' and standing:
            self._phase = 'fine'
            if round(standing[-1].factor - self.fine, 6) <= trial.factor:
                self._done = True
        else:
            self._done = True

    def result(self) -> Tuple[Optional[float], Optional[float]]:
        """
        Give the best factor and the highest factor that fell.

        :return: (best, fell_at); best is None if every trial fell.
        """
        standing = [t.factor for t in self.trials if not t.fell]
        fallen = [t.factor for t in self.trials if t.fell]
        return (min(standing) if standing else None), (max(fallen) if fallen else None)

    def _last_standing(self) -> Trial:
        standing = [t for t in self.trials if not t.fell]
        return standing[-1] if standing else self.trials[-1]


def _step_down(factor: float, step: float, lowest: float) -> Optional[float]:
    # Rounded so that 1.10 - 10 x 0.01 is 1.0, not 0.9999999999999998.
    following = round(factor - step, 6)
    return following if following >= lowest else None


@dataclass
class PaperInertiaSearch:
    """
    Search the inertia factor as the paper's inertia stage does.

    Step the factors down until ``omega^2 / kp`` crosses 1, then interpolate linearly
    between the two trials that bracket it.

    :ivar kp: Proportional gain of the experiments [1/s^2].
    :ivar start: First factor [-].
    :ivar step: Step [-].
    :ivar lowest: Never try below this factor [-].
    """

    kp: float = 1.25
    start: float = 1.10
    step: float = 0.01
    lowest: float = 0.5
    trials: List[Trial] = field(default_factory=list)
    reason: str = ''
    _done: bool = False

    def ratio(self, trial: Trial) -> float:
        """
        Give the objective of a trial.

        :param trial: A measured trial.
        :return: ``omega^2 / kp`` [-] (1 at the correct inertia).
        """
        return trial.omega ** 2 / self.kp

    def propose(self) -> Optional[float]:
        """
        Give the next factor to try.

        :return: The factor, or None when the search is over.
        """
        if self._done:
            return None
        if not self.trials:
            return round(self.start, 6)
        factor = _step_down(self.trials[-1].factor, self.step, self.lowest)
        self._done = factor is None
        return factor

    def tell(self, trial: Trial) -> None:
        """
        Take an experiment's result.

        :param trial: What was tried and measured; ends the search when omega^2 <= kp,
            or when the answer is predictably below ``lowest`` (see ``reason``).
        """
        self.trials.append(trial)
        if trial.fell or not math.isfinite(trial.omega) or self.ratio(trial) <= 1.0:
            self._done = True
        elif trial.omega > 0.0 and trial.factor / self.ratio(trial) < self.lowest:
            # omega^2 is about proportional to the factor: the answer lies below the range,
            # most likely because a gravity error adds stiffness. Say so rather than walk there.
            self._done = True
            self.reason = (f'omega^2 / kp = {self.ratio(trial):.3f} at factor '
                           f'{trial.factor:.3f} puts the answer near '
                           f'{trial.factor / self.ratio(trial):.3f}, below {self.lowest}: '
                           'identify gravity first, or raise kp above the residual gravity '
                           'stiffness')

    def result(self) -> Optional[float]:
        """
        Give the factor at which ``omega^2 = kp``.

        :return: The interpolated factor, or None without a bracket.
        """
        good = [t for t in self.trials if not t.fell and math.isfinite(t.omega)]
        for high, low in zip(good, good[1:]):
            r_high, r_low = self.ratio(high), self.ratio(low)
            if r_high >= 1.0 >= r_low and r_high != r_low:
                return low.factor + (1.0 - r_low) * (high.factor - low.factor) / (r_high - r_low)
        if good and abs(self.ratio(good[-1]) - 1.0) < 1e-9:
            return good[-1].factor
        return None
