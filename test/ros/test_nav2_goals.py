"""Nav2 goals against a slow LLM: bounded, never left without a result, the node answering throughout.

The node runs in its own process as ``planner_server`` with ``waypoint_source`` llm and a
loopback LLM server whose first answers come only after :data:`LLM_DELAY` seconds (a model
server on a small CPU). bt_navigator replans about once a second, each new goal preempting
the last: a preempted goal must get its result at once, whatever its LLM call is doing,
and the goals must not use up the threads the node answers its services with. Tests run in
file order on one node process.
"""

import threading
import time

import pytest

pytest.importorskip("nav2_msgs", reason="make venv builds nav2_msgs into .venv")

from action_msgs.msg import GoalStatus  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import GetState  # noqa: E402
from llm_server import LLMServer, Reply, chat_reply  # noqa: E402
from nav2_msgs.srv import IsPathValid  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
from nav_msgs.srv import GetPlan  # noqa: E402
from ros_harness import TIMEOUT, make_pose, wait_future  # noqa: E402
from test_nav2 import NODE, Nav2Side, R, to_pose_goal, world_map  # noqa: E402
from test_node_hardening import LLM_ANSWER, NodeProcess  # noqa: E402

from illm_planner.ros import nav2_server  # noqa: E402

NS = "/nav2_goals"
#: Seconds the scripted LLM answers take (the node's llm_timeout is longer).
LLM_DELAY = 15.0
#: Seconds within which the node must answer while goals wait on the LLM (well under LLM_DELAY).
ANSWER_BOUND = 5.0
#: A goal at this x is accepted and then held 1.5 s before rclpy hands it over (planted below):
#: a deactivate request lands in between.
RACE_X = 2.5
SLOW_ACCEPT = f"""
import sys, time
sys.argv += ['-r', '__node:={NODE}', '-r', '__ns:={NS}']
from illm_planner.ros import nav2_server
_on_goal = nav2_server.Nav2Server._on_goal
def _slow_on_goal(self, request):
    response = _on_goal(self, request)
    if request.goal.pose.position.x == {RACE_X}:
        time.sleep(1.5)
    return response
nav2_server.Nav2Server._on_goal = _slow_on_goal
"""


@pytest.fixture(scope="module")
def slow_llm_node():
    from illm_planner.core.search import warmup
    warmup()
    # Two slow answers (the node asks for no more, see the tests); then HTTP 500 at once, so
    # a later plan falls back to the coarse source without waiting.
    replies = [Reply(body=chat_reply(LLM_ANSWER), delay=LLM_DELAY) for _ in range(2)]
    with LLMServer(replies) as server:
        proc = NodeProcess(f"llm_base_url:={server.url}", "waypoint_source:=llm", "llm_timeout:=60.0",
                           "learning:=false", "llm_route_guard:=false", prelude=SLOW_ACCEPT)
        side = Nav2Side(namespace=NS)
        try:
            side.map_pub.publish(world_map())
            assert proc.wait_for_line("map 1 accepted", TIMEOUT), proc.output
            yield side, proc, server
        finally:
            side.close()
            rc, seconds = proc.stop()
            proc.kill()
    assert rc == 0, proc.output
    assert seconds < 10.0, f"the node took {seconds:.1f} s to exit with goals waiting on the LLM"


def answered(future, bound=ANSWER_BOUND):
    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    assert done.wait(bound), f"no answer within {bound} s"
    return future.result()


def goal_to(x=4.0, y=5.5):
    return to_pose_goal(x, y, start=(1.0, 1.0))


def test_a_goal_accepted_just_before_deactivate_is_aborted_not_run(slow_llm_node):
    side, proc, server = slow_llm_node
    assert side.to_pose.wait_for_server(timeout_sec=TIMEOUT)
    sent = side.to_pose.send_goal_async(goal_to(RACE_X, 1.0))
    time.sleep(0.5)                      # the node has said ACCEPT, the goal is not yet handed over
    assert side.transition(Transition.TRANSITION_DEACTIVATE) is True
    try:
        handle = wait_future(sent)
        assert handle.accepted
        # Before: deactivate had nothing to stop yet, so the goal ran on an inactive node (here
        # into the slow LLM, then SUCCEEDED).
        res = answered(side.to_pose.result_async(handle))
        assert res.status == GoalStatus.STATUS_ABORTED, res
        assert res.result.error_code == R.UNKNOWN and "deactivated" in res.result.error_msg
        assert len(server.requests) == 0, "the goal asked the LLM after the node was deactivated"
    finally:
        assert side.transition(Transition.TRANSITION_ACTIVATE) is True


def test_deactivate_and_cleanup_end_a_goal_waiting_on_the_llm_with_a_result(slow_llm_node):
    side, proc, server = slow_llm_node
    handle = side.send(side.to_pose, goal_to())
    assert handle is not None
    result = side.to_pose.result_async(handle)       # asked before: as bt_navigator does
    assert server.wait_until(lambda s: len(s.requests) == 1, TIMEOUT), "the goal never asked the LLM"
    t0 = time.monotonic()
    assert side.transition(Transition.TRANSITION_DEACTIVATE) is True
    assert side.transition(Transition.TRANSITION_CLEANUP) is True
    try:
        # Before: the goal waited out the LLM on its executor thread, and cleanup destroyed the
        # action server under it, so the result never came.
        res = answered(result)
        assert time.monotonic() - t0 < ANSWER_BOUND
        assert res.status == GoalStatus.STATUS_ABORTED and "deactivated" in res.result.error_msg, res
    finally:
        assert side.transition(Transition.TRANSITION_CONFIGURE) is True
        assert side.transition(Transition.TRANSITION_ACTIVATE) is True


def test_rapid_preempting_goals_leave_the_node_answering_and_every_goal_a_result(slow_llm_node):
    side, proc, server = slow_llm_node
    assert side.to_pose.wait_for_server(timeout_sec=TIMEOUT)
    asked_before = len(server.requests)
    server.reset_max_in_flight()
    # bt_navigator at 10 Hz instead of 1: twenty goals, each preempting the one before.
    sent = []
    for i in range(20):
        sent.append(side.to_pose.send_goal_async(goal_to(3.5 + 0.05 * (i % 10))))
        time.sleep(0.1)
    # Before: each preempted goal kept an executor thread until its LLM call returned, so
    # after four of them nothing else was served (goal answers, lifecycle, GetPlan).
    handles = [answered(f) for f in sent]
    assert all(h.accepted for h in handles)
    # At most one LLM call per goal, made on one of the GOAL_WORKERS threads; a preempted goal's
    # call is cut at once (test_llm_cancel.py), so the next goal's can start.
    assert len(server.requests) - asked_before <= len(sent)
    # And at most GOAL_WORKERS (2) of those calls at once (docs/nav2.md): a preempted goal's
    # call is hung up on before its worker asks for the next goal.
    in_flight = [server.max_in_flight]
    state = answered(side.get.call_async(GetState.Request()))
    assert state.current_state.label == "active"
    # GetPlan's own LLM call gets the server's 500 at once (both slow answers are taken) and
    # falls back to the coarse source.
    plan = GetPlan.Request(start=make_pose(1.0, 1.0), goal=make_pose(4.0, 5.5))
    assert len(answered(side.get_plan.call_async(plan)).plan.poses) >= 2
    server.reset_max_in_flight()  # GetPlan's own call, on a planning thread, is not a goal's
    path = Path()
    path.header.frame_id = "map"
    path.poses = [make_pose(1.0, 1.0), make_pose(3.05, 1.0)]
    check = answered(side.valid.call_async(IsPathValid.Request(path=path)))
    assert not check.is_valid and list(check.invalid_pose_indices) == [1]
    results = [side.to_pose.result_async(h) for h in handles]
    # Every goal gets its result within the bound: preempted at once, or planned. Before, the
    # live goal waited for a goal worker while the preempted goals' LLM calls ran on to their end
    # (LLM_DELAY); now a preempted goal's call is cut, and a goal that gets a worker plans at once:
    # its own call gets the server's 500 or is not sent (the server may still be reading a cut
    # prompt), and it falls back to the coarse source. Which goals are planned before a newer one
    # preempts them depends on the timing; the last one accepted always is.
    deadline = time.monotonic() + ANSWER_BOUND
    while not all(f.done() for f in results) and time.monotonic() < deadline:
        time.sleep(0.05)
    pending = [i for i, f in enumerate(results) if not f.done()]
    assert not pending, f"goals {pending} have no result\n" + proc.output[-3000:]
    in_flight.append(server.max_in_flight)
    assert max(in_flight) <= nav2_server.GOAL_WORKERS == 2, in_flight
    outcomes = [f.result() for f in results]
    planned = [r for r in outcomes if r.status == GoalStatus.STATUS_SUCCEEDED]
    assert planned and all(len(r.result.path.poses) >= 2 for r in planned), outcomes
    assert all(r.status == GoalStatus.STATUS_ABORTED and "preempted" in r.result.error_msg
               for r in outcomes if r not in planned), outcomes


def test_once_the_llm_answers_the_workers_plan_again(slow_llm_node):
    side, proc, server = slow_llm_node
    # The workers come back when the slow answers arrive; this plan's LLM call gets the
    # server's 500 at once and falls back to the coarse source.
    status, res = side.plan(side.to_pose, goal_to())
    assert status == GoalStatus.STATUS_SUCCEEDED, res
    assert res.error_code == R.NONE and len(res.path.poses) >= 2
    assert "Traceback" not in proc.output, proc.output
