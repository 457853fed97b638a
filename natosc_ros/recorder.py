"""
The identifier's recorder: the joint states of one experiment, from its release on.

A record starts at the release, by stamp: the controller answers every parameter change with a
``configured`` event on ``/controller/events`` naming the last state it answered before the
change, and only later states are kept (the identifier may read them a second or more after the
loop made them). On a simulator the identifier resets the arm after the release and the record
starts at the reset's own state instead, the same in every run. The latest states are kept in
a history, so that the states between the release and the start of the recording are not
lost. It lasts a span of the arm's own time (its stamps), however many messages that is, and
ends early when a watched joint leaves the fall limit, or, if asked, once the arm has stood
still for a while (stiction holds it, and a fit has no use for the rest). Waiters (``wait``)
are resolved by state counts, so that the node's coroutines never block the executor.
"""

from collections import deque
import json
import math
import time
from typing import List, Optional, Tuple

import numpy as np
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from .conversions import command_stamp, JointStateReader
from .core import NatoscError
from .core.identification.experiments import stands_still, STILL_EVERY, STILL_WINDOW

#: How long a release may go unconfirmed by the controller's ``configured`` event [s].
RELEASE_TIMEOUT = 2.0

#: States kept for a recording that starts after its first state came [-].
HISTORY = 20000


class StateRecorder:
    """Counts the joint states, and records those of an experiment."""

    def __init__(self, joint_names, logger):
        """
        Start counting.

        :param joint_names: The arm's joints, in the order of the recorded arrays.
        :param logger: Where a refused state or a missing release event is said.
        """
        self.reader = JointStateReader(joint_names)
        self.logger = logger
        self.count = 0
        self.last_state_wall = time.monotonic()
        self.fell = False
        #: What the controller's guard said when it ended the record, or empty.
        self.fall_cause = ''
        self._until = math.inf
        self._waiters: List[Tuple[float, Future]] = []
        self._recording: Optional[list] = None
        self._watched = np.ones(len(joint_names), dtype=bool)
        self._fall_center = np.zeros(len(joint_names))
        self._fall_limit = math.inf
        self._span = 0.0
        self._configured: List[tuple] = []
        self._release: Optional[tuple] = None
        self._release_after: Optional[float] = None
        self._stamps: deque = deque(maxlen=201)
        self._history: deque = deque(maxlen=HISTORY)
        #: The latest effort commands: (stamp of the state answered [s], efforts [N.m]).
        self._commands: deque = deque(maxlen=HISTORY)
        self._seeded = False
        self._still = 0.0
        self.stopped_early = False
        #: The controller's latest ``moved`` and ``fall`` events since :meth:`expect_move`.
        self.moved: Optional[dict] = None
        self.fall: Optional[dict] = None
        self._tracked: Optional[list] = None

    def period(self) -> Optional[float]:
        """
        Give the interval of the latest joint states: the arm's interface period.

        :return: The median interval of the last 200 stamps [s], or None before 20 states.
        """
        if len(self._stamps) < 21:
            return None
        steps = np.diff(np.array(self._stamps))
        steps = steps[steps > 0.0]
        return float(np.median(steps)) if len(steps) else None

    @property
    def waiting(self) -> bool:
        """
        Tell whether a coroutine waits for states.

        :return: True if a wait is pending.
        """
        return bool(self._waiters)

    def on_joint_state(self, msg: JointState) -> None:
        """
        Count a joint state; record it if an experiment runs and it is the experiment's.

        :param msg: The joint state.
        """
        try:
            stamp, q, dq, effort = self.reader.read(msg)
        except NatoscError as err:
            self.logger.error(f'ignoring joint state: {err}', throttle_duration_sec=1.0)
            return
        self.count += 1
        if not self._history or stamp != self._history[-1][0]:
            # Only a new stamp says the loop runs: lockstep's sim_node re-sends its last
            # state while no command comes, and a dead controller would then never be seen.
            self.last_state_wall = time.monotonic()
        if self._history and stamp < self._history[-1][0]:
            if self._recording is not None:
                # Within a record a clock that goes back is two arms on one topic (or one
                # restarted): the record would mix them.
                self.resolve(f'joint states went back in time during the record, from '
                             f'{self._history[-1][0]:.3f} s to {stamp:.3f} s: a second '
                             'publisher of /joint_states (another arm or simulator on this '
                             'ROS domain), or the arm restarted')
            # The arm's clock went back: a restarted arm. Its old states are no longer it.
            self._history.clear()
            self._stamps.clear()
        self._stamps.append(stamp)
        # The effort is the torque the arm applied, which tells the loop's delay; an arm
        # that does not report it leaves it out.
        sample = (stamp, q, dq, effort if len(msg.effort) == len(msg.name) else None)
        self._history.append(sample)
        if self._tracked is not None and (not self._tracked or stamp > self._tracked[-1][0]):
            self._tracked.append(sample)
        if self._recording is not None:
            after = self._released_after()
            if after is not None:
                # The states that came before the recording started are in the history.
                for past in (self._history if not self._seeded else (sample,)):
                    self._take(past, after)
                self._seeded = True
            if stamp >= self._until:
                # The state the controller's guard tripped at (on_controller_event).
                self.resolve(None)
                return
            if not self._recording:
                self.resolve(None, due_only=True)
                return
            span = self._recording[-1][0] - self._recording[0][0]
            if np.any(np.abs(q - self._fall_center)[self._watched] > self._fall_limit):
                self.fell = True
                self.resolve(None)
                return
            if span >= self._span - 1e-9:
                self.resolve(None)
                return
            if self._still > 0.0 and span >= 2.0 * STILL_WINDOW and \
                    len(self._recording) % STILL_EVERY == 0 and self._stood_still():
                self.stopped_early = True
                self.resolve(None)
                return
        self.resolve(None, due_only=True)

    def _stood_still(self) -> bool:
        # The samples of the last window, newest first, until one is older than the window.
        last = self._recording[-1][0]
        window = []
        for sample in reversed(self._recording):
            if sample[0] < last - STILL_WINDOW - 1e-9:
                break
            window.append(sample[1])
        return stands_still(np.array(window)[:, self._watched], self._still)

    def _take(self, sample: tuple, after: float) -> None:
        # By stamp: a re-sent state is not a new sample, and a state the controller
        # answered before the release belongs to the hold.
        if after < sample[0] <= self._until and (not self._recording
                                                 or sample[0] > self._recording[-1][0]):
            self._recording.append(sample)

    def on_command(self, msg: Float64MultiArray) -> None:
        """
        Keep an effort command that says which state it answers (the records' bag holds them).

        :param msg: A command of ``/effort_controller/commands``.
        """
        stamp = command_stamp(msg)
        if stamp is not None and len(msg.data) == len(self.reader.joint_names):
            self._commands.append((stamp[0] + stamp[1] * 1e-9, np.array(msg.data)))

    def commands(self, first: float, last: float) -> Tuple[np.ndarray, np.ndarray]:
        """
        Give the commands that answered the states of a span.

        :param first: The span's first stamp [s].
        :param last: Its last stamp [s].
        :return: (stamps of the states answered [s], efforts, one row per command [N.m]),
            oldest first.
        """
        kept = [c for c in self._commands if first - 0.5e-9 <= c[0] <= last + 0.5e-9]
        if not kept:
            return np.zeros(0), np.zeros((0, len(self.reader.joint_names)))
        return np.array([c[0] for c in kept]), np.array([c[1] for c in kept])

    def on_controller_event(self, msg: String) -> None:
        """
        Note the controller's ``configured`` events (when a release took effect).

        :param msg: An event of ``/controller/events`` (JSON).
        """
        try:
            event = json.loads(msg.data)
        except ValueError:
            return
        if not isinstance(event, dict):
            return
        if event.get('event') == 'states_resumed' and event.get('holding') and \
                self._recording is not None:
            # The loop stopped mid-record and the controller now holds the arm: the rest of
            # the record would be the hold, not the experiment.
            self.resolve(f'the joint states stopped for {event.get("gap", math.nan):.3g} s of '
                         "the arm's time during the record; the controller now holds the arm")
            return
        if event.get('event') == 'moved':
            self.moved = event
        elif event.get('event') == 'fall':
            self.fall = event
            if self._recording is not None and isinstance(event.get('stamp'), (int, float)):
                self._fall_in_record(event)
                return
        if event.get('event') == 'configured':
            self._configured.append((event.get('stamp'), event.get('mode')))
            # Only the events since the last release matter; a user's changes between
            # experiments must not pile up.
            del self._configured[:-100]

    def _fall_in_record(self, event: dict) -> None:
        """End the record at the controller's trip, or fail it if the trip came first."""
        stamp = float(event['stamp'])
        released = -math.inf
        if self._release is not None:
            stamps = [s for s, mode in self._configured
                      if mode == self._release[0] and isinstance(s, (int, float))]
            released = float(stamps[0]) if stamps else math.inf
        if stamp < released:
            # Before this release (the event late): the release, set after it, replaced the
            # guard's hold.
            return
        cause = event.get('cause') or f'{event.get("joint")} tripped the fall guard'
        after = self._released_after()
        if after is None or stamp <= after:
            # Between the release and a simulator's reset: the record would be the hold.
            self.resolve(f'the controller stopped the experiment before its record began '
                         f'({cause}); it holds the arm')
            return
        # The guard ended the law: what follows its state is the hold it switched to. A fall
        # beyond the limit is told by its excursion, as the check on the states does.
        self._until, self.fell = stamp, True
        self.fall_cause = str(cause) if 'velocity' in event else ''
        self._recording = [s for s in self._recording if s[0] <= stamp]
        if self._history and self._history[-1][0] >= stamp:
            self.resolve(None)
        # Else the states up to the trip are still coming: the state of the trip resolves.

    def expect_move(self) -> None:
        """Forget the last ``moved`` and ``fall`` events: a move is about to start."""
        self.moved = self.fall = None

    def track(self) -> None:
        """Keep every new state from now on, until :meth:`tracked` (a move's states)."""
        self._tracked = []

    def tracked(self):
        """
        Give the states kept since :meth:`track`, and stop keeping them.

        :return: (stamps [s], positions [rad], efforts [N.m] or None), oldest first.
        """
        samples, self._tracked = self._tracked or [], None
        if not samples:
            return np.zeros(0), np.zeros((0, 0)), None
        effort = (np.array([s[3] for s in samples])
                  if all(s[3] is not None for s in samples) else None)
        return (np.array([s[0] for s in samples]), np.array([s[1] for s in samples]), effort)

    def latest(self, span: float):
        """
        Give the states of the last ``span`` of the arm's time.

        :param span: How far back [s].
        :return: (stamps [s], positions [rad], velocities [rad/s]), oldest first; empty
            arrays before any state.
        """
        recent = []
        for sample in reversed(self._history):
            if recent and sample[0] < recent[0][0] - span - 1e-9:
                break
            recent.append(sample)
        # Newest first while gathering (recent[0] is the newest): oldest first now.
        recent.reverse()
        if not recent:
            return np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0))
        return (np.array([s[0] for s in recent]), np.array([s[1] for s in recent]),
                np.array([s[2] for s in recent]))

    def expect_release(self, mode: str) -> None:
        """
        Say that the controller is about to be switched to an experiment's mode.

        :param mode: The experiment's mode; its next ``configured`` event marks the release.
        """
        self._configured.clear()
        self._release = (mode, time.monotonic())
        self._release_after = None

    def start(self, seconds: float, watched: np.ndarray, fall_center: np.ndarray,
              fall_limit: float, first: Optional[float] = None, still: float = 0.0) -> None:
        """
        Start recording the states after the release.

        :param seconds: Span of the arm's time to record [s].
        :param watched: The joints watched for a fall (a mask).
        :param fall_center: The pose a fall is measured from [rad].
        :param fall_limit: Excursion from it that is a fall [rad].
        :param first: Stamp of the first state to record (a reset's) [s]; default: the first
            state after the release.
        :param still: End the record early once no watched joint has moved more than this
            over the last :data:`STILL_WINDOW` [rad]; 0: never.
        """
        self._recording, self.fell, self._seeded = [], False, False
        self.fall_cause, self._until = '', math.inf
        self.stopped_early = False
        self._still = float(still)
        if first is not None:
            # Half a nanosecond below: the stamp came as text, the states as sec + nanosec.
            self._release_after = first - 0.5e-9
        elif self._release is None:
            self._release_after = self._latest()
        self._watched = np.asarray(watched, dtype=bool)
        self._fall_center = np.asarray(fall_center, dtype=float)
        self._fall_limit = float(fall_limit)
        self._span = float(seconds)

    def stop(self) -> list:
        """
        End the recording.

        :return: The recorded (stamp [s], q [rad], dq [rad/s], effort [N.m] or None)
            samples.
        """
        trace, self._recording = self._recording or [], None
        self._release = self._release_after = None
        return trace

    def wait(self, updates: float) -> Future:
        """
        Give a future resolved after ``updates`` more states, or when a record ends.

        :param updates: States to wait for (``math.inf``: until the record ends).
        :return: The future; its result is None or an error message.
        """
        future = Future()
        self._waiters.append((self.count + updates, future))
        return future

    def resolve(self, error: Optional[str], due_only: bool = False) -> None:
        """
        Resolve the waiting futures.

        :param error: What went wrong, or None.
        :param due_only: Only those whose state count is reached.
        """
        keep = []
        for target, future in self._waiters:
            if due_only and self.count < target:
                keep.append((target, future))
            elif not future.done():
                future.set_result(error)
        self._waiters = keep

    def _released_after(self) -> Optional[float]:
        """Give the stamp after which the states are the experiment's; None: not known yet."""
        if self._release_after is not None:
            return self._release_after
        # start() fixed the stamp already where there is no release to wait for.
        mode, sent = self._release
        for stamp, event_mode in self._configured:
            if event_mode == mode:
                self._release_after = self._latest() if stamp is None else float(stamp)
                return self._release_after
        if time.monotonic() - sent > RELEASE_TIMEOUT:
            # A controller without the event: the first samples may be the hold's.
            self.logger.warning(
                'the controller did not say when the release took effect; recording from '
                'now', throttle_duration_sec=10.0)
            self._release_after = self._latest()
        return self._release_after

    def _latest(self) -> float:
        return self._history[-1][0] if self._history else -math.inf
