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

The Dijkstra is resumable (:func:`lower_bound_run`): it returns to Python
after a budget of cells, like the search kernels, so a caller can stop an
obsolete one (the node's background precompute when a new map arrives)
within one budget instead of a whole map's Dijkstra (seconds at 4000²).
"""

import numpy as np

from .common import DX, DY, SQRT2, _move_ok, _step_factor, _straight_open
from .jit import inline, kernel

#: Stored distances stay below this many quanta (int32 with headroom for the differences).
LANDMARK_UNITS = 1 << 30
UNREACHED = -1

# Status codes of lower_bound_run.
LB_DONE = 0        # every reachable cell settled
LB_PAUSED = 1      # the budget of cells is spent: call again to go on
LB_OVERFLOW = 2    # a distance reached LANDMARK_UNITS: start again with a coarser quantum
LB_POOL_FULL = 3   # the entry pool may not hold the next expansion's pushes: grow it, call again
# Scalar state of a run, one int64 array (see lower_bound_run).
LB_SOURCE = 0      # the landmark cell
LB_BUCKET = 1      # current bucket (distance // unit)
LB_SIZE = 2        # entries in the queue, stale ones included
LB_FREE = 3        # head of the pool's free list
LB_USED = 4        # pool slots ever used (0: the run has not started)
LB_TOP = 5         # largest distance settled
LB_LEN = 6
#: Cells a run settles between two returns to Python: ~10-20 ms of a Dijkstra
#: (~110 ns a cell), about a search kernel's budget.
LB_BUDGET = 1 << 17
#: Cells of ``out`` a run's start marks unreached between two looks at its cancel event (4 MB, a few ms).
INIT_CHUNK = 1 << 20
#: :func:`lower_bound_distances` stopped by its ``cancel`` event (``out`` is incomplete).
CANCELLED = -2


@inline
def _edge_units(mv, cost, a, b, cw, inv_q):
    """The lower-bound edge a <-> b in quanta: floor of the cheaper direction's float step / q."""
    v = min(cost[a], cost[b])
    return np.int64(((1.0 if mv < 4 else SQRT2) * _step_factor(cw, v)) * inv_q)


def ring_buckets(cw, inv_q) -> int:
    """Buckets of the run's ring: the longest edge (a diagonal into a cell of cost 255) in cells, plus 2."""
    longest = np.int64(((SQRT2 * (1.0 + cw * 255.0)) * inv_q))
    return int(longest // np.int64(inv_q)) + 2


@kernel(cache=True, nogil=True)
def lower_bound_run(passable, cost, cw, width, height, conn8, inv_q, out, state, heads, rc, rn, st, budget):
    """Run (or resume) the Dijkstra of ``st[LB_SOURCE]`` on the symmetric lower-bound graph, quanta of ``1 / inv_q``.

    ``out`` (int32, one per cell, all ``UNREACHED`` at the start: the
    caller fills it, a cancellable chunk at a time) receives the distances;
    ``state`` (uint8, one per cell, zeros at the start) marks
    queued (1) and settled (2) cells; ``heads`` (int64, :func:`ring_buckets`
    of them, all -1 at the start) are the bucket lists and ``rc``/``rn``
    (int32 cell, int64 next) their entry pool; ``st`` (int64,
    :data:`LB_LEN`) the scalar state, ``LB_USED`` 0 before the first call.
    ``inv_q`` is a power of two >= 1.

    Returns :data:`LB_DONE` (``st[LB_TOP]`` the largest distance),
    :data:`LB_PAUSED` after ``budget`` cells popped, :data:`LB_POOL_FULL`
    (copy ``rc``/``rn`` into larger arrays, call again) or
    :data:`LB_OVERFLOW` when a distance would reach
    :data:`LANDMARK_UNITS` (the run is then void: retry from the start
    with a coarser quantum).

    The queue is a bucket queue (Dial) with buckets one cell's length wide:
    every edge costs at least that (``step_factor >= 1``), so no cell of the
    current bucket can improve another, and its cells are final in whatever
    order they leave it (exact Dijkstra, O(1) a push or pop). The buckets
    form a ring of ``longest edge / width + 2``; each is a LIFO list in the
    entry pool.
    """
    ring = len(heads)
    cap = len(rc)
    unit = np.int64(inv_q)
    if st[LB_USED] == 0:
        source = st[LB_SOURCE]
        rc[0] = source
        rn[0] = -1
        heads[0] = 0
        out[source] = 0
        st[LB_BUCKET] = 0
        st[LB_SIZE] = 1
        st[LB_FREE] = -1
        st[LB_USED] = 1
        st[LB_TOP] = 0
    free = st[LB_FREE]
    used = st[LB_USED]
    size = st[LB_SIZE]
    bucket = st[LB_BUCKET]
    top = st[LB_TOP]
    status = LB_DONE
    done = 0
    while size > 0:
        if done >= budget:
            status = LB_PAUSED
            break
        if used + 8 > cap:
            status = LB_POOL_FULL
            break
        done += 1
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
                return LB_OVERFLOW
            if state[nb] == 1 and nd >= out[nb]:
                continue
            out[nb] = nd
            state[nb] = 1
            if free >= 0:
                slot = free
                free = rn[slot]
            else:
                slot = used
                used += 1
            nbk = (nd // unit) % ring
            rc[slot] = nb
            rn[slot] = heads[nbk]
            heads[nbk] = slot
            size += 1
    st[LB_FREE] = free
    st[LB_USED] = used
    st[LB_SIZE] = size
    st[LB_BUCKET] = bucket
    st[LB_TOP] = top
    return status


def lower_bound_distances(passable, cost, cw, width, height, source, conn8, inv_q, out, cancel=None,
                          budget=None):
    """The whole Dijkstra of :func:`lower_bound_run` from ``source`` into ``out``, a budget at a time.

    Returns the largest distance, -1 when one would reach
    :data:`LANDMARK_UNITS` (retry with a coarser quantum), or
    :data:`CANCELLED` once ``cancel`` (a ``threading.Event``) is set,
    looked at after every ``budget`` cells (default :data:`LB_BUDGET`) and
    every :data:`INIT_CHUNK` cells of the start's marking ``out`` unreached.
    ``out`` is complete only when a distance is returned. Between budgets
    the GIL is taken only for the look at ``cancel``.
    """
    budget = LB_BUDGET if budget is None else int(budget)
    # The start of a run writes every cell (64 MB at 4000², 86 ms on fresh pages): in chunks, cancellable.
    for lo in range(0, width * height, INIT_CHUNK):
        if cancel is not None and cancel.is_set():
            return CANCELLED
        out[lo:lo + INIT_CHUNK] = UNREACHED
    state = np.zeros(width * height, dtype=np.uint8)
    heads = np.full(ring_buckets(cw, inv_q), -1, dtype=np.int64)
    rc = np.empty(1024, dtype=np.int32)
    rn = np.empty(1024, dtype=np.int64)
    st = np.zeros(LB_LEN, dtype=np.int64)
    st[LB_SOURCE] = source
    while True:
        status = lower_bound_run(passable, cost, cw, width, height, conn8, inv_q, out, state, heads, rc, rn, st,
                                 budget)
        if status == LB_DONE:
            return int(st[LB_TOP])
        if status == LB_OVERFLOW:
            return -1
        if status == LB_POOL_FULL:
            used = int(st[LB_USED])
            rc2 = np.empty(2 * len(rc), dtype=np.int32)
            rn2 = np.empty(2 * len(rn), dtype=np.int64)
            rc2[:used] = rc[:used]
            rn2[:used] = rn[:used]
            rc, rn = rc2, rn2
        elif cancel is not None and cancel.is_set():
            return CANCELLED
