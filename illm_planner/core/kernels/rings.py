"""The nearest cell of a given value, ring by ring: goal tolerance and nearest free cell."""

from .jit import inline, kernel
from .tiles import TILE_MASK, _slot_in, _tile_index

# nearest_ring's resumable state (int64 array of NR_LEN).
NR_BEST = 0        # best cell index so far, -1 none
NR_D2 = 1          # its squared distance
NR_RING = 2        # next Chebyshev ring to scan
NR_SEEN = 3        # cells examined so far
NR_LEN = 4


@inline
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


@inline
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


@kernel(cache=True, nogil=True)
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
