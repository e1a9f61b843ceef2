"""The harness asks a slow first plan once (issue: its resend made it two plans).

Before, a client's first call was sent again after ``RESEND_AFTER`` s without an
answer, in case the node's response had been dropped for a client not matched yet;
a first plan slower than that (an LLM taking its time on a loaded machine) was then
planned twice: two LLM requests, two ``/plan`` messages, an episode learnt twice.
Now a probe the node answers at once goes first, and the real request goes once.
"""

from llm_server import LLMServer, Reply, chat_reply
from ros_harness import RESEND_AFTER, TIMEOUT
from test_node import LLM_ANSWER, check_plan, make_map, pose_in_cell, warehouse_values


def test_a_first_plan_slower_than_the_resend_bound_is_planned_once(ros):
    with LLMServer([Reply(body=chat_reply(LLM_ANSWER), delay=RESEND_AFTER + 1.5)] * 2) as server:
        node = ros.start_planner({"llm_base_url": server.url, "llm_model": "m", "waypoint_source": "llm",
                                  "learning": False, "llm_timeout": 30.0})
        msg = make_map(warehouse_values())
        ros.publish_map(msg)
        assert node.wait_for_maps(1, TIMEOUT)
        start, goal = pose_in_cell(msg, 4, 4), pose_in_cell(msg, 42, 30)
        check_plan(ros.call(start, goal, timeout=TIMEOUT), msg, start, goal)
        assert len(server.requests) == 1, [r.path for r in server.requests]
