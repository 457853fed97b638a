"""
The identifier's placement without a reset: a planned move to each release, a measured settle.

A real arm has no reset. :class:`Placer` asks the controller for a ``move`` to the pose (it
plans the smooth trapezoid within the arm's limits, or refuses with the reason), waits for its
``moved`` event, then for the states to show the arm still
(:mod:`.core.identification.settling`). The hold stands off the pose by its steady error (the
model's gravity error, and friction, over the hold gain: 0.14 rad measured on a light link
with a prior 12 % off), so the hold's target is moved by the offset measured, a few times,
until the arm stands near the pose: what is left is within the friction's dead band, and the
fit estimates it with the record's start. Every failure names its cause: the controller's
refusal, the fall guard during the move (the joint and how far it left the reference), an arm
still moving or off the pose ``settle_timeout`` of the arm's time after the move.
"""

from dataclasses import replace
import math
from typing import Callable, List, Optional

import numpy as np

from .arm_client import Aborted, ArmClient, StageError
from .core.dynamics.motion_peaks import largest, motion_peaks, MotionPeaks
from .core.identification.settling import (position_noise, settle_tolerance, settled,
                                           unsettled)
from .recorder import StateRecorder

#: States between two looks at the recorder while a move runs or the arm settles [-].
CHECK_EVERY = 10

#: Corrections of the hold's target by the offset it stood at [-].
CORRECTIONS = 3

#: Share of the position tolerance an offset must exceed to be corrected [-].
CORRECT_ABOVE = 0.2


class Placer:
    """Moves the arm to a pose through the controller and waits until it has settled."""

    def __init__(self, client: ArmClient, recorder: StateRecorder, joint_names,
                 aborted: Callable[[], bool]):
        """
        Keep what a placement needs.

        :param client: The identifier's client of the controller.
        :param recorder: The identifier's joint-state recorder (its history, its events).
        :param joint_names: The arm's joints, for messages.
        :param aborted: Says whether the user asked to abort.
        """
        self.client = client
        self.recorder = recorder
        self.names = tuple(joint_names)
        self._aborted = aborted
        self.noise = 0.0
        #: The arm's stamp when the latest move was asked for [s].
        self._asked = -math.inf
        #: What the moves since :meth:`forget_moves` measured (None: too short to tell).
        self.moves: List[Optional[MotionPeaks]] = []

    def forget_moves(self) -> Optional[MotionPeaks]:
        """
        Give what the moves since the last call measured, combined, and forget them.

        :return: Each joint's peaks over those moves and their seconds, or None.
        """
        peaks, self.moves = largest(self.moves), []
        return peaks

    def position(self) -> Optional[np.ndarray]:
        """
        Give where the arm is: its latest state.

        :return: Positions [rad], or None before any state.
        """
        _, q, _ = self.recorder.latest(0.0)
        return q[-1].copy() if len(q) else None

    def measure_noise(self, span: float = 0.2) -> None:
        """
        Measure the positions' noise on the latest states, for the settle tolerances.

        :param span: How much of the arm's time to look at [s].
        """
        _, q, _ = self.recorder.latest(span)
        self.noise = position_noise(q)

    async def move(self, goal: np.ndarray, **values) -> None:
        """
        Move the arm to a pose on the controller's planned move; return when it has arrived.

        :param goal: The pose [rad].
        :param values: Other controller parameters set with the move (the law's model).
        :raises StageError: If the controller refuses the move (a limit, with the figures),
            the fall guard stops it, or no ``moved`` comes in time.
        """
        self.recorder.expect_move()
        start = self._asked = self._stamp()
        self.recorder.track()
        try:
            await self.client.set_controller(mode='move', q0=np.asarray(goal, dtype=float),
                                             **values)
            while self.recorder.moved is None:
                await self._states()
                self._check_fall('during the move to its release')
                # The controller said the move's duration in its event; a lost event is not
                # waited for forever.
                if self._stamp() - start > 600.0:
                    raise StageError('the controller did not say the move arrived in 600 s')
        finally:
            states = self.recorder.tracked()
        # The states before the controller took the move up are the experiment's (a service
        # call's time of them in lockstep); while it brakes a swing the arm is as fast as the
        # experiment left it: the move's own velocity is after the brake. A move that did not
        # arrive raised above, and has no peaks of its own.
        moved = self.recorder.moved
        started = moved.get('started')
        self.moves.append(motion_peaks(
            *states, brake=float(moved.get('brake', 0.0)),
            start=float(started) if isinstance(started, (int, float)) else None))

    async def place(self, pose: np.ndarray, amplitude: float, timeout: float,
                    **values) -> None:
        """
        Move the arm to a pose and wait until it stands there, still, correcting the hold.

        :param pose: Where it should be [rad].
        :param amplitude: The release's largest displacement from the law's centre [rad].
        :param timeout: How long each settle may take, in the arm's time [s].
        :param values: Other controller parameters set with the move (the law's model).
        :raises StageError: As :meth:`move`; after ``timeout`` or the corrections, naming the
            joint furthest off and its figures; if the fall guard trips meanwhile.
        """
        pose = np.asarray(pose, dtype=float)
        tolerance = settle_tolerance(self.noise, amplitude)
        target = pose.copy()
        for correction in range(CORRECTIONS + 1):
            await self.move(target, **values)
            t, q = await self._still(pose, tolerance, timeout)
            offset = q.mean(axis=0) - pose
            if np.all(np.abs(offset) <= CORRECT_ABOVE * tolerance.position):
                return
            if correction < CORRECTIONS:
                # The hold's steady error is the same a few mrad away: aim off by it.
                target = target - offset
        if not settled(t, q, pose, tolerance):
            raise StageError(f'the arm did not settle at its release after {CORRECTIONS} '
                             'corrections of the hold: '
                             + unsettled(t, q, pose, tolerance, self.names))

    async def _still(self, pose: np.ndarray, tolerance, timeout: float):
        """Wait until the last window of states is still; give them (stamps, positions)."""
        start = self._stamp()
        # Still, wherever it stands: the position is judged (and corrected) by the caller.
        loose = replace(tolerance, position=np.inf)
        while True:
            t, q, _ = self.recorder.latest(tolerance.window)
            if settled(t, q, pose, loose):
                break
            if self._stamp() - start > timeout:
                raise StageError(f'the arm did not settle at its release in {timeout} s: '
                                 + unsettled(t, q, pose, tolerance, self.names))
            await self._states()
            self._check_fall('while it settled')
        return t, q

    def _check_fall(self, when: str) -> None:
        fall = self.recorder.fall
        stamp = None if fall is None else fall.get('stamp')
        # A trip of the law before the move took over (its event late) is not the move's:
        # the move, set after it, replaced the guard's hold.
        if fall is None or fall.get('mode') != 'move' or (
                isinstance(stamp, (int, float)) and stamp < self._asked):
            return
        if 'velocity' in fall:
            raise StageError(f'{fall.get("cause")} {when} (mode {fall.get("mode")}); the '
                             'velocity guard held the arm')
        if 'joint' not in fall:
            # No joint left anything: the move could not start where the swing turned.
            raise StageError(f'{fall.get("cause")} {when}; the controller held the arm')
        excursion = fall.get('excursion')
        size = f' by {abs(excursion):.3f} rad' if isinstance(excursion, (int, float)) else ''
        raise StageError(f'{fall.get("joint")} left the planned reference{size} {when} '
                         f'(mode {fall.get("mode")}); the fall guard held the arm')

    async def _states(self) -> None:
        error = await self.recorder.wait(CHECK_EVERY)
        if self._aborted():
            raise Aborted('aborted')
        if error:
            raise StageError(error)

    def _stamp(self) -> float:
        t, _, _ = self.recorder.latest(0.0)
        return float(t[-1]) if len(t) else 0.0
