"""The Nav2 server's map-side details, on an in-process node: is_path_valid's TF use, costmap parameters."""

import math
import time

import numpy as np
import pytest

pytest.importorskip("nav2_msgs", reason="make venv builds nav2_msgs into .venv")

from nav2_msgs.msg import Costmap  # noqa: E402
from nav2_msgs.srv import IsPathValid  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
from ros_harness import TIMEOUT, make_pose, msg_blocked, msg_world_to_cell  # noqa: E402
from test_nav2 import world_map  # noqa: E402

from illm_planner.ros.nav2_server import COSTMAP_QOS  # noqa: E402
from illm_planner.ros.tf_listener import TransformError  # noqa: E402
from msg_adapters.costmap import grid_from_costmap  # noqa: E402


class CountingTf:
    """map <- odom as test_nav2's broadcaster has it (rotated 90 degrees), no robot; lookups counted."""

    def __init__(self):
        self.lookups = []

    def lookup(self, target, source, timeout):
        self.lookups.append(source)
        if (target, source) != ("map", "odom"):
            raise TransformError(f"no transform {target} <- {source}")
        return (2.0, 1.0, 0.0), (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))

    def destroy(self):
        pass


def wait_map(node, pred=lambda state: state is not None):
    deadline = time.monotonic() + TIMEOUT
    while not pred(node.map_state):
        assert time.monotonic() < deadline, "the map never arrived"
        time.sleep(0.05)


def test_is_path_valid_looks_up_the_paths_frame_once_with_the_same_answers(ros):
    node = ros.start_planner({"learning": False, "waypoint_source": "none"})
    msg = world_map()
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    nav2 = node._nav2
    real, nav2._tf = nav2._tf, CountingTf()
    try:
        # Along -y of odom = +x of the map at map y = 1: through the wall at x = 3 and both
        # sides of the closed box (x = 4.5 and 5.5). Poses without a frame are in the header's
        # (odom), some name odom themselves, a few are in the map frame already.
        path = Path()
        path.header.frame_id = "odom"
        path.poses = [make_pose(0.05, -0.05 - 0.1 * i, frame=("" if i % 3 else "odom")) for i in range(40)]
        path.poses += [make_pose(3.05, 1.0, frame="map"), make_pose(1.0, 1.0, frame="map")]
        in_map = [(2.05 + 0.1 * i, 1.05) for i in range(40)] + [(3.05, 1.0), (1.0, 1.0)]
        expected = [i for i, (x, y) in enumerate(in_map) if msg_blocked(msg, *msg_world_to_cell(msg, x, y))]
        assert len(expected) >= 3    # the wall and the box walls
        response = nav2._is_path_valid(IsPathValid.Request(path=path), IsPathValid.Response())
        assert list(response.invalid_pose_indices) == expected and not response.is_valid
        # One lookup for the path's frame (before: one per pose, 40), one for the robot.
        assert nav2._tf.lookups.count("odom") == 1, nav2._tf.lookups
        assert nav2._tf.lookups.count("base_link") == 1
    finally:
        nav2._tf = real


def graded_gap_costmap() -> Costmap:
    """60 x 60 at 0.1 m: a lethal wall at x = 3.0 whose only gap (y 4.0..4.5) is graded cost 200."""
    cm = Costmap()
    cm.header.frame_id = "map"
    cm.metadata.resolution, cm.metadata.size_x, cm.metadata.size_y = 0.1, 60, 60
    data = np.zeros((60, 60), dtype=np.uint8)
    data[:, 30] = 254
    data[40:45, 30] = 200
    cm.data = data.tobytes()
    return cm


def test_a_map_policy_change_converts_the_costmap_again_instead_of_inflating_it(ros):
    node = ros.start_planner({"learning": False, "waypoint_source": "none", "costmap_topic": "test_costmap"})
    pub = ros.client_node.create_publisher(Costmap, "test_costmap", COSTMAP_QOS)
    msg = graded_gap_costmap()
    pub.publish(msg)
    wait_map(node)
    start, goal = (1.0, 2.0), (4.0, 2.0)
    assert len(ros.call(start, goal).poses) >= 2
    # A Nav2 costmap is inflated already: robot_radius does not close its 5-cell gap (before:
    # the grid was re-inflated by 3 cells and the goal had no path).
    assert ros.set_parameters({"robot_radius": 0.3})[0].successful
    wait_map(node, lambda state: state.grid is not None and node.config.robot_radius == 0.3)
    assert np.array_equal(node.map_state.grid.blocked, grid_from_costmap(msg).blocked)
    assert len(ros.call(start, goal).poses) >= 2
    # A lower threshold maps the graded costs below it again (before: the values mapped for
    # 65 were kept, cost 200 became 51 >= 30, an obstacle, and the gap closed).
    assert ros.set_parameters({"occupied_threshold": 30})[0].successful
    again = grid_from_costmap(msg, occupied_threshold=30)
    assert np.array_equal(node.map_state.grid.values, again.values)
    assert np.array_equal(node.map_state.grid.blocked, again.blocked)
    path = ros.call(start, goal)
    assert any(3.0 <= p.pose.position.x < 3.1 and 4.0 <= p.pose.position.y < 4.5 for p in path.poses)
