"""A sealed goal on a big open map cannot stall the node: time_limit bounds every plan whole (issue 18, 3).

Driven against ``python -m illm_planner.ros.node`` in its own process.
"""

import time

import numpy as np
from test_node_hardening import call_all, grid_msg, node_process, wait_plannable  # noqa: F401 - a fixture

N = 4000
RES = 0.05


def sealed_map():
    """An open N x N map; the cell (N - 20, N - 20) sits in a sealed 5 x 5 pocket."""
    v = np.zeros((N, N), dtype=np.int8)
    g = N - 20
    v[g - 3:g + 4, g - 3] = v[g - 3:g + 4, g + 3] = 100
    v[g - 3, g - 3:g + 4] = v[g + 3, g - 3:g + 4] = 100
    return grid_msg(v, res=RES), ((g + 0.5) * RES, (g + 0.5) * RES)


def test_four_sealed_goals_are_answered_within_the_time_limit_and_the_node_serves_on(
        ros, node_process):  # noqa: F811 - the fixture imported above
    # Before: each plan searched the pooled maps and then the whole fine map without a limit
    # (6.4 s alone for time_limit 0.5 on this map); four at once held the node's planning threads.
    node = node_process("learning:=false", "waypoint_source:=coarse", "time_limit:=0.5")
    assert ros.client.wait_for_service(timeout_sec=30.0)
    msg, sealed = sealed_map()
    start, open_goal = (0.525, 0.525), (100.025, 100.025)
    wait_plannable(ros, msg, start, open_goal, timeout=60.0)
    t0 = time.monotonic()
    futures, answered = call_all(ros.client, [ros.request(start, sealed) for _ in range(4)], timeout=20.0)
    elapsed = time.monotonic() - t0
    assert answered == 4, node.output
    assert all(len(f.result().plan.poses) == 0 for f in futures)
    assert elapsed < 6.0, f"4 sealed-goal plans took {elapsed:.1f} s"
    assert node.output.count("time limit of 0.5 s of the whole plan") >= 4, node.output[-2000:]
    assert len(ros.call(start, open_goal, timeout=20.0).poses) >= 2
    assert node.proc.poll() is None, node.output
