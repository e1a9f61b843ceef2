"""A finished Nav2 goal's result is not kept for long (issue 17 item 4).

rclpy keeps each result for its action server's ``result_timeout`` (900 s unless told), so a
late result request can still be answered; every result here holds a Path of ~6 Python
objects a pose. The node keeps them :data:`~illm_planner.ros.nav2_server.RESULT_TIMEOUT_S`
(Nav2's planner_server default, 10 s), shortened to 1 s in this node process.
"""

import time

import pytest

pytest.importorskip("nav2_msgs", reason="make venv builds nav2_msgs into .venv")

from action_msgs.msg import GoalStatus  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from ros_harness import TIMEOUT  # noqa: E402
from test_nav2 import NODE, Nav2Side, to_pose_goal, world_map  # noqa: E402
from test_node_hardening import NodeProcess  # noqa: E402

NS = "/nav2_results"
#: The node process counts the Path messages it holds, every 0.2 s.
COUNT_PATHS = f"""
import gc, sys, threading, time
sys.argv += ['-r', '__node:={NODE}', '-r', '__ns:={NS}']
from illm_planner.ros import nav2_server
nav2_server.RESULT_TIMEOUT_S = 1.0
from nav_msgs.msg import Path
def _count():
    while True:
        time.sleep(0.2)
        held = sum(type(o) is Path for o in gc.get_objects())
        sys.stdout.write(f"PATHS HELD {{held}}\\n")
threading.Thread(target=_count, daemon=True).start()
"""


def paths_held(proc, since: int) -> int:
    """The node's latest count of Path messages, printed after output line ``since``."""
    assert proc.wait_for_line("PATHS HELD", TIMEOUT, since=since), proc.output
    with proc._cond:
        lines = [line for line in proc.lines[since:] if line and line.startswith("PATHS HELD")]
    return int(lines[-1].split()[-1])


def test_finished_goals_results_are_dropped_after_the_result_timeout():
    from illm_planner.core.search import warmup
    warmup()
    proc = NodeProcess("autostart:=false", "waypoint_source:=none", "learning:=false", prelude=COUNT_PATHS)
    side = Nav2Side(namespace=NS)
    try:
        assert side.transition(Transition.TRANSITION_CONFIGURE) is True
        assert side.transition(Transition.TRANSITION_ACTIVATE) is True
        side.map_pub.publish(world_map())
        assert proc.wait_for_line("map 1 accepted", TIMEOUT), proc.output
        for x in (1.0, 1.5, 2.0, 2.5):
            status, res = side.plan(side.to_pose, to_pose_goal(x, 5.5, start=(0.5, 0.5)))
            assert status == GoalStatus.STATUS_SUCCEEDED and len(res.path.poses) > 10, res
        time.sleep(3.0)  # past the 1 s result timeout, with the node's executor spinning
        # The newest path is the one kept for a late subscriber of `plan` (latched.py); with
        # rclpy's default the four results and their paths were all still held here.
        assert paths_held(proc, len(proc.lines)) <= 1, proc.output
    finally:
        side.close()
        rc, _ = proc.stop()
        proc.kill()
    assert rc == 0, proc.output
