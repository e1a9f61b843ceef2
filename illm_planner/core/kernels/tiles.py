"""Node storage of the guided search: 16 x 16 tiles allocated as the search reaches them.

The search keeps g, parent and state in tiles of cells taken from a pool
the first time it touches a tile; ``tiles`` maps each tile of the map to
its pool index (-1: never touched). Memory then follows the area the search
explored, not the map (a guided search on a 4000^2 map touches a few hundred
tiles of 62,500), and no time goes to page faults in map-sized arrays;
inside a tile, neighbours stay neighbours in memory, which a hash table
would lose. Cell (x, y) lives at slot
``tiles[tile] << 8 | (y & 15) << 4 | (x & 15)``. Also here: tracing a path
back along parent move codes, tiled or dense.
"""

import numpy as np

from .common import DX, DY, ST_TILES
from .jit import inline, kernel

TILE_BITS = 4
TILE_SIZE = 1 << TILE_BITS
TILE_CELLS = TILE_SIZE * TILE_SIZE
TILE_MASK = TILE_SIZE - 1
# One expansion touches a 3 x 3 block of cells: at most 4 tiles.
TILES_PER_EXPANSION = 4


@inline
def _tile_index(width, x, y):
    """Index in ``tiles`` of the tile holding cell (x, y)."""
    return (y >> TILE_BITS) * ((width + TILE_MASK) >> TILE_BITS) + (x >> TILE_BITS)


@inline
def _slot_in(t, x, y):
    """Slot of cell (x, y) in pool tile ``t``."""
    return (t << (2 * TILE_BITS)) | ((y & TILE_MASK) << TILE_BITS) | (x & TILE_MASK)


@inline
def _slot(tiles, width, x, y):
    """Storage slot of cell (x, y), or -1 when its tile was never touched (state 0)."""
    t = tiles[_tile_index(width, x, y)]
    if t < 0:
        return -1
    return _slot_in(t, x, y)


@inline
def _state(state, tiles, width, x, y):
    sl = _slot(tiles, width, x, y)
    return 0 if sl < 0 else state[sl]


@inline
def _new_slot(tiles, width, x, y, st):
    """Slot of (x, y), allocating its tile from the pool (the caller made room)."""
    i = _tile_index(width, x, y)
    t = tiles[i]
    if t < 0:
        t = st[ST_TILES]
        tiles[i] = t
        st[ST_TILES] = t + 1
    return _slot_in(t, x, y)


@kernel(cache=True)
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


@kernel(cache=True, nogil=True)
def seed_start(tiles, width, gcost, parent, state, st, x, y):
    """Store the start (g = 0, open)."""
    sl = _new_slot(tiles, width, x, y, st)
    gcost[sl] = 0
    parent[sl] = 0
    state[sl] = 1



@kernel(cache=True, nogil=True)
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


@kernel(cache=True)
def _parent_slot(tiles, width, x, y):
    if tiles.shape[0] == 0:
        return y * width + x
    return _slot(tiles, width, x, y)

