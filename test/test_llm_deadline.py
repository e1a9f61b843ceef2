"""The whole LLM step of a plan ends by ``llm_timeout`` (issue 12 item 9).

A server that drips a byte just under the read timeout once held a plan for
2.9 x llm_timeout; here it would take far longer than 10 s to send its
reply, so the assertion below is the feature itself.
"""

import time

import numpy as np
from llm_server import LLMServer, Reply, chat_reply

from illm_planner.config import PlannerConfig
from illm_planner.core.grid import Grid
from illm_planner.planner import IllmPlanner


def test_plan_with_a_dripping_llm_falls_back_by_the_deadline():
    blocked = np.zeros((30, 30), dtype=bool)
    blocked[5:25, 15] = True
    answer = chat_reply('{"waypoints": [[10, 2], [20, 27]]}')
    with LLMServer([Reply(body=answer, stream=False, drip=0.4)] * 4) as srv:
        cfg = PlannerConfig(waypoint_source="llm", llm_base_url=srv.url, llm_model="m", llm_timeout=1.0,
                            llm_context_tokens=8192, learning=False, llm_prompt_throughput=1e5)
        with IllmPlanner(cfg) as planner:
            t0 = time.monotonic()
            res = planner.plan(Grid.from_blocked(blocked), (2, 2), (27, 27))
            elapsed = time.monotonic() - t0
    assert res.source == "coarse" and "deadline" in res.fallback, res.fallback
    assert len(res.path) >= 2
    assert elapsed < 2.5, f"the plan took {elapsed:.1f} s with llm_timeout 1.0 s"


def test_plan_with_a_slow_tokenizer_falls_back_by_the_deadline():
    # Counting the prompt's tokens asks the server too; a tokenizer that takes 3 s per answer
    # once held the step for a few counts of 3 s each, whatever llm_timeout said.
    blocked = np.zeros((30, 30), dtype=bool)
    blocked[5:25, 15] = True
    answer = chat_reply('{"waypoints": [[10, 2], [20, 27], [25, 20], [26, 25], [12, 8]]}')
    with LLMServer([Reply(body=answer)] * 4, tokenizer=True, tokenizer_delay=3.0) as srv:
        cfg = PlannerConfig(waypoint_source="llm", llm_base_url=srv.url, llm_model="m", llm_timeout=1.0,
                            llm_context_tokens=8192, learning=False)
        with IllmPlanner(cfg) as planner:
            t0 = time.monotonic()
            res = planner.plan(Grid.from_blocked(blocked), (2, 2), (27, 27))
            elapsed = time.monotonic() - t0
    assert len(res.path) >= 2
    assert elapsed < 2.5, f"the plan took {elapsed:.1f} s with llm_timeout 1.0 s"


def test_a_plan_whose_llm_stalls_returns_within_llm_timeout_fallback_search_included():
    # The server measured fast (its probe) and then stalls on the prompt. The plan (LLM
    # step, fallback and final search) ends by llm_timeout: before, the LLM step alone took
    # all of it and the fallback's search came on top (4.56-4.82 s for a 4 s timeout).
    from illm_planner.evaluation.generate import make_problem
    problem = make_problem("lines", 450, 3)
    grid = problem.to_grid()
    answer = chat_reply('{"waypoints": [[10, 2], [20, 27], [25, 20], [26, 25], [12, 8]]}')
    with LLMServer([Reply(body=answer, delay=30.0)] * 2, tokenizer=True) as srv:
        cfg = PlannerConfig(waypoint_source="llm", llm_base_url=srv.url, llm_model="m", llm_timeout=3.0,
                            llm_context_tokens=8192, learning=False)
        with IllmPlanner(cfg) as planner:
            for start in (problem.start, problem.goal):  # the second plan: nothing compiled on the way
                t0 = time.monotonic()
                res = planner.plan(grid, start, problem.goal if start == problem.start else problem.start)
                elapsed = time.monotonic() - t0
                assert res.source == "coarse" and res.fallback, res.fallback
                assert len(res.path) >= 2
                assert elapsed < 3.0, f"the plan took {elapsed:.2f} s with llm_timeout 3 s ({res.fallback})"
