"""The line-of-sight test smoothing and the coarse sketch use (the compiled supercover walk),
against an exact reference written in plain Python."""

import numpy as np
import pytest

from illm_planner.core import _kernels as K
from illm_planner.core.grid import Grid


class SegmentTest:
    """``segment_free(a, b)``: :func:`K.supercover_free` between the centres of cells ``a`` and ``b``."""

    def __init__(self, grid: Grid):
        self.grid = grid

    def segment_free(self, a, b) -> bool:
        return bool(K.supercover_free(self.grid.blocked_flat, self.grid.width, a[0], a[1], b[0], b[1]))


def supercover_reference(a, b):
    """Cells whose closed square meets the segment between the centres of ``a`` and ``b``.

    Exact integer arithmetic in doubled coordinates (centres are odd, cell
    corners even). A segment meets an axis-aligned square iff their bounding
    boxes overlap and the segment's line does not leave all four corners
    strictly on one side (separating axis test with the three axes).
    """
    p0 = (2 * a[0] + 1, 2 * a[1] + 1)
    p1 = (2 * b[0] + 1, 2 * b[1] + 1)
    dx, dy = p1[0] - p0[0], p1[1] - p0[1]
    cells = set()
    for cy in range(min(a[1], b[1]), max(a[1], b[1]) + 1):
        for cx in range(min(a[0], b[0]), max(a[0], b[0]) + 1):
            sides = [dx * (y - p0[1]) - dy * (x - p0[0])
                     for x in (2 * cx, 2 * cx + 2) for y in (2 * cy, 2 * cy + 2)]
            if not (all(s > 0 for s in sides) or all(s < 0 for s in sides)):
                cells.add((cx, cy))
    return cells


def sampled_cells(a, b, samples=4001):
    """Cells containing densely sampled points of the segment (misses exact corner touches)."""
    t = np.linspace(0.0, 1.0, samples)
    x = a[0] + 0.5 + t * (b[0] - a[0])
    y = a[1] + 0.5 + t * (b[1] - a[1])
    return set(zip(np.floor(x).astype(int).tolist(), np.floor(y).astype(int).tolist()))


def checker_for(rows):
    b = np.array([[c == "#" for c in r] for r in rows], dtype=bool)
    return SegmentTest(Grid.from_blocked(b))


def test_reference_itself_matches_sampling():
    # Sanity of the reference: every sampled cell is in it, and it only adds
    # cells that touch the segment at a single corner point.
    rng = np.random.default_rng(0)
    for _ in range(300):
        a = tuple(int(v) for v in rng.integers(0, 12, size=2))
        b = tuple(int(v) for v in rng.integers(0, 12, size=2))
        ref = supercover_reference(a, b)
        assert sampled_cells(a, b) <= ref
        assert a in ref and b in ref
    assert supercover_reference((0, 0), (2, 2)) == {(0, 0), (1, 0), (0, 1), (1, 1), (2, 1), (1, 2), (2, 2)}


@pytest.mark.parametrize("density", [0.05, 0.15, 0.3])
def test_segment_free_matches_exact_reference_on_random_grids(density):
    rng = np.random.default_rng([1, int(density * 100)])
    mismatches = []
    for _ in range(8):
        h, w = (int(v) for v in rng.integers(8, 26, size=2))
        blocked = rng.random((h, w)) < density
        chk = SegmentTest(Grid.from_blocked(blocked))
        for _ in range(150):
            a = (int(rng.integers(w)), int(rng.integers(h)))
            b = (int(rng.integers(w)), int(rng.integers(h)))
            expected = not any(blocked[y, x] for x, y in supercover_reference(a, b))
            got = chk.segment_free(a, b)
            if got != expected or chk.segment_free(b, a) != expected:
                mismatches.append((a, b, got, expected))
            if any(blocked[y, x] for x, y in sampled_cells(a, b)):
                assert got is False
    assert not mismatches, mismatches[:5]


def test_diagonal_through_corners_collides_with_either_side_cell():
    # (0,0) -> (2,2) runs exactly through the corners at (1,1) and (2,2).
    assert checker_for(["...", "...", "..."]).segment_free((0, 0), (2, 2))
    assert not checker_for([".#.", "...", "..."]).segment_free((0, 0), (2, 2))
    assert not checker_for(["...", "#..", "..."]).segment_free((0, 0), (2, 2))
    assert not checker_for(["...", "..#", "..."]).segment_free((0, 0), (2, 2))
    # Cells the segment does not touch at all do not matter.
    assert checker_for(["..#", "...", "#.."]).segment_free((0, 0), (2, 2))


def test_shallow_segment_grazing_a_corner():
    # Centres (0.5, 0.5) -> (3.5, 1.5), slope 1/3, cross the grid corner (2, 1)
    # exactly: cells (2, 0) and (1, 1) touch the segment at that point only.
    assert supercover_reference((0, 0), (3, 1)) == {(0, 0), (1, 0), (2, 0), (1, 1), (2, 1), (3, 1)}
    assert not checker_for(["..#.", "...."]).segment_free((0, 0), (3, 1))
    assert not checker_for(["....", ".#.."]).segment_free((0, 0), (3, 1))
    assert not checker_for(["....", ".#.."]).segment_free((3, 1), (0, 0))
    assert checker_for(["...#", "#..."]).segment_free((0, 0), (3, 1))
    # Slope 1/2 crosses no corner: (2, 0) is beside the segment but not touched.
    assert checker_for(["..#", "..."]).segment_free((0, 0), (2, 1))
    # Slope 2/3 crosses no corner: (0, 1) is beside the segment but not touched.
    chk = checker_for(["....", "#...", "...."])
    assert chk.segment_free((0, 0), (3, 2))
    assert chk.segment_free((3, 2), (0, 0))


def test_blocked_end_points_and_degenerate_segment():
    chk = checker_for(["#..", "...", "..#"])
    assert not chk.segment_free((0, 0), (2, 1))
    assert not chk.segment_free((1, 0), (2, 2))
    assert chk.segment_free((1, 1), (1, 1))
    assert not chk.segment_free((2, 2), (2, 2))
