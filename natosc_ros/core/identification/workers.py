"""
Worker processes with a copy of the closed loop, for work that splits into independent items.

Multiple shooting cuts the records into pieces that each start from a state of their own, so
a Gauss-Newton iteration's replays (and their sensitivities) split across processes with
nothing shared but the candidate; the planner's candidate poses are independent too. Each
worker gets the closed loop and a context (the records, or the planner's settings) once, at
its start; a call sends it a function and its share of the items, which it works on at once
(side by side), and gets back each item's result, in the items' order. On a machine of two
cores, with the arm only held meanwhile, a large arm's work takes about half the time.
"""

from concurrent.futures import ProcessPoolExecutor
import multiprocessing
import os
import threading
import time
from typing import Any, Callable, List, Sequence

import numpy as np

from .replay import ClosedLoop

#: The worker's own copy of the loop and the context (set by its initializer).
_STATE: tuple = ()


def follow_parent(interval: float = 1.0) -> None:
    """
    End this worker process when the process that started it is gone.

    A worker blocked on its queue does not notice its parent's death (a node killed
    mid-fit left a worker of 800 MB behind, idle for good): a thread looks every
    ``interval`` seconds whether this process was handed to another parent.

    :param interval: Seconds between looks [s].
    """
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval)
        os._exit(1)

    threading.Thread(target=watch, name='follow_parent', daemon=True).start()


def _adopt(loop: ClosedLoop, context: Any) -> None:
    global _STATE
    _STATE = (loop, context)
    follow_parent()


def _share(function: Callable, items: Sequence[Any]) -> list:
    loop, context = _STATE
    return function(loop, context, items)


#: Fewest joints for which worker processes pay: below, the replays are so cheap, side by
#: side, that starting the processes costs more than they save (a 2-DOF arm's fit of 24 s
#: of records: 7.8 s in one process, 9.1 s over two; a 7-DOF piece costs 3 times as much).
FEWEST_JOINTS = 4


def default_workers(dof: int) -> int:
    """
    Say how many worker processes a fit or a plan uses by default.

    :param dof: The arm's joints.
    :return: ``NATOSC_WORKERS`` if set (a test suite that already runs a process per core
        sets 1); else, for an arm of :data:`FEWEST_JOINTS` joints or more, the cores this
        process may run on, at most 4; else 1, which means none (the work in this process).
    """
    if os.environ.get('NATOSC_WORKERS', '').strip():
        return max(1, int(os.environ['NATOSC_WORKERS']))
    if dof < FEWEST_JOINTS:
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else (
        os.cpu_count() or 1)
    return max(1, min(4, cores))


class LoopWorkers:
    """Worker processes, each with its own copy of a closed loop and a context."""

    def __init__(self, loop: ClosedLoop, context: Any, count: int):
        """
        Start the workers.

        :param loop: The closed loop, copied to each worker as it is now (its candidate).
        :param context: What every item needs beside the loop (the records, settings).
        :param count: How many processes (2 or more).
        """
        self.count = count
        # spawn, not fork: the caller may be a node with DDS threads, which fork would copy
        # in whatever state they are.
        self._pool = ProcessPoolExecutor(
            max_workers=count, mp_context=multiprocessing.get_context('spawn'),
            initializer=_adopt, initargs=(loop, context))

    def shares(self, function: Callable, items: Sequence[Any]) -> List[Any]:
        """
        Call ``function(loop, context, share)`` once per worker, on its share of the items.

        For work that is cheaper done on many items at once (pieces replayed side by side).

        :param function: A module-level function (or a partial of one), giving one result
            per item of its share, in order.
        :param items: The items.
        :return: The results, in the items' order.
        """
        bounds = np.linspace(0, len(items), self.count + 1).round().astype(int)
        jobs = [self._pool.submit(_share, function, list(items[a:b]))
                for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        return [result for job in jobs for result in job.result()]

    def close(self) -> None:
        """Stop the workers."""
        self._pool.shutdown(wait=True, cancel_futures=True)
