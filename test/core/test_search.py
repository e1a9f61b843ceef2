"""Opt-A* search core: optimality against Dijkstra, motion model, errors, tolerance, guidance.

No rclpy here. Ground truth is :func:`illm_planner.evaluation.baseline.dijkstra_reference`
(plain-Python Dijkstra with the same motion model) on small seeded maps.
"""

import dataclasses
import math

import numpy as np
import pytest
from path_checks import assert_grid_path, start_queues_at

from illm_planner.core.errors import (
    GoalOccupiedError,
    NoPathError,
    OutOfBoundsError,
    PlanningError,
    SearchLimitError,
    StartOccupiedError,
)
from illm_planner.core.grid import Grid
from illm_planner.core.maps import load_movingai_map, load_scenarios
from illm_planner.core.search import SearchResult, nearest_free_cell, path_length, plan_path
from illm_planner.evaluation.baseline import dijkstra_reference
from illm_planner.evaluation.generate import make_problem, random_lines

S2 = math.sqrt(2.0)
# (connectivity, algorithm) pairs; jump point search exists for 8-connected only.
MODES = [(8, "astar"), (8, "jps"), (4, "astar")]
MODE_IDS = ["8-astar", "8-jps", "4-astar"]


# -- helpers ----------------------------------------------------------------

def blocked_from(rows):
    """'#' blocked, anything else free; row 0 is the first string (y = row, x = column)."""
    return np.array([[c == "#" for c in r] for r in rows], dtype=bool)


def check_path(blocked, res, start, goal, connectivity=8):
    """Every property a returned path must have, whatever the mode."""
    p = res.path
    assert isinstance(res, SearchResult)
    assert tuple(p[0].tolist()) == tuple(start)
    assert tuple(p[-1].tolist()) == tuple(goal) == tuple(res.goal)
    assert len({(int(x), int(y)) for x, y in p}) == len(p), "path repeats a cell"
    steps = assert_grid_path(blocked, p, connectivity)
    assert res.length == pytest.approx(steps, rel=1e-9, abs=1e-12)
    assert path_length(p) == pytest.approx(steps, rel=1e-9, abs=1e-12)


def assert_optimal(length, ref):
    assert math.isfinite(ref)
    assert abs(length - ref) <= 1e-9 * max(1.0, ref), f"length {length!r} != optimal {ref!r}"


def free_cells(blocked):
    """(x, y) tuples of the free cells, row-major."""
    ys, xs = np.nonzero(~blocked)
    return list(zip(xs.tolist(), ys.tolist()))


def pick(rng, cells, k):
    idx = rng.choice(len(cells), size=min(k, len(cells)), replace=False)
    return [cells[i] for i in idx]


def nearest_reachable(dist, goal, radius):
    """Reference for tolerance: reachable cell within Euclidean ``radius``, nearest, ties row then column."""
    gx, gy = goal
    best = None
    h, w = dist.shape
    for y in range(h):
        for x in range(w):
            d2 = (x - gx) ** 2 + (y - gy) ** 2
            if math.isfinite(dist[y, x]) and d2 <= radius * radius:
                key = (d2, y, x)
                if best is None or key < best:
                    best = key
    return None if best is None else (best[2], best[1])


# -- seeded map families ----------------------------------------------------

def random_cells(rng, h, w, density):
    return rng.random((h, w)) < density


def lines_map(rng, n=48, count=30):
    return random_lines(n, int(rng.integers(1 << 30)), count=count).copy()


def rooms_map(rng, h=41, w=49, room=8, door_p=0.8):
    """Rooms of ``room`` cells separated by one-cell walls; each wall piece has a door with prob ``door_p``."""
    b = np.zeros((h, w), dtype=bool)
    b[::room, :] = True
    b[:, ::room] = True
    for y0 in range(0, h, room):          # horizontal walls: a door in each piece
        for x0 in range(0, w - 1, room):
            x1 = min(x0 + room, w)
            if x1 - x0 > 1 and rng.random() < door_p:
                b[y0, int(rng.integers(x0 + 1, x1))] = False
    for x0 in range(0, w, room):          # vertical walls
        for y0 in range(0, h - 1, room):
            y1 = min(y0 + room, h)
            if y1 - y0 > 1 and rng.random() < door_p:
                b[int(rng.integers(y0 + 1, y1)), x0] = False
    return b


def maze_map(rng, k=16, loops=0):
    """Perfect maze (iterative DFS) on k x k rooms -> (2k+1)^2 grid; ``loops`` extra walls knocked down."""
    n = 2 * k + 1
    b = np.ones((n, n), dtype=bool)
    seen = np.zeros((k, k), dtype=bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    b[1, 1] = False
    while stack:
        cx, cy = stack[-1]
        nbrs = [(cx + dx, cy + dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= cx + dx < k and 0 <= cy + dy < k and not seen[cy + dy, cx + dx]]
        if not nbrs:
            stack.pop()
            continue
        nx, ny = nbrs[int(rng.integers(len(nbrs)))]
        seen[ny, nx] = True
        b[2 * ny + 1, 2 * nx + 1] = False
        b[cy + ny + 1, cx + nx + 1] = False
        stack.append((nx, ny))
    interior = [(x, y) for y in range(1, n - 1) for x in range(1, n - 1)
                if b[y, x] and (x % 2) != (y % 2)]
    for x, y in pick(rng, interior, loops):
        b[y, x] = False
    return b


FAMILIES = {
    "cells-0.1": lambda rng: random_cells(rng, 29, 37, 0.1),
    "cells-0.25": lambda rng: random_cells(rng, 29, 37, 0.25),
    "cells-0.35": lambda rng: random_cells(rng, 29, 37, 0.35),
    "cells-0.45": lambda rng: random_cells(rng, 29, 37, 0.45),
    "lines": lines_map,
    "rooms": rooms_map,
    "maze": lambda rng: maze_map(rng, 14),
    "maze-loops": lambda rng: maze_map(rng, 14, loops=40),
}
SEEDS = range(4)


# -- optimality -------------------------------------------------------------

@pytest.mark.parametrize("conn,alg", MODES, ids=MODE_IDS)
@pytest.mark.parametrize("family", list(FAMILIES))
def test_plain_mode_is_optimal(family, conn, alg):
    checked = unreachable = 0
    for seed in SEEDS:
        rng = np.random.default_rng([seed, sum(map(ord, family))])
        blocked = FAMILIES[family](rng)
        cells = free_cells(blocked)
        grid = Grid.from_blocked(blocked)
        for start in pick(rng, cells, 2):
            dist = dijkstra_reference(blocked, start, connectivity=conn)
            reach = [c for c in cells if math.isfinite(dist[c[1], c[0]])]
            # Mostly reachable goals (long searches), some arbitrary ones (NoPathError).
            for goal in pick(rng, reach, 5) + pick(rng, cells, 2):
                ref = dist[goal[1], goal[0]]
                if not math.isfinite(ref):
                    with pytest.raises(NoPathError):
                        plan_path(grid, start, goal, connectivity=conn, algorithm=alg)
                    unreachable += 1
                    continue
                res = plan_path(grid, start, goal, connectivity=conn, algorithm=alg)
                check_path(blocked, res, start, goal, conn)
                assert_optimal(res.length, ref)
                assert res.waypoints_reached == 0
                checked += 1
    # The families must actually exercise long searches, not only trivial ones.
    assert checked >= 20


def test_open_grid_octile_and_manhattan():
    grid = Grid.from_blocked(np.zeros((6, 9), dtype=bool))
    for alg in ("astar", "jps"):
        res = plan_path(grid, (0, 0), (8, 3), algorithm=alg)
        assert res.length == pytest.approx(5 + 3 * S2, rel=1e-12)
        check_path(grid.blocked, res, (0, 0), (8, 3))
    res = plan_path(grid, (0, 0), (8, 3), connectivity=4)
    assert res.length == 11.0
    check_path(grid.blocked, res, (0, 0), (8, 3), 4)


def test_default_algorithm_is_plain_astar_and_auto_matches():
    rng = np.random.default_rng(7)
    blocked = random_cells(rng, 30, 30, 0.3)
    grid = Grid.from_blocked(blocked)
    start, goal = pick(rng, free_cells(blocked), 2)
    dist = dijkstra_reference(blocked, start)
    if not math.isfinite(dist[goal[1], goal[0]]):
        goal = max(free_cells(blocked), key=lambda c: dist[c[1], c[0]] if math.isfinite(dist[c[1], c[0]]) else -1)
    a = plan_path(grid, start, goal)
    b = plan_path(grid, start, goal, algorithm="auto")
    c = plan_path(grid, start, goal, algorithm="astar")
    assert np.array_equal(a.path, b.path) and np.array_equal(a.path, c.path)
    assert a.expansions == b.expansions == c.expansions


# -- motion model: corner cutting ---------------------------------------------

@pytest.mark.parametrize("alg", ["astar", "jps"])
def test_diagonal_needs_both_orthogonal_neighbours_free(alg):
    # (0,0) -> (1,1) diagonally would clip the corner of (1,0) or (0,1).
    for rows, expected in (([".#", ".."], [[0, 0], [0, 1], [1, 1]]),
                           (["..", "#."], [[0, 0], [1, 0], [1, 1]])):
        b = blocked_from(rows)
        g = Grid.from_blocked(b)
        res = plan_path(g, (0, 0), (1, 1), algorithm=alg)
        assert res.path.tolist() == expected
        assert res.length == 2.0
        back = plan_path(g, (1, 1), (0, 0), algorithm=alg)
        assert back.path.tolist() == expected[::-1]


@pytest.mark.parametrize("alg", ["astar", "jps"])
def test_checkerboard_gap_is_closed(alg):
    # Two blocked cells touching at a corner: no way through the gap.
    g = Grid.from_blocked(blocked_from([".#", "#."]))
    with pytest.raises(NoPathError, match=r"\(0, 0\).*\(1, 1\)"):
        plan_path(g, (0, 0), (1, 1), algorithm=alg)
    # A diagonal line of single cells splits a map in two under this motion model.
    b = np.zeros((7, 7), dtype=bool)
    for i in range(7):
        b[i, 6 - i] = True
    g = Grid.from_blocked(b)
    with pytest.raises(NoPathError):
        plan_path(g, (0, 0), (6, 6), algorithm=alg)
    # ... and open one cell of it: the path squeezes through orthogonally.
    b[3, 3] = False
    res = plan_path(Grid.from_blocked(b), (0, 0), (6, 6), algorithm=alg)
    check_path(b, res, (0, 0), (6, 6))
    assert [3, 3] in res.path.tolist()


@pytest.mark.parametrize("alg", ["astar", "jps"])
def test_cell_reachable_only_by_a_corner_cutting_diagonal_is_isolated(alg):
    b = blocked_from([".#...",
                      "#....",
                      "....."])
    g = Grid.from_blocked(b)
    with pytest.raises(NoPathError, match=r"no path from \(0, 0\) to \(4, 2\)"):
        plan_path(g, (0, 0), (4, 2), algorithm=alg)
    with pytest.raises(NoPathError):
        plan_path(g, (4, 2), (0, 0), algorithm=alg)


def test_corner_rule_against_dijkstra_on_dense_diagonal_clutter():
    # Many cells touching only at corners: the rule matters on almost every step.
    rng = np.random.default_rng(3)
    b = np.zeros((24, 24), dtype=bool)
    for _ in range(60):
        x, y = (int(v) for v in rng.integers(0, 23, size=2))
        b[y, x] = b[y + 1, x + 1] = True
    cells = free_cells(b)
    grid = Grid.from_blocked(b)
    for start in pick(rng, cells, 3):
        dist = dijkstra_reference(b, start)
        for goal in pick(rng, cells, 8):
            ref = dist[goal[1], goal[0]]
            for alg in ("astar", "jps"):
                if not math.isfinite(ref):
                    with pytest.raises(NoPathError):
                        plan_path(grid, start, goal, algorithm=alg)
                    continue
                res = plan_path(grid, start, goal, algorithm=alg)
                check_path(b, res, start, goal)
                assert_optimal(res.length, ref)


@pytest.mark.parametrize("conn,alg", MODES, ids=MODE_IDS)
def test_one_row_and_one_column_maps(conn, alg):
    row = Grid.from_blocked(np.zeros((1, 9), dtype=bool))
    res = plan_path(row, (8, 0), (0, 0), connectivity=conn, algorithm=alg)
    assert res.length == 8.0 and len(res.path) == 9
    col = Grid.from_blocked(np.zeros((7, 1), dtype=bool))
    res = plan_path(col, (0, 1), (0, 6), connectivity=conn, algorithm=alg)
    assert res.path.tolist() == [[0, y] for y in range(1, 7)]
    blocked_col = np.zeros((7, 1), dtype=bool)
    blocked_col[3, 0] = True
    with pytest.raises(NoPathError):
        plan_path(Grid.from_blocked(blocked_col), (0, 0), (0, 6), connectivity=conn, algorithm=alg)


def test_numpy_cells_are_accepted_and_results_hold_python_ints():
    g = Grid.from_blocked(np.zeros((6, 6), dtype=bool))
    res = plan_path(g, np.array([0, 0]), (np.int64(5), np.int32(4)),
                    waypoints=np.array([[2, 3], [4, 1]]))
    assert res.goal == (5, 4) and all(type(v) is int for v in res.goal)
    check_path(g.blocked, res, (0, 0), (5, 4))


# -- trivial and unreachable --------------------------------------------------

@pytest.mark.parametrize("conn,alg", MODES, ids=MODE_IDS)
def test_start_equals_goal(conn, alg):
    g = Grid.from_blocked(blocked_from(["...", ".#.", "..."]))
    res = plan_path(g, (2, 1), (2, 1), connectivity=conn, algorithm=alg)
    assert res.path.tolist() == [[2, 1]]
    assert res.path.dtype == np.int32
    assert res.length == 0.0
    assert res.goal == (2, 1)
    guided = plan_path(g, (2, 1), (2, 1), waypoints=[(0, 0)], connectivity=conn)
    assert guided.path.tolist() == [[2, 1]] and guided.length == 0.0


@pytest.mark.parametrize("conn,alg", MODES, ids=MODE_IDS)
def test_unreachable_goal_names_both_cells(conn, alg):
    b = blocked_from(["..#...",
                      "..#...",
                      "..#..."])
    g = Grid.from_blocked(b)
    with pytest.raises(NoPathError, match=r"no path from \(0, 1\) to \(5, 2\)") as exc:
        plan_path(g, (0, 1), (5, 2), connectivity=conn, algorithm=alg)
    assert isinstance(exc.value, PlanningError)


# -- errors -------------------------------------------------------------------

@pytest.fixture
def small():
    return Grid.from_blocked(blocked_from(["....",
                                           ".#..",
                                           "...."]))


@pytest.mark.parametrize("kwargs,exc,msg", [
    (dict(start=(4, 0), goal=(0, 0)), OutOfBoundsError, r"start \(4, 0\) is off the map \(width 4, height 3\)"),
    (dict(start=(0, -1), goal=(0, 0)), OutOfBoundsError, r"start \(0, -1\) is off the map"),
    (dict(start=(0, 0), goal=(0, 3)), OutOfBoundsError, r"goal \(0, 3\) is off the map"),
    (dict(start=(0, 0), goal=(-1, 0)), OutOfBoundsError, r"goal \(-1, 0\) is off the map"),
    (dict(start=(0.5, 0), goal=(0, 0)), OutOfBoundsError, r"start \(0.5, 0\) is not an integer cell"),
    (dict(start=5, goal=(0, 0)), OutOfBoundsError, r"start must be an \(x, y\) cell"),
    (dict(start=(0, 0), goal=(1, 2, 3)), OutOfBoundsError, r"goal must be an \(x, y\) cell"),
    (dict(start=(1, 1), goal=(0, 0)), StartOccupiedError,
     r"start \(1, 1\) is blocked: occupied \(value 100 >= threshold 65\)"),
    (dict(start=(0, 0), goal=(1, 1)), GoalOccupiedError, r"goal \(1, 1\) is blocked: occupied"),
    (dict(start=(0, 0), goal=(3, 2), waypoints=[(1, 0), (9, 9)]), OutOfBoundsError,
     r"waypoint 1 \(9, 9\) is off the map"),
])
def test_bad_endpoints_raise_specific_errors(small, kwargs, exc, msg):
    start, goal = kwargs.pop("start"), kwargs.pop("goal")
    with pytest.raises(exc, match=msg):
        plan_path(small, start, goal, **kwargs)


@pytest.mark.parametrize("kwargs,msg", [
    (dict(connectivity=6), r"connectivity must be 4 or 8, got 6"),
    (dict(top_k=0), r"top_k must be >= 1, got 0"),
    (dict(algorithm="dfs"), r"algorithm must be auto, astar or jps, got 'dfs'"),
    (dict(algorithm="jps", connectivity=4), r"jump point search needs connectivity 8"),
    (dict(guidance="greedy"), r"guidance must be paper or chain, got 'greedy'"),
    (dict(reach=-1), r"reach must be an integer >= 0, got -1"),
    (dict(reach=1.5), r"reach must be an integer >= 0, got 1.5"),
])
def test_bad_parameters_raise_value_error(small, kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        plan_path(small, (0, 0), (3, 2), **kwargs)


def test_out_of_bounds_is_a_value_error(small):
    # InputError derives from ValueError, so generic callers can catch it.
    with pytest.raises(ValueError):
        plan_path(small, (0, 0), (4, 4))


def _walled_map(n=300):
    """Start and goal on either side of a wall open only at the bottom: A* floods the left half."""
    b = np.zeros((n, n), dtype=bool)
    b[: n - 2, n // 2] = True
    return Grid.from_blocked(b), (0, 0), (n - 1, 0)


@pytest.mark.parametrize("alg", ["astar", "jps"])
def test_max_expansions_raises_search_limit(alg):
    g, s, t = _walled_map(120)
    full = plan_path(g, s, t, algorithm=alg)
    assert full.expansions > 3
    with pytest.raises(SearchLimitError, match=r"max_expansions=3"):
        plan_path(g, s, t, max_expansions=3, algorithm=alg)
    # The limit counts expansions, the goal's included: exactly enough succeeds, one fewer stops.
    exact = plan_path(g, s, t, max_expansions=full.expansions, algorithm=alg)
    assert exact.length == full.length and exact.expansions == full.expansions
    with pytest.raises(SearchLimitError, match=rf"max_expansions={full.expansions - 1}\b"):
        plan_path(g, s, t, max_expansions=full.expansions - 1, algorithm=alg)


def test_tiny_time_limit_on_a_big_map_raises_search_limit():
    g, s, t = _walled_map(400)
    with pytest.raises(SearchLimitError, match=r"time limit of 1e-06 s"):
        plan_path(g, s, t, time_limit=1e-6)
    # Generous limit: the search finishes.
    res = plan_path(g, s, t, time_limit=60.0)
    check_path(g.blocked, res, s, t)
    assert res.expansions > 1 << 15  # long enough that the deadline was looked at


def test_goal_blocked_and_no_free_cell_within_tolerance():
    b = np.zeros((9, 9), dtype=bool)
    b[3:6, 3:6] = True
    g = Grid.from_blocked(b)
    with pytest.raises(GoalOccupiedError, match=r"goal \(4, 4\) is blocked.*tolerance 1 cells"):
        plan_path(g, (0, 0), (4, 4), tolerance=1.0)


# -- tolerance ------------------------------------------------------------------

@pytest.mark.parametrize("alg", ["astar", "jps"])
def test_blocked_goal_with_tolerance_goes_to_nearest_free_cell(alg):
    b = np.zeros((11, 11), dtype=bool)
    b[3:8, 3:8] = True              # solid 5x5 block, goal at its centre
    g = Grid.from_blocked(b)
    res = plan_path(g, (0, 0), (5, 5), tolerance=3.0, algorithm=alg)
    # Free cells at distance 3: (5,2), (2,5), (8,5), (5,8); ties go to the lower row.
    assert res.goal == (5, 2)
    check_path(b, res, (0, 0), (5, 2))
    assert_optimal(res.length, dijkstra_reference(b, (0, 0))[2, 5])


def _pocket_map():
    """A free goal (5, 5) in a sealed ring, plus a sealed free pocket (5, 2) nearer than any reachable cell."""
    b = np.zeros((12, 12), dtype=bool)
    b[3:8, 3:8] = True
    b[5, 5] = False                 # enclosed free cell: the goal
    b[1:4, 4:7] = True
    b[2, 5] = False                 # enclosed free cell at distance 3
    return b


@pytest.mark.parametrize("alg", ["astar", "jps"])
def test_free_unreachable_goal_with_tolerance_goes_to_nearest_reachable_cell(alg):
    b = _pocket_map()
    g = Grid.from_blocked(b)
    dist = dijkstra_reference(b, (0, 11))
    expected = nearest_reachable(dist, (5, 5), 3.0)
    assert expected == (2, 5)       # (5, 2) is nearer by row order but sealed
    res = plan_path(g, (0, 11), (5, 5), tolerance=3.0, algorithm=alg)
    assert res.goal == expected
    check_path(b, res, (0, 11), expected)
    assert_optimal(res.length, dist[expected[1], expected[0]])


@pytest.mark.parametrize("alg", ["astar", "jps"])
def test_blocked_goal_whose_nearest_free_cell_is_sealed(alg):
    b = _pocket_map()
    b[5, 5] = True                  # goal blocked now; nearest free cell (5, 2) is sealed
    g = Grid.from_blocked(b)
    dist = dijkstra_reference(b, (0, 11))
    expected = nearest_reachable(dist, (5, 5), 3.0)
    res = plan_path(g, (0, 11), (5, 5), tolerance=3.0, algorithm=alg)
    assert res.goal == expected == (2, 5)
    assert_optimal(res.length, dist[5, 2])


@pytest.mark.parametrize("alg", ["astar", "jps"])
def test_nothing_reachable_within_tolerance_raises_no_path(alg):
    b = _pocket_map()
    g = Grid.from_blocked(b)
    with pytest.raises(NoPathError, match=r"goal \(5, 5\) or any free cell within tolerance 2 cells"):
        plan_path(g, (0, 11), (5, 5), tolerance=2.0, algorithm=alg)


def _euclid_map(goal_blocked):
    """Everything within Chebyshev 2 of (5, 5) blocked except (7, 6): distance sqrt(5)."""
    b = np.zeros((11, 11), dtype=bool)
    b[3:8, 3:8] = True
    b[6, 7] = False
    b[5, 5] = goal_blocked
    return b


@pytest.mark.parametrize("goal_blocked", [False, True], ids=["free-goal", "blocked-goal"])
def test_tolerance_is_a_euclidean_radius(goal_blocked):
    b = _euclid_map(goal_blocked)
    g = Grid.from_blocked(b)
    # Chebyshev distance 2 and Manhattan 3 would both give a different answer than Euclid sqrt(5).
    exc = GoalOccupiedError if goal_blocked else NoPathError
    with pytest.raises(exc):
        plan_path(g, (0, 0), (5, 5), tolerance=2.0)
    with pytest.raises(exc):
        plan_path(g, (0, 0), (5, 5), tolerance=2.23)     # sqrt(5) = 2.236...
    res = plan_path(g, (0, 0), (5, 5), tolerance=2.24)
    assert res.goal == (7, 6)
    check_path(b, res, (0, 0), (7, 6))
    assert_optimal(res.length, dijkstra_reference(b, (0, 0))[6, 7])


def test_tolerance_ignored_when_the_goal_is_reachable():
    b = np.zeros((8, 8), dtype=bool)
    g = Grid.from_blocked(b)
    res = plan_path(g, (0, 0), (6, 6), tolerance=5.0)
    assert res.goal == (6, 6)
    assert res.length == pytest.approx(6 * S2)


@pytest.mark.parametrize("alg", ["astar", "jps"])
def test_tolerance_against_reference_on_random_maps(alg):
    rng = np.random.default_rng(11)
    for _ in range(12):
        b = random_cells(rng, 25, 25, 0.4)
        cells = free_cells(b)
        start = pick(rng, cells, 1)[0]
        dist = dijkstra_reference(b, start)
        gx, gy = (int(v) for v in rng.integers(0, 25, size=2))
        r = float(rng.choice([1.0, 1.5, 2.5, 4.0]))
        expected = nearest_reachable(dist, (gx, gy), r)
        if math.isfinite(dist[gy, gx]):
            expected = (gx, gy)
        if expected is None:
            with pytest.raises((NoPathError, GoalOccupiedError)):
                plan_path(Grid.from_blocked(b), start, (gx, gy), tolerance=r, algorithm=alg)
            continue
        res = plan_path(Grid.from_blocked(b), start, (gx, gy), tolerance=r, algorithm=alg)
        assert res.goal == expected
        check_path(b, res, start, expected)
        assert_optimal(res.length, dist[expected[1], expected[0]])


def test_guided_search_with_tolerance_returns_optimal_path_to_nearest_reachable():
    b = _pocket_map()
    g = Grid.from_blocked(b)
    dist = dijkstra_reference(b, (0, 11))
    res = plan_path(g, (0, 11), (5, 5), tolerance=3.0, waypoints=[(10, 10), (1, 1)])
    assert res.goal == (2, 5)
    check_path(b, res, (0, 11), (2, 5))
    assert_optimal(res.length, dist[5, 2])


def test_nearest_free_cell_orders_by_distance_then_row_then_column():
    b = np.zeros((7, 7), dtype=bool)
    b[3, 3] = True
    g = Grid.from_blocked(b)
    assert nearest_free_cell(g, (3, 3), 1.5) == (3, 2)      # four at distance 1: lowest row
    b[2, 3] = True
    assert nearest_free_cell(Grid.from_blocked(b), (3, 3), 1.5) == (2, 3)   # then lowest column
    b[2:5, 2:5] = True
    g = Grid.from_blocked(b)
    assert nearest_free_cell(g, (3, 3), 1.0) is None
    assert nearest_free_cell(g, (3, 3), 2.0) == (3, 1)
    assert nearest_free_cell(g, (4, 3), 0.5) is None
    assert nearest_free_cell(g, (0, 0), 0.0) == (0, 0)


def test_nearest_free_cell_against_brute_force():
    rng = np.random.default_rng(5)
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(1, 30, size=2))
        b = rng.random((h, w)) < rng.uniform(0.3, 0.99)
        g = Grid.from_blocked(b)
        cx, cy = int(rng.integers(w)), int(rng.integers(h))
        r = float(rng.choice([0.0, 1.0, 2.5, 7.3, 1e9]))
        ys, xs = np.nonzero(~b)
        keys = sorted(((x - cx) ** 2 + (y - cy) ** 2, y, x) for x, y in zip(xs.tolist(), ys.tolist())
                      if (x - cx) ** 2 + (y - cy) ** 2 <= r * r)
        expected = (keys[0][2], keys[0][1]) if keys else None
        assert nearest_free_cell(g, (cx, cy), r) == expected


# -- grid policy: unknown, threshold, inflation ---------------------------------

def test_unknown_cells_blocked_by_default_and_free_with_allow_unknown():
    values = np.zeros((5, 7), dtype=np.int8)
    values[:, 3] = -1               # a wall of unknown cells
    strict = Grid(values)
    with pytest.raises(NoPathError):
        plan_path(strict, (0, 2), (6, 2))
    with pytest.raises(StartOccupiedError, match=r"start \(3, 0\) is blocked: unknown"):
        plan_path(strict, (3, 0), (6, 2))
    with pytest.raises(GoalOccupiedError, match=r"goal \(3, 4\) is blocked: unknown"):
        plan_path(strict, (0, 0), (3, 4))
    lenient = Grid(values, allow_unknown=True)
    res = plan_path(lenient, (0, 2), (6, 2))
    assert res.length == 6.0
    check_path(lenient.blocked, res, (0, 2), (6, 2))


def test_occupied_threshold_decides_what_blocks():
    values = np.zeros((3, 5), dtype=np.int8)
    values[:, 2] = 50
    assert plan_path(Grid(values), (0, 1), (4, 1)).length == 4.0
    with pytest.raises(NoPathError):
        plan_path(Grid(values, occupied_threshold=50), (0, 1), (4, 1))


def test_inflation_keeps_the_path_away_from_walls():
    values = np.zeros((15, 15), dtype=np.int8)
    values[7, 7] = 100
    g = Grid(values, inflation_radius=2)
    res = plan_path(g, (0, 7), (14, 7))
    d2 = (res.path[:, 0] - 7) ** 2 + (res.path[:, 1] - 7) ** 2
    assert d2.min() > 4, "a path cell lies within the inflation radius of the obstacle"
    check_path(g.blocked, res, (0, 7), (14, 7))
    assert_optimal(res.length, dijkstra_reference(g.blocked, (0, 7))[7, 14])
    assert res.length > 14.0        # the straight line is no longer allowed
    # A one-cell gap between two walls closes when inflated.
    values = np.zeros((9, 9), dtype=np.int8)
    values[4, :] = 100
    values[4, 4] = 0
    assert plan_path(Grid(values), (4, 0), (4, 8)).length == 8.0
    with pytest.raises(NoPathError):
        plan_path(Grid(values, inflation_radius=1), (4, 0), (4, 8))


# -- result object --------------------------------------------------------------

def test_search_result_fields():
    b = random_cells(np.random.default_rng(5), 40, 40, 0.2)
    b[0, 0] = b[39, 39] = False
    g = Grid.from_blocked(b)
    dist = dijkstra_reference(b, (0, 0))
    if not math.isfinite(dist[39, 39]):
        pytest.fail("seeded map unexpectedly disconnected; pick another seed")
    for alg in ("astar", "jps"):
        res = plan_path(g, (0, 0), (39, 39), algorithm=alg)
        assert res.expansions >= 1 and res.peak_open >= 1
        assert res.search_time >= 0.0 and res.search_ms == pytest.approx(res.search_time * 1e3)
        # At least a byte of CLOSED state per cell, and not absurdly more.
        assert 40 * 40 <= res.memory_bytes <= 64 * 40 * 40 + (1 << 20)
        assert res.waypoints_reached == 0
        with pytest.raises(dataclasses.FrozenInstanceError):
            res.length = 0.0


@pytest.mark.parametrize("alg", ["astar", "jps"])
def test_heap_growth_keeps_the_search_exact(monkeypatch, alg):
    # White-box: start OPEN at 16 entries so the kernel must hand back
    # HEAP_FULL and resume in a reallocated queue many times over (the radix
    # pool for plain astar, the 4-ary heap for guided search and JPS).
    start_queues_at(monkeypatch, 16)
    rng = np.random.default_rng(21)
    b = random_cells(rng, 40, 40, 0.2)
    b[0, 0] = False
    dist = dijkstra_reference(b, (0, 0))
    far = np.where(np.isfinite(dist), dist, -1.0)
    gy, gx = np.unravel_index(int(np.argmax(far)), far.shape)
    goal = (int(gx), int(gy))
    assert dist[gy, gx] > 40
    res = plan_path(Grid.from_blocked(b), (0, 0), goal, algorithm=alg)
    assert res.peak_open > 16
    check_path(b, res, (0, 0), goal)
    assert_optimal(res.length, dist[gy, gx])
    guided = plan_path(Grid.from_blocked(b), (0, 0), goal, waypoints=[(30, 5), (5, 30)])
    assert guided.peak_open > 16
    check_path(b, guided, (0, 0), goal)


def test_path_length_sums_unit_steps():
    assert path_length([[0, 0]]) == 0.0
    assert path_length(np.zeros((0, 2))) == 0.0
    assert path_length([[0, 0], [1, 1], [2, 1], [2, 2]]) == pytest.approx(2 + S2, rel=1e-12)


def test_path_length_of_longer_steps_is_euclidean():
    # Documented as "each step costing its Euclidean length": a straight step of
    # two cells costs 2, not sqrt(2) (callers use it on sparse waypoint polylines).
    assert path_length([[2, 1], [2, 3]]) == pytest.approx(2.0)
    assert path_length([[0, 0], [2, 0]]) == pytest.approx(2.0)
    assert path_length([[0, 0], [3, 4]]) == pytest.approx(5.0)


# -- guided mode ------------------------------------------------------------------

def _random_guided_cases(seed, n=10):
    rng = np.random.default_rng([seed, 99])
    for _ in range(n):
        b = random_cells(rng, 30, 34, 0.25)
        cells = free_cells(b)
        start = pick(rng, cells, 1)[0]
        dist = dijkstra_reference(b, start)
        reach = [c for c in cells if math.isfinite(dist[c[1], c[0]])]
        if len(reach) < 10:
            continue
        goal = pick(rng, reach, 1)[0]
        wps = pick(rng, reach, int(rng.integers(1, 5)))
        yield b, start, goal, wps, dist[goal[1], goal[0]]


@pytest.mark.parametrize("alg", ["astar"])  # guided search is cell by cell
@pytest.mark.parametrize("top_k,rescore_all", [(1, False), (5, False), (100, False), (1, True)],
                         ids=["top1", "top5", "top100", "rescore-all"])
def test_guided_paths_are_valid_and_not_shorter_than_optimal(alg, top_k, rescore_all):
    count = 0
    for b, start, goal, wps, opt in _random_guided_cases(1):
        res = plan_path(Grid.from_blocked(b), start, goal, waypoints=wps, algorithm=alg,
                        top_k=top_k, rescore_all=rescore_all)
        check_path(b, res, start, goal)
        assert res.length >= opt - 1e-9 * opt
        assert 0 <= res.waypoints_reached <= len(wps)
        count += 1
    assert count >= 8


@pytest.mark.parametrize("alg", ["astar"])  # guided search is cell by cell
def test_chain_guidance_paths_are_valid(alg):
    count = 0
    for b, start, goal, wps, opt in _random_guided_cases(4, n=8):
        for kw in (dict(top_k=1), dict(top_k=100), dict(rescore_all=True), dict(reach=3)):
            res = plan_path(Grid.from_blocked(b), start, goal, waypoints=wps, algorithm=alg,
                            guidance="chain", **kw)
            check_path(b, res, start, goal)
            assert res.length >= opt - 1e-9 * opt
            assert 0 <= res.waypoints_reached <= len(wps)
        count += 1
    assert count >= 6


def test_chain_guidance_with_waypoints_on_an_optimal_path_is_near_optimal():
    # The chain estimate is documented as near-optimal when the waypoints lie
    # near an optimal path: here they lie exactly on one.
    for seed in range(3):
        prob = make_problem("lines", 120, seed)
        g = prob.to_grid()
        opt = plan_path(g, prob.start, prob.goal)
        for step in (10, 30):
            wps = [tuple(int(v) for v in c) for c in opt.path[step:-1:step]]
            res = plan_path(g, prob.start, prob.goal, waypoints=wps, guidance="chain")
            check_path(np.asarray(prob.blocked), res, prob.start, prob.goal)
            assert opt.length - 1e-9 <= res.length <= 1.01 * opt.length
            assert res.waypoints_reached == len(wps)


def test_reach_radius_counts_a_waypoint_approached_within_it():
    # (15, 15) is sealed; the nearest reachable cells are 6 cells away (Chebyshev).
    b = np.zeros((30, 30), dtype=bool)
    b[10:21, 10:21] = True
    b[15, 15] = False
    g = Grid.from_blocked(b)
    for guidance in ("paper", "chain"):
        for reach in (0, 5):
            res = plan_path(g, (0, 29), (29, 0), waypoints=[(15, 15), (25, 25)], reach=reach,
                            guidance=guidance)
            assert res.waypoints_reached == 0, (guidance, reach)
        res = plan_path(g, (0, 29), (29, 0), waypoints=[(15, 15), (25, 25)], reach=6, guidance=guidance)
        assert res.waypoints_reached >= 1, guidance
        check_path(b, res, (0, 29), (29, 0))


def test_guided_4_connected_paths_are_valid():
    for b, start, goal, wps, _ in _random_guided_cases(2, n=6):
        opt = dijkstra_reference(b, start, connectivity=4)[goal[1], goal[0]]
        res = plan_path(Grid.from_blocked(b), start, goal, waypoints=wps, connectivity=4)
        check_path(b, res, start, goal, 4)
        assert res.length >= opt - 1e-9 * opt


@pytest.mark.parametrize("alg", ["astar"])  # guided search is cell by cell
def test_every_reachable_waypoint_is_counted(alg):
    # Open map, three waypoints in order: each becomes the target and is reached.
    g = Grid.from_blocked(np.zeros((20, 30), dtype=bool))
    res = plan_path(g, (0, 0), (29, 19), waypoints=[(5, 15), (15, 2), (25, 17)], algorithm=alg)
    check_path(g.blocked, res, (0, 0), (29, 19))
    assert res.waypoints_reached == 3


def _wall_map():
    """41 x 21, a wall at x = 20 over rows 2..17; optimal route from (0, 9) to (40, 9) goes over the top."""
    b = np.zeros((21, 41), dtype=bool)
    b[2:18, 20] = True
    return b


def _crossing_rows(path, x):
    return sorted({int(y) for px, y in path.tolist() if px == x})


@pytest.mark.parametrize("alg", ["astar"])  # guided search is cell by cell
def test_waypoint_behind_the_wall_makes_the_path_detour(alg):
    b = _wall_map()
    g = Grid.from_blocked(b)
    opt = plan_path(g, (0, 9), (40, 9))
    assert max(_crossing_rows(opt.path, 20)) <= 1          # plain: over the top
    res = plan_path(g, (0, 9), (40, 9), waypoints=[(30, 15)], algorithm=alg)
    check_path(b, res, (0, 9), (40, 9))
    assert min(_crossing_rows(res.path, 20)) >= 18         # guided: round the bottom
    assert res.length > opt.length
    assert res.waypoints_reached == 1


def _two_wall_map():
    """61 x 21 with walls at x = 20 (rows 2..17) and x = 40 (rows 3..18); start (0, 9), goal (60, 9)."""
    b = np.zeros((21, 61), dtype=bool)
    b[2:18, 20] = True
    b[3:19, 40] = True
    return b


@pytest.mark.parametrize("alg", ["astar"])  # guided search is cell by cell
@pytest.mark.parametrize("wps,sides", [
    ([(30, 15), (50, 4)], ("bottom", "top")),
    ([(30, 15), (50, 15)], ("bottom", "bottom")),
    ([(30, 4), (50, 4)], ("top", "top")),
])
def test_waypoints_steer_the_path_in_order(alg, wps, sides):
    b = _two_wall_map()
    res = plan_path(Grid.from_blocked(b), (0, 9), (60, 9), waypoints=wps, algorithm=alg)
    check_path(b, res, (0, 9), (60, 9))
    assert res.waypoints_reached == 2
    for x, side in zip((20, 40), sides):
        rows = _crossing_rows(res.path, x)
        assert (max(rows) <= 2) if side == "top" else (min(rows) >= 18), (x, rows, side)


def test_unreachable_waypoint_is_not_counted_and_the_goal_is_still_found():
    # (15, 15) is free but sealed in an 11 x 11 block: no reachable cell lies
    # within 5 cells of it, so no notion of "reaching" it can apply.
    b = np.zeros((30, 30), dtype=bool)
    b[10:21, 10:21] = True
    b[15, 15] = False
    g = Grid.from_blocked(b)
    opt = dijkstra_reference(b, (0, 29))[0, 29]
    for alg in ("astar",):
        res = plan_path(g, (0, 29), (29, 0), waypoints=[(15, 15), (25, 25)], algorithm=alg)
        check_path(b, res, (0, 29), (29, 0))
        assert res.length >= opt - 1e-9
        assert res.waypoints_reached <= 1, alg


@pytest.mark.parametrize("alg", ["astar"])  # guided search is cell by cell
def test_blocked_waypoints_and_the_start_are_skipped(alg):
    b = _two_wall_map()
    g = Grid.from_blocked(b)
    ref = plan_path(g, (0, 9), (60, 9), waypoints=[(30, 15), (50, 4)], algorithm=alg)
    noisy = plan_path(g, (0, 9), (60, 9), waypoints=[(20, 5), (0, 9), (30, 15), (40, 10), (50, 4)],
                      algorithm=alg)
    assert np.array_equal(ref.path, noisy.path)
    assert ref.expansions == noisy.expansions
    assert noisy.waypoints_reached == ref.waypoints_reached == 2
    # Only blocked waypoints: exactly the plain search.
    plain = plan_path(g, (0, 9), (60, 9), algorithm=alg)
    only_blocked = plan_path(g, (0, 9), (60, 9), waypoints=[(20, 5), (40, 10)], algorithm=alg)
    assert np.array_equal(plain.path, only_blocked.path)
    assert plain.expansions == only_blocked.expansions
    assert only_blocked.waypoints_reached == 0


@pytest.mark.parametrize("alg", ["astar"])  # guided search is cell by cell
def test_top_k_covering_open_equals_rescore_all(alg):
    # When k is at least the OPEN size, the delayed update re-scores everything at
    # once, which is what rescore_all does: the searches must be identical.
    for b, start, goal, wps, _ in _random_guided_cases(3, n=8):
        g = Grid.from_blocked(b)
        big = plan_path(g, start, goal, waypoints=wps, top_k=10**9, algorithm=alg)
        full = plan_path(g, start, goal, waypoints=wps, rescore_all=True, algorithm=alg)
        assert big.expansions == full.expansions
        assert np.array_equal(big.path, full.path)


def test_delayed_update_changes_the_search():
    # top_k=1 re-scores one entry at a switch and the rest lazily; on these
    # maps that must change the search somewhere (else top_k is ignored).
    differ = 0
    cases = 0
    for seed in range(3):
        for b, start, goal, wps, opt in _random_guided_cases(10 + seed, n=8):
            g = Grid.from_blocked(b)
            one = plan_path(g, start, goal, waypoints=wps, top_k=1)
            full = plan_path(g, start, goal, waypoints=wps, rescore_all=True)
            for res in (one, full):
                check_path(b, res, start, goal)
                assert res.length >= opt - 1e-9 * opt
            differ += (one.expansions != full.expansions) or not np.array_equal(one.path, full.path)
            cases += 1
    b = _two_wall_map()
    g = Grid.from_blocked(b)
    one = plan_path(g, (0, 9), (60, 9), waypoints=[(50, 4), (30, 15)], top_k=1)
    full = plan_path(g, (0, 9), (60, 9), waypoints=[(50, 4), (30, 15)], rescore_all=True)
    check_path(b, one, (0, 9), (60, 9))
    check_path(b, full, (0, 9), (60, 9))
    differ += one.expansions != full.expansions
    assert cases >= 15
    assert differ >= 1


# -- MovingAI ---------------------------------------------------------------------

def _check_scenarios(map_path, scen_path, step=1, validate_every=25):
    grid = load_movingai_map(map_path)
    scens = load_scenarios(scen_path)[::step]
    assert scens
    for alg in ("astar", "jps"):
        worst = 0.0
        for i, sc in enumerate(scens):
            res = plan_path(grid, sc.start, sc.goal, algorithm=alg)
            worst = max(worst, abs(res.length - sc.optimal))
            if i % validate_every == 0:
                check_path(grid.blocked, res, sc.start, sc.goal)
        assert worst <= 1e-4, f"{alg}: worst |length - optimal| = {worst}"
    return len(scens)


def test_movingai_maze_128_matches_optimal(movingai_dir):
    n = _check_scenarios(movingai_dir / "maze" / "maze-128-128-10.map",
                         movingai_dir / "maze" / "maze-128-128-10-random-1.scen")
    assert n == 1000


def test_movingai_room_64_matches_optimal(movingai_dir):
    n = _check_scenarios(movingai_dir / "room" / "room-64-64-8.map",
                         movingai_dir / "room" / "room-64-64-8-random-1.scen")
    assert n == 1000


def test_movingai_random_512_sample_matches_optimal(movingai_dir):
    n = _check_scenarios(movingai_dir / "random" / "random512-10-0.map",
                         movingai_dir / "random" / "random512-10-0.map.scen", step=10)
    assert n >= 150


def test_jump_point_search_refuses_waypoints():
    # A jump stops only on the target current when it runs: JPS plans plainly.
    g = Grid.from_blocked(np.zeros((6, 6), bool))
    with pytest.raises(ValueError, match="jump point search plans without waypoints"):
        plan_path(g, (0, 0), (5, 5), waypoints=[(2, 3)], algorithm="jps")


@pytest.mark.parametrize("alg", ["astar", "jps"])
def test_nodes_touched_counts_generated_cells(alg):
    # A corridor: every cell is generated once, the start included.
    g = Grid.from_blocked(np.zeros((1, 10), bool))
    res = plan_path(g, (0, 0), (9, 0), algorithm=alg)
    if alg == "astar":
        assert res.nodes_touched == 10 and res.expansions == 10
    else:
        assert res.nodes_touched == 2  # start and the goal, one jump apart
    big = Grid.from_blocked(random_lines(120, 4))
    ends_free = not big.blocked[1, 1] and not big.blocked[118, 118]
    r = plan_path(big, (1, 1), (118, 118), algorithm=alg) if ends_free else None
    if r is not None:
        assert r.expansions <= r.nodes_touched <= 120 * 120


# -- tiled node storage (every astar_run search: guided ones, huge plain maps) --

@pytest.mark.parametrize("shape", [(23, 37), (50, 50), (70, 17)])
@pytest.mark.parametrize("conn", [8, 4])
def test_tiled_heap_search_is_exact_with_a_growing_pool(monkeypatch, shape, conn):
    # White-box: with the radix heap disabled, plain searches run the tiled
    # heap kernel (as they do on maps too large for radix keys), and a pool
    # of one tile makes it hand back TILES_FULL and regrow many times over,
    # on sizes that are not multiples of the 16-cell tile.
    import illm_planner.core.search as search_mod
    monkeypatch.setattr(search_mod, "_RADIX_LIMIT", 0)
    monkeypatch.setattr(search_mod, "_POOL_START_TILES", 1)
    rng = np.random.default_rng(shape[0] * 100 + shape[1] + conn)
    h, w = shape
    b = random_cells(rng, h, w, 0.25)
    cells = free_cells(b)
    for start in pick(rng, cells, 3):
        dist = dijkstra_reference(b, start, connectivity=conn)
        for goal in pick(rng, cells, 6):
            if not math.isfinite(dist[goal[1], goal[0]]):
                with pytest.raises(NoPathError):
                    plan_path(Grid.from_blocked(b), start, goal, connectivity=conn)
                continue
            res = plan_path(Grid.from_blocked(b), start, goal, connectivity=conn)
            check_path(b, res, start, goal, conn)
            assert_optimal(res.length, dist[goal[1], goal[0]])


def test_guided_search_is_the_same_whatever_the_pool_size(monkeypatch):
    import illm_planner.core.search as search_mod
    b = lines_map(np.random.default_rng(5), n=96, count=60)
    g = Grid.from_blocked(b)
    cells = free_cells(b)
    start, goal = cells[0], cells[-1]
    wps = [c for c in cells if c[0] == 60][:1] + [c for c in cells if c[1] == 70][:1]
    big = plan_path(g, start, goal, waypoints=wps)
    monkeypatch.setattr(search_mod, "_POOL_START_TILES", 1)
    small = plan_path(g, start, goal, waypoints=wps)
    check_path(b, small, start, goal)
    assert np.array_equal(small.path, big.path)
    assert (small.expansions, small.nodes_touched) == (big.expansions, big.nodes_touched)


def test_guided_memory_follows_the_explored_area_not_the_map():
    # 2000 x 2000 cells: dense per-cell storage would be >= 20 MB (10 B a
    # cell). A guided search across a 100-cell corner of it stores only the
    # tiles it touched.
    g = Grid.from_blocked(np.zeros((2000, 2000), dtype=bool))
    guided = plan_path(g, (10, 10), (110, 90), waypoints=[(60, 20)])
    assert guided.waypoints_reached == 1
    assert guided.memory_bytes < 1_000_000
    plain = plan_path(g, (10, 10), (110, 90))
    assert plain.length == pytest.approx(80 * S2 + 20, rel=1e-12)
    assert plain.memory_bytes >= 2000 * 2000 * 10
