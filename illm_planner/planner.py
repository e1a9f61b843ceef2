"""The iLLM-A* planner: waypoint source, selection, Opt-A*, incremental learning.

No ROS here: the node (and the CLI, and the evaluation) hand a
:class:`~illm_planner.core.grid.Grid` and two cells to :meth:`IllmPlanner.plan`
and get a :class:`PlanResult` back.

How each source guides the search:

``llm``
    The paper's method. The prompt carries the map's barriers and the
    few-shot examples of the store; the answer is parsed, cleaned and mapped
    to free cells; at most ``select_count`` waypoints nearest the start are
    kept (``selection``); Opt-A* searches with ``f = g + h(s, goal) +
    h(s, target)`` and the delayed top-k update. Any LLM failure falls back
    to ``fallback_source`` and the result says why.
``coarse``
    No LLM: the corners of a taut path on a max-pooled copy of the map. They
    are reliable, so all of them guide the search, with the ``chain``
    heuristic (the cost through the remaining corners to the goal, weighted
    by 1.1) and a reach radius of the pooling factor: the path stays within
    a few percent of optimal at a small fraction of the expansions.
``none``
    Plain Opt-A*, optimal.

Lifetime: each thread that asks the LLM gets its own HTTP session (a
``requests.Session`` keeps sockets open between calls). :meth:`IllmPlanner.close`
closes them; a planner is also a context manager that closes on exit.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from numbers import Real
from typing import Dict, List, Optional, Tuple

import numpy as np

from .config import WAYPOINT_SOURCES, PlannerConfig, validate_config
from .core.errors import ConfigError, InputError, LLMError, PlanningError, StoreError
from .core.grid import Grid
from .core.search import SearchResult, check_query, plan_path
from .core.smoothing import clearance_stats, corners, polyline_cost, polyline_length, resample, taut_path
from .guidance.coarse import coarse_factor, coarse_waypoints
from .guidance.learning import Verdict, qualifies
from .guidance.llm_client import LLMClient, LLMConfig
from .guidance.llm_source import LLMSource
from .guidance.store import FewShotStore
from .guidance.waypoints import select_waypoints

__all__ = ["IllmPlanner", "PlanResult", "LearnOutcome", "search_memory_bytes"]

log = logging.getLogger(__name__)

Cell = Tuple[int, int]

# Bytes a hash-based search keeps per node it touched (g, parent, state) and per
# OPEN entry (f, packed key): the memory the paper's thresholds compare.
# Weight on the coarse source's chain heuristic: measured on the paper's map
# families (illm-planner bench-guided), 1.1 cuts expansions about 4x against
# 1.0 for a few tenths of a percent of path length.
COARSE_WEIGHT = 1.1
MAX_COARSE_WAYPOINTS = 4000

NODE_BYTES = 10
OPEN_ENTRY_BYTES = 16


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
        Time spent producing waypoints (LLM call or coarse sketch).
    llm_reply : str or None
        The LLM's answer as received (reasoning removed), capped; also after a fallback.
    finish_reason : str or None
        Why the LLM stopped (``stop``, ``length``, ...).
    prompt_tokens, completion_tokens : int or None
        Prompt tokens (the server's ``usage``, else the budget's count) and answer tokens.
    examples_used : int or None
        Few-shot examples the prompt carried (None when no LLM was asked).
    llm_waypoints : list of (x, y)
        The LLM's points as map cells, kept after a fallback (then
        ``waypoints_raw`` holds the fallback source's points).
    llm_dropped : dict
        The LLM's points dropped by reason, also after a fallback.
    llm : dict or None
        Everything about the LLM step (:meth:`LLMCall.as_dict
        <illm_planner.guidance.llm_source.LLMCall.as_dict>`), when an LLM was asked.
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
    llm_reply: Optional[str] = field(default=None, repr=False)
    finish_reason: Optional[str] = None
    prompt_tokens: Optional[int] = None
    completion_tokens: Optional[int] = None
    examples_used: Optional[int] = None
    llm_waypoints: List[Cell] = field(default_factory=list)
    llm_dropped: Dict[str, int] = field(default_factory=dict)
    llm: Optional[dict] = field(default=None, repr=False)
    episode: Optional[dict] = field(default=None, repr=False)
    search: Optional[SearchResult] = field(default=None, repr=False)
    vertices: Optional[np.ndarray] = field(default=None, repr=False)
    smoothed: bool = False
    cost: Optional[float] = None
    min_clearance: Optional[float] = None
    mean_clearance: Optional[float] = None
    poses: Optional[np.ndarray] = field(default=None, repr=False)


@dataclass(frozen=True)
class LearnOutcome:
    """Whether an episode entered the few-shot store, and why."""

    stored: bool
    reason: str
    verdict: Optional[Verdict] = None
    store_size: Optional[int] = None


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
        if store is None and config.store_path:
            store = FewShotStore(config.store_path, capacity=config.store_capacity)
        self.store = store
        self._shared_llm = llm
        self._llm_lock = threading.Lock()
        self._local = threading.local()
        # Guards the sessions, the count of running plans and the closed flag.
        self._cond = threading.Condition()
        self._sessions: List[_Session] = []
        self._running = 0
        self._closed = False
        self._llm_config = None
        if llm is None and config.llm_base_url:
            self._llm_config = LLMConfig(
                base_url=config.llm_base_url, model=config.llm_model or "default",
                temperature=config.llm_temperature, max_tokens=config.llm_max_tokens,
                read_timeout=config.llm_timeout, api_key_env=config.llm_api_key_env,
                total_timeout=config.llm_timeout, response_format=config.llm_response_format,
                prompt_throughput=config.llm_prompt_throughput)

    # -- LLM plumbing -----------------------------------------------------------
    @property
    def has_llm(self) -> bool:
        return self._shared_llm is not None or self._llm_config is not None

    def _llm_waypoints(self, grid, start, goal):
        cfg = self.config
        examples = self._examples()
        kw = dict(max_extent=cfg.prompt_max_extent, max_segments=cfg.prompt_max_segments,
                  snap_radius=cfg.snap_radius, context_tokens=cfg.llm_context_tokens,
                  max_tokens=cfg.llm_max_tokens, cost_aware=cfg.cost_weight > 0)
        if self._shared_llm is not None:
            with self._llm_lock:
                return LLMSource(self._shared_llm, **kw).waypoints(grid, start, goal, examples,
                                                                   timeout=cfg.llm_timeout)
        session = self._checkout()
        try:
            # One deadline for the whole step, context-length retries included.
            return LLMSource(session.client, **kw).waypoints(grid, start, goal, examples,
                                                             timeout=cfg.llm_timeout)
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
        """Refuse further plans and close the LLM sessions this planner created.

        Idempotent. Sessions no call is using are closed at once; a plan in
        flight finishes normally and its LLM call closes its own session when
        it returns, so close() never has to wait for a slow LLM.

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
        if isinstance(timeout, bool) or not isinstance(timeout, Real) or not math.isfinite(timeout) \
                or timeout < 0:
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
        if isinstance(tolerance, bool) or not isinstance(tolerance, Real) or not math.isfinite(tolerance) \
                or tolerance < 0:
            raise InputError(f"tolerance must be a finite number of cells >= 0, got {tolerance!r}")
        # Checked before any LLM round trip, with the search's own rules.
        start, goal, target = check_query(grid, start, goal, tolerance)
        wanted = source or cfg.waypoint_source
        if wanted == "auto":
            # An injected client counts as a configured LLM, like a base URL.
            wanted = "llm" if self.has_llm else "coarse"
        if wanted == "llm" and not self.has_llm:
            wanted, fallback = cfg.fallback_source, "no LLM configured (llm_base_url is empty)"
        else:
            fallback = None
        raw: List[Cell] = []
        valid: List[Cell] = []
        dropped: Dict[str, int] = {}
        llm_ms = None
        episode = None
        call = None
        t0 = time.perf_counter()
        if wanted == "llm":
            try:
                got = self._llm_waypoints(grid, start, target)
            except LLMError as exc:
                fallback = f"LLM failed: {exc}"
                call = getattr(exc, "call", None)
                if exc.latency_s is not None:
                    llm_ms = exc.latency_s * 1e3
                wanted = cfg.fallback_source
                log.warning("waypoint source llm failed, falling back to %s: %s", wanted, exc)
            else:
                call = got.call
                llm_ms = got.latency_s * 1e3
                report = got.report
                raw = list(got.raw_cells)
                valid = [tuple(map(int, p)) for p in report.valid]
                dropped = {k: int(v) for k, v in report.dropped.items() if v}
                if report.snapped:
                    dropped["snapped"] = int(report.snapped)
                episode = dict(got.query, path=got.prompt_path, source="llm")
        search_kw = dict(connectivity=cfg.connectivity, tolerance=tolerance, top_k=cfg.top_k,
                         max_expansions=cfg.max_expansions, time_limit=cfg.time_limit or None,
                         cost_weight=cfg.cost_weight, cancel=cancel)
        if wanted == "llm":
            selected = select_waypoints(valid, start, target, cfg.selection, cfg.select_count,
                                        seed=cfg.selection_seed)
            guide = dict(guidance="paper")
        elif wanted == "coarse":
            factor = coarse_factor(grid, cfg.coarse_extent)
            valid = raw = coarse_waypoints(grid, start, target, factor=factor,
                                           costs=grid.costs if cfg.cost_weight > 0 else None)
            # A heap entry holds 12 bits of target generation; a sketch of a
            # huge maze can have more corners, so keep an even subset.
            step = -(-len(valid) // MAX_COARSE_WAYPOINTS) if valid else 1
            selected = list(valid[step - 1::step]) if step > 1 else list(valid)
            guide = dict(guidance="chain", reach=factor, weight=COARSE_WEIGHT)
        else:
            selected = []
            guide = {}
        source_ms = (time.perf_counter() - t0) * 1e3
        result = plan_path(grid, start, goal, waypoints=selected, **search_kw, **guide)
        if cfg.smooth:
            vertices = taut_path(grid, result.path, cfg.cost_weight)
            length = polyline_length(vertices)
            points = resample(vertices, 1.0)
        else:
            vertices, length, points = corners(result.path), result.length, result.path
        min_clear, mean_clear = clearance_stats(grid, points)
        llm_kw = {}
        if call is not None:
            llm_kw = dict(llm_reply=call.reply, finish_reason=call.finish_reason,
                          prompt_tokens=call.prompt_tokens, completion_tokens=call.completion_tokens,
                          examples_used=call.examples_used,
                          llm_waypoints=[tuple(map(int, p)) for p in call.points],
                          llm_dropped=dict(call.dropped), llm=call.as_dict())
        return PlanResult(path=result.path, length=length, goal=result.goal, source=wanted,
                          vertices=vertices, smoothed=cfg.smooth,
                          cost=polyline_cost(grid, vertices, cfg.cost_weight),
                          min_clearance=min_clear, mean_clearance=mean_clear, poses=points,
                          fallback=fallback, waypoints_raw=list(raw), waypoints_valid=list(valid),
                          waypoints_selected=list(selected), dropped=dropped, llm_ms=llm_ms,
                          search_ms=result.search_ms, expansions=result.expansions,
                          memory_bytes=result.memory_bytes,
                          node_memory_bytes=search_memory_bytes(result), source_ms=source_ms,
                          episode=episode, search=result, **llm_kw)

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

