"""Landmark distances for the weighted search's differential heuristic (ALT).

The weighted costs are asymmetric (a move of length d into cell b costs
``d * step_factor(cw, v_b)``), so one Dijkstra per landmark runs on the
*symmetric lower-bound graph*: the same moves, each edge costing the
cheaper direction, ``d * step_factor(cw, min(v_a, v_b))``. Its distances
``D`` obey ``|D(a) - D(b)| <= c(a, b)`` on every real move a -> b, so
``h(n) = |D(goal) - D(n)|`` is admissible and consistent for the real
costs, and so is its maximum with octile.

Exactness does not rest on float rounding: the Dijkstra runs on integers.
Each edge weighs ``floor(step / q)`` units of a power-of-two quantum ``q``
(``step`` the same float64 the search adds for the cheaper direction), the
sums are exact, so ``q * |D(a) - D(b)| <= step(a -> b)`` holds exactly. The
distances are stored as int32 (4 bytes a cell), ``-1`` where unreachable;
:func:`lower_bound_distances` reports an overflow so the caller can retry
with a coarser quantum.
"""

import numpy as np

from .common import DX, DY, SQRT2, _move_ok, _step_factor, _straight_open
from .jit import inline, kernel

#: Stored distances stay below this many quanta (int32 with headroom for the differences).
LANDMARK_UNITS = 1 << 30
UNREACHED = -1


@inline
def _edge_units(mv, cost, a, b, cw, inv_q):
    """The lower-bound edge a <-> b in quanta: floor of the cheaper direction's float step / q."""
    v = min(cost[a], cost[b])
    return np.int64(((1.0 if mv < 4 else SQRT2) * _step_factor(cw, v)) * inv_q)


@kernel(cache=True, nogil=True)
def lower_bound_distances(passable, cost, cw, width, height, source, conn8, inv_q, out):
    """Dijkstra from ``source`` on the symmetric lower-bound graph, in quanta of ``1 / inv_q``.

    ``out`` (int32, one per cell) receives the distances, ``UNREACHED``
    elsewhere. Returns the largest distance, or -1 when one would reach
    :data:`LANDMARK_UNITS` (``out`` is then incomplete: retry with a
    coarser quantum). ``inv_q`` is a power of two >= 1.

    The queue is a bucket queue (Dial) with buckets one cell's length wide:
    every edge costs at least that (``step_factor >= 1``), so no cell of the
    current bucket can improve another, and its cells are final in whatever
    order they leave it (exact Dijkstra, O(1) a push or pop). The buckets
    form a ring of ``longest edge / width + 2``; each is a LIFO list in an
    entry pool that starts small and doubles inside the kernel.
    """
    cells = width * height
    for i in range(cells):
        out[i] = UNREACHED
    state = np.zeros(cells, dtype=np.uint8)
    unit = np.int64(inv_q)
    # The longest edge: a diagonal into the dearest cell (uint8 costs: at most 255).
    ring = np.int64(_edge_units(4, np.full(1, 255, dtype=np.uint8), 0, 0, cw, inv_q) // unit) + 2
    heads = np.full(ring, -1, dtype=np.int64)
    cap = 1024
    rc = np.empty(cap, dtype=np.int32)
    rn = np.empty(cap, dtype=np.int64)
    rc[0] = source
    rn[0] = -1
    heads[0] = 0
    out[source] = 0
    free = -1
    used = 1
    size = 1
    bucket = 0
    top = 0
    while size > 0:
        while heads[bucket % ring] < 0:
            bucket += 1
        b = bucket % ring
        e = heads[b]
        heads[b] = rn[e]
        rn[e] = free
        free = e
        size -= 1
        cur = rc[e]
        if state[cur] == 2:
            continue
        state[cur] = 2
        dcur = np.int64(out[cur])
        top = dcur
        x0 = cur % width
        y0 = cur // width
        eok, wok, sok, nok = _straight_open(passable, cur, x0, y0, width, height)
        for mv in range(8 if conn8 else 4):
            if not _move_ok(mv, eok, wok, sok, nok, passable, cur, width):
                continue
            nb = cur + DX[mv] + DY[mv] * width
            if state[nb] == 2:
                continue
            nd = dcur + _edge_units(mv, cost, cur, nb, cw, inv_q)
            if nd >= LANDMARK_UNITS:
                return -1
            if state[nb] == 1 and nd >= out[nb]:
                continue
            out[nb] = nd
            state[nb] = 1
            if free >= 0:
                slot = free
                free = rn[slot]
            else:
                if used == cap:
                    cap *= 2
                    rc2 = np.empty(cap, dtype=np.int32)
                    rn2 = np.empty(cap, dtype=np.int64)
                    rc2[:used] = rc[:used]
                    rn2[:used] = rn[:used]
                    rc, rn = rc2, rn2
                slot = used
                used += 1
            nbk = (nd // unit) % ring
            rc[slot] = nb
            rn[slot] = heads[nbk]
            heads[nbk] = slot
            size += 1
    return top
