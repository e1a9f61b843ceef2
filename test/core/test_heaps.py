"""White-box: the guided search's OPEN heap and its delayed top-k re-scoring (kernels.astar._advance_target).

A search's later pops depend only on which (f, packed) entries the heap
holds, never on where they sit in it (ties are broken by the packed key), so
these tests compare entry multisets against a plain-Python account of what a
target switch must do: pop the smallest entries until ``top_k`` live ones
are found, drop the closed ones among them, and push the live ones back
re-scored for the new target.
"""

import numpy as np
import pytest

from illm_planner.core import kernels as K
from illm_planner.core.kernels import astar, heaps

WIDTH = 16  # one 16 x 16 tile: pool tile 0, slot = y * 16 + x


def _push(hf, hp, n, f, p):
    """A 4-ary heap push in Python, ordered by (f, packed) as the kernels order it."""
    hf[n], hp[n] = f, p
    i = n
    while i > 0:
        parent = (i - 1) >> 2
        if (hf[parent], hp[parent]) <= (hf[i], hp[i]):
            break
        hf[i], hf[parent] = hf[parent], hf[i]
        hp[i], hp[parent] = hp[parent], hp[i]
        i = parent
    return n + 1


def _is_heap(hf, hp, n):
    return all((hf[(i - 1) >> 2], hp[(i - 1) >> 2]) <= (hf[i], hp[i]) for i in range(1, n))


def _entries(hf, hp, n):
    return sorted((float(hf[i]), int(hp[i])) for i in range(n))


def _open_list(rng, size, closed_share):
    """A heap of ``size`` entries on distinct cells, with ties in f, and the cells' g and state."""
    cells = rng.choice(np.arange(2, WIDTH * WIDTH), size=size, replace=False)  # cells 0, 1: waypoints
    state = np.zeros(WIDTH * WIDTH, dtype=np.uint8)
    state[cells] = np.where(rng.random(size) < closed_share, 2, 1)
    gcost = np.zeros(WIDTH * WIDTH, dtype=np.int64)
    gcost[cells] = rng.integers(0, 20, size) + (rng.integers(0, 20, size) << 32)  # packed exact g
    hf = np.zeros(size + 8)
    hp = np.zeros(size + 8, dtype=np.int64)
    n = 0
    for c in cells:
        f = float(rng.integers(30, 40))  # few distinct values: many ties, broken by the packed key
        n = _push(hf, hp, n, f, K._pack.py_func(int(c), 0, float(rng.integers(0, 25))))
    return cells, state, gcost, hf, hp, n


def _switch(state, gcost, hf, hp, n, top_k, rescore_all, tail):
    """Run one target switch (waypoint 0 reached, the target becomes waypoint 1) on copies."""
    hf, hp = hf.copy(), hp.copy()
    st = np.zeros(K.ST_LEN, dtype=np.int64)
    st[K.ST_HEAP] = n
    wps = np.array([0, 1], dtype=np.int64)  # (0, 0) then (1, 0), both unseen
    astar._advance_target(st, wps, 2, np.zeros(1, dtype=np.int32), state, 12 * WIDTH + 15, WIDTH, gcost,
                          hf, hp, top_k, rescore_all, True, tail, 1.1)
    assert st[K.ST_WP] == 1 and st[K.ST_GEN] == 1
    return hf, hp, int(st[K.ST_HEAP])


@pytest.mark.parametrize("guidance", ["paper", "chain"])
@pytest.mark.parametrize("top_k", [1, 3, 17, 59, 60, 1000])
@pytest.mark.parametrize("seed", range(4))
def test_top_k_rescoring_holds_the_entries_the_delayed_update_defines(guidance, top_k, seed):
    rng = np.random.default_rng(seed)
    size = 60
    cells, state, gcost, hf, hp, n = _open_list(rng, size, closed_share=0.3)
    # Chain guidance: exact octile tails from each waypoint through the later ones to the goal.
    tail = np.array([[7, 3], [5, 2], [0, 0]], dtype=np.int64) if guidance == "chain" else \
        np.array([[-1, 0]], dtype=np.int64)
    # What every cell re-scores to: rescore_all re-scores all entries in place.
    af, ap, an = _switch(state, gcost, hf, hp, n, top_k, True, tail)
    assert an == n
    rescored = {int(ap[i]) & heaps.CELL_MASK: (float(af[i]), int(ap[i])) for i in range(an)}
    # The delayed update: pop in (f, packed) order until top_k live entries are out.
    order = _entries(hf, hp, n)
    popped, live = 0, []
    while len(live) < top_k and popped < len(order):
        cell = order[popped][1] & heaps.CELL_MASK
        popped += 1
        if state[cell] != 2:
            live.append(cell)
    expected = sorted(order[popped:] + [rescored[c] for c in live])
    tf, tp, tn = _switch(state, gcost, hf, hp, n, top_k, False, tail)
    assert tn == len(expected)
    assert _is_heap(tf, tp, tn)
    assert _entries(tf, tp, tn) == expected
    # The re-scored entries carry the new generation; the others keep theirs.
    gens = sorted((int(tp[i]) >> heaps.CELL_BITS) & heaps.GEN_MASK for i in range(tn))
    assert gens.count(1) == len(live)
