"""Paper map families: determinism, obstacle shapes and counts, valid problems."""

import numpy as np
import pytest

from illm_planner.core.errors import InputError
from illm_planner.evaluation.baseline import dijkstra_reference
from illm_planner.evaluation.generate import (
    FAMILIES,
    Problem,
    connected,
    make_problem,
    obstacle_count,
    random_lines,
    reachable_from,
    with_bars,
    with_cross,
)


def test_obstacle_count_formula():
    assert obstacle_count(50) == 3
    assert obstacle_count(450) == 243
    assert obstacle_count(100) == 12
    assert obstacle_count(75) == 7  # 6.75 rounded


def runs(mask_1d):
    """Lengths of the runs of True in a 1-D bool array."""
    padded = np.concatenate([[False], mask_1d, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return (edges[1::2] - edges[::2]).tolist()


def test_single_line_shape():
    for seed in range(20):
        b = random_lines(100, seed, count=1)
        ys, xs = np.nonzero(b)
        assert 10 <= b.sum() <= 50
        # One straight one-cell-wide segment, wholly on the map.
        assert len(set(ys)) == 1 or len(set(xs)) == 1
        line = b[ys[0]] if len(set(ys)) == 1 else b[:, xs[0]]
        assert runs(line) == [int(b.sum())]


def test_lines_count_and_density():
    n = 200
    b = random_lines(n, 3)
    k = obstacle_count(n)  # 48 lines of 10..50 cells; overlaps only remove cells
    assert 10 <= b.sum() <= 50 * k
    assert b.sum() > 10 * k * 0.7
    assert random_lines(n, 3, count=0).sum() == 0
    # More lines, more obstacle cells (same stream prefix is not assumed).
    assert random_lines(n, 3, count=4 * k).sum() > b.sum()


def test_deterministic_and_seed_sensitive():
    for fam in FAMILIES:
        a, b = make_problem(fam, 80, 11), make_problem(fam, 80, 11)
        np.testing.assert_array_equal(a.blocked, b.blocked)
        assert (a.start, a.goal, a.attempt) == (b.start, b.goal, b.attempt)
        c = make_problem(fam, 80, 12)
        assert not np.array_equal(a.blocked, c.blocked)
    np.testing.assert_array_equal(random_lines(60, 5), random_lines(60, 5))
    np.testing.assert_array_equal(with_cross(60, 5), with_cross(60, 5))
    np.testing.assert_array_equal(with_bars(60, 5), with_bars(60, 5))


def test_families_differ():
    n, seed = 100, 4
    maps = [random_lines(n, seed), with_cross(n, seed), with_bars(n, seed)]
    for i in range(3):
        for j in range(i + 1, 3):
            assert not np.array_equal(maps[i], maps[j])


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("n", [50, 120])
def test_problems_valid(family, n):
    for seed in range(4):
        p = make_problem(family, n, seed)
        assert isinstance(p, Problem) and p.family == family and (p.n, p.seed) == (n, seed)
        assert p.blocked.shape == (n, n) and p.blocked.dtype == bool
        assert not p.blocked.flags.writeable
        (sx, sy), (gx, gy) = p.start, p.goal
        assert not p.blocked[sy, sx] and not p.blocked[gy, gx]
        margin = int(0.05 * n + 0.5)
        # Start near a corner, goal near the opposite one.
        for c in (sx, sy):
            assert c <= margin or c >= n - 1 - margin
        assert abs(gx - sx) >= n - 1 - 2 * margin and abs(gy - sy) >= n - 1 - 2 * margin
        # Reachable under the real motion model (independent check by Dijkstra).
        assert np.isfinite(dijkstra_reference(p.blocked, p.start)[gy, gx])
        # Cells around the endpoints are clear.
        for x, y in (p.start, p.goal):
            assert not p.blocked[max(0, y - 2):y + 3, max(0, x - 2):x + 3].any()
        g = p.to_grid()
        assert g.shape == (n, n) and np.array_equal(g.blocked, p.blocked)


def longest_run(line):
    """``(start, stop)`` of the longest run of True cells."""
    padded = np.concatenate([[False], line, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    starts, stops = edges[::2], edges[1::2]
    i = int(np.argmax(stops - starts))
    return int(starts[i]), int(stops[i])


def long_runs(mask, axis, min_len):
    """Positions (row or column index) holding a run of at least ``min_len`` True cells."""
    lines = mask if axis == 0 else mask.T
    return [i for i, line in enumerate(lines) if any(r >= min_len for r in runs(line))]


def test_cross_has_two_long_perpendicular_arms_between_endpoints():
    n = 200  # random lines are at most 50 < 100 = 50 % of n, so long runs are the cross
    for seed in range(3):
        p = make_problem("cross", n, seed)
        rows = long_runs(p.blocked, 0, n // 2)
        cols = long_runs(p.blocked, 1, n // 2)
        assert len(rows) == 1 and len(cols) == 1
        mid = ((p.start[0] + p.goal[0]) // 2, (p.start[1] + p.goal[1]) // 2)
        assert (cols[0], rows[0]) == mid
        for length in (max(runs(p.blocked[rows[0]])), max(runs(p.blocked[:, cols[0]]))):
            assert n // 2 <= length <= int(0.6 * n) + 50  # a random line may extend it


def test_bars_three_parallel_alternating():
    n = 200
    for seed in range(4):
        p = make_problem("bars", n, seed)
        b = p.blocked
        if p.attempt == 0:
            np.testing.assert_array_equal(with_bars(n, seed)[60:140], b[60:140])
        rows, cols = long_runs(b, 0, n // 2), long_runs(b, 1, n // 2)
        assert (len(rows), len(cols)) in ((3, 0), (0, 3))
        vertical = len(cols) == 3
        positions = cols if vertical else rows
        assert positions == [50, 100, 150]  # evenly spaced across
        touches_low = []
        for pos in positions:
            line = b[:, pos] if vertical else b[pos]
            lo, hi = longest_run(line)
            assert n // 2 <= hi - lo <= 0.6 * n + 50  # a random line may extend it
            assert (lo == 0) != (hi == n)  # the bar touches exactly one edge
            touches_low.append(lo == 0)
        assert touches_low[0] == touches_low[2] != touches_low[1]
        # The bar nearest the start touches the edge the start is near.
        start_along = p.start[1] if vertical else p.start[0]
        assert touches_low[0] == (start_along < n / 2)


def test_reachable_from_matches_dijkstra():
    rng = np.random.default_rng(1)
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(1, 14, size=2))
        b = rng.random((h, w)) < rng.uniform(0.1, 0.6)
        free = np.argwhere(~b)
        if not len(free):
            continue
        sy, sx = free[rng.integers(len(free))]
        np.testing.assert_array_equal(reachable_from(b, (sx, sy)),
                                      np.isfinite(dijkstra_reference(b, (sx, sy))))
    # Diagonal touching walls separate, as without corner cutting.
    b = np.array([[False, True], [True, False]])
    assert not connected(b, (0, 0), (1, 1))
    assert connected(np.zeros((3, 3), bool), (0, 0), (2, 2))


@pytest.mark.parametrize("args,msg", [
    (("hills", 50, 0), "unknown map family 'hills'"),
    (("lines", 10, 0), "n must be >= 20"),
    (("lines", 50, -1), "seed must be >= 0"),
    (("lines", 50.5, 0), "n must be an integer"),
])
def test_bad_arguments(args, msg):
    with pytest.raises(InputError, match=msg):
        make_problem(*args)
    with pytest.raises(InputError, match="count must be >= 0"):
        random_lines(50, 0, count=-1)
