"""Compiled hot loops of the search, over flat arrays only.

Everything here is numba ``njit(cache=True)``, and the entry points release
the GIL (``nogil``): they touch only arrays their caller owns, so the node's
concurrent requests search in parallel. The public wrapper is
:mod:`illm_planner.core.search`. The search is *resumable*: all of its state
lives in arrays the caller owns, and :func:`astar_run` returns after a
budget of expansions or when a store must grow, so the Python side can
check a wall-clock deadline (numba has no clock) and reallocate without
per-cell Python work.

Storage per node: ``g`` int64, the exact cost as (straight, diagonal) step
counts packed in one word (valid only where ``state != 0``),
``parent`` int8 move code, ``state`` uint8 (0 unseen, 1 open, 2 closed:
the O(1) "hash" CLOSED of the paper). The plain kernels (radix A*, JPS)
index these by cell; :func:`astar_run` keeps them in 16 x 16 tiles
allocated as the search reaches them, so its memory follows the explored
area (see :func:`_slot`). OPEN is a 4-ary heap without decrease-key over
two parallel arrays (``f`` and a packed cell / target generation / tie
key), or for plain searches a monotone radix heap; stale entries are
skipped when popped.

Map of this module (one module because its parts share the inlined helpers):

==========================  ===================================================
status codes, ``ST_*``       what :func:`astar_run` returns; its resumable state
heuristics, exact costs      ``_h``/``_h2`` (octile / Manhattan), ``_val``,
                             ``_unpack_g``: costs as packed step counts
4-ary heap                   ``_pack``, ``_sift_*``, ``_push``/``_pop``
tiled storage                ``TILE_*``, ``_slot``, ``_ensure_tiles``,
                             ``seed_start``
guided A*                    ``_fval``, ``_advance_target`` (delayed top-k
                             update), ``_relax``, :func:`astar_run`,
                             :func:`trace_path`, :func:`path_cost`
segment tests                :func:`supercover_free`, :func:`string_pull`
jump point search            ``_jump*``, :func:`jps_run`,
                             :func:`trace_jump_path`
map helpers                  :func:`stamp_disk` (robot-radius inflation),
                             :func:`nearest_ring` (goal tolerance, ring by ring)
radix heap plain A*          ``_radix_key``, :func:`astar_radix_run`,
                             :func:`astar_radix_cost_run` (float g, costs)
costs                        :func:`squared_distance` (exact EDT),
                             :func:`inflation_costs`, :func:`merge_costs`
weighted guided A*           ``_*_cost`` twins of the guided helpers,
                             :func:`astar_cost_run` (float g instead of the
                             packed exact costs, so a separate loop)
segment costs                :func:`step_cost_sum`, :func:`segment_cost`,
                             :func:`polyline_cost`, :func:`string_pull_cost`
==========================  ===================================================
"""

import math

import numpy as np
from numba import njit

SQRT2 = math.sqrt(2.0)

# Status codes returned by astar_run.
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
ST_LAST = 8        # radix heap: last popped key
ST_FREE = 9        # radix heap: head of the free list of pool slots
ST_USED = 10       # radix heap: pool slots ever used
ST_TILES = 11      # tiled storage: tiles in use
ST_LEN = 12

# Move codes 0..7: E, W, S, N, SE, SW, NE, NW (y grows "south", row order).
DX = np.array([1, -1, 0, 0, 1, -1, 1, -1], dtype=np.int64)
DY = np.array([0, 0, 1, -1, 1, 1, -1, -1], dtype=np.int64)


@njit(cache=True, inline="always")
def _h2(x, y, gx, gy, conn8):
    """Heuristic as an exact pair (straight steps, diagonal steps)."""
    dx = abs(x - gx)
    dy = abs(y - gy)
    if not conn8:
        return dx + dy, 0
    if dx > dy:
        return dx - dy, dy
    return dy - dx, dx


@njit(cache=True, inline="always")
def _h(x, y, gx, gy, conn8):
    a, b = _h2(x, y, gx, gy, conn8)
    return a + b * SQRT2


@njit(cache=True, inline="always")
def _val(a, b):
    # Every cost is a + b*sqrt(2) with integer a, b, evaluated one way only:
    # equal costs then give bit-identical floats, so ties are real ties and
    # the tie-breaking below works (summing floats in path order would not).
    return a + b * SQRT2


@njit(cache=True, inline="always")
def _unpack_g(gp):
    return gp & 0xFFFFFFFF, gp >> 32


# g is stored exactly, packed in an int64: straight steps in the low 32 bits,
# diagonal steps in the high 32 bits. A diagonal move adds DIAG_STEP.
DIAG_STEP = 1 << 32


# A heap entry is (f, packed): packed = hq << 44 | gen << 32 | cell, with hq the
# integer part of the entry's heuristic. Equal f values are popped smallest-h
# (deepest) first: on open grids that removes most of the ties octile A*
# would otherwise expand. Tie order never affects correctness, so the
# quantisation is harmless.
CELL_BITS = 32
GEN_BITS = 12
GEN_MASK = (1 << GEN_BITS) - 1
CELL_MASK = (1 << CELL_BITS) - 1
HQ_MAX = (1 << (63 - CELL_BITS - GEN_BITS)) - 1


@njit(cache=True, inline="always")
def _pack(cell, gen, h):
    hq = int(h)
    if hq > HQ_MAX:
        hq = HQ_MAX
    return (hq << (CELL_BITS + GEN_BITS)) | ((gen & GEN_MASK) << CELL_BITS) | cell


@njit(cache=True)
def _sift_up(pos, hf, hp):
    f = hf[pos]
    p = hp[pos]
    while pos > 0:
        parent = (pos - 1) >> 2
        pf = hf[parent]
        if pf < f or (pf == f and hp[parent] <= p):
            break
        hf[pos] = pf
        hp[pos] = hp[parent]
        pos = parent
    hf[pos] = f
    hp[pos] = p


@njit(cache=True)
def _sift_down(pos, size, hf, hp):
    # 4-ary heap: half the levels of a binary heap, children in one cache line.
    f = hf[pos]
    p = hp[pos]
    while True:
        first = 4 * pos + 1
        if first >= size:
            break
        best = first
        bf = hf[first]
        bp = hp[first]
        last = min(first + 4, size)
        for c in range(first + 1, last):
            cf = hf[c]
            if cf < bf or (cf == bf and hp[c] < bp):
                best = c
                bf = cf
                bp = hp[c]
        if f < bf or (f == bf and p <= bp):
            break
        hf[pos] = bf
        hp[pos] = bp
        pos = best
    hf[pos] = f
    hp[pos] = p


@njit(cache=True)
def _push(st, hf, hp, f, packed):
    n = st[ST_HEAP]
    hf[n] = f
    hp[n] = packed
    st[ST_HEAP] = n + 1
    _sift_up(n, hf, hp)
    if n + 1 > st[ST_PEAK]:
        st[ST_PEAK] = n + 1


@njit(cache=True)
def _pop(st, hf, hp):
    """Remove the minimum; returns its (f, packed)."""
    n = st[ST_HEAP] - 1
    f = hf[0]
    p = hp[0]
    st[ST_HEAP] = n
    if n > 0:
        hf[0] = hf[n]
        hp[0] = hp[n]
        _sift_down(0, n, hf, hp)
    return f, p


# -- Tiled node storage ---------------------------------------------------------
# astar_run keeps g, parent and state in 16 x 16 tiles of cells, allocated
# from a pool the first time the search touches a tile; ``tiles`` maps each
# tile of the map to its pool index (-1: never touched). Memory then follows
# the area the search explored, not the map (a guided search on a 4000^2
# map touches a few hundred tiles of 62,500), and no time goes to page
# faults in map-sized arrays; inside a tile, neighbours stay neighbours in
# memory, which a hash table would lose. Cell (x, y) lives at slot
# ``tiles[tile] << 8 | (y & 15) << 4 | (x & 15)``.
TILE_BITS = 4
TILE_SIZE = 1 << TILE_BITS
TILE_CELLS = TILE_SIZE * TILE_SIZE
TILE_MASK = TILE_SIZE - 1
# One expansion touches a 3 x 3 block of cells: at most 4 tiles.
TILES_PER_EXPANSION = 4


@njit(cache=True, inline="always")
def _tile_index(width, x, y):
    """Index in ``tiles`` of the tile holding cell (x, y)."""
    return (y >> TILE_BITS) * ((width + TILE_MASK) >> TILE_BITS) + (x >> TILE_BITS)


@njit(cache=True, inline="always")
def _slot_in(t, x, y):
    """Slot of cell (x, y) in pool tile ``t``."""
    return (t << (2 * TILE_BITS)) | ((y & TILE_MASK) << TILE_BITS) | (x & TILE_MASK)


@njit(cache=True, inline="always")
def _slot(tiles, width, x, y):
    """Storage slot of cell (x, y), or -1 when its tile was never touched (state 0)."""
    t = tiles[_tile_index(width, x, y)]
    if t < 0:
        return -1
    return _slot_in(t, x, y)


@njit(cache=True, inline="always")
def _state(state, tiles, width, x, y):
    sl = _slot(tiles, width, x, y)
    return 0 if sl < 0 else state[sl]


@njit(cache=True, inline="always")
def _new_slot(tiles, width, x, y, st):
    """Slot of (x, y), allocating its tile from the pool (the caller made room)."""
    i = _tile_index(width, x, y)
    t = tiles[i]
    if t < 0:
        t = st[ST_TILES]
        tiles[i] = t
        st[ST_TILES] = t + 1
    return _slot_in(t, x, y)


@njit(cache=True)
def _ensure_tiles(tiles, width, height, x, y, st):
    """Allocate every tile of the 3 x 3 cells around (x, y) (the caller made room).

    Done once per expansion, and only on a tile's border, so the relaxation
    of a neighbour never branches on allocation: in the hot loop that
    branch cost more than the tiles save.
    """
    x0 = max(x - 1, 0)
    x1 = min(x + 1, width - 1)
    y0 = max(y - 1, 0)
    y1 = min(y + 1, height - 1)
    _new_slot(tiles, width, x0, y0, st)
    _new_slot(tiles, width, x1, y0, st)
    _new_slot(tiles, width, x0, y1, st)
    _new_slot(tiles, width, x1, y1, st)


@njit(cache=True, nogil=True)
def seed_start(tiles, width, gcost, parent, state, st, x, y):
    """Store the start (g = 0, open)."""
    sl = _new_slot(tiles, width, x, y, st)
    gcost[sl] = 0
    parent[sl] = 0
    state[sl] = 1


@njit(cache=True)
def _target_xy(st, wps, n_wp, goal, width):
    k = st[ST_WP]
    t = goal if k >= n_wp else wps[k]
    return t % width, t // width


@njit(cache=True)
def _fval(cell, gp, width, gx, gy, tx, ty, conn8, guided, ca, cb, hw):
    """(f, h) of a cell with packed exact g ``gp``; ``(ca, cb)`` is the chain tail or (-1, 0)."""
    x = cell % width
    y = cell // width
    if ca >= 0:
        ha, hb = ca, cb
    else:
        ha, hb = _h2(x, y, gx, gy, conn8)
    if guided:
        ta, tb = _h2(x, y, tx, ty, conn8)
        ha += ta
        hb += tb
    ga, gb = _unpack_g(gp)
    if guided and ca >= 0:
        return _val(ga, gb) + hw * _val(ha, hb), _val(ha, hb)
    return _val(ga + ha, gb + hb), _val(ha, hb)


@njit(cache=True)
def _tail(st, tail, n_wp):
    """Chain tail of the current phase, or (-1, 0) for the paper's h(s, goal) term."""
    if tail[0, 0] < 0:
        return -1, 0
    k = min(st[ST_WP], n_wp)
    return tail[k, 0], tail[k, 1]


@njit(cache=True)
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
            gp = gcost[_slot(tiles, width, c % width, c // width)]
            f, h = _fval(c, gp, width, gx, gy, tx, ty, conn8, True, ca, cb, hw)
            hf[i] = f
            hp[i] = _pack(c, gen, h)
        for i in range((size - 2) // 4, -1, -1):
            _sift_down(i, size, hf, hp)
        return
    # Pop up to top_k live entries, re-score them, push them back.
    m = min(top_k, size)
    cells = np.empty(m, dtype=np.int64)
    cnt = 0
    while cnt < m and st[ST_HEAP] > 0:
        f, p = _pop(st, hf, hp)
        c = p & CELL_MASK
        if _state(state, tiles, width, c % width, c // width) == 2:
            continue
        cells[cnt] = c
        cnt += 1
    for i in range(cnt):
        c = cells[i]
        gp = gcost[_slot(tiles, width, c % width, c // width)]
        f, h = _fval(c, gp, width, gx, gy, tx, ty, conn8, True, ca, cb, hw)
        _push(st, hf, hp, f, _pack(c, gen, h))


@njit(cache=True, inline="always")
def _push_n(hf, hp, n, f, packed):
    hf[n] = f
    hp[n] = packed
    _sift_up(n, hf, hp)
    return n + 1


@njit(cache=True, inline="always")
def _pop_min(hf, hp, n):
    """Remove the heap's minimum; returns (f, packed entry, new size)."""
    f = hf[0]
    p = hp[0]
    n -= 1
    if n > 0:
        hf[0] = hf[n]
        hp[0] = hp[n]
        _sift_down(0, n, hf, hp)
    return f, p, n


@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
def _relax(nb, mv, nx, ny, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen,
           conn8, guided, ca, cb, hw):
    """Offer ``nb`` = (nx, ny) a path through the current cell; returns (heap size, 1 if ``nb`` is new)."""
    sl = _slot(tiles, width, nx, ny)  # allocated: see _ensure_tiles
    sn = state[sl]
    if sn == 2:
        return n, 0
    ngp = gcur + (1 if mv < 4 else DIAG_STEP)
    ga, gb = _unpack_g(ngp)
    if sn == 1:
        oa, ob = _unpack_g(gcost[sl])
        if _val(ga, gb) >= _val(oa, ob):
            return n, 0
    gcost[sl] = ngp
    parent[sl] = mv
    state[sl] = 1
    if ca >= 0:
        ha, hb = ca, cb
    else:
        ha, hb = _h2(nx, ny, gx, gy, conn8)
    if guided:
        ta, tb = _h2(nx, ny, tx, ty, conn8)
        ha += ta
        hb += tb
    new = 1 if sn == 0 else 0
    if guided and ca >= 0:
        return _push_n(hf, hp, n, _val(ga, gb) + hw * _val(ha, hb), _pack(nb, gen, _val(ha, hb))), new
    return _push_n(hf, hp, n, _val(ga + ha, gb + hb), _pack(nb, gen, _val(ha, hb))), new


@njit(cache=True, nogil=True)
def astar_run(passable, width, height, goal, wps, n_wp, conn8, guided,
              tiles, gcost, parent, state, hf, hp, st,
              budget, max_expansions, top_k, rescore_all, tail, reach, hw):
    """Run (or resume) A* until found, exhausted, budget spent or a store full.

    ``passable`` is flat uint8 (1 free). ``wps`` holds waypoint cell indices
    in order. ``gcost``, ``parent`` and ``state`` are tiled (see :func:`_slot`).
    Returns a status code (FOUND, EXHAUSTED, PAUSED, HEAP_FULL, TILES_FULL, LIMIT).
    Scalars live in locals in the loop (stores to the heap arrays would
    otherwise force reloads of ``st``) and are written back on return.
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
            nf, h = _fval(cur, gcur, width, gx, gy, tx, ty, conn8, True, ca, cb, hw)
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
        e = x + 1 < width and passable[cur + 1] != 0
        w = x > 0 and passable[cur - 1] != 0
        s = y + 1 < height and passable[cur + width] != 0
        no = y > 0 and passable[cur - width] != 0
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
        if e:
            n, nw = _relax(cur + 1, 0, x + 1, y, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, ca, cb, hw)
            touched += nw
        if w:
            n, nw = _relax(cur - 1, 1, x - 1, y, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, ca, cb, hw)
            touched += nw
        if s:
            n, nw = _relax(cur + width, 2, x, y + 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, ca, cb, hw)
            touched += nw
        if no:
            n, nw = _relax(cur - width, 3, x, y - 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, ca, cb, hw)
            touched += nw
        if conn8:
            if s and e and passable[cur + width + 1] != 0:
                n, nw = _relax(cur + width + 1, 4, x + 1, y + 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, ca, cb, hw)
                touched += nw
            if s and w and passable[cur + width - 1] != 0:
                n, nw = _relax(cur + width - 1, 5, x - 1, y + 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, ca, cb, hw)
                touched += nw
            if no and e and passable[cur - width + 1] != 0:
                n, nw = _relax(cur - width + 1, 6, x + 1, y - 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, ca, cb, hw)
                touched += nw
            if no and w and passable[cur - width - 1] != 0:
                n, nw = _relax(cur - width - 1, 7, x - 1, y - 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, ca, cb, hw)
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


@njit(cache=True, nogil=True)
def trace_path(parent, width, start, end, tiles):
    """Cells from ``start`` to ``end`` following parent move codes, as (N, 2) [x, y].

    ``parent`` is indexed by cell, or tiled (see :func:`_slot`) when
    ``tiles`` is not empty.
    """
    n = 1
    x = end % width
    y = end // width
    sx = start % width
    sy = start // width
    while x != sx or y != sy:
        mv = parent[_parent_slot(tiles, width, x, y)]
        x -= DX[mv]
        y -= DY[mv]
        n += 1
    out = np.empty((n, 2), dtype=np.int32)
    x = end % width
    y = end // width
    for i in range(n - 1, -1, -1):
        out[i, 0] = x
        out[i, 1] = y
        if i > 0:
            mv = parent[_parent_slot(tiles, width, x, y)]
            x -= DX[mv]
            y -= DY[mv]
    return out


@njit(cache=True)
def _parent_slot(tiles, width, x, y):
    if tiles.shape[0] == 0:
        return y * width + x
    return _slot(tiles, width, x, y)


@njit(cache=True)
def path_cost(path):
    total = 0.0
    for i in range(1, path.shape[0]):
        dx = abs(path[i, 0] - path[i - 1, 0])
        dy = abs(path[i, 1] - path[i - 1, 1])
        if dx == 1 and dy == 1:
            total += SQRT2
        else:
            total += math.sqrt(dx * dx + dy * dy)
    return total


@njit(cache=True)
def supercover_free(blocked_flat, width, x0, y0, x1, y1):
    """Exact test of the cells a segment between two cell centres passes through.

    Walks the supercover (every cell the open segment touches, both cells at
    a corner crossing), so a segment that grazes a wall corner is a collision.
    """
    dx = x1 - x0
    dy = y1 - y0
    nx = abs(dx)
    ny = abs(dy)
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    x = x0
    y = y0
    if blocked_flat[y * width + x]:
        return False
    ix = 0
    iy = 0
    while ix < nx or iy < ny:
        # Compare (0.5 + ix) / nx with (0.5 + iy) / ny without division.
        d = (1 + 2 * ix) * ny - (1 + 2 * iy) * nx
        if d == 0:
            # Exactly through a corner: both side cells are touched.
            if blocked_flat[y * width + x + sx] or blocked_flat[(y + sy) * width + x]:
                return False
            x += sx
            y += sy
            ix += 1
            iy += 1
        elif d < 0:
            x += sx
            ix += 1
        else:
            y += sy
            iy += 1
        if blocked_flat[y * width + x]:
            return False
    return True


# -- Jump point search --------------------------------------------------------
# Plain mode on 8-connected grids: Harabor & Grastien's jump point search in
# its no-corner-cutting form. It expands only "jump points" and skips the
# runs of symmetric cells between them, so it finds the same optimal cost as
# A* with a small fraction of the heap operations. Parents are cell indices
# (int32) because a jump spans many cells.


@njit(cache=True, inline="always")
def _free(passable, width, height, x, y):
    return 0 <= x < width and 0 <= y < height and passable[y * width + x] != 0


@njit(cache=True)
def _jump_straight(passable, width, height, x, y, dx, dy, goal, target):
    """Straight ray from (x, y): ``(cell, steps)`` of the next jump point or ``(-1, 0)``."""
    steps = 0
    while True:
        x += dx
        y += dy
        if not _free(passable, width, height, x, y):
            return -1, 0
        steps += 1
        c = y * width + x
        if c == goal or c == target:
            return c, steps
        # Forced neighbour: a cell beside us that could not be reached
        # diagonally from behind, because the cell behind it is blocked.
        if dx != 0:
            if (_free(passable, width, height, x, y - 1) and not _free(passable, width, height, x - dx, y - 1)) or \
               (_free(passable, width, height, x, y + 1) and not _free(passable, width, height, x - dx, y + 1)):
                return c, steps
        else:
            if (_free(passable, width, height, x - 1, y) and not _free(passable, width, height, x - 1, y - dy)) or \
               (_free(passable, width, height, x + 1, y) and not _free(passable, width, height, x + 1, y - dy)):
                return c, steps


@njit(cache=True)
def _jump(passable, width, height, x, y, dx, dy, goal, target):
    """Cells from (x, y) in direction (dx, dy) to the next jump point.

    Returns ``(cell, steps)``, or ``(-1, 0)`` when the ray hits an obstacle
    first. The goal and the current target always stop a jump.
    """
    if dx == 0 or dy == 0:
        return _jump_straight(passable, width, height, x, y, dx, dy, goal, target)
    steps = 0
    while True:
        nx = x + dx
        ny = y + dy
        if not _free(passable, width, height, nx, ny):
            return -1, 0
        if passable[y * width + nx] == 0 or passable[ny * width + x] == 0:
            return -1, 0
        x = nx
        y = ny
        steps += 1
        c = y * width + x
        if c == goal or c == target:
            return c, steps
        # A diagonal step is a jump point when a straight ray from it finds one.
        if _jump_straight(passable, width, height, x, y, dx, 0, goal, target)[0] >= 0:
            return c, steps
        if _jump_straight(passable, width, height, x, y, 0, dy, goal, target)[0] >= 0:
            return c, steps


@njit(cache=True)
def _jps_dirs(passable, width, height, x, y, px, py, out):
    """Directions worth jumping in from (x, y) reached from (px, py); count written to ``out``."""
    k = 0
    if px < 0:
        for ddx in (-1, 0, 1):
            for ddy in (-1, 0, 1):
                if ddx != 0 or ddy != 0:
                    out[k, 0] = ddx
                    out[k, 1] = ddy
                    k += 1
        return k
    dx = 0 if x == px else (1 if x > px else -1)
    dy = 0 if y == py else (1 if y > py else -1)
    if dx != 0 and dy != 0:
        fy = _free(passable, width, height, x, y + dy)
        fx = _free(passable, width, height, x + dx, y)
        if fy:
            out[k, 0] = 0
            out[k, 1] = dy
            k += 1
        if fx:
            out[k, 0] = dx
            out[k, 1] = 0
            k += 1
        if fx and fy:
            out[k, 0] = dx
            out[k, 1] = dy
            k += 1
    elif dx != 0:
        nxt = _free(passable, width, height, x + dx, y)
        up = _free(passable, width, height, x, y - 1)
        down = _free(passable, width, height, x, y + 1)
        if nxt:
            out[k, 0] = dx
            out[k, 1] = 0
            k += 1
            if up:
                out[k, 0] = dx
                out[k, 1] = -1
                k += 1
            if down:
                out[k, 0] = dx
                out[k, 1] = 1
                k += 1
        if up:
            out[k, 0] = 0
            out[k, 1] = -1
            k += 1
        if down:
            out[k, 0] = 0
            out[k, 1] = 1
            k += 1
    else:
        nxt = _free(passable, width, height, x, y + dy)
        left = _free(passable, width, height, x - 1, y)
        right = _free(passable, width, height, x + 1, y)
        if nxt:
            out[k, 0] = 0
            out[k, 1] = dy
            k += 1
            if left:
                out[k, 0] = -1
                out[k, 1] = dy
                k += 1
            if right:
                out[k, 0] = 1
                out[k, 1] = dy
                k += 1
        if left:
            out[k, 0] = -1
            out[k, 1] = 0
            k += 1
        if right:
            out[k, 0] = 1
            out[k, 1] = 0
            k += 1
    return k


@njit(cache=True, nogil=True)
def jps_run(passable, width, height, start, goal, gcost, parent32, state, hf, hp, st,
            budget, max_expansions):
    """Plain jump point search with the heap, exact costs and limits of astar_run.

    Plain only: a jump stops on the goal, so a waypoint switched to after
    the space around it was scanned would never be found.
    """
    cap = hf.shape[0]
    gx = goal % width
    gy = goal // width
    dirs = np.empty((8, 2), dtype=np.int64)
    n = st[ST_HEAP]
    exp = st[ST_EXP]
    peak = st[ST_PEAK]
    done = 0
    status = -1
    while n > 0:
        status = _stop_reason(n + 9 > cap, done, budget, exp, max_expansions)
        if status >= 0:
            break
        f, p, n = _pop_min(hf, hp, n)
        cur = p & CELL_MASK
        if state[cur] == 2:
            continue
        gcur = gcost[cur]
        state[cur] = 2
        exp += 1
        done += 1
        if cur == goal:
            st[ST_FOUND] = cur
            status = FOUND
            break
        x = cur % width
        y = cur // width
        if cur == start:
            px = -1
            py = -1
        else:
            pc = parent32[cur]
            px = pc % width
            py = pc // width
        nd = _jps_dirs(passable, width, height, x, y, px, py, dirs)
        for i in range(nd):
            ddx = dirs[i, 0]
            ddy = dirs[i, 1]
            jp, steps = _jump(passable, width, height, x, y, ddx, ddy, goal, -1)
            if jp < 0:
                continue
            sj = state[jp]
            if sj == 2:
                continue
            ngp = gcur + steps * (DIAG_STEP if (ddx != 0 and ddy != 0) else 1)
            ga, gb = _unpack_g(ngp)
            if sj == 1:
                oa, ob = _unpack_g(gcost[jp])
                if _val(ga, gb) >= _val(oa, ob):
                    continue
            gcost[jp] = ngp
            parent32[jp] = cur
            if sj == 0:
                st[ST_TOUCHED] += 1
            state[jp] = 1
            ha, hb = _h2(jp % width, jp // width, gx, gy, True)
            n = _push_n(hf, hp, n, _val(ga + ha, gb + hb), _pack(jp, 0, _val(ha, hb)))
        if n > peak:
            peak = n
    st[ST_HEAP] = n
    st[ST_EXP] = exp
    st[ST_PEAK] = max(peak, st[ST_PEAK])
    return EXHAUSTED if status < 0 else status


@njit(cache=True, nogil=True)
def trace_jump_path(parent32, width, start, end):
    """Expand a chain of jump points into every cell, as (N, 2) [x, y]."""
    # Count cells first: each hop contributes max(|dx|, |dy|) cells.
    total = 1
    c = end
    while c != start:
        pc = parent32[c]
        total += max(abs(c % width - pc % width), abs(c // width - pc // width))
        c = pc
    out = np.empty((total, 2), dtype=np.int32)
    i = total - 1
    c = end
    out[i, 0] = c % width
    out[i, 1] = c // width
    while c != start:
        pc = parent32[c]
        x = c % width
        y = c // width
        px = pc % width
        py = pc // width
        sx = 0 if px == x else (1 if px > x else -1)
        sy = 0 if py == y else (1 if py > y else -1)
        while x != px or y != py:
            x += sx
            y += sy
            i -= 1
            out[i, 0] = x
            out[i, 1] = y
        c = pc
    return out


@njit(cache=True, nogil=True)
def string_pull(blocked_flat, width, path):
    """Indices of the corners of ``path`` after greedy line-of-sight shortcutting.

    From each corner, the path is followed as far as the segment from the
    corner stays free (exact supercover test); the last visible cell becomes
    the next corner. First and last cells are always kept.
    """
    n = path.shape[0]
    out = np.empty(n, dtype=np.int64)
    k = 0
    out[k] = 0
    k += 1
    a = 0
    while a < n - 1:
        j = a + 1
        while j + 1 < n and supercover_free(blocked_flat, width, path[a, 0], path[a, 1],
                                            path[j + 1, 0], path[j + 1, 1]):
            j += 1
        out[k] = j
        k += 1
        a = j
    return out[:k]


@njit(cache=True, nogil=True)
def stamp_disk(blocked, radius, out):
    """Mark every cell within ``radius`` of an obstacle cell that touches free space.

    Interior obstacle cells (all four neighbours blocked) add nothing a
    boundary cell's disk does not already cover, so only boundary cells stamp.
    """
    h, w = blocked.shape
    r2 = radius * radius
    for y in range(h):
        for x in range(w):
            if not blocked[y, x]:
                continue
            out[y, x] = True
            if (x > 0 and not blocked[y, x - 1]) or (x + 1 < w and not blocked[y, x + 1]) or \
               (y > 0 and not blocked[y - 1, x]) or (y + 1 < h and not blocked[y + 1, x]):
                for dy in range(-radius, radius + 1):
                    yy = y + dy
                    if yy < 0 or yy >= h:
                        continue
                    for dx in range(-radius, radius + 1):
                        xx = x + dx
                        if 0 <= xx < w and dx * dx + dy * dy <= r2:
                            out[yy, xx] = True



# nearest_ring's resumable state (int64 array of NR_LEN).
NR_BEST = 0        # best cell index so far, -1 none
NR_D2 = 1          # its squared distance
NR_RING = 2        # next Chebyshev ring to scan
NR_SEEN = 3        # cells examined so far
NR_LEN = 4


@njit(cache=True, inline="always")
def _ring_take(nr, x, y, gx, gy, r2, width):
    d2 = (x - gx) * (x - gx) + (y - gy) * (y - gy)
    if d2 > r2:
        return
    b = nr[NR_BEST]
    if b >= 0:
        bd = nr[NR_D2]
        by = b // width
        if d2 > bd or (d2 == bd and (y > by or (y == by and x > b % width))):
            return
    nr[NR_BEST] = y * width + x
    nr[NR_D2] = d2


@njit(cache=True, inline="always")
def _ring_row(cells, tiles, want, width, nr, y, xa, xb, gx, gy, r2):
    """Offer every cell of row ``y``, columns ``xa..xb``, whose value is ``want``; return the count."""
    if tiles.shape[0] > 0:
        x = xa
        while x <= xb:
            t = tiles[_tile_index(width, x, y)]
            end = min((x | TILE_MASK), xb)
            if t >= 0:     # an untouched tile holds nothing: skip its 16 columns
                for xx in range(x, end + 1):
                    if cells[_slot_in(t, xx, y)] == want:
                        _ring_take(nr, xx, y, gx, gy, r2, width)
            x = end + 1
    else:
        # One branch per cell on a plain array: the loop compiles to a tight scan.
        base = y * width
        for x in range(xa, xb + 1):
            if cells[base + x] == want:
                _ring_take(nr, x, y, gx, gy, r2, width)
    return max(xb - xa + 1, 0)


@njit(cache=True, nogil=True)
def nearest_ring(cells, tiles, want, width, height, gx, gy, r2, r_max, nr, budget):
    """Nearest cell to (gx, gy) whose value is ``want``, scanned outwards one band of rings at a time.

    ``cells`` is a flat per-cell array (``passable_flat`` with ``want`` 1:
    the nearest free cell; a dense search's ``state`` with ``want`` 2: the
    nearest CLOSED one), or a tiled search's ``state`` when ``tiles`` is
    not empty. Only cells within squared Euclidean distance ``r2`` count; ties go to the lower row, then the
    lower column. A band holds the Chebyshev rings ``lo..hi`` (scanned row by
    row, so memory is read in order; its width doubles up to about
    ``budget`` cells), and a cell of ring ``r`` is at least ``r`` away, so
    the scan stops after the first band that ends beyond the best distance
    found, at ``r_max`` (the radius clipped to the map), or once ``budget``
    cells were examined (``nr`` then holds where to resume). Returns True
    when ``nr[NR_BEST]`` is final. O(1) memory.
    """
    lo = nr[NR_RING]
    seen = nr[NR_SEEN]
    stop = seen + budget
    while lo <= r_max:
        if nr[NR_BEST] >= 0 and lo * lo > nr[NR_D2]:
            break
        if lo == 0:
            hi = 0
        else:
            hi = min(lo + max(1, min(lo, budget // (8 * lo + 8))) - 1, r_max)
        xa = max(gx - hi, 0)
        xb = min(gx + hi, width - 1)
        for y in range(max(gy - hi, 0), min(gy + hi, height - 1) + 1):
            if lo == 0 or y <= gy - lo or y >= gy + lo:
                seen += _ring_row(cells, tiles, want, width, nr, y, xa, xb, gx, gy, r2)
            else:
                # Inside the band's inner square only its two side strips.
                seen += _ring_row(cells, tiles, want, width, nr, y, xa, min(gx - lo, width - 1),
                                  gx, gy, r2)
                seen += _ring_row(cells, tiles, want, width, nr, y, max(gx + lo, 0), xb, gx, gy, r2)
        lo = hi + 1
        if seen >= stop:
            break
    nr[NR_RING] = lo
    nr[NR_SEEN] = seen
    return lo > r_max or (nr[NR_BEST] >= 0 and lo * lo > nr[NR_D2])

# -- Plain mode: A* over a radix heap ------------------------------------------
# With a consistent heuristic the popped f never decreases, so OPEN can be a
# monotone radix heap (Ahuja et al.) over integer keys floor(f * 2**32):
# a push is O(1) and a pop moves each entry down at most 64 buckets in its
# life, instead of a log-depth sift on every operation. Distinct costs
# a + b*sqrt2 on a grid differ by far more than 2**-32, so the order is
# that of the exact costs; equal costs share a key and pop last-in first-out,
# which is the same deepest-first tie-breaking as the heap.

KEY_SCALE = float(2 ** 32)
NBUCKETS = 66


@njit(cache=True, inline="always")
def _bitlen(x):
    n = 0
    if x >= (1 << 32):
        x >>= 32
        n += 32
    if x >= (1 << 16):
        x >>= 16
        n += 16
    if x >= (1 << 8):
        x >>= 8
        n += 8
    if x >= (1 << 4):
        x >>= 4
        n += 4
    if x >= (1 << 2):
        x >>= 2
        n += 2
    if x >= (1 << 1):
        x >>= 1
        n += 1
    return n + x


@njit(cache=True, inline="always")
def _radix_key(f, last):
    k = np.int64(f * KEY_SCALE)
    # Float rounding may put an equal-valued child one unit below the
    # minimum; the radix heap needs keys >= the last popped one.
    return k if k > last else last


@njit(cache=True, nogil=True)
def astar_radix_run(passable, width, height, goal, conn8, gcost, parent, state,
                    rk, rc, rn, heads, st, budget, max_expansions):
    """Plain A* (no waypoints) over a radix heap; same contract as astar_run.

    ``rk``/``rc``/``rn`` are the entry pool (key, cell, next in bucket list),
    ``heads`` the 66 bucket heads. ``st`` holds the scalars, including the
    last popped key, the pool's free list and its high-water mark.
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
    done = 0
    status = -1
    while size > 0:
        status = _stop_reason(free < 0 and used + 8 > cap, done, budget, exp, max_expansions)
        if status >= 0:
            break
        if heads[0] < 0:
            b = 1
            while heads[b] < 0:
                b += 1
            e = heads[b]
            mn = rk[e]
            while e >= 0:
                if rk[e] < mn:
                    mn = rk[e]
                e = rn[e]
            last = mn
            e = heads[b]
            heads[b] = -1
            while e >= 0:
                nxt = rn[e]
                x = rk[e] ^ last
                bb = 0 if x == 0 else _bitlen(x)
                rn[e] = heads[bb]
                heads[bb] = e
                e = nxt
        e = heads[0]
        heads[0] = rn[e]
        size -= 1
        cur = rc[e]
        rn[e] = free
        free = e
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
        eok = x0 + 1 < width and passable[cur + 1] != 0
        wok = x0 > 0 and passable[cur - 1] != 0
        sok = y0 + 1 < height and passable[cur + width] != 0
        nok = y0 > 0 and passable[cur - width] != 0
        nmoves = 8 if conn8 else 4
        for mv in range(nmoves):
            if mv == 0:
                ok = eok
            elif mv == 1:
                ok = wok
            elif mv == 2:
                ok = sok
            elif mv == 3:
                ok = nok
            elif mv == 4:
                ok = sok and eok and passable[cur + width + 1] != 0
            elif mv == 5:
                ok = sok and wok and passable[cur + width - 1] != 0
            elif mv == 6:
                ok = nok and eok and passable[cur - width + 1] != 0
            else:
                ok = nok and wok and passable[cur - width - 1] != 0
            if not ok:
                continue
            nb = cur + DX[mv] + DY[mv] * width
            sn = state[nb]
            if sn == 2:
                continue
            ngp = gcur + (1 if mv < 4 else DIAG_STEP)
            ga, gb = _unpack_g(ngp)
            if sn == 1:
                oa, ob = _unpack_g(gcost[nb])
                if _val(ga, gb) >= _val(oa, ob):
                    continue
            else:
                touched += 1
            gcost[nb] = ngp
            parent[nb] = mv
            state[nb] = 1
            ha, hb = _h2(x0 + DX[mv], y0 + DY[mv], gx, gy, conn8)
            key = _radix_key(_val(ga + ha, gb + hb), last)
            if free >= 0:
                slot = free
                free = rn[slot]
            else:
                slot = used
                used += 1
            rk[slot] = key
            rc[slot] = nb
            x = key ^ last
            bb = 0 if x == 0 else _bitlen(x)
            rn[slot] = heads[bb]
            heads[bb] = slot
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
    return EXHAUSTED if status < 0 else status


@njit(cache=True, nogil=True)
def astar_radix_cost_run(passable, cost, cw, width, height, goal, conn8, gcost, parent, state,
                         rk, rc, rn, heads, st, budget, max_expansions):
    """:func:`astar_radix_run` with per-cell costs: ``gcost`` is float64 by cell.

    A move of length d into cell c costs d * (1 + cw * cost[c]) >= d, so
    octile stays consistent, the popped f never decreases and the radix heap
    still applies: keys are floor(f * 2**32), so the order is that of f to
    within 2**-32, far below any cost difference the tests resolve (1e-9).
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
    done = 0
    status = -1
    while size > 0:
        status = _stop_reason(free < 0 and used + 8 > cap, done, budget, exp, max_expansions)
        if status >= 0:
            break
        if heads[0] < 0:
            b = 1
            while heads[b] < 0:
                b += 1
            e = heads[b]
            mn = rk[e]
            while e >= 0:
                if rk[e] < mn:
                    mn = rk[e]
                e = rn[e]
            last = mn
            e = heads[b]
            heads[b] = -1
            while e >= 0:
                nxt = rn[e]
                x = rk[e] ^ last
                bb = 0 if x == 0 else _bitlen(x)
                rn[e] = heads[bb]
                heads[bb] = e
                e = nxt
        e = heads[0]
        heads[0] = rn[e]
        size -= 1
        cur = rc[e]
        rn[e] = free
        free = e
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
        eok = x0 + 1 < width and passable[cur + 1] != 0
        wok = x0 > 0 and passable[cur - 1] != 0
        sok = y0 + 1 < height and passable[cur + width] != 0
        nok = y0 > 0 and passable[cur - width] != 0
        nmoves = 8 if conn8 else 4
        for mv in range(nmoves):
            if mv == 0:
                ok = eok
            elif mv == 1:
                ok = wok
            elif mv == 2:
                ok = sok
            elif mv == 3:
                ok = nok
            elif mv == 4:
                ok = sok and eok and passable[cur + width + 1] != 0
            elif mv == 5:
                ok = sok and wok and passable[cur + width - 1] != 0
            elif mv == 6:
                ok = nok and eok and passable[cur - width + 1] != 0
            else:
                ok = nok and wok and passable[cur - width - 1] != 0
            if not ok:
                continue
            nb = cur + DX[mv] + DY[mv] * width
            sn = state[nb]
            if sn == 2:
                continue
            ng = gcur + (1.0 if mv < 4 else SQRT2) * (1.0 + cw * cost[nb])
            if sn == 1:
                if ng >= gcost[nb]:
                    continue
            else:
                touched += 1
            gcost[nb] = ng
            parent[nb] = mv
            state[nb] = 1
            key = _radix_key(ng + _h(x0 + DX[mv], y0 + DY[mv], gx, gy, conn8), last)
            if free >= 0:
                slot = free
                free = rn[slot]
            else:
                slot = used
                used += 1
            rk[slot] = key
            rc[slot] = nb
            x = key ^ last
            bb = 0 if x == 0 else _bitlen(x)
            rn[slot] = heads[bb]
            heads[bb] = slot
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
    return EXHAUSTED if status < 0 else status


# -- Costs: distance transform, weighted A*, segment costs -----------------------
# A free cell's traversal cost v (0..99, uint8 ``cost``) makes a move of
# length d into it cost d * (1 + cw * v) with cw = cost_weight / 100. Every
# move still costs at least its length, so octile / Manhattan stay admissible
# and consistent. These costs are not of the form a + b*sqrt2, so g is a
# float64 here; the binary kernels above keep their exact packed costs.

EDT_INF = 1e20
EDT_NONE = 2 ** 31 - 1


@njit(cache=True)
def _edt_1d(f, n, d, v, z):
    """Felzenszwalb-Huttenlocher: d[q] = min_p (q - p)^2 + f[p], in O(n).

    Only finite samples enter the lower envelope; with none, d is EDT_INF.
    """
    k = -1
    for q in range(n):
        fq = f[q]
        if fq >= EDT_INF:
            continue
        if k < 0:
            k = 0
            v[0] = q
            z[0] = -EDT_INF
            z[1] = EDT_INF
            continue
        p = v[k]
        s = ((fq + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
        while s <= z[k]:
            k -= 1
            p = v[k]
            s = ((fq + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = EDT_INF
    if k < 0:
        for q in range(n):
            d[q] = EDT_INF
        return
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        p = v[k]
        d[q] = (q - p) * (q - p) + f[p]


@njit(cache=True)
def _column_distances(obstacle, cap):
    """Distance to the nearest obstacle in the same column, capped at ``cap``, int32.

    Two sweeps over whole rows (contiguous memory), not a walk down each column.
    """
    h, w = obstacle.shape
    col = np.empty((h, w), dtype=np.int32)
    for x in range(w):
        col[0, x] = 0 if obstacle[0, x] else cap
    for y in range(1, h):
        for x in range(w):
            col[y, x] = 0 if obstacle[y, x] else min(col[y - 1, x] + 1, cap)
    for y in range(h - 2, -1, -1):
        for x in range(w):
            c = col[y + 1, x] + 1
            if c < col[y, x]:
                col[y, x] = c
    return col


@njit(cache=True, nogil=True)
def squared_distance(obstacle):
    """Squared Euclidean distance (cells, centre to centre) from every cell to the nearest True cell.

    Exact, linear in the map's area (Meijster et al.): the distance to the
    nearest obstacle in the same column (:func:`_column_distances`), then
    the lower envelope of parabolas along each row. int32; a map without
    obstacles gives :data:`EDT_NONE` everywhere.
    """
    h, w = obstacle.shape
    big = h + w
    col = _column_distances(obstacle, big)
    out = np.empty((h, w), dtype=np.int32)
    f = np.empty(w, dtype=np.float64)
    d = np.empty(w, dtype=np.float64)
    v = np.empty(w, dtype=np.int64)
    z = np.empty(w + 1, dtype=np.float64)
    for y in range(h):
        for x in range(w):
            c = col[y, x]
            f[x] = EDT_INF if c >= big else float(c) * c
        _edt_1d(f, w, d, v, z)
        for x in range(w):
            out[y, x] = EDT_NONE if d[x] >= EDT_INF else np.int32(d[x])
    return out


@njit(cache=True, nogil=True)
def inflation_costs(obstacle, lethal_radius, radius, scaling, top):
    """Nav2's inflation layer on a 0..100 scale, as uint8 per cell.

    Cells within ``radius`` of an obstacle cell (cells, centre to centre)
    and beyond ``lethal_radius`` get ``top * exp(-scaling * (d - lethal_radius))``
    rounded down; the others 0 (the lethal ones are blocked anyway).
    The distance transform of :func:`squared_distance`, cut off beyond
    ``radius``: a row with no obstacle within ``radius`` rows is skipped,
    and squared distances are integers, so the cost is a table lookup.
    """
    h, w = obstacle.shape
    # Past lethal + ln(top) / scaling the cost rounds down to 0, and no cell is
    # farther from an obstacle than the map's diagonal: a huge radius (50 m at
    # 1 mm per cell) costs no more than the radius that matters.
    if scaling > 0 and top >= 1:
        radius = min(radius, lethal_radius + math.log(top) / scaling + 1.0)
    radius = min(radius, math.sqrt(float(h) * h + float(w) * w))
    cap = int(math.floor(radius)) + 1
    r2 = int(math.floor(radius * radius))
    # Squared distances are integers: a table of their costs, unless it would
    # outgrow the map (then each cell computes its own).
    n_table = r2 + 1 if r2 < 4 * h * w + 1024 else 1
    table = np.zeros(n_table, dtype=np.uint8)
    for q in range(n_table):
        dist = math.sqrt(q)
        if dist > lethal_radius:
            table[q] = np.uint8(int(top * math.exp(-scaling * (dist - lethal_radius))))
    col = _column_distances(obstacle, cap)
    out = np.zeros((h, w), dtype=np.uint8)
    f = np.empty(w, dtype=np.float64)
    d = np.empty(w, dtype=np.float64)
    v = np.empty(w, dtype=np.int64)
    z = np.empty(w + 1, dtype=np.float64)
    for y in range(h):
        near = False
        for x in range(w):
            c = col[y, x]
            if c >= cap:
                f[x] = EDT_INF
            else:
                f[x] = float(c) * c
                near = True
        if not near:
            continue
        _edt_1d(f, w, d, v, z)
        for x in range(w):
            q = d[x]
            if q <= r2:
                if n_table > 1:
                    out[y, x] = table[int(q)]
                else:
                    dist = math.sqrt(q)
                    if dist > lethal_radius:
                        out[y, x] = np.uint8(int(top * math.exp(-scaling * (dist - lethal_radius))))
    return out


@njit(cache=True, nogil=True)
def merge_costs(values, threshold, blocked, soft, lethal):
    """Per-cell traversal cost: the larger of a known value below ``threshold`` and ``soft``
    (an empty ``soft``: none); ``lethal`` on blocked cells. One pass, uint8."""
    h, w = values.shape
    out = np.empty((h, w), dtype=np.uint8)
    has_soft = soft.shape[0] > 0
    for y in range(h):
        for x in range(w):
            if blocked[y, x]:
                out[y, x] = lethal
                continue
            v = values[y, x]
            c = np.uint8(v) if (v > 0 and v < threshold) else np.uint8(0)
            if has_soft and soft[y, x] > c:
                c = soft[y, x]
            out[y, x] = c
    return out


@njit(cache=True, inline="always")
def _relax_cost(nb, mv, nx, ny, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen,
                conn8, guided, hc, hw, cost, cw):
    """:func:`_relax` with float g and per-cell costs; ``hc`` is the chain tail (< 0: none)."""
    sl = _slot(tiles, width, nx, ny)
    sn = state[sl]
    if sn == 2:
        return n, 0
    step = 1.0 if mv < 4 else SQRT2
    ng = gcur + step * (1.0 + cw * cost[nb])
    if sn == 1 and ng >= gcost[sl]:
        return n, 0
    gcost[sl] = ng
    parent[sl] = mv
    state[sl] = 1
    h = hc if hc >= 0 else _h(nx, ny, gx, gy, conn8)
    if guided:
        h += _h(nx, ny, tx, ty, conn8)
    new = 1 if sn == 0 else 0
    f = ng + hw * h if (guided and hc >= 0) else ng + h
    return _push_n(hf, hp, n, f, _pack(nb, gen, h)), new


@njit(cache=True)
def _fval_cost(cell, g, width, gx, gy, tx, ty, conn8, guided, hc, hw):
    x = cell % width
    y = cell // width
    h = hc if hc >= 0 else _h(x, y, gx, gy, conn8)
    if guided:
        h += _h(x, y, tx, ty, conn8)
    if guided and hc >= 0:
        return g + hw * h, h
    return g + h, h


@njit(cache=True)
def _tail_cost(st, tail, n_wp):
    if tail[0, 0] < 0:
        return -1.0
    k = min(st[ST_WP], n_wp)
    return _val(tail[k, 0], tail[k, 1])


@njit(cache=True)
def _advance_target_cost(st, wps, n_wp, tiles, state, goal, width, gcost, hf, hp, top_k, rescore_all,
                         conn8, tail, hw):
    """:func:`_advance_target` for float g."""
    st[ST_REACHED] += 1
    k = st[ST_WP] + 1
    while k < n_wp and _state(state, tiles, width, wps[k] % width, wps[k] // width) != 0:
        k += 1
        st[ST_REACHED] += 1
    st[ST_WP] = k
    st[ST_GEN] += 1
    gen = st[ST_GEN]
    gx = goal % width
    gy = goal // width
    tx, ty = _target_xy(st, wps, n_wp, goal, width)
    hc = _tail_cost(st, tail, n_wp)
    size = st[ST_HEAP]
    if rescore_all:
        for i in range(size):
            c = hp[i] & CELL_MASK
            g = gcost[_slot(tiles, width, c % width, c // width)]
            f, h = _fval_cost(c, g, width, gx, gy, tx, ty, conn8, True, hc, hw)
            hf[i] = f
            hp[i] = _pack(c, gen, h)
        for i in range((size - 2) // 4, -1, -1):
            _sift_down(i, size, hf, hp)
        return
    m = min(top_k, size)
    cells = np.empty(m, dtype=np.int64)
    cnt = 0
    while cnt < m and st[ST_HEAP] > 0:
        f, p = _pop(st, hf, hp)
        c = p & CELL_MASK
        if _state(state, tiles, width, c % width, c // width) == 2:
            continue
        cells[cnt] = c
        cnt += 1
    for i in range(cnt):
        c = cells[i]
        g = gcost[_slot(tiles, width, c % width, c // width)]
        f, h = _fval_cost(c, g, width, gx, gy, tx, ty, conn8, True, hc, hw)
        _push(st, hf, hp, f, _pack(c, gen, h))


@njit(cache=True, nogil=True)
def astar_cost_run(passable, cost, cw, width, height, goal, wps, n_wp, conn8, guided,
                   tiles, gcost, parent, state, hf, hp, st,
                   budget, max_expansions, top_k, rescore_all, tail, reach, hw):
    """:func:`astar_run` with per-cell costs: ``gcost`` is float64, a move into cell c costs d * (1 + cw * cost[c])."""
    cap = hf.shape[0]
    tile_room = state.shape[0] // TILE_CELLS - TILES_PER_EXPANSION
    gx = goal % width
    gy = goal // width
    tx, ty = _target_xy(st, wps, n_wp, goal, width)
    hc = _tail_cost(st, tail, n_wp)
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
            nf, h = _fval_cost(cur, gcur, width, gx, gy, tx, ty, conn8, True, hc, hw)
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
        e = x + 1 < width and passable[cur + 1] != 0
        w = x > 0 and passable[cur - 1] != 0
        s = y + 1 < height and passable[cur + width] != 0
        no = y > 0 and passable[cur - width] != 0
        if guided and wp_next >= 0 and abs(x - wp_next % width) <= reach and abs(y - wp_next // width) <= reach:
            st[ST_HEAP] = n
            _advance_target_cost(st, wps, n_wp, tiles, state, goal, width, gcost, hf, hp, top_k, rescore_all,
                                 conn8, tail, hw)
            n = st[ST_HEAP]
            gen = st[ST_GEN]
            tx, ty = _target_xy(st, wps, n_wp, goal, width)
            hc = _tail_cost(st, tail, n_wp)
            wp_next = wps[st[ST_WP]] if st[ST_WP] < n_wp else -1
        n0 = n
        if e:
            n, nw = _relax_cost(cur + 1, 0, x + 1, y, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, hc, hw, cost, cw)
            touched += nw
        if w:
            n, nw = _relax_cost(cur - 1, 1, x - 1, y, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, hc, hw, cost, cw)
            touched += nw
        if s:
            n, nw = _relax_cost(cur + width, 2, x, y + 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, hc, hw, cost, cw)
            touched += nw
        if no:
            n, nw = _relax_cost(cur - width, 3, x, y - 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, hc, hw, cost, cw)
            touched += nw
        if conn8:
            if s and e and passable[cur + width + 1] != 0:
                n, nw = _relax_cost(cur + width + 1, 4, x + 1, y + 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, hc, hw, cost, cw)
                touched += nw
            if s and w and passable[cur + width - 1] != 0:
                n, nw = _relax_cost(cur + width - 1, 5, x - 1, y + 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, hc, hw, cost, cw)
                touched += nw
            if no and e and passable[cur - width + 1] != 0:
                n, nw = _relax_cost(cur - width + 1, 6, x + 1, y - 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, hc, hw, cost, cw)
                touched += nw
            if no and w and passable[cur - width - 1] != 0:
                n, nw = _relax_cost(cur - width - 1, 7, x - 1, y - 1, gcur, tiles, width, gcost, parent, state, hf, hp, n, gx, gy, tx, ty, gen, conn8, guided, hc, hw, cost, cw)
                touched += nw
        if n > peak:
            peak = n
        if guided and wp_next >= 0 and n > n0 and \
                _state(state, tiles, width, wp_next % width, wp_next // width) == 1:
            st[ST_HEAP] = n
            _advance_target_cost(st, wps, n_wp, tiles, state, goal, width, gcost, hf, hp, top_k, rescore_all,
                                 conn8, tail, hw)
            n = st[ST_HEAP]
            gen = st[ST_GEN]
            tx, ty = _target_xy(st, wps, n_wp, goal, width)
            hc = _tail_cost(st, tail, n_wp)
            wp_next = wps[st[ST_WP]] if st[ST_WP] < n_wp else -1
    st[ST_HEAP] = n
    st[ST_EXP] = exp
    st[ST_TOUCHED] = touched
    st[ST_PEAK] = max(peak, st[ST_PEAK])
    return EXHAUSTED if status < 0 else status


@njit(cache=True)
def step_cost_sum(path, cost, width, cw):
    """The search's cost of a cell path: each step d * (1 + cw * cost of the cell entered)."""
    total = 0.0
    for i in range(1, path.shape[0]):
        dx = abs(path[i, 0] - path[i - 1, 0])
        dy = abs(path[i, 1] - path[i - 1, 1])
        d = SQRT2 if (dx == 1 and dy == 1) else math.sqrt(dx * dx + dy * dy)
        total += d * (1.0 + cw * cost[path[i, 1] * width + path[i, 0]])
    return total


@njit(cache=True)
def segment_cost(cost, width, x0, y0, x1, y1, cw):
    """Line integral of 1 + cw * cost(cell) along the segment between two cell centres.

    Walks the cells the segment crosses (as :func:`supercover_free`) and
    charges each with the length of the segment inside it; at an exact
    corner crossing the side cells hold zero length.
    """
    dx = x1 - x0
    dy = y1 - y0
    nx = abs(dx)
    ny = abs(dy)
    length = math.sqrt(dx * dx + dy * dy)
    if length == 0.0:
        return 0.0
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    x = x0
    y = y0
    ix = 0
    iy = 0
    t = 0.0
    total = 0.0
    while ix < nx or iy < ny:
        d = (1 + 2 * ix) * ny - (1 + 2 * iy) * nx
        if d <= 0:
            tn = (0.5 + ix) / nx
        else:
            tn = (0.5 + iy) / ny
        total += (tn - t) * (1.0 + cw * cost[y * width + x])
        t = tn
        if d == 0:
            x += sx
            y += sy
            ix += 1
            iy += 1
        elif d < 0:
            x += sx
            ix += 1
        else:
            y += sy
            iy += 1
    total += (1.0 - t) * (1.0 + cw * cost[y * width + x])
    return total * length


@njit(cache=True)
def polyline_cost(cost, width, pts, cw):
    """:func:`segment_cost` summed over consecutive integer vertices ``pts`` (N, 2)."""
    total = 0.0
    for i in range(1, pts.shape[0]):
        total += segment_cost(cost, width, pts[i - 1, 0], pts[i - 1, 1], pts[i, 0], pts[i, 1], cw)
    return total


@njit(cache=True, nogil=True)
def string_pull_cost(blocked_flat, cost, width, path, cw):
    """:func:`string_pull` that also refuses a shortcut costing more than the cells it replaces.

    With ``cw == 0`` every cost is a length and a free shortcut is never
    longer, so this is :func:`string_pull`. The path's cost is measured by
    :func:`segment_cost` for both, so the taut path never costs more.
    """
    n = path.shape[0]
    # prefix[i]: cost of the grid path from cell 0 to cell i.
    prefix = np.zeros(n, dtype=np.float64)
    for i in range(1, n):
        prefix[i] = prefix[i - 1] + segment_cost(cost, width, path[i - 1, 0], path[i - 1, 1],
                                                 path[i, 0], path[i, 1], cw)
    out = np.empty(n, dtype=np.int64)
    k = 0
    out[k] = 0
    k += 1
    a = 0
    while a < n - 1:
        j = a + 1
        while j + 1 < n and supercover_free(blocked_flat, width, path[a, 0], path[a, 1],
                                            path[j + 1, 0], path[j + 1, 1]):
            if cw > 0.0 and segment_cost(cost, width, path[a, 0], path[a, 1], path[j + 1, 0],
                                         path[j + 1, 1], cw) > prefix[j + 1] - prefix[a] + 1e-12:
                break
            j += 1
        out[k] = j
        k += 1
        a = j
    return out[:k]
