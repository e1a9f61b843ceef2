"""python-tcod as a reference search for the benchmarks (the optional ``bench`` extra).

Its graphs follow our motion model: no diagonal step past a blocked orthogonal
cell; with per-cell costs, a step into a cell costs its edge times the cell's
multiplier.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

__all__ = ["TCOD_CARDINAL", "TCOD_DIAGONAL", "import_tcod", "tcod_graph", "tcod_query", "median"]

TCOD_CARDINAL, TCOD_DIAGONAL = 10000, 14142


def import_tcod():
    """``tcod.path``, or None when python-tcod is not installed (or its wheel is broken)."""
    try:
        import tcod.path  # noqa: F401  (optional 'bench' extra)
        return tcod.path
    except Exception:  # noqa: BLE001 - ImportError, or a broken binary wheel
        return None


def tcod_graph(tcod_path, blocked: np.ndarray, cell_cost=None, cardinal: int = TCOD_CARDINAL,
               diagonal: int = TCOD_DIAGONAL, heuristic_scale: int = 1):
    """A tcod ``CustomGraph`` with our motion model: no diagonal past a blocked orthogonal cell.

    ``cell_cost`` (int per cell, default 1) multiplies the ``cardinal`` and
    ``diagonal`` edge costs of a step into the cell; the heuristic is the
    edges times ``heuristic_scale``, admissible while no free cell's
    multiplier is below it.
    """
    free = ~np.asarray(blocked, dtype=bool)
    h, w = free.shape
    cost = free.astype(np.int32) if cell_cost is None else np.where(free, cell_cost, 0).astype(np.int32)
    graph = tcod_path.CustomGraph((h, w))
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        graph.add_edge((dy, dx), cardinal, cost=cost)
    pad = np.zeros((h + 2, w + 2), dtype=bool)
    pad[1:-1, 1:-1] = free
    for dy in (-1, 1):
        for dx in (-1, 1):
            # The edge exists at a node only when both cells it passes are free.
            cond = pad[1:-1, 1 + dx:w + 1 + dx] & pad[1 + dy:h + 1 + dy, 1:-1]
            graph.add_edge((dy, dx), diagonal, cost=cost, condition=cond.astype(np.int8))
    graph.set_heuristic(cardinal=cardinal * heuristic_scale, diagonal=diagonal * heuristic_scale)
    return graph


def tcod_query(tcod_path, graph, start, goal):
    """One timed tcod query; returns (seconds, path as [x, y])."""
    t0 = time.perf_counter()
    pf = tcod_path.Pathfinder(graph)
    pf.add_root((start[1], start[0]))
    ij = pf.path_to((goal[1], goal[0]))
    elapsed = time.perf_counter() - t0
    return elapsed, np.ascontiguousarray(ij[:, ::-1])


def median(xs):
    return float(statistics.median(xs)) if xs else None
