"""OPEN lists: a 4-ary heap of (f, packed key) pairs, a monotone radix heap, and a bucket ring.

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

The bucket ring serves the weighted plain search, whose f values (float
sums of per-cell step costs) are nearly all distinct: there the radix heap
finds bucket 0 empty on most pops and redistributes a bucket each time
(1.2 redistributions and 10 entry moves an expansion on the 1000^2 line
maps, against 0.02 and 4.6 on a binary map). The ring (Dial) holds
:data:`RING` buckets of width ``2**shift`` key units; an entry goes to
bucket ``key >> shift`` modulo the ring, so a push is O(1) and moves no
entry. The bucket being popped is emptied into the *near* heap, a 4-ary
heap of exact keys, and the entries pushed into it meanwhile join that
heap: pops come out in exact key order. The ring never wraps onto a live
bucket because every entry's f lies within twice the longest step above
the current minimum (the heuristic changes by at most one step per move,
both ways: octile and the landmark bounds do), and the shift makes that
span fit (:func:`ring_shift`).
"""

import math

import numpy as np
from numba import types
from numba.extending import overload

from .common import SQRT2, _step_factor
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
def _near_push(sk, sc, n, key, cell):
    """Push (key, cell) on the near heap (4-ary, smallest key on top); returns its new size."""
    pos = n
    while pos > 0:
        parent = (pos - 1) >> 2
        if sk[parent] <= key:
            break
        sk[pos] = sk[parent]
        sc[pos] = sc[parent]
        pos = parent
    sk[pos] = key
    sc[pos] = cell
    return n + 1


@inline
def _near_pop(sk, sc, n):
    """Remove the near heap's smallest key; returns (its cell, new size)."""
    top = sc[0]
    n -= 1
    if n > 0:
        key = sk[n]
        cell = sc[n]
        pos = 0
        while True:
            first = 4 * pos + 1
            if first >= n:
                break
            best = first
            bk = sk[first]
            for c in range(first + 1, min(first + 4, n)):
                if sk[c] < bk:
                    best = c
                    bk = sk[c]
            if key <= bk:
                break
            sk[pos] = bk
            sc[pos] = sc[best]
            pos = best
        sk[pos] = key
        sc[pos] = cell
    return top, n


#: Buckets of the weighted search's ring (a power of two: the index is a mask).
RING = 4096


def ring_shift(cw):
    """The ring's bucket width for costs ``cw``, as a shift of the key (Python or kernels).

    The smallest shift whose RING - 4 buckets span twice the longest step
    (a diagonal into a cell of cost 255, the most a uint8 holds). Keys are
    f * 2**32, so a bucket is ``2**(shift - 32)`` of f wide; the ring then
    covers every f from the current minimum to twice the longest step above
    it, with room for a key's rounding at either end.
    """
    max_step = SQRT2 * _step_factor(cw, 255.0)
    return max(0, 32 + math.ceil(math.log2(2.0 * max_step / (RING - 4))))


_ring_shift = inline(ring_shift)


@inline
def _ring_pop(rk, rc, rn, sk, sc, heads, bucket, free, near):
    """Remove an entry of the smallest key; returns (cell, current bucket, free-list head, near heap size).

    An empty near heap takes the next non-empty bucket's entries whole (their
    pool slots go to the free list).
    """
    if near == 0:
        mask = heads.shape[0] - 1
        bucket += 1
        while heads[bucket & mask] < 0:
            bucket += 1
        b = bucket & mask
        e = heads[b]
        heads[b] = -1
        while e >= 0:
            nxt = rn[e]
            near = _near_push(sk, sc, near, rk[e], rc[e])
            rn[e] = free
            free = e
            e = nxt
    cell, near = _near_pop(sk, sc, near)
    return cell, bucket, free, near


@inline
def _ring_push(rk, rc, rn, sk, sc, heads, key, cell, bucket, free, used, near, shift):
    """Insert (key, cell): into the near heap if it belongs to the current bucket (or, by rounding, below it)."""
    b = key >> shift
    if b <= bucket:
        return free, used, _near_push(sk, sc, near, key, cell)
    free, used = _pool_insert(rk, rc, rn, heads, b & (heads.shape[0] - 1), key, cell, free, used)
    return free, used, near


@inline
def _pool_insert(rk, rc, rn, heads, b, key, cell, free, used):
    """Put (key, cell) at the head of bucket ``b``'s list, in a freed pool slot if any; returns (free, used)."""
    if free >= 0:
        slot = free
        free = rn[slot]
    else:
        slot = used
        used += 1
    rk[slot] = key
    rc[slot] = cell
    rn[slot] = heads[b]
    heads[b] = slot
    return free, used


@inline
def _radix_push(rk, rc, rn, heads, key, cell, last, free, used):
    """Insert (key, cell), reusing a freed pool slot first; returns the new (free, used)."""
    return _pool_insert(rk, rc, rn, heads, _radix_bucket(key, last), key, cell, free, used)


# -- The plain loop's OPEN, chosen by the cost representation (see :mod:`.common`) ---------------
# Binary maps keep the radix heap: their f values tie in large groups, which
# pop from bucket 0 deepest-first. Weighted maps use the ring.

def open_pop(cost, rk, rc, rn, sk, sc, heads, last, free, near):
    """(cell, last, free, near) after removing a smallest entry (kernels only)."""
    raise NotImplementedError("open_pop is compiled into the kernels only")


def open_push(cost, rk, rc, rn, sk, sc, heads, f, cell, last, free, used, near, shift):
    """(free, used, near) after inserting ``cell`` with f value ``f`` (kernels only)."""
    raise NotImplementedError("open_push is compiled into the kernels only")


def open_full(cost, sk, free, used, near, cap):
    """Whether the pool (or the near heap) may lack room for one expansion's eight pushes (kernels only)."""
    raise NotImplementedError("open_full is compiled into the kernels only")


def open_shift(cost, cw):
    """The ring's shift for costs ``cw`` (0 for the radix heap; kernels only)."""
    raise NotImplementedError("open_shift is compiled into the kernels only")


@overload(open_pop, inline="always")
def _open_pop(cost, rk, rc, rn, sk, sc, heads, last, free, near):
    if isinstance(cost, types.NoneType):
        def radix(cost, rk, rc, rn, sk, sc, heads, last, free, near):
            cell, last, free = _radix_pop(rk, rc, rn, heads, last, free)
            return cell, last, free, near
        return radix
    return lambda cost, rk, rc, rn, sk, sc, heads, last, free, near: \
        _ring_pop(rk, rc, rn, sk, sc, heads, last, free, near)


@overload(open_push, inline="always")
def _open_push(cost, rk, rc, rn, sk, sc, heads, f, cell, last, free, used, near, shift):
    if isinstance(cost, types.NoneType):
        def radix(cost, rk, rc, rn, sk, sc, heads, f, cell, last, free, used, near, shift):
            free, used = _radix_push(rk, rc, rn, heads, _radix_key(f, last), cell, last, free, used)
            return free, used, near
        return radix
    return lambda cost, rk, rc, rn, sk, sc, heads, f, cell, last, free, used, near, shift: \
        _ring_push(rk, rc, rn, sk, sc, heads, np.int64(f * KEY_SCALE), cell, last, free, used, near, shift)


@overload(open_full, inline="always")
def _open_full(cost, sk, free, used, near, cap):
    if isinstance(cost, types.NoneType):
        return lambda cost, sk, free, used, near, cap: free < 0 and used + 8 > cap
    return lambda cost, sk, free, used, near, cap: (free < 0 and used + 8 > cap) or near + 8 > sk.shape[0]


def open_start(cost, sk, last, shift):
    """``last`` as the loop resumes: a ring's first run starts at the start's bucket (kernels only).

    The caller marks a fresh ring with ``last`` -1 and its start alone in the near heap.
    """
    raise NotImplementedError("open_start is compiled into the kernels only")


@overload(open_start, inline="always")
def _open_start(cost, sk, last, shift):
    if isinstance(cost, types.NoneType):
        return lambda cost, sk, last, shift: last
    return lambda cost, sk, last, shift: (sk[0] >> shift) if last < 0 else last


@overload(open_shift, inline="always")
def _open_shift(cost, cw):
    if isinstance(cost, types.NoneType):
        return lambda cost, cw: 0
    return lambda cost, cw: _ring_shift(cw)
