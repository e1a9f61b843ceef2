"""The properties every grid path the planner returns must have (shared by the test files)."""

import math

import numpy as np


def assert_grid_path(blocked, p, connectivity=8):
    """Assert ``p`` ((N, 2) int32 [x, y]) is on the map, free, connected, no corner cut.

    Returns the sum of its step lengths.
    """
    assert isinstance(p, np.ndarray) and p.dtype == np.int32 and p.ndim == 2 and p.shape[1] == 2
    h, w = blocked.shape
    assert ((p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)).all()
    assert not blocked[p[:, 1], p[:, 0]].any(), "path enters a blocked cell"
    d = np.diff(p.astype(np.int64), axis=0)
    if connectivity == 4:
        assert (np.abs(d).sum(axis=1) == 1).all(), "4-connected path makes a non-unit step"
    else:
        assert (np.abs(d).max(axis=1) == 1).all(), "8-connected path is not connected"
        diag = (d[:, 0] != 0) & (d[:, 1] != 0)
        a, dd = p[:-1][diag].astype(np.int64), d[diag]
        # No corner cutting: both orthogonal cells beside a diagonal step are free.
        assert not blocked[a[:, 1], a[:, 0] + dd[:, 0]].any(), "diagonal step cuts a corner"
        assert not blocked[a[:, 1] + dd[:, 1], a[:, 0]].any(), "diagonal step cuts a corner"
    return math.fsum(math.hypot(int(dx), int(dy)) for dx, dy in d)


def segment_touches_square(a, b, cx, cy):
    """True when segment a-b (cell-centre coordinates) meets the closed unit square of cell (cx, cy)."""
    (x0, y0), (x1, y1) = a, b
    lo_x, hi_x, lo_y, hi_y = cx - 0.5, cx + 0.5, cy - 0.5, cy + 0.5
    t0, t1 = 0.0, 1.0
    for p, q in ((-(x1 - x0), x0 - lo_x), (x1 - x0, hi_x - x0), (-(y1 - y0), y0 - lo_y), (y1 - y0, hi_y - y0)):
        if p == 0:
            if q < 0:
                return False
            continue
        r = q / p
        if p < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1:
            return False
    return True


def assert_polyline_free(blocked, vertices):
    """Every segment of ``vertices`` misses every blocked cell, corners included (independent of the kernels)."""
    ys, xs = np.nonzero(blocked)
    v = np.asarray(vertices, dtype=float)
    for a, b in zip(v[:-1], v[1:]):
        x_lo, x_hi = min(a[0], b[0]) - 1, max(a[0], b[0]) + 1
        y_lo, y_hi = min(a[1], b[1]) - 1, max(a[1], b[1]) + 1
        near = (xs >= x_lo) & (xs <= x_hi) & (ys >= y_lo) & (ys <= y_hi)
        for cx, cy in zip(xs[near], ys[near]):
            assert not segment_touches_square(a, b, cx, cy), f"segment {a}->{b} touches blocked cell {(cx, cy)}"


def start_queues_at(monkeypatch, entries=16):
    """White-box: every search's first OPEN queue holds ``entries``, so it must hand back HEAP_FULL and grow."""
    import illm_planner.core.search as search_mod
    original = search_mod._Search._alloc

    def tiny_first(self, cap):
        return original(self, cap if hasattr(self, "queue") else entries)

    monkeypatch.setattr(search_mod._Search, "_alloc", tiny_first)
