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
