"""Segment tests and costs: the exact supercover test, string pulling, line integrals of the cost.

Costs follow the one model of :func:`.common.step_factor`: a move or a piece
of segment of length d inside a cell of traversal cost v costs
``d * step_factor(cw, v)``.
"""

import math

import numpy as np
from numba import types
from numba.extending import overload

from .common import SQRT2, _step_factor
from .jit import kernel


@kernel(cache=True)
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


@kernel(cache=True)
def step_cost_sum(path, cost, width, cw):
    """The search's cost of a cell path: each step d * (1 + cw * cost of the cell entered)."""
    total = 0.0
    for i in range(1, path.shape[0]):
        dx = abs(path[i, 0] - path[i - 1, 0])
        dy = abs(path[i, 1] - path[i - 1, 1])
        d = SQRT2 if (dx == 1 and dy == 1) else math.sqrt(dx * dx + dy * dy)
        total += d * _step_factor(cw, cost[path[i, 1] * width + path[i, 0]])
    return total


@kernel(cache=True)
def segment_cost(cost, width, x0, y0, x1, y1, cw):
    """Line integral of step_factor(cw, cost(cell)) along the segment between two cell centres.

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
        total += (tn - t) * _step_factor(cw, cost[y * width + x])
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
    total += (1.0 - t) * _step_factor(cw, cost[y * width + x])
    return total * length


@kernel(cache=True)
def polyline_cost(cost, width, pts, cw):
    """:func:`segment_cost` summed over consecutive integer vertices ``pts`` (N, 2)."""
    total = 0.0
    for i in range(1, pts.shape[0]):
        total += segment_cost(cost, width, pts[i - 1, 0], pts[i - 1, 1], pts[i, 0], pts[i, 1], cw)
    return total



def _shortcut_costlier(cost, width, path, a, j, prefix, cw):
    """Whether the segment path[a] -> path[j] costs more than the path between them (kernels only)."""
    raise NotImplementedError("compiled into the kernels only")


def _prefix_costs(cost, width, path, cw):
    """prefix[i]: cost of the path from cell 0 to cell i, by :func:`segment_cost` (kernels only)."""
    raise NotImplementedError("compiled into the kernels only")


@overload(_prefix_costs)
def _prefix_costs_impl(cost, width, path, cw):
    if isinstance(cost, types.NoneType):
        return lambda cost, width, path, cw: np.zeros(0, dtype=np.float64)

    def impl(cost, width, path, cw):
        n = path.shape[0]
        prefix = np.zeros(n, dtype=np.float64)
        for i in range(1, n):
            prefix[i] = prefix[i - 1] + segment_cost(cost, width, path[i - 1, 0], path[i - 1, 1],
                                                     path[i, 0], path[i, 1], cw)
        return prefix
    return impl


@overload(_shortcut_costlier)
def _shortcut_costlier_impl(cost, width, path, a, j, prefix, cw):
    if isinstance(cost, types.NoneType):
        return lambda cost, width, path, a, j, prefix, cw: False

    def impl(cost, width, path, a, j, prefix, cw):
        return cw > 0.0 and segment_cost(cost, width, path[a, 0], path[a, 1], path[j, 0], path[j, 1],
                                         cw) > prefix[j] - prefix[a] + 1e-12
    return impl


@kernel(cache=True, nogil=True)
def string_pull(blocked_flat, cost, width, path, cw):
    """Indices of the corners of ``path`` after greedy line-of-sight shortcutting.

    From each corner, the path is followed as far as the segment from the
    corner stays free (exact supercover test) and, with costs (``cost`` not
    None), costs no more than the cells it replaces; the last such cell
    becomes the next corner. First and last cells are always kept. The
    path's cost is measured by :func:`segment_cost` for both, so the taut
    path never costs more; with ``cw == 0`` every cost is a length and a
    free shortcut is never longer.
    """
    n = path.shape[0]
    prefix = _prefix_costs(cost, width, path, cw)
    out = np.empty(n, dtype=np.int64)
    k = 0
    out[k] = 0
    k += 1
    a = 0
    while a < n - 1:
        j = a + 1
        while j + 1 < n and supercover_free(blocked_flat, width, path[a, 0], path[a, 1],
                                            path[j + 1, 0], path[j + 1, 1]):
            if _shortcut_costlier(cost, width, path, a, j + 1, prefix, cw):
                break
            j += 1
        out[k] = j
        k += 1
        a = j
    return out[:k]
