"""Distance transforms over the map: the exact EDT, Nav2's inflation costs, robot-radius disks.

A free cell's traversal cost v (0..99, uint8) comes from here; what a move
costs for it is :func:`.common.step_factor`.
"""

import math

import numpy as np

from .jit import kernel

EDT_INF = 1e20
EDT_NONE = 2 ** 31 - 1


@kernel(cache=True)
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


@kernel(cache=True)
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


@kernel(cache=True, nogil=True)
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


@kernel(cache=True, nogil=True)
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


@kernel(cache=True, nogil=True)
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

@kernel(cache=True, nogil=True)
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
