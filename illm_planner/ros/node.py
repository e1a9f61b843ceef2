"""The ROS 2 node ``illm_planner``: OccupancyGrid in, ``nav_msgs/srv/GetPlan`` out.

This module only wires ROS: each concept has its own module.

================================  ==================================================
:mod:`.parameters`                declared, validated and changed from the one table
                                  (:data:`illm_planner.config.PARAMETERS`), all or nothing
:mod:`illm_planner.map_policy`    how map values become obstacles and costs
:mod:`.lease`                     the (config, planner, map) a plan runs on; closing
                                  a replaced planner once nothing uses it
:mod:`.deferred_service`          the plan requests, answered by planning threads
:mod:`.learning_worker`           incremental learning off the planning path
:mod:`.run`                       signals and shutdown of the process
:mod:`.lifecycle`, :mod:`.bond`   the lifecycle states, autostart and the bond
:mod:`.nav2_server`               the Nav2 planner_server actions and services
:mod:`.graph_check`               a second node of the same name, warned about
================================  ==================================================

Interfaces
----------
Subscribes
    ``map`` (parameter ``map_topic``), ``nav_msgs/OccupancyGrid``, QoS reliable +
    transient local + keep last 1 (the map_server QoS), so a node started after
    the map server still receives the map. A map of more than ``max_map_cells``
    cells is refused before it is converted.
Serves
    ``~/plan_path`` (``/illm_planner/plan_path``), ``nav_msgs/srv/GetPlan``: poses
    in the map frame (empty frame id = map frame), ``tolerance`` in metres
    (0 = parameter ``default_tolerance``). A failure returns an empty path whose
    header names the map frame, and logs one line with the reason. QoS
    :data:`SERVICE_QOS`.
Publishes
    ``plan`` (``nav_msgs/Path``, the last plan, transient local), ``~/waypoints``
    (``visualization_msgs/MarkerArray``, transient local) and ``/diagnostics``
    (``diagnostic_msgs/DiagnosticArray``).

Threading
---------
The service callback only queues the request (:data:`PLAN_QUEUE_SIZE`);
:data:`PLAN_WORKERS` planning threads answer it, so no executor thread waits
on a search or an LLM call. A map is converted outside every lock a plan or
a parameter change takes, and made current only if the map policy it was
converted under is still the one in use (else it is converted again), so
parameter changes never wait on a map conversion. With ``cost_weight`` > 0
the landmarks of the weighted search are computed for the current map in a
background thread (:mod:`illm_planner.core.landmark_precompute`), started
and cancelled by map intake and parameter changes, never waited for by a
plan. No callback lets an exception escape: a bug costs one request (or refuses one parameter change,
or one map), never the node.

Shutdown (:meth:`IllmPlannerNode.stop_work`, :func:`main`): searches are
cancelled between budgets of expansions, queued requests are answered
"shutting down", a store write in progress finishes, and each wait is
bounded by :data:`SHUTDOWN_GRACE`.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from typing import Any, Callable, Optional

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid, Path
from nav_msgs.srv import GetPlan
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.lifecycle import LifecycleNode
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import MarkerArray

from msg_adapters import (
    cell_from_pose,
    diagnostics_from_failure,
    diagnostics_from_result,
    markers_from_waypoints,
    path_from_cells,
    reply_frame_id,
)

from ..config import ConfigError, PlannerConfig
from ..core.errors import InputError, PlanningError, short_repr
from ..core.grid import Grid
from ..core.landmark_precompute import LandmarkPrecompute
from ..map_policy import MapPolicy
from .deferred_service import DeferredService
from .graph_check import schedule_duplicate_name_check
from .latched import LatchedOnDemandPublisher
from .learning_worker import LearningWorker
from .lease import Active, PlannerLease
from .lifecycle import PlannerLifecycle  # issue 16: lifecycle, bond, Nav2 actions
from .map_intake import MapCounts, MapState, convert_map
from .parameters import AllOrNothingParameterService, ParameterHandler, declare_parameters
from .run import run_node

__all__ = ["IllmPlannerNode", "NoMapError", "MapState", "MAP_QOS", "LATCHED_QOS", "NODE_NAME", "main",
           "SERVICE_QOS", "PLAN_WORKERS", "PLAN_QUEUE_SIZE", "SHUTDOWN_GRACE", "DUPLICATE_CHECK_DELAY"]

NODE_NAME = "illm_planner"

#: The map_server QoS: a late subscriber still gets the last map.
MAP_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The same for ``plan`` and ``~/waypoints``: RViz opened later sees the last plan.
LATCHED_QOS = MAP_QOS

#: Threads that plan (an LLM call waits on one of them, never on an executor thread).
PLAN_WORKERS = 4
#: Requests accepted but not yet planning; beyond this the node answers at once
#: with a NodeBusyError failure instead of letting callers wait indefinitely.
PLAN_QUEUE_SIZE = 64
#: Requests DDS keeps for the service (and responses it keeps to send): the
#: default depth of 10 silently drops the rest of a burst of 32 clients.
#: The bound: DDS keeps at most 256 requests per service, so one client with
#: more than 256 calls in flight at once loses the extras inside DDS (no
#: answer, no error: its futures never complete). Keep a client's calls in
#: flight under 256; the node itself refuses beyond PLAN_WORKERS +
#: PLAN_QUEUE_SIZE (68) at once with NodeBusyError, so more buys nothing.
SERVICE_QOS = QoSProfile(depth=256, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: Seconds shutdown waits for plans and learning in flight (searches stop at
#: their next budget; an LLM call still waiting is abandoned).
SHUTDOWN_GRACE = 2.0
#: Seconds between the start-up checks of the graph for another node of the same name (graph_check.py).
DUPLICATE_CHECK_DELAY = 2.0


class NoMapError(PlanningError):
    """A plan was requested before any valid map arrived."""


def _default_planner_factory(config: PlannerConfig):
    from ..planner import IllmPlanner  # late: the node module must import without the planner's deps
    return IllmPlanner(config)


class IllmPlannerNode(PlannerLifecycle, LifecycleNode):
    """The iLLM-A* planner node (name ``illm_planner``).

    Parameters
    ----------
    planner_factory : callable, optional
        ``config -> planner`` with the :class:`~illm_planner.planner.IllmPlanner`
        API; defaults to ``IllmPlanner(config)``. Tests pass a wrapper. A
        planner with a ``close()`` is closed once replaced and unused, and
        when the node is destroyed.
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``,
        ``namespace``, ``cli_args`` ...).

    Raises
    ------
    ConfigError
        A parameter is invalid; the message names it and why. The node is
        destroyed before the error propagates.
    """

    def __init__(self, *, planner_factory: Optional[Callable[[PlannerConfig], Any]] = None, **kwargs):
        t0 = time.perf_counter()
        # Our own parameter services: ~/set_parameters applies a request all or nothing.
        super().__init__(NODE_NAME, **kwargs, start_parameter_services=False)
        self._learning: Optional[LearningWorker] = None
        self._lease: Optional[PlannerLease] = None
        # The current map's landmarks, in a background thread (map intake and parameter changes restart it).
        self._landmarks = LandmarkPrecompute(name="illm_planner_landmarks", log=self._log)
        self._landmarks_lock = threading.Lock()
        try:
            self._setup(planner_factory or _default_planner_factory)
        except BaseException:
            # Leave no half-built node registered with the context.
            if self._learning is not None:
                self._learning.stop(SHUTDOWN_GRACE)
            if self._lease is not None:
                self._lease.close_current()
            self._landmarks.stop(SHUTDOWN_GRACE)
            super().destroy_node()
            raise
        self.startup_seconds = time.perf_counter() - t0
        config = self._lease.current.config
        self._log("info", f"ready in {self.startup_seconds:.2f} s: map topic {config.map_topic!r}, "
                          f"service {self.resolve_service_name('~/plan_path')!r}, "
                          f"waypoint source {config.resolved_source!r}")
        self._lifecycle_start()  # issue 16: autostart true configures and activates now

    # -- set-up -----------------------------------------------------------------
    def _setup(self, planner_factory):
        self._planner_factory = planner_factory
        self._destroyed = False
        self._work_stopped = False
        self._maps = MapCounts()
        # Set once shutdown begins: queued requests are refused, searches stop.
        self._cancel = threading.Event()

        config = declare_parameters(self)
        self._lease = PlannerLease(config, self._build_planner(config), close=self._close_planner)
        self._warmup()
        self._parameter_service = AllOrNothingParameterService(self)
        ParameterHandler(self, current=lambda: self._lease.current.config, apply=self._apply_config,
                         log=self._log)

        self._map_group = MutuallyExclusiveCallbackGroup()
        self._plan_pub = LatchedOnDemandPublisher(self, Path, "plan", LATCHED_QOS, self._log)
        self._markers_pub = self.create_publisher(MarkerArray, "~/waypoints", LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._map_sub = self.create_subscription(OccupancyGrid, config.map_topic, self._on_map, MAP_QOS,
                                                 callback_group=self._map_group)
        # The callback only queues; planning threads answer (see deferred_service). Publishing
        # `plan` (~10 ms for 1000 poses) happens after the response is sent.
        self._plans = DeferredService(self._serve_if_active, self._refuse, workers=PLAN_WORKERS,
                                      queue_size=PLAN_QUEUE_SIZE, log=self._log, name="illm_planner_plan")
        self._service = self.create_service(GetPlan, "~/plan_path", self._plans.on_request, qos_profile=SERVICE_QOS,
                                            callback_group=ReentrantCallbackGroup())
        self._plans.attach(self._service)
        self._learning = LearningWorker(cancel=self._cancel, log=self._log)
        self._duplicate_check = schedule_duplicate_name_check(self, DUPLICATE_CHECK_DELAY, self._map_group, self._log)
        self._lifecycle_setup()  # issue 16 (lifecycle.py, nav2_server.py)

    def _log(self, severity: str, text: str) -> None:
        """Log one line; never raises.

        rclpy binds a severity to each call site and raises ValueError when
        one line logs at a second severity, so every severity has its own line.
        """
        try:
            logger = self.get_logger()
            if severity == "error":
                logger.error(text)
            elif severity == "warning":
                logger.warning(text)
            else:
                logger.info(text)
        except Exception:  # noqa: BLE001 - a log line must never cost a request or the node
            pass

    def _build_planner(self, config: PlannerConfig):
        try:
            return self._planner_factory(config)
        except PlanningError:
            raise
        except (OSError, ValueError, TypeError) as exc:
            raise ConfigError(f"cannot build the planner from the configuration: {exc}") from exc

    def _close_planner(self, planner) -> None:
        """Close ``planner`` without waiting for its calls (a factory's object may have no close())."""
        close = getattr(planner, "close", None)
        if not callable(close):
            return
        try:
            close()
        except Exception as exc:  # noqa: BLE001 - a planner that fails to close must not stop the node
            self._log("warning", f"closing a planner failed: {type(exc).__name__}: {exc}")

    @staticmethod
    def _warmup():
        # Load (or compile) the search kernels now, so the first request is not
        # the one that pays for it; with numba's on-disk cache this is quick.
        try:
            from ..core.search import warmup
        except ImportError:
            return
        warmup()

    # -- public read-only views (tests, demo) -------------------------------
    @property
    def config(self) -> PlannerConfig:
        """The validated configuration in use."""
        return self._lease.current.config

    @property
    def planner(self):
        """The planner in use (rebuilt on every accepted parameter change)."""
        return self._lease.current.planner

    @property
    def map_state(self) -> Optional[MapState]:
        """The current map, or None before the first valid one."""
        return self._lease.current.map

    def wait_for_maps(self, count: int, timeout: float) -> bool:
        """Wait until ``count`` map messages were handled (accepted or rejected)."""
        return self._maps.wait(count, timeout)

    @property
    def maps_seen(self) -> int:
        """Map messages handled so far (accepted + rejected)."""
        return self._maps.seen

    @property
    def maps_rejected(self) -> int:
        """Map messages refused as malformed or too large."""
        return self._maps.rejected

    @property
    def landmark_precompute(self) -> LandmarkPrecompute:
        """The background landmark precompute of the current map (``wait``, ``complete``; tests, benchmarks)."""
        return self._landmarks

    def wait_learning_idle(self, timeout: float) -> bool:
        """Wait until every enqueued learning job has finished."""
        return self._learning.wait_idle(timeout)

    @property
    def learning_stats(self):
        """``enqueued``, ``finished`` and ``dropped`` learning jobs."""
        return self._learning.stats

    @property
    def last_learn_outcome(self):
        """The outcome of the last learning job (None before one finished)."""
        return self._learning.last_outcome

    @property
    def plans_pending(self) -> int:
        """Requests queued or planning, not yet answered."""
        return self._plans.pending

    # -- parameters (validated by .parameters, applied here) ---------------------
    def _apply_config(self, old: PlannerConfig, new: PlannerConfig) -> None:
        """Make ``new`` current with a planner built from it, its map policy re-applied to the current map.

        Called by the ParameterHandler, one change at a time.
        """
        planner = self._build_planner(new)
        try:
            old_policy, policy = MapPolicy.from_config(old), MapPolicy.from_config(new)
            while True:  # until no map arrived while this one was re-applied
                current = self._lease.current.map
                regridded = current
                if current is not None and policy != old_policy:
                    regridded = current.under(old_policy, policy)  # a costmap is converted again
                if self._lease.swap(new, planner, regridded, expected_map=current):
                    self._prepare_landmarks()
                    return
        except BaseException:
            self._close_planner(planner)
            raise

    # -- map ------------------------------------------------------------------
    def _on_map(self, msg: OccupancyGrid) -> None:
        t0 = time.perf_counter()
        self._last_map_msg = (self._on_map, msg)  # re-applied by clear_entirely_global_costmap
        rejected = True
        try:
            while True:  # converted under the policy in use when it is made current
                config = self._lease.current.config
                policy = MapPolicy.from_config(config)
                grid = convert_map(msg, policy, config.max_map_cells)
                previous = self._lease.current.map
                state = MapState(grid, msg.header, 1 if previous is None else previous.generation + 1)
                if self._lease.set_map(state, unless=lambda cur, p=policy: MapPolicy.from_config(cur.config) != p):
                    break
            self._prepare_landmarks()
            rejected = False
            self._log(
                "info",
                f"map {state.generation} accepted: {grid.width} x {grid.height} cells at {grid.frame.resolution:g} m, "
                f"frame {short_repr(grid.frame.frame_id)}, origin ({grid.frame.origin_x:g}, {grid.frame.origin_y:g}, "
                f"yaw {grid.frame.origin_yaw:g}), inflation {grid.inflation_radius} cells, "
                f"{(time.perf_counter() - t0) * 1e3:.1f} ms")
        except InputError as exc:
            kept = "keeping the previous map" if self._lease.current.map is not None else "still no map"
            self._log("error", f"map rejected ({kept}): {exc}")
        except Exception as exc:  # noqa: BLE001 - a bad message must never kill the node
            self._log("error", f"map rejected by an internal error: {type(exc).__name__}: {exc}")
        finally:
            self._maps.handled(rejected)

    def _prepare_landmarks(self) -> None:
        """(Re)start the landmark precompute for the current map and config; cancels an obsolete one. Quick.

        Called after every change of either (map intake, parameter change),
        reading the current pair under one lock: whichever call comes last
        sees the last change, so the fill left running is the current map's.
        """
        try:
            with self._landmarks_lock:
                active = self._lease.current
                cfg = active.config
                self._landmarks.start(None if active.map is None else active.map.grid,
                                      cfg.landmark_cost_weight(), cfg.connectivity)
        except Exception as exc:  # noqa: BLE001 - e.g. no thread left: the map and the config stay taken
            self._log("warning", f"landmark precompute not started, plans compute their landmarks themselves: "
                                 f"{type(exc).__name__}: {exc}")

    # -- service --------------------------------------------------------------
    @staticmethod
    def _tolerance_cells(tolerance_m: float, config: PlannerConfig, grid: Grid) -> float:
        tol = float(tolerance_m)
        if not math.isfinite(tol) or tol < 0:
            raise InputError(f"tolerance must be a finite number of metres >= 0, got {tol!r}")
        if tol == 0:
            tol = config.default_tolerance
        return tol / grid.frame.resolution

    def _serve_leased(self, request: GetPlan.Request, response: GetPlan.Response):
        # Leased: a parameter change cannot close this planner under the call.
        active = self._lease.take()
        try:
            return self._serve_plan(request, response, active)
        finally:
            self._lease.give_back(active)

    @staticmethod
    def _frame_of(current: Optional[MapState], request) -> str:
        return reply_frame_id(request.goal, current and current.grid)

    def _refuse(self, request, response, reason: str, error: bool = False) -> None:
        """Make ``response`` the empty-path failure for ``reason``."""
        try:
            stamp = self.get_clock().now().to_msg()
            response.plan = Path()
            response.plan.header.stamp = stamp
            response.plan.header.frame_id = self._frame_of(self._lease.current.map, request)
            self._fail(reason, stamp, error=error)
        except Exception:  # noqa: BLE001 - the empty response still goes out
            pass

    def _serve_plan(self, request: GetPlan.Request, response: GetPlan.Response,
                    active: Active) -> Optional[Callable[[], None]]:
        """Fill ``response`` from the map and config leased together; returns what to publish once sent."""
        t0 = time.perf_counter()
        stamp = self.get_clock().now().to_msg()
        current = active.map
        response.plan.header.stamp = stamp
        response.plan.header.frame_id = self._frame_of(current, request)
        try:
            if current is None:
                raise NoMapError(f"no map received yet on {self._map_sub.topic_name!r}")
            grid = current.grid
            start = cell_from_pose(request.start, grid, "start")
            goal = cell_from_pose(request.goal, grid, "goal")
            tolerance = self._tolerance_cells(request.tolerance, active.config, grid)
            result = active.planner.plan(grid, start, goal, tolerance=tolerance, cancel=self._cancel)
            response.plan = path_from_cells(result.poses, grid, request.start, request.goal, stamp)
        except PlanningError as exc:
            self._fail(f"{type(exc).__name__}: {exc}", stamp)
            return None
        except Exception as exc:  # noqa: BLE001 - a bug must cost one request, not the node
            self._fail(f"internal error {type(exc).__name__}: {exc}", stamp, error=True)
            return None

        res_m = grid.frame.resolution
        fallback = f", fallback: {result.fallback}" if result.fallback else ""
        self._log(
            "info",
            f"plan {start} -> {tuple(int(v) for v in result.goal)}: {len(result.path)} cells, "
            f"{result.length * res_m:.2f} m, source {result.source}{fallback}, "
            f"{len(result.waypoints_selected)} waypoints, search {result.search_ms:.1f} ms, "
            f"total {(time.perf_counter() - t0) * 1e3:.1f} ms")
        self._learn_from(active, grid, start, goal, result, tolerance)
        return lambda: self._publish_plan(response.plan, result, grid, stamp)

    def _learn_from(self, active: Active, grid: Grid, start, goal, result, tolerance: float) -> None:
        """Hand an LLM episode of a successful plan (GetPlan or a Nav2 goal's leg) to the learning worker."""
        if active.config.learning and getattr(result, "episode", None) is not None:
            self._learning.enqueue(active.planner, grid, start, goal, result, tolerance)

    def _publish_plan(self, path: Path, result, grid: Grid, stamp) -> None:
        """``plan``, ``~/waypoints`` and ``/diagnostics`` for a successful plan."""
        try:
            self._plan_pub.publish(path)
            self._markers_pub.publish(markers_from_waypoints(result.waypoints_raw, result.waypoints_valid,
                                                             result.waypoints_selected, grid, stamp))
            self._diag_pub.publish(diagnostics_from_result(result, stamp, resolution=grid.frame.resolution))
        except Exception as exc:  # noqa: BLE001 - e.g. the context is shutting down
            self._log("warning", f"could not publish the plan topics: {exc}")

    def _fail(self, reason: str, stamp, error: bool = False) -> None:
        self._log("error" if error else "warning", f"plan_path failed: {reason}")
        try:
            self._diag_pub.publish(diagnostics_from_failure(reason, stamp))
        except Exception:  # noqa: BLE001 - the failure is already logged
            pass

    # -- shutdown ---------------------------------------------------------------
    def begin_shutdown(self) -> None:
        """Stop taking work: cancel searches in flight, refuse queued and new requests. Quick, idempotent."""
        self._cancel.set()
        self._landmarks.stop()
        getattr(getattr(self, "_nav2", None), "shutdown", lambda: None)()  # issue 16: Nav2 goals
        if self._learning is not None:
            self._learning.begin_stop()
        plans = getattr(self, "_plans", None)
        if plans is not None:
            plans.begin_stop()

    def stop_work(self) -> None:
        """Cancel work in flight and stop the workers, each wait bounded by :data:`SHUTDOWN_GRACE`.

        Searches stop at their next budget of expansions; queued requests are
        answered with an empty path; a few-shot store write in progress
        completes first; a plan still running after the grace (an LLM call,
        or a step that does not check for cancellation) is abandoned (its
        thread is a daemon). Idempotent.
        """
        if self._work_stopped:
            return
        self._work_stopped = True
        self.begin_shutdown()
        deadline = time.monotonic() + SHUTDOWN_GRACE
        busy = self._plans.stop(SHUTDOWN_GRACE) if hasattr(self, "_plans") else 0
        nav2 = getattr(self, "_nav2", None)
        # Goal workers share the plans' grace: their goals already have a result (begin_shutdown).
        busy += nav2.join(max(0.0, deadline - time.monotonic())) if nav2 is not None else 0
        if busy:
            # What they wait on is not known here (an LLM answer, a coarse sketch ...): say only that they are left.
            self._log("warning", f"shutting down with {busy} plan(s) still running after {SHUTDOWN_GRACE:g} s: "
                                 "answered \"shutting down\", their threads abandoned")
        if self._learning is not None:
            self._learning.stop(SHUTDOWN_GRACE)
        self._landmarks.stop(SHUTDOWN_GRACE)

    def destroy_node(self) -> None:
        """:meth:`stop_work`, close the planner, destroy the node."""
        if self._destroyed:
            return
        self._destroyed = True
        self.stop_work()
        self._lease.close_current()
        super().destroy_node()


def main(args=None) -> int:
    """Entry point of ``ros2 run illm_planner illm_planner_node`` (signals and shutdown: :mod:`.run`).

    Returns 0 on SIGINT / SIGTERM or external shutdown (also during
    start-up), 2 when the parameters are invalid.
    """
    return run_node(_node_with_start_up_heap_frozen, args=args, logger_name=NODE_NAME, grace=SHUTDOWN_GRACE)


def _node_with_start_up_heap_frozen() -> IllmPlannerNode:
    """The node, and what its start-up left in memory moved out of the garbage collector's sight.

    After start-up the process holds ~130,000 tracked objects (numba's compiler, rclpy, the
    message modules) that live as long as it does. Every full collection swept them all:
    about 50 ms, run inside whichever request's allocations triggered it. Frozen
    (``gc.freeze``), they are never swept; the collector still frees the cycles made later,
    and refcounting still frees a frozen object that is dropped (a frozen object that
    becomes part of cyclic garbage is never freed: start-up objects released later, such as
    the bond, drop their references instead). Only the process entry does
    this: a test process building nodes keeps its collector as it is.
    """
    node = IllmPlannerNode()
    gc.collect()  # what start-up left as garbage is freed, not frozen
    gc.freeze()
    return node


if __name__ == "__main__":
    raise SystemExit(main())
