"""White-box: the weighted plain search's OPEN, a bucket ring with a near heap (kernels.heaps).

A plain-Python account of what the search may push: after a pop of key k,
keys in [k, k + span], span twice the longest step (the bound the ring's
width rests on, see :func:`heaps.ring_shift`). The ring must hand every key
back in exact order, over many turns of the ring.
"""

import heapq

import numpy as np
import pytest
from numba import njit

from illm_planner.core import kernels as K
from illm_planner.core.kernels import heaps


@njit
def _drive(keys, pushes, rk, rc, rn, sk, sc, heads, bucket, shift, out):
    """Before pop i push the next ``pushes[i]`` keys (cell = the key's index); record the popped cells."""
    free, used, near, j = -1, 0, 0, 0
    for i in range(pushes.shape[0]):
        for _ in range(pushes[i]):
            free, used, near = heaps._ring_push(rk, rc, rn, sk, sc, heads, keys[j], j, bucket, free, used, near,
                                                shift)
            j += 1
        out[i], bucket, free, near = heaps._ring_pop(rk, rc, rn, sk, sc, heads, bucket, free, near)
    return used


@pytest.mark.parametrize("cost_weight", [0.5, 2.0, 50.0])
@pytest.mark.parametrize("seed", range(3))
def test_the_ring_pops_every_key_in_exact_order_over_many_turns(cost_weight, seed):
    rng = np.random.default_rng(seed)
    cw = K.per_unit(cost_weight)
    shift = K.ring_shift(cw)
    span = 2.0 * K.SQRT2 * K.step_factor(cw, 255.0)
    keys = [int(10.0 * K.KEY_SCALE)]
    pushes, order, ref = [1], [], [keys[0]]
    while ref and len(order) < 20000:
        k = heapq.heappop(ref)
        order.append(k)
        # 0..3 children, some at the popped key itself (a tie), some at the far end of the span.
        m = int(rng.integers(1 if len(ref) < 20 else 0, 4)) if len(ref) < 300 else 0
        for _ in range(m):
            nk = int((k / K.KEY_SCALE + float(rng.choice([0.0, rng.random() * span, span]))) * K.KEY_SCALE)
            keys.append(nk)
            heapq.heappush(ref, nk)
        pushes.append(m)
    assert len(order) == 20000
    pushes = np.array(pushes[:len(order)], dtype=np.int64)
    keys_a = np.array(keys, dtype=np.int64)
    cap = len(keys) + 8
    rk, rc, rn = np.empty(cap, np.int64), np.empty(cap, np.int32), np.empty(cap, np.int32)
    sk, sc = np.empty(cap, np.int64), np.empty(cap, np.int32)
    heads = np.full(heaps.RING, -1, dtype=np.int64)
    out = np.full(len(order), -1, dtype=np.int64)
    used = _drive(keys_a, pushes, rk, rc, rn, sk, sc, heads, keys_a[0] >> shift, shift, out)
    popped = keys_a[out]
    assert popped.tolist() == order            # exact order, ties included (equal keys are equal)
    assert used > 100                          # the ring held entries (its pool), not the near heap alone
    assert (popped[-1] - popped[0]) >> shift > 3 * heaps.RING   # and round it several times
