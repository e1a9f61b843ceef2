"""Any-angle output: pull a grid path taut, measure it, resample it.

The search returns 8-connected cells; a robot would rather drive the
straight lines between them. :func:`taut_path` shortcuts the path between
cell centres wherever the straight segment is free (the exact supercover
test of :func:`illm_planner.core.kernels.supercover_free`, so a segment never
touches a blocked cell, corners included) and, with costs, only where the
segment costs no more than the cells it replaces. Costs of any polyline are
measured one way, :func:`polyline_cost`: the line integral of
``1 + cost_weight * v / 100`` along it, ``v`` the traversal cost of the cell
under each point. So the taut path is never longer and never costlier than
the grid path it came from.

Examples
--------
>>> import numpy as np
>>> from illm_planner.core.grid import Grid
>>> from illm_planner.core.search import plan_path
>>> g = Grid.from_blocked(np.zeros((5, 9), bool))
>>> taut_path(g, plan_path(g, (0, 0), (8, 2)).path).tolist()
[[0, 0], [8, 2]]
"""

from __future__ import annotations

import math
from typing import Tuple

import numpy as np

from . import kernels as K
from .grid import Grid

__all__ = ["taut_path", "corners", "polyline_length", "polyline_cost", "resample", "clearance_stats"]


def _as_points(path) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(path, dtype=np.int64).reshape(-1, 2))


def taut_path(grid: Grid, path, cost_weight: float = 0.0) -> np.ndarray:
    """Corners of ``path`` pulled taut, as (K, 2) int32 ``[x, y]`` cells, first and last kept.

    Greedy line of sight from each corner along the path; a shortcut is
    taken only when its segment touches no blocked cell and, when
    ``cost_weight > 0``, when its :func:`polyline_cost` does not exceed that
    of the stretch of path it replaces.
    """
    p = _as_points(path)
    if len(p) <= 2:
        return p.astype(np.int32)
    # Binary map: no costs to read (computing them would make the first plan on a map pay).
    costs = grid.costs_flat if cost_weight > 0 else None
    idx = K.string_pull(grid.blocked_flat, costs, grid.width, p, K.per_unit(cost_weight))
    return p[idx].astype(np.int32)


def corners(path) -> np.ndarray:
    """The cells of a grid path where its direction changes (first and last included)."""
    p = _as_points(path)
    if len(p) <= 2:
        return p.astype(np.int32)
    d = np.diff(p, axis=0)
    turn = np.any(d[1:] != d[:-1], axis=1)
    keep = np.concatenate([[True], turn, [True]])
    return p[keep].astype(np.int32)


def polyline_length(vertices) -> float:
    """Euclidean length of a polyline through cell centres."""
    p = np.asarray(vertices, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return 0.0
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


def polyline_cost(grid: Grid, vertices, cost_weight: float) -> float:
    """Line integral of ``1 + cost_weight * v / 100`` along the polyline between cell centres.

    Equals :func:`polyline_length` when ``cost_weight`` is 0.
    """
    p = _as_points(vertices)
    if len(p) < 2:
        return 0.0
    if cost_weight == 0:
        return polyline_length(p)
    return float(K.polyline_cost(grid.costs_flat, grid.width, p, K.per_unit(cost_weight)))


def resample(vertices, step: float = 1.0) -> np.ndarray:
    """Points along the polyline at most ``step`` cells apart, every vertex included, (M, 2) float64.

    Each segment is cut into ``ceil(length / step)`` equal pieces, so a
    controller gets about one pose per cell length on a straight run.
    """
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"resample step must be a finite number > 0, got {step!r}")
    p = np.asarray(vertices, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return p.copy()
    d = p[1:] - p[:-1]
    pieces = np.array([max(1, int(math.ceil(math.hypot(dx, dy) / step - 1e-9))) for dx, dy in d.tolist()])
    # All segments at once (a loop of small numpy calls per segment cost ~1.5 ms at 4000^2):
    # point k (1..n) of a segment cut into n pieces is a + (k / n) * (b - a).
    seg = np.repeat(np.arange(len(d)), pieces)
    k = np.arange(1, len(seg) + 1) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    t = (k.astype(np.float64) / pieces[seg])[:, None]
    return np.concatenate([p[:1], p[:-1][seg] + t * d[seg]])


def clearance_stats(grid: Grid, points) -> Tuple[float, float]:
    """(min, mean) distance in cells from each point to the nearest blocked cell.

    Points are in cell units (integer = a cell centre); each takes the
    clearance of the cell it lies in. ``inf`` on a map without obstacles.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0:
        return math.nan, math.nan
    c = np.floor(p + 0.5).astype(np.int64)
    c[:, 0] = np.clip(c[:, 0], 0, grid.width - 1)
    c[:, 1] = np.clip(c[:, 1], 0, grid.height - 1)
    d = grid.clearance[c[:, 1], c[:, 0]].astype(np.float64)
    return float(d.min()), float(d.mean())
