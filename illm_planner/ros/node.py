"""The ROS 2 node ``illm_planner``: OccupancyGrid in, ``nav_msgs/srv/GetPlan`` out.

Interfaces
----------
Subscribes
    ``map`` (parameter ``map_topic``), ``nav_msgs/OccupancyGrid``, QoS reliable +
    transient local + keep last 1 (the map_server QoS), so a node started after
    the map server still receives the map.
Serves
    ``~/plan_path`` (``/illm_planner/plan_path``), ``nav_msgs/srv/GetPlan``: poses
    in the map frame (empty frame id = map frame), ``tolerance`` in metres
    (0 = parameter ``default_tolerance``). A failure returns an empty path whose
    header names the map frame, and logs one line with the reason. QoS
    :data:`SERVICE_QOS` (reliable, keep last 256).
Publishes
    ``plan`` (``nav_msgs/Path``, the last plan, transient local), ``~/waypoints``
    (``visualization_msgs/MarkerArray``, transient local) and ``/diagnostics``
    (``diagnostic_msgs/DiagnosticArray``).

Parameters
----------
One per :class:`~illm_planner.config.PlannerConfig` field, same name and
default (``config/illm_planner.yaml`` holds the same values). They are
validated together into one frozen config at start-up (an invalid value
stops the node with the reason) and on every ``ros2 param set`` (an invalid
value is refused with the reason, the old config stays). ``map_topic`` is
read-only after start-up.

Threading
---------
The service callback only queues the request (:data:`PLAN_QUEUE_SIZE`);
:data:`PLAN_WORKERS` planning threads take it from there and send the
response when the plan is done, so no executor thread waits on a search or
an LLM call and the map callback (its own mutually exclusive group) and
parameter changes are never held up by planning. A full queue is refused
at once with an empty path (``NodeBusyError``). The current map and the
current (config, planner) pair are each one immutable object swapped by a
single assignment: a plan reads both references once and finishes on what
it started with. Learning runs on one worker thread fed by a bounded queue,
after the response is built, so it never delays a plan. No callback lets
an exception escape: a bug costs one request (or refuses one parameter
change, or one map), never the node.

A planner replaced by a parameter change is closed (its LLM sessions
released) as soon as no service call is using it: at once in the parameter
callback when it is idle, else by the last call that was using it, when
that call returns, so the callback never waits for a slow LLM. The planner
in use is closed when the node is destroyed.

Shutdown (:meth:`IllmPlannerNode.stop_work`, :func:`main`): searches are
cancelled between budgets of expansions, queued requests are answered
"shutting down", a store write in progress finishes, and each wait is
bounded by :data:`SHUTDOWN_GRACE`.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from dataclasses import dataclass, fields
from typing import Any, Callable, Dict, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid, Path
from nav_msgs.srv import GetPlan
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from msg_adapters import (
    cell_from_pose,
    diagnostics_from_failure,
    diagnostics_from_result,
    grid_from_occupancy_grid,
    markers_from_waypoints,
    path_from_cells,
)

from ..config import NUMERIC_LIMITS, PlannerConfig, config_from_mapping
from ..core.errors import ConfigError, InputError, PlanningError, SearchCancelledError, short_repr
from ..core.grid import Grid
from ..guidance.llm_client import redact_url
from .deferred_service import DeferredService
from .run import run_node

__all__ = ["IllmPlannerNode", "NoMapError", "MapState", "MAP_QOS", "LATCHED_QOS", "NODE_NAME",
           "PARAMETER_DESCRIPTIONS", "MAX_INFLATION_CELLS", "inflation_cells", "main",
           "SERVICE_QOS", "PLAN_WORKERS", "PLAN_QUEUE_SIZE", "SHUTDOWN_GRACE"]

NODE_NAME = "illm_planner"

#: The map_server QoS: a late subscriber still gets the last map.
MAP_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The same for ``plan`` and ``~/waypoints``: RViz opened later sees the last plan.
LATCHED_QOS = MAP_QOS

LEARN_QUEUE_SIZE = 8

#: Threads that plan (an LLM call waits on one of them, never on an executor thread).
PLAN_WORKERS = 4
#: Requests accepted but not yet planning; beyond this the node answers at once
#: with a NodeBusyError failure instead of letting callers wait indefinitely.
PLAN_QUEUE_SIZE = 64
#: Requests DDS keeps for the service (and responses it keeps to send): the
#: default depth of 10 silently drops the rest of a burst of 32 clients.
SERVICE_QOS = QoSProfile(depth=256, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: Seconds shutdown waits for plans and learning in flight (searches stop at
#: their next budget; an LLM call still waiting is abandoned).
SHUTDOWN_GRACE = 2.0

#: name -> description. The ranges `ros2 param describe` shows come from
#: config.NUMERIC_LIMITS, the table validate_config checks.
PARAMETER_DESCRIPTIONS: Dict[str, str] = {
    "map_topic": "OccupancyGrid topic to plan on (read-only after start-up)",
    "occupied_threshold": "map values >= this are obstacles",
    "allow_unknown": "plan through unknown (-1) cells",
    "robot_radius": "obstacle inflation radius in metres (rounded up to cells)",
    "default_tolerance": "goal tolerance in metres when a request asks for 0",
    "connectivity": "grid connectivity: 4 or 8 (8 = no corner cutting)",
    "cost_weight": "a move of length d into a cell of cost v costs d*(1 + cost_weight*v/100); 0 = binary map",
    "inflation_radius": "soft inflation (Nav2 inflation layer) out to this many metres; 0 = off",
    "cost_scaling_factor": "soft inflation decay per metre beyond robot_radius",
    "smooth": "pull the path taut (any-angle) and resample it at the map resolution",
    "top_k": "OPEN entries re-scored at once on a waypoint switch",
    "max_expansions": "search expansion limit per plan, 0 = unlimited",
    "time_limit": "search time limit per plan in seconds, 0 = unlimited",
    "waypoint_source": "auto | llm | coarse | none (auto = llm when llm_base_url is set, else coarse)",
    "fallback_source": "coarse | none: used when the LLM fails",
    "selection": "waypoint selection: start | uniform | goal | random | all",
    "select_count": "waypoints kept by the selection",
    "selection_seed": "seed of the random selection",
    "snap_radius": "cells an occupied waypoint may be moved to a free cell",
    "coarse_extent": "longest side of the coarse planner's pooled grid",
    "llm_base_url": "OpenAI-compatible base URL (http:// or https://), empty = no LLM",
    "llm_model": "LLM model name",
    "llm_timeout": "deadline in seconds of the whole LLM step (token counts, retries, reading)",
    "llm_api_key_env": "name of the environment variable holding the LLM API key",
    "llm_max_tokens": "max tokens of an LLM answer",
    "llm_temperature": "LLM sampling temperature",
    "llm_context_tokens": "the LLM server's context size in tokens: prompt plus answer fit in it",
    "llm_response_format": "how the answer schema is sent: auto | json_schema | json_object_schema | none",
    "llm_prompt_throughput": "prompt tokens/s assumed of the LLM server until its answers measure it",
    "prompt_max_extent": "longest map side shown to the LLM; larger maps are pooled",
    "prompt_max_segments": "most barrier segments in a prompt",
    "store_path": "few-shot store JSON file; empty = no store (no examples, nothing learnt)",
    "store_capacity": "most few-shot examples kept",
    "learning": "store plans that beat the plain baseline as few-shot examples",
    "theta_length": "learning threshold: relative path length gain",
    "theta_time": "learning threshold: relative search time gain",
    "theta_memory": "learning threshold: relative memory gain",
}

_FIELDS = tuple(f.name for f in fields(PlannerConfig))
_READ_ONLY = frozenset({"map_topic"})
# Config fields that change how a map message becomes a grid.
# (cost_weight is not: it weighs the grid's costs, computed once per grid, in the search.)
_GRID_POLICY = frozenset({"occupied_threshold", "allow_unknown", "robot_radius", "inflation_radius",
                          "cost_scaling_factor"})


class NoMapError(PlanningError):
    """A plan was requested before any valid map arrived."""


@dataclass(frozen=True)
class MapState:
    """The current map: swapped as one reference, never mutated.

    Attributes
    ----------
    grid : Grid
        Built with the config's obstacle policy.
    header : std_msgs.msg.Header
        Header of the message it came from.
    generation : int
        1 for the first accepted map, +1 for every later one.
    """

    grid: Grid
    header: Header
    generation: int


@dataclass(frozen=True)
class _Active:
    """The config and the planner built from it: swapped together."""

    config: PlannerConfig
    planner: Any


#: Most inflation cells a map may need (robot_radius's 5 m bound at 5 mm per
#: cell). Past 16 cells inflation is a distance transform, linear in the map
#: whatever the radius; the cap keeps a degenerate resolution (1e-300 m)
#: from turning a radius into an astronomic cell count.
MAX_INFLATION_CELLS = 1000


def inflation_cells(robot_radius: float, resolution: float) -> int:
    """Obstacle inflation in cells for a robot radius in metres (rounded up).

    Raises
    ------
    InputError
        More than :data:`MAX_INFLATION_CELLS` cells at this resolution.
    """
    if robot_radius <= 0:
        return 0
    # The epsilon keeps 0.10 m / 0.05 m at 2 cells despite float rounding.
    cells = robot_radius / resolution - 1e-9
    if not cells <= MAX_INFLATION_CELLS:  # also refuses inf / nan from a tiny resolution
        raise InputError(f"robot_radius {robot_radius:g} m is {cells:.3g} cells at {resolution:g} m per cell; "
                         f"inflation is limited to {MAX_INFLATION_CELLS} cells")
    return int(math.ceil(cells))


def _with_soft_inflation(grid: Grid, config: PlannerConfig) -> Grid:
    """``grid`` with the config's soft inflation layer, its costs computed now (once per map)."""
    if config.inflation_radius > 0:
        res = grid.frame.resolution
        grid = grid.with_costs(config.inflation_radius / res, config.cost_scaling_factor * res)
    # Computed here, in the map callback, not in the first plan.
    if config.cost_weight > 0:
        grid.costs  # noqa: B018
    grid.clearance  # noqa: B018 - for the plan's clearance figures
    return grid


def _default_planner_factory(config: PlannerConfig):
    from ..planner import IllmPlanner  # late: the node module must import without the planner's deps
    return IllmPlanner(config)


def _descriptor(name: str, default) -> ParameterDescriptor:
    text = PARAMETER_DESCRIPTIONS.get(name, "")
    lim = NUMERIC_LIMITS.get(name)
    span = "" if lim is None else f"range {lim.low:g}{' (excluded)' if lim.low_open else ''}..{lim.high:g}, "
    d = ParameterDescriptor(description=f"{text} ({span}default {default!r})", read_only=name in _READ_ONLY)
    if lim is not None and isinstance(default, int):
        d.integer_range = [IntegerRange(from_value=int(lim.low), to_value=int(lim.high), step=lim.step)]
    elif lim is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(lim.low), to_value=float(lim.high))]
    return d


_STOP = object()


class IllmPlannerNode(Node):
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
        super().__init__(NODE_NAME, **kwargs)
        try:
            self._setup(planner_factory or _default_planner_factory)
        except BaseException:
            # Leave no half-built node registered with the context.
            self._stop_learning_worker()
            active = getattr(self, "_active", None)
            if active is not None:
                self._close_planner(active.planner)
            super().destroy_node()
            raise
        self.startup_seconds = time.perf_counter() - t0
        self._log(
            "info",
            f"ready in {self.startup_seconds:.2f} s: map topic {self._active.config.map_topic!r}, "
            f"service {self.resolve_service_name('~/plan_path')!r}, "
            f"waypoint source {self._active.config.resolved_source!r}")

    # -- set-up -----------------------------------------------------------------
    def _setup(self, planner_factory):
        self._planner_factory = planner_factory
        # Guards the (config, map) pair against a map and a parameter change racing.
        self._swap_lock = threading.Lock()
        # Guards _users and every assignment of _active: which planner each
        # running service call uses, so a replaced one is closed exactly once,
        # when nothing uses it.
        self._lease_lock = threading.Lock()
        self._users: Dict[int, int] = {}  # id(planner) -> service calls using it
        self._map: Optional[MapState] = None
        self._map_cond = threading.Condition()
        self._maps_seen = 0
        self._maps_rejected = 0
        self._learn_cond = threading.Condition()
        self._learn_queue: "queue.Queue" = queue.Queue(maxsize=LEARN_QUEUE_SIZE)
        self._learn_enqueued = 0
        self._learn_finished = 0
        self._learn_dropped = 0
        self._learn_stopping = False
        self._learn_thread: Optional[threading.Thread] = None
        self._destroyed = False
        self._work_stopped = False
        self.last_learn_outcome = None
        # Set once shutdown begins: queued requests are refused, searches stop.
        self._cancel = threading.Event()
        # Guards the store write in progress: shutdown waits for it, never cuts it.
        self._store_write = threading.Lock()

        defaults = PlannerConfig()
        problems = []
        # One at a time, so every bad override is reported, not just the first.
        for name in _FIELDS:
            default = getattr(defaults, name)
            try:
                self.declare_parameter(name, default, _descriptor(name, default))
            except InvalidParameterValueException as exc:
                # rclpy's text is "Invalid parameter value (v) for parameter. Reason: <why>: <name>".
                reason = str(exc).partition("Reason: ")[2] or str(exc)
                if reason.endswith(f": {name}"):
                    reason = reason[: -len(name) - 2]
                problems.append(f"{name}={self._override_value(name)!r}: {reason}")
            except (InvalidParameterTypeException, ParameterException) as exc:
                text = str(exc)
                problems.append(text[: -len(name) - 2] if text.endswith(f": {name}") else text)
        # The declared ones (refused overrides fell back to no value) are checked together.
        values = {name: self.get_parameter(name).value for name in _FIELDS if self.has_parameter(name)}
        try:
            config = config_from_mapping(values)
        except ConfigError as exc:
            problems.append(str(exc))
        if problems:
            raise ConfigError("invalid parameter(s) at start-up: " + "; ".join(problems))
        self._active = _Active(config, self._build_planner(config))
        self._warmup()

        self._map_group = MutuallyExclusiveCallbackGroup()
        self._service_group = ReentrantCallbackGroup()
        self._plan_pub = self.create_publisher(Path, "plan", LATCHED_QOS)
        self._markers_pub = self.create_publisher(MarkerArray, "~/waypoints", LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._map_sub = self.create_subscription(OccupancyGrid, config.map_topic, self._on_map, MAP_QOS,
                                                 callback_group=self._map_group)
        # The callback only queues; planning threads answer (see deferred_service). Publishing
        # `plan` (~10 ms for 1000 poses) happens after the response is sent.
        self._plans = DeferredService(self._serve_leased, self._refuse, workers=PLAN_WORKERS,
                                      queue_size=PLAN_QUEUE_SIZE, log=self._log, name="illm_planner_plan")
        self._service = self.create_service(GetPlan, "~/plan_path", self._plans.on_request, qos_profile=SERVICE_QOS,
                                            callback_group=self._service_group)
        self._plans.attach(self._service)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._learn_thread = threading.Thread(target=self._learn_worker, name="illm_planner_learning",
                                              daemon=True)
        self._learn_thread.start()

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

    def _override_value(self, name: str):
        p = self._parameter_overrides.get(name)
        return None if p is None else p.value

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

    def _lease_active(self) -> Tuple[_Active, Optional[MapState]]:
        """The current (config, planner), counted as in use until :meth:`_return_active`, and its map."""
        with self._lease_lock:
            active = self._active
            key = id(active.planner)
            self._users[key] = self._users.get(key, 0) + 1
            return active, self._map

    def _return_active(self, active: _Active) -> None:
        """End a use; the last use of a replaced planner closes it."""
        planner = active.planner
        with self._lease_lock:
            key = id(planner)
            left = self._users.pop(key) - 1
            if left:
                self._users[key] = left
            retired = left == 0 and self._active.planner is not planner
        if retired:
            self._close_planner(planner)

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
        return self._active.config

    @property
    def planner(self):
        """The planner in use (rebuilt on every accepted parameter change)."""
        return self._active.planner

    @property
    def map_state(self) -> Optional[MapState]:
        """The current map, or None before the first valid one."""
        return self._map

    def wait_for_maps(self, count: int, timeout: float) -> bool:
        """Wait until ``count`` map messages were handled (accepted or rejected)."""
        deadline = time.monotonic() + timeout
        with self._map_cond:
            while self._maps_seen < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._map_cond.wait(left)
            return True

    @property
    def maps_seen(self) -> int:
        """Map messages handled so far (accepted + rejected)."""
        return self._maps_seen

    @property
    def maps_rejected(self) -> int:
        """Map messages refused as malformed."""
        return self._maps_rejected

    def wait_learning_idle(self, timeout: float) -> bool:
        """Wait until every enqueued learning job has finished."""
        deadline = time.monotonic() + timeout
        with self._learn_cond:
            while self._learn_finished < self._learn_enqueued:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._learn_cond.wait(left)
            return True

    @property
    def learning_stats(self) -> Dict[str, int]:
        """``enqueued``, ``finished`` and ``dropped`` learning jobs."""
        with self._learn_cond:
            return {"enqueued": self._learn_enqueued, "finished": self._learn_finished,
                    "dropped": self._learn_dropped}

    # -- parameters -----------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        try:
            return self._set_parameters(params)
        except Exception as exc:  # noqa: BLE001 - a bad value must be refused, not kill the node
            reason = f"internal error {type(exc).__name__}: {exc}"
            self._log("error", f"parameter change refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)

    def _set_parameters(self, params) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in _FIELDS}
        if not changes:
            return SetParametersResult(successful=True)
        with self._swap_lock:
            old = self._active
            try:
                config = config_from_mapping(changes, base=old.config)
                planner = self._build_planner(config) if config != old.config else old.planner
            except (ConfigError, PlanningError) as exc:
                self._log("warning", f"parameter change refused: {exc}")
                return SetParametersResult(successful=False, reason=str(exc))
            current = regridded = self._map
            if current is not None and any(getattr(config, k) != getattr(old.config, k) for k in _GRID_POLICY):
                try:
                    grid = self._regrid(current.grid, config)
                except InputError as exc:
                    self._log("warning", f"parameter change refused: the current map cannot use it: {exc}")
                    return SetParametersResult(successful=False, reason=f"current map cannot use it: {exc}")
                regridded = MapState(grid, current.header, current.generation)
            elif current is not None and config.cost_weight > 0:
                current.grid.costs  # noqa: B018 - computed now, not in the next plan
            with self._lease_lock:  # map and config change together: a plan never sees one without the other
                self._map, self._active = regridded, _Active(config, planner)
                # In use: the last call using it closes it (see _return_active).
                retired = planner is not old.planner and id(old.planner) not in self._users
        if retired:
            self._close_planner(old.planner)
        # A base URL may carry user:password@; never log it in clear.
        shown = {k: (redact_url(v) if k == "llm_base_url" and isinstance(v, str) else v) for k, v in changes.items()}
        self._log("info", "parameters updated: " + ", ".join(f"{k}={v!r}" for k, v in sorted(shown.items())))
        return SetParametersResult(successful=True)

    @staticmethod
    def _regrid(grid: Grid, config: PlannerConfig) -> Grid:
        return _with_soft_inflation(Grid(grid.values, occupied_threshold=config.occupied_threshold,
                                         allow_unknown=config.allow_unknown,
                                         inflation_radius=inflation_cells(config.robot_radius,
                                                                          grid.frame.resolution),
                                         frame=grid.frame), config)

    # -- map ------------------------------------------------------------------
    def _on_map(self, msg: OccupancyGrid) -> None:
        t0 = time.perf_counter()
        try:
            with self._swap_lock:
                config = self._active.config
                res = float(msg.info.resolution)
                radius = inflation_cells(config.robot_radius, res) if math.isfinite(res) and res > 0 else 0
                grid = grid_from_occupancy_grid(msg, occupied_threshold=config.occupied_threshold,
                                                allow_unknown=config.allow_unknown, inflation_radius=radius)
                grid = _with_soft_inflation(grid, config)
                previous = self._map
                generation = 1 if previous is None else previous.generation + 1
                self._map = MapState(grid, msg.header, generation)
            self._log(
                "info",
                f"map {generation} accepted: {grid.width} x {grid.height} cells at {grid.frame.resolution:g} m, "
                f"frame {short_repr(grid.frame.frame_id)}, origin ({grid.frame.origin_x:g}, {grid.frame.origin_y:g}, "
                f"yaw {grid.frame.origin_yaw:g}), inflation {radius} cells, "
                f"{(time.perf_counter() - t0) * 1e3:.1f} ms")
        except InputError as exc:
            with self._map_cond:
                self._maps_rejected += 1
            kept = "keeping the previous map" if self._map is not None else "still no map"
            self._log("error", f"map rejected ({kept}): {exc}")
        except Exception as exc:  # noqa: BLE001 - a bad message must never kill the node
            with self._map_cond:
                self._maps_rejected += 1
            self._log("error", f"map rejected by an internal error: {type(exc).__name__}: {exc}")
        finally:
            with self._map_cond:
                self._maps_seen += 1
                self._map_cond.notify_all()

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
        active, current = self._lease_active()
        try:
            return self._serve_plan(request, response, active, current)
        finally:
            self._return_active(active)

    def _refuse(self, request, response, reason: str, error: bool = False) -> None:
        """Make ``response`` the empty-path failure for ``reason``."""
        try:
            stamp = self.get_clock().now().to_msg()
            current = self._map
            response.plan = Path()
            response.plan.header.stamp = stamp
            response.plan.header.frame_id = (current.grid.frame.frame_id if current is not None
                                             else (request.goal.header.frame_id or "map"))
            self._fail(reason, stamp, error=error)
        except Exception:  # noqa: BLE001 - the empty response still goes out
            pass

    @property
    def plans_pending(self) -> int:
        """Requests queued or planning, not yet answered."""
        return self._plans.pending

    def _serve_plan(self, request: GetPlan.Request, response: GetPlan.Response, active: _Active,
                    current: Optional[MapState]) -> Optional[Callable[[], None]]:
        """Fill ``response`` from the map and config leased together; returns what to publish once sent."""
        t0 = time.perf_counter()
        stamp = self.get_clock().now().to_msg()
        response.plan.header.stamp = stamp
        response.plan.header.frame_id = (current.grid.frame.frame_id if current is not None
                                         else (request.goal.header.frame_id or "map"))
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
        if active.config.learning and getattr(result, "episode", None) is not None:
            self._enqueue_learning(active.planner, grid, start, goal, result, tolerance)
        return lambda: self._publish_plan(response.plan, result, grid, stamp)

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

    # -- learning ---------------------------------------------------------------
    def _enqueue_learning(self, planner, grid, start, goal, result, tolerance) -> None:
        with self._learn_cond:
            if self._learn_stopping:
                return
            try:
                self._learn_queue.put_nowait((planner, grid, start, goal, result, tolerance))
            except queue.Full:
                self._learn_dropped += 1
                self._log(
                    "warning",
                    f"learning queue full ({LEARN_QUEUE_SIZE} pending): this plan is not considered "
                    "as a few-shot example")
                return
            self._learn_enqueued += 1

    def _learn_worker(self) -> None:
        while True:
            item = self._learn_queue.get()
            if item is _STOP:
                return
            try:
                planner, grid, start, goal, result, tolerance = item
                # The baseline search answers the same query, tolerance included; shutdown
                # cancels it, and waits for a store write that has begun (the lock).
                with self._store_write:
                    if self._cancel.is_set():
                        continue
                    outcome = planner.learn(grid, start, goal, result, tolerance=tolerance, cancel=self._cancel)
                self.last_learn_outcome = outcome
                self._log(
                    "info",
                    f"learning {start} -> {goal}: {'stored' if outcome.stored else 'not stored'} "
                    f"({outcome.reason})")
            except SearchCancelledError:
                self._log("info", "learning cancelled by shutdown: nothing stored")
            except Exception as exc:  # noqa: BLE001 - one bad example must not stop learning
                self._log("warning", f"learning failed: {type(exc).__name__}: {exc}")
            finally:
                with self._learn_cond:
                    self._learn_finished += 1
                    self._learn_cond.notify_all()

    def _stop_learning_worker(self, timeout: float = SHUTDOWN_GRACE) -> None:
        thread = getattr(self, "_learn_thread", None)
        if not hasattr(self, "_learn_cond"):
            return
        with self._learn_cond:
            self._learn_stopping = True
            discarded = 0
            while True:
                try:
                    self._learn_queue.get_nowait()
                except queue.Empty:
                    break
                discarded += 1
            self._learn_finished += discarded
            self._learn_dropped += discarded
            self._learn_cond.notify_all()
        if discarded:
            self._log("warning", f"shutting down: {discarded} pending learning job(s) discarded")
        if thread is None:
            return
        self._learn_queue.put(_STOP)
        # The baseline search in progress stops at its next budget (cancel);
        # a store write that has begun holds _store_write until it is complete.
        thread.join(timeout)
        if self._store_write.acquire(timeout=timeout):
            self._store_write.release()
        else:
            self._log("warning", f"a few-shot store write still running after {timeout:.0f} s")

    def begin_shutdown(self) -> None:
        """Stop taking work: cancel searches in flight, refuse queued and new requests. Quick, idempotent."""
        self._cancel.set()
        with self._learn_cond:
            self._learn_stopping = True
        plans = getattr(self, "_plans", None)
        if plans is not None:
            plans.begin_stop()

    def stop_work(self) -> None:
        """Cancel work in flight and stop the workers, each wait bounded by :data:`SHUTDOWN_GRACE`.

        Searches stop at their next budget of expansions; queued requests are
        answered with an empty path; a few-shot store write in progress
        completes first; a plan still waiting on an LLM answer is abandoned
        (its thread is a daemon). Idempotent.
        """
        with self._learn_cond:
            if self._work_stopped:
                return
            self._work_stopped = True
        self.begin_shutdown()
        busy = self._plans.stop(SHUTDOWN_GRACE) if hasattr(self, "_plans") else 0
        if busy:
            # Waiting on an LLM answer: daemon threads, abandoned; their replies go nowhere.
            self._log("warning", f"shutting down with {busy} plan(s) still waiting (LLM call in flight)")
        self._stop_learning_worker()

    def destroy_node(self) -> None:
        """:meth:`stop_work`, close the planner, destroy the node.

        A call that still holds the planner closes it when it returns.
        """
        if self._destroyed:
            return
        self._destroyed = True
        self.stop_work()
        self._close_planner(self._active.planner)
        super().destroy_node()


def main(args=None) -> int:
    """Entry point of ``ros2 run illm_planner illm_planner_node`` (signals and shutdown: :mod:`.run`).

    Returns 0 on SIGINT / SIGTERM or external shutdown (also during
    start-up), 2 when the parameters are invalid.
    """
    return run_node(IllmPlannerNode, args=args, logger_name=NODE_NAME, grace=SHUTDOWN_GRACE)


if __name__ == "__main__":
    raise SystemExit(main())
