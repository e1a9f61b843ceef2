"""time_limit and max_expansions bound the whole plan, the coarse sketch and its retries included (issue 18, 3)."""

import time

import numpy as np
import pytest

from illm_planner.config import PlannerConfig
from illm_planner.core.errors import SearchLimitError
from illm_planner.core.grid import Grid
from illm_planner.core.search import warmup
from illm_planner.guidance.coarse import coarse_waypoints
from illm_planner.guidance.source import Budget
from illm_planner.planner import IllmPlanner


def sealed_goal_map(n: int):
    """An open n x n map whose goal sits in a sealed 5 x 5 pocket near the far corner."""
    b = np.zeros((n, n), dtype=bool)
    gx = gy = n - 20
    b[gy - 3:gy + 4, gx - 3] = b[gy - 3:gy + 4, gx + 3] = True
    b[gy - 3, gx - 3:gx + 4] = b[gy + 3, gx - 3:gx + 4] = True
    return Grid.from_blocked(b), (10, 10), (gx, gy)


@pytest.fixture(scope="module")
def big_sealed():
    warmup()
    return sealed_goal_map(4000)


def test_a_sealed_goal_on_a_big_open_map_fails_within_the_time_limit(big_sealed):
    # Before: the coarse source searched the pooled map without a limit, then the fine one,
    # and only the final search saw time_limit: 6.4 s for time_limit 0.5 on this map.
    grid, start, goal = big_sealed
    planner = IllmPlanner(PlannerConfig(waypoint_source="coarse", time_limit=0.5, smooth=False))
    t0 = time.perf_counter()
    with pytest.raises(SearchLimitError, match=r"time limit of 0.5 s of the whole plan"):
        planner.plan(grid, start, goal)
    assert time.perf_counter() - t0 < 2.0


def test_max_expansions_bounds_the_coarse_sketch_too(big_sealed):
    # Before: max_expansions 1000 let the coarse sketch flood the pooled maps (7.2 s here).
    grid, start, goal = big_sealed
    planner = IllmPlanner(PlannerConfig(waypoint_source="coarse", time_limit=0.0, max_expansions=1000,
                                        smooth=False))
    with pytest.raises(SearchLimitError, match=r"coarse sketch .* stopped at max_expansions=1000 of the whole plan"):
        planner.plan(grid, start, goal)


def test_the_retries_at_finer_factors_share_one_budget():
    # A sealed goal: the sketch fails at factor 2, then 1, each search spending the same budget.
    grid, start, goal = sealed_goal_map(200)
    budget = Budget(max_expansions=0)
    assert coarse_waypoints(grid, start, goal, factor=2, budget=budget) == []
    spent = budget.spent
    assert spent > 200 * 200 * 0.9  # the fine map's flood is among them
    tight = Budget(max_expansions=spent - 1)
    with pytest.raises(SearchLimitError, match=f"max_expansions={spent - 1} of the whole plan"):
        coarse_waypoints(grid, start, goal, factor=2, budget=tight)
    assert tight.spent == spent - 1


def test_a_plan_spends_one_budget_for_sketch_and_search():
    b = np.zeros((200, 200), dtype=bool)
    b[20:190, 100] = True  # a wall, so the sketch has a corner to find
    grid, start, goal = Grid.from_blocked(b), (10, 100), (190, 100)
    cfg = PlannerConfig(waypoint_source="coarse", smooth=False)
    res = IllmPlanner(cfg).plan(grid, start, goal)
    assert res.waypoints_selected
    # Enough for the final search alone is not enough when the sketch spent some first.
    with pytest.raises(SearchLimitError, match=f"stopped at max_expansions={res.expansions} of the whole plan"):
        IllmPlanner(cfg.replace(max_expansions=res.expansions)).plan(grid, start, goal)
    assert IllmPlanner(cfg.replace(max_expansions=10 * res.expansions)).plan(grid, start, goal).length == res.length


def test_the_llm_wait_does_not_spend_the_time_limit():
    # The LLM's wait has its own deadline (llm_timeout); time_limit bounds the searches around it,
    # the route guard's sketch after the answer included.
    from llm_server import LLMServer, Reply, chat_reply

    b = np.zeros((60, 60), dtype=bool)
    b[5:55, 30] = True
    grid, start, goal = Grid.from_blocked(b), (10, 30), (50, 30)
    answer = '{"waypoints": [[29, 3], [31, 3]]}'
    with LLMServer([Reply(body=chat_reply(answer), delay=0.8)]) as server:
        cfg = PlannerConfig(llm_base_url=server.url, time_limit=0.3, smooth=False)
        with IllmPlanner(cfg) as planner:
            res = planner.plan(grid, start, goal)
    assert res.source == "llm" and res.fallback is None and res.llm_ms >= 800
    assert res.route_check is not None and res.route_check.reason is None
