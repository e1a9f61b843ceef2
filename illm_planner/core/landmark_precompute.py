"""A map's landmarks computed in the background when the map is taken in, not in its first weighted plan.

The first weighted plain query on a map used to pay for the Dijkstras of
its landmarks (:mod:`.landmarks`): 146 ms against 10.8 ms once cached at
1000², seconds at 4000², and uncancellable. :class:`LandmarkPrecompute`
starts them when a map (or a configuration) is taken in, in one daemon
thread, on the very grid the plans use (the distances are cached on it):

* every candidate up to the byte cap (:data:`.landmarks.LANDMARK_BYTES`,
  4 bytes a cell each), in the candidates' order: all 16 up to 1400²
  (64 MB at 1000²), 8 at 2000² (128 MB), 3 at 3000², 2 at 4000², none past
  ~5800² (one would not fit); one after another on one core, since the
  machine's other core is the plans', at nice +10 (:data:`FILL_NICENESS`),
  so on a busy machine the plans get the cores first;
* a plan arriving meanwhile never waits: it uses the landmarks finished so
  far (each is usable once written), or octile, and computes none itself;
  later plans find them all cached (``SearchResult.landmark_ms`` is 0);
* it starts once the map has been current for :data:`FILL_SETTLE_S`: a
  costmap stream replacing its map faster than that starts none (each fill
  would be cancelled with 2-3 of 8 done, a core always busy); until then
  plans compute the landmarks they pick themselves, as without an intake;
* a newer map, a changed ``cost_weight`` or connectivity, or :meth:`stop`
  cancels the fill between two of its steps: a candidate's ring scan
  (~20 ms on a 4000² map with a small free island), a chunk of a
  Dijkstra's start (:data:`.kernels.landmarks.INIT_CHUNK` cells) or a
  budget of its cells (:data:`.kernels.landmarks.LB_BUDGET`, ~10-20 ms,
  more on a busy machine at nice +10); the thread is a daemon and is
  cancelled at exit, so a process exit never waits for it;
* a grid holds one landmark set (:func:`.landmarks.landmarks_for`): a new
  ``cost_weight`` replaces the old one's tables, ``cost_weight`` 0 frees them.

Examples
--------
>>> import numpy as np
>>> from illm_planner.core.grid import Grid
>>> g = Grid(np.zeros((30, 40), np.int8)).with_costs(4.0, 0.5)
>>> pre = LandmarkPrecompute(settle=0.0)
>>> pre.start(g, 2.0, 8)
True
>>> pre.wait(30.0), landmarks_for(g, 2.0, 8).used        # every candidate: the map is small
(True, 16)
>>> pre.stop(1.0)
True
"""

from __future__ import annotations

import atexit
import os
import sys
import threading
import time
import weakref
from typing import Callable, List, Optional

from .grid import Grid
from .landmarks import Landmarks, drop_landmarks, landmarks_for
from .search import plain_uses_landmarks

__all__ = ["LandmarkPrecompute", "FILL_NICENESS", "FILL_SETTLE_S"]

_RUNNING: "weakref.WeakSet[_Fill]" = weakref.WeakSet()
#: Niceness added to a fill thread (Linux: a thread is a task with its own): on a busy machine the
#: plans' threads get the cores first (a nice-10 thread weighs ~1/10 of a nice-0 one), an idle one still
#: runs the fill at full speed.
FILL_NICENESS = 10
#: Seconds a map must stay current before its fill starts. Nav2's global costmap publishes at 1 Hz by
#: default, and at 2 Hz a 1000² map's fill had 2-3 of 8 landmarks done when the next costmap cancelled
#: it; a static map's first plans, sooner than this, compute the two they pick themselves.
FILL_SETTLE_S = 2.0


def _lower_priority() -> None:
    if sys.platform.startswith("linux") and hasattr(os, "setpriority"):
        try:
            tid = threading.get_native_id()
            os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + FILL_NICENESS))
        except OSError:
            pass  # a sandbox refusing it: the fill runs at the plans' priority


class _Fill:
    """One background fill: the grid and key it is for, its thread and its cancel flag."""

    def __init__(self, grid: Grid, cost_weight: float, connectivity: int, name: str,
                 log: Optional[Callable[[str, str], None]], settle: float):
        self.grid = grid
        self.settle = settle
        self.log = log
        self.key = (float(cost_weight), int(connectivity))
        self.cancel = threading.Event()
        self.finished = threading.Event()
        self.landmarks: Optional[Landmarks] = None
        self.complete = False
        self.error: Optional[BaseException] = None
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)

    def is_for(self, grid: Grid, cost_weight: float, connectivity: int) -> bool:
        return self.grid is grid and self.key == (float(cost_weight), int(connectivity))

    def _run(self) -> None:
        if self.cancel.wait(self.settle):
            self.finished.set()   # replaced before it settled: nothing computed
            return
        t0 = time.perf_counter()
        _lower_priority()
        try:
            self.landmarks = landmarks_for(self.grid, *self.key, cancel=self.cancel)
            self.complete = not self.cancel.is_set() and (self.landmarks is None or self.landmarks.fill(self.cancel))
        except Exception as exc:  # noqa: BLE001 - plans then compute their landmarks as before; kept for the caller
            self.error = exc
        finally:
            lm = self.landmarks
            if self.cancel.is_set():
                self.landmarks = None   # an obsolete fill holds no tables (the grid's own slot may)
            self.finished.set()
        if self.log is None:
            return
        if self.error is not None:
            self.log("warning", f"landmark precompute failed, plans compute their landmarks themselves: "
                                f"{type(self.error).__name__}: {self.error}")
        elif self.complete and lm is not None:
            self.log("info", f"landmarks ready for cost_weight {self.key[0]:g}: {lm.used} of {len(lm.cells)} "
                             f"({lm.nbytes / 1e6:.1f} MB) in {(time.perf_counter() - t0) * 1e3:.0f} ms")


class LandmarkPrecompute:
    """The landmarks of the map in use, computed by one background thread; a newer map's cancels them.

    Thread-safe. :meth:`start` returns at once (it only starts a thread),
    so a map callback never waits on a Dijkstra.

    Parameters
    ----------
    name : str
        Name of the fill threads.
    log : callable, optional
        ``log(severity, text)``: a line when a fill is done or failed (from its thread).
    settle : float, optional
        Seconds a map must stay current before its fill starts (default :data:`FILL_SETTLE_S`).
    """

    def __init__(self, name: str = "illm_planner_landmarks", log: Optional[Callable[[str, str], None]] = None,
                 settle: Optional[float] = None):
        self._name = name
        self._log = log
        self._settle = FILL_SETTLE_S if settle is None else float(settle)
        self._lock = threading.Lock()
        self._fill: Optional[_Fill] = None
        self._cancelled: List[_Fill] = []   # cancelled fills whose threads may still run, for stop() to join
        self._stopped = False

    def start(self, grid: Optional[Grid], cost_weight: float, connectivity: int = 8) -> bool:
        """Compute the landmarks plans on ``grid`` will use at ``cost_weight`` and ``connectivity``, in the background.

        The fill already running (or done) for the same grid object and key
        is kept; any other is cancelled. Nothing starts (the fill running is
        still cancelled) for ``grid`` None, when plain plans on it use no
        landmarks (``cost_weight`` 0, see
        :func:`~illm_planner.core.search.plain_uses_landmarks`: the grid's
        landmarks are then freed) or after :meth:`stop`. Returns whether a
        fill is running or done for it. A thread that cannot start raises
        and leaves no fill behind (a later call starts one afresh).
        """
        with self._lock:
            current = self._fill
            if current is not None and current.is_for(grid, cost_weight, connectivity) and not self._stopped:
                return True
            if current is not None:
                self._cancel(current)
            if grid is None:
                return False
            if not plain_uses_landmarks(grid, float(cost_weight)):
                drop_landmarks(grid)   # binary plans read none: the tables of the last weight go
                return False
            if self._stopped:
                return False
            fill = _Fill(grid, cost_weight, connectivity, self._name, self._log, self._settle)
            fill.thread.start()
            _RUNNING.add(fill)
            self._fill = fill
            return True

    def _cancel(self, fill: _Fill) -> None:
        # Under self._lock. The finished ones are let go (a fill holds its grid and tables).
        fill.cancel.set()
        self._fill = None
        self._cancelled = [f for f in self._cancelled + [fill] if f.thread.is_alive()]

    def wait(self, timeout: float) -> bool:
        """Wait until the current fill ended (done or cancelled); True when it did, or when none runs."""
        fill = self._fill
        return fill is None or fill.finished.wait(timeout)

    @property
    def landmarks(self) -> Optional[Landmarks]:
        """The current fill's landmarks (None before its thread made them, or when none runs)."""
        fill = self._fill
        return None if fill is None else fill.landmarks

    @property
    def complete(self) -> bool:
        """Whether the current fill computed every landmark it could (False while running, or none runs)."""
        fill = self._fill
        return fill is not None and fill.finished.is_set() and fill.complete

    @property
    def error(self) -> Optional[BaseException]:
        """What stopped the current fill, if it failed (its plans compute their landmarks themselves)."""
        fill = self._fill
        return None if fill is None else fill.error

    def stop(self, timeout: Optional[float] = None) -> bool:
        """Cancel the fill and start no other; with ``timeout``, wait that long in all for the fill threads.

        Idempotent. Returns True when no fill thread is left running: the
        current one and those cancelled before (a second call still waits
        for what the first left running). Fills that ended are let go.
        """
        with self._lock:
            self._stopped = True
            if self._fill is not None:
                self._cancel(self._fill)
            fills = list(self._cancelled)
        deadline = None if timeout is None else time.monotonic() + timeout
        for fill in fills:
            if deadline is not None:
                fill.thread.join(max(0.0, deadline - time.monotonic()))
        with self._lock:
            self._cancelled = [f for f in self._cancelled if f.thread.is_alive()]
            return not self._cancelled


@atexit.register
def _cancel_at_exit() -> None:
    # Daemon threads are not joined at exit; cancelled, they also stop burning a core while it finishes.
    for fill in list(_RUNNING):
        fill.cancel.set()
