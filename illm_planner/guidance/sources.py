"""Waypoint sources: where the guiding waypoints come from.

``coarse``
    Built in, no LLM: plan on a max-pooled copy of the map, pull the coarse
    path taut with line-of-sight tests, and map its corners back to free
    cells of the fine map. Deterministic, a few milliseconds.
``llm``
    Ask an OpenAI-compatible chat-completions server with the iLLM-A*
    prompt (barriers, few-shot examples from the store) and parse, clean
    and map its answer back to the map (:class:`LLMSource`).
``none``
    No waypoints: plain, optimal Opt-A*.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..core import _kernels as K
from ..core.errors import LLMError, NoPathError, OutOfBoundsError, SearchLimitError
from ..core.grid import Grid
from ..core.search import nearest_free_cell, plan_path
from .barriers import prompt_view
from .llm_client import LLMClient
from .prompt import build_messages
from .waypoints import HIGH_COST, WaypointReport, clean_waypoints, nearest_open_cell, parse_reply

__all__ = ["coarse_waypoints", "coarse_factor", "pooled_blocked", "LLMSource", "LLMWaypoints"]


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


def _sketch(cg: Grid, cs: Cell, ce: Cell) -> np.ndarray:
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
    """
    if cg.width * cg.height <= OPTIMAL_SKETCH_CELLS:
        return plan_path(cg, cs, ce).path
    distance = max(abs(cs[0] - ce[0]), abs(cs[1] - ce[1]))
    try:
        return plan_path(cg, cs, ce, waypoints=[ce],
                         max_expansions=SKETCH_GREEDY_BUDGET * distance + 1024).path
    except SearchLimitError:
        return plan_path(cg, cs, ce).path


def coarse_waypoints(grid: Grid, start: Cell, goal: Cell, *, factor: int = 2,
                     costs: Optional[np.ndarray] = None) -> List[Cell]:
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

    Returns
    -------
    list of (int, int)
        Free fine cells in path order, start and goal excluded; empty when
        the straight line already suffices or no coarse path exists.
    """
    f = max(1, int(factor))
    while True:
        cg = _coarse_grid(grid, f) if f > 1 else grid
        cs = _nearest_free(cg, (start[0] // f, start[1] // f), 2)
        ce = _nearest_free(cg, (goal[0] // f, goal[1] // f), 2)
        if cs is not None and ce is not None:
            try:
                coarse = _sketch(cg, cs, ce)
                break
            except NoPathError:
                pass
        if f == 1:
            return []
        f //= 2
    corners = K.string_pull(cg.blocked_flat, cg.width, coarse.astype(np.int64))
    out: List[Cell] = []
    for i in corners[1:-1]:
        cx, cy = int(coarse[i, 0]), int(coarse[i, 1])
        centre = (min(cx * f + f // 2, grid.width - 1), min(cy * f + f // 2, grid.height - 1))
        cell = _nearest_free(grid, centre, f)
        if cell is not None and costs is not None and costs[cell[1], cell[0]] >= HIGH_COST:
            cell = nearest_open_cell(grid.blocked, cell[0], cell[1], f, costs) or cell
        if cell is not None and cell != tuple(start) and cell != tuple(goal) and cell not in out:
            out.append(cell)
    return out


@dataclass(frozen=True)
class LLMWaypoints:
    """What the LLM source produced for one query.

    Attributes
    ----------
    report : WaypointReport
        Raw, valid (map cells, in order) and dropped waypoints with reasons.
    query : dict
        The prompt-space query (start, goal, size, barriers), for the store.
    prompt_path : list of [int, int]
        The LLM's path in prompt coordinates (start and goal added), for the store.
    raw_cells : list of (int, int)
        Every finite parsed point mapped to a map cell (before cleaning), for display.
    latency_s : float
    reply_text : str
    parse_skipped : dict
    messages : list of dict
    """

    report: WaypointReport
    query: dict
    prompt_path: list
    raw_cells: list
    latency_s: float
    reply_text: str = field(repr=False)
    parse_skipped: dict
    messages: list = field(repr=False)


class LLMSource:
    """The ``llm`` waypoint source: prompt, ask, parse, clean.

    Parameters
    ----------
    client : LLMClient
    max_extent, max_segments : int
        Prompt scale limits (see :func:`illm_planner.guidance.barriers.prompt_view`).
    snap_radius : int
        Cells within which a waypoint inside an obstacle is moved to free space.
    cost_aware : bool
        Also move waypoints off high-cost cells (the search weighs costs).
    """

    def __init__(self, client: LLMClient, *, max_extent: int = 500, max_segments: int = 300,
                 snap_radius: int = 3, cost_aware: bool = False):
        self.cost_aware = cost_aware
        self.client = client
        self.max_extent = max_extent
        self.max_segments = max_segments
        self.snap_radius = snap_radius

    def waypoints(self, grid: Grid, start: Cell, goal: Cell, examples: Sequence[dict] = (),
                  timeout: Optional[float] = None) -> LLMWaypoints:
        """Ask the LLM for waypoints between ``start`` and ``goal``.

        Raises
        ------
        LLMError
            The server failed, or the answer held no usable waypoint (then
            its ``latency_s`` is the round trip of that answer).
        """
        view = prompt_view(grid, self.max_extent, self.max_segments)
        query = view.query(start, goal)
        messages = build_messages(query, list(examples), view.dropped)
        reply = self.client.complete(messages, timeout=timeout)
        try:
            return self._read_reply(reply, view, query, messages, grid, start, goal)
        except LLMError as exc:
            # The answer was unusable but it came: its round trip is still reported.
            exc.latency_s = reply.latency_s
            raise

    def _read_reply(self, reply, view, query, messages, grid, start, goal) -> "LLMWaypoints":
        parsed = parse_reply(reply.text)

        def to_cell(px, py):
            # from_prompt clips to the map, which would turn a point far off the
            # map into a waypoint on its edge: off the prompt map is off the map.
            if not (-0.5 <= px < view.prompt_width - 0.5 and -0.5 <= py < view.prompt_height - 0.5):
                raise OutOfBoundsError(f"prompt point ({px:g}, {py:g}) is off the "
                                       f"{view.prompt_width} x {view.prompt_height} prompt map")
            return view.from_prompt(px, py)

        report = clean_waypoints(parsed.points, grid, start, goal,
                                 to_cell=to_cell, snap_radius=self.snap_radius,
                                 costs=grid.costs if self.cost_aware else None)
        if not report.valid:
            raise LLMError(f"the LLM answered {len(parsed.points)} point(s) but none is a usable "
                           f"waypoint ({report.summary()})")
        prompt_path = [list(query["start"])]
        for x, y in report.valid:
            p = list(view.to_prompt(x, y))
            if p != prompt_path[-1]:
                prompt_path.append(p)
        if list(query["goal"]) != prompt_path[-1]:
            prompt_path.append(list(query["goal"]))
        raw_cells = []
        for px, py in parsed.points:
            try:
                raw_cells.append(tuple(int(v) for v in to_cell(px, py)))
            except (ValueError, TypeError, OverflowError):
                continue
        return LLMWaypoints(report=report, query=query, prompt_path=prompt_path, raw_cells=raw_cells,
                            latency_s=reply.latency_s, reply_text=reply.text,
                            parse_skipped=dict(parsed.skipped), messages=messages)
