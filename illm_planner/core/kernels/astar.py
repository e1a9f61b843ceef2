"""A* loops: the guided (and plain tiled) search over the 4-ary heap, and plain A* over the radix heap or ring.

One loop each; the binary map's exact packed costs and the weighted float
costs are the two compiled variants of it, selected by the type of the
arguments through the hooks of :mod:`.common` (``cost`` None: binary).

Both are *resumable*: all of their state lives in arrays the caller owns,
and they return after a budget of expansions or when a store must grow, so
the Python side can check a wall-clock deadline (numba has no clock) and
reallocate without per-cell Python work. Node state: ``g`` (packed int64 or
float64), ``parent`` int8 move code, ``state`` uint8 (0 unseen, 1 open,
2 closed: the O(1) "hash" CLOSED of the paper).

Guided mode is the paper's search ``f = g + h(s, goal) + h(s, target)``; the
target advances when the search generates or expands it, then the top-k
OPEN entries are re-scored (:func:`_advance_target`) and the others when
popped (their target generation is old).
"""

import math

from .common import (
    DX,
    DY,
    EXHAUSTED,
    FOUND,
    SQRT2,
    ST_EXP,
    ST_FOUND,
    ST_FREE,
    ST_GEN,
    ST_HEAP,
    ST_LAST,
    ST_NEAR,
    ST_PEAK,
    ST_REACHED,
    ST_TILES,
    ST_TOUCHED,
    ST_USED,
    ST_WP,
    TILES_FULL,
    _h2,
    _move_ok,
    _stop_reason,
    _straight_open,
    _val,
    f_bound,
    f_plain,
    g_step,
    g_value,
)
from .heaps import (
    CELL_BITS,
    CELL_MASK,
    GEN_MASK,
    _pack,
    _pop_min,
    _push_n,
    _sift_down,
    open_full,
    open_pop,
    open_push,
    open_shift,
    open_start,
)
from .jit import inline, kernel
from .tiles import TILE_CELLS, TILE_MASK, TILES_PER_EXPANSION, _ensure_tiles, _slot, _state


@kernel(cache=True)
def _target_xy(st, wps, n_wp, goal, width):
    k = st[ST_WP]
    t = goal if k >= n_wp else wps[k]
    return t % width, t // width


@inline
def _fval(x, y, g, gx, gy, tx, ty, conn8, guided, ca, cb, hw):
    """(f, h) of cell (x, y) with g ``g`` (packed exact or float); ``(ca, cb)`` is the chain tail or (-1, 0)."""
    if ca >= 0:
        ha, hb = ca, cb
    else:
        ha, hb = _h2(x, y, gx, gy, conn8)
    if guided:
        ta, tb = _h2(x, y, tx, ty, conn8)
        ha += ta
        hb += tb
    if guided and ca >= 0:
        return g_value(g) + hw * _val(ha, hb), _val(ha, hb)
    return f_plain(g, ha, hb), _val(ha, hb)


@kernel(cache=True)
def _tail(st, tail, n_wp):
    """Chain tail of the current phase, or (-1, 0) for the paper's h(s, goal) term."""
    if tail[0, 0] < 0:
        return -1, 0
    k = min(st[ST_WP], n_wp)
    return tail[k, 0], tail[k, 1]


@kernel(cache=True)
def _advance_target(st, wps, n_wp, tiles, state, goal, width, gcost, hf, hp, top_k, rescore_all, conn8,
                    tail, hw):
    """Move to the next waypoint not yet reached, then re-score OPEN.

    Only the top-k entries are re-scored now (the paper's delayed update);
    the rest carry an old generation and are re-scored when popped. With
    ``rescore_all`` every entry is re-scored and the heap rebuilt (LLM-A*).
    """
    st[ST_REACHED] += 1
    k = st[ST_WP] + 1
    # A waypoint the search already generated or expanded counts as reached.
    while k < n_wp and _state(state, tiles, width, wps[k] % width, wps[k] // width) != 0:
        k += 1
        st[ST_REACHED] += 1
    st[ST_WP] = k
    st[ST_GEN] += 1
    gen = st[ST_GEN]
    gx = goal % width
    gy = goal // width
    tx, ty = _target_xy(st, wps, n_wp, goal, width)
    ca, cb = _tail(st, tail, n_wp)
    size = st[ST_HEAP]
    if rescore_all:
        for i in range(size):
            c = hp[i] & CELL_MASK
            g = gcost[_slot(tiles, width, c % width, c // width)]
            f, h = _fval(c % width, c // width, g, gx, gy, tx, ty, conn8, True, ca, cb, hw)
            hf[i] = f
            hp[i] = _pack(c, gen, h)
        for i in range((size - 2) // 4, -1, -1):
            _sift_down(i, size, hf, hp)
        return
    # Pop up to top_k live entries, re-score them, push them back. The i-th
    # live cell waits in hp[size - 1 - i], a slot the pops have already freed
    # (the heap has at most size - 1 - i entries by then): the loop must not
    # allocate (see astar_run). Pushed back last cell first, each push fills
    # only slots below the cells still waiting. Which entries the heap holds
    # afterwards, not their order in it, decides every later pop.
    m = min(top_k, size)
    n = size
    cnt = 0
    while cnt < m and n > 0:
        f, p, n = _pop_min(hf, hp, n)
        c = p & CELL_MASK
        if _state(state, tiles, width, c % width, c // width) == 2:
            continue
        hp[size - 1 - cnt] = c
        cnt += 1
    for i in range(cnt - 1, -1, -1):
        c = hp[size - 1 - i]
        g = gcost[_slot(tiles, width, c % width, c // width)]
        f, h = _fval(c % width, c // width, g, gx, gy, tx, ty, conn8, True, ca, cb, hw)
        n = _push_n(hf, hp, n, f, _pack(c, gen, h))
    st[ST_HEAP] = n



@inline
def _relax(nb, mv, nx, ny, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen,
           conn8, guided, ca, cb, hw, cost, cw):
    """Offer ``nb`` = (nx, ny) a path through the current cell; returns (heap size, 1 if ``nb`` is new)."""
    sl = _slot(tiles, width, nx, ny)  # allocated: see _ensure_tiles
    sn = state[sl]
    if sn == 2:
        return n, 0
    ng = g_step(gcur, mv, cost, nb, cw)
    if sn == 1 and g_value(ng) >= g_value(gcost[sl]):
        return n, 0
    gcost[sl] = ng
    parent[sl] = mv
    state[sl] = 1
    f, h = _fval(nx, ny, ng, gx, gy, tx, ty, conn8, guided, ca, cb, hw)
    return _push_n(hf, hp, n, f, _pack(nb, gen, h)), 1 if sn == 0 else 0


@kernel(cache=True, nogil=True, refcounts=False)
def astar_run(passable, cost, cw, width, height, goal, wps, n_wp, conn8, guided,
              tiles, gcost, parent, state, hf, hp, st,
              budget, max_expansions, top_k, rescore_all, tail, reach, hw):
    """Run (or resume) A* until found, exhausted, budget spent or a store full.

    ``passable`` is flat uint8 (1 free). ``cost`` is None on a binary map
    (``gcost`` int64, packed exact costs) or the flat uint8 traversal costs
    (``gcost`` float64, a move of length d into cell c costs
    ``d * step_factor(cw, cost[c])``); numba compiles one variant per case.
    ``wps`` holds waypoint cell indices in order. ``gcost``, ``parent`` and
    ``state`` are tiled (see :func:`_slot`).
    Returns a status code (FOUND, EXHAUSTED, PAUSED, HEAP_FULL, TILES_FULL, LIMIT).
    Scalars live in locals in the loop (stores to the heap arrays would
    otherwise force reloads of ``st``) and are written back on return.
    Compiled without reference counting (see :func:`.jit.kernel`): nothing
    in it, or in the helpers it calls, may allocate.
    """
    cap = hf.shape[0]
    tile_room = state.shape[0] // TILE_CELLS - TILES_PER_EXPANSION
    gx = goal % width
    gy = goal // width
    tx, ty = _target_xy(st, wps, n_wp, goal, width)
    ca, cb = _tail(st, tail, n_wp)
    n = st[ST_HEAP]
    exp = st[ST_EXP]
    peak = st[ST_PEAK]
    gen = st[ST_GEN]
    wp_next = wps[st[ST_WP]] if st[ST_WP] < n_wp else -1
    touched = st[ST_TOUCHED]
    done = 0
    status = -1
    while n > 0:
        status = _stop_reason(n + 9 > cap, done, budget, exp, max_expansions)
        if status < 0 and st[ST_TILES] > tile_room:
            status = TILES_FULL
        if status >= 0:
            break
        f, p, n = _pop_min(hf, hp, n)
        cur = p & CELL_MASK
        x = cur % width
        y = cur // width
        sl = _slot(tiles, width, x, y)
        if state[sl] == 2:
            continue
        gcur = gcost[sl]
        if guided and ((p >> CELL_BITS) & GEN_MASK) != (gen & GEN_MASK):
            # Delayed heuristic update: scored for an old target; re-score now.
            nf, h = _fval(x, y, gcur, gx, gy, tx, ty, conn8, True, ca, cb, hw)
            if n > 0 and nf > hf[0]:
                n = _push_n(hf, hp, n, nf, _pack(cur, gen, h))
                continue
        state[sl] = 2
        exp += 1
        done += 1
        if cur == goal:
            st[ST_FOUND] = cur
            status = FOUND
            break
        if ((x + 1) & TILE_MASK) < 2 or ((y + 1) & TILE_MASK) < 2:
            _ensure_tiles(tiles, width, height, x, y, st)
        e, w, s, no = _straight_open(passable, cur, x, y, width, height)
        # The target counts as reached when an expanded cell is within
        # ``reach`` cells of it (Chebyshev): a waypoint marks a region, so
        # the path need not pass through its exact cell.
        if guided and wp_next >= 0 and abs(x - wp_next % width) <= reach and abs(y - wp_next // width) <= reach:
            st[ST_HEAP] = n
            _advance_target(st, wps, n_wp, tiles, state, goal, width, gcost, hf, hp, top_k, rescore_all,
                            conn8, tail, hw)
            n = st[ST_HEAP]
            gen = st[ST_GEN]
            tx, ty = _target_xy(st, wps, n_wp, goal, width)
            ca, cb = _tail(st, tail, n_wp)
            wp_next = wps[st[ST_WP]] if st[ST_WP] < n_wp else -1
        n0 = n
        for mv in range(8 if conn8 else 4):
            ok = _move_ok(mv, e, w, s, no, passable, cur, width)
            if ok:
                n, nw = _relax(cur + DX[mv] + DY[mv] * width, mv, x + DX[mv], y + DY[mv], gcur, tiles, width,
                               gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, ca, cb, hw,
                               cost, cw)
                touched += nw
        if n > peak:
            peak = n
        if guided and wp_next >= 0 and n > n0 and \
                _state(state, tiles, width, wp_next % width, wp_next // width) == 1:
            # The current target was just generated as a neighbour: reached.
            st[ST_HEAP] = n
            _advance_target(st, wps, n_wp, tiles, state, goal, width, gcost, hf, hp, top_k, rescore_all,
                            conn8, tail, hw)
            n = st[ST_HEAP]
            gen = st[ST_GEN]
            tx, ty = _target_xy(st, wps, n_wp, goal, width)
            ca, cb = _tail(st, tail, n_wp)
            wp_next = wps[st[ST_WP]] if st[ST_WP] < n_wp else -1
    st[ST_HEAP] = n
    st[ST_EXP] = exp
    st[ST_TOUCHED] = touched
    st[ST_PEAK] = max(peak, st[ST_PEAK])
    return EXHAUSTED if status < 0 else status

@kernel(cache=True, nogil=True, refcounts=False)
def astar_radix_run(passable, cost, cw, width, height, goal, conn8, gcost, parent, state,
                    rk, rc, rn, sk, sc, heads, st, budget, max_expansions, lm):
    """Plain A* (no waypoints), nodes stored by cell; same contract as astar_run.

    ``cost`` None: binary map, ``gcost`` packed int64, OPEN the radix heap.
    Otherwise per-cell costs and float64 ``gcost``: a move of length d into
    cell c costs ``d * step_factor(cw, cost[c]) >= d``, so octile stays
    consistent, the popped f never decreases, and OPEN is the bucket ring
    with its near heap (:mod:`.heaps`). Both order entries by the key
    floor(f * 2**32), the order of f to within 2**-32, far below any cost
    difference the tests resolve (1e-9). ``lm``: None (octile) or the
    landmark heuristic's tuple (see :func:`.common.f_bound`), consistent
    too. ``rk``/``rc``/``rn`` are the entry pool (key, cell, next in bucket
    list), ``heads`` the bucket heads (66 radix buckets or the ring's
    :data:`.heaps.RING`), ``sk``/``sc`` the near heap (keys, cells; empty
    on a binary map). ``st`` holds the scalars, including the last popped
    key (the ring: the current bucket, -1 before its first run), the pool's free list and its
    high-water mark, and the near heap's size.
    """
    cap = rk.shape[0]
    gx = goal % width
    gy = goal // width
    size = st[ST_HEAP]
    exp = st[ST_EXP]
    peak = st[ST_PEAK]
    touched = st[ST_TOUCHED]
    last = st[ST_LAST]
    free = st[ST_FREE]
    used = st[ST_USED]
    near = st[ST_NEAR]
    shift = open_shift(cost, cw)
    last = open_start(cost, sk, last, shift)
    done = 0
    status = -1
    while size > 0:
        status = _stop_reason(open_full(cost, sk, free, used, near, cap), done, budget, exp, max_expansions)
        if status >= 0:
            break
        cur, last, free, near = open_pop(cost, rk, rc, rn, sk, sc, heads, last, free, near)
        size -= 1
        if state[cur] == 2:
            continue
        state[cur] = 2
        exp += 1
        done += 1
        if cur == goal:
            st[ST_FOUND] = cur
            status = FOUND
            break
        gcur = gcost[cur]
        x0 = cur % width
        y0 = cur // width
        eok, wok, sok, nok = _straight_open(passable, cur, x0, y0, width, height)
        for mv in range(8 if conn8 else 4):
            ok = _move_ok(mv, eok, wok, sok, nok, passable, cur, width)
            if not ok:
                continue
            nb = cur + DX[mv] + DY[mv] * width
            sn = state[nb]
            if sn == 2:
                continue
            ng = g_step(gcur, mv, cost, nb, cw)
            if sn == 1:
                if g_value(ng) >= g_value(gcost[nb]):
                    continue
            else:
                touched += 1
            gcost[nb] = ng
            parent[nb] = mv
            state[nb] = 1
            ha, hb = _h2(x0 + DX[mv], y0 + DY[mv], gx, gy, conn8)
            free, used, near = open_push(cost, rk, rc, rn, sk, sc, heads, f_bound(ng, ha, hb, lm, nb), nb, last,
                                         free, used, near, shift)
            size += 1
        if size > peak:
            peak = size
    st[ST_HEAP] = size
    st[ST_EXP] = exp
    st[ST_PEAK] = peak
    st[ST_TOUCHED] = touched
    st[ST_LAST] = last
    st[ST_FREE] = free
    st[ST_USED] = used
    st[ST_NEAR] = near
    return EXHAUSTED if status < 0 else status


@kernel(cache=True)
def path_cost(path):
    """Euclidean length of a cell path (each step 1, sqrt 2 or its straight-line length)."""
    total = 0.0
    for i in range(1, path.shape[0]):
        dx = abs(path[i, 0] - path[i - 1, 0])
        dy = abs(path[i, 1] - path[i - 1, 1])
        if dx == 1 and dy == 1:
            total += SQRT2
        else:
            total += math.sqrt(dx * dx + dy * dy)
    return total
