"""What Nav2's planner_server offers, served by the planner node (issue 16).

Created on configure, enabled on activate (see :mod:`.lifecycle`), all names
node-relative like planner_server's, so ``-r __node:=planner_server`` in a
plain bringup puts them where bt_navigator and the behaviour trees look:

``compute_path_to_pose`` / ``compute_path_through_poses`` (nav2_msgs actions)
    Goals are rejected unless the node is active. ``planner_id`` must be
    empty or one of parameter ``planner_ids``. ``use_start`` false: the start
    is the robot's pose from TF (``global_frame`` <- ``robot_base_frame``,
    waiting at most ``transform_tolerance`` s). Poses in another frame are
    transformed into the map's. A failure aborts the goal with Jazzy's error
    code and an ``error_msg`` saying why; ``planning_time`` is always filled.
    A cancel ends the goal at once (CANCELED), a new goal preempts the live
    one (aborted, "preempted"), deactivate ends every live goal (aborted);
    the search stops at its next budget of expansions. Through poses: one
    path through every goal in order.
``is_path_valid`` (nav2_msgs/srv/IsPathValid)
    Checked against the current map from the pose nearest the robot, as
    planner_server does; every blocked or off-map pose is listed.
``global_costmap/clear_entirely_global_costmap`` (ClearEntireCostmap)
    Re-applies the last map message (the behaviour tree's planner recovery).
``costmap_topic`` (nav2_msgs/msg/Costmap, parameter; empty = none)
    A Nav2 costmap as the map, with Nav2's cost semantics (msg_adapters.costmap).

The plan itself is the node's: the leased (config, planner) and map, and
``planner.plan`` with a cancel event per goal.

Threading: no executor thread waits on a plan. An accepted goal is queued
for :data:`GOAL_WORKERS` threads of its own and executed (rclpy's execute
callback) only once it has its outcome: the worker's result, or whichever
of a cancel, a preemption, deactivate or shutdown comes first, which ends
it at once. A worker whose goal ended meanwhile finishes what it waits on
(an LLM call is not cut short, ``llm_timeout`` bounds it), stops at the
next budget, and its result is dropped; a goal ended while queued is never
planned. So at most :data:`GOAL_WORKERS` LLM calls come from goals at a
time, however fast bt_navigator replans.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections import deque
from contextlib import contextmanager
from typing import Deque, Dict, List

from geometry_msgs.msg import PoseStamped
from nav2_msgs.action import ComputePathThroughPoses, ComputePathToPose
from nav2_msgs.msg import Costmap
from nav2_msgs.srv import ClearEntireCostmap, IsPathValid
from nav_msgs.msg import Path
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from msg_adapters import cell_from_pose, path_from_cells
from msg_adapters.costmap import grid_from_costmap

from ..core.errors import (
    GoalOccupiedError,
    InputError,
    NoPathError,
    OutOfBoundsError,
    PlanningError,
    SearchCancelledError,
    SearchLimitError,
    StartOccupiedError,
)
from ..map_policy import MapPolicy
from .map_intake import MapState, check_map_size, with_components
from .tf_listener import TransformError, compose, make_tf

__all__ = ["Nav2Server", "PlanFailure", "GOAL_WORKERS", "RESULT_GRACE", "RESULT_TIMEOUT_S"]

#: Seconds rclpy keeps a finished goal's result for a late result request, as Nav2's
#: planner_server (its ``action_server_result_timeout`` default). rclpy's own default, 900 s,
#: kept every result's Path (~460 bytes of Python objects a pose): at bt_navigator's 1 Hz replanning
#: ~580 MB of 1,400-pose paths held, and each full garbage collection swept them all.
RESULT_TIMEOUT_S = 10.0

#: A Nav2 costmap publisher's QoS (costmap_raw is reliable + transient local).
COSTMAP_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


#: For a subscription destroyed on a transition: no QoS event handlers. rclpy's default ones are
#: waitables its 7.1 executor adds to the wait set even when destroyed from another thread after
#: it listed them (InvalidHandle stops the executor); a plain subscription is skipped when destroyed.
NO_EVENT_HANDLERS = SubscriptionEventCallbacks(use_default_callbacks=False)


class PlanFailure(Exception):
    """A goal's failure: the Jazzy error code name (``"NO_VALID_PATH"``) and why."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


#: Threads that plan Nav2 goals (apart from GetPlan's): a goal waiting on an LLM holds one of
#: them, never an executor thread. At most one goal per action is live at a time (a new one
#: preempts it), so two keep both actions planning while neither waits on an abandoned call.
GOAL_WORKERS = 2
#: Seconds deactivate waits for the results of the goals it ended to be set, so a cleanup
#: right after it cannot destroy an action server with a result still to send.
RESULT_GRACE = 2.0


class _Goal:
    """One accepted goal: live until :meth:`Nav2Server._finish` gives it its one outcome."""

    __slots__ = ("handle", "action", "cancel", "accepted_at", "outcome")

    def __init__(self, handle):
        self.handle = handle
        self.action = type(handle.request).__name__
        self.cancel = threading.Event()   # set with the outcome: the search stops at its next budget
        self.accepted_at = time.perf_counter()
        self.outcome = None               # (state, result) once ended


class _HeldActionServer(ActionServer):
    """rclpy's ActionServer, safe to destroy from a lifecycle transition while the executor runs.

    rclpy 7.1's executor holds an action server's handle only while it builds
    and waits on a wait set: ``add_to_wait_set`` is called even for a server
    whose handle could not be entered (destroyed meanwhile), ``is_ready`` runs
    before the server leaves the node's waitables, and ``take_data`` /
    ``execute`` run later on a pool thread holding nothing. A ``destroy()``
    from the change_state callback on another executor thread in any of those
    gaps leaves rcl a null server ("action server pointer is invalid") and the
    RCLError stops the executor. Here each of those entry points holds the
    handle, so a destroy waits until the executor lets go, and a server
    already destroyed is skipped as rclpy skips a destroyed service or timer.
    """

    @contextmanager
    def _held(self):
        try:
            self._handle.__enter__()
        except InvalidHandle:
            yield False
            return
        try:
            yield True
        finally:
            self._handle.__exit__(None, None, None)

    def add_to_wait_set(self, wait_set):
        with self._held() as alive:
            if alive:
                super().add_to_wait_set(wait_set)

    def is_ready(self, wait_set):
        with self._held() as alive:
            return alive and super().is_ready(wait_set)

    def take_data(self):
        with self._held() as alive:
            return super().take_data() if alive else {}

    async def execute(self, taken_data):
        # Every callback here is a plain function: the coroutine does not suspend while it holds.
        with self._held() as alive:
            if alive:
                await super().execute(taken_data)


def _code_name(result_type, code: int) -> str:
    """``"NO_VALID_PATH"`` for a result type's error code value (the code itself when it has no name)."""
    for name in ("UNKNOWN", "INVALID_PLANNER", "TF_ERROR", "START_OUTSIDE_MAP", "GOAL_OUTSIDE_MAP",
                 "START_OCCUPIED", "GOAL_OCCUPIED", "TIMEOUT", "NO_VALID_PATH", "NO_VIAPOINTS_GIVEN"):
        if getattr(result_type, name, None) == code:
            return name
    return str(code)


class _YieldOnce:
    """An awaitable that hands the executor back once (rclpy 7.1 resumes the task on its next turn)."""

    def __await__(self):
        yield


def _duration_msg(seconds: float):
    return Duration(nanoseconds=int(seconds * 1e9)).to_msg()


def _pose_stamped(frame: str, stamp, t, q) -> PoseStamped:
    ps = PoseStamped()
    ps.header.frame_id = frame
    ps.header.stamp = stamp
    p, o = ps.pose.position, ps.pose.orientation
    p.x, p.y, p.z = t
    o.x, o.y, o.z, o.w = q
    return ps


class Nav2Server:
    """The Nav2 actions, services and costmap input of one planner node.

    Parameters
    ----------
    node : IllmPlannerNode
        Its config holds the Nav2 parameters (``planner_ids``, ``global_frame``,
        ``robot_base_frame``, ``transform_tolerance``, ``costmap_topic``: declared
        in :mod:`illm_planner.config`, read-only, read on configure); the
        entities are made by :meth:`configure` and released by :meth:`cleanup`.
    """

    def __init__(self, node):
        self._node = node
        self._log = node._log
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)  # a goal queued, ended or delivered; stopping
        self._goals: Dict[int, _Goal] = {}     # id(goal handle) -> every live goal (accepted, no outcome yet)
        self._running: Dict[str, _Goal] = {}   # action -> its newest live goal (the others are preempted)
        self._queued: Deque[_Goal] = deque()   # live goals no worker has taken yet
        self._undelivered = 0                  # goals ended whose result rclpy has not been handed yet
        self._active = False
        self._stopping = False
        self._entities: list = []
        self._tf = None
        self._group = ReentrantCallbackGroup()
        self._workers = [threading.Thread(target=self._work, name=f"illm_planner_goal_{i}", daemon=True)
                         for i in range(GOAL_WORKERS)]
        for worker in self._workers:
            worker.start()

    # -- lifecycle ------------------------------------------------------------
    def configure(self) -> None:
        """Make the action servers, services, TF listener and costmap subscription (all or none)."""
        try:
            self._configure()
        except BaseException:
            self.cleanup()
            raise

    def _configure(self) -> None:
        node = self._node
        config = node.config
        self.planner_ids = list(config.planner_ids)
        self.global_frame = config.global_frame
        self.robot_base_frame = config.robot_base_frame
        self.transform_tolerance = config.transform_tolerance
        if self._tf is None:  # kept through cleanup (see cleanup)
            self._tf = make_tf(node)
        for action_type, name in ((ComputePathToPose, "compute_path_to_pose"),
                                  (ComputePathThroughPoses, "compute_path_through_poses")):
            # A goal is executed only once it has its outcome, with its own callback (see _finish).
            self._entities.append(_HeldActionServer(
                node, action_type, name, execute_callback=self._execute_unowned, callback_group=self._group,
                goal_callback=self._on_goal, handle_accepted_callback=self._on_accepted,
                cancel_callback=self._on_cancel, result_timeout=RESULT_TIMEOUT_S))
        self._entities.append(node.create_service(IsPathValid, "is_path_valid", self._is_path_valid,
                                                  callback_group=self._group))
        self._entities.append(node.create_service(ClearEntireCostmap,
                                                  "global_costmap/clear_entirely_global_costmap",
                                                  # the map's group: one map writer at a time
                                                  self._clear_costmap, callback_group=node._map_group))
        if config.costmap_topic:
            self._entities.append(node.create_subscription(
                Costmap, config.costmap_topic, self._on_costmap, COSTMAP_QOS, callback_group=node._map_group,
                event_callbacks=NO_EVENT_HANDLERS))

    def activate(self) -> None:
        """Accept goals from now on."""
        with self._lock:
            self._active = True

    def deactivate(self) -> None:
        """Refuse new goals and end every live one now (aborted, "deactivated"), its result set.

        Waits at most :data:`RESULT_GRACE` s for rclpy to take the results,
        so a cleanup that follows cannot drop one.
        """
        self._end_all()
        deadline = time.monotonic() + RESULT_GRACE
        with self._changed:
            while self._undelivered and time.monotonic() < deadline:
                self._changed.wait(max(0.0, deadline - time.monotonic()))

    def cleanup(self) -> None:
        """Release what :meth:`configure` made."""
        self.deactivate()
        node = self._node
        for entity in self._entities:
            if isinstance(entity, ActionServer):
                entity.destroy()
            elif hasattr(entity, "srv_type"):
                node.destroy_service(entity)
            else:
                node.destroy_subscription(entity)
        self._entities = []
        # The TF listener stays: its subscriptions carry rclpy's default QoS event handlers,
        # waitables that rclpy 7.1's executor adds to its wait set even when destroyed from
        # another thread after it listed them (InvalidHandle, the executor stops). It is
        # destroyed with the node, after the executor.

    def shutdown(self) -> None:
        """End every live goal ("shutting down") and let the workers go (quick: waits for nothing).

        A worker waiting on an LLM answer is a daemon thread, abandoned.
        """
        with self._changed:
            self._stopping = True
            self._changed.notify_all()
        self._end_all()

    def join(self, timeout: float) -> int:
        """Wait at most ``timeout`` s in all for the goal workers to end (after shutdown); those still running."""
        deadline = time.monotonic() + timeout
        for worker in self._workers:
            worker.join(max(0.0, deadline - time.monotonic()))
        return sum(worker.is_alive() for worker in self._workers)

    def _end_all(self) -> None:
        with self._lock:
            self._active = False
            live = list(self._goals.values())
        for goal in live:
            self._finish(goal, "aborted", self._failure(goal, "UNKNOWN", self._stop_reason()))

    def _stop_reason(self) -> str:
        return "the node is shutting down" if self._node._cancel.is_set() else "stopped: the node was deactivated"

    # -- actions --------------------------------------------------------------
    def _on_goal(self, _request) -> GoalResponse:
        if not self._active:
            self._log("warning", "goal rejected: the node is not active")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _on_accepted(self, handle) -> None:
        # One goal at a time per action, as planner_server's simple action servers.
        goal = _Goal(handle)
        with self._changed:
            # Checked again here, under the lock deactivate takes: a goal accepted just before
            # deactivate is either live now (and deactivate ends it) or ended below.
            live = self._active and not handle.is_cancel_requested
            previous = None
            if live:
                previous = self._running.get(goal.action)
                self._running[goal.action] = self._goals[id(handle)] = goal
                self._queued.append(goal)
                self._changed.notify_all()  # the workers and a deactivate waiting share the condition
        if not live:
            if handle.is_cancel_requested:
                self._finish(goal, "canceled", self._result_type(goal)())
            else:
                self._finish(goal, "aborted", self._failure(goal, "UNKNOWN", self._stop_reason()))
        if previous is not None:
            self._finish(previous, "aborted", self._failure(previous, "UNKNOWN", "preempted by a newer goal"))

    def _on_cancel(self, handle) -> CancelResponse:
        # rclpy moves the goal to CANCELING after this returns; _deliver waits for that.
        with self._lock:
            goal = self._goals.get(id(handle))
        if goal is not None:
            self._finish(goal, "canceled", self._result_type(goal)())
        return CancelResponse.ACCEPT

    @staticmethod
    def _result_type(goal: _Goal):
        through = isinstance(goal.handle.request, ComputePathThroughPoses.Goal)
        return ComputePathThroughPoses.Result if through else ComputePathToPose.Result

    def _execute_unowned(self, handle):
        """rclpy wants a default execute callback; every goal here is executed with its own _deliver."""
        goal = _Goal(handle)
        handle.abort()
        return self._failure(goal, "UNKNOWN", "internal error: a goal executed without an outcome")

    def _failure(self, goal: _Goal, code: str, text: str):
        result_type = self._result_type(goal)
        result = result_type()
        result.error_code = getattr(result_type, code)
        result.error_msg = text
        return result

    def _finish(self, goal: _Goal, state: str, result) -> bool:
        """Give ``goal`` its one outcome (``succeeded``, ``aborted`` or ``canceled``) and execute it.

        The first outcome wins (a worker's result, a cancel, a preemption,
        deactivate); later ones are dropped. Never waits: a worker still
        planning the goal stops at its next budget, or when its LLM call
        returns, and its result goes nowhere. False when it had one already.
        """
        with self._changed:
            if goal.outcome is not None:
                return False
            result.planning_time = _duration_msg(time.perf_counter() - goal.accepted_at)
            goal.outcome = (state, result)
            if self._goals.get(id(goal.handle)) is goal:
                del self._goals[id(goal.handle)]
            if self._running.get(goal.action) is goal:
                del self._running[goal.action]
            if goal in self._queued:
                self._queued.remove(goal)
            self._undelivered += 1
        goal.cancel.set()
        if state == "aborted":
            name = "compute_path_through_poses" if goal.action.startswith("ComputePathThrough") \
                else "compute_path_to_pose"
            self._log("error" if result.error_msg.startswith("internal error") else "warning",
                      f"{name} failed: {_code_name(type(result), result.error_code)}: {result.error_msg}")
        try:
            goal.handle.execute(functools.partial(self._deliver, goal))
        except Exception as exc:  # noqa: BLE001 - e.g. the action server is gone at shutdown
            self._delivered()
            self._log("warning", f"could not end a goal: {type(exc).__name__}: {exc}")
        return True

    def _delivered(self) -> None:
        with self._changed:
            self._undelivered -= 1
            self._changed.notify_all()

    async def _deliver(self, goal: _Goal, handle):
        """The execute callback: the goal's terminal state and result, at once (the outcome is known)."""
        state, result = goal.outcome
        try:
            if state == "canceled":
                # A cancel request ends the goal in the cancel callback; rclpy marks it CANCELING
                # just after that returns, maybe on another thread: wait for it (microseconds).
                deadline = time.monotonic() + 1.0
                while not handle.is_cancel_requested and time.monotonic() < deadline:
                    await _YieldOnce()
                if handle.is_cancel_requested:
                    handle.canceled()
                    return result
                result.error_code, result.error_msg = self._result_type(goal).UNKNOWN, "cancelled"
                state = "aborted"
            if state == "succeeded":
                handle.succeed()
            else:
                handle.abort()
            return result
        finally:
            self._delivered()

    # -- the goal workers -----------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._changed:
                while not self._queued and not self._stopping:
                    self._changed.wait()
                if self._stopping:
                    return
                goal = self._queued.popleft()
            try:
                state, result = self._run(goal)
            except BaseException as exc:  # noqa: BLE001 - every goal gets an outcome, the worker lives
                state, result = "aborted", self._failure(goal, "UNKNOWN",
                                                         f"internal error {type(exc).__name__}: {exc}")
            self._finish(goal, state, result)
            # Not kept while waiting for the next goal: the result holds its Path, ~6 Python
            # objects a pose, which rclpy drops after RESULT_TIMEOUT_S.
            goal = state = result = None

    def _run(self, goal: _Goal):
        """Plan ``goal``; its (state, result). Dropped by _finish when the goal ended meanwhile."""
        request = goal.handle.request
        through = isinstance(request, ComputePathThroughPoses.Goal)
        result = self._result_type(goal)()
        try:
            result.path = self._plan(request, list(request.goals) if through else [request.goal], goal.cancel)
            return "succeeded", result
        except PlanFailure as failure:
            # CANCELLED: the goal was ended (cancel, preemption, deactivate) and has its outcome.
            code = "UNKNOWN" if failure.code == "CANCELLED" else failure.code
            return "aborted", self._failure(goal, code, str(failure))
        except Exception as exc:  # noqa: BLE001 - a bug must cost one goal (aborted with a code), not the node
            return "aborted", self._failure(goal, "UNKNOWN", f"internal error {type(exc).__name__}: {exc}")

    def _plan(self, request, goals: List[PoseStamped], cancel: threading.Event) -> Path:
        if not goals:
            raise PlanFailure("NO_VIAPOINTS_GIVEN", "no goals given")
        if request.planner_id and request.planner_id not in self.planner_ids:
            raise PlanFailure("INVALID_PLANNER", f"planner {request.planner_id!r} is not one of "
                                                 f"{self.planner_ids} (parameter planner_ids)")
        node = self._node
        active = node._lease.take()  # a parameter change cannot close this planner under the goal
        current = active.map
        try:
            if current is None:
                raise PlanFailure("UNKNOWN", "no map received yet")
            grid = current.grid
            frame = grid.frame.frame_id
            if frame.lstrip("/") != self.global_frame.lstrip("/"):
                raise PlanFailure("UNKNOWN", f"the map is in frame {frame!r}, not global_frame "
                                             f"{self.global_frame!r}: set global_frame to the map's frame")
            stamp = node.get_clock().now().to_msg()
            start_ps = self._in_frame(request.start, frame) if request.use_start else self.robot_pose(frame)
            start = self._cell(start_ps, grid, "start", "START_OUTSIDE_MAP")
            goal_poses = [self._in_frame(g, frame) for g in goals]
            goal_cells = [self._cell(g, grid, f"goal {i}" if len(goals) > 1 else "goal", "GOAL_OUTSIDE_MAP")
                          for i, g in enumerate(goal_poses)]
            tolerance = node._tolerance_cells(0.0, active.config, grid)  # Nav2 goals carry none
            path, leg_start, leg_pose, last = None, start, start_ps, None
            for cell, pose in zip(goal_cells, goal_poses):
                last = self._plan_leg(active.planner, grid, leg_start, cell, tolerance, cancel)
                node._learn_from(active, grid, leg_start, cell, last, tolerance)
                leg = path_from_cells(last.poses, grid, leg_pose, pose, stamp)
                if path is None:
                    path = leg
                else:
                    path.poses.extend(leg.poses[1:])
                leg_start, leg_pose = tuple(int(v) for v in last.goal), pose
            if path is None or not path.poses:
                raise PlanFailure("NO_VALID_PATH", "the planner returned an empty path")
            node._publish_plan(path, last, grid, stamp)
            return path
        finally:
            node._lease.give_back(active)

    @staticmethod
    def _plan_leg(planner, grid, start, goal, tolerance, cancel):
        try:
            return planner.plan(grid, start, goal, tolerance=tolerance, cancel=cancel)
        except SearchCancelledError as exc:
            raise PlanFailure("CANCELLED", str(exc)) from exc
        except SearchLimitError as exc:
            raise PlanFailure("TIMEOUT", str(exc)) from exc
        except StartOccupiedError as exc:
            raise PlanFailure("START_OCCUPIED", str(exc)) from exc
        except GoalOccupiedError as exc:
            raise PlanFailure("GOAL_OCCUPIED", str(exc)) from exc
        except NoPathError as exc:
            raise PlanFailure("NO_VALID_PATH", str(exc)) from exc
        except PlanningError as exc:
            raise PlanFailure("UNKNOWN", f"{type(exc).__name__}: {exc}") from exc
        except Exception as exc:  # noqa: BLE001 - a bug costs one goal, not the node
            raise PlanFailure("UNKNOWN", f"internal error {type(exc).__name__}: {exc}") from exc

    @staticmethod
    def _cell(pose: PoseStamped, grid, what: str, outside: str):
        try:
            return cell_from_pose(pose, grid, what)
        except OutOfBoundsError as exc:
            raise PlanFailure(outside, str(exc)) from exc
        except InputError as exc:
            raise PlanFailure("UNKNOWN", str(exc)) from exc

    # -- TF -------------------------------------------------------------------
    def robot_pose(self, frame: str) -> PoseStamped:
        """The robot's pose in ``frame`` from TF; PlanFailure TF_ERROR without one."""
        try:
            t, q = self._tf.lookup(frame, self.robot_base_frame, self.transform_tolerance)
        except TransformError as exc:
            raise PlanFailure("TF_ERROR", f"no robot pose: {exc}") from exc
        return _pose_stamped(frame, self._node.get_clock().now().to_msg(), t, q)

    def _in_frame(self, pose: PoseStamped, frame: str) -> PoseStamped:
        source = pose.header.frame_id
        if not source or source.lstrip("/") == frame.lstrip("/"):
            return pose
        p, o = pose.pose.position, pose.pose.orientation
        t, q = compose(self._transform(frame, source), ((p.x, p.y, p.z), (o.x, o.y, o.z, o.w)))
        return _pose_stamped(frame, pose.header.stamp, t, q)

    def _transform(self, frame: str, source: str):
        """``frame <- source`` from TF; PlanFailure TF_ERROR without one."""
        try:
            return self._tf.lookup(frame, source, self.transform_tolerance)
        except TransformError as exc:
            raise PlanFailure("TF_ERROR", f"cannot transform a pose from {source!r}: {exc}") from exc

    def _points_in(self, path: Path, frame: str) -> List[tuple]:
        """(x, y) of every pose of ``path`` in ``frame``: one TF lookup per frame named, not per pose.

        A pose with an empty frame id is in the path's header frame; an
        empty header frame is the map's.
        """
        transforms = {}
        points = []
        for ps in path.poses:
            source = ps.header.frame_id or path.header.frame_id
            p = ps.pose.position
            if source and source.lstrip("/") != frame.lstrip("/"):
                if source not in transforms:
                    transforms[source] = self._transform(frame, source)
                (x, y, _), _ = compose(transforms[source], ((p.x, p.y, p.z), (0.0, 0.0, 0.0, 1.0)))
                points.append((x, y))
            else:
                points.append((p.x, p.y))
        return points

    # -- services -------------------------------------------------------------
    def _is_path_valid(self, request, response):
        response.is_valid = False
        try:
            current = self._node.map_state
            if current is None or not request.path.poses:
                return response
            grid = current.grid
            frame = grid.frame.frame_id
            points = self._points_in(request.path, frame)
            first = 0
            try:
                robot = self.robot_pose(frame).pose.position
                first = min(range(len(points)), key=lambda i: math.hypot(points[i][0] - robot.x,
                                                                         points[i][1] - robot.y))
            except PlanFailure:
                pass  # no robot pose: check the whole path
            invalid = []
            for i in range(first, len(points)):
                try:
                    x, y = grid.world_to_cell(points[i][0], points[i][1], f"pose {i}")
                    if grid.blocked[y, x]:
                        invalid.append(i)
                except InputError:
                    invalid.append(i)
            response.invalid_pose_indices = invalid
            response.is_valid = not invalid
        except PlanFailure as failure:
            self._log("warning", f"is_path_valid: {failure}")
        except Exception as exc:  # noqa: BLE001 - a bad request must not kill the node
            self._log("error", f"is_path_valid: internal error {type(exc).__name__}: {exc}")
        return response

    def _clear_costmap(self, _request, response):
        last = getattr(self._node, "_last_map_msg", None)
        if last is None:
            self._log("info", "clear_entirely_global_costmap: no map yet, nothing to re-apply")
            return response
        handler, msg = last
        handler(msg)
        self._log("info", "clear_entirely_global_costmap: the last map re-applied")
        return response

    # -- costmap input --------------------------------------------------------
    def _on_costmap(self, msg) -> None:
        node = self._node
        node._last_map_msg = (self._on_costmap, msg)
        try:
            meta = msg.metadata
            check_map_size(int(meta.size_x), int(meta.size_y), len(msg.data), node.config.max_map_cells)
            remake = functools.partial(costmap_grid, msg)  # a parameter change converts the message again
            while True:  # converted under the policy in use when it is made current
                policy = MapPolicy.from_config(node.config)
                grid = remake(policy)
                previous = node.map_state
                generation = 1 if previous is None else previous.generation + 1
                if node._lease.set_map(MapState(grid, msg.header, generation, remake=remake),
                                       unless=lambda cur, p=policy: MapPolicy.from_config(cur.config) != p):
                    break
            node._prepare_landmarks()
            self._log("info", f"costmap {generation} accepted: {grid.width} x {grid.height} cells at "
                              f"{grid.frame.resolution:g} m, frame {grid.frame.frame_id!r}")
        except InputError as exc:
            self._log("error", f"costmap rejected: {exc}")
        except Exception as exc:  # noqa: BLE001 - a bad message must never kill the node
            self._log("error", f"costmap rejected by an internal error: {type(exc).__name__}: {exc}")


def costmap_grid(msg, policy: MapPolicy):
    """The grid of a ``nav2_msgs/Costmap`` under ``policy``: its threshold and unknown rule, no inflation.

    A Nav2 costmap is inflated already (``robot_radius`` and the soft
    inflation apply to OccupancyGrid maps only).
    """
    grid = grid_from_costmap(msg, occupied_threshold=policy.occupied_threshold,
                             allow_unknown=policy.allow_unknown)
    if policy.cost_weight > 0:
        grid.costs  # noqa: B018 - computed here, not in the first plan
    return with_components(grid)
