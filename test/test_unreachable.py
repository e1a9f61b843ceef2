"""An unreachable goal is answered from the cached component labels, before any sketch, LLM call or search.

The label test may only ever say "no path" when the search would: checked against
``plan_path`` on random maps for both motion models, unknown cells blocked or
allowed, inflation, tolerance, and labels on a pooled map.
"""

import numpy as np
import pytest
from llm_server import LLMServer, Reply, chat_reply

from illm_planner.config import PlannerConfig
from illm_planner.core.errors import NoPathError, PlanningError
from illm_planner.core.grid import Grid
from illm_planner.core.search import plan_path
from illm_planner.guidance import route_guard
from illm_planner.guidance.route_guard import unreachable
from illm_planner.planner import IllmPlanner


def walled_room(n=80, value=100):
    """An open map with a closed room (walls of ``value``) round the goal cell (60, 60)."""
    v = np.zeros((n, n), dtype=np.int8)
    v[50:71, 50] = v[50:71, 70] = value
    v[50, 50:71] = v[70, 50:71] = value
    return v, (2, 2), (60, 60)


def search_says_no_path(grid, start, goal, **kw) -> bool:
    try:
        plan_path(grid, start, goal, **kw)
    except NoPathError:
        return True
    return False


def test_a_goal_in_another_component_is_no_path_before_any_source_or_search():
    v, start, goal = walled_room()
    # One expansion for the whole plan: before, the coarse sketch used it up and the plan
    # ended in SearchLimitError (with a bigger budget, it flooded the map to say NoPathError).
    planner = IllmPlanner(PlannerConfig(waypoint_source="coarse", max_expansions=1))
    with pytest.raises(NoPathError, match="different connected components") as info:
        planner.plan(Grid(v), start, goal)
    assert info.value.expansions == 0
    # Outside the room the same budget is a search limit, as before.
    with pytest.raises(PlanningError) as other:
        planner.plan(Grid(v), start, (30, 70))
    assert not isinstance(other.value, NoPathError)


def test_the_llm_is_not_asked_for_an_unreachable_goal():
    v, start, goal = walled_room()
    with LLMServer([Reply(body=chat_reply("Generated Path: [[10, 10], [40, 40]]"))]) as server:
        planner = IllmPlanner(PlannerConfig(waypoint_source="llm", llm_base_url=server.url, llm_timeout=10.0))
        with pytest.raises(NoPathError):
            planner.plan(Grid(v), start, goal)
        assert server.requests == []
        planner.close()


@pytest.mark.parametrize("allow_unknown", [False, True])
def test_unknown_walls_separate_only_when_unknown_is_blocked(allow_unknown):
    v, start, goal = walled_room(value=-1)
    grid = Grid(v, allow_unknown=allow_unknown)
    assert unreachable(grid, start, goal) is not allow_unknown
    planner = IllmPlanner(PlannerConfig(waypoint_source="none", allow_unknown=allow_unknown))
    if allow_unknown:
        assert len(planner.plan(grid, start, goal).path) >= 2
    else:
        with pytest.raises(NoPathError):
            planner.plan(grid, start, goal)


def test_a_diagonal_gap_is_no_gap_for_either_motion_model():
    # The wall's two halves touch at a corner: the search never cuts a corner.
    v = np.zeros((20, 20), dtype=np.int8)
    v[:10, 9] = 100
    v[10:, 10] = 100
    grid = Grid(v)
    assert unreachable(grid, (2, 2), (17, 17))
    for connectivity in (8, 4):
        assert search_says_no_path(grid, (2, 2), (17, 17), connectivity=connectivity)


def random_map(rng, n, thick):
    """Scattered obstacles and unknown cells, and three walls (occupied or unknown), some with a door."""
    v = np.where(rng.random((n, n)) < 0.08, 100, 0).astype(np.int8)
    for _ in range(3):
        at, width = int(rng.integers(4, n - 12)), int(rng.integers(1, 6)) + (6 if thick else 0)
        band = (slice(None), slice(at, at + width)) if rng.random() < 0.5 else (slice(at, at + width), slice(None))
        v[band] = int(rng.choice([100, -1]))
        if rng.random() < 0.4:
            d = int(rng.integers(0, n - 4))
            door = (slice(d, d + 3), band[1]) if band[0] == slice(None) else (band[0], slice(d, d + 3))
            v[door] = 0
    v[rng.random((n, n)) < 0.03] = -1
    return v


# Seeds whose maps split somewhere (an even seed blocks unknown cells, an odd one allows them;
# seeds 2, 3, 6, 7, 10, 11, 14 inflate by a cell; from 8 on the labels are pooled by 4).
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5, 6, 7, 8, 10, 11, 12, 14])
def test_the_label_test_agrees_with_the_search(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    allow_unknown, inflation, pooled = bool(seed % 2), (seed // 2) % 2, seed >= 8
    v = random_map(rng, 48, thick=pooled)
    if pooled:  # "another component" on the pooled labels must still be certain
        monkeypatch.setattr(route_guard, "LABEL_EXTENT", 12)
    grid = Grid(v, allow_unknown=allow_unknown, inflation_radius=inflation)
    free = np.argwhere(~grid.blocked)
    said_no = 0
    for _ in range(40):
        (sy, sx), (gy, gx) = free[rng.integers(len(free), size=2)]
        start, goal = (int(sx), int(sy)), (int(gx), int(gy))
        tolerance = float(rng.choice([0.0, 0.0, 2.5]))
        says = unreachable(grid, start, goal, tolerance)
        for connectivity in (8, 4):
            no_path = search_says_no_path(grid, start, goal, connectivity=connectivity, tolerance=tolerance)
            if says:
                assert no_path, (start, goal, tolerance, connectivity)
            elif not pooled and tolerance == 0:
                assert not no_path, (start, goal, connectivity)   # exact on unpooled labels
        said_no += says
    assert said_no > 0
