"""The waypoint-source interface: what a source is given and what it returns.

A source turns a query into :class:`Guidance` (its waypoints and the search
settings they need) through one method, :meth:`WaypointSource.propose`; the
planner and the evaluation look sources up by name
(:mod:`illm_planner.guidance.registry`), as Nav2 picks a planner plugin. The
planner keeps only the choice between them: which source, and what to do
when one fails (:class:`SourceError`).

:class:`Budget` is the plan's ``time_limit`` and ``max_expansions``, shared
by every search of one plan (a source's sketch, its retries, the final
search), so an unreachable goal fails within the limit wherever the time
goes.
"""

from __future__ import annotations

import contextlib
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, ContextManager, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from ..core.errors import NoPathError, SearchCancelledError, SearchLimitError
from ..core.grid import Grid
from ..core.search import SearchResult, plan_path
from .errors import SourceError

__all__ = ["WaypointSource", "Guidance", "SourceJob", "Budget", "SourceError", "NoWaypoints",
           "resolve_source"]

Cell = Tuple[int, int]


def resolve_source(name: str, llm_configured: bool) -> str:
    """The one ``auto`` rule: ``llm`` when an LLM is configured, else ``coarse``; other names unchanged."""
    if name == "auto":
        return "llm" if llm_configured else "coarse"
    return name


class Budget:
    """What is left of one plan's ``time_limit`` and ``max_expansions``.

    Every search of the plan runs through :meth:`search`, which hands the
    search what is left and counts what it spent, so a coarse sketch, its
    retries at finer factors and the final search share one limit. The
    wait for an LLM runs :meth:`paused`: ``llm_timeout`` bounds it.

    Parameters
    ----------
    time_limit : float, optional
        Seconds for the whole plan from now (None, 0 or less: no limit).
    max_expansions : int
        Expansions for the whole plan (0 or less: no limit).
    cancel : threading.Event, optional
        Passed to every search (see :func:`~illm_planner.core.search.plan_path`).
    """

    def __init__(self, time_limit: Optional[float] = None, max_expansions: int = 0,
                 cancel: Optional[threading.Event] = None):
        self.time_limit = float(time_limit) if time_limit and time_limit > 0 else None
        self.max_expansions = int(max_expansions) if max_expansions and max_expansions > 0 else 0
        self.deadline = None if self.time_limit is None else time.perf_counter() + self.time_limit
        self.cancel = cancel
        self.spent = 0

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """Time inside does not count: the LLM's wait has its own deadline (``llm_timeout``)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            if self.deadline is not None:
                self.deadline += time.perf_counter() - t0

    def _check(self, what: str) -> None:
        if self.cancel is not None and self.cancel.is_set():
            raise SearchCancelledError(f"{what} cancelled after {self.spent} expansions of the plan")
        if self.deadline is not None and time.perf_counter() >= self.deadline:
            raise SearchLimitError(f"{what} stopped at the time limit of {self.time_limit:g} s "
                                   f"of the whole plan after {self.spent} expansions")
        if self.max_expansions and self.spent >= self.max_expansions:
            raise SearchLimitError(f"{what} stopped at max_expansions={self.max_expansions} "
                                   f"of the whole plan")

    def search(self, what: str, grid: Grid, start: Cell, goal: Cell, *, max_expansions: int = 0,
               **kw) -> SearchResult:
        """:func:`~illm_planner.core.search.plan_path` within what is left of the budget.

        Parameters
        ----------
        what : str
            Names the search in the error when the budget runs out.
        max_expansions : int
            The caller's own cap for this search (0: none); the tighter of
            it and the budget's remainder applies.

        Raises
        ------
        SearchLimitError
            With the plan's limit in its message when the budget ran out; as
            raised by the search when only the caller's own cap was hit.
        """
        self._check(what)
        left = self.max_expansions - self.spent if self.max_expansions else 0
        own = int(max_expansions) if max_expansions and max_expansions > 0 else 0
        cap = min(c for c in (left, own) if c) if (left or own) else 0
        # At least a microsecond: plan_path reads 0 or less as no limit at all.
        time_left = None if self.deadline is None else max(1e-6, self.deadline - time.perf_counter())
        try:
            result = plan_path(grid, start, goal, max_expansions=cap, time_limit=time_left,
                               cancel=self.cancel, **kw)
        except SearchCancelledError:
            raise
        except NoPathError as exc:
            self.spent += exc.expansions or 0  # the flood that found out was spent too
            raise
        except SearchLimitError:
            if cap:
                self.spent += cap  # the search stopped at its cap: it spent all of it
            self._check(what)      # the plan's limit: say so
            raise                  # only the caller's own cap
        self.spent += result.expansions
        return result


@dataclass(frozen=True)
class SourceJob:
    """What a source may use besides the map and the query.

    Attributes
    ----------
    budget : Budget
        The plan's limits; a source that searches does it through
        :meth:`Budget.search`.
    llm : callable, optional
        ``with job.llm() as client:`` lends an LLM client
        (:class:`~illm_planner.guidance.llm_client.LLMClient` or one with its
        ``complete``); None when no LLM is configured.
    examples : callable
        Returns the few-shot examples (the store's episodes), read when a
        source needs them.
    reference_path : ndarray, optional
        An optimal path of the query, when the caller has one (the
        evaluation); sources that imitate an LLM from it need it.
    seed : sequence of int
        Seeds a stochastic source, so a rerun proposes the same.
    llm_deadline : float, optional
        When the LLM step must end (``time.monotonic()``): the plan's start
        plus ``llm_timeout``, less what the planner keeps for the search
        after it. None: ``llm_timeout`` from when the source asks.
    """

    budget: Budget = field(default_factory=Budget)
    llm: Optional[Callable[[], ContextManager[Any]]] = None
    examples: Callable[[], Sequence[dict]] = tuple
    reference_path: Optional[np.ndarray] = None
    seed: Tuple[int, ...] = ()
    llm_deadline: Optional[float] = None


@dataclass(frozen=True)
class Guidance:
    """What a source proposes for one query.

    Attributes
    ----------
    source : str
        The source's registered name.
    raw : list of (x, y)
        What the source proposed, as map cells.
    valid : list of (x, y)
        What survived cleaning, in path order.
    selected : list of (x, y)
        What guides the search.
    dropped : dict of str to int
        Points dropped or moved, by reason.
    search : mapping
        Keywords for :func:`~illm_planner.core.search.plan_path` the
        waypoints need (``guidance``, ``reach``, ``weight``).
    call : LLMCall, optional
        The LLM step, for a source that asked one.
    latency_s : float, optional
        The LLM's round trip, when it answered.
    episode : dict, optional
        The prompt-space query and answer, for the few-shot store.
    """

    source: str
    raw: List[Cell] = field(default_factory=list)
    valid: List[Cell] = field(default_factory=list)
    selected: List[Cell] = field(default_factory=list)
    dropped: Dict[str, int] = field(default_factory=dict)
    search: Mapping[str, Any] = field(default_factory=dict)
    call: Optional[Any] = None
    latency_s: Optional[float] = None
    episode: Optional[dict] = None


class WaypointSource(ABC):
    """One waypoint source, built from the planner's settings.

    Parameters
    ----------
    settings : PlannerConfig
        Any object with :class:`~illm_planner.config.PlannerConfig`'s field
        names; a source reads the ones it needs.

    Notes
    -----
    A new source is a subclass in its own module and one line in
    :data:`illm_planner.guidance.registry.SOURCES`. A source that cannot
    deliver raises :class:`SourceError` (the planner then falls back); a
    search limit reached inside it propagates as it is.
    """

    #: The name it is registered and chosen by.
    name: str = ""
    #: It asks an LLM (``job.llm``): without one configured the planner falls back at once.
    uses_llm: bool = False
    #: It needs ``job.reference_path``, so only the evaluation can run it.
    needs_reference: bool = False
    #: A few words naming its waypoints (the evaluation's figures).
    label: str = ""

    def __init__(self, settings):
        self.settings = settings

    def describe(self) -> str:
        """One line naming the source and what it depends on (the evaluation's result files)."""
        return self.label or self.name

    @abstractmethod
    def propose(self, grid: Grid, start: Cell, goal: Cell, job: SourceJob) -> Guidance:
        """Waypoints from ``start`` to ``goal`` (free cells of ``grid``)."""


class NoWaypoints(WaypointSource):
    """``none``: no waypoints, plain Opt-A* (optimal)."""

    name = "none"
    label = "no waypoints (plain Opt-A*)"

    def propose(self, grid: Grid, start: Cell, goal: Cell, job: SourceJob) -> Guidance:
        return Guidance(self.name)
