"""Incremental learning off the planning path: one thread fed by a bounded queue.

A plan that used the LLM is queued after its response is built; the worker
runs the planner's ``learn`` (a baseline search, then maybe a store write),
so learning never delays a plan. A full queue skips the example with a
warning. Shutdown discards what is queued, cancels the baseline search in
progress (the shared ``cancel`` event) and waits for a store write that has
begun, each wait bounded.

No rclpy import: the node owns the ROS side; this owns the queue and the thread.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Callable, Dict

from ..core.errors import SearchCancelledError

__all__ = ["LearningWorker", "LEARN_QUEUE_SIZE"]

#: Plans waiting to be learnt from; beyond this an example is skipped with a warning.
LEARN_QUEUE_SIZE = 8

_STOP = object()


class LearningWorker:
    """The learning thread of the node.

    Parameters
    ----------
    cancel : threading.Event
        Set at shutdown: the baseline search in progress stops at its next budget.
    log : callable
        ``log(severity, text)``; must not raise.
    queue_size : int
        Plans waiting at most.
    """

    def __init__(self, *, cancel: threading.Event, log: Callable[[str, str], None],
                 queue_size: int = LEARN_QUEUE_SIZE, name: str = "illm_planner_learning"):
        self._cancel = cancel
        self._log = log
        self._queue_size = queue_size
        self._cond = threading.Condition()
        self._queue: "queue.Queue" = queue.Queue(maxsize=queue_size)
        self._enqueued = self._finished = self._dropped = 0
        self._stopping = False
        # Guards the store write in progress: shutdown waits for it, never cuts it.
        self._store_write = threading.Lock()
        #: The last :class:`~illm_planner.planner.LearnOutcome` (tests and the demo read it).
        self.last_outcome = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def enqueue(self, planner, grid, start, goal, result, tolerance) -> None:
        """Queue one plan to learn from (skipped with a warning when the queue is full or stopping)."""
        with self._cond:
            if self._stopping:
                return
            try:
                self._queue.put_nowait((planner, grid, start, goal, result, tolerance))
            except queue.Full:
                self._dropped += 1
                self._log("warning", f"learning queue full ({self._queue_size} pending): this plan is not "
                                     "considered as a few-shot example")
                return
            self._enqueued += 1

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            try:
                planner, grid, start, goal, result, tolerance = item
                # The baseline search answers the same query, tolerance included; shutdown
                # cancels it, and waits for a store write that has begun (the lock).
                with self._store_write:
                    if self._cancel.is_set():
                        continue
                    outcome = planner.learn(grid, start, goal, result, tolerance=tolerance, cancel=self._cancel)
                self.last_outcome = outcome
                self._log("info", f"learning {start} -> {goal}: {'stored' if outcome.stored else 'not stored'} "
                                  f"({outcome.reason})")
            except SearchCancelledError:
                self._log("info", "learning cancelled by shutdown: nothing stored")
            except Exception as exc:  # noqa: BLE001 - one bad example must not stop learning
                self._log("warning", f"learning failed: {type(exc).__name__}: {exc}")
            finally:
                with self._cond:
                    self._finished += 1
                    self._cond.notify_all()

    def begin_stop(self) -> None:
        """Take no more plans. Quick, idempotent."""
        with self._cond:
            self._stopping = True

    def stop(self, timeout: float) -> None:
        """Discard what is queued, end the thread, wait for a store write that has begun (each wait bounded)."""
        with self._cond:
            self._stopping = True
            discarded = 0
            while True:
                try:
                    self._queue.get_nowait()
                except queue.Empty:
                    break
                discarded += 1
            self._finished += discarded
            self._dropped += discarded
            self._cond.notify_all()
        if discarded:
            self._log("warning", f"shutting down: {discarded} pending learning job(s) discarded")
        self._queue.put(_STOP)
        # The baseline search in progress stops at its next budget (cancel);
        # a store write that has begun holds _store_write until it is complete.
        self._thread.join(timeout)
        if self._store_write.acquire(timeout=timeout):
            self._store_write.release()
        else:
            self._log("warning", f"a few-shot store write still running after {timeout:.0f} s")

    def wait_idle(self, timeout: float) -> bool:
        """Wait until every queued plan has been learnt from (or dropped)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._finished < self._enqueued:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    @property
    def stats(self) -> Dict[str, int]:
        """``enqueued``, ``finished`` and ``dropped`` learning jobs."""
        with self._cond:
            return {"enqueued": self._enqueued, "finished": self._finished, "dropped": self._dropped}
