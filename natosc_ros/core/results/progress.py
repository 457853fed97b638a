"""
Where a run is: the experiment under way of those planned, the time recorded, the time left.

A 7-DOF identification takes minutes; the identifier reports this after every phase, in its
log and on ``~/progress``. The time left is the mean wall time of the experiments so far times
the experiments left; a fit still to come is not in it (it takes seconds on a planar arm, a
minute or two on 7 joints).
"""

from dataclasses import dataclass, field
import math
import time
from typing import Optional


@dataclass
class Progress:
    """
    A run's progress.

    :ivar call: The service called (``identify``, ``identify_gravity``, ...).
    :ivar stages: Stages in the call [-].
    :ivar started: Wall clock at the call's start (``time.monotonic``) [s].
    """

    call: str
    stages: int
    started: float = field(default_factory=time.monotonic)
    stage: str = ''
    stage_index: int = 0
    phase: str = 'starting'
    done: int = 0
    planned: Optional[int] = None
    simulated: float = 0.0
    experiment_wall: float = 0.0
    #: Wall seconds spent in each phase so far (``planning``, ``experiment``, ``fitting``) [s].
    phase_seconds: dict = field(default_factory=dict)
    _stage_start: int = 0
    _phase_start: float = field(default_factory=time.monotonic)

    def switch(self, phase: str) -> None:
        """
        Enter a phase; the one before gets the wall time since it was entered.

        :param phase: ``planning``, ``experiment``, ``fitting``, ``done`` or ``failed``.
        """
        now = time.monotonic()
        self.phase_seconds[self.phase] = (self.phase_seconds.get(self.phase, 0.0)
                                          + now - self._phase_start)
        self.phase, self._phase_start = phase, now

    def enter(self, stage: str) -> None:
        """
        Start a stage.

        :param stage: Its name.
        """
        self.stage, self.stage_index = stage, self.stage_index + 1
        self.planned, self._stage_start = None, self.done

    def plan(self, planned: Optional[int]) -> None:
        """
        Take the stage's plan.

        :param planned: Experiments it plans, or None (a search).
        """
        self.planned = None if planned is None else self._stage_start + planned

    def experiment_done(self, simulated: float, wall: float) -> None:
        """
        Count a finished experiment.

        :param simulated: Its record's length [s].
        :param wall: Its wall time, placement included [s].
        """
        self.done += 1
        self.simulated += simulated
        self.experiment_wall += wall
        if self.planned is not None:
            # A fall is replaced by one more experiment.
            self.planned = max(self.planned, self.done)

    def seconds_left(self) -> Optional[float]:
        """
        Estimate the wall time the stage's experiments still take (not its fit).

        :return: [s], or None when the stage searches or nothing has finished yet.
        """
        if self.planned is None or not self.done:
            return None
        return max(self.planned - self.done, 0) * self.experiment_wall / self.done

    def as_dict(self) -> dict:
        """
        Give the progress as the ``~/progress`` message has it.

        :return: ``call``, ``stage``, ``stage_index``, ``stages``, ``phase`` (``planning``,
            ``experiment``, ``fitting``, ``done`` or ``failed``), ``experiment`` (the one under
            way or just done), ``planned`` (or None), ``simulated_seconds`` [s],
            ``wall_seconds`` [s], ``seconds_left`` [s] (or None), ``phase_seconds`` (wall
            seconds of each phase so far, the current one not yet counted) [s].
        """
        return {'call': self.call, 'stage': self.stage, 'stage_index': self.stage_index,
                'stages': self.stages, 'phase': self.phase,
                'experiment': self.done + (1 if self.phase == 'experiment' else 0),
                'planned': self.planned, 'simulated_seconds': self.simulated,
                'wall_seconds': time.monotonic() - self.started,
                'seconds_left': self.seconds_left(),
                'phase_seconds': dict(self.phase_seconds)}

    def line(self) -> str:
        """
        Say the progress in one line.

        :return: E.g. ``poses: experiment 3 of 8, 6.0 s recorded, about 40 s of experiments
            left (25 s so far)``.
        """
        return describe(self.as_dict())


def describe(progress: dict) -> str:
    """
    Say a ``~/progress`` message in one line.

    :param progress: The message, as :meth:`Progress.as_dict` gives it.
    :return: The line.
    """
    stage = progress['stage'] or progress['call']
    if progress['stages'] > 1:
        stage += f' (stage {progress["stage_index"]} of {progress["stages"]})'
    planned = progress['planned']
    count = f'{progress["experiment"]}' + (f' of {planned}' if planned else '')
    phase = progress['phase']
    what = {'planning': 'planning', 'moving': 'moving the arm',
            'fitting': f'fitting {progress["experiment"]} records',
            'done': f'done, {progress["experiment"]} experiments',
            'failed': f'failed after {progress["experiment"]} experiments'}.get(
                phase, f'experiment {count}')
    line = f'{stage}: {what}, {progress["simulated_seconds"]:.1f} s recorded'
    left = progress.get('seconds_left')
    if left is not None and math.isfinite(left) and phase in ('experiment', 'planning'):
        line += f', about {left:.0f} s of experiments left'
    return line + f' ({progress["wall_seconds"]:.0f} s so far)'
