"""The illm_planner node over real rclpy: map topic in, plan_path service out.

Each test gets its own Context and executor thread (see ros_harness.py);
conftest.py keeps discovery on localhost in a per-run domain.
"""

import math
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path as FsPath

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ros_harness import (
    TIMEOUT,
    assert_path_collision_free,
    assert_path_matches_request,
    make_pose,
    msg_blocked,
    msg_cell_to_world,
    msg_world_to_cell,
    wait_future,
)
from visualization_msgs.msg import MarkerArray

from illm_planner.config import ConfigError, PlannerConfig
from illm_planner.core.grid import Frame, Grid
from illm_planner.ros.node import LATCHED_QOS, IllmPlannerNode
from msg_adapters import DIAGNOSTIC_NAME, occupancy_grid_from_grid

REPO = FsPath(__file__).resolve().parents[2]




# --------------------------------------------------------------------------- maps
def warehouse_values(w=48, h=36):
    v = np.zeros((h, w), dtype=np.int8)
    v[0:28, 20] = 100          # wall with a gap at the top
    v[8:36, 32] = 100          # wall with a gap at the bottom
    v[20:26, 5:10] = -1        # unknown block (blocked: allow_unknown is off)
    v[2:6, 26:30] = 40         # below the threshold: free
    v[30:33, 10:14] = 90       # occupied
    return v


def make_map(values, res=0.05, ox=-1.3, oy=2.7, yaw=0.6, frame="map", stamp=1):
    return occupancy_grid_from_grid(Grid(values, frame=Frame(res, ox, oy, yaw, frame)), Time(sec=stamp))


def pose_in_cell(msg, x, y, fx=0.3, fy=0.7, yaw=0.0, frame="map"):
    """A pose inside cell (x, y) but off its centre, in world coordinates."""
    cx, cy = msg_cell_to_world(msg, x, y)
    r = msg.info.resolution
    a = 2.0 * math.atan2(msg.info.origin.orientation.z, msg.info.origin.orientation.w)
    ox, oy = (fx - 0.5) * r, (fy - 0.5) * r
    return make_pose(cx + math.cos(a) * ox - math.sin(a) * oy, cy + math.sin(a) * ox + math.cos(a) * oy,
                     frame=frame, yaw=yaw)


def check_plan(path, msg, start, goal):
    assert len(path.poses) >= 2, "expected a path, got an empty one"
    assert_path_collision_free(path, msg)
    assert_path_matches_request(path, start, goal, msg.header.frame_id)


# --------------------------------------------------------------------------- planning through ROS
def test_plan_on_published_map_rotated_offset_origin(ros):
    node = ros.start_planner()
    diags = ros.subscribe(DiagnosticArray, "/diagnostics")
    markers = ros.subscribe(MarkerArray, "/illm_planner/waypoints", LATCHED_QOS)
    msg = make_map(warehouse_values())
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    start = pose_in_cell(msg, 4, 4, yaw=1.0)
    goal = pose_in_cell(msg, 42, 30, fx=0.9, fy=0.1, yaw=-2.5)
    assert msg_world_to_cell(msg, goal.pose.position.x, goal.pose.position.y) == (42, 30)
    path = ros.call(start, goal)
    check_plan(path, msg, start, goal)
    # It went around both walls: through the top gap of the first, the bottom gap of the second.
    cells = [msg_world_to_cell(msg, p.pose.position.x, p.pose.position.y) for p in path.poses]
    assert any(x == 20 and y >= 28 for x, y in cells)
    assert any(x == 32 and y < 8 for x, y in cells)
    # The last plan is published on `plan`, with waypoints and diagnostics.
    latched = ros.plans.wait_for(lambda m: len(m.poses) == len(path.poses))
    assert latched.poses[-1].pose.position.x == goal.pose.position.x
    st = diags.wait_for(lambda m: m.status and m.status[0].name == DIAGNOSTIC_NAME).status[0]
    kv = {v.key: v.value for v in st.values}
    assert st.level in (DiagnosticStatus.OK, DiagnosticStatus.WARN)
    for key in ("source", "fallback", "waypoints_raw", "waypoints_selected", "llm_ms", "search_ms",
                "expansions", "length_m"):
        assert key in kv
    assert kv["source"] == "coarse"
    # smooth (the default): the taut path resampled at the map resolution, one pose per cell length.
    xy = np.array([[p.pose.position.x, p.pose.position.y] for p in path.poses])
    assert np.hypot(*np.diff(xy, axis=0).T).max() <= 0.05 + 1e-9
    assert len(path.poses) > int(kv["path_cells"]) * 0.5
    assert float(kv["length_m"]) == pytest.approx(float(kv["length_cells"]) * 0.05, rel=1e-3)
    assert float(kv["cost"]) == pytest.approx(float(kv["length_cells"]), rel=1e-3)  # cost_weight 0
    # Metres: at least one 0.05 m cell from every wall.
    assert float(kv["min_clearance"]) >= 0.05 and float(kv["mean_clearance"]) >= float(kv["min_clearance"])
    m = markers.wait_for(lambda a: len(a.markers) == 4).markers
    assert [x.ns for x in m[1:]] == ["raw", "valid", "selected"]
    assert all(x.header.frame_id == "map" for x in m)


def test_unsmoothed_plan_is_the_grid_path_and_costs_reshape_it(ros):
    from rclpy.parameter import Parameter
    node = ros.start_planner({"smooth": False})
    diags = ros.subscribe(DiagnosticArray, "/diagnostics")
    msg = make_map(warehouse_values())
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    start = pose_in_cell(msg, 4, 4)
    goal = pose_in_cell(msg, 42, 30)
    binary = ros.call(start, goal)
    check_plan(binary, msg, start, goal)
    kv = {v.key: v.value for v in diags.wait_for(lambda m: m.status and m.status[0].name == DIAGNOSTIC_NAME)
          .status[0].values}
    assert int(kv["path_cells"]) == len(binary.poses)
    # A soft inflation layer with a cost weight keeps the path further from the walls.
    res = node.set_parameters([Parameter("inflation_radius", value=0.3), Parameter("cost_weight", value=3.0)])
    assert all(r.successful for r in res)
    assert node.map_state.grid.has_costs
    costed = ros.call(start, goal)
    check_plan(costed, msg, start, goal)
    grid = node.map_state.grid
    def mean_clearance(path):
        cells = [msg_world_to_cell(msg, p.pose.position.x, p.pose.position.y) for p in path.poses]
        return float(np.mean([grid.clearance[y, x] for x, y in cells]))
    assert mean_clearance(costed) > mean_clearance(binary)
    # cost_weight alone only weighs the costs the grid has: the grid is not built again.
    assert all(r.successful for r in node.set_parameters([Parameter("cost_weight", value=1.0)]))
    assert node.map_state.grid is grid and "costs" in grid._cache
    check_plan(ros.call(start, goal), msg, start, goal)


def test_node_started_after_the_map_still_plans(ros):
    msg = make_map(warehouse_values(), yaw=0.0, ox=3.0, oy=-1.0)
    ros.publish_map(msg)  # nobody listens yet: transient local keeps it for the late node
    node = ros.start_planner()
    assert node.wait_for_maps(1, TIMEOUT)
    start, goal = pose_in_cell(msg, 2, 30), pose_in_cell(msg, 45, 2, yaw=0.5)
    check_plan(ros.call(start, goal), msg, start, goal)


def test_replaced_map_is_used_for_the_next_call(ros):
    node = ros.start_planner()
    a = make_map(np.zeros((20, 30), dtype=np.int8), yaw=0.0, ox=0.0, oy=0.0, stamp=1)
    ros.publish_map(a)
    assert node.wait_for_maps(1, TIMEOUT)
    start, goal = pose_in_cell(a, 2, 10), pose_in_cell(a, 27, 10)
    first = ros.call(start, goal)
    check_plan(first, a, start, goal)
    assert all(msg_world_to_cell(a, p.pose.position.x, p.pose.position.y)[1] == 10 for p in first.poses)
    # The new map walls off row 10 except through a gap near the top.
    v = np.zeros((20, 30), dtype=np.int8)
    v[0:17, 15] = 100
    b = make_map(v, yaw=0.0, ox=0.0, oy=0.0, stamp=2)
    ros.publish_map(b)
    assert node.wait_for_maps(2, TIMEOUT)
    assert node.map_state.generation == 2 and node.map_state.header.stamp.sec == 2
    second = ros.call(start, goal)
    check_plan(second, b, start, goal)
    assert any(msg_world_to_cell(b, p.pose.position.x, p.pose.position.y)[1] >= 17 for p in second.poses)


def failure_map():
    v = np.zeros((30, 40), dtype=np.int8)
    v[10:20, 10:20] = 100       # a block: start/goal inside are occupied
    v[2:8, 30] = 100            # an enclosed pocket around (33, 4)
    v[2:8, 36] = 100
    v[2, 30:37] = 100
    v[7, 30:37] = 100
    return make_map(v, yaw=0.3, ox=0.5, oy=-0.5)


def test_every_failure_gives_an_empty_path_and_the_node_keeps_serving(ros):
    node = ros.start_planner()
    diags = ros.subscribe(DiagnosticArray, "/diagnostics")

    def assert_fails(error, s, g, tol=0.0):
        """An empty path in the map frame, and the ERROR diagnostic names the reason."""
        seen = diags.count()
        path = ros.call(s, g, tol)
        assert len(path.poses) == 0, error
        assert path.header.frame_id == "map"
        st = diags.wait_for(lambda m: m.status[0].level == DiagnosticStatus.ERROR, since=seen).status[0]
        assert st.message.startswith(f"no plan: {error}:"), (error, st.message)

    msg = failure_map()
    assert_fails("NoMapError", pose_in_cell(msg, 1, 1), pose_in_cell(msg, 5, 5))
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    good_start, good_goal = pose_in_cell(msg, 2, 25), pose_in_cell(msg, 38, 25)

    def ok():
        check_plan(ros.call(good_start, good_goal), msg, good_start, good_goal)

    ok()
    off = make_pose(-50.0, -50.0)
    cases = [  # (expected error, start, goal, tolerance in m)
        ("OutOfBoundsError", off, good_goal, 0.0),                                   # start off the map
        ("OutOfBoundsError", good_start, off, 0.0),                                  # goal off the map
        ("StartOccupiedError", pose_in_cell(msg, 15, 15), good_goal, 0.0),
        ("GoalOccupiedError", good_start, pose_in_cell(msg, 15, 15), 0.1),           # beyond tolerance
        ("NoPathError", good_start, pose_in_cell(msg, 33, 4), 0.0),                  # enclosed pocket
        ("FrameMismatchError", pose_in_cell(msg, 2, 25, frame="odom"), good_goal, 0.0),
        ("FrameMismatchError", good_start, pose_in_cell(msg, 38, 25, frame="base_link"), 0.0),
        ("InputError", good_start, good_goal, -1.0),                                 # negative tolerance
        ("InputError", good_start, good_goal, float("nan")),
    ]
    for error, s, g, tol in cases:
        assert_fails(error, s, g, tol)
        ok()
    # search limit, via the parameter service
    res = ros.set_parameters({"max_expansions": 3})
    assert res[0].successful, res[0].reason
    assert_fails("SearchLimitError", good_start, good_goal)
    assert ros.set_parameters({"max_expansions": 0})[0].successful
    ok()


def test_goal_occupied_within_tolerance_ends_next_to_it(ros):
    node = ros.start_planner()
    msg = failure_map()
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    start = pose_in_cell(msg, 2, 25)
    goal = pose_in_cell(msg, 10, 15, yaw=0.4)  # just inside the block's left edge
    path = ros.call(start, goal, tolerance=0.12)  # 2.4 cells at 0.05 m
    assert len(path.poses) >= 2
    assert_path_collision_free(path, msg)
    last = path.poses[-1].pose.position
    lx, ly = msg_world_to_cell(msg, last.x, last.y)
    assert not msg_blocked(msg, lx, ly) and math.hypot(lx - 10, ly - 15) <= 2.4
    assert abs(math.atan2(path.poses[-1].pose.orientation.z, path.poses[-1].pose.orientation.w) * 2 - 0.4) < 1e-6
    # A default tolerance parameter in metres applies when the request says 0.
    assert len(ros.call(start, goal).poses) == 0
    assert ros.set_parameters({"default_tolerance": 0.12})[0].successful
    assert len(ros.call(start, goal).poses) >= 2


def test_malformed_maps_are_rejected_and_the_previous_map_stays(ros):
    node = ros.start_planner()
    bad_first = make_map(warehouse_values())
    bad_first.info.resolution = 0.0
    ros.publish_map(bad_first)
    assert node.wait_for_maps(1, TIMEOUT)
    assert node.map_state is None and node.maps_rejected == 1

    good = make_map(warehouse_values())
    ros.publish_map(good)
    assert node.wait_for_maps(2, TIMEOUT)
    start, goal = pose_in_cell(good, 4, 4), pose_in_cell(good, 42, 30)
    check_plan(ros.call(start, goal), good, start, goal)

    def broken(kind):
        m = make_map(np.zeros((36, 48), dtype=np.int8))  # free everywhere: would change the path
        if kind == "size":
            m.info.width = 47
        elif kind == "resolution":
            m.info.resolution = float("nan")
        elif kind == "quaternion":
            m.info.origin.orientation.w = 3.0
        elif kind == "values":
            m.data[100] = 120
        elif kind == "frame":
            m.header.frame_id = ""
        elif kind == "origin":
            m.info.origin.position.x = float("inf")
        return m

    kinds = ["size", "resolution", "quaternion", "values", "frame", "origin"]
    for i, kind in enumerate(kinds):
        ros.publish_map(broken(kind))
        assert node.wait_for_maps(3 + i, TIMEOUT), kind
    assert node.maps_rejected == 1 + len(kinds)
    assert node.map_state.generation == 1
    path = ros.call(start, goal)
    check_plan(path, good, start, goal)  # still avoids the walls of the good map


def test_eight_concurrent_calls_are_all_answered(ros):
    node = ros.start_planner()
    msg = make_map(warehouse_values())
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    pairs = [((4, 4), (42, 30)), ((42, 30), (4, 4)), ((1, 34), (46, 1)), ((15, 10), (25, 20)),
             ((2, 2), (18, 33)), ((46, 34), (22, 2)), ((27, 3), (40, 12)), ((1, 1), (1, 2))]
    reqs = [ros.request(pose_in_cell(msg, *s), pose_in_cell(msg, *g, yaw=0.1 * i)) for i, (s, g) in enumerate(pairs)]
    futures = [ros.client.call_async(r) for r in reqs]
    done = threading.Event()
    remaining = [len(futures)]
    lock = threading.Lock()

    def one_done(_f):
        with lock:
            remaining[0] -= 1
            if remaining[0] == 0:
                done.set()

    for f in futures:
        f.add_done_callback(one_done)
    assert done.wait(TIMEOUT * 2), f"{remaining[0]} of 8 calls unanswered"
    for req, f in zip(reqs, futures):
        check_plan(f.result().plan, msg, req.start, req.goal)


# --------------------------------------------------------------------------- LLM and learning
# Through both wall gaps, close enough to their ends that the route guard takes them (its route
# is shorter than the coarse sketch's).
LLM_ANSWER = "Generated Path: [[4, 4], [20, 29], [32, 6], [200, 200], [42, 30]]"


def diag_values(diags, seen):
    st = diags.wait_for(lambda m: m.status[0].name == DIAGNOSTIC_NAME, since=seen).status[0]
    return st, {v.key: v.value for v in st.values}


def test_llm_waypoints_through_the_node_and_fallback(ros):
    from llm_server import LLMServer, Reply, chat_reply

    with LLMServer([Reply(body=chat_reply(LLM_ANSWER)), Reply(body=chat_reply("I cannot plan this."))]) as server:
        node = ros.start_planner({"llm_base_url": server.url, "llm_model": "m", "waypoint_source": "llm",
                                  "learning": False})
        diags = ros.subscribe(DiagnosticArray, "/diagnostics")
        msg = make_map(warehouse_values())
        ros.publish_map(msg)
        assert node.wait_for_maps(1, TIMEOUT)
        start, goal = pose_in_cell(msg, 4, 4), pose_in_cell(msg, 42, 30, yaw=0.3)

        seen = diags.count()
        check_plan(ros.call(start, goal), msg, start, goal)
        st, kv = diag_values(diags, seen)
        assert st.level == DiagnosticStatus.OK
        assert kv["source"] == "llm" and kv["fallback"] == ""
        assert int(kv["waypoints_raw"]) >= 3 and 1 <= int(kv["waypoints_selected"]) <= 2
        assert float(kv["llm_ms"]) >= 0.0
        assert "off_map" in kv["dropped"] or int(kv["waypoints_valid"]) < int(kv["waypoints_raw"])
        assert len(server.requests) == 1 and server.requests[0].json["model"] == "m"

        # An unusable answer is a fallback to the coarse source, not a failure.
        seen = diags.count()
        check_plan(ros.call(start, goal), msg, start, goal)
        st, kv = diag_values(diags, seen)
        assert st.level == DiagnosticStatus.WARN
        assert kv["source"] == "coarse" and "LLM" in kv["fallback"]
        assert len(server.requests) == 2


class GatedLearning:
    """A real planner whose learn() waits for the test to open a gate."""

    def __init__(self, inner):
        self.inner = inner
        self.gate = threading.Event()
        self.started = threading.Event()

    def plan(self, *args, **kwargs):
        return self.inner.plan(*args, **kwargs)

    def learn(self, *args, **kwargs):
        self.started.set()
        assert self.gate.wait(TIMEOUT), "test never opened the learning gate"
        return self.inner.learn(*args, **kwargs)


def test_learning_writes_the_store_while_calls_go_on(ros, tmp_path):
    from llm_server import LLMServer, Reply, chat_reply

    from illm_planner.guidance.store import FewShotStore
    from illm_planner.planner import IllmPlanner
    from illm_planner.ros.learning_worker import LEARN_QUEUE_SIZE

    store = tmp_path / "fewshot.json"
    planners = []

    def factory(cfg):
        planners.append(GatedLearning(IllmPlanner(cfg)))
        return planners[-1]

    calls = LEARN_QUEUE_SIZE + 3
    with LLMServer([Reply(body=chat_reply(LLM_ANSWER)) for _ in range(calls)]) as server:
        node = ros.start_planner({"llm_base_url": server.url, "waypoint_source": "llm", "store_path": str(store),
                                  "theta_length": 1e6, "theta_time": 1e6, "theta_memory": 1e6},
                                 planner_factory=factory)
        gated = planners[-1]
        try:
            msg = make_map(warehouse_values())
            ros.publish_map(msg)
            assert node.wait_for_maps(1, TIMEOUT)
            start, goal = pose_in_cell(msg, 4, 4), pose_in_cell(msg, 42, 30)
            check_plan(ros.call(start, goal), msg, start, goal)
            assert gated.started.wait(TIMEOUT), "learning did not start"
            # Learning is busy (blocked): plans are still answered, and the bounded queue
            # refuses what it cannot hold instead of growing.
            for _ in range(calls - 1):
                check_plan(ros.call(start, goal), msg, start, goal)
            stats = node.learning_stats
            assert stats["enqueued"] == LEARN_QUEUE_SIZE + 1 and stats["dropped"] == calls - LEARN_QUEUE_SIZE - 1
            assert not store.exists()
        finally:
            gated.gate.set()
        assert node.wait_learning_idle(TIMEOUT * 2)
        assert node.last_learn_outcome.stored, node.last_learn_outcome.reason
        episodes = FewShotStore(store).load()
        assert 1 <= len(episodes) <= PlannerConfig().store_capacity
        assert episodes[-1]["path"][0] == [4, 4] and episodes[-1]["path"][-1] == [42, 30]


def test_a_nav2_goal_planned_with_the_llm_is_learnt_as_a_getplan_call_is(ros, tmp_path):
    pytest.importorskip("nav2_msgs", reason="the Nav2 interfaces are built by make venv")
    from llm_server import LLMServer, Reply, chat_reply
    from nav2_msgs.action import ComputePathToPose
    from ros_harness import SerialActionClient

    from illm_planner.guidance.store import FewShotStore

    store = tmp_path / "fewshot.json"
    with LLMServer([Reply(body=chat_reply(LLM_ANSWER))]) as server:
        node = ros.start_planner({"llm_base_url": server.url, "waypoint_source": "llm", "store_path": str(store),
                                  "theta_length": 1e6, "theta_time": 1e6, "theta_memory": 1e6})
        msg = make_map(warehouse_values())
        ros.publish_map(msg)
        assert node.wait_for_maps(1, TIMEOUT)
        client = SerialActionClient(ros.client_node, ComputePathToPose, "compute_path_to_pose")
        assert client.wait_for_server(timeout_sec=TIMEOUT)
        goal = ComputePathToPose.Goal(goal=pose_in_cell(msg, 42, 30), start=pose_in_cell(msg, 4, 4),
                                      use_start=True, planner_id="GridBased")
        handle = wait_future(client.send_goal_async(goal))
        assert handle.accepted
        result = wait_future(client.result_async(handle)).result
        assert result.error_code == 0 and result.path.poses, result
        assert node.wait_learning_idle(TIMEOUT * 2)
        assert node.learning_stats["enqueued"] == 1
        assert node.last_learn_outcome.stored, node.last_learn_outcome.reason
    episodes = FewShotStore(store).load()
    assert episodes[-1]["path"][0] == [4, 4] and episodes[-1]["path"][-1] == [42, 30]


# --------------------------------------------------------------------------- parameters
def test_invalid_parameter_set_is_rejected_with_a_reason(ros):
    node = ros.start_planner()
    before = node.config
    cases = {
        "waypoint_source": ("bogus", "waypoint_source must be one of"),
        # Read-only: a changed URL would receive the API key (issue 18, item 7).
        "llm_base_url": ("http://127.0.0.1:9/v1", "read-only"),
        "llm_api_key_env": ("HOME", "read-only"),
        "connectivity": (5, "connectivity"),
        "robot_radius": (-0.5, "robot_radius"),
        "select_count": (0, "select_count"),
        "map_topic": ("other_map", "read-only"),
    }
    for name, (value, words) in cases.items():
        res = ros.set_parameters({name: value})[0]
        assert not res.successful, name
        assert words in res.reason, (name, res.reason)
    # waypoint_source llm needs a URL: a cross-field check of validate_config.
    res = ros.set_parameters({"waypoint_source": "llm"})[0]
    assert not res.successful and "llm_base_url is empty" in res.reason
    assert node.config == before
    assert node.get_parameter("waypoint_source").value == "auto"
    # A valid change is applied and rebuilds the planner.
    old_planner = node.planner
    res = ros.set_parameters({"select_count": 3})[0]
    assert res.successful, res.reason
    assert node.config.select_count == 3 and node.planner is not old_planner


def recording_factory():
    """A planner factory that keeps every real IllmPlanner it builds, oldest first."""
    from illm_planner.planner import IllmPlanner

    planners = []

    def factory(cfg):
        planners.append(IllmPlanner(cfg))
        return planners[-1]

    return planners, factory


def test_parameter_change_closes_the_replaced_planner_and_destroy_closes_the_last(ros):
    from llm_server import LLMServer, Reply, chat_reply

    planners, factory = recording_factory()
    with LLMServer([Reply(body=chat_reply(LLM_ANSWER)) for _ in range(2)]) as server:
        node = ros.start_planner({"llm_base_url": server.url, "waypoint_source": "llm", "learning": False},
                                 planner_factory=factory)
        msg = make_map(warehouse_values())
        ros.publish_map(msg)
        assert node.wait_for_maps(1, TIMEOUT)
        start, goal = pose_in_cell(msg, 4, 4), pose_in_cell(msg, 42, 30)
        check_plan(ros.call(start, goal), msg, start, goal)
        # The executor thread that asked keeps its keep-alive session open.
        assert server.wait_until(lambda s: s.open_connections == 1, TIMEOUT)
        first = planners[-1]
        assert ros.set_parameters({"select_count": 3})[0].successful
        assert len(planners) == 2 and node.planner is planners[1]
        # Idle when replaced: closed at once, its connection with it.
        assert first.closed and not planners[1].closed
        assert server.wait_until(lambda s: s.open_connections == 0, TIMEOUT), server.open_connections
        # An unchanged value rebuilds nothing and closes nothing.
        assert ros.set_parameters({"select_count": 3})[0].successful
        assert len(planners) == 2 and not planners[1].closed
        check_plan(ros.call(start, goal), msg, start, goal)
        assert len(server.requests) == 2
        assert server.wait_until(lambda s: s.open_connections == 1, TIMEOUT)
        ros.executor.remove_node(node)
        node.destroy_node()
        assert planners[1].closed
        assert server.wait_until(lambda s: s.open_connections == 0, TIMEOUT), server.open_connections


def test_parameter_change_during_an_llm_call_closes_the_old_planner_after_it(ros):
    from llm_server import LLMServer, Reply, chat_reply

    planners, factory = recording_factory()
    gate = threading.Event()
    with LLMServer([Reply(body=chat_reply(LLM_ANSWER), gate=gate)]) as server:
        node = ros.start_planner({"llm_base_url": server.url, "waypoint_source": "llm", "learning": False},
                                 planner_factory=factory)
        diags = ros.subscribe(DiagnosticArray, "/diagnostics")
        msg = make_map(warehouse_values())
        ros.publish_map(msg)
        assert node.wait_for_maps(1, TIMEOUT)
        start, goal = pose_in_cell(msg, 4, 4), pose_in_cell(msg, 42, 30)
        seen = diags.count()
        try:
            future = ros.client.call_async(ros.request(start, goal))
            assert server.wait_until(lambda s: len(s.requests) == 1, TIMEOUT), "the LLM was never asked"
            # The callback answers while the call waits for the LLM (it would time out
            # if it waited for the call), and leaves the planner in use open.
            assert ros.set_parameters({"select_count": 3})[0].successful
            assert node.planner is planners[1]
            assert not planners[0].closed and not future.done()
        finally:
            gate.set()
        path = wait_future(future).plan
        check_plan(path, msg, start, goal)
        st, kv = diag_values(diags, seen)
        assert kv["source"] == "llm" and kv["fallback"] == ""
        # The call that used the old planner closed it on its way out.
        assert planners[0].closed and not planners[1].closed
        assert server.wait_until(lambda s: s.open_connections == 0, TIMEOUT), server.open_connections


def test_robot_radius_change_reinflates_the_current_map(ros):
    node = ros.start_planner()
    v = np.full((11, 30), 100, dtype=np.int8)
    v[3:8, :] = 0                      # a corridor 5 cells wide
    msg = make_map(v, res=0.1, yaw=0.0, ox=0.0, oy=0.0)
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    start, goal = pose_in_cell(msg, 1, 5, 0.5, 0.5), pose_in_cell(msg, 28, 5, 0.5, 0.5)
    check_plan(ros.call(start, goal), msg, start, goal)
    assert ros.set_parameters({"robot_radius": 0.25})[0].successful  # 3 cells: the corridor closes
    assert node.map_state.grid.inflation_radius == 3
    assert len(ros.call(start, goal).poses) == 0
    assert ros.set_parameters({"robot_radius": 0.2})[0].successful   # 2 cells: only the centre row
    path = ros.call(start, goal)
    assert len(path.poses) >= 2
    assert all(msg_world_to_cell(msg, p.pose.position.x, p.pose.position.y)[1] == 5 for p in path.poses)


def test_invalid_parameters_at_start_up_refuse_to_start(tmp_path):
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        for params, words in [
            ({"waypoint_source": "llm"}, "llm_base_url is empty"),
            ({"connectivity": 6}, "connectivity"),
            ({"time_limit": -1.0}, "time_limit"),
            ({"robot_radius": 1}, "robot_radius"),  # an integer for a double parameter
            ({"store_path": str(tmp_path)}, "not a regular file"),  # refused by the store, not by the check
            ({"planner_ids": [""]}, "planner_ids must be a non-empty list"),  # Nav2's, in the one table
            ({"transform_tolerance": 30.0}, "transform_tolerance"),
        ]:
            with pytest.raises(ConfigError, match=words):
                IllmPlannerNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        # The node names did not leak: a valid node can still be created in this context.
        node = IllmPlannerNode(context=ctx, parameter_overrides=[Parameter("select_count", value=4)])
        assert node.config.select_count == 4
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_params_file_holds_the_config_defaults():
    doc = yaml.safe_load((REPO / "config" / "illm_planner.yaml").read_text())
    params = doc["illm_planner"]["ros__parameters"]
    defaults = PlannerConfig()
    assert set(params) == set(defaults.__dataclass_fields__)
    for name, value in params.items():
        expected = getattr(defaults, name)
        if isinstance(expected, tuple):  # a string array is a YAML list
            expected = list(expected)
        assert value == expected and type(value) is type(expected), name


def test_params_file_is_accepted_by_the_node():
    """The YAML loads through rcl's own parser (--params-file) into the same config."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = IllmPlannerNode(context=ctx, cli_args=["--ros-args", "--params-file",
                                                      str(REPO / "config" / "illm_planner.yaml")])
        assert node.config == PlannerConfig()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_nav2_costmap_params_file_plans_on_a_costmap():
    """config/nav2_costmap.yaml: the costmap's 99/100 are obstacles, 1..98 costs the path avoids."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = IllmPlannerNode(context=ctx, cli_args=["--ros-args", "--params-file",
                                                      str(REPO / "config" / "nav2_costmap.yaml")])
        cfg = node.config
        assert cfg.map_topic == "global_costmap/costmap" and cfg.occupied_threshold == 99
        assert cfg.cost_weight > 0 and cfg.inflation_radius == 0.0 and cfg.robot_radius == 0.0
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    from illm_planner.planner import IllmPlanner
    # A costmap: a lethal wall, its inscribed band (99) and a cost gradient; a cheap detour exists.
    v = np.zeros((30, 40), np.int8)
    v[10:20, 5:35] = 60
    v[14:16, 5:35] = 99
    v[14:16, 15:25] = 100
    v[5, 2] = -1
    grid = Grid(v, occupied_threshold=cfg.occupied_threshold, allow_unknown=cfg.allow_unknown)
    assert grid.blocked[14, 20] and grid.blocked[14, 6] and not grid.blocked[12, 20]
    assert grid.costs[12, 20] == 60 and not grid.blocked[5, 2]
    with IllmPlanner(cfg.replace(waypoint_source="none")) as p:
        res = p.plan(grid, (20, 2), (20, 27))
    assert res.cost <= res.length * 1.3  # around the costly band, not through it
    assert not grid.blocked[res.path[:, 1], res.path[:, 0]].any()


# --------------------------------------------------------------------------- main() and shutdown
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_main_shuts_down_cleanly_on_a_signal(sig):
    env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0")
    proc = subprocess.Popen([sys.executable, "-m", "illm_planner.ros.node"], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    ready = threading.Event()

    def read():
        for line in proc.stdout:
            lines.append(line)
            if "ready in" in line:
                ready.set()
        ready.set()  # EOF: the process ended (the assertion below says whether it was ready)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert ready.wait(TIMEOUT * 2) and proc.poll() is None, "node never became ready:\n" + "".join(lines)
        proc.send_signal(sig)
        rc = proc.wait(TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(TIMEOUT)
    reader.join(TIMEOUT)
    out = "".join(lines)
    assert rc == 0, out
    assert "Traceback" not in out, out


# A SIGTERM whose handler runs where Python ignores exceptions (here a __del__; in the node it was
# an import's module-lock callback during configure): start-up goes on and the process must still stop.
_SIGNAL_IN_START_UP = """
import os, signal, sys
from rclpy.node import Node
from illm_planner.ros.run import run_node

class SignalWhileDeleted:
    def __del__(self):
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(10000):  # the handler runs between these bytecodes, inside __del__
            pass

def make_node():
    node = Node("signal_during_start_up")
    SignalWhileDeleted()
    return node

sys.exit(run_node(make_node, logger_name="signal_during_start_up", grace=1.0))
"""


def test_a_signal_during_start_up_is_never_lost():
    proc = subprocess.run([sys.executable, "-c", _SIGNAL_IN_START_UP], cwd=REPO, capture_output=True, text=True,
                          timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Exception ignored" not in proc.stderr, proc.stderr


def test_main_refuses_invalid_parameters():
    proc = subprocess.run([sys.executable, "-m", "illm_planner.ros.node", "--ros-args", "-p", "connectivity:=6"],
                          cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT * 2)
    assert proc.returncode == 2
    assert "connectivity" in proc.stdout + proc.stderr and "Traceback" not in proc.stderr
