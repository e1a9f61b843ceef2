"""The route guard: an LLM answer that would make the plan worse is not used.

Before the guided search, the LLM's selected waypoints are compared with the
coarse sketch (:class:`~illm_planner.guidance.coarse.CoarseSource`) of the
same query:

* **route length.** The octile length start -> selected waypoints -> goal
  against the octile length start -> sketch corners -> goal. The first is
  optimistic (its legs ignore the walls between the waypoints), the second
  follows a path that exists, so an LLM route longer by more than
  ``llm_route_margin`` (default 5 %) cannot lead to a shorter plan; the
  waypoints would only pull the search off its way.
* **connected component.** A waypoint that the start cannot reach makes the
  search flood the start's component looking for it. Components are
  labelled once per map on a min-pooled copy (a block is free when any of
  its cells is), at most :data:`LABEL_EXTENT` blocks wide. Pooling that
  way only joins components, never splits one, so "another component" on
  the pooled map is certain on the fine one.

Both cost milliseconds (the labels are cached on the grid). The planner also
asks :func:`unreachable` before any source runs: a goal outside the start's
component is no path, found out without a search.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Optional, Sequence, Tuple

import numba
import numpy as np

from ..core.grid import Grid

__all__ = ["RouteCheck", "check_route", "route_length", "free_components", "unreachable", "LABEL_EXTENT"]

Cell = Tuple[int, int]

#: Longest side, in blocks, of the map the components are labelled on.
LABEL_EXTENT = 1024
_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class RouteCheck:
    """The route guard's verdict on one LLM answer.

    Attributes
    ----------
    llm_route : float
        Octile length start -> selected waypoints -> goal, cells.
    coarse_route : float
        Octile length start -> coarse sketch corners -> goal, cells.
    ratio : float
        ``llm_route / coarse_route`` (1.0 when both are 0).
    margin : float
        The allowed excess (``llm_route_margin``).
    reason : str or None
        Why the waypoints are not used; None when they guide the search.
    check_ms : float
        Time of the check, the coarse sketch included.
    """

    llm_route: float
    coarse_route: float
    ratio: float
    margin: float
    reason: Optional[str]
    check_ms: float

    def as_dict(self) -> dict:
        """Plain JSON-able values."""
        return asdict(self)


def route_length(start: Cell, points: Sequence[Cell], goal: Cell, connectivity: int = 8) -> float:
    """Octile (4-connected: Manhattan) length of the polyline start -> points -> goal, cells."""
    pts = np.asarray([tuple(start)] + [tuple(p) for p in points] + [tuple(goal)], dtype=float)
    d = np.abs(np.diff(pts, axis=0))
    lo, hi = d.min(axis=1), d.max(axis=1)
    if connectivity == 4:
        return float((lo + hi).sum())
    return float((hi - lo + _SQRT2 * lo).sum())


@numba.njit(cache=True)
def _label4(free, labels):  # pragma: no cover - compiled
    """4-connected components of ``free`` into ``labels`` (1, 2, ...; 0 = blocked); their count."""
    h, w = free.shape
    stack = np.empty(h * w, dtype=np.int64)
    n = 0
    for y0 in range(h):
        for x0 in range(w):
            if not free[y0, x0] or labels[y0, x0] != 0:
                continue
            n += 1
            labels[y0, x0] = n
            stack[0] = y0 * w + x0
            top = 1
            while top > 0:
                top -= 1
                y, x = stack[top] // w, stack[top] % w
                for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                    ny, nx = y + dy, x + dx
                    if 0 <= ny < h and 0 <= nx < w and free[ny, nx] and labels[ny, nx] == 0:
                        labels[ny, nx] = n
                        stack[top] = ny * w + nx
                        top += 1
    return n


def free_components(grid: Grid) -> Tuple[np.ndarray, int]:
    """Component labels of the min-pooled free space and the pooling factor, cached on the grid.

    The 8-connected moves without corner cutting connect exactly what
    4-connected moves connect, so 4-connected labels serve both models.
    """
    factor = max(1, -(-max(grid.width, grid.height) // LABEL_EXTENT))

    def build():
        free = ~grid.blocked
        if factor > 1:
            h, w = free.shape
            ph, pw = -(-h // factor), -(-w // factor)
            padded = np.zeros((ph * factor, pw * factor), dtype=bool)
            padded[:h, :w] = free
            free = padded.reshape(ph, factor, pw, factor).any(axis=(1, 3))
        labels = np.zeros(free.shape, dtype=np.int32)
        _label4(np.ascontiguousarray(free), labels)
        labels.setflags(write=False)
        return labels
    return grid.cached(("free_components", factor), build), factor


def unreachable(grid: Grid, start: Cell, goal: Cell, tolerance: float = 0.0) -> bool:
    """True when no cell within ``tolerance`` of ``goal`` is in the start's component: no path exists.

    Exact where it says True, for both motion models and every blocking rule
    (the labels are of ``~grid.blocked``: threshold, unknown cells unless
    ``allow_unknown``, inflation); False on a pooled map means only "not
    known" (pooling joins components). ``start`` must be a free cell; the
    box around ``goal`` covers every cell a search with ``tolerance`` may end on.
    """
    labels, f = free_components(grid)
    home = labels[start[1] // f, start[0] // f]
    r = int(math.floor(tolerance))
    x0, x1 = max(0, goal[0] - r) // f, min(grid.width - 1, goal[0] + r) // f
    y0, y1 = max(0, goal[1] - r) // f, min(grid.height - 1, goal[1] + r) // f
    return not bool((labels[y0:y1 + 1, x0:x1 + 1] == home).any())


def check_route(grid: Grid, start: Cell, goal: Cell, selected: Sequence[Cell], corners: Sequence[Cell],
                margin: float, connectivity: int = 8, t0: Optional[float] = None) -> RouteCheck:
    """Whether the LLM's ``selected`` waypoints may guide the search, against the sketch's ``corners``.

    Parameters
    ----------
    grid : Grid
    start, goal : (int, int)
        The query (free cells).
    selected : sequence of (x, y)
        The LLM waypoints that would guide the search (free cells).
    corners : sequence of (x, y)
        The coarse sketch's corners for the same query.
    margin : float
        How much longer, as a fraction, the LLM's route may be.
    connectivity : {8, 4}
    t0 : float, optional
        ``time.perf_counter()`` when the check began (before the sketch).

    Returns
    -------
    RouteCheck
    """
    t0 = time.perf_counter() if t0 is None else t0
    labels, f = free_components(grid)
    home = labels[start[1] // f, start[0] // f]
    reason = None
    for x, y in selected:
        if labels[y // f, x // f] != home:
            reason = f"LLM waypoint ({x}, {y}) lies in another connected component than the start"
            break
    ours = route_length(start, selected, goal, connectivity)
    theirs = route_length(start, corners, goal, connectivity)
    ratio = ours / theirs if theirs > 0 else 1.0
    if reason is None and ratio > 1.0 + margin:
        reason = (f"the LLM's route through {len(selected)} waypoint(s) is {ours:.1f} cells, "
                  f"{100 * (ratio - 1):.1f} % longer than the coarse sketch's {theirs:.1f} "
                  f"(llm_route_margin {100 * margin:g} %)")
    return RouteCheck(llm_route=ours, coarse_route=theirs, ratio=ratio, margin=float(margin), reason=reason,
                      check_ms=(time.perf_counter() - t0) * 1e3)
