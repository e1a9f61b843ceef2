"""The iLLM-A* planner: waypoint source, selection, Opt-A*, incremental learning.

No ROS here: the node (and the CLI, and the evaluation) hand a
:class:`~illm_planner.core.grid.Grid` and two cells to :meth:`IllmPlanner.plan`
and get a :class:`PlanResult` back.

The waypoints come from a source chosen by name
(:mod:`illm_planner.guidance.registry`: ``llm``, the paper's method;
``coarse``, a sketch on a max-pooled map; ``none``, plain Opt-A*); each
source also says how its waypoints guide the search. The planner keeps the
fallback logic: an LLM failure, or an LLM answer whose route is longer than
the coarse sketch's by more than ``llm_route_margin``
(:mod:`~illm_planner.guidance.route_guard`), gives way to
``fallback_source`` and the result says why. ``time_limit`` and
``max_expansions`` bound every search of the plan together
(:class:`~illm_planner.guidance.source.Budget`): the source's sketches and
the final search.

Lifetime: each thread that asks the LLM gets its own HTTP session (a
``requests.Session`` keeps sockets open between calls). :meth:`IllmPlanner.close`
closes them; a planner is also a context manager that closes on exit.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Dict, Iterator, List, Optional, Tuple

import numpy as np

from .config import WAYPOINT_SOURCES, ConfigError, PlannerConfig, validate_config
from .core.checks import is_finite_real
from .core.errors import InputError, NoPathError, PlanningError, SearchCancelledError, SearchLimitError
from .core.grid import Grid
from .core.landmark_precompute import LandmarkPrecompute
from .core.search import SearchResult, check_query, plan_path
from .core.smoothing import clearance_stats, corners, polyline_cost, polyline_length, resample, taut_path
from .guidance.errors import LLMError, SourceError
from .guidance.learning import Verdict, qualifies
from .guidance.llm_client import LLMClient, LLMConfig
from .guidance.llm_source import LLMCall
from .guidance.registry import PLANNER_SOURCES, SOURCES, make_source
from .guidance.route_guard import RouteCheck, check_route, free_components, unreachable
from .guidance.source import Budget, Guidance, SourceJob, resolve_source
from .guidance.store import FewShotStore, StoreError

__all__ = ["IllmPlanner", "PlanResult", "LearnOutcome", "search_memory_bytes"]

log = logging.getLogger(__name__)

Cell = Tuple[int, int]

# Bytes a hash-based search keeps per node it touched (g, parent, state) and per
# OPEN entry (f, packed key): the memory the paper's thresholds compare.
NODE_BYTES = 10
OPEN_ENTRY_BYTES = 16
#: Seconds of ``llm_timeout`` kept for what follows the LLM step (the final
#: search, smoothing) at least, and the share of it at most; in between,
#: twice the coarse sketch's time (the final search is of its kind).
FALLBACK_RESERVE_S = 0.1
FALLBACK_RESERVE_SHARE = 0.25


def search_memory_bytes(result: SearchResult) -> int:
    """Memory of a search counted per node touched, as a hash-based CLOSED would hold it.

    ``SearchResult.memory_bytes`` counts the arrays actually allocated:
    one entry per map cell for a plain search, 16 x 16 tiles for a guided
    one. This figure counts both the same way, per node touched, so the
    learning threshold compares a guided search with its plain baseline on
    what each explored, not on their storage layouts.
    """
    return int(result.nodes_touched * NODE_BYTES + result.peak_open * OPEN_ENTRY_BYTES)


@dataclass(frozen=True)
class PlanResult:
    """One planning answer.

    Attributes
    ----------
    path : ndarray of int32, shape (N, 2)
        ``[x, y]`` cells, start and reached goal included.
    length : float
        Path length in cells.
    goal : (int, int)
        The cell reached (differs from the request within tolerance).
    source : str
        Which source produced the waypoints: ``llm``, ``coarse`` or ``none``.
    fallback : str or None
        Why the configured source was not used (e.g. the LLM timed out).
    waypoints_raw, waypoints_valid, waypoints_selected : list of (x, y)
        What the source proposed (map cells), what survived cleaning, and
        what guided the search.
    dropped : dict
        Waypoints dropped or moved, by reason.
    llm_ms : float or None
        LLM round trip, when an LLM answered (an unusable answer included;
        None when it never answered).
    search_ms, expansions, memory_bytes, node_memory_bytes
        Of the final search (see :class:`~illm_planner.core.search.SearchResult`
        and :func:`search_memory_bytes`).
    source_ms : float
        Time spent producing waypoints (LLM call, coarse sketch, route check).
    llm : LLMCall or None
        Everything about the LLM step (:class:`~illm_planner.guidance.llm_source.LLMCall`:
        reply, finish reason, tokens, examples used, the LLM's own points as
        map cells and what was dropped of them), when an LLM was asked; kept
        after a fallback, when ``waypoints_raw`` holds the fallback source's points.
    route_check : RouteCheck or None
        The route guard's verdict on the LLM's waypoints
        (:class:`~illm_planner.guidance.route_guard.RouteCheck`), when it ran.
    episode : dict or None
        The prompt-space query and the LLM's path, for the few-shot store.
    vertices : ndarray of int32, shape (K, 2)
        Corners of the returned polyline, cells: the taut path when
        ``smoothed``, else the grid path's turning cells.
    smoothed : bool
        The plan was pulled taut (``config.smooth``); ``length`` and ``cost``
        are then those of the taut polyline through ``vertices``.
    cost : float
        Weighted cost of what is returned: the line integral of
        ``1 + cost_weight * v / 100`` along the polyline, v the traversal
        cost of the cell under each point; equals ``length`` when
        ``cost_weight`` is 0. (``search.cost`` is what the search minimised.)
    min_clearance, mean_clearance : float
        Distance in cells from each point of ``poses`` to the nearest blocked cell.
    poses : ndarray, shape (M, 2)
        The points a path message goes through, cells: the taut polyline
        resampled every cell when ``smoothed``, else the grid path's cells.
    """

    path: np.ndarray = field(repr=False)
    length: float
    goal: Cell
    source: str
    fallback: Optional[str]
    waypoints_raw: List[Cell]
    waypoints_valid: List[Cell]
    waypoints_selected: List[Cell]
    dropped: Dict[str, int]
    llm_ms: Optional[float]
    search_ms: float
    expansions: int
    memory_bytes: int
    node_memory_bytes: int
    source_ms: float = 0.0
    llm: Optional[LLMCall] = field(default=None, repr=False)
    route_check: Optional[RouteCheck] = None
    episode: Optional[dict] = field(default=None, repr=False)
    search: Optional[SearchResult] = field(default=None, repr=False)
    vertices: Optional[np.ndarray] = field(default=None, repr=False)
    smoothed: bool = False
    cost: Optional[float] = None
    min_clearance: Optional[float] = None
    mean_clearance: Optional[float] = None
    poses: Optional[np.ndarray] = field(default=None, repr=False)

    def as_dict(self) -> dict:
        """The plan as plain JSON values, the one serialisation of a result.

        The CLI's ``--json`` prints it, the node's ``/diagnostics`` (and so
        the demo's picture) are formatted from it. Lengths and costs are in
        cells, rounded to 1e-6; clearances to 1e-4 (None when no obstacle is
        in sight); times in ms. ``llm`` is :meth:`LLMCall.as_dict
        <illm_planner.guidance.llm_source.LLMCall.as_dict>` with the route
        guard's verdict as ``route_check``, or None when no LLM was asked.
        """
        llm = None
        if self.llm is not None:
            llm = dict(self.llm.as_dict(),
                       route_check=None if self.route_check is None else self.route_check.as_dict())
        return {
            "source": self.source,
            "fallback": self.fallback,
            "reached": [int(v) for v in self.goal],
            "length": round(float(self.length), 6),
            "cost": _rounded(self.cost, 6),
            "expansions": int(self.expansions),
            "search_ms": round(float(self.search_ms), 4),
            "source_ms": round(float(self.source_ms), 3),
            "llm_ms": None if self.llm_ms is None else round(float(self.llm_ms), 1),
            "memory_bytes": int(self.memory_bytes),
            "node_memory_bytes": int(self.node_memory_bytes),
            "waypoints_raw": [[int(v) for v in w] for w in self.waypoints_raw],
            "waypoints_valid": [[int(v) for v in w] for w in self.waypoints_valid],
            "waypoints_selected": [[int(v) for v in w] for w in self.waypoints_selected],
            "dropped": {k: int(v) for k, v in self.dropped.items()},
            "path_cells": int(len(self.path)),
            "smoothed": bool(self.smoothed),
            "vertices": [] if self.vertices is None else np.asarray(self.vertices).tolist(),
            "min_clearance": _rounded(self.min_clearance, 4),
            "mean_clearance": _rounded(self.mean_clearance, 4),
            "llm": llm,
        }


def _rounded(v: Optional[float], digits: int) -> Optional[float]:
    """A float for JSON: rounded, and None for None, inf and nan."""
    return round(float(v), digits) if v is not None and math.isfinite(v) else None


@dataclass(frozen=True)
class LearnOutcome:
    """Whether an episode entered the few-shot store, and why."""

    stored: bool
    reason: str
    verdict: Optional[Verdict] = None
    store_size: Optional[int] = None


@dataclass(frozen=True)
class _Choice:
    """The guidance a plan uses, why it is not the wanted source's, and the LLM step."""

    guidance: Guidance
    fallback: Optional[str]
    call: Optional[LLMCall]
    llm_ms: Optional[float]
    route_check: Optional[RouteCheck]
    sketch: Optional[Guidance] = None   # the coarse sketch, when the LLM was asked


@dataclass(eq=False)
class _Session:
    """One thread's LLM client, and whether a call is using it right now."""

    thread: threading.Thread
    client: LLMClient
    busy: bool = False
    closed: bool = False


class IllmPlanner:
    """Plans on grids with the configured waypoint source; safe to call from several threads.

    Parameters
    ----------
    config : PlannerConfig
    store : FewShotStore, optional
        Defaults to one at ``config.store_path`` when that is set.
    llm : LLMClient, optional
        Defaults to a client for ``config.llm_base_url`` when that is set.
        A client given here is shared by all threads behind a lock; the
        default gives each thread its own (a requests.Session is not
        documented as thread-safe).

    Raises
    ------
    ConfigError
        ``config`` is invalid, or a part built from it (the few-shot store,
        the LLM settings) refuses its value.

    Notes
    -----
    :meth:`close` releases the HTTP sessions of the per-thread clients the
    planner created (an ``llm`` given here belongs to the caller and stays
    open). Closing never breaks a plan in flight: a session in use is closed
    by its own call when that call returns. ``with IllmPlanner(cfg) as p:``
    closes on exit.
    """

    def __init__(self, config: PlannerConfig, *, store: Optional[FewShotStore] = None,
                 llm: Optional[LLMClient] = None):
        self.config = validate_config(config)
        try:
            # The parts refuse what validate_config cannot see (a store path that is a directory)
            # with an InputError about their argument; here it is a value of the configuration.
            if store is None and config.store_path:
                store = FewShotStore(config.store_path, capacity=config.store_capacity)
            self._sources = {name: make_source(name, self.config) for name in PLANNER_SOURCES}
            self._llm_config = None
            if llm is None and config.llm_base_url:
                self._llm_config = LLMConfig(
                    base_url=config.llm_base_url, model=config.llm_model or "default",
                    temperature=config.llm_temperature, max_tokens=config.llm_max_tokens,
                    read_timeout=config.llm_timeout, api_key_env=config.llm_api_key_env,
                    total_timeout=config.llm_timeout, response_format=config.llm_response_format,
                    prompt_throughput=config.llm_prompt_throughput)
        except InputError as exc:
            raise ConfigError(str(exc)) from exc
        self.store = store
        self._shared_llm = llm
        self._llm_lock = threading.Lock()
        self._local = threading.local()
        # Guards the sessions, the count of running plans and the closed flag.
        self._cond = threading.Condition()
        self._sessions: List[_Session] = []
        self._running = 0
        self._closed = False
        self._landmarks = LandmarkPrecompute()

    # -- LLM plumbing -----------------------------------------------------------
    @property
    def has_llm(self) -> bool:
        return self._shared_llm is not None or self._llm_config is not None

    @contextlib.contextmanager
    def _lease(self) -> Iterator[LLMClient]:
        """An LLM client for one call: the shared one behind its lock, or this thread's session."""
        if self._shared_llm is not None:
            with self._llm_lock:
                yield self._shared_llm
            return
        session = self._checkout()
        try:
            yield session.client
        finally:
            self._checkin(session)

    def _checkout(self) -> _Session:
        """This thread's session, created on first use, marked busy."""
        stale: List[_Session] = []
        with self._cond:
            session = getattr(self._local, "session", None)
            if session is None or session.closed:
                # A thread that ended cannot use its session again: close it
                # now instead of holding its sockets until close().
                stale = [s for s in self._sessions if not s.busy and not s.thread.is_alive()]
                for s in stale:
                    s.closed = True
                session = _Session(threading.current_thread(), LLMClient(self._llm_config))
                self._sessions = [s for s in self._sessions if not s.closed] + [session]
                self._local.session = session
            session.busy = True
        for s in stale:
            s.client.close()
        return session

    def _checkin(self, session: _Session) -> None:
        """End a call; after :meth:`close` the call closes the session it used."""
        with self._cond:
            session.busy = False
            finish = self._closed and not session.closed
            if finish:
                session.closed = True
                self._sessions.remove(session)
        if finish:
            session.client.close()

    # -- lifetime ---------------------------------------------------------------
    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return self._closed

    def close(self, timeout: float = 0.0) -> bool:
        """Refuse further plans, close the LLM sessions this planner created, cancel its landmark precompute.

        Idempotent. Sessions no call is using are closed at once; a plan in
        flight finishes normally and its LLM call closes its own session when
        it returns, so close() never has to wait for a slow LLM. A landmark
        precompute (:meth:`prepare`) stops within a budget of cells.

        Parameters
        ----------
        timeout : float, default 0.0
            Seconds to wait for the plans in flight to return (0: do not wait).

        Returns
        -------
        bool
            True when no plan is running any more, so every session the
            planner created is closed; False when plans were still running
            after ``timeout`` (their sessions close when they return).

        Raises
        ------
        InputError
            When ``timeout`` is not a finite number >= 0.

        Notes
        -----
        An ``llm`` client passed to the constructor belongs to the caller and
        is left open. :meth:`learn` needs no LLM and keeps working.
        """
        if not is_finite_real(timeout) or timeout < 0:
            raise InputError(f"close timeout must be a finite number of seconds >= 0, got {timeout!r}")
        with self._cond:
            self._closed = True
            idle = [s for s in self._sessions if not s.busy]
            for s in idle:
                s.closed = True
            self._sessions = [s for s in self._sessions if not s.closed]
            busy = len(self._sessions)
        for s in idle:
            s.client.close()
        self._landmarks.stop()
        if idle or busy:
            log.debug("planner closed %d idle LLM session(s); %d in use close when their call returns",
                      len(idle), busy)
        with self._cond:
            return self._cond.wait_for(lambda: self._running == 0, timeout)

    def __enter__(self) -> "IllmPlanner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _examples(self) -> list:
        if self.store is None:
            return []
        try:
            return self.store.load()
        except StoreError as exc:
            log.warning("few-shot store unreadable, planning without examples: %s", exc)
            return []

    # -- planning ---------------------------------------------------------------
    def prepare(self, grid: Grid) -> None:
        """Take ``grid`` in as the map the next plans use: what they share is computed now, not in the first.

        The free-space labels (every plan compares the start's and the
        goal's) are computed here; with ``cost_weight`` > 0, when the plans
        run plain searches (:meth:`PlannerConfig.runs_plain_searches
        <illm_planner.config.PlannerConfig.runs_plain_searches>`: source
        ``none``, ...), the landmarks of the weighted search
        (:mod:`illm_planner.core.landmark_precompute`) start in a background
        thread, cancelling those of the grid prepared before. A plan never waits for them: one arriving first uses the
        landmarks done so far, or octile. Returns once the labels are made.
        """
        free_components(grid)
        self._landmarks.start(grid, self.config.landmark_cost_weight(self.has_llm, self.store is not None),
                              self.config.connectivity)

    @property
    def landmarks(self) -> LandmarkPrecompute:
        """The background landmark precompute of the last grid given to :meth:`prepare` (``wait``, ``complete``)."""
        return self._landmarks

    def plan(self, grid: Grid, start: Cell, goal: Cell, *, tolerance: float = 0.0,
             source: Optional[str] = None, cancel: Optional[threading.Event] = None) -> PlanResult:
        """Plan from ``start`` to ``goal`` (cells) on ``grid``.

        Parameters
        ----------
        tolerance : float
            Cells; a blocked or unreachable goal is replaced by the nearest
            reachable free cell within this radius.
        source : {"llm", "coarse", "none"}, optional
            Overrides the configured source for this call.
        cancel : threading.Event, optional
            Once set, the search stops at its next budget of expansions with
            :class:`~illm_planner.core.errors.SearchCancelledError` (a node
            shutting down sets it).

        Raises
        ------
        OutOfBoundsError, StartOccupiedError, GoalOccupiedError, NoPathError, SearchLimitError
            As :func:`illm_planner.core.search.plan_path`. An LLM failure is never
            raised: it is a fallback, reported in :attr:`PlanResult.fallback`.
        PlanningError
            When the planner was closed (see :meth:`close`).
        """
        with self._cond:
            if self._closed:
                raise PlanningError("this IllmPlanner is closed (close() was called): build a new one to plan")
            self._running += 1
        try:
            return self._plan(grid, start, goal, tolerance, source, cancel)
        finally:
            with self._cond:
                self._running -= 1
                if self._running == 0:
                    self._cond.notify_all()

    def _plan(self, grid: Grid, start: Cell, goal: Cell, tolerance: float,
              source: Optional[str], cancel: Optional[threading.Event] = None) -> PlanResult:
        cfg = self.config
        if source is not None and source not in WAYPOINT_SOURCES:
            raise ConfigError(f"source must be one of {', '.join(WAYPOINT_SOURCES)}, got {source!r}")
        if not is_finite_real(tolerance) or tolerance < 0:
            raise InputError(f"tolerance must be a finite number of cells >= 0, got {tolerance!r}")
        began = time.monotonic()  # llm_timeout bounds the whole plan from here
        # Checked before any LLM round trip, with the search's own rules.
        start, goal, target = check_query(grid, start, goal, tolerance)
        if unreachable(grid, start, goal, tolerance):
            # Labels cached on the grid: no sketch, LLM call or search has to flood the map to find out.
            raise NoPathError(f"no path from {start} to {goal}"
                              + (f" or any cell within tolerance {tolerance:g}" if tolerance > 0 else "")
                              + ": they lie in different connected components of the free space", expansions=0)
        # time_limit and max_expansions bound every search of the plan, the source's included.
        budget = Budget(cfg.time_limit, cfg.max_expansions, cancel)
        job = SourceJob(budget=budget, llm=self._lease if self.has_llm else None, examples=self._examples)
        t0 = time.perf_counter()
        chosen = self._choose(resolve_source(source or cfg.waypoint_source, self.has_llm),
                              grid, start, target, job, began)
        guidance, fallback = chosen.guidance, chosen.fallback
        source_ms = (time.perf_counter() - t0) * 1e3

        def final_search(g: Guidance) -> SearchResult:
            return budget.search(f"search from {start} to {target}", grid, start, goal,
                                 waypoints=g.selected, connectivity=cfg.connectivity, tolerance=tolerance,
                                 top_k=cfg.top_k, cost_weight=cfg.cost_weight, **g.search)

        result = final_search(guidance)
        if SOURCES[guidance.source].uses_llm and chosen.sketch is not None and cfg.llm_route_guard:
            # The route guard judges the waypoints before searching; this judges the path, by
            # the same margin: an answer may not make the plan longer than the coarse plan it
            # competes with (the paper's guidance through its exact points costs a little).
            # Cost, not length: with cost_weight > 0 that is what the searches minimise.
            try:
                coarse = final_search(chosen.sketch)
            except SearchCancelledError:
                raise
            except SearchLimitError as exc:
                # The plan's budget went on the LLM's search: a path in hand is not thrown away
                # for want of the one it would be compared with.
                coarse = None
                log.info("path guard skipped, its coarse search ran out of budget: %s", exc)
            if coarse is not None and result.cost > coarse.cost * (1.0 + cfg.llm_route_margin) + 1e-6:
                fallback = (f"LLM answer not used: its path (cost {result.cost:.1f}, {result.length:.1f} cells) "
                            f"is longer than the coarse plan's (cost {coarse.cost:.1f}, {coarse.length:.1f} "
                            f"cells) by more than llm_route_margin {cfg.llm_route_margin:g}")
                log.info("waypoint source llm refused after the search: %s", fallback)
                guidance, result = chosen.sketch, coarse
        if cfg.smooth:
            vertices = taut_path(grid, result.path, cfg.cost_weight)
            length = polyline_length(vertices)
            points = resample(vertices, 1.0)
        else:
            vertices, length, points = corners(result.path), result.length, result.path
        min_clear, mean_clear = clearance_stats(grid, points)
        return PlanResult(path=result.path, length=length, goal=result.goal, source=guidance.source,
                          vertices=vertices, smoothed=cfg.smooth,
                          cost=polyline_cost(grid, vertices, cfg.cost_weight),
                          min_clearance=min_clear, mean_clearance=mean_clear, poses=points,
                          fallback=fallback, waypoints_raw=list(guidance.raw),
                          waypoints_valid=list(guidance.valid), waypoints_selected=list(guidance.selected),
                          dropped=dict(guidance.dropped), llm_ms=chosen.llm_ms,
                          search_ms=result.search_ms, expansions=result.expansions,
                          memory_bytes=result.memory_bytes,
                          node_memory_bytes=search_memory_bytes(result), source_ms=source_ms,
                          episode=guidance.episode, search=result, llm=chosen.call,
                          route_check=chosen.route_check)

    def _choose(self, wanted: str, grid: Grid, start: Cell, target: Cell, job: SourceJob,
                began: float) -> "_Choice":
        """Guidance from the ``wanted`` source, or from the fallback source and why.

        The fallback logic, the only part of waypoint production the planner
        keeps: a source that cannot deliver (:class:`SourceError`, e.g. the
        LLM timed out) or an LLM answer the route guard refuses
        (:func:`~illm_planner.guidance.route_guard.check_route`) gives way to
        ``fallback_source``; the LLM step is reported either way. The LLM
        step ends by ``began + llm_timeout`` less a reserve for what follows
        it: the coarse sketch is made first (the route guard compares the
        answer with it, and the coarse fallback is it), so that after the
        LLM's deadline only the final search is left.
        """
        cfg = self.config
        fallback = call = llm_ms = check = sketch = None
        if SOURCES[wanted].uses_llm and not self.has_llm:
            wanted, fallback = cfg.fallback_source, "no LLM configured (llm_base_url is empty)"
        sketch_s = 0.0
        if SOURCES[wanted].uses_llm:
            t_sketch = time.perf_counter()
            if cfg.llm_route_guard or cfg.fallback_source == "coarse":
                sketch = self._sources["coarse"].propose(grid, start, target, job)
                sketch_s = time.perf_counter() - t_sketch
            reserve = min(FALLBACK_RESERVE_SHARE * cfg.llm_timeout, FALLBACK_RESERVE_S + 2.0 * sketch_s)
            job = dataclasses.replace(job, llm_deadline=began + cfg.llm_timeout - reserve)
        try:
            guidance = self._sources[wanted].propose(grid, start, target, job)
        except SourceError as exc:
            fallback = f"LLM failed: {exc}" if isinstance(exc, LLMError) else f"source {wanted} failed: {exc}"
            call = exc.call
            llm_ms = None if exc.latency_s is None else exc.latency_s * 1e3
            log.warning("waypoint source %s failed, falling back to %s: %s", wanted, cfg.fallback_source, exc)
            guidance = self._fallback(grid, start, target, job, sketch)
        else:
            call = guidance.call
            llm_ms = None if guidance.latency_s is None else guidance.latency_s * 1e3
        if SOURCES[guidance.source].uses_llm and cfg.llm_route_guard:
            check = check_route(grid, start, target, guidance.selected, sketch.raw, cfg.llm_route_margin,
                                cfg.connectivity, t0=time.perf_counter() - sketch_s)
            if check.reason is not None:
                fallback = f"LLM answer not used: {check.reason}"
                log.info("waypoint source llm refused, falling back to %s: %s", cfg.fallback_source, check.reason)
                guidance = self._fallback(grid, start, target, job, sketch)
        return _Choice(guidance, fallback, call, llm_ms, check,
                       sketch if cfg.fallback_source == "coarse" else None)

    def _fallback(self, grid: Grid, start: Cell, target: Cell, job: SourceJob,
                  sketch: Optional[Guidance]) -> Guidance:
        if sketch is not None and self.config.fallback_source == "coarse":
            return sketch
        return self._sources[self.config.fallback_source].propose(grid, start, target, job)

    # -- incremental learning ---------------------------------------------------
    def learn(self, grid: Grid, start: Cell, goal: Cell, result: PlanResult,
              tolerance: float = 0.0, cancel: Optional[threading.Event] = None) -> LearnOutcome:
        """Store ``result``'s episode when it passes the paper's three thresholds.

        Runs plain Opt-A* on the same query as the baseline (slow on big
        maps: call it off the request path). A ``cancel`` event set during
        the baseline stops it with SearchCancelledError and stores nothing.
        """
        if result.episode is None:
            return LearnOutcome(False, f"not an LLM plan (source {result.source})")
        if self.store is None:
            return LearnOutcome(False, "no few-shot store configured")
        cfg = self.config
        # The baseline solves the same problem: with costs on, the weighted one.
        base = plan_path(grid, start, goal, connectivity=cfg.connectivity, tolerance=tolerance,
                         cost_weight=cfg.cost_weight, cancel=cancel)
        # What both searches minimised (the length on a binary map, the weighted cost with costs on),
        # of the grid paths: a taut length would flatter the LLM's plan.
        ours = result.search.cost if result.search is not None else result.length
        verdict = qualifies(ours, base.cost, result.search_ms, base.search_ms,
                            result.node_memory_bytes, search_memory_bytes(base),
                            cfg.theta_length, cfg.theta_time, cfg.theta_memory)
        if not verdict.ok:
            return LearnOutcome(False, verdict.reason, verdict)
        episode = dict(result.episode, length_ratio=verdict.length_ratio,
                       time_ratio=verdict.time_ratio, memory_ratio=verdict.memory_ratio)
        episodes = self.store.append(episode)
        return LearnOutcome(True, verdict.reason, verdict, len(episodes))

