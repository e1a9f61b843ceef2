"""Opt-A*: the optimised A* of iLLM-A*, plain (optimal) or guided by waypoints.

Motion model: 8-connected with costs 1 and sqrt(2) and no corner cutting (a
diagonal move needs both orthogonal neighbours free), or 4-connected.
Heuristic: octile (Manhattan for 4-connected), so plain mode is optimal.

Guided mode is the paper's search: ``f = g + h(s, goal) + h(s, target)``
with ``target`` the current waypoint; the target advances, in order, when
the search generates or expands it; then the top-k OPEN entries are
re-scored at once and the others lazily when popped. Waypoints only attract:
the goal test is the goal itself, so a guided path is always a connected,
collision-free path, just not necessarily the shortest.

Examples
--------
>>> import numpy as np
>>> from illm_planner.core.grid import Grid
>>> from illm_planner.core.search import plan_path
>>> blocked = np.zeros((5, 5), bool); blocked[1:4, 2] = True
>>> r = plan_path(Grid.from_blocked(blocked), (0, 2), (4, 2))
>>> r.path[0].tolist(), r.path[-1].tolist(), round(r.length, 3)
([0, 2], [4, 2], 6.828)
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Iterable, Optional, Tuple

import numpy as np

from . import kernels as K
from .checks import is_finite_real
from .errors import (
    GoalOccupiedError,
    InputError,
    NoPathError,
    OutOfBoundsError,
    SearchCancelledError,
    SearchLimitError,
    StartOccupiedError,
)
from .grid import Grid
from .landmarks import heuristic_at, query_landmarks, thread_compute_ms

__all__ = ["SearchResult", "plan_path", "check_query", "path_length", "warmup", "nearest_free_cell",
           "plain_uses_landmarks"]

Cell = Tuple[int, int]

# Expansions between two looks at the clock: ~1-5 ms of work.
_BUDGET = 1 << 15


@dataclass(frozen=True)
class SearchResult:
    """Outcome of one search.

    Attributes
    ----------
    path : ndarray of int32, shape (N, 2)
        ``[x, y]`` cells from the start to :attr:`goal`, both included.
    length : float
        Path cost (sum of 1 and sqrt(2) steps).
    goal : tuple of int
        The cell reached: the requested goal, or the nearest reachable free
        cell within tolerance.
    expansions : int
        Nodes moved to CLOSED.
    peak_open : int
        Largest OPEN size (heap entries, stale ones included).
    search_time : float
        Seconds spent in the search (validation and JIT compilation excluded).
    memory_bytes : int
        Bytes allocated for the search's arrays at their peak.
    waypoints_reached : int
        How many guiding waypoints the search reached before the goal.
    nodes_touched : int
        Cells the search generated (OPEN or CLOSED at the end): what a
        hash-based CLOSED/OPEN would have had to store.
    cost : float
        Weighted cost the search minimised: each step ``d * (1 + cost_weight
        * v / 100)``, v the traversal cost of the cell entered
        (:attr:`Grid.costs`). Equals ``length`` when ``cost_weight`` is 0.
    landmarks : int
        Landmarks in the heuristic (weighted plain search; 0: octile alone).
    landmark_ms : float
        Milliseconds this search spent computing landmark distances itself
        (0 when the map's precompute or an earlier query had them ready).
    """

    path: np.ndarray = field(repr=False)
    length: float
    goal: Cell
    expansions: int
    peak_open: int
    search_time: float
    memory_bytes: int
    waypoints_reached: int = 0
    nodes_touched: int = 0
    cost: float = math.nan
    landmarks: int = 0
    landmark_ms: float = 0.0

    @property
    def search_ms(self) -> float:
        return self.search_time * 1e3


def path_length(path) -> float:
    """Length of a cell path, each step costing its Euclidean length."""
    p = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    return float(K.path_cost(p)) if len(p) > 1 else 0.0


class _Search:
    """One search's arrays: OPEN, and g / parent / state per node.

    The plain kernels (radix A*, JPS) store nodes densely, one entry per
    map cell: they explore a large share of the map. :func:`K.astar_run`
    (every guided search) stores them in 16 x 16 tiles taken from a pool
    that starts small and doubles, so its memory follows the area it
    explores (see :mod:`.kernels.tiles`).
    """

    def __init__(self, grid: Grid, jps: bool = False, radix: bool = False, costed: bool = False):
        cells = grid.width * grid.height
        self.width = grid.width
        self.tiled = not (jps or radix)
        if self.tiled:
            tw = (grid.width + K.TILE_MASK) >> K.TILE_BITS
            th = (grid.height + K.TILE_MASK) >> K.TILE_BITS
            self.tiles = np.full(tw * th, -1, dtype=np.int32)
            slots = K.TILE_CELLS * (min(tw * th, _POOL_START_TILES) + K.TILES_PER_EXPANSION)
        else:
            self.tiles = _NO_TILES
            slots = cells
        self.state = np.zeros(slots, dtype=np.uint8)   # calloc: pages appear as touched
        # Exact packed g (float g with costs), valid where state != 0.
        self.gcost = np.empty(slots, dtype=np.float64 if costed else np.int64)
        # A* stores a move code; a jump spans many cells, so JPS stores the parent cell.
        self.parent = np.empty(slots, dtype=np.int32 if jps else np.int8)
        self.radix = radix
        self.costed = costed
        cap = 4096 if self.tiled else max(1024, min(cells + 16, 1 << 16))
        # OPEN is either the 4-ary heap (f, packed key) or the radix heap's
        # entry pool (key, cell, next) with its bucket heads; with costs the
        # heads are the bucket ring's, and its near heap (key, cell) follows.
        self.queue = self._alloc(cap)
        self.heads = np.full(K.RING if costed else K.NBUCKETS, -1, dtype=np.int64) if radix else _NO_HEADS
        self.st = np.zeros(K.ST_LEN, dtype=np.int64)
        self.st[K.ST_FOUND] = -1
        self.peak_bytes = self._bytes()

    def _alloc(self, cap):
        if self.radix:
            near = cap if self.costed else 0
            return (np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int32),
                    np.empty(cap, dtype=np.int32), np.empty(near, dtype=np.int64), np.empty(near, dtype=np.int32))
        return np.empty(cap, dtype=np.float64), np.empty(cap, dtype=np.int64)

    def grow(self):
        n = int(self.st[K.ST_USED] if self.radix else self.st[K.ST_HEAP])
        near = int(self.st[K.ST_NEAR])
        old = self.queue
        self.queue = self._alloc(2 * len(old[0]))
        for i, (new, o) in enumerate(zip(self.queue, old)):
            m = near if i >= 3 else n  # the radix pool's arrays, then the near heap's
            new[:m] = o[:m]
        # Both generations exist during the copy.
        self.peak_bytes = max(self.peak_bytes, self._bytes() + sum(o.nbytes for o in old))

    def grow_tiles(self):
        """Double the tile pool (the tile map keeps its pool indices)."""
        old = (self.gcost, self.parent, self.state)
        used = int(self.st[K.ST_TILES]) * K.TILE_CELLS
        slots = 2 * len(self.state)
        self.gcost = np.empty(slots, dtype=old[0].dtype)
        self.parent = np.empty(slots, dtype=old[1].dtype)
        self.state = np.zeros(slots, dtype=np.uint8)
        for new, o in zip((self.gcost, self.parent, self.state), old):
            new[:used] = o[:used]
        self.peak_bytes = max(self.peak_bytes, self._bytes() + sum(o.nbytes for o in old))

    def push_start(self, cell, h):
        if self.tiled:
            w = self.width
            K.seed_start(self.tiles, w, self.gcost, self.parent, self.state, self.st, cell % w, cell // w)
        else:
            self.gcost[cell] = 0
            self.parent[cell] = 0
            self.state[cell] = 1
        if self.radix and self.costed:
            # The ring starts at the start's bucket, with the start alone in the near heap.
            sk, sc = self.queue[3:]
            sk[0] = int(h * K.KEY_SCALE)
            sc[0] = cell
            self.st[K.ST_NEAR] = 1
            self.st[K.ST_LAST] = -1  # the kernel starts the ring at the start's bucket
            self.st[K.ST_FREE] = -1
            self.st[K.ST_USED] = 0
        elif self.radix:
            rk, rc, rn = self.queue[:3]
            rk[0] = int(h * K.KEY_SCALE)
            rc[0] = cell
            rn[0] = -1
            self.heads[0] = 0
            self.st[K.ST_LAST] = rk[0]
            self.st[K.ST_FREE] = -1
            self.st[K.ST_USED] = 1
        else:
            hf, hp = self.queue
            hf[0] = h
            hp[0] = K._pack.py_func(cell, 0, h)
        self.st[K.ST_HEAP] = 1
        self.st[K.ST_PEAK] = 1

    def _bytes(self):
        return (self.tiles.nbytes + self.state.nbytes + self.gcost.nbytes + self.parent.nbytes
                + sum(a.nbytes for a in self.queue) + self.heads.nbytes)


# A tiled search's pool starts at 64 (+4) tiles of 16 x 16 cells (170 KB, untouched pages cost
# nothing) and doubles: the coarse-guided searches on bench-guided's five N = 450 line maps use
# 62-71 tiles, so three of them grow it once (~20 us of a ~0.4 ms search).
_POOL_START_TILES = 64
_NO_TILES = np.zeros(0, dtype=np.int32)
# Radix keys are floor(f * 2**32) in an int64, so f must stay below 2**30.
_RADIX_LIMIT = 2 ** 30
_NO_HEADS = np.zeros(0, dtype=np.int64)
# Share of a query's time limit it may spend computing landmarks (predicted from the last one's speed).
_LANDMARK_SHARE = 0.25


def _check_endpoint(grid: Grid, cell, what: str) -> Cell:
    try:
        x, y = cell
    except (TypeError, ValueError):
        raise OutOfBoundsError(f"{what} must be an (x, y) cell, got {cell!r}") from None
    return grid.check_cell(x, y, what)


# Cells the tolerance scan examines between two looks at the clock.
_RING_BUDGET = 1 << 20


def _nearest(grid: Grid, cell: Cell, radius: float, search: "Optional[_Search]" = None,
             deadline: Optional[float] = None) -> Optional[Cell]:
    """Nearest free cell (or, given ``search``, nearest CLOSED cell) within ``radius`` of ``cell``.

    Scans outwards from ``cell`` a band of rings at a time
    (:func:`K.nearest_ring`) and stops at the first band beyond the best
    cell found, so it costs about the area out to the answer, never more
    than the map whatever ``radius`` is, and constant memory. Raises
    :class:`SearchLimitError` past ``deadline`` (``time.perf_counter``).
    """
    x, y = cell
    if not radius >= 0:
        return None
    reach = max(x, grid.width - 1 - x, y, grid.height - 1 - y)
    r_max = int(min(math.floor(radius), reach))
    nr = np.zeros(K.NR_LEN, dtype=np.int64)
    nr[K.NR_BEST] = -1
    if search is None:
        cells, tiles, want = grid.passable_flat, _NO_TILES, 1
    else:
        cells, tiles, want = search.state, search.tiles, 2
    while not K.nearest_ring(cells, tiles, want, grid.width, grid.height, x, y,
                             float(radius) * float(radius), r_max, nr, _RING_BUDGET):
        if deadline is not None and time.perf_counter() > deadline:
            raise SearchLimitError(
                f"goal tolerance search around ({x}, {y}) stopped at the time limit after "
                f"{int(nr[K.NR_SEEN])} cells")
    best = int(nr[K.NR_BEST])
    return None if best < 0 else (best % grid.width, best // grid.width)


def nearest_free_cell(grid: Grid, cell: Cell, radius: float) -> Optional[Cell]:
    """The free cell nearest ``cell`` within Euclidean ``radius``, or None.

    Ties go to the lower row, then the lower column, so the answer is
    deterministic. Costs about the area out to that cell (bounded by the
    map, whatever ``radius`` is) and constant memory.
    """
    x, y = grid.check_cell(*cell)
    return _nearest(grid, (x, y), float(radius))


def _check_query(grid: Grid, start, goal, tolerance: float, deadline: Optional[float] = None):
    """Checked start and goal cells, and the goal to aim for.

    Raises the errors :func:`plan_path` documents for start and goal.
    """
    sx, sy = _check_endpoint(grid, start, "start")
    gx, gy = _check_endpoint(grid, goal, "goal")
    if grid.blocked[sy, sx]:
        raise StartOccupiedError(f"start ({sx}, {sy}) is blocked: {grid.describe_cell(sx, sy)}")
    if not grid.blocked[gy, gx]:
        return (sx, sy), (gx, gy), (gx, gy)
    target = _nearest(grid, (gx, gy), tolerance, deadline=deadline) if tolerance > 0 else None
    if target is None:
        raise GoalOccupiedError(
            f"goal ({gx}, {gy}) is blocked: {grid.describe_cell(gx, gy)}"
            + (f", and no free cell lies within tolerance {tolerance:g} cells" if tolerance > 0 else ""))
    return (sx, sy), (gx, gy), target


def check_query(grid: Grid, start, goal, tolerance: float = 0.0):
    """Validate a query the way :func:`plan_path` does, without searching.

    Returns
    -------
    start, goal, target : (int, int)
        The checked cells, and the cell to aim for: the goal, or when it is
        blocked the nearest free cell within ``tolerance``.

    Raises
    ------
    OutOfBoundsError, StartOccupiedError, GoalOccupiedError
    """
    return _check_query(grid, start, goal, tolerance)


def plan_path(grid: Grid, start: Cell, goal: Cell, *, waypoints: Iterable[Cell] = (),
              connectivity: int = 8, tolerance: float = 0.0, top_k: int = 100,
              max_expansions: int = 0, time_limit: Optional[float] = None,
              rescore_all: bool = False, algorithm: str = "auto",
              guidance: str = "paper", reach: int = 0, weight: float = 1.0,
              cost_weight: float = 0.0, cancel: Optional[threading.Event] = None,
              landmarks: bool = True) -> SearchResult:
    """Plan a path on ``grid`` from ``start`` to ``goal`` with Opt-A*.

    Parameters
    ----------
    grid : Grid
        The map; ``grid.blocked`` cells are never entered.
    start, goal : (int, int)
        ``(x, y)`` cells.
    waypoints : iterable of (int, int), optional
        Guiding waypoints in order. Empty: plain, optimal A*. A waypoint off
        the map raises :class:`OutOfBoundsError`; blocked ones and the start
        itself are skipped.
    connectivity : {8, 4}
        8: diagonal moves without corner cutting; 4: orthogonal moves only.
    tolerance : float
        In cells. When the goal is blocked or unreachable, plan to the
        reachable free cell nearest the goal within this radius instead.
        Finding it costs about the area out to that cell (at most the map),
        however large the radius, and counts against ``time_limit``.
    top_k : int
        Guided mode: OPEN entries re-scored at once when the target switches.
    max_expansions : int
        Stop with :class:`SearchLimitError` after this many expansions (0 or less: no limit).
    time_limit : float, optional
        Seconds of search after which :class:`SearchLimitError` is raised
        (None, 0 or less: no limit).
    rescore_all : bool
        Guided mode: re-score every OPEN entry on a target switch (LLM-A*'s
        behaviour, for comparisons) instead of the delayed top-k update.
    guidance : {"paper", "chain"}
        Guided mode's heuristic. ``paper``: ``g + h(s, goal) + h(s, target)``,
        the iLLM-A* formula (greedy: once the goal is the target it is
        weighted A* with weight 2). ``chain``: ``g + h(s, target) + h(target,
        next) + ... + h(last, goal)``, an admissible estimate of the cost of
        a path through the remaining waypoints, so the path is near-optimal
        when the waypoints lie near an optimal path (the ``coarse`` source).
    weight : float
        ``chain`` guidance only: f = g + weight * h_chain. 1 keeps the
        heuristic admissible; a little more (the coarse source uses 1.1)
        cuts expansions several-fold for a percent or so of length.
    reach : int
        Guided mode (``astar``): a waypoint counts as reached when the search
        expands a cell within this many cells of it (Chebyshev distance), not
        only the waypoint itself; 0 is the paper's rule.
    landmarks : bool
        Plain search with ``cost_weight`` > 0: bound the cost to the goal by
        the map's landmarks as well as octile (:mod:`.landmarks`: the same
        optimal cost, far fewer expansions). A query computes the (at most
        two) landmarks it picks that are not computed yet (a Dijkstra over
        the map each, ~0.1 s at 1000², cached on the grid), unless that
        would take more than a quarter of ``time_limit``, or a background
        precompute of the map's landmarks runs (:mod:`.landmark_precompute`,
        what the node starts at map intake): it then plans with the ones
        computed, or octile, and waits for none. False: octile alone.
    cancel : threading.Event, optional
        Checked between budgets of expansions (a few ms apart): once set, the
        search stops with :class:`SearchCancelledError`.
    algorithm : {"auto", "astar", "jps"}
        ``astar`` expands cell by cell (the paper's Opt-A*); ``jps`` is jump
        point search, the same optimal cost with far fewer heap operations
        (8-connected only). Its straight-line scans make it slower than A*
        on open maps with scattered walls (the paper's maps), faster on
        mazes and rooms, so ``auto`` means ``astar``.

    Returns
    -------
    SearchResult

    Raises
    ------
    OutOfBoundsError
        Start, goal or a waypoint is off the map.
    StartOccupiedError
        The start cell is blocked.
    GoalOccupiedError
        The goal is blocked and no free cell lies within ``tolerance``.
    NoPathError
        The goal (and every free cell within tolerance) is unreachable.
    SearchLimitError
        ``max_expansions`` or ``time_limit`` was reached first.
    SearchCancelledError
        ``cancel`` was set.
    """
    if connectivity not in (4, 8):
        raise InputError(f"connectivity must be 4 or 8, got {connectivity!r}")
    if top_k < 1:
        raise InputError(f"top_k must be >= 1, got {top_k}")
    if algorithm not in ("auto", "astar", "jps"):
        raise InputError(f"algorithm must be auto, astar or jps, got {algorithm!r}")
    if not is_finite_real(tolerance) or tolerance < 0:
        raise InputError(f"tolerance must be a finite number of cells >= 0, got {tolerance!r}")
    tolerance = float(tolerance)
    if int(reach) != reach or reach < 0:
        raise InputError(f"reach must be an integer >= 0, got {reach!r}")
    if not is_finite_real(weight) or weight < 1.0:
        raise InputError(f"weight must be a finite number >= 1, got {weight!r}")
    if guidance not in ("paper", "chain"):
        raise InputError(f"guidance must be paper or chain, got {guidance!r}")
    if algorithm == "jps" and connectivity != 8:
        raise InputError("jump point search needs connectivity 8")
    check_deadline = None if time_limit is None or time_limit <= 0 else time.perf_counter() + time_limit
    if not is_finite_real(cost_weight) or cost_weight < 0:
        raise InputError(f"cost_weight must be a finite number >= 0, got {cost_weight!r}")
    if algorithm == "jps" and cost_weight > 0:
        raise InputError("jump point search plans on binary maps; use algorithm='astar' with cost_weight > 0")
    (sx, sy), (gx, gy), goal_cell = _check_query(grid, start, goal, tolerance, check_deadline)
    wps = []
    for i, wp in enumerate(waypoints):
        wx, wy = _check_endpoint(grid, wp, f"waypoint {i}")
        if not grid.blocked[wy, wx] and (wx, wy) != (sx, sy):
            wps.append(wy * grid.width + wx)
    if len(wps) >= K.GEN_MASK:
        # Target generations are 12 bits in a heap entry; more switches would
        # make stale entries look current.
        raise InputError(f"at most {K.GEN_MASK - 1} waypoints, got {len(wps)}")
    if algorithm == "jps" and wps:
        # A jump only stops on the target current when it runs, so later
        # targets in already scanned space would be missed.
        raise InputError("jump point search plans without waypoints; use algorithm='astar'")
    _warm_for(_kernel_kind(grid, wps, algorithm, cost_weight), cost_weight > 0, tolerance > 0)
    t0 = time.perf_counter()
    return _run(grid, (sx, sy), goal_cell, wps, connectivity, top_k, max_expansions,
                time_limit, rescore_all, tolerance, (gx, gy), t0, algorithm, guidance,
                int(reach), float(weight), float(cost_weight), cancel, bool(landmarks))


def _kernel_kind(grid, wps, algorithm, cost_weight) -> str:
    """Which search kernel a query runs: "jps", "radix" (plain A*) or "astar" (tiled, guided or not)."""
    if algorithm == "jps":
        return "jps"
    # Plain A* has monotone f: the radix heap serves it (its keys need f < 2**30).
    # With costs a move costs up to (1 + 0.99 * cost_weight) times its length.
    if not wps and 3 * (1.0 + cost_weight) * (grid.width + grid.height) * max(grid.width, grid.height) \
            < _RADIX_LIMIT:
        return "radix"
    return "astar"


def plain_uses_landmarks(grid: Grid, cost_weight: float) -> bool:
    """Whether a plain query on ``grid`` at ``cost_weight`` bounds its cost by landmarks (what to precompute for)."""
    return cost_weight > 0 and _kernel_kind(grid, [], "auto", cost_weight) == "radix"


def _run(grid, start, goal_cell, wps, connectivity, top_k, max_expansions, time_limit,
         rescore_all, tolerance, requested_goal, t0, algorithm, guidance="paper", reach=0,
         weight=1.0, cost_weight=0.0, cancel=None, landmarks=True):
    w = grid.width
    passable = grid.passable_flat
    kind = _kernel_kind(grid, wps, algorithm, cost_weight)
    jps = kind == "jps"
    radix = kind == "radix"
    costed = cost_weight > 0
    s = _Search(grid, jps, radix, costed)
    costs = grid.costs_flat if costed else None
    cw = K.per_unit(cost_weight)
    start_i = start[1] * w + start[0]
    goal_i = goal_cell[1] * w + goal_cell[0]
    wp_arr = np.asarray(wps, dtype=np.int64) if wps else np.zeros(1, dtype=np.int64)
    guided = len(wps) > 0
    conn8 = connectivity == 8
    tail = _chain_tail(wps, goal_i, w, conn8) if guided and guidance == "chain" else _NO_TAIL
    h_wp = _octile(start[0], start[1], wps[0] % w, wps[0] // w, conn8) if guided else 0.0
    if guided and guidance == "chain":
        h0 = weight * (float(K._val.py_func(tail[0, 0], tail[0, 1])) + h_wp)
    else:
        h0 = _octile(start[0], start[1], goal_cell[0], goal_cell[1], conn8) + h_wp
    # Landmarks a query computes take at most a quarter of its time limit (else it keeps octile).
    lm_seconds = None if time_limit is None or time_limit <= 0 else time_limit * _LANDMARK_SHARE
    lm_before = thread_compute_ms()
    lm = query_landmarks(grid, cost_weight, connectivity, start_i, goal_i, landmarks,
                         lm_seconds) if radix and costed else None
    lm_ms = thread_compute_ms() - lm_before
    if lm is not None:
        # The bucket ring starts at the start's f: its heuristic with the landmarks.
        h0 = max(h0, heuristic_at(lm, start_i))
    s.push_start(start_i, h0)
    deadline = None if time_limit is None or time_limit <= 0 else t0 + time_limit
    while True:
        if radix:
            status = K.astar_radix_run(passable, costs, cw, w, grid.height, goal_i, conn8, s.gcost,
                                       s.parent, s.state, *s.queue, s.heads, s.st, _BUDGET, max_expansions, lm)
        elif jps:
            status = K.jps_run(passable, w, grid.height, start_i, goal_i, s.gcost, s.parent, s.state,
                               *s.queue, s.st, _BUDGET, max_expansions)
        else:
            status = K.astar_run(passable, costs, cw, w, grid.height, goal_i, wp_arr, len(wps), conn8,
                                 guided, s.tiles, s.gcost, s.parent, s.state, *s.queue, s.st, _BUDGET,
                                 max_expansions, top_k, rescore_all, tail, reach, weight)
        if status == K.FOUND:
            break
        if status == K.HEAP_FULL:
            s.grow()
            continue
        if status == K.TILES_FULL:
            s.grow_tiles()
            continue
        if status == K.PAUSED:
            if cancel is not None and cancel.is_set():
                raise SearchCancelledError(f"search from {start} to {goal_cell} cancelled "
                                           f"after {int(s.st[K.ST_EXP])} expansions")
            if deadline is not None and time.perf_counter() > deadline:
                raise SearchLimitError(
                    f"search from {start} to {goal_cell} stopped at the time limit of {time_limit:g} s "
                    f"after {int(s.st[K.ST_EXP])} expansions")
            continue
        if status == K.LIMIT:
            raise SearchLimitError(
                f"search from {start} to {goal_cell} stopped at max_expansions={max_expansions}")
        # EXHAUSTED: every cell reachable from the start is CLOSED. With a
        # tolerance, the nearest closed candidate near the goal is reachable,
        # and (plain mode, consistent heuristic) its parent chain is optimal.
        if tolerance > 0:
            if jps:
                # JPS closes only jump points, so CLOSED cannot tell which
                # candidates are reachable: settle it with cell-by-cell A*.
                return _run(grid, start, goal_cell, wps, connectivity, top_k, max_expansions,
                            time_limit, rescore_all, tolerance, requested_goal, t0,
                            "astar", guidance, reach, weight, cost_weight, cancel, landmarks)
            c = _nearest(grid, requested_goal, tolerance, s, deadline)
            if c is not None:
                goal_i = c[1] * w + c[0]
                goal_cell = c
                if not guided:
                    break
                # A guided search's parents are not optimal: search again, plainly.
                return _run(grid, start, goal_cell, [], connectivity, top_k, max_expansions,
                            time_limit, False, 0.0, goal_cell, t0, "auto", cost_weight=cost_weight,
                            cancel=cancel, landmarks=landmarks)
            raise NoPathError(
                f"no path from {start} to goal {requested_goal} or any free cell within "
                f"tolerance {tolerance:g} cells ({int(s.st[K.ST_EXP])} cells reachable)",
                expansions=int(s.st[K.ST_EXP]))
        raise NoPathError(f"no path from {start} to {goal_cell}: the goal is not reachable "
                          f"({int(s.st[K.ST_EXP])} cells reachable from the start)",
                          expansions=int(s.st[K.ST_EXP]))
    if jps:
        path = K.trace_jump_path(s.parent, w, start_i, goal_i)
    else:
        path = K.trace_path(s.parent, w, start_i, goal_i, s.tiles)
    elapsed = time.perf_counter() - t0
    length = path_length(path)
    cost = float(K.step_cost_sum(path, costs, w, cw)) if costed else length
    return SearchResult(path=path, length=length, goal=goal_cell, cost=cost,
                        expansions=int(s.st[K.ST_EXP]), peak_open=int(s.st[K.ST_PEAK]),
                        search_time=elapsed, memory_bytes=int(max(s.peak_bytes, s._bytes())),
                        waypoints_reached=int(min(s.st[K.ST_REACHED], len(wps))),
                        nodes_touched=int(s.st[K.ST_TOUCHED]) + 1,
                        landmarks=0 if lm is None else len(lm[1]), landmark_ms=lm_ms)


_NO_TAIL = np.array([[-1, 0]], dtype=np.int64)


def _octile(x, y, gx, gy, conn8):
    """The kernels' heuristic, evaluated in Python (their compiled helpers are for the kernels)."""
    return K._val.py_func(*K._h2.py_func(x, y, gx, gy, conn8))


def _chain_tail(wps, goal_i, width, conn8):
    """``tail[k]``: exact octile cost from waypoint k through the later ones to the goal."""
    # Summed in Python ints and stored once: element-wise numpy stores took
    # ~16 us of a ~400 us guided search at N = 450 (issue 17).
    h2 = K._h2.py_func
    rows = [(0, 0)]
    sa = sb = 0
    b = goal_i
    for a in reversed(wps):
        da, db = h2(a % width, a // width, b % width, b // width, conn8)
        sa += da
        sb += db
        rows.append((sa, sb))
        b = a
    return np.array(rows[::-1], dtype=np.int64)


_WARMED = set()
_WARM_LOCK = threading.Lock()


def warmup() -> None:
    """Compile (or load from the on-disk cache) every kernel once, on a tiny map.

    :func:`plan_path` itself compiles only the kernel a query needs, the
    first time it needs it; this compiles everything up front (benchmarks,
    the build's cache, see ``setup.py``). Thread-safe: a second caller waits
    for the first instead of timing a compile as part of its own search.
    """
    for kind in ("radix", "astar", "jps"):
        for costed in (False, True):
            if kind != "jps" or not costed:
                _warm_for(kind, costed, True)
    for costed in (False, True):
        _warm_for("smooth", costed, False)


def _warm_for(kind: str, costed: bool, tolerance: bool) -> None:
    """Compile what a query of this ``kind`` of kernel (and costs, tolerance) runs, once per process."""
    wanted = [(kind, costed)] + ([("tolerance", False)] if tolerance else [])
    if all(w in _WARMED for w in wanted):
        return
    with _WARM_LOCK:
        for w in wanted:
            if w not in _WARMED:
                _warm_kernels(*w)
                _WARMED.add(w)


def _warm_kernels(kind: str, costed: bool) -> None:
    cw = 1.0 if costed else 0.0
    # Free except the first column, so that costs (the soft inflation layer) are not all 0.
    walled = Grid(np.array([[100, 0, 0, 0]] * 4, dtype=np.int8), cost_radius=2.0, cost_scaling=1.0)
    if kind == "radix":
        K.path_cost(_warm_search(walled, [], 8, cw).path.astype(np.int64))
    elif kind == "astar":
        for guidance in ("paper", "chain"):
            _warm_search(walled, [5], 8, cw, guidance=guidance)
    elif kind == "jps":
        _warm_search(walled, [], 8, 0.0, algorithm="jps")
    elif kind == "smooth":
        path = _warm_search(walled, [], 8, cw).path.astype(np.int64)
        K.string_pull(walled.blocked_flat, walled.costs_flat if costed else None, 4, path, K.per_unit(cw))
        K.supercover_free(walled.blocked_flat, 4, 1, 0, 3, 3)
        walled.clearance  # noqa: B018 - the planner's clearance figures (distance transform)
        if costed:
            K.polyline_cost(walled.costs_flat, 4, path, 0.01)
    elif kind == "tolerance":
        # The scan over the map and over a dense and a tiled search's CLOSED.
        _nearest(walled, (0, 0), 1.0)
        _nearest(walled, (0, 0), 1.0, _Search(walled, radix=True))
        _nearest(walled, (0, 0), 1.0, _Search(walled))


def _warm_search(grid, wps, connectivity, cost_weight, **options):
    """One tiny search through :func:`_run`, so each kernel is called with the types of real use."""
    return _run(grid, (1, 0), (3, 3), list(wps), connectivity, 1, 0, None, False, 0.0, (3, 3),
                time.perf_counter(), options.pop("algorithm", "auto"), cost_weight=cost_weight, **options)
