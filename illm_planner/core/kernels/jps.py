"""Jump point search: plain mode on 8-connected grids.

Harabor & Grastien's jump point search in its no-corner-cutting form. It
expands only "jump points" and skips the runs of symmetric cells between
them, so it finds the same optimal cost as A* with a small fraction of the
heap operations. Parents are cell indices (int32) because a jump spans many
cells. Exact packed costs and the 4-ary heap, as the A* loops.
"""

import numpy as np

from .common import (
    DIAG_STEP,
    EXHAUSTED,
    FOUND,
    ST_EXP,
    ST_FOUND,
    ST_HEAP,
    ST_PEAK,
    ST_TOUCHED,
    _h2,
    _stop_reason,
    _unpack_g,
    _val,
)
from .heaps import CELL_MASK, _pack, _pop_min, _push_n
from .jit import inline, kernel


@inline
def _free(passable, width, height, x, y):
    return 0 <= x < width and 0 <= y < height and passable[y * width + x] != 0


@kernel(cache=True)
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


@kernel(cache=True)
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


@kernel(cache=True)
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


@kernel(cache=True, nogil=True)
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


@kernel(cache=True, nogil=True)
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
