"""Lifecycle cycles under goal traffic: transitions that make and destroy the servers never stop the executor.

The node runs in its own process as ``planner_server`` (autostart false). While
two threads keep sending ComputePathToPose and ComputePathThroughPoses goals (and
asking for the results of the accepted ones), the lifecycle manager's side drives
the node through configure, activate, deactivate and cleanup many times: each
cleanup destroys both action servers and each configure makes them again, with
goal requests arriving at the executor all the while. rclpy's executor waits on,
takes from and executes an action server on several threads; a destroy landing
in between once stopped the executor ("executor stopped: RCLError ... action
server pointer is invalid") and the process then exited 1.
"""

import threading
import time

import pytest

pytest.importorskip("nav2_msgs", reason="make venv builds nav2_msgs into .venv")

from lifecycle_msgs.msg import Transition  # noqa: E402
from nav2_msgs.action import ComputePathThroughPoses  # noqa: E402
from ros_harness import TIMEOUT, make_pose  # noqa: E402
from test_nav2 import NODE, Nav2Side, to_pose_goal, world_map  # noqa: E402
from test_node_hardening import NodeProcess  # noqa: E402

NS = "/nav2_cycles"
#: configure -> activate -> deactivate -> cleanup rounds (each destroys and remakes both servers).
CYCLES = 12


class GoalTraffic:
    """Threads sending goals to one action as fast as the node answers, until stopped."""

    def __init__(self, client, make_goal):
        self._client, self._make_goal = client, make_goal
        self._stop = threading.Event()
        self.sent = self.accepted = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            future = self._client.send_goal_async(self._make_goal())
            deadline = time.monotonic() + 1.0
            while not future.done() and time.monotonic() < deadline and not self._stop.is_set():
                time.sleep(0.002)
            self.sent += 1
            if future.done() and future.result().accepted:
                self.accepted += 1
                self._client.result_async(future.result())  # a result request in flight too

    def stop(self):
        self._stop.set()
        self._thread.join(TIMEOUT)
        assert not self._thread.is_alive()


def transition(side, proc, transition_id: int, cycle: int) -> None:
    """One change_state by id; a refusal or no answer (a dead executor answers nothing) shows the node's log."""
    try:
        ok = side.transition(transition_id)
    except AssertionError as exc:
        raise AssertionError(f"cycle {cycle}, transition {transition_id}: {exc}\n{proc.output[-3000:]}") from exc
    assert ok is True, f"cycle {cycle}, transition {transition_id} refused\n{proc.output[-3000:]}"
    assert "executor stopped" not in proc.output, proc.output[-3000:]


def through_goal():
    return ComputePathThroughPoses.Goal(goals=[make_pose(2.0, 4.0), make_pose(3.0, 3.0)], planner_id="GridBased",
                                        start=make_pose(1.0, 1.0), use_start=True)


def test_cycles_while_goals_arrive_never_stop_the_executor():
    proc = NodeProcess("autostart:=false", "waypoint_source:=none", "time_limit:=0.0",
                       prelude=f"import sys; sys.argv += ['-r', '__node:={NODE}', '-r', '__ns:={NS}']")
    side = Nav2Side(namespace=NS)
    traffic = []
    try:
        side.map_pub.publish(world_map())
        transition(side, proc, Transition.TRANSITION_CONFIGURE, 0)
        assert side.to_pose.wait_for_server(timeout_sec=TIMEOUT)
        assert side.through.wait_for_server(timeout_sec=TIMEOUT)
        traffic = [GoalTraffic(side.to_pose, lambda: to_pose_goal(3.0, 3.0, start=(1, 1))),
                   GoalTraffic(side.through, through_goal)]
        for cycle in range(CYCLES):
            if cycle:
                transition(side, proc, Transition.TRANSITION_CONFIGURE, cycle)
            transition(side, proc, Transition.TRANSITION_ACTIVATE, cycle)
            time.sleep(0.2)  # goals accepted and planned while active
            transition(side, proc, Transition.TRANSITION_DEACTIVATE, cycle)
            transition(side, proc, Transition.TRANSITION_CLEANUP, cycle)
        for t in traffic:
            t.stop()
        assert sum(t.accepted for t in traffic) > 0, "no goal was accepted while active"
        assert sum(t.sent for t in traffic) > sum(t.accepted for t in traffic), "no goal met an inactive node"
        assert side.state() == "unconfigured"
    finally:
        for t in traffic:
            t._stop.set()
        side.close()
        rc, _ = proc.stop()
        proc.kill()
    assert "executor stopped" not in proc.output, proc.output
    assert rc == 0, proc.output
