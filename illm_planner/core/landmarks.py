"""Landmarks: a cost-aware admissible and consistent heuristic for the weighted search (ALT).

Octile ignores the traversal costs, so on a costed map the weighted search
expands every cell whose octile estimate undercuts the weighted optimum
(~11 % above octile on the benchmark's maps: ~2.5x the binary search's
cells). A differential heuristic sees the costs: from a few landmark cells
the distances ``D`` on the symmetric lower-bound graph are computed once per
map and ``cost_weight`` (:func:`kernels.landmarks.lower_bound_distances`),
and ``h(n) = max(octile(n), |D(goal) - D(n)|)`` over the one or two
landmarks that bound the query best at its start.

The candidates are the free cells nearest the map's corners, edge
midpoints and edges' quarter points; a landmark's distances are computed by :meth:`Landmarks.fill`
when the map is taken in (a background thread,
:mod:`.landmark_precompute`: the node and ``IllmPlanner.prepare``), else
lazily, when a weighted plain query first picks it (by octile: the ones
behind its start and goal) (at most :data:`PER_QUERY` per query, so the
first query on a map pays one or two Dijkstras over the map), and cached
on the grid (:meth:`Grid.cached`; a grid is immutable, and
:meth:`Grid.with_costs` drops them with the costs), one set a grid
(another ``cost_weight`` replaces it). Memory: 4 bytes a cell
per computed landmark, at most :data:`LANDMARK_BYTES` in all (then queries
use the ones computed).

Examples
--------
>>> import numpy as np
>>> from illm_planner.core.grid import Grid
>>> values = np.zeros((20, 30), np.int8); values[5:15, 12] = 100   # a wall: costs around it
>>> g = Grid(values).with_costs(4.0, 0.5)
>>> lm = landmarks_for(g, 2.0, 8)
>>> rows = lm.for_query(0, 599)[1]            # corner to corner: computes two landmarks, both useful
>>> len(rows), lm.nbytes == 2 * 4 * 600
(2, True)
"""

from __future__ import annotations

import math
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Optional

import numpy as np

from . import kernels as K
from .grid import Grid
from .kernels import SQRT2
from .kernels.landmarks import CANCELLED, LANDMARK_UNITS, lower_bound_distances

__all__ = ["Landmarks", "heuristic_at", "landmarks_for", "query_landmarks", "thread_compute_ms", "LANDMARK_BYTES",
           "MAX_LANDMARKS", "NO_LANDMARKS"]

#: The most landmarks a map gets: the four corners, the four edge midpoints, then the edges' quarter points.
#: Sixteen round the border, not eight: on 30 random start/goal pairs of the 1000^2 line maps the weighted
#: search expanded 1.19x the binary search's cells with the best two of eight, 0.99x with the best two of
#: sixteen (a pair's landmarks lie more nearly behind its ends).
MAX_LANDMARKS = 16
#: Byte cap of one map's landmark distances (4 bytes a cell each): all 16 up to 1400^2, 8 at 2000^2, two
#: at 4000^2 (about what one dense plain search there allocates: 8-byte g, 1-byte state and parent a cell).
LANDMARK_BYTES = 128 << 20
_NO_TILES = np.zeros(0, dtype=np.int32)
#: Landmarks the search consults per query (the ones with the largest bound at the start).
PER_QUERY = 2
#: Speed of the last landmark Dijkstra in this process (seconds a cell; a first guess until one ran).
_SECONDS_PER_CELL = 150e-9
#: Only Dijkstras over maps this large set the speed: on warm-up's 4x4 map the fixed costs made it
#: 17-50 us a cell (0.11 us is typical), and every later query over ~15k cells then skipped landmarks.
SPEED_SAMPLE_CELLS = 1 << 16
#: Held only to find or make a grid's landmark slot (a dict look-up), never across a build: a plan on
#: one grid never waits for the candidates' ring scans of another (it did: 0.2 s behind a niced fill at 4000²).
_SLOTS_LOCK = threading.Lock()
_THIS_THREAD = threading.local()  # .ms: time this thread spent computing rows (a query's own share)
#: A landmark is used when its bound at the start beats octile's by more than this share.
USEFUL_MARGIN = 1e-3


class Landmarks:
    """One map's landmarks for one ``cost_weight`` and connectivity, their distances computed on demand.

    The candidates are fixed when the object is made (:func:`_candidates`);
    a landmark's Dijkstra runs the first time a query picks it, so a map
    pays for the landmarks its queries use, at most :data:`PER_QUERY` per
    query, and holds at most ``capacity`` of them (the byte cap): once
    full, queries use the ones computed; or :meth:`fill` computes them
    all, in the background, when the map is taken in. Thread-safe: a lock
    serialises the computing, and a query never waits for it (it then
    computes nothing); reading a computed row needs no lock (a row is
    written before its landmark is marked computed).

    Attributes
    ----------
    cells : ndarray of int64, shape (k,)
        Flat index of each candidate landmark cell.
    row : ndarray of int64, shape (k,)
        Each candidate's row of :attr:`dist`, -1 while not computed.
    dist : ndarray of int32, shape (capacity, cells)
        Lower-bound distances in quanta, -1 where unreachable; rows are
        filled in the order landmarks are computed (the rest never written,
        so their pages are never touched).
    quantum : ndarray of float64, shape (capacity,)
        Each row's quantum (a power of two): ``dist * quantum`` is the distance.
    build_ms : float
        Time spent computing the rows.
    """

    def __init__(self, grid: Grid, cw: float, conn8: bool, cells, capacity: int):
        # What the Dijkstra reads, not the grid: the grid caches this object.
        self._map = (grid.passable_flat, grid.costs_flat, grid.width, grid.height)
        self._cw = cw
        self._conn8 = conn8
        self.cells = np.asarray(cells, dtype=np.int64)
        self.row = np.full(len(self.cells), -1, dtype=np.int64)
        self.dist = np.empty((min(capacity, len(self.cells)), grid.width * grid.height), dtype=np.int32)
        self.quantum = np.zeros(len(self.dist), dtype=np.float64)
        self.used = 0
        self.build_ms = 0.0
        self._lock = threading.Lock()      # held while rows are computed
        self._filling = threading.Lock()   # held by a background fill()

    @property
    def nbytes(self) -> int:
        """Bytes of the computed distances."""
        return self.used * self.dist.shape[1] * self.dist.itemsize

    def compute(self, which, max_seconds: Optional[float] = None) -> int:
        """Compute the distances of the candidates ``which`` not computed yet, while rows are free (a query's).

        With ``max_seconds``, nothing is computed when the missing ones would
        take longer by the last Dijkstra's speed (a search's time limit must
        not go on landmarks). Never waits: while a background :meth:`fill`
        runs or another query computes, it computes nothing and returns at
        once (the query uses the rows computed, or octile). Returns how many
        it computed.
        """
        if self._filling.locked() or self._complete(which) or not self._lock.acquire(blocking=False):
            return 0
        try:
            return self._compute_locked(which, max_seconds, os.cpu_count() or 1)
        finally:
            self._lock.release()

    def fill(self, cancel: Optional[threading.Event] = None) -> bool:
        """Compute every candidate, in order, until the rows are full: a map's background precompute.

        One Dijkstra at a time in the calling thread (one core: the other
        is the plans'), each row usable by queries as soon as it is written.
        While it runs, queries compute none themselves (:meth:`compute`).
        Once ``cancel`` is set it stops within one budget of cells
        (:data:`~.kernels.landmarks.LB_BUDGET`), dropping the unfinished
        row. Returns True when nothing is left to compute, False when cancelled.
        """
        with self._filling:
            for i in range(len(self.cells)):
                if cancel is not None and cancel.is_set():
                    return False
                if self.used >= len(self.dist):
                    break
                if self.row[i] >= 0:
                    continue
                with self._lock:  # a query computing now finishes first
                    # Not timed for the queries' guess: a background thread at a low priority is no measure of them.
                    self._compute_locked([i], None, 1, cancel, measure=False)
            return cancel is None or not cancel.is_set()

    def _complete(self, which) -> bool:
        # A row is marked computed only once it is written.
        return self.used >= len(self.dist) or all(self.row[int(i)] >= 0 for i in which)

    def _compute_locked(self, which, max_seconds, cpus: int, cancel=None, measure: bool = True) -> int:
        global _SECONDS_PER_CELL
        missing = [int(i) for i in which if self.row[int(i)] < 0][:len(self.dist) - self.used]
        cells = self.dist.shape[1]
        threads = max(1, min(len(missing), cpus))
        rounds = -(-len(missing) // threads)  # Dijkstras one after another in one thread
        if not missing or (max_seconds is not None and rounds * cells * _SECONDS_PER_CELL > max_seconds):
            return 0
        rows = list(range(self.used, self.used + len(missing)))
        quanta = [None] * len(missing)
        t0 = time.perf_counter()

        def run(k):
            quanta[k] = _distances(self._map, self._cw, self._conn8, int(self.cells[missing[k]]),
                                   self.dist[rows[k]], cancel)
        # One thread each (the kernel releases the GIL): a query's two landmarks on two cores.
        if threads == 1:
            for k in range(len(missing)):
                run(k)
        else:
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(run, range(len(missing))))
        took = time.perf_counter() - t0
        if any(q is None for q in quanta):
            return 0  # cancelled: no row is marked, the next computation writes over them
        for i, r, q in zip(missing, rows, quanta):
            self.quantum[r] = q
            self.row[i] = r
        self.used += len(missing)
        self.build_ms += took * 1e3
        _THIS_THREAD.ms = getattr(_THIS_THREAD, "ms", 0.0) + took * 1e3
        if measure and cells >= SPEED_SAMPLE_CELLS:
            _SECONDS_PER_CELL = took / (cells * rounds)
        return len(missing)

    def distances(self, i: int):
        """Candidate ``i``'s distances in quanta and its quantum, computing them if room is left (None if not)."""
        self.compute([i])
        r = int(self.row[i])
        return None if r < 0 else (self.dist[r], float(self.quantum[r]))

    def bound(self, a: int, b: int) -> np.ndarray:
        """Each candidate's lower bound on the cost between flat cells ``a`` and ``b`` (-1: not computed, unusable)."""
        r = np.maximum(self.row, 0)
        da = self.dist[r, a].astype(np.int64)
        db = self.dist[r, b].astype(np.int64)
        ok = (self.row >= 0) & (da >= 0) & (db >= 0)
        return np.where(ok, np.abs(da - db) * self.quantum[r], -1.0)

    def for_query(self, start: int, goal: int, count: int = PER_QUERY, max_seconds: Optional[float] = None):
        """The kernels' heuristic argument: the ``count`` landmarks bounding start-goal best.

        The ``count`` candidates whose octile bound ``|octile(L, goal) -
        octile(L, start)|`` is largest are computed if need be (room is
        left, and they fit in ``max_seconds``, see :meth:`compute`); then of
        the computed ones the ``count`` with the largest real bound are
        used, if it beats octile at the start (a landmark that bounds
        nothing better only costs lookups). A tuple (dist, rows,
        dist at the goal, quanta); landmarks that do not reach both ends
        (another component) are left out, so every cell the search meets
        has a finite distance.
        """
        w = self._map[2]
        lx, ly = self.cells % w, self.cells // w
        guess = np.abs(_octile(lx, ly, goal % w, goal // w, self._conn8)
                       - _octile(lx, ly, start % w, start // w, self._conn8))
        self.compute(np.argsort(-guess, kind="stable")[:count], max_seconds)
        b = self.bound(start, goal)
        floor = float(_octile(start % w, start // w, goal % w, goal // w, self._conn8)) * (1.0 + USEFUL_MARGIN)
        rows = [int(self.row[i]) for i in np.argsort(-b, kind="stable")[:count] if b[i] >= 0 and b[i] > floor]
        rows_a = np.asarray(rows, dtype=np.int64)
        return (self.dist, rows_a, self.dist[rows_a, goal].astype(np.int64), self.quantum[rows_a].copy())


def heuristic_at(lm_arg, cell: int) -> float:
    """The landmark bound of :meth:`Landmarks.for_query`'s tuple ``lm_arg`` at flat ``cell`` (0.0 with none).

    The float the kernels compute (:func:`.kernels.common.f_bound` without
    octile), for the cells the search starts from.
    """
    dist, rows, at_goal, quantum = lm_arg
    h = 0.0
    for i in range(len(rows)):
        h = max(h, abs(int(at_goal[i]) - int(dist[rows[i], cell])) * float(quantum[i]))
    return h


def _octile(x, y, gx, gy, conn8):
    dx, dy = np.abs(x - gx), np.abs(y - gy)
    if not conn8:
        return (dx + dy).astype(np.float64)
    return np.abs(dx - dy) + np.minimum(dx, dy) * SQRT2


def _candidates(grid: Grid, k: int, cancel: Optional[threading.Event] = None):
    """Free cells nearest the corners, the edge midpoints, then the edges' quarter points (at most ``k``, distinct)."""
    w, h = grid.width, grid.height
    qx, qy = (w - 1) // 4, (h - 1) // 4
    spots = [(0, 0), (w - 1, h - 1), (w - 1, 0), (0, h - 1),
             (w // 2, 0), (w // 2, h - 1), (0, h // 2), (w - 1, h // 2),
             (qx, 0), (w - 1 - qx, h - 1), (w - 1, qy), (0, h - 1 - qy),
             (w - 1 - qx, 0), (qx, h - 1), (w - 1, h - 1 - qy), (0, qy)]
    out = []
    for x, y in spots:
        if len(out) >= k:
            break
        if cancel is not None and cancel.is_set():
            return None  # a ring scan is ~20 ms on a 4000² map with a small free island: cancel between them
        nr = np.zeros(K.NR_LEN, dtype=np.int64)
        nr[K.NR_BEST] = -1
        reach = max(w, h)
        # The ring scan (goal tolerance's): one call covers the map, whatever the budget says.
        while not K.nearest_ring(grid.passable_flat, _NO_TILES, 1, w, h, x, y, 2.0 * reach * reach, reach, nr,
                                 1 << 62):
            pass
        c = int(nr[K.NR_BEST])
        if c >= 0 and c not in out:
            out.append(c)
    return out


def _distances(grid_map, cw: float, conn8: bool, source: int, out: np.ndarray,
               cancel: Optional[threading.Event] = None) -> Optional[float]:
    """Fill ``out`` from ``source``; returns the quantum (coarsened until the distances fit), None if cancelled."""
    passable, costs, w, h = grid_map
    x, y = source % w, source // w
    ecc = max(math.hypot(x - cx, y - cy) for cx in (0, w - 1) for cy in (0, h - 1))
    # 16x the farthest corner's straight distance in LANDMARK_UNITS quanta;
    # a map whose detours cost more overflows and retries 16x coarser. The
    # Dijkstra's buckets need a quantum of at most one cell (inv_q >= 1).
    exp = math.ceil(math.log2(16.0 * (ecc + 1.0)))
    units = int(math.log2(LANDMARK_UNITS))
    while exp <= units:
        inv_q = 2.0 ** (units - exp)
        top = lower_bound_distances(passable, costs, cw, w, h, source, conn8, inv_q, out, cancel)
        if top == CANCELLED:
            return None
        if top >= 0:
            return 1.0 / inv_q
        exp += 4
    # Distances past 2**30 cells' length (an absurd cost_weight): the landmark bounds nothing.
    out[:] = -1
    return 0.0


class _Slot:
    """A grid's one landmark set (key and value, swapped as one tuple) and the lock its build holds."""

    def __init__(self):
        self.build = threading.Lock()
        self.held = None   # (key, Landmarks or None)


def _slot(grid: Grid) -> _Slot:
    # The key's kind is "landmarks": Grid.with_costs drops it with the costs.
    with _SLOTS_LOCK:
        return grid.cached(("landmarks",), _Slot)


def landmarks_for(grid: Grid, cost_weight: float, connectivity: int = 8,
                  max_bytes: int = LANDMARK_BYTES, *, block: bool = True,
                  cancel: Optional[threading.Event] = None) -> Optional[Landmarks]:
    """The landmarks of ``grid`` for ``cost_weight``, made on the first call and cached on the grid.

    Their distances are computed as queries pick them (:meth:`Landmarks.for_query`),
    or all at once with ``compute(range(len(cells)))``. None when ``max_bytes``
    holds not even one landmark or no cell is free. A grid holds one set:
    another ``cost_weight``, connectivity or ``max_bytes`` replaces it
    (:func:`drop_landmarks` frees it), so a grid never holds more than
    ``max_bytes``. With ``block`` False (a query's call) it returns None at
    once while another thread makes this grid's set (the candidates' ring
    scans); with ``cancel`` set during them, None and nothing is cached.
    """
    cw = K.per_unit(float(cost_weight))
    conn8 = connectivity == 8
    key = (cw, conn8, int(max_bytes))
    slot = _slot(grid)
    held = slot.held
    if held is not None and held[0] == key:
        return held[1]
    if not slot.build.acquire(blocking=block):
        return None
    try:
        held = slot.held
        if held is not None and held[0] == key:
            return held[1]
        slot.held = None   # the old set is let go before the new one's rows are allocated
        capacity = min(MAX_LANDMARKS, int(max_bytes) // (4 * grid.width * grid.height))
        value = None
        if capacity >= 1 and grid.passable_flat.any():
            cells = _candidates(grid, MAX_LANDMARKS, cancel)
            if cells is None:
                return None
            value = Landmarks(grid, cw, conn8, cells, capacity)
        slot.held = (key, value)
        return value
    finally:
        slot.build.release()


def drop_landmarks(grid: Grid) -> None:
    """Let go of the landmark set cached on ``grid`` (plans holding it keep theirs; the next one makes another)."""
    _slot(grid).held = None


#: :meth:`Landmarks.for_query` with no landmark: the weighted search's octile (the same compiled loop).
NO_LANDMARKS = (np.zeros((0, 1), dtype=np.int32), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
                np.zeros(0, dtype=np.float64))


def thread_compute_ms() -> float:
    """Milliseconds the calling thread has spent computing landmark rows so far (a query's share: before - after)."""
    return getattr(_THIS_THREAD, "ms", 0.0)


def query_landmarks(grid: Grid, cost_weight: float, connectivity: int, start: int, goal: int, use: bool = True,
                    max_seconds: Optional[float] = None):
    """The weighted radix search's heuristic argument for one query (computing landmarks if need be and time allows)."""
    # Never blocks: while a background fill makes this grid's set, the query runs on octile.
    lm = landmarks_for(grid, cost_weight, connectivity, block=False) if use else None
    return NO_LANDMARKS if lm is None else lm.for_query(start, goal, max_seconds=max_seconds)
