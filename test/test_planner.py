"""IllmPlanner: waypoint sources, fallbacks, errors, tolerance, coarse waypoints, incremental learning.

No rclpy. Ground truth for lengths is :func:`illm_planner.evaluation.baseline.dijkstra_reference`
(plain-Python Dijkstra, same motion model). The ``llm`` source talks to a real
HTTP server on 127.0.0.1 (``test/llm_server.py``) scripted per test with the
cases of issue 3 section 8; every case must still give a valid path and say
which source produced the waypoints and why any fallback happened.
"""

import json
import math
import pathlib
import subprocess
import sys
import threading
from contextlib import contextmanager

import numpy as np
import pytest
from llm_server import LLMServer, Reply, chat_reply, free_port
from path_checks import assert_grid_path

from illm_planner.config import ConfigError, PlannerConfig
from illm_planner.core.errors import (
    GoalOccupiedError,
    InputError,
    NoPathError,
    OutOfBoundsError,
    PlanningError,
    StartOccupiedError,
)
from illm_planner.core.grid import Grid
from illm_planner.evaluation.baseline import dijkstra_reference
from illm_planner.evaluation.generate import make_problem
from illm_planner.guidance.coarse import coarse_factor, coarse_waypoints, pooled_blocked
from illm_planner.guidance.llm_client import LLMClient, LLMConfig
from illm_planner.guidance.store import FewShotStore, StoreError
from illm_planner.planner import IllmPlanner, LearnOutcome, PlanResult
from illm_planner.train import coarse_episode

# -- maps -------------------------------------------------------------------

def blocked_from(rows):
    """'#' blocked, anything else free; row 0 is the first string (y = row, x = column)."""
    return np.array([[c == "#" for c in r] for r in rows], dtype=bool)


# 20 x 14. One vertical wall [10, 2, 11] and one horizontal wall [3, 13, 17]:
# the barriers the prompt must show, written down by hand.
WALL = blocked_from([
    "....................",
    "....................",
    "..........#.........",
    "..........#..#####..",
    "..........#.........",
    "..........#.........",
    "..........#.........",
    "..........#.........",
    "..........#.........",
    "..........#.........",
    "..........#.........",
    "..........#.........",
    "....................",
    "....................",
])
WALL_START, WALL_GOAL = (2, 6), (18, 6)
WALL_H = "horizontal_barriers: [[3, 13, 17]]"
WALL_V = "vertical_barriers: [[10, 2, 11]]"


def serpentine():
    """Wall A hangs from the top (column 6, rows 0..10), wall B stands on the bottom
    (column 13, rows 3..13): from (2, 2) to (17, 11) a path must pass below A, then above B."""
    b = np.zeros((14, 20), dtype=bool)
    b[0:11, 6] = True
    b[3:14, 13] = True
    return b


def one_gap():
    """A full-height wall at column 9 with a single free cell at (9, 6): max-pooling closes it."""
    b = np.zeros((14, 20), dtype=bool)
    b[:, 9] = True
    b[6, 9] = False
    return b


def pocket():
    """WALL plus a ring around (15, 10): that free cell is enclosed."""
    b = WALL.copy()
    b[9:12, 14:17] = True
    b[10, 15] = False
    return b


def optimal(blocked, start, goal, connectivity=8):
    return float(dijkstra_reference(blocked, start, connectivity)[goal[1], goal[0]])


def check_result(blocked, res, start, goal=None, connectivity=8):
    """Every property a planner answer must have, whatever the source."""
    assert isinstance(res, PlanResult)
    p = res.path
    assert tuple(p[0].tolist()) == tuple(start)
    assert tuple(p[-1].tolist()) == tuple(res.goal)
    if goal is not None:
        assert tuple(res.goal) == tuple(goal)
    steps = assert_grid_path(blocked, p, connectivity)
    grid_length = res.search.length
    assert grid_length == pytest.approx(steps, rel=1e-9, abs=1e-12)
    # Whatever guided it, no grid path is shorter than the optimum.
    assert grid_length >= optimal(blocked, start, tuple(res.goal), connectivity) - 1e-9
    # smooth (the default): `length` is the taut path's, never longer than the grid path's.
    v = res.vertices.astype(float)
    assert res.length == pytest.approx(float(np.hypot(*np.diff(v, axis=0).T).sum()) if len(v) > 1 else 0.0)
    assert res.length <= grid_length + 1e-9
    if not res.smoothed:
        assert res.length == pytest.approx(steps, rel=1e-9, abs=1e-12)
    assert res.cost == pytest.approx(res.length)  # cost_weight 0
    assert res.source in ("llm", "coarse", "none")
    for wp in res.waypoints_selected:
        assert not blocked[wp[1], wp[0]], f"selected waypoint {wp} is blocked"


def planner(**cfg):
    # The grid path (smooth off) unless a test asks: these tests compare lengths with the optimum.
    return IllmPlanner(PlannerConfig(**{"smooth": False, **cfg}))


# -- source none: optimal ------------------------------------------------------

NONE_CASES = [
    (WALL, WALL_START, WALL_GOAL),
    (WALL, (0, 0), (19, 13)),
    (serpentine(), (2, 2), (17, 11)),
    (one_gap(), (2, 2), (17, 11)),
    (pocket(), (18, 13), (0, 0)),
]


@pytest.mark.parametrize("connectivity", [8, 4])
@pytest.mark.parametrize("case", range(len(NONE_CASES)))
def test_none_is_optimal(case, connectivity):
    blocked, start, goal = NONE_CASES[case]
    res = planner(waypoint_source="none", connectivity=connectivity).plan(
        Grid.from_blocked(blocked), start, goal)
    check_result(blocked, res, start, goal, connectivity)
    assert res.length == pytest.approx(optimal(blocked, start, goal, connectivity), rel=1e-9)
    assert (res.source, res.fallback) == ("none", None)
    assert res.waypoints_raw == res.waypoints_valid == res.waypoints_selected == []
    assert res.dropped == {} and res.llm_ms is None and res.episode is None
    assert res.expansions > 0 and res.search_ms >= 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_none_is_optimal_on_generated_maps(seed):
    prob = make_problem("lines", 40, seed)
    res = planner(waypoint_source="none").plan(prob.to_grid(), prob.start, prob.goal)
    check_result(prob.blocked, res, prob.start, prob.goal)
    assert res.length == pytest.approx(optimal(prob.blocked, prob.start, prob.goal), rel=1e-9)


# -- source coarse ---------------------------------------------------------------

@pytest.mark.parametrize("case", range(len(NONE_CASES)))
def test_coarse_gives_a_valid_guided_path(case):
    blocked, start, goal = NONE_CASES[case]
    res = planner(waypoint_source="coarse").plan(Grid.from_blocked(blocked), start, goal)
    check_result(blocked, res, start, goal)
    assert (res.source, res.fallback) == ("coarse", None)
    # Coarse corners are all trusted: raw, valid and selected are the same list.
    assert res.waypoints_raw == res.waypoints_valid == res.waypoints_selected
    assert len(res.waypoints_selected) >= 1, "every one of these maps needs a turn"
    assert res.llm_ms is None and res.episode is None and res.dropped == {}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_coarse_on_generated_maps(seed):
    prob = make_problem("lines", 60, seed)
    res = planner(waypoint_source="coarse").plan(prob.to_grid(), prob.start, prob.goal)
    check_result(prob.blocked, res, prob.start, prob.goal)
    assert res.source == "coarse"


def test_auto_without_llm_is_coarse():
    cfg = PlannerConfig()
    assert cfg.waypoint_source == "auto" and cfg.llm_base_url == ""
    res = IllmPlanner(cfg).plan(Grid.from_blocked(WALL), WALL_START, WALL_GOAL)
    check_result(WALL, res, WALL_START, WALL_GOAL)
    assert (res.source, res.fallback) == ("coarse", None)


def test_auto_with_llm_url_is_llm():
    with LLMServer([chat_reply(GOOD)]) as server:
        res = planner(llm_base_url=server.url).plan(Grid.from_blocked(WALL), WALL_START, WALL_GOAL)
        assert len(server.requests) == 1
    check_result(WALL, res, WALL_START, WALL_GOAL)
    assert (res.source, res.fallback) == ("llm", None)


def test_auto_with_an_injected_llm_client_is_llm():
    # The planner accepts an LLMClient instead of a URL; "auto" means "llm when
    # an LLM is configured", so the injected client must be used.
    with LLMServer([chat_reply(GOOD)]) as server:
        p = IllmPlanner(PlannerConfig(), llm=LLMClient(LLMConfig(server.url, "m")))
        assert p.has_llm
        res = p.plan(Grid.from_blocked(WALL), WALL_START, WALL_GOAL)
        assert len(server.requests) == 1
    check_result(WALL, res, WALL_START, WALL_GOAL)
    assert res.source == "llm"


def test_source_argument_overrides_config():
    grid = Grid.from_blocked(WALL)
    p = planner(waypoint_source="none")
    assert p.plan(grid, WALL_START, WALL_GOAL, source="coarse").source == "coarse"
    assert p.plan(grid, WALL_START, WALL_GOAL).source == "none"


@pytest.mark.parametrize("fallback_source", ["coarse", "none"])
def test_llm_requested_without_llm_falls_back(fallback_source):
    res = planner(fallback_source=fallback_source).plan(Grid.from_blocked(WALL), WALL_START, WALL_GOAL,
                                                        source="llm")
    check_result(WALL, res, WALL_START, WALL_GOAL)
    assert res.source == fallback_source
    assert "no LLM configured" in res.fallback
    if fallback_source == "none":
        assert res.length == pytest.approx(optimal(WALL, WALL_START, WALL_GOAL), rel=1e-9)


@pytest.mark.parametrize("source", ["bogus", "coarse "])
def test_unknown_source_argument_is_refused(source):
    # A typo must not silently run plain A* and report source "bogus".
    with pytest.raises(InputError, match="source"):
        planner().plan(Grid.from_blocked(WALL), WALL_START, WALL_GOAL, source=source)


def test_source_argument_auto_resolves():
    # "auto" is a valid waypoint_source, so it is a valid override too.
    res = planner(waypoint_source="none").plan(Grid.from_blocked(WALL), WALL_START, WALL_GOAL, source="auto")
    check_result(WALL, res, WALL_START, WALL_GOAL)
    assert res.source == "coarse"


def test_concurrent_plans_agree():
    prob = make_problem("lines", 80, 3)
    grid = prob.to_grid()
    p = planner(waypoint_source="coarse")
    ref = p.plan(grid, prob.start, prob.goal)
    out, errors = [], []

    def work():
        try:
            for _ in range(3):
                out.append(p.plan(grid, prob.start, prob.goal))
        except Exception as exc:  # noqa: BLE001 - reported by the assert below
            errors.append(exc)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not any(t.is_alive() for t in threads) and errors == []
    assert len(out) == 12
    for r in out:
        assert r.path.tolist() == ref.path.tolist() and r.waypoints_selected == ref.waypoints_selected


# -- errors ------------------------------------------------------------------------

ERROR_CASES = [
    ((20, 6), WALL_GOAL, OutOfBoundsError, "start"),
    ((-1, 6), WALL_GOAL, OutOfBoundsError, "start"),
    ((2.5, 6), WALL_GOAL, OutOfBoundsError, "start"),
    (WALL_START, (18, 14), OutOfBoundsError, "goal"),
    (WALL_START, (18, -3), OutOfBoundsError, "goal"),
    ((10, 5), WALL_GOAL, StartOccupiedError, r"start \(10, 5\)"),
    (WALL_START, (10, 5), GoalOccupiedError, r"goal \(10, 5\)"),
    (WALL_START, (15, 10), NoPathError, None),  # pocket map: the goal is enclosed
]


@pytest.mark.parametrize("source", ["none", "coarse"])
@pytest.mark.parametrize("case", range(len(ERROR_CASES)))
def test_start_goal_errors(case, source):
    start, goal, exc, match = ERROR_CASES[case]
    with pytest.raises(exc, match=match):
        planner(waypoint_source=source).plan(Grid.from_blocked(pocket()), start, goal)


@pytest.mark.parametrize("case", range(len(ERROR_CASES) - 1))
def test_bad_endpoints_are_refused_before_asking_the_llm(case):
    start, goal, exc, match = ERROR_CASES[case]
    with LLMServer([chat_reply(GOOD)]) as server:
        with pytest.raises(exc, match=match):
            planner(llm_base_url=server.url).plan(Grid.from_blocked(pocket()), start, goal)
        assert server.requests == [], "a bad query cost an LLM round trip"


def test_no_path_with_llm_waypoints_is_raised_not_hidden():
    with LLMServer([chat_reply("Generated Path: [[2, 6], [12, 10], [15, 10]]")]) as server:
        with pytest.raises(NoPathError):
            planner(llm_base_url=server.url).plan(Grid.from_blocked(pocket()), WALL_START, (15, 10))


def test_goal_blocked_beyond_tolerance():
    b = np.zeros((10, 10), dtype=bool)
    b[3:8, 3:8] = True  # (5, 5) is 3 cells from the nearest free cell
    with pytest.raises(GoalOccupiedError, match="tolerance"):
        planner(waypoint_source="none").plan(Grid.from_blocked(b), (0, 0), (5, 5), tolerance=2.5)


# -- tolerance ---------------------------------------------------------------------

@pytest.mark.parametrize("source", ["none", "coarse"])
def test_tolerance_blocked_goal(source):
    # (10, 7) is on the wall; (9, 7) and (11, 7) are both 1 away, the row/column
    # tie-break picks the smaller column.
    res = planner(waypoint_source=source).plan(Grid.from_blocked(WALL), WALL_START, (10, 7), tolerance=1.5)
    check_result(WALL, res, WALL_START, (9, 7))
    if source == "none":
        assert res.length == pytest.approx(optimal(WALL, WALL_START, (9, 7)), rel=1e-9)


@pytest.mark.parametrize("source", ["none", "coarse", "llm"])
def test_tolerance_unreachable_goal(source):
    # (15, 10) is free but enclosed; the reachable free cells 2 away are (15, 8),
    # (13, 10), (17, 10), (15, 12): the first row wins.
    b = pocket()
    # An answer towards (15, 8), which the tolerance plans to.
    with LLMServer([chat_reply("Generated Path: [[2, 6], [5, 10], [10, 12], [15, 8]]")]) as server:
        p = planner(waypoint_source=source, llm_base_url=server.url if source == "llm" else "",
                    llm_route_guard=False)  # the answer is not what is tested
        res = p.plan(Grid.from_blocked(b), WALL_START, (15, 10), tolerance=2.0)
    check_result(b, res, WALL_START, (15, 8))
    assert res.source == source
    if source == "none":
        assert res.length == pytest.approx(optimal(b, WALL_START, (15, 8)), rel=1e-9)


@pytest.mark.parametrize("goal", [WALL_GOAL, (10, 7)], ids=["free-goal", "blocked-goal"])
@pytest.mark.parametrize("tolerance", [-1.0, float("nan"), float("inf")])
def test_bad_tolerance_is_refused(tolerance, goal):
    # Today -1 and nan are silently taken as 0 and inf crashes with OverflowError
    # (blocked goal); a bad radius is bad input and should say so.
    with pytest.raises(InputError, match="tolerance"):
        planner(waypoint_source="none").plan(Grid.from_blocked(WALL), WALL_START, goal,
                                             tolerance=tolerance)


# -- coarse_waypoints --------------------------------------------------------------

def _assert_waypoint_basics(blocked, wps, start, goal):
    assert all(isinstance(x, int) and isinstance(y, int) for x, y in wps)
    assert all(not blocked[y, x] for x, y in wps), "a coarse waypoint is blocked"
    assert tuple(start) not in wps and tuple(goal) not in wps
    assert len(set(wps)) == len(wps)


@pytest.mark.parametrize("factor", [2, 4])
def test_coarse_waypoints_are_free_and_in_path_order(factor):
    b = serpentine()
    wps = coarse_waypoints(Grid.from_blocked(b), (2, 2), (17, 11), factor=factor)
    _assert_waypoint_basics(b, wps, (2, 2), (17, 11))
    below_a = [i for i, (x, y) in enumerate(wps) if y >= 11 and x <= 9]
    above_b = [i for i, (x, y) in enumerate(wps) if y <= 2 and x >= 10]
    assert below_a and above_b, f"corners around both walls expected, got {wps}"
    assert max(below_a) < min(above_b), f"waypoints out of path order: {wps}"


def test_coarse_waypoints_empty_when_straight_or_disconnected():
    free = np.zeros((10, 12), dtype=bool)
    assert coarse_waypoints(Grid.from_blocked(free), (1, 1), (10, 8)) == []
    cut = free.copy()
    cut[:, 6] = True
    assert coarse_waypoints(Grid.from_blocked(cut), (1, 1), (10, 8)) == []


@pytest.mark.parametrize("factor", [2, 4, 8])
def test_coarse_waypoints_survive_a_passage_the_pooling_closes(factor):
    b = one_gap()
    grid = Grid.from_blocked(b)
    pooled = pooled_blocked(grid, factor)
    assert pooled[:, 9 // factor].all(), "premise: the pooled map has no gap"
    wps = coarse_waypoints(grid, (2, 2), (17, 11), factor=factor)
    _assert_waypoint_basics(b, wps, (2, 2), (17, 11))
    assert (9, 6) in wps, f"the only passage should be a waypoint, got {wps}"
    res = planner(waypoint_source="coarse").plan(grid, (2, 2), (17, 11))
    check_result(b, res, (2, 2), (17, 11))
    assert res.source == "coarse" and (9, 6) in res.waypoints_selected


def test_coarse_factor():
    assert coarse_factor(Grid.from_blocked(np.zeros((14, 20), bool))) == 2
    assert coarse_factor(Grid.from_blocked(np.zeros((4, 3000), bool)), 1024) == 3
    assert coarse_factor(Grid.from_blocked(np.zeros((300, 40), bool)), 100) == 3


# -- source llm against a loopback server -------------------------------------------------

GOOD = "Generated Path: [[2, 6], [5, 10], [10, 12], [15, 10], [18, 6]]"


@contextmanager
def llm_planner(replies, **cfg):
    """A planner whose ``llm_base_url`` is a scripted server; yields (planner, server).

    The route and path guards are off unless ``cfg`` turns them on: these tests are about
    what becomes of a reply (the scripted answers are not better than the coarse plan on
    this small map); test_route_guard.py has the guards' own.
    """
    replies = [r if isinstance(r, Reply) else Reply(body=chat_reply(r)) for r in replies]
    with LLMServer(replies) as server:
        yield IllmPlanner(PlannerConfig(**{"llm_base_url": server.url, "smooth": False, "llm_route_guard": False,
                                           **cfg})), server


def plan_wall(replies, blocked=WALL, **cfg):
    with llm_planner(replies, **cfg) as (p, server):
        res = p.plan(Grid.from_blocked(blocked), WALL_START, WALL_GOAL)
        requests = server.requests
    check_result(blocked, res, WALL_START, WALL_GOAL)
    return res, requests


def assert_prompt_carries_the_map(rec):
    assert rec.method == "POST" and rec.path == "/v1/chat/completions"
    body = rec.json
    assert body is not None, "request body is not JSON"
    roles = [m["role"] for m in body["messages"]]
    assert roles == ["user"]  # the rules travel with the query (gemma's template drops system)
    user = body["messages"][-1]["content"]
    # The query block at the end carries this map's own barriers, start and goal.
    query = user[user.rindex("Input:"):]
    for line in ("start: [2, 6]", "goal: [18, 6]", "map_size: [20, 14]", WALL_H, WALL_V):
        assert line in query, f"{line!r} missing from the prompt's query"
    assert user.rstrip().endswith("Generated Path:")
    assert user.startswith("# Role") and "horizontal_barriers" in user
    return body


def assert_fell_back(res, *needles, source="coarse"):
    assert res.source == source
    assert res.fallback is not None and res.fallback.startswith("LLM failed")
    for n in needles:
        assert n.lower() in res.fallback.lower(), f"{n!r} not in fallback {res.fallback!r}"
    if source == "coarse":
        # The fallback's waypoints are the coarse ones, not leftovers of the LLM.
        expected = coarse_waypoints(Grid.from_blocked(WALL), WALL_START, WALL_GOAL)
        assert res.waypoints_selected == expected
    assert res.episode is None


def test_llm_good_answer():
    res, reqs = plan_wall([GOOD])
    assert (res.source, res.fallback) == ("llm", None)
    assert res.waypoints_raw == [(2, 6), (5, 10), (10, 12), (15, 10), (18, 6)]
    assert res.waypoints_valid == [(5, 10), (10, 12), (15, 10)]
    # Paper's rule: at most select_count (2), the ones nearest the start, in path order.
    assert res.waypoints_selected == [(5, 10), (10, 12)]
    assert res.dropped == {"endpoint": 2}
    assert res.llm_ms is not None and res.llm_ms > 0
    assert res.episode["path"] == [[2, 6], [5, 10], [10, 12], [15, 10], [18, 6]]
    assert res.episode["source"] == "llm"
    assert len(reqs) == 1
    body = assert_prompt_carries_the_map(reqs[0])
    # The answer's room: its 5 points (what the selection can use), not llm_max_tokens' 1024.
    assert body["temperature"] == 0.0 and body["max_tokens"] == res.llm.max_tokens < 1024
    assert res.llm.answer_points == 5


def test_llm_step_is_reported_on_success():
    # A generous margin: the guard's verdict is reported, whatever it is.
    res, reqs = plan_wall(['{"waypoints": [[2, 6], [5, 10], [10, 12], [15, 10], [18, 6]]}'],
                          llm_route_guard=True, llm_route_margin=1.0)
    assert (res.source, res.fallback) == ("llm", None)
    call = res.llm
    assert call.reply == '{"waypoints": [[2, 6], [5, 10], [10, 12], [15, 10], [18, 6]]}'
    assert (call.finish_reason, call.prompt_tokens, call.completion_tokens) == ("stop", 12, 7)
    assert call.examples_used == 0 and call.examples_available == 0
    assert call.points == res.waypoints_raw == [(2, 6), (5, 10), (10, 12), (15, 10), (18, 6)]
    assert call.dropped == {"endpoint": 2} and call.max_tokens == reqs[0].json["max_tokens"]
    llm = json.loads(json.dumps(res.as_dict()))["llm"]
    assert llm["reply"] == call.reply and llm["points"][0] == [2, 6] and llm["route_check"]["reason"] is None


def test_llm_step_is_reported_after_a_fallback():
    # Before: after a fallback waypoints_raw held the coarse points and the LLM's answer was lost.
    answer = "Generated Path: [[2, 6], [5, 30], [10, 40], [18, 6]]"
    res, _ = plan_wall([answer])
    assert_fell_back(res, "none is a usable waypoint")
    assert res.llm.reply == answer and res.llm.finish_reason == "stop"
    assert res.llm.points == [(2, 6), (18, 6)]  # the off-map ones have no cell
    assert res.llm.dropped == {"off_map": 2, "endpoint": 2}
    assert res.waypoints_raw == coarse_waypoints(Grid.from_blocked(WALL), WALL_START, WALL_GOAL)


def test_llm_reply_cut_off_at_length_falls_back():
    res, _ = plan_wall([Reply(body=chat_reply("Generated Path: [[2, 6], [5, 10], [10, 12], [1",
                                              finish_reason="length"))])
    assert_fell_back(res, "cut off", "finish_reason length")
    assert res.llm.finish_reason == "length" and (5, 10) in res.llm.points


def test_llm_without_a_server_reports_no_reply():
    # A fast server's guess: the step may probe it (a slow guess with this short deadline sends nothing).
    res = planner(llm_base_url=f"http://127.0.0.1:{free_port()}/v1", llm_timeout=2.0,
                  llm_prompt_throughput=1e5).plan(
        Grid.from_blocked(WALL), WALL_START, WALL_GOAL)
    assert res.source == "coarse" and res.llm.reply is None and res.llm.points == []
    # The probe that measures a new server found none: no prompt was built for it.
    assert "measuring it failed" in res.fallback and "connection" in res.fallback


def test_llm_context_and_format_reach_the_request():
    res, reqs = plan_wall([GOOD], llm_context_tokens=2048, llm_max_tokens=2000,
                          llm_response_format="json_object_schema")
    body = reqs[0].json
    assert body["max_tokens"] < 2000 and body["max_tokens"] + res.llm.prompt_tokens_counted <= 2048
    assert body["response_format"]["type"] == "json_object"
    assert res.source == "llm"


@pytest.mark.parametrize("selection,count,expected", [
    ("start", 1, [(5, 10)]),
    ("goal", 2, [(10, 12), (15, 10)]),
    ("all", 1, [(5, 10), (10, 12), (15, 10)]),
])
def test_llm_selection_settings(selection, count, expected):
    res, _ = plan_wall([GOOD], selection=selection, select_count=count)
    assert res.source == "llm"
    assert res.waypoints_selected == expected


def test_llm_prose_only():
    res, reqs = plan_wall(["I am sorry, I cannot plan a path on this map."])
    assert_fell_back(res, "no waypoint list")
    # It answered, uselessly: what that answer cost is still reported.
    assert res.llm_ms is not None and res.llm_ms > 0
    assert len(reqs) == 1
    assert_prompt_carries_the_map(reqs[0])


def test_llm_truncated_path_keeps_the_complete_points():
    res, _ = plan_wall(["Generated Path: [[2, 6], [5, 10], [10, 1"])
    assert (res.source, res.fallback) == ("llm", None)
    assert res.waypoints_valid == [(5, 10)]


def test_llm_truncated_path_without_a_point():
    res, _ = plan_wall(["Generated Path: [[2, "])
    assert_fell_back(res)


def test_llm_truncated_json_body():
    res, _ = plan_wall([Reply(body='{"choices": [{"message": {"content": "Generated Path: [[2, 6], [5')])
    assert_fell_back(res, "not JSON")


def test_llm_points_inside_walls_are_snapped():
    res, _ = plan_wall(["Generated Path: [[2, 6], [10, 5], [10, 12], [10, 8], [18, 6]]"])
    assert res.source == "llm"
    # (10, 5) and (10, 8) are on the wall: moved one cell, ties to the smaller column.
    assert res.waypoints_valid == [(9, 5), (10, 12), (9, 8)]
    assert res.dropped == {"endpoint": 2, "snapped": 2}


def test_llm_points_inside_walls_are_dropped_without_snapping():
    res, _ = plan_wall(["Generated Path: [[2, 6], [10, 5], [10, 12], [10, 8], [18, 6]]"], snap_radius=0)
    assert res.source == "llm"
    assert res.waypoints_valid == [(10, 12)]
    assert res.dropped == {"endpoint": 2, "blocked": 2}


def test_llm_only_points_inside_walls():
    res, _ = plan_wall(["Generated Path: [[10, 4], [10, 7], [15, 3]]"], snap_radius=0)
    assert_fell_back(res, "usable")


def test_llm_waypoint_in_an_enclosed_pocket_still_gives_a_path():
    b = pocket()
    res, _ = plan_wall(["Generated Path: [[2, 6], [15, 10], [18, 6]]"], blocked=b, llm_route_guard=False)
    assert res.source == "llm" and res.waypoints_selected == [(15, 10)]


def test_llm_waypoint_in_an_enclosed_pocket_is_not_used_by_the_route_guard():
    # Before: the waypoint the start cannot reach guided the search (source llm).
    res, _ = plan_wall(["Generated Path: [[2, 6], [15, 10], [18, 6]]"], blocked=pocket(), llm_route_guard=True)
    assert res.source == "coarse" and "another connected component" in res.fallback
    assert res.fallback.startswith("LLM answer not used") and res.episode is None
    assert res.route_check.reason in res.fallback and res.llm.points == [(2, 6), (15, 10), (18, 6)]


def test_llm_off_map_points_are_dropped():
    res, _ = plan_wall(["Generated Path: [[2, 6], [500, 300], [-4, 3], [10, 12], [18, 6]]"])
    assert res.source == "llm"
    # Issue 3 section 4: "drop points off the map", counted with the reason.
    assert res.waypoints_valid == [(10, 12)]
    assert res.dropped.get("off_map") == 2


def test_llm_only_off_map_points_fall_back():
    res, _ = plan_wall(["Generated Path: [[-50, -50], [400, 2], [7, 900]]"])
    assert_fell_back(res)


def test_llm_floats_are_rounded():
    res, _ = plan_wall(["Generated Path: [[2.0, 6.0], [5.4, 9.6], [10.5, 12.49], [nan, 3], [18, 6]]"])
    assert res.source == "llm"
    assert res.waypoints_valid == [(5, 10), (11, 12)]


def test_llm_huge_body():
    res, reqs = plan_wall([Reply(body=chat_reply("x" * 1_100_000 + GOOD))])
    assert_fell_back(res, "max_response_bytes")
    assert len(reqs) == 1


def test_llm_big_body_within_the_cap_is_parsed():
    res, _ = plan_wall([Reply(body=chat_reply("thinking... " * 40_000 + GOOD))])
    assert res.source == "llm" and res.waypoints_selected == [(5, 10), (10, 12)]


def test_llm_http_500_every_time():
    res, reqs = plan_wall([Reply(500), Reply(500), Reply(500)])
    assert_fell_back(res, "HTTP 500", "3 attempt")
    assert len(reqs) == 3
    for rec in reqs:
        assert_prompt_carries_the_map(rec)


def test_llm_http_500_then_success():
    res, reqs = plan_wall([Reply(500), GOOD])
    assert (res.source, res.fallback) == ("llm", None)
    assert len(reqs) == 2 and reqs[0].body == reqs[1].body


def test_llm_429_then_success_honours_retry_after():
    res, reqs = plan_wall([Reply(429, headers={"Retry-After": "1"}), GOOD])
    assert (res.source, res.fallback) == ("llm", None)
    assert len(reqs) == 2
    # The client's own first backoff is 0.5 s: a 1 s wait can only be the header's.
    assert res.llm_ms >= 990


def test_llm_429_retry_after_past_the_deadline_falls_back():
    res, reqs = plan_wall([Reply(429, headers={"Retry-After": "5"}), GOOD], llm_timeout=1.0,
                          llm_prompt_throughput=1e5)
    assert_fell_back(res, "429", "5.00 s")
    assert len(reqs) == 1


def test_llm_slower_than_the_timeout():
    res, reqs = plan_wall([Reply(body=chat_reply(GOOD), delay=5.0)], llm_timeout=2.0, llm_prompt_throughput=1e5)
    # llm_timeout is the one deadline of the whole LLM step.
    assert_fell_back(res, "deadline")
    assert len(reqs) == 1


def test_llm_closed_port():
    p = planner(llm_base_url=f"http://127.0.0.1:{free_port()}/v1", llm_timeout=0.5, llm_prompt_throughput=1e5)
    res = p.plan(Grid.from_blocked(WALL), WALL_START, WALL_GOAL)
    check_result(WALL, res, WALL_START, WALL_GOAL)
    assert_fell_back(res, "connection")
    assert res.llm_ms is None   # no answer came


def test_llm_failure_with_fallback_none_is_optimal():
    res, _ = plan_wall(["no list here"], fallback_source="none")
    assert_fell_back(res, source="none")
    assert res.length == pytest.approx(optimal(WALL, WALL_START, WALL_GOAL), rel=1e-9)


def test_llm_model_and_prompt_scale():
    # A 60-wide map with prompt_max_extent 30 is shown at scale 2: the
    # prompt's size and barriers are in pooled cells, the answer is mapped back.
    b = np.zeros((20, 60), dtype=bool)
    b[0:16, 30] = True
    with llm_planner(["Generated Path: [[1, 2], [15, 9], [28, 2]]"], prompt_max_extent=30,
                     llm_model="my-model") as (p, server):
        res = p.plan(Grid.from_blocked(b), (2, 4), (57, 4))
        body = server.requests[0].json
    check_result(b, res, (2, 4), (57, 4))
    assert body["model"] == "my-model"
    user = body["messages"][-1]["content"]
    assert "map_size: [30, 10]" in user and "vertical_barriers: [[15, 0, 7]]" in user
    assert "start: [1, 2]" in user and "goal: [28, 2]" in user
    # Prompt cell [15, 9] is fine block x 30..31, y 18..19: its centre cell is (30, 18).
    assert res.source == "llm" and res.waypoints_valid[0] == (30, 18)


# -- close(): the per-thread LLM sessions ---------------------------------------------

WAIT = 30.0  # bound of every wait below (2 shared cores)


def open_connections(server, n):
    """True once the server holds exactly ``n`` client connections open (bounded wait)."""
    return server.wait_until(lambda s: s.open_connections == n, WAIT)


class PlanThread(threading.Thread):
    """Runs one plan; keeps the thread alive afterwards until ``release`` is set."""

    def __init__(self, p, grid, start=WALL_START, goal=WALL_GOAL):
        super().__init__(daemon=True)
        self.p, self.grid, self.start_cell, self.goal_cell = p, grid, start, goal
        self.result, self.error = None, None
        self.done = threading.Event()
        self.release = threading.Event()

    def run(self):
        try:
            self.result = self.p.plan(self.grid, self.start_cell, self.goal_cell)
        except Exception as exc:  # noqa: BLE001 - the test asserts on it
            self.error = exc
        finally:
            self.done.set()
        self.release.wait(WAIT)


def test_close_closes_the_session_of_every_thread():
    grid = Grid.from_blocked(WALL)
    with llm_planner([GOOD, GOOD]) as (p, server):
        worker = PlanThread(p, grid)
        worker.start()
        try:
            assert worker.done.wait(WAIT) and worker.error is None
            assert p.plan(grid, WALL_START, WALL_GOAL).source == "llm"
            assert worker.result.source == "llm"
            # Two threads, two keep-alive sessions, each holding a connection.
            assert open_connections(server, 2), server.open_connections
            assert p.close() is True
            assert p.closed
            assert open_connections(server, 0), f"{server.open_connections} connection(s) left open"
        finally:
            worker.release.set()
            worker.join(WAIT)


def test_session_of_an_ended_thread_is_closed_by_the_next_new_session():
    grid = Grid.from_blocked(WALL)
    with llm_planner([GOOD, GOOD]) as (p, server):
        worker = PlanThread(p, grid)
        worker.release.set()
        worker.start()
        worker.join(WAIT)
        assert not worker.is_alive() and worker.error is None
        assert p.plan(grid, WALL_START, WALL_GOAL).source == "llm"
        # The ended thread's connection is closed, this thread's is kept for reuse.
        assert open_connections(server, 1), server.open_connections
        p.close()
        assert open_connections(server, 0)


def test_plan_in_flight_during_close_returns_its_result(tmp_path):
    gate = threading.Event()
    grid = Grid.from_blocked(WALL)
    with llm_planner([Reply(body=chat_reply(GOOD), gate=gate)], store_path=str(tmp_path / "s.json"),
                     theta_length=1.0, **RELAXED) as (p, server):
        worker = PlanThread(p, grid)
        worker.release.set()
        worker.start()
        try:
            assert server.wait_until(lambda s: len(s.requests) == 1, WAIT), "the LLM was never asked"
            # The call is waiting for the reply: close() must not cut it off.
            assert p.close() is False
            assert p.closed
            with pytest.raises(PlanningError, match="closed"):
                p.plan(grid, WALL_START, WALL_GOAL)
            assert server.open_connections == 1
            assert not worker.done.is_set()
        finally:
            gate.set()
        assert worker.done.wait(WAIT)
    assert worker.error is None, worker.error
    res = worker.result
    check_result(WALL, res, WALL_START, WALL_GOAL)
    assert (res.source, res.fallback) == ("llm", None)
    assert res.waypoints_selected == [(5, 10), (10, 12)]
    assert p.close() is True
    # learn() needs no LLM session: the node's learning worker may still call it.
    assert p.learn(grid, WALL_START, WALL_GOAL, res).stored


def test_in_flight_session_is_closed_when_its_call_returns():
    # The call in flight gets a 500 after close() and retries: the retry still
    # has its session (closing it under the call would let the retry reopen a
    # connection nobody closes), and the call closes the session when it returns.
    gate = threading.Event()
    grid = Grid.from_blocked(WALL)
    with llm_planner([Reply(500, gate=gate), GOOD]) as (p, server):
        worker = PlanThread(p, grid)
        worker.start()
        try:
            assert server.wait_until(lambda s: len(s.requests) == 1, WAIT)
            closer_result = []
            closer = threading.Thread(target=lambda: closer_result.append(p.close(timeout=WAIT)), daemon=True)
            closer.start()
            # close(timeout) waits for the plan in flight, which waits for the gate.
            assert p.close(timeout=0.05) is False
            assert closer.is_alive() and closer_result == []
            gate.set()
            closer.join(WAIT)
            assert closer_result == [True]
            assert worker.done.is_set() and worker.error is None
            assert (worker.result.source, worker.result.fallback) == ("llm", None)
            assert len(server.requests) == 2
            # The worker thread is still alive: its call closed its own session.
            assert worker.is_alive()
            assert open_connections(server, 0), server.open_connections
        finally:
            gate.set()
            worker.release.set()
            worker.join(WAIT)


def test_close_twice_and_as_a_context_manager():
    grid = Grid.from_blocked(WALL)
    with LLMServer([chat_reply(GOOD)]) as server:
        with IllmPlanner(PlannerConfig(llm_base_url=server.url)) as p:
            assert p.plan(grid, WALL_START, WALL_GOAL).source == "llm"
            assert open_connections(server, 1)
        assert p.closed
        assert open_connections(server, 0)
        assert p.close() is True and p.close(timeout=1.0) is True
    # Every source is refused after close, not only the LLM.
    for source in ("coarse", "none", "llm"):
        with pytest.raises(PlanningError, match=r"closed.*close\(\)"):
            p.plan(grid, WALL_START, WALL_GOAL, source=source)
    # A planner without an LLM closes too.
    q = planner(waypoint_source="coarse")
    q.close()
    q.close()
    with pytest.raises(PlanningError, match="closed"):
        q.plan(grid, WALL_START, WALL_GOAL)


@pytest.mark.parametrize("timeout", [-1.0, float("nan"), float("inf"), "1", True, None])
def test_close_refuses_a_bad_timeout(timeout):
    p = planner()
    with pytest.raises(InputError, match="close timeout"):
        p.close(timeout=timeout)
    assert not p.closed


def test_close_leaves_an_injected_client_open():
    grid = Grid.from_blocked(WALL)
    with LLMServer([chat_reply(GOOD), chat_reply("hello")]) as server:
        client = LLMClient(LLMConfig(server.url, "m"))
        p = IllmPlanner(PlannerConfig(), llm=client)
        assert p.plan(grid, WALL_START, WALL_GOAL).source == "llm"
        assert p.close() is True
        # The caller's client still holds its connection and still answers.
        assert server.open_connections == 1
        assert client.complete([{"role": "user", "content": "hi"}]).text == "hello"
        client.close()
        assert open_connections(server, 0)


# -- incremental learning ---------------------------------------------------------

# Waypoints on the optimal path (below the wall) and a long detour.
ON_PATH = "Generated Path: [[2, 6], [6, 9], [10, 12], [14, 9], [18, 6]]"
DETOUR = "Generated Path: [[2, 6], [5, 13], [19, 0], [18, 6]]"
# Tiny maps: timings mean nothing; learning is under test, not whether the answer beats coarse.
RELAXED = dict(theta_time=1e6, theta_memory=1e6, llm_route_guard=False)


def test_learn_stores_a_qualifying_llm_episode(tmp_path):
    store = FewShotStore(tmp_path / "store.json")
    grid = Grid.from_blocked(WALL)
    with LLMServer([chat_reply(ON_PATH)]) as server:
        p = IllmPlanner(PlannerConfig(llm_base_url=server.url, **RELAXED), store=store)
        res = p.plan(grid, WALL_START, WALL_GOAL)
    assert res.source == "llm"
    out = p.learn(grid, WALL_START, WALL_GOAL, res)
    assert isinstance(out, LearnOutcome)
    assert out.stored and out.reason.startswith("qualifies") and out.store_size == 1
    assert out.verdict.ok and out.verdict.length_ratio <= 0.1
    data = json.loads((tmp_path / "store.json").read_text())
    assert data["schema"] == 1 and len(data["episodes"]) == 1
    ep = data["episodes"][0]
    assert ep["start"] == [2, 6] and ep["goal"] == [18, 6] and ep["size"] == [20, 14]
    assert ep["horizontal"] == [[3, 13, 17]] and ep["vertical"] == [[10, 2, 11]]
    assert ep["path"] == [[2, 6], [6, 9], [10, 12], [14, 9], [18, 6]]
    assert ep["source"] == "llm"
    assert ep["length_ratio"] == pytest.approx(out.verdict.length_ratio)
    # Learning compares grid paths (the taut `length` would flatter the episode).
    assert ep["length_ratio"] == pytest.approx(res.search.length / optimal(WALL, WALL_START, WALL_GOAL) - 1)


def test_learn_with_costs_judges_the_weighted_cost_against_the_weighted_optimum(tmp_path):
    store = FewShotStore(tmp_path / "store.json")
    grid = Grid.from_blocked(WALL).with_costs(4.0, 0.5)
    with LLMServer([chat_reply(ON_PATH)]) as server:
        p = IllmPlanner(PlannerConfig(llm_base_url=server.url, cost_weight=3.0, **RELAXED), store=store)
        res = p.plan(grid, WALL_START, WALL_GOAL)
    assert res.source == "llm"
    out = p.learn(grid, WALL_START, WALL_GOAL, res)
    ref = dijkstra_reference(grid.blocked, WALL_START, 8, grid.costs, 3.0)[WALL_GOAL[1], WALL_GOAL[0]]
    # The baseline is the weighted search, and what is compared is the cost both minimised.
    assert out.verdict.length_ratio == pytest.approx(res.search.cost / ref - 1, abs=1e-9)
    assert out.verdict.length_ratio >= -1e-9


def test_learn_rejects_a_detour_with_the_reason(tmp_path):
    store = FewShotStore(tmp_path / "store.json")
    grid = Grid.from_blocked(WALL)
    with LLMServer([chat_reply(DETOUR)]) as server:
        # The route guard would refuse the detour before the search; learning must refuse it too.
        p = IllmPlanner(PlannerConfig(llm_base_url=server.url, **RELAXED), store=store)
        res = p.plan(grid, WALL_START, WALL_GOAL)
    assert res.source == "llm" and res.waypoints_selected == [(5, 13), (19, 0)]
    out = p.learn(grid, WALL_START, WALL_GOAL, res)
    assert not out.stored and out.verdict is not None and not out.verdict.ok
    assert out.reason.startswith("rejected") and "length" in out.reason
    assert "time" not in out.reason and "memory" not in out.reason
    assert len(store) == 0


def test_learn_rejects_on_time_with_a_strict_threshold(tmp_path):
    store = FewShotStore(tmp_path / "store.json")
    grid = Grid.from_blocked(WALL)
    with LLMServer([chat_reply(ON_PATH)]) as server:
        p = IllmPlanner(PlannerConfig(llm_base_url=server.url, theta_time=0.0, theta_memory=1e6,
                                      llm_route_guard=False),
                        store=store)
        res = p.plan(grid, WALL_START, WALL_GOAL)
    out = p.learn(grid, WALL_START, WALL_GOAL, res)
    assert not out.stored and "time" in out.reason and len(store) == 0


def test_learn_ignores_plans_without_an_llm_episode(tmp_path):
    store = FewShotStore(tmp_path / "store.json")
    grid = Grid.from_blocked(WALL)
    p = IllmPlanner(PlannerConfig(waypoint_source="coarse", **RELAXED), store=store)
    out = p.learn(grid, WALL_START, WALL_GOAL, p.plan(grid, WALL_START, WALL_GOAL))
    assert not out.stored and "not an LLM plan" in out.reason
    assert not (tmp_path / "store.json").exists()
    with LLMServer([chat_reply(ON_PATH)]) as server:
        p = planner(llm_base_url=server.url, **RELAXED)
        res = p.plan(grid, WALL_START, WALL_GOAL)
    assert p.store is None
    assert not p.learn(grid, WALL_START, WALL_GOAL, res).stored


def test_store_capacity_and_order(tmp_path):
    path = tmp_path / "store.json"
    grid = Grid.from_blocked(WALL)
    starts = [(2, 6), (2, 7), (2, 5)]
    # Each answer starts at its own query's start and bends its own way: the
    # stored example's path again (even behind the query's start) would be a
    # copy, which the planner refuses.
    answers = [chat_reply(f"Generated Path: [[{x}, {y}], [6, {9 + i}], [10, 12], [14, {9 + i}], [18, 6]]")
               for i, (x, y) in enumerate(starts)]
    with LLMServer(answers) as server:
        # Capacity, not the thresholds, is under test: admit any of these.
        p = IllmPlanner(PlannerConfig(llm_base_url=server.url, store_path=str(path), store_capacity=2,
                                      theta_length=1.0, **RELAXED))
        sizes = []
        for s in starts:
            res = p.plan(grid, s, WALL_GOAL)
            out = p.learn(grid, s, WALL_GOAL, res)
            assert out.stored, out.reason
            sizes.append(out.store_size)
    assert sizes == [1, 2, 2]
    eps = json.loads(path.read_text())["episodes"]
    assert [e["start"] for e in eps] == [[2, 7], [2, 5]], "the oldest episode should go first"


def test_stored_examples_appear_in_the_next_prompt(tmp_path):
    grid = Grid.from_blocked(WALL)
    # The second answer is the model's own: not through the example's start [2, 6].
    own = "Generated Path: [[0, 0], [4, 10], [10, 12], [15, 10], [18, 6]]"
    with LLMServer([chat_reply(ON_PATH), chat_reply(own)]) as server:
        # Its two nearest points lead below the wall, longer than the coarse sketch over it:
        # the route guard would refuse them, and this test is about the prompt.
        p = IllmPlanner(PlannerConfig(llm_base_url=server.url, store_path=str(tmp_path / "s.json"),
                                      **RELAXED))
        first = p.plan(grid, WALL_START, WALL_GOAL)
        assert p.learn(grid, WALL_START, WALL_GOAL, first).stored
        second = p.plan(grid, (0, 0), WALL_GOAL)
        reqs = server.requests
    assert second.source == "llm" and len(reqs) == 2
    u1 = reqs[0].json["messages"][-1]["content"]
    u2 = reqs[1].json["messages"][-1]["content"]
    assert "Example 1" not in u1
    assert "Example 1" in u2 and "Example 2" not in u2
    examples, query = u2[:u2.rindex("Input:")], u2[u2.rindex("Input:"):]
    assert "start: [2, 6]" in examples and WALL_H in examples and WALL_V in examples
    assert "Generated Path: [[2, 6], [6, 9], [10, 12], [14, 9], [18, 6]]" in examples
    assert "start: [0, 0]" in query


def test_coarse_teacher_episode(tmp_path):
    grid = Grid.from_blocked(serpentine())
    store = FewShotStore(tmp_path / "store.json")
    p = IllmPlanner(PlannerConfig(theta_length=1.0, **RELAXED), store=store)
    out = coarse_episode(p, grid, (2, 2), (17, 11))
    assert out.stored, out.reason
    (ep,) = store.load()
    assert ep["source"] == "coarse" and ep["start"] == [2, 2] and ep["goal"] == [17, 11]
    assert ep["path"][0] == [2, 2] and ep["path"][-1] == [17, 11] and len(ep["path"]) >= 3
    strict = IllmPlanner(PlannerConfig(theta_time=0.0), store=FewShotStore(tmp_path / "other.json"))
    out = coarse_episode(strict, grid, (2, 2), (17, 11))
    assert not out.stored and out.reason.startswith("rejected")
    assert not (tmp_path / "other.json").exists()


# -- search time excludes the JIT ---------------------------------------------------

_JIT_PROBE = r"""
import json
import numpy as np
from illm_planner.core import kernels as K
from illm_planner.config import PlannerConfig
from illm_planner.core.grid import Grid
from illm_planner.planner import IllmPlanner
from illm_planner.core.search import warmup

def counts():
    return {n: len(f.overloads) for n, f in vars(K).items() if hasattr(f, "overloads")}

warmup()
before = counts()
blocked = np.zeros((12, 12), dtype=bool)
blocked[0:9, 6] = True
grid = Grid.from_blocked(blocked)
for source in ("none", "coarse"):
    IllmPlanner(PlannerConfig(waypoint_source=source)).plan(grid, (1, 1), (10, 1))
after = counts()
print(json.dumps({n: [before.get(n, 0), c] for n, c in after.items() if c != before.get(n, 0)}))
"""


def test_first_plan_after_warmup_compiles_nothing():
    # search_ms must exclude JIT work (issue 2 section 4): after warmup() no
    # kernel may need a new specialisation (compiled or loaded from the numba
    # cache) while planning. A fresh process, since this one is warm already.
    root = pathlib.Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", _JIT_PROBE], capture_output=True, text=True, timeout=120,
                          cwd=root)
    assert proc.returncode == 0, proc.stderr
    new = json.loads(proc.stdout.strip().splitlines()[-1])
    assert new == {}, f"kernels specialised during the first plan (cost counted in search_ms): {new}"


# -- the coarse sketch behind a large concave wall ------------------------------------

def test_coarse_sketch_falls_back_to_an_optimal_search_when_the_greedy_one_floods(monkeypatch):
    import illm_planner.guidance.coarse as sources
    from illm_planner.core.errors import SearchLimitError
    from illm_planner.core.search import path_length, plan_path
    # As if the map were large: small coarse maps are sketched optimally anyway.
    monkeypatch.setattr(sources, "OPTIMAL_SKETCH_CELLS", 0)
    # A cup open towards the start, the goal behind its back wall: the
    # greedy sketch fills the whole cup before it finds a way round.
    b = np.zeros((160, 160), dtype=bool)
    b[30:130, 100] = True
    b[30, 40:101] = True
    b[129, 40:101] = True
    g = Grid.from_blocked(b)
    s, t = (20, 75), (140, 60)
    budget = sources.SKETCH_GREEDY_BUDGET * 120 + 1024
    with pytest.raises(SearchLimitError):
        plan_path(g, s, t, waypoints=[t], max_expansions=budget)
    sketch = sources._sketch(g, s, t)
    assert_grid_path(b, sketch, 8)
    assert tuple(sketch[0]) == s and tuple(sketch[-1]) == t
    assert math.isclose(plan_path(g, s, t).length, path_length(sketch), rel_tol=1e-12)


@pytest.mark.parametrize("optimal_cells", [0, 512 * 512])
@pytest.mark.parametrize("family,seed", [("cross", 2), ("bars", 1)])
def test_coarse_source_goes_round_giant_walls_on_the_short_side(monkeypatch, family, seed, optimal_cells):
    # With only the greedy sketch these two maps came out 104.3 % and
    # 104.6 % of optimal: it went round the giant obstacle the long way.
    # Both the greedy sketch with its fallback (as on a large map) and the
    # small-map optimal sketch must go the short way.
    import illm_planner.guidance.coarse as sources
    monkeypatch.setattr(sources, "OPTIMAL_SKETCH_CELLS", optimal_cells)
    p = make_problem(family, 600, seed)
    g = p.to_grid()
    from illm_planner.core.search import plan_path
    optimal = plan_path(g, p.start, p.goal).length
    res = IllmPlanner(PlannerConfig(waypoint_source="coarse")).plan(g, p.start, p.goal)
    assert res.source == "coarse" and res.waypoints_selected
    assert_grid_path(p.blocked, res.path, 8)
    assert res.length <= 1.015 * optimal


def test_small_coarse_maps_are_sketched_optimally():
    import illm_planner.guidance.coarse as sources
    from illm_planner.core.search import path_length, plan_path
    p = make_problem("lines", 300, 4)
    g = Grid.from_blocked(pooled_blocked(p.to_grid(), 2))
    s = next(c for c in [(p.start[0] // 2 + dx, p.start[1] // 2) for dx in range(3)] if g.is_free(*c))
    t = next(c for c in [(p.goal[0] // 2 + dx, p.goal[1] // 2) for dx in range(3)] if g.is_free(*c))
    assert g.width * g.height <= sources.OPTIMAL_SKETCH_CELLS
    assert math.isclose(path_length(sources._sketch(g, s, t)), plan_path(g, s, t).length, rel_tol=1e-12)


# -- a poisoned few-shot store never stops planning (issue 12, item 6) -------------------

def _example(start, **extra):
    ep = {"start": start, "goal": [18, 6], "size": [20, 14], "horizontal": [[3, 13, 17]],
          "vertical": [[10, 2, 11]], "path": [start, [10, 12], [18, 6]], "source": "llm",
          "created": "2025-01-01T00:00:00+00:00"}
    ep.update(extra)
    return ep


@pytest.mark.parametrize("poison", [
    _example([25, 3]),                                         # start off its own map
    _example([2, 6], horizontal=[[1, 2, 3]] * 5000),           # a huge episode
], ids=["start-off-map", "huge"])
def test_a_poisoned_store_file_costs_its_bad_example_not_the_llm(tmp_path, poison):
    path = tmp_path / "store.json"
    path.write_text(json.dumps({"schema": 1, "episodes": [_example([1, 1]), poison]}))
    with llm_planner([GOOD], store_path=str(path)) as (p, server):
        res = p.plan(Grid.from_blocked(WALL), WALL_START, WALL_GOAL)
        reqs = server.requests
    check_result(WALL, res, WALL_START, WALL_GOAL)
    assert (res.source, res.fallback) == ("llm", None)
    user = reqs[0].json["messages"][-1]["content"]
    # The good example is shown, the bad one is not, and the prompt stays small.
    assert "Example 1" in user and "Example 2" not in user and "start: [1, 1]" in user
    assert len(user) < 10_000
    assert [p.name for p in tmp_path.iterdir() if ".corrupt-" in p.name]


def test_learning_never_stores_an_example_the_prompt_cannot_show(tmp_path):
    store = FewShotStore(tmp_path / "store.json")
    with pytest.raises(StoreError, match="off the map"):
        store.append(_example([20, 3]))
    assert store.load() == []

# -- costs and smoothing ------------------------------------------------------------

@pytest.mark.parametrize("source", ["none", "coarse"])
def test_costs_and_smoothing_through_the_planner(source):
    from path_checks import assert_polyline_free

    from illm_planner.core.smoothing import polyline_cost
    from illm_planner.evaluation.generate import corridor_problem

    prob = corridor_problem(100, 1)
    grid = prob.to_grid().with_costs(6.0, 0.5)
    binary = IllmPlanner(PlannerConfig(waypoint_source=source, smooth=False)).plan(grid, prob.start, prob.goal)
    for smooth in (False, True):
        cfg = PlannerConfig(waypoint_source=source, cost_weight=2.0, smooth=smooth)
        res = IllmPlanner(cfg).plan(grid, prob.start, prob.goal)
        assert_grid_path(grid.blocked, res.path, 8)
        assert_polyline_free(grid.blocked, res.vertices)
        assert res.smoothed is smooth
        assert res.cost == pytest.approx(polyline_cost(grid, res.vertices, 2.0))
        assert res.cost > res.length
        assert res.mean_clearance >= 1.5 * binary.mean_clearance
        assert res.length <= 1.10 * binary.length
        if source == "none":
            ref = dijkstra_reference(grid.blocked, prob.start, 8, grid.costs, 2.0)[prob.goal[1], prob.goal[0]]
            assert res.search.cost == pytest.approx(ref, rel=1e-9)
        if smooth:
            unsmoothed = IllmPlanner(cfg.replace(smooth=False)).plan(grid, prob.start, prob.goal)
            assert res.length <= unsmoothed.length + 1e-9 and res.cost <= unsmoothed.cost + 1e-9


def test_a_value_only_the_store_can_refuse_is_a_config_error(tmp_path):
    # validate_config cannot know store_path is a directory; the store says so with an InputError about
    # its argument, and the planner built from the config reports it as the configuration's (the node
    # refuses to start on ConfigError).
    with pytest.raises(ConfigError, match="not a regular file .a directory") as info:
        IllmPlanner(PlannerConfig(store_path=str(tmp_path)))
    assert isinstance(info.value.__cause__, InputError) and not isinstance(info.value.__cause__, ConfigError)


def test_the_path_guard_never_throws_away_a_path_for_want_of_budget():
    """The guard's coarse search shares the plan's budget: when the LLM's search used it up,
    the plan keeps the LLM's path (it raised SearchLimitError, a valid path in hand)."""
    # Here the sketch takes 25 expansions, the LLM's search 54 and the guard's coarse search 100.
    res, _ = plan_wall([ON_PATH], llm_route_guard=True, llm_route_margin=1.0, max_expansions=79)
    assert (res.source, res.fallback) == ("llm", None)
    # With the budget for both, the guard runs and this answer is as good as coarse (margin 1.0).
    res, _ = plan_wall([ON_PATH], llm_route_guard=True, llm_route_margin=1.0)
    assert res.source == "llm"
