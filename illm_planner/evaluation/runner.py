"""Running the methods: one seeded problem measured by every method, and many problems over worker processes."""

import contextlib
import dataclasses
import functools
import math
import statistics
import sys
import threading
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..core.errors import InputError, PlanningError, SearchLimitError
from ..guidance.errors import SourceError
from ..guidance.registry import SOURCES, make_source
from ..guidance.source import Guidance, SourceJob
from .catalog import GUIDED, LABELS, METHODS, PY_METHODS
from .methods import linear_astar, llm_astar_py, segments_for
from .settings import EvalConfig, source_settings

SQRT2 = math.sqrt(2.0)

@dataclass(frozen=True)
class Task:
    """One problem and the methods to run on it (picklable, for worker processes)."""

    family: str
    n: int
    run: int
    problem_seed: int
    methods: Tuple[str, ...]
    skip: Tuple[Tuple[str, str], ...]
    cfg: EvalConfig
    example: bool = False
    scen_index: int = -1


def family_code(family: str) -> int:
    return {"lines": 1, "cross": 2, "bars": 3}.get(family, 9)


@functools.lru_cache(maxsize=4)
def load_scen(path: str):
    from ..core.maps import check_scenarios, load_movingai_map, load_scenarios
    scens = load_scenarios(path)
    if not scens:
        raise InputError(f"{path}: no scenarios")
    base = Path(path).parent
    name = scens[0].map_name
    for cand in (base / name, base / Path(name).name):
        if cand.is_file():
            grid = load_movingai_map(cand)
            check_scenarios(scens, grid, path)
            return grid, scens
    raise InputError(f"{path}: its map {name!r} is not next to it (looked in {base})")


def scen_indices(count: int, runs: int) -> List[int]:
    """``runs`` scenario indices spread evenly over a file of ``count`` (all when fewer)."""
    if runs >= count:
        return list(range(count))
    return sorted(set(int(round(v)) for v in np.linspace(0, count - 1, runs)))


def load_problem(task: Task):
    """``(grid, start, goal, reference_optimal or None)`` for a task."""
    if task.cfg.scen:
        grid, scens = load_scen(task.cfg.scen)
        sc = scens[task.scen_index]
        return grid, tuple(sc.start), tuple(sc.goal), sc.optimal
    from .generate import make_problem
    p = make_problem(task.family, task.n, task.problem_seed)
    return p.to_grid(), tuple(p.start), tuple(p.goal), None


def path_stats(path) -> Tuple[int, int]:
    """(straight, diagonal) step counts of a cell path."""
    p = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    if len(p) < 2:
        return 0, 0
    d = np.abs(np.diff(p, axis=0))
    diag = int(np.count_nonzero((d[:, 0] == 1) & (d[:, 1] == 1)))
    return len(d) - diag, diag


def exact_length(path) -> float:
    """Path length as ``straight + diagonal * sqrt(2)``: equal costs give equal floats."""
    a, b = path_stats(path)
    return a + b * SQRT2


def check_path(blocked: np.ndarray, path, start, goal) -> Optional[str]:
    """None when ``path`` is a valid move sequence from start to goal, else the reason."""
    p = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    if len(p) == 0:
        return "empty path"
    if tuple(p[0]) != tuple(start) or tuple(p[-1]) != tuple(goal):
        return f"path runs from {tuple(p[0])} to {tuple(p[-1])}, not {tuple(start)} to {tuple(goal)}"
    h, w = blocked.shape
    if (p[:, 0] < 0).any() or (p[:, 0] >= w).any() or (p[:, 1] < 0).any() or (p[:, 1] >= h).any():
        return "path leaves the map"
    if blocked[p[:, 1], p[:, 0]].any():
        return "path enters an obstacle"
    d = np.diff(p, axis=0)
    if len(d) and (np.abs(d).max(axis=1) != 1).any():
        return "path has a step that is not one of the 8 moves"
    diag = (d[:, 0] != 0) & (d[:, 1] != 0)
    if diag.any():
        a, dd = p[:-1][diag], d[diag]
        if (blocked[a[:, 1], a[:, 0] + dd[:, 0]] | blocked[a[:, 1] + dd[:, 1], a[:, 0]]).any():
            return "path cuts an obstacle corner"
    return None


def _traced_peak(call, timeout: float) -> Optional[int]:
    tracemalloc.start()
    try:
        call(timeout)
        return int(tracemalloc.get_traced_memory()[1])
    except SearchLimitError:
        return None
    finally:
        tracemalloc.stop()


# Timed runs of a compiled search; its time is their median. One run of a
# search that takes a fraction of a millisecond is at the mercy of a single
# scheduler hiccup on a shared machine; the plain-Python ones take seconds.
COMPILED_REPEATS = 5


def _measure(call, timeout: float, compiled: bool = False) -> dict:
    """Measure ``call(time_limit)``: time from untraced runs, peak memory from a traced one.

    ``call`` returns ``(path, expansions, search_time, extra_dict)``. A
    compiled search runs traced first, so its timed runs find the kernels
    and caches warm as a long-running planner would, and its time is the
    median of :data:`COMPILED_REPEATS` runs; a plain-Python search is timed
    once, first, because the traced run is the slower one (tracing costs
    plain Python about 20 %) and it gets three times the limit.
    """
    mem = None
    try:
        if compiled:
            mem = _traced_peak(call, timeout)
            times = []
            for _ in range(COMPILED_REPEATS):
                path, expansions, search_time, extra = call(timeout)
                times.append(search_time)
            search_time = statistics.median(times)
        else:
            path, expansions, search_time, extra = call(timeout)
    except SearchLimitError as exc:
        return {"status": "timeout", "error": str(exc), "limit_s": float(timeout)}
    except (PlanningError, ValueError) as exc:
        return {"status": "fail", "error": f"{type(exc).__name__}: {exc}"}
    if not compiled:
        mem = _traced_peak(call, timeout * 3)
    return {"status": "ok", "path": path, "expansions": int(expansions),
            "time_s": float(search_time), "mem_bytes": mem, **extra}


class _Context:
    """Per-problem state shared by the method runners."""

    def __init__(self, task: Task, grid, start, goal):
        self.task, self.grid, self.start, self.goal = task, grid, start, goal
        self.blocked = grid.blocked
        # Map conversions each method would get from its environment; built
        # before any measurement so no method pays for them in time or memory.
        grid.passable_flat  # noqa: B018 - built before any measurement
        self._obstacles = None
        self._segments = None

    @property
    def obstacles(self) -> set:
        if self._obstacles is None:
            ys, xs = np.nonzero(self.blocked)
            self._obstacles = set(zip(xs.tolist(), ys.tolist()))
        return self._obstacles

    @property
    def segments(self):
        if self._segments is None:
            self._segments = segments_for(self.blocked)
        return self._segments


def _compiled(ctx: _Context, waypoints, **kw):
    from ..core.search import plan_path

    def call(tl):
        r = plan_path(ctx.grid, ctx.start, ctx.goal, waypoints=waypoints, time_limit=tl, **kw)
        return r.path, r.expansions, r.search_time, {"core_mem_bytes": r.memory_bytes,
                                                       "wp_reached": r.waypoints_reached}
    return call


def _python_llm(ctx: _Context, waypoints):
    def call(tl):
        r = llm_astar_py(ctx.grid.width, ctx.grid.height, ctx.segments, ctx.start, ctx.goal,
                         waypoints, time_limit=tl)
        return r.path, r.expansions, r.search_time, {"wp_reached": r.waypoints_reached}
    return call


def _python_astar(ctx: _Context):
    def call(tl):
        r = linear_astar(ctx.blocked, ctx.start, ctx.goal, time_limit=tl, obstacles=ctx.obstacles)
        return r.path, r.expansions, r.search_time, {}
    return call


_LLM_LOCAL = threading.local()


def _llm_client(cfg: EvalConfig):
    """This thread's LLM client (a requests session is not for sharing) and the store's examples.

    The client answers from the on-disk cache ``cfg.llm_cache`` when the same
    request was answered before (:class:`~illm_planner.evaluation.llm_cache.CachedClient`).
    """
    got = getattr(_LLM_LOCAL, "client", None)
    if got is None or got[2] != cfg:
        from ..guidance.llm_client import LLMClient, LLMConfig
        from .llm_cache import CachedClient
        client = LLMClient(LLMConfig(cfg.llm_base_url, cfg.llm_model, read_timeout=cfg.llm_timeout,
                                     total_timeout=cfg.llm_timeout, max_tokens=cfg.llm_max_tokens,
                                     response_format=cfg.llm_response_format))
        if cfg.llm_cache:
            client = CachedClient(client, cfg.llm_cache, cfg.run_id)
        examples = []
        if cfg.store_path:
            from ..guidance.store import FewShotStore
            examples = FewShotStore(cfg.store_path).load()
        got = _LLM_LOCAL.client = (client, examples, cfg)
    return got[0], got[1]


@dataclass(frozen=True)
class _Proposal:
    """One source call: its guidance (None when it failed), the error, the LLM's time and step."""

    guidance: Optional[Guidance]
    error: Optional[str]
    llm_ms: Optional[float]
    call: object


def _propose(cfg: EvalConfig, grid, start, goal, examples=None, **job) -> _Proposal:
    """The run's source (from the registry) on one query.

    ``examples`` (the LLM source) defaults to the store's; ``job`` holds the
    other :class:`~illm_planner.guidance.source.SourceJob` fields.
    """
    source = make_source(cfg.source, source_settings(cfg))
    if source.uses_llm:
        client, stored = _llm_client(cfg)
        shown = stored if examples is None else examples
        job = dict(job, llm=lambda: contextlib.nullcontext(client), examples=lambda: shown)
    try:
        got = source.propose(grid, start, goal, SourceJob(**job))
    except SourceError as exc:
        return _Proposal(None, f"{type(exc).__name__}: {exc}",
                         None if exc.latency_s is None else exc.latency_s * 1e3, exc.call)
    return _Proposal(got, None, None if got.latency_s is None else got.latency_s * 1e3, got.call)


def prefetch_llm(cfg: EvalConfig, tasks: Sequence[Task]) -> dict:
    """Ask the LLM for every task first, ``cfg.llm_concurrency`` requests at a time.

    The answers land in the on-disk cache, so the measuring pass that follows
    (in any worker process) finds each one there; an interrupted prefetch
    resumes where it stopped. Shows progress with an ETA.

    Returns
    -------
    dict
        ``asked`` (LLM steps run), ``answered`` (an answer with usable
        waypoints), ``cached`` (requests served from the cache), ``sent``.
    """
    import concurrent.futures as cf
    jobs = []
    for t in tasks:
        if not any(m in GUIDED for m in t.methods):
            continue
        jobs.append((t, True))
        if "wo_incl" in t.methods and cfg.store_path:
            jobs.append((t, False))
    prog = Progress(len(jobs), cfg.progress)
    stats = {"asked": 0, "answered": 0, "cached": 0, "sent": 0}
    lock = threading.Lock()

    def one(job):
        task, with_store = job
        grid, start, goal, _ = load_problem(task)
        client, _ = _llm_client(cfg)
        hits, misses = getattr(client, "hits", 0), getattr(client, "misses", 0)
        error = _propose(cfg, grid, start, goal, None if with_store else []).error
        with lock:
            stats["asked"] += 1
            stats["answered"] += error is None
            stats["cached"] += getattr(client, "hits", 0) - hits
            stats["sent"] += getattr(client, "misses", 0) - misses
            prog.update(f"LLM {task.family} N={task.n} run {task.run}: "
                        + ("ok" if error is None else "failed")
                        + f" ({stats['answered']}/{stats['asked']} usable, {stats['cached']} cached)")

    with cf.ThreadPoolExecutor(max_workers=cfg.llm_concurrency, thread_name_prefix="llm") as pool:
        for f in [pool.submit(one, j) for j in jobs]:
            f.result()
    return stats


def _waypoints(ctx: _Context, opt_path) -> dict:
    """The run's source (from the registry): raw and valid waypoints, its search settings, and for
    ``llm`` also the valid ones without the store."""
    cfg, task = ctx.task.cfg, ctx.task
    out = {"raw": [], "valid": [], "valid_noincl": None, "source_ms": None, "llm_ms": None,
           "error": None, "search": {}}
    seed = (task.problem_seed, family_code(task.family), task.n, 7, max(task.scen_index, 0))
    t0 = time.perf_counter()
    got = _propose(cfg, ctx.grid, ctx.start, ctx.goal, reference_path=opt_path, seed=seed)
    uses_llm = SOURCES[cfg.source].uses_llm
    # An LLM source's time is the LLM's round trip; another's, the time it took.
    out["source_ms"] = got.llm_ms if uses_llm else (time.perf_counter() - t0) * 1e3
    out["error"], out["llm_ms"] = got.error, got.llm_ms
    if got.call is not None:
        out["examples_used"], out["prompt_tokens"] = got.call.examples_used, got.call.prompt_tokens
        out["finish_reason"] = got.call.finish_reason
    if got.guidance is None:
        return out
    out["raw"], out["valid"] = list(got.guidance.raw), list(got.guidance.valid)
    out["search"] = dict(got.guidance.search)
    if "wo_incl" in task.methods and uses_llm:
        _, examples = _llm_client(cfg)
        if examples:
            without = _propose(cfg, ctx.grid, ctx.start, ctx.goal, [])
            out["valid_noincl"] = list(without.guidance.valid) if without.guidance is not None else []
            out["llm_ms_noincl"] = without.llm_ms
        else:
            out["valid_noincl"] = list(out["valid"])
    return out


_EXERCISED = False


def _exercise() -> None:
    """Run every search variant once on a tiny map, untimed.

    The first call of a compiled kernel in a process loads it from numba's
    cache and allocates for that; without this the first measured method of
    a process would carry those bytes and milliseconds.
    """
    global _EXERCISED
    if _EXERCISED:
        return
    _EXERCISED = True
    from ..core.grid import Grid
    from ..core.search import plan_path, warmup
    warmup()
    b = np.zeros((12, 12), dtype=bool)
    b[2:10, 6] = True
    g = Grid.from_blocked(b)
    g.passable_flat  # noqa: B018 - built before the warm-up searches
    for kw in ({}, {"waypoints": [(8, 1)]}, {"waypoints": [(8, 1), (9, 9)], "rescore_all": True},
               {"waypoints": [(8, 1)], "top_k": 100}):
        for _ in range(2):
            tracemalloc.start()
            plan_path(g, (0, 5), (11, 5), time_limit=60.0, **kw)
            tracemalloc.stop()
    linear_astar(b, (0, 5), (11, 5), time_limit=60.0)
    llm_astar_py(12, 12, segments_for(b), (0, 5), (11, 5), [(8, 1)], time_limit=60.0)


def run_task(task: Task) -> dict:
    """Run every method of ``task`` on its problem.

    Returns
    -------
    dict
        ``rows``: one dict per method (see the ``runs.csv`` columns);
        ``example``: paths and waypoints when ``task.example``.
    """
    from ..guidance.waypoints import select_waypoints
    _exercise()
    grid, start, goal, ref_opt = load_problem(task)
    ctx = _Context(task, grid, start, goal)
    cfg = task.cfg
    base = {"family": task.family, "n": task.n, "run": task.run, "seed": task.problem_seed,
            "source": cfg.source if cfg.source != "simulated" else "simulated (not an LLM)"}
    results: Dict[str, dict] = {}
    skip = dict(task.skip)
    opt = _measure(_compiled(ctx, ()), cfg.time_limit, compiled=True)
    results["opt"] = opt
    rows = []
    if opt["status"] != "ok":
        for m in task.methods:
            rows.append({**base, "method": m, "label": LABELS[m], "status": "fail",
                         "error": "Opt-A* reference failed: " + str(opt.get("error"))})
        return {"rows": rows, "example": None}
    optimal = exact_length(opt["path"])
    wp = _waypoints(ctx, opt["path"]) if any(m in GUIDED for m in task.methods) else None
    valid = wp["valid"] if wp else []
    selected = select_waypoints(valid, start, goal, "start", 2) if valid else []

    def runner(m):
        if m == "astar":
            return _python_astar(ctx), cfg.astar_timeout, None
        if m == "llm_py":
            return _python_llm(ctx, valid), cfg.py_timeout, valid
        if m == "wo_opt":
            return _python_llm(ctx, selected), cfg.py_timeout, selected
        if m == "llm":
            # LLM-A* always ends on f = g + 2h; with no waypoint its target is the goal.
            wps = valid or [goal]
            return _compiled(ctx, wps, rescore_all=True), cfg.time_limit, valid
        if m == "planner":
            if wp["search"].get("guidance") != "chain":
                return None, None, None
            # As the planner guides with this source: its own search settings.
            return _compiled(ctx, valid, top_k=cfg.top_k, **wp["search"]), cfg.time_limit, valid
        if m == "illm":
            return _compiled(ctx, selected, top_k=cfg.top_k), cfg.time_limit, selected
        if m == "wo_wds":
            return _compiled(ctx, valid, top_k=cfg.top_k), cfg.time_limit, valid
        if m == "wo_incl":
            if wp.get("valid_noincl") is None:
                return None, None, None
            sel = select_waypoints(wp["valid_noincl"], start, goal, "start", 2) if wp["valid_noincl"] else []
            return _compiled(ctx, sel, top_k=cfg.top_k), cfg.time_limit, sel
        _, strategy, count = m.split("_")
        sel = select_waypoints(valid, start, goal, strategy, int(count),
                               seed=task.problem_seed * 16 + int(count)) if valid else []
        return _compiled(ctx, sel, top_k=cfg.top_k), cfg.time_limit, sel

    for m in task.methods:
        row = {**base, "method": m, "label": LABELS[m]}
        if m == "opt":
            res = opt
            row["wp_used"] = 0
        elif m in skip:
            res = {"status": skip[m],
                   "error": "not run: too many of its runs hit the time limit on this or a smaller size"
                   if skip[m] == "skipped" else
                   f"not run: only the first {cfg.run_count(m)} problems per size"}
        elif m in GUIDED and wp["error"]:
            res = {"status": "fail", "error": "waypoint source: " + wp["error"]}
        else:
            call, timeout, used = runner(m)
            if call is None:
                res = {"status": "n/a", "error": "w/o IncL needs the llm source" if m == "wo_incl"
                       else "the planner guides like iLLM-A* with this source"}
            else:
                res = _measure(call, timeout, compiled=m not in PY_METHODS)
                row["wp_used"] = len(used) if used is not None else 0
        row.update({k: v for k, v in res.items() if k != "path"})
        if res.get("status") == "ok":
            bad = check_path(ctx.blocked, res["path"], start, goal)
            if bad:
                row["status"], row["error"] = "fail", "invalid path: " + bad
            else:
                length = exact_length(res["path"])
                row["length"] = length
                row["pct"] = 100.0 * length / optimal if optimal > 0 else 100.0
            results[m] = res
        if wp is not None and m in GUIDED:
            row["wp_raw"], row["wp_valid"] = len(wp["raw"]), len(valid)
            row["source_ms"], row["llm_ms"] = wp["source_ms"], wp["llm_ms"]
            for k in ("examples_used", "prompt_tokens", "finish_reason"):
                if k in wp:
                    row[k] = wp[k]
            if m == "wo_incl":
                row["llm_ms"] = wp.get("llm_ms_noincl", wp["llm_ms"])
        if m == "opt" and ref_opt is not None:
            row["scen_optimal"] = ref_opt
        rows.append(row)
    example = None
    if task.example:
        example = {"family": task.family, "n": task.n, "run": task.run, "seed": task.problem_seed,
                   "start": list(start), "goal": list(goal),
                   "valid": [list(p) for p in valid], "selected": [list(p) for p in selected],
                   "paths": {m: np.asarray(r["path"]).tolist() for m, r in results.items()
                             if m in ("opt", "llm", "llm_py", "illm", "planner", "astar")}}
    return {"rows": rows, "example": example}


# ---------------------------------------------------------------------------
# Running many tasks
# ---------------------------------------------------------------------------

class Progress:
    """A plain-text progress bar on stderr (redrawn in place on a terminal)."""

    def __init__(self, total: int, enabled: bool = True, stream=None):
        self.total, self.done, self.enabled = total, 0, enabled
        self.stream = stream or sys.stderr
        self.t0 = time.monotonic()
        self._last = 0.0
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def update(self, note: str = "") -> None:
        self.done += 1
        if not self.enabled:
            return
        now = time.monotonic()
        if not self.tty and self.done < self.total and now - self._last < 10:
            return
        self._last = now
        el = now - self.t0
        eta = el / self.done * (self.total - self.done) if self.done else 0
        width = 30
        fill = int(width * self.done / max(1, self.total))
        line = (f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} "
                f"{clock_text(el)} elapsed, ~{clock_text(eta)} left  {note}")
        if self.tty:
            self.stream.write("\r" + line[:120].ljust(120))
            if self.done == self.total:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def clock_text(s: float) -> str:
    s = int(s)
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"


def build_tasks(cfg: EvalConfig) -> List[Task]:
    """Every problem of the run in execution order (family, size, run)."""
    tasks = []
    if cfg.scen:
        _, scens = load_scen(cfg.scen)
        fam = Path(cfg.scen).name
        for run, idx in enumerate(scen_indices(len(scens), cfg.runs)):
            sc = scens[idx]
            tasks.append(Task(fam, max(sc.width, sc.height), run, idx, cfg.methods, (), cfg,
                              example=run == 0, scen_index=idx))
        return tasks
    ex_size = cfg.sizes[(len(cfg.sizes) - 1) // 2]
    for fam in cfg.families:
        for n in cfg.sizes:
            for run in range(cfg.runs):
                tasks.append(Task(fam, n, run, cfg.seed + run, cfg.methods, (), cfg,
                                  example=(n == ex_size and run == 0)))
    return tasks


def _skips(task: Task, dead: Dict[Tuple[str, str], int], cfg: EvalConfig) -> Tuple[Tuple[str, str], ...]:
    """``(method, reason)`` for the methods this task must not run.

    ``reason`` is ``"excluded"`` (beyond the method's ``--py-runs`` /
    ``--astar-runs`` count) or ``"skipped"`` (``give_up`` of its runs hit the
    time limit on this or a smaller size of the family).
    """
    out = []
    for m in task.methods:
        if m in PY_METHODS:
            if task.run >= cfg.run_count(m):
                out.append((m, "excluded"))
            elif (task.family, m) in dead and task.n >= dead[(task.family, m)]:
                out.append((m, "skipped"))
    return tuple(out)


def _worker_init():
    # Worker processes: no Ctrl-C tracebacks from every child.
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def execute(cfg: EvalConfig, tasks: Sequence[Task]) -> Tuple[List[dict], List[dict]]:
    """Run ``tasks`` (in-process for one job, else in spawned workers)."""
    rows: List[dict] = []
    examples: List[dict] = []
    dead: Dict[Tuple[str, str], int] = {}
    timeouts: Dict[Tuple[str, int, str], int] = {}
    if SOURCES[cfg.source].uses_llm:
        stats = prefetch_llm(cfg, tasks)
        if cfg.progress:
            sys.stderr.write(f"LLM: {stats['answered']}/{stats['asked']} answers usable, "
                             f"{stats['sent']} request(s) sent, {stats['cached']} from the cache\n")
    prog = Progress(len(tasks), cfg.progress)

    def collect(task, res):
        rows.extend(res["rows"])
        if res["example"]:
            examples.append(res["example"])
        for r in res["rows"]:
            if r["status"] == "timeout":
                k3 = (r["family"], r["n"], r["method"])
                timeouts[k3] = timeouts.get(k3, 0) + 1
                if timeouts[k3] >= math.ceil(cfg.give_up * cfg.run_count(r["method"])):
                    key = (r["family"], r["method"])
                    dead[key] = min(dead.get(key, r["n"]), r["n"])
        prog.update(f"{task.family} N={task.n} run {task.run}")

    def prepared(task):
        skip = _skips(task, dead, cfg)
        return dataclasses.replace(task, skip=skip)

    if cfg.jobs == 1:
        for t in tasks:
            collect(t, run_task(prepared(t)))
        return ordered_rows(rows), examples
    import concurrent.futures as cf
    import multiprocessing as mp
    pending = list(tasks)
    with cf.ProcessPoolExecutor(max_workers=cfg.jobs, mp_context=mp.get_context("spawn"),
                                initializer=_worker_init) as pool:
        inflight = {}
        # Submit lazily so a time-out seen now already spares later tasks.
        while pending or inflight:
            while pending and len(inflight) < cfg.jobs:
                t = pending.pop(0)
                inflight[pool.submit(run_task, prepared(t))] = t
            done, _ = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
            for f in done:
                collect(inflight.pop(f), f.result())
    return ordered_rows(rows), examples


def ordered_rows(rows: List[dict]) -> List[dict]:
    """Rows in (family, size, run, method) order, whatever order the workers finished in."""
    order = {m: i for i, m in enumerate(METHODS)}
    return sorted(rows, key=lambda r: (r["family"], r["n"], r["run"], order[r["method"]]))
