"""Hostile requests and maps through the node (issue 12, item 11), in-process.

A NaN goal orientation must not reach the Path, a 10 kB frame id must not
be echoed whole into /diagnostics, and a map with an absurd origin must be
rejected with a reason instead of accepted and then failing every request.
"""

import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ros_harness import TIMEOUT, make_pose

from illm_planner.core.grid import Frame, Grid
from msg_adapters import occupancy_grid_from_grid


def open_map():
    return occupancy_grid_from_grid(Grid(np.zeros((20, 20), np.int8), frame=Frame(0.1, 0.0, 0.0, 0.0, "map")),
                                    Time(sec=1))


def _shifted(origin_x):
    msg = open_map()
    msg.info.origin.position.x = origin_x
    return msg


def _failure(diags, seen):
    return diags.wait_for(lambda m: m.status[0].level == DiagnosticStatus.ERROR, since=seen).status[0]


def test_hostile_requests_get_a_clear_failure_and_nothing_non_finite(ros):
    node = ros.start_planner()
    diags = ros.subscribe(DiagnosticArray, "/diagnostics")
    ros.publish_map(open_map())
    assert node.wait_for_maps(1, TIMEOUT)
    start = make_pose(0.25, 0.25)

    goal = make_pose(1.55, 1.55)
    goal.pose.orientation.z = float("nan")
    seen = diags.count()
    path = ros.call(start, goal)
    assert len(path.poses) == 0
    assert "orientation" in _failure(diags, seen).message

    goal = make_pose(1.55, 1.55)
    goal.pose.orientation.w = 0.0          # all zeros: no orientation given
    path = ros.call(start, goal)
    assert len(path.poses) >= 2
    for p in path.poses:
        q = p.pose.orientation
        assert all(math.isfinite(c) for c in (q.x, q.y, q.z, q.w))
        assert math.hypot(q.z, q.w) == pytest.approx(1.0)

    seen = diags.count()
    path = ros.call(start, make_pose(1.55, 1.55, frame="f" * 10_000))
    assert len(path.poses) == 0
    st = _failure(diags, seen)
    assert "frame_id is 10000 bytes long" in st.message and len(st.message) < 1000


def test_a_map_with_an_absurd_origin_is_rejected_and_the_previous_one_kept(ros):
    node = ros.start_planner()
    ros.publish_map(open_map())
    assert node.wait_for_maps(1, TIMEOUT)
    ros.publish_map(_shifted(1e308))
    assert node.wait_for_maps(2, TIMEOUT)
    assert node.maps_rejected == 1
    assert node.map_state.grid.frame.origin_x == 0.0
    path = ros.call(make_pose(0.25, 0.25), make_pose(1.55, 1.55))
    assert len(path.poses) >= 2
