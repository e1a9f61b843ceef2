"""Plain-Python A* and Dijkstra reference: motion model, optimality, errors."""

import math

import numpy as np
import pytest

from illm_planner.core.errors import GoalOccupiedError, InputError, NoPathError, OutOfBoundsError, StartOccupiedError
from illm_planner.core.grid import Grid
from illm_planner.evaluation.baseline import dijkstra_reference, heapq_astar

S2 = math.sqrt(2)


def grid_from(rows):
    """'#' blocked, '.' free; row 0 is the first string."""
    return np.array([[c == "#" for c in r] for r in rows], dtype=bool)


def path_cost(path):
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path, path[1:]))


def check_path(blocked, path, start, goal, connectivity=8):
    assert path[0] == tuple(start) and path[-1] == tuple(goal)
    for (x0, y0), (x1, y1) in zip(path, path[1:]):
        dx, dy = x1 - x0, y1 - y0
        assert not blocked[y1, x1]
        if connectivity == 4:
            assert abs(dx) + abs(dy) == 1
        else:
            assert max(abs(dx), abs(dy)) == 1
            if dx and dy:  # no corner cutting
                assert not blocked[y0, x1] and not blocked[y1, x0]


def test_open_grid_octile():
    b = np.zeros((5, 8), dtype=bool)
    path, length, exp = heapq_astar(b, (0, 0), (7, 3))
    assert length == pytest.approx(4 + 3 * S2)
    assert path_cost(path) == pytest.approx(length)
    check_path(b, path, (0, 0), (7, 3))
    # The octile heuristic is exact on an empty grid: few expansions.
    assert exp <= 8 * 5


def test_no_corner_cutting():
    b = grid_from([".#",
                   ".."])
    # (0,0) -> (1,1) diagonally would cut the corner of (1,0): must go round.
    path, length, _ = heapq_astar(b, (0, 0), (1, 1))
    assert length == pytest.approx(2.0)
    assert path == [(0, 0), (0, 1), (1, 1)]
    # Two diagonal walls touching at a corner block completely.
    b = grid_from([".#",
                   "#."])
    with pytest.raises(NoPathError, match=r"start \(0, 0\) to goal \(1, 1\)"):
        heapq_astar(b, (0, 0), (1, 1))


def test_four_connected_manhattan():
    b = grid_from(["....",
                   ".##.",
                   "...."])
    path, length, _ = heapq_astar(b, (0, 0), (3, 2), connectivity=4)
    assert length == 5.0
    check_path(b, path, (0, 0), (3, 2), connectivity=4)


def test_grid_accepted_and_trivial_path():
    g = Grid.from_blocked(np.zeros((3, 3), dtype=bool))
    assert heapq_astar(g, (1, 1), (1, 1)) == ([(1, 1)], 0.0, 0)


@pytest.mark.parametrize("start,goal,exc,msg", [
    ((5, 0), (0, 0), OutOfBoundsError, r"start \(5, 0\) is off the map"),
    ((0, 0), (0, -1), OutOfBoundsError, r"goal \(0, -1\) is off the map"),
    ((1, 1), (0, 0), StartOccupiedError, r"start \(1, 1\) is blocked"),
    ((0, 0), (1, 1), GoalOccupiedError, r"goal \(1, 1\) is blocked"),
    ((0.5, 0), (0, 0), OutOfBoundsError, "not an integer cell"),
])
def test_errors(start, goal, exc, msg):
    b = grid_from(["...", ".#.", "..."])
    with pytest.raises(exc, match=msg):
        heapq_astar(b, start, goal)


def test_bad_arguments():
    with pytest.raises(InputError, match="connectivity must be 4 or 8"):
        heapq_astar(np.zeros((2, 2), bool), (0, 0), (1, 1), connectivity=6)
    with pytest.raises(InputError, match="2-D"):
        dijkstra_reference(np.zeros(4, bool), (0, 0))


def test_dijkstra_small_known():
    b = grid_from(["...",
                   ".#.",
                   "..."])
    d = dijkstra_reference(b, (0, 0))
    assert d[0, 0] == 0 and math.isinf(d[1, 1])
    assert d[2, 2] == pytest.approx(4.0)  # corner of the block may not be cut
    assert d[0, 2] == pytest.approx(2.0)
    d4 = dijkstra_reference(b, (0, 0), connectivity=4)
    assert d4[2, 2] == 4.0 and d4[2, 1] == 3.0
    walled = grid_from([".#.", "##.", "..."])
    assert math.isinf(dijkstra_reference(walled, (0, 0))[2, 2])


@pytest.mark.parametrize("connectivity", [8, 4])
def test_astar_matches_dijkstra_on_random_grids(connectivity):
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(60):
        h, w = (int(v) for v in rng.integers(2, 16, size=2))
        b = rng.random((h, w)) < rng.uniform(0.0, 0.45)
        free = np.argwhere(~b)
        if len(free) < 2:
            continue
        sy, sx = free[rng.integers(len(free))]
        d = dijkstra_reference(b, (sx, sy), connectivity)
        for gy, gx in free[rng.integers(len(free), size=4)]:
            if math.isinf(d[gy, gx]):
                with pytest.raises(NoPathError):
                    heapq_astar(b, (sx, sy), (gx, gy), connectivity)
                continue
            path, length, _ = heapq_astar(b, (sx, sy), (gx, gy), connectivity)
            assert length == pytest.approx(d[gy, gx], abs=1e-9)
            assert path_cost(path) == pytest.approx(length, abs=1e-9)
            check_path(b, path, (sx, sy), (gx, gy), connectivity)
            checked += 1
    assert checked > 100


def test_movingai_room_optimal_lengths(movingai_dir):
    from illm_planner.core.maps import load_map, load_scenarios
    g = load_map(movingai_dir / "room" / "room-64-64-8.map")
    scen = load_scenarios(movingai_dir / "room" / "room-64-64-8-random-1.scen")[:20]
    assert len(scen) == 20
    for s in scen:
        path, length, _ = heapq_astar(g.blocked, s.start, s.goal)
        assert abs(length - s.optimal) < 1e-4, (s, length)
        check_path(g.blocked, path, s.start, s.goal)
