"""What every kernel shares: status codes, the resumable state, moves, heuristics and the cost model.

Costs come in two representations, chosen by the type of the arrays a
kernel is called with, never by a copy of its loop:

* binary maps: g is exact, (straight, diagonal) step counts packed in one
  int64 (:data:`DIAG_STEP`), evaluated as ``a + b*sqrt2`` one way only;
* per-cell costs: g is a float64 and a move of length d into a cell of
  traversal cost v costs ``d * step_factor(cw, v)``.

:func:`g_step`, :func:`g_value` and :func:`f_plain` are the hooks the search
loops call; each has the two implementations above, picked at compile time
(``cost is None`` selects the binary one).
"""

import math

import numpy as np
from numba import types
from numba.extending import overload

from .jit import inline

SQRT2 = math.sqrt(2.0)

# Status codes returned by the search kernels.
FOUND = 0
EXHAUSTED = 1
PAUSED = 2
HEAP_FULL = 3
LIMIT = 4
TILES_FULL = 5

# Scalar search state, kept in one int64 array so a run can be resumed.
ST_HEAP = 0        # heap size
ST_EXP = 1         # expansions so far
ST_WP = 2          # index of the current target waypoint (== n_wp: target is the goal)
ST_GEN = 3         # target generation (increments on every target switch)
ST_PEAK = 4        # peak heap size
ST_REACHED = 5     # waypoints reached
ST_FOUND = 6       # cell index where the search stopped successfully, -1 otherwise
ST_TOUCHED = 7     # cells generated (state left 0), the start excluded
ST_LAST = 8        # radix heap: last popped key; bucket ring: the current bucket
ST_FREE = 9        # radix heap: head of the free list of pool slots
ST_USED = 10       # radix heap: pool slots ever used
ST_TILES = 11      # tiled storage: tiles in use
ST_NEAR = 12       # bucket ring: entries in the near heap
ST_LEN = 13

# Move codes 0..7: E, W, S, N, SE, SW, NE, NW (y grows "south", row order).
DX = np.array([1, -1, 0, 0, 1, -1, 1, -1], dtype=np.int64)
DY = np.array([0, 0, 1, -1, 1, 1, -1, -1], dtype=np.int64)

# g is stored exactly, packed in an int64: straight steps in the low 32 bits,
# diagonal steps in the high 32 bits. A diagonal move adds DIAG_STEP.
DIAG_STEP = 1 << 32

# -- The cost model, defined here once ---------------------------------------------
#: Traversal costs are on Nav2's 0..100 scale; ``cost_weight`` W makes a move
#: of length d into a cell of cost v cost ``d * (1 + W * v / 100)``.
COST_SCALE = 100.0


def per_unit(cost_weight):
    """The kernels' ``cw``: ``cost_weight`` per unit of traversal cost."""
    return cost_weight / COST_SCALE


def step_factor(cw, v):
    """What a move costs per unit of length into a cell of traversal cost ``v`` (scalar or array).

    At least 1, so octile / Manhattan stay admissible and consistent.
    """
    return 1.0 + cw * v


_step_factor = inline(step_factor)


@inline
def _h2(x, y, gx, gy, conn8):
    """Heuristic as an exact pair (straight steps, diagonal steps)."""
    dx = abs(x - gx)
    dy = abs(y - gy)
    if not conn8:
        return dx + dy, 0
    if dx > dy:
        return dx - dy, dy
    return dy - dx, dx


@inline
def _val(a, b):
    # Every cost is a + b*sqrt(2) with integer a, b, evaluated one way only:
    # equal costs then give bit-identical floats, so ties are real ties and
    # the tie-breaking works (summing floats in path order would not).
    return a + b * SQRT2


@inline
def _h(x, y, gx, gy, conn8):
    a, b = _h2(x, y, gx, gy, conn8)
    return _val(a, b)


@inline
def _unpack_g(gp):
    return gp & 0xFFFFFFFF, gp >> 32


@inline
def _straight_open(passable, cur, x, y, width, height):
    """``(e, w, s, n)``: whether each straight neighbour of ``cur`` (cell x, y) is on the map and free."""
    return (x + 1 < width and passable[cur + 1] != 0, x > 0 and passable[cur - 1] != 0,
            y + 1 < height and passable[cur + width] != 0, y > 0 and passable[cur - width] != 0)


@inline
def _move_ok(mv, e, w, s, n, passable, cur, width):
    """Whether move ``mv`` from ``cur`` stays on free cells; ``e``, ``w``, ``s``, ``n``: the straight ones do.

    A diagonal move needs both straight neighbours free (no corner cutting).
    """
    if mv == 0:
        return e
    if mv == 1:
        return w
    if mv == 2:
        return s
    if mv == 3:
        return n
    if mv == 4:
        return s and e and passable[cur + width + 1] != 0
    if mv == 5:
        return s and w and passable[cur + width - 1] != 0
    if mv == 6:
        return n and e and passable[cur - width + 1] != 0
    return n and w and passable[cur - width - 1] != 0


@inline
def _stop_reason(full, done, budget, exp, max_expansions):
    """Why a run must return before its next pop (HEAP_FULL, PAUSED, LIMIT), or -1.

    ``full``: the queue has no room for the eight pushes one expansion may make.
    """
    if full:
        return HEAP_FULL
    if done >= budget:
        return PAUSED
    if max_expansions > 0 and exp >= max_expansions:
        return LIMIT
    return -1


# -- The hooks: one search loop, two cost representations ---------------------------

def g_step(gcur, mv, cost, nb, cw):
    """g after move ``mv`` into cell ``nb``: packed exact steps when ``cost`` is None (kernels only)."""
    raise NotImplementedError("g_step is compiled into the kernels only")


def g_value(g):
    """A g, packed exact (an integer) or float, as a float (kernels only)."""
    raise NotImplementedError("g_value is compiled into the kernels only")


def f_plain(g, ha, hb):
    """g plus the exact heuristic pair (ha, hb), summed exactly for packed g (kernels only)."""
    raise NotImplementedError("f_plain is compiled into the kernels only")


def f_bound(g, ha, hb, lm, nb):
    """f of cell ``nb``: :func:`f_plain` when ``lm`` is None, else g + max(octile, landmark bounds) (kernels only).

    ``lm`` is :meth:`illm_planner.core.landmarks.Landmarks.for_query`'s
    tuple (distances, rows, distances at the goal, quanta).
    """
    raise NotImplementedError("f_bound is compiled into the kernels only")


@overload(g_step)
def _g_step(gcur, mv, cost, nb, cw):
    if isinstance(cost, types.NoneType):
        return lambda gcur, mv, cost, nb, cw: gcur + (1 if mv < 4 else DIAG_STEP)
    return lambda gcur, mv, cost, nb, cw: gcur + (1.0 if mv < 4 else SQRT2) * _step_factor(cw, cost[nb])


@overload(g_value)
def _g_value(g):
    if isinstance(g, types.Integer):
        return lambda g: _val(g & 0xFFFFFFFF, g >> 32)
    return lambda g: g


@overload(f_plain)
def _f_plain(g, ha, hb):
    if isinstance(g, types.Integer):
        return lambda g, ha, hb: _val((g & 0xFFFFFFFF) + ha, (g >> 32) + hb)
    return lambda g, ha, hb: g + _val(ha, hb)


@overload(f_bound)
def _f_bound(g, ha, hb, lm, nb):
    if isinstance(lm, types.NoneType):
        return lambda g, ha, hb, lm, nb: f_plain(g, ha, hb)

    def landmark_f(g, ha, hb, lm, nb):
        dist, rows, at_goal, quantum = lm
        h = _val(ha, hb)
        for i in range(rows.shape[0]):
            b = abs(at_goal[i] - dist[rows[i], nb]) * quantum[i]
            if b > h:
                h = b
        return g_value(g) + h
    return landmark_f
