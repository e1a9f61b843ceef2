"""OPEN lists: a 4-ary heap of (f, packed key) pairs, and a monotone radix heap.

The 4-ary heap has no decrease-key: stale entries are skipped when popped.
A heap entry is (f, packed): packed = hq << 44 | gen << 32 | cell, with hq the
integer part of the entry's heuristic. Equal f values are popped smallest-h
(deepest) first: on open grids that removes most of the ties octile A*
would otherwise expand. Tie order never affects correctness, so the
quantisation is harmless.

The radix heap (Ahuja et al.) serves searches whose popped f never
decreases (plain A* with a consistent heuristic): integer keys
floor(f * 2**32), a push is O(1) and a pop moves each entry down at most
64 buckets in its life. Distinct costs a + b*sqrt2 on a grid differ by far
more than 2**-32, so the order is that of the exact costs; equal costs
share a key and pop last-in first-out, the heap's deepest-first ties.
"""

import numpy as np

from .jit import inline, kernel

CELL_BITS = 32
GEN_BITS = 12
GEN_MASK = (1 << GEN_BITS) - 1
CELL_MASK = (1 << CELL_BITS) - 1
HQ_MAX = (1 << (63 - CELL_BITS - GEN_BITS)) - 1


@inline
def _pack(cell, gen, h):
    hq = int(h)
    if hq > HQ_MAX:
        hq = HQ_MAX
    return (hq << (CELL_BITS + GEN_BITS)) | ((gen & GEN_MASK) << CELL_BITS) | cell


@kernel(cache=True)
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


@kernel(cache=True)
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


@inline
def _push_n(hf, hp, n, f, packed):
    hf[n] = f
    hp[n] = packed
    _sift_up(n, hf, hp)
    return n + 1


@inline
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

KEY_SCALE = float(2 ** 32)
NBUCKETS = 66


@inline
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


@inline
def _radix_key(f, last):
    k = np.int64(f * KEY_SCALE)
    # Float rounding may put an equal-valued child one unit below the
    # minimum; the radix heap needs keys >= the last popped one.
    return k if k > last else last




@inline
def _radix_bucket(key, last):
    x = key ^ last
    return 0 if x == 0 else _bitlen(x)


@inline
def _radix_pop(rk, rc, rn, heads, last, free):
    """Remove an entry of the smallest key; returns (cell, new last key, new free-list head).

    When bucket 0 is empty, the first non-empty bucket's minimum becomes
    ``last`` and its entries are redistributed (each lands in a lower bucket).
    """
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
            bb = _radix_bucket(rk[e], last)
            rn[e] = heads[bb]
            heads[bb] = e
            e = nxt
    e = heads[0]
    heads[0] = rn[e]
    rn[e] = free
    return rc[e], last, e


@inline
def _radix_push(rk, rc, rn, heads, key, cell, last, free, used):
    """Insert (key, cell), reusing a freed pool slot first; returns the new (free, used)."""
    if free >= 0:
        slot = free
        free = rn[slot]
    else:
        slot = used
        used += 1
    rk[slot] = key
    rc[slot] = cell
    bb = _radix_bucket(key, last)
    rn[slot] = heads[bb]
    heads[bb] = slot
    return free, used
