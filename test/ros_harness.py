"""A private rclpy world for one test: own Context, executor thread, client node.

Every wait is bounded; :meth:`RosHarness.close` tears everything down even
when a test failed half-way. Used by test_node.py (and the node benchmark).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from typing import Callable, List, Optional

import rclpy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid, Path
from nav_msgs.srv import GetPlan
from rclpy.action import ActionClient
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.context import Context
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from illm_planner.ros.node import LATCHED_QOS, MAP_QOS, IllmPlannerNode
from msg_adapters import quaternion_from_yaw

SERVICE = "/illm_planner/plan_path"
TIMEOUT = 30.0  # generous: 2 shared cores, six people
#: Seconds a call waits for its answer before sending the same request again, while the
#: client may not be matched on the server's side yet (see :func:`call_resending`).
RESEND_AFTER = 8.0
#: The same for a probe (:class:`FirstAnswerClient`): answered at once, and harmless to repeat.
PROBE_RESEND_AFTER = 2.0


def wait_future(future, timeout: float = TIMEOUT):
    """The result of an rclpy future, or AssertionError after ``timeout`` seconds."""
    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    assert done.wait(timeout), f"no answer within {timeout} s"
    return future.result()


def call_resending(send: Callable, timeout: float = TIMEOUT, resend_after: float = RESEND_AFTER):
    """The first answer to ``send()`` (which returns a future), sending again every ``resend_after`` s.

    Only for a request that may be sent twice and changes nothing the
    second time (a probe, setting the same parameters). rmw_fastrtps drops
    a response whose client reader the server has not matched yet (it waits
    100 ms), and wait_for_service only shows the client's side of the
    matching, so a client's first answers can be lost under load; no client
    API shows the server's side. The node itself sends a dropped GetPlan
    answer again for about 3 s (deferred_service.py); this covers longer
    lags and rclpy's own services.
    """
    done = threading.Event()
    futures = []
    deadline = time.monotonic() + timeout
    while True:
        futures.append(send())
        futures[-1].add_done_callback(lambda _f: done.set())
        left = deadline - time.monotonic()
        if done.wait(max(0.0, min(resend_after, left))):
            return next(f for f in futures if f.done()).result()
        assert left > resend_after, f"no answer within {timeout} s ({len(futures)} sends)"


def plan_probe() -> GetPlan.Request:
    """A GetPlan the node answers at once and learns nothing from: its start is not a number.

    It fails before any planning (no map yet, or the start is off every map):
    an empty path, a warning line and an ERROR diagnostic; no LLM call, no
    ``/plan``, no learning.
    """
    req = GetPlan.Request()
    req.start = make_pose(math.nan, 0.0)
    req.goal = make_pose(0.0, 0.0)
    return req


class FirstAnswerClient:
    """An rclpy service client whose real requests go out once its server has answered it once.

    After one answer the server's response writer has matched this client's
    reader, and no later answer is dropped for want of it. Before, a probe
    (a request the server answers at once and that changes nothing) is sent
    until answered, right after :meth:`wait_for_service` or before the first
    :meth:`call`; then every real request goes out once. Resending a real
    request instead made a slow first plan two plans (two LLM requests, two
    ``/plan`` messages, an episode learnt twice).
    """

    def __init__(self, client, probe: Callable[[], object]):
        self.client = client
        self.probe = probe
        self.answered = False

    def __getattr__(self, name):
        return getattr(self.client, name)

    def wait_for_service(self, timeout_sec: Optional[float] = None) -> bool:
        self.answered = False  # a server started again has a new response writer
        if not self.client.wait_for_service(timeout_sec=timeout_sec):
            return False
        self.prime()
        return True

    def call_async(self, request):
        future = self.client.call_async(request)
        future.add_done_callback(self._mark)
        return future

    def _mark(self, _future):
        self.answered = True

    def prime(self, timeout: float = TIMEOUT) -> None:
        """Send the probe until the server answers it (see :func:`call_resending`)."""
        if not self.answered:
            call_resending(lambda: self.call_async(self.probe()), timeout, PROBE_RESEND_AFTER)

    def call(self, request, timeout: float = TIMEOUT):
        """The answer to ``request``, sent once (after the probe, on a client not answered yet)."""
        self.prime(timeout)
        return wait_future(self.call_async(request), timeout)


class Collector:
    """Keeps every message of a subscription; ``wait_for(pred)`` with a timeout."""

    def __init__(self):
        self.messages: List = []
        self._cond = threading.Condition()

    def __call__(self, msg):
        with self._cond:
            self.messages.append(msg)
            self._cond.notify_all()

    def count(self) -> int:
        with self._cond:
            return len(self.messages)

    def wait_for(self, pred: Callable, timeout: float = TIMEOUT, since: int = 0):
        """The newest message (among those after the first ``since``) satisfying ``pred``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for m in reversed(self.messages[since:]):
                    if pred(m):
                        return m
                left = deadline - time.monotonic()
                assert left > 0, f"no matching message within {timeout} s ({len(self.messages)} received)"
                self._cond.wait(left)


class SerialActionClient:
    """An rclpy ActionClient whose requests go out from its own mutually exclusive callback group.

    rclpy 7.1's ActionClient stores a request's future only after sending the
    request; when another executor thread takes the answer in between, the
    answer is dropped ("Ignoring unexpected goal response") and the caller
    waits forever (seen here about once in a few hundred goals under load).
    Sending from a callback of the client's own mutually exclusive group
    keeps the executor from taking the answer before the future is stored.
    """

    def __init__(self, node, action_type, name: str):
        self.group = MutuallyExclusiveCallbackGroup()
        self.client = ActionClient(node, action_type, name, callback_group=self.group)
        self._calls: "queue.Queue" = queue.Queue()
        self._guard = node.create_guard_condition(self._run, callback_group=self.group)

    def _run(self):
        while True:
            try:
                fn, box, done = self._calls.get_nowait()
            except queue.Empty:
                return
            try:
                box.append(fn())
            finally:
                done.set()

    def _in_group(self, fn):
        box, done = [], threading.Event()
        self._calls.put((fn, box, done))
        self._guard.trigger()
        assert done.wait(TIMEOUT), f"the client's callback group did not run within {TIMEOUT} s"
        return box[0]

    def wait_for_server(self, timeout_sec: float) -> bool:
        return self.client.wait_for_server(timeout_sec=timeout_sec)

    def server_is_ready(self) -> bool:
        return self.client.server_is_ready()

    def send_goal_async(self, goal):
        return self._in_group(lambda: self.client.send_goal_async(goal))

    def cancel_async(self, handle):
        return self._in_group(handle.cancel_goal_async)

    def result_async(self, handle):
        return self._in_group(handle.get_result_async)


def make_pose(x: float, y: float, frame: str = "map", yaw: float = 0.0) -> PoseStamped:
    p = PoseStamped()
    p.header.frame_id = frame
    p.pose.position.x = float(x)
    p.pose.position.y = float(y)
    p.pose.orientation = quaternion_from_yaw(yaw)
    return p


class RosHarness:
    """One Context, one MultiThreadedExecutor spinning in a thread, one client node."""

    def __init__(self, num_threads: int = 4):
        self.context = Context()
        rclpy.init(context=self.context)
        self.nodes = []
        self.executor = MultiThreadedExecutor(num_threads=num_threads, context=self.context)
        self.client_node = rclpy.create_node("test_client", context=self.context)
        self.map_pub = self.client_node.create_publisher(OccupancyGrid, "map", MAP_QOS)
        self.client = FirstAnswerClient(self.client_node.create_client(GetPlan, SERVICE), plan_probe)
        self.plans = Collector()
        self.client_node.create_subscription(Path, "plan", self.plans, LATCHED_QOS)
        self._add(self.client_node)
        self._thread = threading.Thread(target=self._spin, name="test-executor", daemon=True)
        self._thread.start()

    def _spin(self):
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - shutdown races end the spin
            pass

    def _add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    # -- planner node -----------------------------------------------------------
    def start_planner(self, params: Optional[dict] = None, **kwargs) -> IllmPlannerNode:
        overrides = [Parameter(k, value=v) for k, v in (params or {}).items()]
        node = IllmPlannerNode(context=self.context, parameter_overrides=overrides, **kwargs)
        self._add(node)
        assert self.client.wait_for_service(timeout_sec=TIMEOUT), "plan_path service did not appear"
        return node

    def subscribe(self, msg_type, topic: str, qos=10, wait_matched: bool = True) -> Collector:
        """Collect ``topic``; by default wait until a publisher is matched, so nothing is missed."""
        c = Collector()
        cond = threading.Condition()

        def matched(_info):
            with cond:
                cond.notify_all()

        sub = self.client_node.create_subscription(
            msg_type, topic, c, qos, event_callbacks=SubscriptionEventCallbacks(matched=matched))
        if wait_matched:
            with cond:
                assert cond.wait_for(lambda: sub.get_publisher_count() > 0, TIMEOUT), \
                    f"no publisher on {topic} matched within {TIMEOUT} s"
        return c

    # -- calls ---------------------------------------------------------------------
    def publish_map(self, msg: OccupancyGrid) -> None:
        self.map_pub.publish(msg)

    def request(self, start, goal, tolerance: float = 0.0) -> GetPlan.Request:
        req = GetPlan.Request()
        req.start = start if isinstance(start, PoseStamped) else make_pose(*start)
        req.goal = goal if isinstance(goal, PoseStamped) else make_pose(*goal)
        req.tolerance = float(tolerance)
        return req

    def call(self, start, goal, tolerance: float = 0.0, timeout: float = TIMEOUT) -> Path:
        return self.client.call(self.request(start, goal, tolerance), timeout).plan

    def set_parameters(self, params: dict, timeout: float = TIMEOUT):
        """Set parameters through the ROS parameter service (as ``ros2 param set`` does)."""
        client = AsyncParameterClient(self.client_node, "illm_planner")
        assert client.wait_for_services(timeout_sec=timeout)
        # New clients each time, so a first answer each time: setting the same values twice is harmless.
        request = [Parameter(k, value=v) for k, v in params.items()]
        return call_resending(lambda: client.set_parameters(request), timeout).results

    def close(self):
        self.executor.shutdown(timeout_sec=TIMEOUT)
        for node in reversed(self.nodes):
            node.destroy_node()
        rclpy.shutdown(context=self.context)
        self._thread.join(TIMEOUT)


# --------------------------------------------------------------------------- geometry checks
def msg_yaw(msg: OccupancyGrid) -> float:
    q = msg.info.origin.orientation
    return 2.0 * math.atan2(q.z, q.w)


def msg_world_to_cell(msg: OccupancyGrid, wx: float, wy: float):
    """Cell of a world point, computed from the message alone (not the planner's code)."""
    o = msg.info.origin.position
    yaw = msg_yaw(msg)
    dx, dy = wx - o.x, wy - o.y
    c, s = math.cos(yaw), math.sin(yaw)
    gx = (c * dx + s * dy) / msg.info.resolution
    gy = (-s * dx + c * dy) / msg.info.resolution
    return math.floor(gx), math.floor(gy)


def msg_cell_to_world(msg: OccupancyGrid, x: int, y: int):
    o = msg.info.origin.position
    yaw = msg_yaw(msg)
    r = msg.info.resolution
    cx, cy = (x + 0.5) * r, (y + 0.5) * r
    c, s = math.cos(yaw), math.sin(yaw)
    return o.x + c * cx - s * cy, o.y + s * cx + c * cy


def msg_blocked(msg: OccupancyGrid, x: int, y: int, threshold: int = 65) -> bool:
    w, h = msg.info.width, msg.info.height
    if not (0 <= x < w and 0 <= y < h):
        return True
    v = msg.data[y * w + x]
    return v == -1 or v >= threshold


def assert_path_collision_free(path: Path, msg: OccupancyGrid, threshold: int = 65):
    """Every point of every segment (sampled at 1/20 cell) lies in a free cell of ``msg``."""
    step = msg.info.resolution / 20.0
    pts = [(p.pose.position.x, p.pose.position.y) for p in path.poses]
    assert len(pts) >= 2
    for (x0, y0), (x1, y1) in zip(pts, pts[1:]):
        d = math.hypot(x1 - x0, y1 - y0)
        # <= from a corner of the start cell to the centre of a diagonal neighbour
        assert d <= 2.13 * msg.info.resolution, f"segment of {d} m jumps cells"
        n = max(1, math.ceil(d / step))
        for i in range(n + 1):
            t = i / n
            cx, cy = msg_world_to_cell(msg, x0 + t * (x1 - x0), y0 + t * (y1 - y0))
            assert not msg_blocked(msg, cx, cy, threshold), \
                f"path point ({x0 + t * (x1 - x0):.3f}, {y0 + t * (y1 - y0):.3f}) is in blocked cell ({cx}, {cy})"


def pose_yaw(p) -> float:
    q = p.pose.orientation
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def angle_diff(a: float, b: float) -> float:
    return abs(math.atan2(math.sin(a - b), math.cos(a - b)))


def assert_path_matches_request(path: Path, start: PoseStamped, goal: PoseStamped, frame: str = "map"):
    """Starts at the start pose, ends at the goal pose, orientations along travel then the goal's."""
    assert path.header.frame_id == frame
    assert all(p.header.frame_id == frame for p in path.poses)
    first, last = path.poses[0].pose, path.poses[-1].pose
    assert (first.position.x, first.position.y) == (start.pose.position.x, start.pose.position.y)
    assert (last.position.x, last.position.y) == (goal.pose.position.x, goal.pose.position.y)
    assert angle_diff(pose_yaw(path.poses[-1]), pose_yaw(goal)) < 1e-9
    for i, (a, b) in enumerate(zip(path.poses[:-1], path.poses[1:])):
        dx = b.pose.position.x - a.pose.position.x
        dy = b.pose.position.y - a.pose.position.y
        if not (dx or dy):
            continue
        if i == 0:
            # The first faces along the path from its start cell's centre; the start
            # pose lies somewhere in that cell: never backwards from there.
            assert angle_diff(pose_yaw(a), math.atan2(dy, dx)) < math.pi / 2
        else:
            assert angle_diff(pose_yaw(a), math.atan2(dy, dx)) < 1e-6
