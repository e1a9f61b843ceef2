"""Plain-Python reference searches: the baseline benchmarks compare against.

:func:`heapq_astar` is a textbook A* written the way a careful Python
programmer would (``heapq``, flat lists, lazy deletion), with the same
motion model as the compiled core in :mod:`illm_planner.core.search`:

* 8-connected: orthogonal moves cost 1, diagonal moves cost sqrt(2), and a
  diagonal move is allowed only when both orthogonal neighbours it passes
  are free (no corner cutting); octile heuristic;
* 4-connected: unit moves, Manhattan heuristic.

:func:`dijkstra_reference` computes the distance of every cell from a start
under the same model; tests use it as the ground truth for optimality.
Neither function is meant to be fast, only obviously correct and not
needlessly slow.
"""

from __future__ import annotations

import heapq
import math
from typing import List, Tuple

import numpy as np

from ..core.errors import (
    GoalOccupiedError,
    InputError,
    NoPathError,
    OutOfBoundsError,
    StartOccupiedError,
)
from ..core.kernels import per_unit, step_factor

__all__ = ["heapq_astar", "dijkstra_reference", "SQRT2"]

SQRT2 = math.sqrt(2.0)


def _as_blocked(blocked) -> np.ndarray:
    """Accept a bool array or anything with a ``.blocked`` array (a Grid)."""
    arr = getattr(blocked, "blocked", blocked)
    arr = np.asarray(arr)
    if arr.ndim != 2 or 0 in arr.shape:
        raise InputError(f"blocked must be a non-empty 2-D array, got shape {arr.shape}")
    return arr.astype(bool, copy=False)


def _check_connectivity(connectivity: int) -> int:
    if connectivity not in (4, 8):
        raise InputError(f"connectivity must be 4 or 8, got {connectivity!r}")
    return connectivity


def _cell(cell, what: str, w: int, h: int) -> Tuple[int, int]:
    try:
        x, y = cell
    except (TypeError, ValueError):
        raise InputError(f"{what} must be an (x, y) pair, got {cell!r}") from None
    xi, yi = int(x), int(y)
    if xi != x or yi != y:
        raise OutOfBoundsError(f"{what} ({x}, {y}) is not an integer cell")
    if not (0 <= xi < w and 0 <= yi < h):
        raise OutOfBoundsError(f"{what} ({xi}, {yi}) is off the map (width {w}, height {h})")
    return xi, yi


def _neighbours(free: List[bool], idx: int, w: int, h: int, connectivity: int):
    """Yield ``(neighbour_index, step_cost)`` of a free cell.

    Written out by hand (no offset table loop) because this is the inner
    loop of both searches and Python pays for every indirection.
    """
    x = idx % w
    n_ok = idx >= w and free[idx - w]
    s_ok = idx < (h - 1) * w and free[idx + w]
    w_ok = x > 0 and free[idx - 1]
    e_ok = x < w - 1 and free[idx + 1]
    if n_ok:
        yield idx - w, 1.0
    if s_ok:
        yield idx + w, 1.0
    if w_ok:
        yield idx - 1, 1.0
    if e_ok:
        yield idx + 1, 1.0
    if connectivity == 8:
        # Both orthogonal neighbours free => the diagonal is in bounds too.
        if n_ok and w_ok and free[idx - w - 1]:
            yield idx - w - 1, SQRT2
        if n_ok and e_ok and free[idx - w + 1]:
            yield idx - w + 1, SQRT2
        if s_ok and w_ok and free[idx + w - 1]:
            yield idx + w - 1, SQRT2
        if s_ok and e_ok and free[idx + w + 1]:
            yield idx + w + 1, SQRT2


def heapq_astar(blocked, start, goal, connectivity: int = 8):
    """Optimal A* from ``start`` to ``goal`` in plain Python.

    Parameters
    ----------
    blocked : array_like of bool, shape (height, width), or Grid
        True where a cell cannot be entered; indexed ``[y, x]``.
    start, goal : tuple of int
        ``(x, y)`` cells.
    connectivity : {8, 4}
        8: moves cost 1 / sqrt(2), no corner cutting, octile heuristic.
        4: unit moves, Manhattan heuristic.

    Returns
    -------
    path : list of tuple of int
        ``(x, y)`` cells from start to goal, both included.
    length : float
        Sum of the move costs along ``path`` (optimal).
    expansions : int
        Nodes taken off OPEN and expanded (the goal's pop is not counted).

    Raises
    ------
    InputError
        Bad array shape or connectivity.
    OutOfBoundsError
        Start or goal off the map.
    StartOccupiedError, GoalOccupiedError
        Start or goal is blocked.
    NoPathError
        Start and goal are not connected.
    """
    grid = _as_blocked(blocked)
    connectivity = _check_connectivity(connectivity)
    h, w = grid.shape
    sx, sy = _cell(start, "start", w, h)
    gx, gy = _cell(goal, "goal", w, h)
    if grid[sy, sx]:
        raise StartOccupiedError(f"start ({sx}, {sy}) is blocked")
    if grid[gy, gx]:
        raise GoalOccupiedError(f"goal ({gx}, {gy}) is blocked")
    if (sx, sy) == (gx, gy):
        return [(sx, sy)], 0.0, 0

    free = (~grid).ravel().tolist()
    n = w * h
    inf = math.inf
    g = [inf] * n
    parent = [-1] * n
    closed = [False] * n
    s, t = sy * w + sx, gy * w + gx
    diag_bonus = SQRT2 - 2.0

    def heuristic(idx: int) -> float:
        dx = abs(idx % w - gx)
        dy = abs(idx // w - gy)
        if connectivity == 8:
            return dx + dy + diag_bonus * (dx if dx < dy else dy)
        return float(dx + dy)

    g[s] = 0.0
    # Ties on f go to the larger g (smaller h): it heads for the goal and
    # expands fewer nodes, without affecting optimality.
    open_heap = [(heuristic(s), heuristic(s), s)]
    expansions = 0
    push, pop = heapq.heappush, heapq.heappop
    while open_heap:
        _, _, cur = pop(open_heap)
        if closed[cur]:
            continue  # stale entry left behind by a later, cheaper push
        if cur == t:
            break
        closed[cur] = True
        expansions += 1
        gc = g[cur]
        for nb, cost in _neighbours(free, cur, w, h, connectivity):
            if closed[nb]:
                continue
            ng = gc + cost
            if ng < g[nb]:
                g[nb] = ng
                parent[nb] = cur
                hn = heuristic(nb)
                push(open_heap, (ng + hn, hn, nb))
    else:
        raise NoPathError(f"no path from start ({sx}, {sy}) to goal ({gx}, {gy}): "
                          f"they are not connected ({expansions} cells reachable)")

    path = []
    cur = t
    while cur != -1:
        path.append((cur % w, cur // w))
        cur = parent[cur]
    path.reverse()
    return path, g[t], expansions


def dijkstra_reference(blocked, start, connectivity: int = 8, costs=None,
                       cost_weight: float = 0.0) -> np.ndarray:
    """Shortest distance from ``start`` to every cell, by plain Dijkstra.

    Parameters
    ----------
    blocked : array_like of bool, shape (height, width), or Grid
        True where a cell cannot be entered; indexed ``[y, x]``.
    start : tuple of int
        ``(x, y)`` cell.
    connectivity : {8, 4}
        Same motion model as :func:`heapq_astar`.
    costs : array_like of int, shape (height, width), optional
        Per-cell traversal costs 0..99 (``Grid.costs``): with ``cost_weight``
        a move of length d into cell c costs ``d * (1 + cost_weight / 100 * costs[c])``.
    cost_weight : float, default 0.0

    Returns
    -------
    ndarray of float64, shape (height, width)
        Distances indexed ``[y, x]``; ``inf`` where unreachable (including
        blocked cells), 0 at the start.

    Raises
    ------
    InputError, OutOfBoundsError, StartOccupiedError
        As for :func:`heapq_astar`.
    """
    grid = _as_blocked(blocked)
    connectivity = _check_connectivity(connectivity)
    h, w = grid.shape
    sx, sy = _cell(start, "start", w, h)
    if grid[sy, sx]:
        raise StartOccupiedError(f"start ({sx}, {sy}) is blocked")
    free = (~grid).ravel().tolist()
    n = w * h
    factor = None
    if costs is not None and cost_weight > 0:
        factor = step_factor(per_unit(cost_weight), np.asarray(costs, dtype=np.float64).ravel()).tolist()
    dist = [math.inf] * n
    done = [False] * n
    s = sy * w + sx
    dist[s] = 0.0
    heap = [(0.0, s)]
    push, pop = heapq.heappush, heapq.heappop
    while heap:
        d, cur = pop(heap)
        if done[cur]:
            continue
        done[cur] = True
        for nb, cost in _neighbours(free, cur, w, h, connectivity):
            nd = d + (cost if factor is None else cost * factor[nb])
            if nd < dist[nb]:
                dist[nb] = nd
                push(heap, (nd, nb))
    return np.asarray(dist, dtype=np.float64).reshape(h, w)
