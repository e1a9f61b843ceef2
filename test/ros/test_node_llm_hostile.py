"""The installed node against a hostile LLM server, in its own process (issue 18 items 1 and 2).

Before: a tokenizer dripping one header byte every 0.5 s held each plan for
about 50 s whatever ``llm_timeout`` said, so four such plans held every
planning thread; a reply nested 100,000 deep answered "internal error".
"""

import time

from llm_server import LLMServer, Reply, chat_reply
from ros_harness import TIMEOUT
from test_node_hardening import call_all, corridor_map, node_process, wait_plannable  # noqa: F401 - fixture

from illm_planner.ros import node as node_module

ANSWER = '{"waypoints": [[4, 4], [20, 31], [42, 30], [50, 50], [55, 40]]}'
START, GOAL = (0.3, 0.3), (2.7, 0.3)


def test_dripping_tokenizer_cannot_hold_the_planning_threads(ros, node_process):  # noqa: F811
    workers = node_module.PLAN_WORKERS
    with LLMServer([Reply(body=chat_reply(ANSWER))] * (4 * workers), tokenizer=True, tokenizer_drip=0.5) as srv:
        node = node_process(f"llm_base_url:={srv.url}", "waypoint_source:=llm", "llm_timeout:=1.5",
                            "learning:=false")
        assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
        msg = corridor_map()
        wait_plannable(ros, msg, START, GOAL, timeout=60.0)
        t0 = time.monotonic()
        futures, answered = call_all(ros.client, [ros.request(START, GOAL) for _ in range(workers + 1)], 30.0)
        elapsed = time.monotonic() - t0
    assert answered == workers + 1, f"{answered} of {workers + 1} answered in 30 s\n" + node.output[-3000:]
    assert all(len(f.result().plan.poses) >= 2 for f in futures)
    # One llm_timeout per plan, the fifth after a free thread: well under what the drip would take.
    assert elapsed < 12.0, f"{workers + 1} plans took {elapsed:.1f} s with llm_timeout 1.5 s"
    assert node.proc.poll() is None


def test_a_reply_nested_100000_deep_is_a_fallback_not_an_internal_error(ros, node_process):  # noqa: F811
    deep = "[" * 100_000 + "]" * 100_000
    replies = [Reply(body=deep, stream=False), Reply(events=['{"choices": ' + deep + '}'])] * 8
    with LLMServer(replies) as srv:
        node = node_process(f"llm_base_url:={srv.url}", "waypoint_source:=llm", "llm_timeout:=5.0",
                            "learning:=false")
        assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
        wait_plannable(ros, corridor_map(), START, GOAL, timeout=60.0)
        for _ in range(2):
            assert len(ros.call(START, GOAL, timeout=20.0).poses) >= 2
    assert node.proc.poll() is None
    assert "internal error" not in node.output and "RecursionError" not in node.output, node.output[-3000:]
    assert "nested too deeply" in node.output, node.output[-3000:]
