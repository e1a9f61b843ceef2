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
    A cancel is accepted and stops the search at its next budget of
    expansions; a new goal preempts the running one (aborted, "preempted").
    Through poses: one path through every goal in order.
``is_path_valid`` (nav2_msgs/srv/IsPathValid)
    Checked against the current map from the pose nearest the robot, as
    planner_server does; every blocked or off-map pose is listed.
``global_costmap/clear_entirely_global_costmap`` (ClearEntireCostmap)
    Re-applies the last map message (the behaviour tree's planner recovery).
``costmap_topic`` (nav2_msgs/msg/Costmap, parameter; empty = none)
    A Nav2 costmap as the map, with Nav2's cost semantics (msg_adapters.costmap).

The plan itself is the node's: the leased (config, planner) and map, and
``planner.plan`` with a cancel event per goal.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Dict, List

from geometry_msgs.msg import PoseStamped
from nav2_msgs.action import ComputePathThroughPoses, ComputePathToPose
from nav2_msgs.msg import Costmap
from nav2_msgs.srv import ClearEntireCostmap, IsPathValid
from nav_msgs.msg import Path
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.duration import Duration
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
from .map_intake import MapState, check_map_size
from .tf_listener import TransformError, compose, make_tf

__all__ = ["Nav2Server", "PlanFailure"]

#: A Nav2 costmap publisher's QoS (costmap_raw is reliable + transient local).
COSTMAP_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


class PlanFailure(Exception):
    """A goal's failure: the Jazzy error code name (``"NO_VALID_PATH"``) and why."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


class _Goal:
    __slots__ = ("handle", "cancel", "preempted")

    def __init__(self, handle):
        self.handle = handle
        self.cancel = threading.Event()
        self.preempted = False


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
        self._goals: Dict[int, _Goal] = {}     # id(goal handle) -> every goal accepted, not finished
        self._running: Dict[str, _Goal] = {}   # action -> its newest goal (the others are preempted)
        self._active = False
        self._entities: list = []
        self._tf = None
        self._group = ReentrantCallbackGroup()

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
        self._tf = make_tf(node)
        for action_type, name in ((ComputePathToPose, "compute_path_to_pose"),
                                  (ComputePathThroughPoses, "compute_path_through_poses")):
            self._entities.append(ActionServer(
                node, action_type, name, execute_callback=self._execute, callback_group=self._group,
                goal_callback=self._on_goal, handle_accepted_callback=self._on_accepted,
                cancel_callback=self._on_cancel))
        self._entities.append(node.create_service(IsPathValid, "is_path_valid", self._is_path_valid,
                                                  callback_group=self._group))
        self._entities.append(node.create_service(ClearEntireCostmap,
                                                  "global_costmap/clear_entirely_global_costmap",
                                                  # the map's group: one map writer at a time
                                                  self._clear_costmap, callback_group=node._map_group))
        if config.costmap_topic:
            self._entities.append(node.create_subscription(
                Costmap, config.costmap_topic, self._on_costmap, COSTMAP_QOS, callback_group=node._map_group))

    def activate(self) -> None:
        """Accept goals from now on."""
        self._active = True

    def deactivate(self) -> None:
        """Refuse new goals and stop the running ones (aborted, "deactivated")."""
        self._active = False
        self.cancel_all()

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
        if self._tf is not None:
            self._tf.destroy()
            self._tf = None

    def cancel_all(self) -> None:
        """Stop every running search (deactivate, shutdown)."""
        with self._lock:
            for goal in self._goals.values():
                goal.cancel.set()

    # -- actions --------------------------------------------------------------
    def _on_goal(self, _request) -> GoalResponse:
        if not self._active:
            self._log("warning", "goal rejected: the node is not active")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _on_accepted(self, handle) -> None:
        # One goal at a time per action, as planner_server's simple action servers.
        name = type(handle.request).__name__
        goal = _Goal(handle)
        with self._lock:
            previous = self._running.get(name)
            if previous is not None:
                previous.preempted = True
                previous.cancel.set()
            self._running[name] = self._goals[id(handle)] = goal
        handle.execute()

    def _on_cancel(self, handle) -> CancelResponse:
        with self._lock:
            goal = self._goals.get(id(handle))
        if goal is not None:
            goal.cancel.set()
        return CancelResponse.ACCEPT

    def _execute(self, handle):
        t0 = time.perf_counter()
        request = handle.request
        through = isinstance(request, ComputePathThroughPoses.Goal)
        result_type = ComputePathThroughPoses.Result if through else ComputePathToPose.Result
        result = result_type()
        with self._lock:
            goal = self._goals.get(id(handle)) or _Goal(handle)
        try:
            goals = list(request.goals) if through else [request.goal]
            result.path = self._plan(request, goals, goal.cancel)
            handle.succeed()
        except PlanFailure as failure:
            code, text = failure.code, str(failure)
            if code == "CANCELLED" and handle.is_cancel_requested:
                handle.canceled()
                text = ""
            else:
                if code == "CANCELLED":
                    code = "UNKNOWN"
                    text = ("preempted by a newer goal" if goal.preempted else
                            "the node is shutting down" if self._node._cancel.is_set() else
                            "stopped: the node was deactivated")
                result.error_code = getattr(result_type, code)
                result.error_msg = text
                handle.abort()
            if text:
                self._log("warning", f"{'compute_path_through_poses' if through else 'compute_path_to_pose'} "
                                     f"failed: {code}: {text}")
        except Exception as exc:  # noqa: BLE001 - a bug must cost one goal (aborted with a code), not the node
            result.error_code = result_type.UNKNOWN
            result.error_msg = f"internal error {type(exc).__name__}: {exc}"
            handle.abort()
            self._log("error", f"{'compute_path_through_poses' if through else 'compute_path_to_pose'} "
                               f"failed: UNKNOWN: {result.error_msg}")
        finally:
            with self._lock:
                self._goals.pop(id(handle), None)
                for name, running in list(self._running.items()):
                    if running is goal:
                        del self._running[name]
        result.planning_time = _duration_msg(time.perf_counter() - t0)
        return result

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
        try:
            transform = self._tf.lookup(frame, source, self.transform_tolerance)
        except TransformError as exc:
            raise PlanFailure("TF_ERROR", f"cannot transform a pose from {source!r}: {exc}") from exc
        p, o = pose.pose.position, pose.pose.orientation
        t, q = compose(transform, ((p.x, p.y, p.z), (o.x, o.y, o.z, o.w)))
        return _pose_stamped(frame, pose.header.stamp, t, q)

    # -- services -------------------------------------------------------------
    def _is_path_valid(self, request, response):
        response.is_valid = False
        try:
            current = self._node.map_state
            poses = list(request.path.poses)
            if current is None or not poses:
                return response
            grid = current.grid
            frame = grid.frame.frame_id
            points = []
            for ps in poses:
                if not ps.header.frame_id:
                    ps = _pose_stamped(request.path.header.frame_id, ps.header.stamp,
                                       (ps.pose.position.x, ps.pose.position.y, ps.pose.position.z),
                                       (0.0, 0.0, 0.0, 1.0))
                p = self._in_frame(ps, frame).pose.position
                points.append((p.x, p.y))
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
            while True:  # converted under the config in use when it is made current
                config = node.config
                grid = grid_from_costmap(msg, occupied_threshold=config.occupied_threshold,
                                         allow_unknown=config.allow_unknown)
                if config.cost_weight > 0:
                    grid.costs  # noqa: B018 - computed here, not in the first plan
                previous = node.map_state
                generation = 1 if previous is None else previous.generation + 1
                if node._lease.set_map(MapState(grid, msg.header, generation),
                                       unless=lambda cur, c=config: cur.config is not c):
                    break
            self._log("info", f"costmap {generation} accepted: {grid.width} x {grid.height} cells at "
                              f"{grid.frame.resolution:g} m, frame {grid.frame.frame_id!r}")
        except InputError as exc:
            self._log("error", f"costmap rejected: {exc}")
        except Exception as exc:  # noqa: BLE001 - a bad message must never kill the node
            self._log("error", f"costmap rejected by an internal error: {type(exc).__name__}: {exc}")
