"""What the installed node answers, pose by pose (issue 18, items 11 and 12), in its own process."""

import math

import numpy as np
import pytest
from geometry_msgs.msg import Quaternion
from ros_harness import TIMEOUT, make_pose
from test_node_hardening import grid_msg, node_process  # noqa: F401 - the fixture


def _yaw(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def test_the_first_pose_faces_along_the_path_and_an_extreme_goal_quaternion_survives(ros, node_process):  # noqa: F811
    node = node_process()
    assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
    ros.publish_map(grid_msg(np.zeros((20, 40), dtype=np.int8)))
    assert node.wait_for_line("map 1 accepted", TIMEOUT), node.output[-2000:]
    # A straight run towards -x, the start near its cell's corner (cell (30, 10), centre 2.4 cm off
    # in x and y; 1 mm in, since the map's float32 resolution moves exact cell borders): the first
    # pose used to face the next point from there, 137 degrees.
    goal = make_pose(0.525, 0.525)
    goal.pose.orientation = Quaternion(x=1e308, y=1e308, z=0.0, w=0.0)
    path = ros.call(make_pose(1.501, 0.501), goal)
    assert len(path.poses) >= 3
    first = path.poses[0].pose
    assert (first.position.x, first.position.y) == (1.501, 0.501)
    assert abs(math.remainder(_yaw(first.orientation) - math.pi, 2 * math.pi)) < 1e-6
    o = path.poses[-1].pose.orientation
    assert (o.x, o.y, o.z, o.w) == pytest.approx((0.5 ** 0.5, 0.5 ** 0.5, 0.0, 0.0))


def test_plan_is_latched_for_a_subscriber_that_comes_after_the_plans(ros):
    """With nobody on ``plan`` the node keeps the last plan unsent; a late subscriber still gets it."""
    from nav_msgs.msg import Path

    from illm_planner.ros.node import LATCHED_QOS

    for sub in list(ros.client_node.subscriptions):
        if sub.topic_name == "/plan":
            ros.client_node.destroy_subscription(sub)
    node = ros.start_planner()
    ros.publish_map(grid_msg(np.zeros((20, 40), dtype=np.int8)))
    assert node.wait_for_maps(1, TIMEOUT)
    ros.call((0.525, 0.525), (1.025, 0.525))
    second = ros.call((0.525, 0.525), (1.525, 0.775))
    assert len(second.poses) >= 2
    late = ros.subscribe(Path, "plan", LATCHED_QOS)
    got = late.wait_for(lambda m: len(m.poses) == len(second.poses))
    assert got.poses[-1].pose.position.x == second.poses[-1].pose.position.x
    third = ros.call((0.525, 0.525), (0.525, 0.775))       # subscribed now: published at once
    late.wait_for(lambda m: len(m.poses) == len(third.poses) and m.poses[-1].pose.position.y == 0.775)
    assert len(late.messages) == 2
