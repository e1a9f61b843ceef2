"""An LLM answer that would make the plan worse is not used (issue 19, item 3)."""

import json

import numpy as np
import pytest
from llm_server import LLMServer, Reply, chat_reply

from illm_planner.config import PlannerConfig
from illm_planner.core.grid import Grid
from illm_planner.evaluation.generate import make_problem
from illm_planner.guidance.route_guard import check_route, free_components, route_length
from illm_planner.planner import IllmPlanner

# SmolLM2-135M's kind of answer on an N=450 map (issue 19): a few fixed points, whatever the query.
JUNK = json.dumps({"waypoints": [[61, 239], [239, 239], [430, 430], [430, 51]]})


def plan_with_reply(reply: str, grid, start, goal, **cfg):
    with LLMServer([Reply(body=chat_reply(reply))]) as server:
        with IllmPlanner(PlannerConfig(llm_base_url=server.url, smooth=False, **cfg)) as planner:
            return planner.plan(grid, start, goal)


@pytest.fixture(scope="module")
def lines450():
    p = make_problem("lines", 450, 1)
    grid = p.to_grid()
    coarse = IllmPlanner(PlannerConfig(waypoint_source="coarse", smooth=False)).plan(grid, p.start, p.goal)
    return grid, tuple(p.start), tuple(p.goal), coarse


def test_a_junk_answer_falls_back_to_coarse_and_is_never_longer(lines450):
    grid, start, goal, coarse = lines450
    res = plan_with_reply(JUNK, grid, start, goal)
    # Before: source llm, 713.7 cells and 19,450 expansions against the coarse plan's 659.2 and 958.
    assert res.source == "coarse" and res.fallback.startswith("LLM answer not used")
    assert "longer than the coarse sketch" in res.fallback and "llm_route_margin 5 %" in res.fallback
    assert res.length <= coarse.length + 1e-9 and res.episode is None
    check = res.route_check
    assert check.reason in res.fallback and check.ratio > 1.05 and check.margin == 0.05
    # Reported with the LLM fields: the CLI's JSON and the node's diagnostics read as_dict().
    llm = json.loads(json.dumps(res.as_dict()))["llm"]
    assert llm["route_check"]["reason"] == check.reason and len(llm["points"]) == 4
    assert check.check_ms < 1000  # milliseconds once the kernel is compiled; generous for a loaded CI


def test_the_guard_is_a_parameter(lines450):
    grid, start, goal, coarse = lines450
    res = plan_with_reply(JUNK, grid, start, goal, llm_route_guard=False)
    assert res.source == "llm" and res.route_check is None and res.length > coarse.length
    # A generous margin lets the same answer through.
    res = plan_with_reply(JUNK, grid, start, goal, llm_route_margin=10.0)
    assert res.source == "llm" and res.route_check.reason is None and res.route_check.ratio > 1.05


def test_a_good_answer_passes(lines450):
    grid, start, goal, coarse = lines450
    # Points on the coarse plan's own path: through them the plan is as short.
    on_path = [list(map(int, coarse.path[i])) for i in (len(coarse.path) // 4, len(coarse.path) // 2)]
    res = plan_with_reply(json.dumps({"waypoints": [list(start)] + on_path + [list(goal)]}), grid, start, goal)
    assert res.source == "llm" and res.fallback is None and res.route_check.ratio <= 1.05
    assert res.length <= coarse.length * 1.05


def test_an_answer_whose_path_is_longer_than_the_coarse_plan_is_not_used(lines450):
    # The coarse sketch's own corners pass the route guard (their octile route is the
    # sketch's), but the paper's search through the two nearest the start makes a path 9 %
    # longer than the coarse plan: before, that was source llm.
    grid, start, goal, coarse = lines450
    corners = coarse.waypoints_selected
    res = plan_with_reply(json.dumps({"waypoints": [list(start)] + [list(c) for c in corners] + [list(goal)]}),
                          grid, start, goal)
    assert res.route_check.reason is None and res.route_check.ratio <= 1.05
    assert res.source == "coarse" and "longer than the coarse plan" in res.fallback, res.fallback
    assert res.length == pytest.approx(coarse.length)


def test_route_length_is_octile():
    assert route_length((0, 0), [(3, 4)], (3, 10)) == pytest.approx(1 + 3 * 2 ** 0.5 + 6)
    assert route_length((0, 0), [], (3, 4), connectivity=4) == 7


def test_components_on_the_pooled_map_never_split_what_is_connected():
    rng = np.random.default_rng(3)
    b = rng.random((300, 2100)) < 0.45  # pooled by 3 to 700 blocks wide
    grid = Grid.from_blocked(b)
    labels, f = free_components(grid)
    assert f == 3 and labels.shape == (100, 700)
    # Every 4-connected pair of free cells lands in one pooled component.
    ys, xs = np.nonzero(~b[:, :-1] & ~b[:, 1:])
    assert (labels[ys // f, xs // f] == labels[ys // f, (xs + 1) // f]).all()
    ys, xs = np.nonzero(~b[:-1, :] & ~b[1:, :])
    assert (labels[ys // f, xs // f] == labels[(ys + 1) // f, xs // f]).all()


def test_a_waypoint_the_start_cannot_reach_is_refused():
    b = np.zeros((40, 40), dtype=bool)
    b[10, 5:16] = b[20, 5:16] = True
    b[10:21, 5] = b[10:21, 15] = True  # a sealed room around (10, 15)
    grid = Grid.from_blocked(b)
    check = check_route(grid, (1, 1), (38, 38), [(10, 15)], [], margin=100.0)
    assert "another connected component" in check.reason
    assert check_route(grid, (1, 1), (38, 38), [(30, 5)], [], margin=100.0).reason is None
