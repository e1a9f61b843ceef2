"""The methods ``illm-planner evaluate`` compares, and the simulated waypoint source.

Two of them are deliberately slow plain-Python searches. They rebuild the
*structure* of the baselines in the paper, so that their cost is the cost
the paper measured, not the cost of a good Python A*:

:func:`linear_astar`
    ``A*``: a textbook A* whose OPEN and CLOSED are Python lists. Finding
    the node with the lowest f scans OPEN, "is it in OPEN / CLOSED?" scans
    the lists. Obstacles are looked up in a set (O(1)), so the list scans
    are the whole overhead. Euclidean heuristic (admissible, so the path is
    optimal).
:func:`llm_astar_py`
    ``LLM-A* (py)``: the LLM-A* search as its paper and public code describe
    it (our own code): one A* from start to goal with
    ``f = g + |s - goal| + |s - target|`` (Euclidean), the target advancing
    strictly in order when it is generated as a neighbour of an expanded
    node (closed or not), after which every OPEN entry is re-scored; OPEN a binary heap
    without decrease-key, CLOSED a Python list, and every move's collision
    test run against every obstacle segment.

Both use the core's motion model: 8-connected, cost 1 or sqrt(2), no corner
cutting (a diagonal move needs both orthogonal neighbours free), map border
blocked. Both check a wall-clock limit and raise
:class:`~illm_planner.core.errors.SearchLimitError` when it is reached.

:func:`simulated_waypoints` (the waypoint source ``simulated``, in
:mod:`illm_planner.guidance.simulated`) is an LLM *stand-in* for reproducible
studies (it is not an LLM): 5-8 points near an optimal path, with noise,
redundant points and occasional outliers.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass
from typing import Iterable, List, Optional, Sequence, Tuple

import numpy as np

from ..core.errors import (
    GoalOccupiedError,
    InputError,
    NoPathError,
    OutOfBoundsError,
    SearchLimitError,
    StartOccupiedError,
)
from ..guidance.simulated import SimulatedParams, simulated_waypoints

__all__ = [
    "SQRT2",
    "PyResult",
    "linear_astar",
    "llm_astar_py",
    "segments_for",
    "SimulatedParams",
    "simulated_waypoints",
]

SQRT2 = math.sqrt(2.0)
Cell = Tuple[int, int]

# Expansions between two looks at the clock.
_CLOCK_EVERY = 64


def _check_deadline(deadline, expansions, time_limit, method):
    """Raise SearchLimitError once past ``deadline`` (looked at every _CLOCK_EVERY expansions)."""
    if deadline is not None and expansions % _CLOCK_EVERY == 0 and time.perf_counter() > deadline:
        raise SearchLimitError(f"{method} stopped at the time limit of {time_limit:g} s "
                               f"after {expansions} expansions")

# (dx, dy, cost) of the 8 moves; orthogonal first (the order is irrelevant
# for optimality, fixed for reproducible tie-breaking).
_MOVES = ((1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
          (1, 1, SQRT2), (-1, 1, SQRT2), (1, -1, SQRT2), (-1, -1, SQRT2))


@dataclass(frozen=True)
class PyResult:
    """Outcome of a plain-Python search.

    Attributes
    ----------
    path : list of (int, int)
        ``(x, y)`` cells from start to goal, both included.
    length : float
        Sum of the step costs.
    expansions : int
        Nodes moved to CLOSED.
    search_time : float
        Seconds of search.
    waypoints_reached : int
        Guided search only: waypoints reached before the goal.
    """

    path: List[Cell]
    length: float
    expansions: int
    search_time: float
    waypoints_reached: int = 0


def _check_endpoints(width: int, height: int, is_blocked, start, goal) -> Tuple[Cell, Cell]:
    out = []
    for what, c in (("start", start), ("goal", goal)):
        try:
            x, y = int(c[0]), int(c[1])
        except (TypeError, ValueError, IndexError):
            raise InputError(f"{what} must be an (x, y) cell, got {c!r}") from None
        if not (0 <= x < width and 0 <= y < height):
            raise OutOfBoundsError(f"{what} ({x}, {y}) is off the {width} x {height} map")
        if is_blocked((x, y)):
            raise (StartOccupiedError if what == "start" else GoalOccupiedError)(
                f"{what} ({x}, {y}) is blocked")
        out.append((x, y))
    return out[0], out[1]


def _trace(parent: dict, goal: Cell) -> Tuple[List[Cell], float]:
    path = [goal]
    while path[-1] in parent:
        path.append(parent[path[-1]])
    path.reverse()
    length = 0.0
    for (x0, y0), (x1, y1) in zip(path, path[1:]):
        length += SQRT2 if (x0 != x1 and y0 != y1) else 1.0
    return path, length


def linear_astar(blocked, start, goal, *, time_limit: Optional[float] = None,
                 obstacles: Optional[set] = None) -> PyResult:
    """Textbook A* with linear OPEN and CLOSED lists (the paper's ``A*`` baseline).

    Parameters
    ----------
    blocked : ndarray of bool, shape (H, W)
        True = obstacle, indexed ``[y, x]``.
    start, goal : (int, int)
        ``(x, y)`` cells.
    time_limit : float, optional
        Seconds; :class:`SearchLimitError` when exceeded. None: no limit.
    obstacles : set of (int, int), optional
        The obstacle cells as a set, precomputed by the caller so that the
        conversion is not part of the measured search.

    Returns
    -------
    PyResult
        An optimal path (Euclidean heuristic, admissible).

    Raises
    ------
    OutOfBoundsError, StartOccupiedError, GoalOccupiedError
        Bad endpoints.
    NoPathError
        Goal unreachable.
    SearchLimitError
        ``time_limit`` reached.
    """
    b = np.asarray(blocked, dtype=bool)
    height, width = b.shape
    obs = obstacles if obstacles is not None else _obstacle_set(b)
    start, goal = _check_endpoints(width, height, obs.__contains__, start, goal)
    t0 = time.perf_counter()
    deadline = None if not time_limit or time_limit <= 0 else t0 + time_limit
    gx, gy = goal
    hypot = math.hypot

    def free(x, y):
        return 0 <= x < width and 0 <= y < height and (x, y) not in obs

    # OPEN: parallel lists of nodes and their f values; CLOSED: a list.
    open_nodes: List[Cell] = [start]
    open_f: List[float] = [hypot(start[0] - gx, start[1] - gy)]
    closed: List[Cell] = []
    g = {start: 0.0}
    parent = {}
    expansions = 0
    while open_nodes:
        i = open_f.index(min(open_f))             # linear find-min
        cur = open_nodes.pop(i)
        open_f.pop(i)
        if cur == goal:
            path, length = _trace(parent, goal)
            return PyResult(path, length, expansions, time.perf_counter() - t0)
        closed.append(cur)
        expansions += 1
        _check_deadline(deadline, expansions, time_limit, "A*")
        cx, cy = cur
        gc = g[cur]
        for dx, dy, cost in _MOVES:
            nx, ny = cx + dx, cy + dy
            if not free(nx, ny):
                continue
            if dx and dy and not (free(cx + dx, cy) and free(cx, cy + dy)):
                continue                           # no corner cutting
            nb = (nx, ny)
            if nb in closed:                       # linear CLOSED scan
                continue
            ng = gc + cost
            if ng < g.get(nb, math.inf):
                g[nb] = ng
                parent[nb] = cur
                f = ng + hypot(nx - gx, ny - gy)
                if nb in open_nodes:               # linear OPEN scan
                    open_f[open_nodes.index(nb)] = f
                else:
                    open_nodes.append(nb)
                    open_f.append(f)
    raise NoPathError(f"no path from {start} to {goal} ({expansions} cells reachable)")


def _obstacle_set(blocked: np.ndarray) -> set:
    ys, xs = np.nonzero(blocked)
    return set(zip(xs.tolist(), ys.tolist()))


def segments_for(blocked) -> Tuple[list, list]:
    """The obstacle segments LLM-A* sees: ``[y, x0, x1]`` horizontal, ``[x, y0, y1]`` vertical.

    Parameters
    ----------
    blocked : ndarray of bool or Grid

    Returns
    -------
    (list of tuple, list of tuple)
        Exact decomposition of the obstacle cells
        (:func:`illm_planner.guidance.barriers.barriers_from_grid`), as plain tuples.
    """
    from ..guidance.barriers import barriers_from_grid
    bars = barriers_from_grid(getattr(blocked, "blocked", blocked))
    return ([tuple(r) for r in bars.horizontal.tolist()],
            [tuple(r) for r in bars.vertical.tolist()])


def _orient(ax, ay, bx, by, cx, cy) -> int:
    v = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    return (v > 0) - (v < 0)


def _on(ax, ay, bx, by, cx, cy) -> bool:
    """Collinear point c lies on the closed segment a-b."""
    return min(ax, bx) <= cx <= max(ax, bx) and min(ay, by) <= cy <= max(ay, by)


class _Segment:
    """A closed segment between two lattice points, with an exact intersection test.

    LLM-A* builds a geometry object for every move and intersects it with
    every obstacle segment (no bounding-box pre-test: that is the first
    stage of iLLM-A*'s two-stage test); this is the same work in our terms.
    """

    __slots__ = ("ax", "ay", "bx", "by")

    def __init__(self, ax, ay, bx, by):
        self.ax, self.ay, self.bx, self.by = ax, ay, bx, by

    def intersects(self, o: "_Segment") -> bool:
        ax, ay, bx, by = self.ax, self.ay, self.bx, self.by
        cx, cy, dx, dy = o.ax, o.ay, o.bx, o.by
        o1 = _orient(ax, ay, bx, by, cx, cy)
        o2 = _orient(ax, ay, bx, by, dx, dy)
        o3 = _orient(cx, cy, dx, dy, ax, ay)
        o4 = _orient(cx, cy, dx, dy, bx, by)
        if o1 != o2 and o3 != o4:
            return True
        return ((o1 == 0 and _on(ax, ay, bx, by, cx, cy))
                or (o2 == 0 and _on(ax, ay, bx, by, dx, dy))
                or (o3 == 0 and _on(cx, cy, dx, dy, ax, ay))
                or (o4 == 0 and _on(cx, cy, dx, dy, bx, by)))


def llm_astar_py(width: int, height: int, segments: Tuple[Sequence, Sequence], start, goal,
                 waypoints: Iterable[Cell] = (), *,
                 time_limit: Optional[float] = None) -> PyResult:
    """LLM-A*'s guided search in plain Python (the ``LLM-A* (py)`` method).

    Parameters
    ----------
    width, height : int
        Map size; the border is an obstacle.
    segments : (horizontal, vertical)
        ``[y, x0, x1]`` and ``[x, y0, y1]`` closed obstacle segments
        (:func:`segments_for`).
    start, goal : (int, int)
        ``(x, y)`` cells.
    waypoints : iterable of (int, int)
        Targets in order (usually all the LLM's valid waypoints).
    time_limit : float, optional
        Seconds; :class:`SearchLimitError` when exceeded.

    Returns
    -------
    PyResult
        A collision-free path; not necessarily the shortest.

    Raises
    ------
    OutOfBoundsError, StartOccupiedError, GoalOccupiedError, NoPathError, SearchLimitError
    """
    obstacles = ([_Segment(x0, y, x1, y) for y, x0, x1 in segments[0]]
                 + [_Segment(x, y0, x, y1) for x, y0, y1 in segments[1]])

    def on_obstacle(c) -> bool:
        x, y = c
        if not (0 <= x < width and 0 <= y < height):
            return True
        point = _Segment(x, y, x, y)
        return any(point.intersects(o) for o in obstacles)

    start, goal = _check_endpoints(width, height, on_obstacle, start, goal)
    targets = [tuple(int(v) for v in w) for w in waypoints]
    targets = [t for t in targets if t != start] + [goal]
    t0 = time.perf_counter()
    deadline = None if not time_limit or time_limit <= 0 else t0 + time_limit
    hypot = math.hypot
    gx, gy = goal

    def collides(cx, cy, nx, ny) -> bool:
        # The move's segment between cell centres, tested exactly against
        # every obstacle segment. Obstacles lie on lattice lines, so a
        # diagonal move's segment touches one only at its end cell; the
        # anti-diagonal through the two corner cells catches corner cutting.
        if not (0 <= nx < width and 0 <= ny < height):
            return True
        move = _Segment(cx, cy, nx, ny)
        for o in obstacles:
            if move.intersects(o):
                return True
        if cx != nx and cy != ny:
            corner = _Segment(nx, cy, cx, ny)
            for o in obstacles:
                if corner.intersects(o):
                    return True
        return False

    ti = 0
    tx, ty = targets[0]
    g = {start: 0.0}
    parent = {}
    closed: List[Cell] = []
    open_heap = [(hypot(start[0] - gx, start[1] - gy) + hypot(start[0] - tx, start[1] - ty), start)]
    expansions = 0
    reached = 0
    while open_heap:
        _, cur = heapq.heappop(open_heap)
        if cur in closed:                          # linear CLOSED scan (stale entry)
            continue
        if cur == goal:
            path, length = _trace(parent, goal)
            return PyResult(path, length, expansions, time.perf_counter() - t0,
                            waypoints_reached=reached)
        closed.append(cur)
        expansions += 1
        _check_deadline(deadline, expansions, time_limit, "LLM-A*")
        cx, cy = cur
        gc = g[cur]
        switched = False
        for dx, dy, cost in _MOVES:
            nx, ny = cx + dx, cy + dy
            if collides(cx, cy, nx, ny):
                continue
            nb = (nx, ny)
            # Generating the target as a neighbour advances it, whether or not
            # it is already closed (a closed target is generated again when a
            # neighbour of it is expanded).
            if ti < len(targets) - 1 and nb == targets[ti]:
                ti += 1
                tx, ty = targets[ti]
                reached += 1
                switched = True
            if nb in closed:                       # linear CLOSED scan
                continue
            ng = gc + cost
            if ng < g.get(nb, math.inf):
                g[nb] = ng
                parent[nb] = cur
                heapq.heappush(open_heap, (ng + hypot(nx - gx, ny - gy) + hypot(nx - tx, ny - ty), nb))
        if switched:
            # Re-score every OPEN entry for the new target and rebuild the heap.
            open_heap = [(g[n] + hypot(n[0] - gx, n[1] - gy) + hypot(n[0] - tx, n[1] - ty), n)
                         for _, n in open_heap]
            heapq.heapify(open_heap)
    raise NoPathError(f"no path from {start} to {goal} ({expansions} cells reachable)")
