"""The built-in waypoint source ``coarse``: no LLM.

Plan on a max-pooled copy of the map, pull the coarse path taut with
line-of-sight tests, and map its corners back to free cells of the fine map.
Deterministic, a few milliseconds.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import numpy as np

from ..core import kernels as K
from ..core.errors import NoPathError, SearchLimitError
from ..core.grid import Grid
from ..core.search import nearest_free_cell
from .source import Budget, Guidance, SourceJob, WaypointSource
from .waypoints import HIGH_COST, nearest_open_cell

__all__ = ["CoarseSource", "coarse_waypoints", "coarse_factor", "pooled_blocked", "COARSE_WEIGHT",
           "MAX_COARSE_WAYPOINTS"]

# Weight on the coarse source's chain heuristic: measured on the paper's map
# families (illm-planner bench-guided), 1.1 cuts expansions about 4x against
# 1.0 for a few tenths of a percent of path length.
COARSE_WEIGHT = 1.1
# A heap entry holds 12 bits of target generation; a sketch of a huge maze
# can have more corners, so an even subset of at most this many guides.
MAX_COARSE_WAYPOINTS = 4000


def coarse_factor(grid: Grid, extent: int = 2048) -> int:
    """Pooling factor for the coarse source: at least 2, and the coarse map at most ``extent`` cells wide."""
    return max(2, -(-max(grid.width, grid.height) // int(extent)))

Cell = Tuple[int, int]


def pooled_blocked(grid: Grid, factor: int) -> np.ndarray:
    """``grid.blocked`` max-pooled by ``factor`` (a block with any obstacle is blocked), cached."""
    def build():
        b = grid.blocked
        h, w = b.shape
        ph, pw = -(-h // factor), -(-w // factor)
        padded = np.zeros((ph * factor, pw * factor), dtype=bool)
        padded[:h, :w] = b
        pooled = padded.reshape(ph, factor, pw, factor).any(axis=(1, 3))
        pooled.setflags(write=False)
        return pooled
    return grid.cached(("pooled_blocked", factor), build)


def _coarse_grid(grid: Grid, factor: int) -> Grid:
    return grid.cached(("coarse_grid", factor), lambda: Grid.from_blocked(pooled_blocked(grid, factor)))


def _nearest_free(grid: Grid, cell: Cell, radius: float) -> Optional[Cell]:
    if grid.is_free(*cell):
        return cell
    return nearest_free_cell(grid, cell, radius)


# A coarse map this small is sketched optimally: its plain Opt-A* costs
# at most a few milliseconds (512 x 512: about 3 ms), and an optimal sketch
# puts the guided path at about 100.5 % of optimal instead of 102-104 %.
OPTIMAL_SKETCH_CELLS = 512 * 512
# On larger coarse maps, expansions the greedy sketch may spend per coarse
# cell of start-goal distance before it counts as flooding (on the paper's
# line maps it needs about 3; around a giant cross, 200).
SKETCH_GREEDY_BUDGET = 8


def _sketch(cg: Grid, cs: Cell, ce: Cell, budget: Optional[Budget] = None) -> np.ndarray:
    """A start-to-goal path on the coarse map: optimal, or greedy where that is much cheaper.

    Small coarse maps get plain Opt-A* (see :data:`OPTIMAL_SKETCH_CELLS`).
    On large ones a weighted search (the paper's ``f = g + 2h`` once the
    goal is the target) finds a sketch through scattered walls in a few
    expansions per cell of distance, where the optimal one would cost tens
    of milliseconds. Behind a large concave wall, though, it explores the
    whole hollow first and then takes whichever side it reaches, often the
    long one (10 % over optimal on the cross maps). After its budget, plain
    Opt-A* plans the sketch instead: on such maps it is about as fast (its
    radix heap is several times cheaper per expansion) and optimal on the
    coarse map, which brings the guided path from 105 % to about 100.5 %.
    Every search spends the plan's ``budget``.
    """
    budget = budget if budget is not None else Budget()
    what = f"coarse sketch from {cs} to {ce} on the {cg.width} x {cg.height} map"
    if cg.width * cg.height <= OPTIMAL_SKETCH_CELLS:
        return budget.search(what, cg, cs, ce).path
    distance = max(abs(cs[0] - ce[0]), abs(cs[1] - ce[1]))
    try:
        return budget.search(what, cg, cs, ce, waypoints=[ce],
                             max_expansions=SKETCH_GREEDY_BUDGET * distance + 1024).path
    except SearchLimitError:
        # Only the greedy search's own cap: the budget's end propagates from search().
        return budget.search(what, cg, cs, ce).path


def coarse_waypoints(grid: Grid, start: Cell, goal: Cell, *, factor: int = 2,
                     costs: Optional[np.ndarray] = None, budget: Optional[Budget] = None) -> List[Cell]:
    """Corner waypoints of a taut coarse path from ``start`` to ``goal``.

    Parameters
    ----------
    grid : Grid
    start, goal : (int, int)
        Free cells of ``grid``.
    factor : int, default 2
        Fine cells per coarse cell along each axis. Max-pooling keeps every
        wall, so a thin wall stays a wall; a passage narrower than a block
        may close, in which case the factor is halved until the coarse
        start and goal connect (factor 1 is the fine map itself).
    costs : ndarray, optional
        Traversal costs (``Grid.costs``) when the search weighs them: a
        corner that lands on a cell costing ``HIGH_COST`` or more moves to
        the nearest cheaper free cell within the block size, so the
        waypoints do not pull the path against the walls.
    budget : Budget, optional
        The plan's limits, shared by the sketch and its retries at finer
        factors (default: none).

    Returns
    -------
    list of (int, int)
        Free fine cells in path order, start and goal excluded; empty when
        the straight line already suffices or no coarse path exists.

    Raises
    ------
    SearchLimitError
        The budget ran out (a sealed goal on a huge map is searched at
        every factor down to the fine map).
    """
    budget = budget if budget is not None else Budget()
    f = max(1, int(factor))
    while True:
        cg = _coarse_grid(grid, f) if f > 1 else grid
        cs = _nearest_free(cg, (start[0] // f, start[1] // f), 2)
        ce = _nearest_free(cg, (goal[0] // f, goal[1] // f), 2)
        if cs is not None and ce is not None:
            try:
                coarse = _sketch(cg, cs, ce, budget)
                break
            except NoPathError:
                pass
        if f == 1:
            return []
        f //= 2
    corners = K.string_pull(cg.blocked_flat, None, cg.width, coarse.astype(np.int64), 0.0)
    out: List[Cell] = []
    # A set for the "already taken" test and the corners as Python ints: the list scan and
    # numpy scalar reads cost ~1 ms for the 142 corners of a 4000 x 4000 line map.
    taken = {tuple(start), tuple(goal)}
    right, top = grid.width - 1, grid.height - 1
    for cx, cy in coarse[corners[1:-1]].tolist():
        cell = _nearest_free(grid, (min(cx * f + f // 2, right), min(cy * f + f // 2, top)), f)
        if cell is not None and costs is not None and costs[cell[1], cell[0]] >= HIGH_COST:
            cell = nearest_open_cell(grid.blocked, cell[0], cell[1], f, costs) or cell
        if cell is not None and cell not in taken:
            taken.add(cell)
            out.append(cell)
    return out


class CoarseSource(WaypointSource):
    """``coarse``: the corners of a taut sketch on a max-pooled copy of the map; no LLM.

    The corners are free cells near an optimal path, so all of them guide
    the search, with the admissible ``chain`` heuristic weighted by
    :data:`COARSE_WEIGHT` and a reach radius of the pooling factor. Reads
    ``settings.coarse_extent`` and ``settings.cost_weight``.
    """

    name = "coarse"
    label = "coarse waypoints (no LLM)"

    def describe(self) -> str:
        return ("coarse waypoints (no LLM): corners of a taut path on a max-pooled copy "
                "of the map (illm_planner.guidance.coarse.coarse_waypoints)")

    def propose(self, grid: Grid, start: Cell, goal: Cell, job: SourceJob) -> Guidance:
        factor = coarse_factor(grid, self.settings.coarse_extent)
        corners = coarse_waypoints(grid, start, goal, factor=factor, budget=job.budget,
                                   costs=grid.costs if self.settings.cost_weight > 0 else None)
        step = -(-len(corners) // MAX_COARSE_WAYPOINTS) if corners else 1
        selected = list(corners[step - 1::step]) if step > 1 else list(corners)
        return Guidance(self.name, raw=list(corners), valid=list(corners), selected=selected,
                        search=dict(guidance="chain", reach=factor, weight=COARSE_WEIGHT))
