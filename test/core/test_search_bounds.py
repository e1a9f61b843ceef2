"""Goal tolerance costs what the answer needs, not what the radius says (issue 12, item 4).

A goal inside a wall with a tolerance of a million cells used to build
index grids over the whole window (the whole map) before any limit
applied: gigabytes on a large map. The tolerance search now scans one
ring around the goal at a time, so its memory is constant and its work
ends at the nearest answer or the map's edge.
"""

import tracemalloc

import numpy as np
import pytest
from path_checks import assert_grid_path

from illm_planner.core.errors import GoalOccupiedError, SearchLimitError
from illm_planner.core.grid import Grid
from illm_planner.core.search import check_query, plan_path, warmup

N = 1500
HUGE = 1e6


def _peak_bytes(fn):
    warmup()
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.fixture(scope="module")
def walled():
    """A 1500 x 1500 map with a solid 1200 x 1200 block in the middle."""
    b = np.zeros((N, N), dtype=bool)
    b[150:1350, 150:1350] = True
    g = Grid.from_blocked(b)
    g.passable_flat  # noqa: B018 - built once, outside the measured calls
    return g


def test_blocked_goal_with_huge_tolerance_needs_constant_memory(walled):
    target, peak = _peak_bytes(lambda: check_query(walled, (0, 0), (700, 700), HUGE)[2])
    # Nearest free cells to (700, 700) lie 551 cells away on the four sides;
    # the lowest row wins the tie.
    assert target == (700, 149)
    assert peak < 64 * 1024, f"tolerance search allocated {peak} bytes"


def test_unreachable_goal_with_huge_tolerance_needs_little_memory():
    # The start sits in a sealed 20 x 20 pocket; the goal far away is free but unreachable.
    b = np.zeros((N, N), dtype=bool)
    b[0:22, 21] = True
    b[21, 0:22] = True
    g = Grid.from_blocked(b)
    g.passable_flat  # noqa: B018 - built once, outside the measured calls
    res, peak = _peak_bytes(lambda: plan_path(g, (0, 0), (1400, 1400), tolerance=HUGE))
    assert res.goal == (20, 20)          # the pocket cell nearest the goal
    assert_grid_path(b, res.path, 8)
    # Beyond the search's own arrays (plain Opt-A* keeps one entry per map
    # cell), the tolerance step adds nothing proportional to the map.
    extra = peak - res.memory_bytes
    assert extra < 256 * 1024, f"tolerance step allocated {extra} bytes beyond the search"


def test_huge_tolerance_on_a_fully_blocked_map_is_refused_cheaply():
    b = np.ones((N, N), dtype=bool)
    b[0, 0] = False
    g = Grid.from_blocked(b)
    g.passable_flat  # noqa: B018 - built once, outside the measured calls
    # The only free cell is the start itself: the goal's nearest free cell is the start.
    (s, goal, target), peak = _peak_bytes(lambda: check_query(g, (0, 0), (N - 1, N - 1), HUGE))
    assert target == (0, 0)
    assert peak < 64 * 1024
    b[0, 0] = True
    b[N - 1, 0] = False
    g = Grid.from_blocked(b)
    with pytest.raises(GoalOccupiedError, match="tolerance 10 cells"):
        check_query(g, (0, N - 1), (N - 1, N - 1), 10.0)


def test_tolerance_scan_obeys_the_time_limit():
    # A goal whose nearest reachable cell is across the map: the scan after
    # the (tiny) search is cut by the time limit instead of running on.
    b = np.zeros((N, N), dtype=bool)
    b[0:3, 2] = True
    b[2, 0:3] = True
    g = Grid.from_blocked(b)
    # Not a timing assertion: a limit this small has passed by the first look
    # at the clock, which comes long before the scan reaches the pocket.
    with pytest.raises(SearchLimitError, match="tolerance search"):
        plan_path(g, (0, 0), (N - 1, N - 1), tolerance=HUGE, time_limit=1e-9)
