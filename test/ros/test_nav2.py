"""The node as Nav2's planner_server (issue 16), driven as Nav2 drives it, launch-free.

The node runs in its own process as ``planner_server`` (``-r __node:=planner_server``)
with ``autostart`` false. This test plays nav2_lifecycle_manager (change_state
by transition id only, get_state, the bond heartbeats on ``bond``) and
bt_navigator (ComputePathToPose with ``use_start`` false and planner_id
GridBased, the robot pose from a TF broadcaster: a rotated map -> odom on
/tf_static and odom -> base_link on /tf). Tests run in file order on one
node process.

Both sides live in namespace :data:`NS` (as a namespaced Nav2 bringup), so no
other planner node on the domain (an autostarted one serves
``/compute_path_to_pose`` too) can answer in this one's place.
"""

import math
import threading
import time
import uuid

import numpy as np
import pytest

nav2_msgs = pytest.importorskip("nav2_msgs", reason="make venv builds nav2_msgs into .venv")

import rclpy  # noqa: E402
from action_msgs.msg import GoalStatus  # noqa: E402
from bond.msg import Status  # noqa: E402
from geometry_msgs.msg import TransformStamped  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from nav2_msgs.action import ComputePathThroughPoses, ComputePathToPose  # noqa: E402
from nav2_msgs.msg import Costmap  # noqa: E402
from nav2_msgs.srv import ClearEntireCostmap, IsPathValid  # noqa: E402
from nav_msgs.msg import OccupancyGrid, Path  # noqa: E402
from nav_msgs.srv import GetPlan  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_harness import TIMEOUT, Collector, SerialActionClient, make_pose, wait_future  # noqa: E402
from test_node_hardening import NodeProcess  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from illm_planner.core.grid import Frame, Grid  # noqa: E402
from illm_planner.ros.node import MAP_QOS  # noqa: E402
from msg_adapters import occupancy_grid_from_grid, quaternion_from_yaw  # noqa: E402

NODE = "planner_server"
NS = "/nav2_harness"
R = ComputePathToPose.Result
RT = ComputePathThroughPoses.Result
#: map -> odom (static, rotated) and odom -> base_link (dynamic): the robot stands at
#: odom (1, 0) facing +x of odom, i.e. map (2 + 0, 1 + 1) = (2, 2), yaw 90 degrees.
MAP_ODOM = (2.0, 1.0, math.pi / 2)
ODOM_BASE = (1.0, 0.0, 0.0)
ROBOT_IN_MAP = (2.0, 2.0)
RES = 0.1


def world_map() -> OccupancyGrid:
    """60 x 60 cells at 0.1 m, origin (0, 0): a wall x = 30 with a gap at the top, a closed box."""
    v = np.zeros((60, 60), dtype=np.int8)
    v[0:50, 30] = 100          # wall, gap at y >= 50
    v[5:15, 45] = v[5:15, 55] = 100   # box x 45..55, y 5..15 (closed)
    v[5, 45:56] = v[15, 45:56] = 100
    return occupancy_grid_from_grid(Grid(v, frame=Frame(resolution=RES, frame_id="map")))


def big_map() -> OccupancyGrid:
    """1500 x 1500 open cells with a closed box: planning into it searches the whole map."""
    v = np.zeros((1500, 1500), dtype=np.int8)
    v[1400:1420, 1400] = v[1400:1420, 1420] = 100
    v[1400, 1400:1421] = v[1420, 1400:1421] = 100
    return occupancy_grid_from_grid(Grid(v, frame=Frame(resolution=RES, frame_id="map")))


def transform(parent, child, x, y, yaw, stamp) -> TransformStamped:
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id, t.header.stamp = parent, child, stamp
    t.transform.translation.x, t.transform.translation.y = x, y
    t.transform.rotation = quaternion_from_yaw(yaw)
    return t


class Nav2Side:
    """The lifecycle manager's and bt_navigator's side, in a private context."""

    def __init__(self, namespace: str = NS, node: str = NODE):
        self.context = Context()
        rclpy.init(context=self.context)
        # Relative names below resolve in ``namespace``, as the node's own do.
        self.node = rclpy.create_node("nav2_side", namespace=namespace, context=self.context)
        n = self.node
        self.change = n.create_client(ChangeState, f"{node}/change_state")
        self.get = n.create_client(GetState, f"{node}/get_state")
        self.to_pose = SerialActionClient(n, ComputePathToPose, "compute_path_to_pose")
        self.through = SerialActionClient(n, ComputePathThroughPoses, "compute_path_through_poses")
        self.valid = n.create_client(IsPathValid, "is_path_valid")
        self.clear = n.create_client(ClearEntireCostmap, "global_costmap/clear_entirely_global_costmap")
        self.get_plan = n.create_client(GetPlan, f"{node}/plan_path")
        self.map_pub = n.create_publisher(OccupancyGrid, "map", MAP_QOS)
        self.costmap_pub = n.create_publisher(Costmap, "/global_costmap/costmap_raw", MAP_QOS)
        self.bond_pub = n.create_publisher(Status, "bond", 10)
        self.bond_in = Collector()
        n.create_subscription(Status, "bond", self.bond_in, 100)
        self.instance = str(uuid.uuid4())
        static_qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.tf_static = n.create_publisher(TFMessage, "/tf_static", static_qos)
        self.tf = n.create_publisher(TFMessage, "/tf", 100)
        self.tf_timer = None
        self.heartbeat = n.create_timer(0.1, self._heartbeat)
        self.executor = MultiThreadedExecutor(num_threads=3, context=self.context)
        self.executor.add_node(n)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - shutdown races end the spin
            pass

    def _heartbeat(self):
        self.bond_pub.publish(Status(id=NODE, instance_id=self.instance, active=True,
                                     heartbeat_timeout=4.0, heartbeat_period=0.1))

    def start_tf(self):
        stamp = self.node.get_clock().now().to_msg()
        self.tf_static.publish(TFMessage(transforms=[transform("map", "odom", *MAP_ODOM, stamp)]))

        def tick():
            self.tf.publish(TFMessage(transforms=[
                transform("odom", "base_link", *ODOM_BASE, self.node.get_clock().now().to_msg())]))
        self.tf_timer = self.node.create_timer(0.05, tick)

    def transition(self, transition_id: int) -> bool:
        assert self.change.wait_for_service(timeout_sec=TIMEOUT)
        # Id only, no label: what nav2_lifecycle_manager sends.
        req = ChangeState.Request(transition=Transition(id=transition_id))
        return wait_future(self.change.call_async(req)).success

    def state(self) -> str:
        assert self.get.wait_for_service(timeout_sec=TIMEOUT)
        return wait_future(self.get.call_async(GetState.Request())).current_state.label

    def send(self, client, goal):
        """Send a goal; returns the goal handle (None when rejected)."""
        assert client.wait_for_server(timeout_sec=TIMEOUT)
        handle = wait_future(client.send_goal_async(goal))
        return handle if handle.accepted else None

    def plan(self, client, goal):
        handle = self.send(client, goal)
        assert handle is not None, "goal rejected"
        res = wait_future(client.result_async(handle), TIMEOUT * 2)
        return res.status, res.result

    def set_parameters(self, **params):
        client = AsyncParameterClient(self.node, f"{NS}/{NODE}")
        assert client.wait_for_services(timeout_sec=TIMEOUT)
        results = wait_future(client.set_parameters([Parameter(k, value=v) for k, v in params.items()]))
        assert all(r.successful for r in results.results), results

    def close(self):
        self.executor.shutdown(timeout_sec=TIMEOUT)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
        self.thread.join(TIMEOUT)


@pytest.fixture(scope="module")
def nav2():
    # Compile (or load) the search kernels here first: on a fresh clone their on-disk cache is
    # empty and the node process would spend its start-up wait compiling them.
    from illm_planner.core.search import warmup
    warmup()
    proc = NodeProcess("autostart:=false", "costmap_topic:=/global_costmap/costmap_raw", "waypoint_source:=none",
                       "time_limit:=0.0",
                       prelude=f"import sys; sys.argv += ['-r', '__node:={NODE}', '-r', '__ns:={NS}']")
    side = Nav2Side()
    try:
        yield side, proc
    finally:
        side.close()
        rc, _ = proc.stop()
        proc.kill()
        assert rc == 0, proc.output


def to_pose_goal(x, y, frame="map", planner_id="GridBased", start=None):
    g = ComputePathToPose.Goal(goal=make_pose(x, y, frame), planner_id=planner_id)
    if start is not None:
        g.start, g.use_start = make_pose(*start), True
    return g


def xy(pose_stamped):
    return pose_stamped.pose.position.x, pose_stamped.pose.position.y


# -- lifecycle -----------------------------------------------------------------------------
def test_waits_unconfigured_and_survives_a_transition_its_state_lacks(nav2):
    side, proc = nav2
    assert side.state() == "unconfigured"
    # rclpy 7.1 alone lets an RCLError out of the executor here and the process dies.
    assert side.transition(Transition.TRANSITION_ACTIVATE) is False
    assert side.transition(Transition.TRANSITION_DEACTIVATE) is False
    assert side.state() == "unconfigured" and proc.proc.poll() is None
    # Not active: GetPlan answers an empty path, the actions do not exist yet.
    assert side.get_plan.wait_for_service(timeout_sec=TIMEOUT)
    plan = wait_future(side.get_plan.call_async(GetPlan.Request(start=make_pose(1, 1), goal=make_pose(2, 1)))).plan
    assert plan.poses == []
    assert proc.wait_for_line("NotActiveError", TIMEOUT)


def test_configure_then_goals_rejected_until_activated_then_bond(nav2):
    side, proc = nav2
    assert side.transition(Transition.TRANSITION_CONFIGURE) is True
    assert side.state() == "inactive"
    assert side.send(side.to_pose, to_pose_goal(1, 1)) is None
    since = side.bond_in.count()
    assert side.transition(Transition.TRANSITION_ACTIVATE) is True
    assert side.state() == "active"
    # Within the lifecycle manager's bond_timeout / 2 (4 s): a heartbeat of the node's own instance.
    beat = side.bond_in.wait_for(lambda m: m.id == NODE and m.instance_id != side.instance and m.active,
                                 timeout=4.0, since=since)
    assert beat.heartbeat_period > 0


# -- ComputePathToPose -----------------------------------------------------------------------
def test_no_map_and_no_tf_are_unknown_and_tf_error(nav2):
    side, _ = nav2
    status, res = side.plan(side.to_pose, to_pose_goal(1, 1, start=(0.5, 0.5)))
    assert status == GoalStatus.STATUS_ABORTED and res.error_code == R.UNKNOWN and "no map" in res.error_msg
    side.map_pub.publish(world_map())
    time.sleep(1.0)
    status, res = side.plan(side.to_pose, to_pose_goal(1, 1))     # use_start false, no TF yet
    assert status == GoalStatus.STATUS_ABORTED and res.error_code == R.TF_ERROR, res
    assert "base_link" in res.error_msg
    assert res.planning_time.sec > 0 or res.planning_time.nanosec > 0


def test_bt_navigator_goal_plans_from_the_robot_pose_in_tf(nav2):
    side, _ = nav2
    side.start_tf()
    time.sleep(1.0)  # a robot's TF is flowing before bt_navigator plans
    status, res = side.plan(side.to_pose, to_pose_goal(1.0, 5.5))
    assert status == GoalStatus.STATUS_SUCCEEDED, res
    assert res.error_code == R.NONE and res.error_msg == ""
    assert res.path.header.frame_id == "map"
    first, last = xy(res.path.poses[0]), xy(res.path.poses[-1])
    # Robot at map (2, 2) through the rotated map -> odom: a chain composed wrongly misses by metres.
    assert math.dist(first, ROBOT_IN_MAP) < RES
    assert math.dist(last, (1.0, 5.5)) < RES
    assert res.planning_time.sec > 0 or res.planning_time.nanosec > 0


def test_goal_in_odom_is_transformed_and_an_unknown_frame_is_tf_error(nav2):
    side, _ = nav2
    # odom (3, 0) = map (2 - 0, 1 + 3) = (2, 4).
    status, res = side.plan(side.to_pose, to_pose_goal(3.0, 0.0, frame="odom"))
    assert status == GoalStatus.STATUS_SUCCEEDED, res
    assert math.dist(xy(res.path.poses[-1]), (2.0, 4.0)) < RES
    status, res = side.plan(side.to_pose, to_pose_goal(1.0, 1.0, frame="nowhere"))
    assert (status, res.error_code) == (GoalStatus.STATUS_ABORTED, R.TF_ERROR) and "nowhere" in res.error_msg


@pytest.mark.parametrize("goal, code, words", [
    (to_pose_goal(1, 1, planner_id="NavFn"), R.INVALID_PLANNER, "NavFn"),
    (to_pose_goal(1, 1, start=(-1, 1)), R.START_OUTSIDE_MAP, "start"),
    (to_pose_goal(9, 1, start=(1, 1)), R.GOAL_OUTSIDE_MAP, "goal"),
    (to_pose_goal(1, 1, start=(3.05, 1)), R.START_OCCUPIED, "start"),
    (to_pose_goal(3.05, 1, start=(1, 1)), R.GOAL_OCCUPIED, "goal"),
    (to_pose_goal(5.0, 1.0, start=(1, 1)), R.NO_VALID_PATH, ""),
])
def test_every_failure_aborts_with_its_error_code(nav2, goal, code, words):
    side, _ = nav2
    status, res = side.plan(side.to_pose, goal)
    assert status == GoalStatus.STATUS_ABORTED
    assert res.error_code == code, res
    assert res.error_msg and words in res.error_msg
    assert res.path.poses == []


def test_a_goal_the_path_cannot_be_built_for_aborts_with_a_code_and_the_reason(nav2):
    # A non-finite goal orientation fails where the Path is built, past the planning steps:
    # the goal still ends with an error code and a reason, not rclpy's bare abort (code 0).
    side, _ = nav2
    goal = to_pose_goal(2.0, 1.0, start=(1, 1))
    goal.goal.pose.orientation.w = float("nan")
    status, res = side.plan(side.to_pose, goal)
    assert status == GoalStatus.STATUS_ABORTED
    assert res.error_code == R.UNKNOWN and "orientation" in res.error_msg, res
    status, res = side.plan(side.to_pose, to_pose_goal(2.0, 1.0, start=(1, 1)))
    assert status == GoalStatus.STATUS_SUCCEEDED, res


def test_search_limit_is_timeout(nav2):
    side, _ = nav2
    side.set_parameters(max_expansions=20)
    try:
        status, res = side.plan(side.to_pose, to_pose_goal(5.0, 5.5, start=(1, 1)))
    finally:
        side.set_parameters(max_expansions=0)
    assert (status, res.error_code) == (GoalStatus.STATUS_ABORTED, R.TIMEOUT), res


# -- ComputePathThroughPoses, services --------------------------------------------------------
def test_through_poses_visits_each_goal_in_order_and_codes_are_3xx(nav2):
    side, _ = nav2
    goal = ComputePathThroughPoses.Goal(goals=[make_pose(1.0, 5.5), make_pose(4.0, 5.5), make_pose(4.0, 1.0)],
                                        planner_id="GridBased")
    status, res = side.plan(side.through, goal)
    assert status == GoalStatus.STATUS_SUCCEEDED, res
    pts = [xy(p) for p in res.path.poses]
    hits = [min(range(len(pts)), key=lambda i, w=w: math.dist(pts[i], w)) for w in ((1.0, 5.5), (4.0, 5.5), (4.0, 1.0))]
    assert hits == sorted(hits) and all(math.dist(pts[i], w) < RES for i, w in zip(hits, ((1.0, 5.5), (4.0, 5.5),
                                                                                            (4.0, 1.0))))
    assert math.dist(pts[0], ROBOT_IN_MAP) < RES
    status, res = side.plan(side.through, ComputePathThroughPoses.Goal(goals=[]))
    assert (status, res.error_code) == (GoalStatus.STATUS_ABORTED, RT.NO_VIAPOINTS_GIVEN)
    bad = ComputePathThroughPoses.Goal(goals=[make_pose(1.0, 5.5), make_pose(3.05, 1.0)])
    status, res = side.plan(side.through, bad)
    assert (status, res.error_code) == (GoalStatus.STATUS_ABORTED, RT.GOAL_OCCUPIED), res


def test_is_path_valid_lists_blocked_poses_from_the_robot_on(nav2):
    side, _ = nav2
    _, res = side.plan(side.to_pose, to_pose_goal(1.0, 5.5))
    assert side.valid.wait_for_service(timeout_sec=TIMEOUT)
    ok = wait_future(side.valid.call_async(IsPathValid.Request(path=res.path)))
    assert ok.is_valid and list(ok.invalid_pose_indices) == []
    # From the robot (2, 2) across the wall at x = 3.0..3.1 to (4, 2): the poses on the wall are invalid;
    # a blocked pose before the one nearest the robot is not checked.
    path = Path()
    path.header.frame_id = "map"
    path.poses = [make_pose(3.05, 0.5)] + [make_pose(2.05 + 0.1 * i, 2.0) for i in range(20)]
    bad = wait_future(side.valid.call_async(IsPathValid.Request(path=path)))
    assert not bad.is_valid
    assert list(bad.invalid_pose_indices) == [11]


def test_clear_entirely_reapplies_the_last_map(nav2):
    side, proc = nav2
    assert side.clear.wait_for_service(timeout_sec=TIMEOUT)
    n = len(proc.lines)
    wait_future(side.clear.call_async(ClearEntireCostmap.Request()))
    assert proc.wait_for_line("map 2 accepted", TIMEOUT, since=n)


def test_a_nav2_costmap_is_the_map_with_nav2_cost_semantics(nav2):
    side, _ = nav2
    cm = Costmap()
    cm.header.frame_id = "map"
    cm.metadata.resolution, cm.metadata.size_x, cm.metadata.size_y = RES, 60, 60
    data = np.zeros((60, 60), dtype=np.uint8)
    data[:, 30] = 254                   # lethal wall, but
    data[25:35, 30] = 253               # inscribed is no gap either,
    data[50:60, 30] = 255               # and unknown is blocked (allow_unknown false):
    data[40:45, 30] = 200               # the only way is the graded cells.
    cm.data = data.tobytes()
    side.costmap_pub.publish(cm)
    time.sleep(1.0)
    status, res = side.plan(side.to_pose, to_pose_goal(4.0, 2.0))
    assert status == GoalStatus.STATUS_SUCCEEDED, res
    crossing = [p for p in res.path.poses if 3.0 <= p.pose.position.x < 3.1]
    assert crossing and all(4.0 <= p.pose.position.y < 4.5 for p in crossing)


# -- cancel, preemption, deactivate -----------------------------------------------------------
def test_cancel_stops_the_search_and_a_new_goal_preempts(nav2):
    side, _ = nav2
    side.map_pub.publish(big_map())
    time.sleep(2.0)
    into_box = to_pose_goal(141.0, 141.0, start=(1, 1))
    handle = side.send(side.to_pose, into_box)
    time.sleep(0.3)
    t0 = time.monotonic()
    wait_future(side.to_pose.cancel_async(handle))
    res = wait_future(side.to_pose.result_async(handle))
    cancelled_after = time.monotonic() - t0
    assert res.status == GoalStatus.STATUS_CANCELED
    # The full search (the same goal, uncancelled) for comparison.
    t0 = time.monotonic()
    status, full = side.plan(side.to_pose, into_box)
    full_s = time.monotonic() - t0
    assert full.error_code == R.NO_VALID_PATH
    assert cancelled_after < full_s
    old = side.send(side.to_pose, into_box)
    time.sleep(0.3)
    status, new = side.plan(side.to_pose, to_pose_goal(3.0, 3.0, start=(1, 1)))
    assert status == GoalStatus.STATUS_SUCCEEDED
    old_res = wait_future(side.to_pose.result_async(old))
    assert old_res.status == GoalStatus.STATUS_ABORTED and "preempted" in old_res.result.error_msg


def test_deactivate_rejects_goals_and_breaks_the_bond_activate_restores(nav2):
    side, _ = nav2
    since = side.bond_in.count()
    assert side.transition(Transition.TRANSITION_DEACTIVATE) is True
    side.bond_in.wait_for(lambda m: m.id == NODE and m.instance_id != side.instance and not m.active,
                          timeout=TIMEOUT, since=since)
    assert side.send(side.to_pose, to_pose_goal(3.0, 3.0, start=(1, 1))) is None
    assert side.transition(Transition.TRANSITION_ACTIVATE) is True
    status, _ = side.plan(side.to_pose, to_pose_goal(3.0, 3.0, start=(1, 1)))
    assert status == GoalStatus.STATUS_SUCCEEDED
    assert side.transition(Transition.TRANSITION_DEACTIVATE) is True
    assert side.transition(Transition.TRANSITION_CLEANUP) is True
    assert side.state() == "unconfigured"
    # Cleanup released the actions: configure makes them again.
    assert side.transition(Transition.TRANSITION_CONFIGURE) is True
    assert side.transition(Transition.TRANSITION_ACTIVATE) is True
    status, _ = side.plan(side.to_pose, to_pose_goal(3.0, 3.0, start=(1, 1)))
    assert status == GoalStatus.STATUS_SUCCEEDED
    assert side.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN) is True
    assert side.state() == "finalized"
    # Shutdown released the action servers too.
    deadline = time.monotonic() + TIMEOUT
    while side.to_pose.server_is_ready() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not side.to_pose.server_is_ready()


def test_without_the_nav2_interfaces_the_node_serves_get_plan_and_says_why():
    proc = NodeProcess(prelude="import sys; sys.modules['nav2_msgs'] = None; sys.argv += ['-r', '__ns:=/nav2_plain']")
    side = Nav2Side(namespace="/nav2_plain", node="illm_planner")
    try:
        assert proc.wait_for_line("Nav2 interfaces unavailable", TIMEOUT)
        assert "serving GetPlan only" in proc.output
        side.map_pub.publish(world_map())
        assert side.get_plan.wait_for_service(timeout_sec=TIMEOUT)
        assert proc.wait_for_line("map 1 accepted", TIMEOUT)
        req = GetPlan.Request(start=make_pose(1.0, 1.0), goal=make_pose(1.0, 5.5))
        plan = wait_future(side.get_plan.call_async(req)).plan
        assert len(plan.poses) >= 2   # autostart (the default): active at once, as before issue 16
    finally:
        side.close()
        proc.kill()
