"""Two-stage segment collision test: the paper's AABB idea on a grid.

Stage 1 looks at the segment's axis-aligned bounding box: a summed-area
table of the blocked cells gives the number of obstacles inside it in O(1),
and an empty box means the segment is free. Only when the box holds an
obstacle does stage 2 walk the exact supercover of the segment (every cell
the segment between the two cell centres touches, including both cells at
an exact corner crossing), so grazing a wall corner counts as a collision.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np

from . import kernels as K
from .grid import Grid

__all__ = ["SegmentChecker", "summed_area_table"]

Cell = Tuple[int, int]


def summed_area_table(blocked: np.ndarray) -> np.ndarray:
    """``S[y, x]`` = blocked cells in rows < y and columns < x; shape (H+1, W+1)."""
    h, w = blocked.shape
    dtype = np.int32 if h * w < 2**31 else np.int64
    sat = np.zeros((h + 1, w + 1), dtype=dtype)
    np.cumsum(blocked, axis=0, dtype=dtype, out=sat[1:, 1:])
    np.cumsum(sat[1:, 1:], axis=1, dtype=dtype, out=sat[1:, 1:])
    sat.setflags(write=False)
    return sat


class SegmentChecker:
    """Line-of-sight queries between cells of one grid.

    The summed-area table is built once per grid and cached on it, so many
    checkers (threads, requests) over the same map share it.

    Parameters
    ----------
    grid : Grid

    Attributes
    ----------
    stage1_hits, stage2_calls : int
        How many queries stage 1 answered alone, and how many needed the walk.
    """

    def __init__(self, grid: Grid):
        self.grid = grid
        self.sat = grid.cached("summed_area_table", lambda: summed_area_table(grid.blocked))
        self._blocked_flat = grid.blocked_flat
        self.stage1_hits = 0
        self.stage2_calls = 0

    def box_count(self, a: Cell, b: Cell) -> int:
        """Obstacles inside the inclusive box spanned by cells ``a`` and ``b``."""
        x0, x1 = sorted((int(a[0]), int(b[0])))
        y0, y1 = sorted((int(a[1]), int(b[1])))
        s = self.sat
        return int(s[y1 + 1, x1 + 1] - s[y0, x1 + 1] - s[y1 + 1, x0] + s[y0, x0])

    def segment_free(self, a: Cell, b: Cell) -> bool:
        """True when the straight segment between the centres of ``a`` and ``b`` touches no obstacle.

        Raises
        ------
        OutOfBoundsError
            When an end point is off the map.
        """
        ax, ay = self.grid.check_cell(a[0], a[1], "segment start")
        bx, by = self.grid.check_cell(b[0], b[1], "segment end")
        if self.box_count((ax, ay), (bx, by)) == 0:
            self.stage1_hits += 1
            return True
        self.stage2_calls += 1
        return bool(K.supercover_free(self._blocked_flat, self.grid.width, ax, ay, bx, by))

    def path_free(self, points) -> bool:
        """True when every consecutive segment of ``points`` is free."""
        pts = [tuple(p) for p in points]
        return all(self.segment_free(p, q) for p, q in zip(pts, pts[1:]))
