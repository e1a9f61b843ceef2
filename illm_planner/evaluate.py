"""``illm-planner evaluate``: the paper's tables and figures, measured on this machine.

One run puts the methods side by side on the same seeded problems:

==============  ==============================================================
``A*``          textbook A*, linear OPEN and CLOSED lists, plain Python
                (:func:`~illm_planner.eval_methods.linear_astar`), time-limited
``Opt-A*``      :func:`~illm_planner.search.plan_path`, plain (optimal) mode
``LLM-A*``      compiled guided search without our optimisations: every
                waypoint, every OPEN entry re-scored on a target switch
``LLM-A* (py)`` LLM-A* rebuilt in plain Python (linear CLOSED list, exact
                collision test against every obstacle segment per move),
                time-limited; the headline speedup is measured against it
``iLLM-A*``     selection (the two waypoints nearest the start) + delayed
                top-k update (k = 100) + the learned prompt (``llm`` source)
==============  ==============================================================

and ``iLLM-A* (planner)``: what :class:`~illm_planner.planner.IllmPlanner`
does with the source. For ``coarse`` every corner guides the search with the
weighted ``chain`` heuristic; for other sources it guides like ``iLLM-A*``
(its cells read n/a).

plus the ablation variants (``w/o IncL``, ``w/o WDS``, ``w/o Opt-A*``) and the
waypoint-selection study (start / uniform / random / goal x 1..4 waypoints).

Measurement rules (the same for every method):

* search time: the method's own clock around the search (map conversion
  and the waypoint source excluded; the source's time is its own column),
  the median of five runs for a compiled search;
* memory: peak of :mod:`tracemalloc` over a *second*, traced run of the
  same search (tracing slows plain Python down, so times come from the
  untraced run). numpy arrays are traced; the compiled search allocates
  nothing else but its returned path. (Plain Opt-A* stores one entry per
  map cell; a guided search stores the 16 x 16 tiles it explores, so its
  memory follows how much of the map it searched.)
* path length: % of the Opt-A* length on the same problem, lengths counted
  exactly as ``a + b * sqrt(2)`` so equal-cost paths compare equal;
* every path is checked (connected, collision-free, no corner cutting);
  a broken one counts as a failure.

A time cell reads ``---`` when no run of that size finished within the
method's time limit (the paper's ``---``), ``>= t`` when some did not (those
count as the limit); once ``--give-up`` of a plain-Python method's runs at
one size hit the limit, it is not run on larger sizes of the family.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import json
import math
import os
import statistics
import sys
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from .errors import ConfigError, InputError, LLMError, PlanningError, SearchLimitError
from .eval_methods import (SimulatedParams, linear_astar, llm_astar_py, segments_for,
                           simulated_waypoints)

__all__ = [
    "METHODS",
    "LABELS",
    "MAIN_METHODS",
    "ABLATION_METHODS",
    "SELECTION_STRATEGIES",
    "SELECTION_COUNTS",
    "EvalConfig",
    "add_arguments",
    "run",
    "config_from_args",
    "evaluate",
    "run_task",
    "path_stats",
]

SQRT2 = math.sqrt(2.0)

#: Method keys in table order, and their labels.
LABELS = {
    "astar": "A*",
    "opt": "Opt-A*",
    "llm": "LLM-A*",
    "llm_py": "LLM-A* (py)",
    "illm": "iLLM-A*",
    "planner": "iLLM-A* (planner)",
    "wo_incl": "w/o IncL",
    "wo_wds": "w/o WDS",
    "wo_opt": "w/o Opt-A*",
}
SELECTION_STRATEGIES = ("start", "uniform", "random", "goal")
SELECTION_COUNTS = (1, 2, 3, 4)
for _s in SELECTION_STRATEGIES:
    for _c in SELECTION_COUNTS:
        LABELS[f"sel_{_s}_{_c}"] = f"{_s.capitalize()} x{_c}"
METHODS = tuple(LABELS)
MAIN_METHODS = ("astar", "opt", "llm", "llm_py", "illm", "planner")
ABLATION_METHODS = ("illm", "opt", "wo_incl", "wo_wds", "wo_opt")
ABLATION_LABELS = {"illm": "iLLM-A*", "opt": "w/o LLM", "wo_incl": "w/o IncL",
                   "wo_wds": "w/o WDS", "wo_opt": "w/o Opt-A*"}
SELECTION_METHODS = tuple(k for k in METHODS if k.startswith("sel_"))
#: Plain-Python methods: time-limited, optionally run on fewer problems.
PY_METHODS = ("astar", "llm_py", "wo_opt")
GUIDED = tuple(k for k in METHODS if k not in ("astar", "opt"))
SOURCES = ("coarse", "simulated", "llm")
DEFAULT_SIZES = tuple(range(50, 451, 50))
#: The paper's per-run limit was 10 min; ours is shorter by default.
DEFAULT_PY_TIMEOUT = 60.0

# The paper's result tables (LaTeX source, shared/paper): per N, search time
# (s), memory (MB) and path length (%) for A*, Opt-A*, LLM-A*, iLLM-A*.
_PAPER_TEXT = {
    "lines": """
        50 0.06 0.002 0.08 0.001 0.067 0.075 0.061 0.059 100.00 100.00 110.47 100.01
        100 1.11 0.07 0.91 0.04 1.22 1.84 1.13 0.64 100.00 100.00 101.69 101.03
        150 27.24 0.20 16.52 0.11 1.79 2.22 1.96 0.98 100.00 100.00 106.86 108.5
        200 89.71 0.50 34.65 0.11 3.32 3.35 2.43 1.02 100.00 100.00 112.3 103.26
        250 245.46 0.66 229.15 0.21 3.42 3.61 2.75 1.57 100.00 100.00 108.22 108.63
        300 --- 1.62 438.86 0.33 --- 8.69 5.17 2.14 --- 100.00 104.04 105.93
        350 --- 2.83 --- 0.41 --- 13.37 --- 2.23 --- 100.00 --- 106.17
        400 --- 3.75 --- 0.39 --- 14.10 --- 2.54 --- 100.00 --- 107.37
        450 --- 9.05 --- 0.79 --- 28.67 --- 3.62 --- 100.00 --- 108.00
    """,
    "cross": """
        50 0.51 0.01 0.04 0.002 0.078 0.15 0.14 0.07 100.00 100.00 102.20 101.29
        100 4.86 0.05 3.05 0.01 0.75 0.85 0.44 0.30 100.00 100.00 107.22 103.75
        150 29.35 0.18 19.30 0.10 1.78 2.23 2.74 1.11 100.00 100.00 107.33 105.83
        200 152.01 0.75 145.92 0.12 3.81 3.15 3.18 1.34 100.00 100.00 105.85 104.80
        250 170.48 0.585 375.92 0.16 3.94 3.67 3.87 1.56 100.00 100.00 104.74 109.28
        300 --- 1.40 --- 0.37 --- 8.16 --- 2.45 --- 100.00 --- 104.82
        350 --- 2.637 --- 0.842 --- 13.35 --- 3.23 --- 100.00 --- 107.91
        400 --- 5.477 --- 0.605 --- 17.36 --- 3.28 --- 100.00 --- 102.83
        450 --- 8.733 --- 0.800 --- 28.69 --- 3.37 --- 100.00 --- 109.42
    """,
    "bars": """
        50 0.77 0.012 0.19 0.003 0.33 0.39 0.24 0.15 100.00 100.00 108.78 100.00
        100 6.44 0.07 5.34 0.027 0.84 0.94 0.87 0.56 100.00 100.00 100.65 100.83
        150 31.55 0.22 25.31 0.11 1.79 2.22 1.78 1.05 100.00 100.00 110.06 107.67
        200 134.49 0.61 125.43 0.13 3.51 3.89 3.28 1.12 100.00 100.00 104.95 109.11
        250 217.65 0.585 436.23 0.27 3.75 4.08 5.14 2.11 100.00 100.00 106.86 108.41
        300 523.43 1.91 --- 0.27 7.25 9.08 --- 2.08 100.00 100.00 --- 103.20
        350 --- 2.96 --- 0.50 --- 13.40 --- 2.38 --- 100.00 --- 105.22
        400 --- 5.477 --- 0.58 --- 17.36 --- 2.64 --- 100.00 --- 107.75
        450 --- 8.733 --- 0.76 --- 28.69 --- 2.89 --- 100.00 --- 108.54
    """,
}
_PAPER_METHODS = ("A*", "Opt-A*", "LLM-A*", "iLLM-A*")


def paper_table(family: str) -> Dict[int, Dict[str, Dict[str, Optional[float]]]]:
    """The paper's numbers for ``family``: ``{N: {metric: {method: value or None}}}``.

    ``metric`` is ``time`` (s), ``memory`` (MB) or ``pct`` (%); None is the
    paper's ``---`` (search time over 10 min).
    """
    out = {}
    for line in _PAPER_TEXT[family].strip().splitlines():
        parts = line.split()
        vals = [None if v == "---" else float(v) for v in parts[1:]]
        out[int(parts[0])] = {m: dict(zip(_PAPER_METHODS, vals[4 * i:4 * i + 4]))
                              for i, m in enumerate(("time", "memory", "pct"))}
    return out


# ---------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class EvalConfig:
    """Everything one evaluation run depends on (written to ``config.json``)."""

    families: Tuple[str, ...] = ("lines",)
    sizes: Tuple[int, ...] = DEFAULT_SIZES
    runs: int = 30
    methods: Tuple[str, ...] = METHODS
    source: str = "coarse"
    jobs: int = 1
    out: str = "out/eval"
    seed: int = 0
    astar_timeout: float = DEFAULT_PY_TIMEOUT
    py_timeout: float = DEFAULT_PY_TIMEOUT
    py_runs: int = 0
    astar_runs: int = 0
    give_up: float = 0.5
    time_limit: float = 600.0
    top_k: int = 100
    scen: Optional[str] = None
    simulated: SimulatedParams = SimulatedParams()
    llm_url: str = ""
    llm_model: str = ""
    llm_timeout: float = 60.0
    store: str = ""
    figures: bool = True
    progress: bool = True

    @property
    def py_run_count(self) -> int:
        """Runs per size LLM-A* (py) and w/o Opt-A* get (0 in the flag: all)."""
        return self.runs if self.py_runs <= 0 else min(self.py_runs, self.runs)

    @property
    def astar_run_count(self) -> int:
        """Runs per size the plain-Python A* gets (0 in the flag: as LLM-A* (py))."""
        return self.py_run_count if self.astar_runs <= 0 else min(self.astar_runs, self.runs)

    def run_count(self, method: str) -> int:
        """Problems per size ``method`` runs on."""
        if method == "astar":
            return self.astar_run_count
        return self.py_run_count if method in PY_METHODS else self.runs

    def source_label(self) -> str:
        """How the tables name the waypoint source."""
        if self.source == "simulated":
            return self.simulated.describe()
        if self.source == "coarse":
            return ("coarse waypoints (no LLM): corners of a taut path on a max-pooled copy "
                    "of the map (illm_planner.sources.coarse_waypoints)")
        return f"llm: model {self.llm_model!r} (few-shot store: {self.store or 'none'})"


def _parse_sizes(text: str) -> Tuple[int, ...]:
    sizes = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        if ":" in part:  # start:stop:step, stop included
            bits = part.split(":")
            if len(bits) != 3:
                raise ConfigError(f"--sizes range {part!r} must be start:stop:step")
            a, b, c = (int(v) for v in bits)
            if c <= 0:
                raise ConfigError(f"--sizes range {part!r}: step must be > 0")
            sizes.extend(range(a, b + 1, c))
            continue
        try:
            sizes.append(int(part))
        except ValueError:
            raise ConfigError(f"--sizes: {part!r} is not an integer map size") from None
    if not sizes:
        raise ConfigError("--sizes: give at least one map size, e.g. 50,100,150")
    from .generate import MIN_SIZE
    bad = [s for s in sizes if s < MIN_SIZE]
    if bad:
        raise ConfigError(f"--sizes: map sizes must be >= {MIN_SIZE}, got {bad}")
    return tuple(sorted(set(sizes)))


def _parse_methods(text: str) -> Tuple[str, ...]:
    if text is None or str(text).strip().lower() in ("", "all"):
        return METHODS
    by_name = {v.lower(): k for k, v in LABELS.items()}
    by_name.update({k: k for k in LABELS})
    groups = {"main": MAIN_METHODS, "ablation": ABLATION_METHODS, "selection": SELECTION_METHODS}
    chosen = []
    for part in str(text).split(","):
        p = part.strip().lower()
        if not p:
            continue
        if p in groups:
            chosen.extend(groups[p])
        elif p in by_name or p.replace("-", "_") in by_name:
            chosen.append(by_name.get(p) or by_name[p.replace("-", "_")])
        else:
            raise ConfigError(f"--methods: unknown method {part.strip()!r}; choose from "
                              f"{', '.join(k for k in LABELS if not k.startswith('sel_'))}, "
                              f"main, ablation, selection, all")
    # Opt-A* is the reference every path length is measured against.
    chosen = set(chosen) | {"opt"}
    return tuple(k for k in METHODS if k in chosen)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``evaluate`` flags to ``parser``."""
    g = parser.add_argument_group("workload")
    g.add_argument("--family", default="lines", choices=("lines", "cross", "bars", "all"),
                   help="map family (default lines; all = lines, cross and bars)")
    g.add_argument("--sizes", default=",".join(map(str, DEFAULT_SIZES)),
                   help="comma list of edge lengths N, or start:stop:step (default 50..450 step 50)")
    g.add_argument("--runs", type=int, default=30, help="problems per size (default 30)")
    g.add_argument("--seed", type=int, default=0, help="base seed; run r uses problem seed SEED + r")
    g.add_argument("--scen", metavar="FILE", default=None,
                   help="MovingAI .scen file (its .map next to it) instead of the map families; "
                        "--runs problems evenly spread over the file")
    m = parser.add_argument_group("methods")
    m.add_argument("--methods", default="all",
                   help="comma list of: " + ", ".join(k for k in LABELS if not k.startswith("sel_"))
                        + "; or main, ablation, selection, all (default). Opt-A* always runs.")
    m.add_argument("--source", default="coarse", choices=SOURCES,
                   help="waypoint source of the guided methods (default coarse; simulated is an "
                        "LLM stand-in, not an LLM)")
    m.add_argument("--astar-timeout", type=float, default=DEFAULT_PY_TIMEOUT,
                   help="seconds per run for the plain-Python A* (default 60; the paper used 600)")
    m.add_argument("--py-timeout", type=float, default=DEFAULT_PY_TIMEOUT,
                   help="seconds per run for LLM-A* (py) and w/o Opt-A* (default 60)")
    m.add_argument("--py-runs", type=int, default=0,
                   help="run the plain-Python methods on only the first K problems per size "
                        "(default 0: all)")
    m.add_argument("--astar-runs", type=int, default=0,
                   help="run the plain-Python A* on only the first K problems per size "
                        "(default 0: as --py-runs)")
    m.add_argument("--give-up", type=float, default=0.5,
                   help="a plain-Python method is not run on larger sizes once this fraction of "
                        "its runs at one size hit the time limit (default 0.5)")
    m.add_argument("--time-limit", type=float, default=600.0,
                   help="seconds per run for the compiled searches (default 600)")
    m.add_argument("--top-k", type=int, default=100, help="iLLM-A* delayed-update k (default 100)")
    s = parser.add_argument_group("simulated source (an LLM stand-in, not an LLM)")
    s.add_argument("--sim-noise", type=float, default=SimulatedParams.noise,
                   help="std of the waypoint offset, fraction of N (default %(default)s)")
    s.add_argument("--sim-outlier", type=float, default=SimulatedParams.p_outlier,
                   help="probability a waypoint is an outlier (default %(default)s)")
    s.add_argument("--sim-redundant", type=float, default=SimulatedParams.p_redundant,
                   help="probability of one redundant waypoint (default %(default)s)")
    l = parser.add_argument_group("llm source")
    l.add_argument("--llm-url", default=os.environ.get("ILLM_LLM_BASE_URL", ""),
                   help="OpenAI-compatible base URL (default $ILLM_LLM_BASE_URL)")
    l.add_argument("--model", default=os.environ.get("ILLM_LLM_MODEL", ""),
                   help="model name (default $ILLM_LLM_MODEL)")
    l.add_argument("--llm-timeout", type=float, default=60.0, help="seconds per LLM request")
    l.add_argument("--store", default="", help="few-shot store (JSON) for the learned prompt")
    o = parser.add_argument_group("output")
    o.add_argument("--tabulate", nargs="+", metavar="DIR", default=None,
                   help="run nothing: rebuild the tables and figures from the runs.csv of earlier "
                        "--out directories (for a (family, N, run, method) in several, the last "
                        "one wins); give the flags those runs were made with")
    o.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    o.add_argument("--out", default="out/eval", help="output directory (default out/eval)")
    o.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    o.add_argument("--quiet", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> EvalConfig:
    """Validate the parsed flags into an :class:`EvalConfig`.

    Raises
    ------
    ConfigError
        Naming the flag and the reason.
    """
    problems = []
    if args.runs < 1:
        problems.append(f"--runs must be >= 1, got {args.runs}")
    if args.jobs < 1:
        problems.append(f"--jobs must be >= 1, got {args.jobs}")
    if args.seed < 0:
        problems.append(f"--seed must be >= 0, got {args.seed}")
    for flag in ("astar_timeout", "py_timeout", "time_limit"):
        v = getattr(args, flag)
        if not (math.isfinite(v) and v > 0):
            problems.append(f"--{flag.replace('_', '-')} must be a positive number of seconds, got {v}")
    if args.top_k < 1:
        problems.append(f"--top-k must be >= 1, got {args.top_k}")
    if args.py_runs < 0:
        problems.append(f"--py-runs must be >= 0, got {args.py_runs}")
    if not (0 < args.give_up <= 1):
        problems.append(f"--give-up must be a fraction in (0, 1], got {args.give_up}")
    if args.astar_runs < 0:
        problems.append(f"--astar-runs must be >= 0, got {args.astar_runs}")
    for flag in ("sim_noise", "sim_outlier", "sim_redundant"):
        v = getattr(args, flag)
        if not (math.isfinite(v) and v >= 0) or (flag != "sim_noise" and v > 1):
            problems.append(f"--{flag.replace('_', '-')} out of range: {v}")
    if args.source == "llm" and not (args.llm_url and args.model):
        problems.append("--source llm needs --llm-url and --model (or ILLM_LLM_BASE_URL / ILLM_LLM_MODEL)")
    if args.scen is not None and not Path(args.scen).is_file():
        problems.append(f"--scen: no such file {args.scen!r}")
    if args.store and args.source != "llm":
        problems.append("--store only applies to --source llm")
    try:
        sizes = _parse_sizes(args.sizes)
    except ConfigError as exc:
        problems.append(str(exc))
        sizes = DEFAULT_SIZES
    try:
        methods = _parse_methods(args.methods)
    except ConfigError as exc:
        problems.append(str(exc))
        methods = METHODS
    if problems:
        raise ConfigError("invalid evaluate options: " + "; ".join(problems))
    families = ("lines", "cross", "bars") if args.family == "all" else (args.family,)
    return EvalConfig(
        families=families, sizes=sizes, runs=args.runs, methods=methods, source=args.source,
        jobs=args.jobs, out=args.out, seed=args.seed, astar_timeout=args.astar_timeout,
        py_timeout=args.py_timeout, py_runs=args.py_runs, astar_runs=args.astar_runs,
        give_up=args.give_up, time_limit=args.time_limit,
        top_k=args.top_k, scen=args.scen,
        simulated=SimulatedParams(noise=args.sim_noise, p_outlier=args.sim_outlier,
                                  p_redundant=args.sim_redundant),
        llm_url=args.llm_url, llm_model=args.model, llm_timeout=args.llm_timeout,
        store=args.store, figures=not args.no_figures, progress=not args.quiet)


# ---------------------------------------------------------------------------
# One problem: every method, measured
# ---------------------------------------------------------------------------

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


def _family_code(family: str) -> int:
    return {"lines": 1, "cross": 2, "bars": 3}.get(family, 9)


@functools.lru_cache(maxsize=4)
def _load_scen(path: str):
    from .maps import load_movingai_map, load_scenarios
    scens = load_scenarios(path)
    if not scens:
        raise InputError(f"{path}: no scenarios")
    base = Path(path).parent
    name = scens[0].map_name
    for cand in (base / name, base / Path(name).name):
        if cand.is_file():
            return load_movingai_map(cand), scens
    raise InputError(f"{path}: its map {name!r} is not next to it (looked in {base})")


def scen_indices(count: int, runs: int) -> List[int]:
    """``runs`` scenario indices spread evenly over a file of ``count`` (all when fewer)."""
    if runs >= count:
        return list(range(count))
    return sorted(set(int(round(v)) for v in np.linspace(0, count - 1, runs)))


def load_problem(task: Task):
    """``(grid, start, goal, reference_optimal or None)`` for a task."""
    if task.cfg.scen:
        grid, scens = _load_scen(task.cfg.scen)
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
        grid.passable_flat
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
    from .search import plan_path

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


_LLM_SOURCE = None


def _llm_source(cfg: EvalConfig):
    """One LLM source per process (a requests session is not for sharing)."""
    global _LLM_SOURCE
    if _LLM_SOURCE is None:
        from .llm_client import LLMClient, LLMConfig
        from .sources import LLMSource
        client = LLMClient(LLMConfig(cfg.llm_url, cfg.llm_model, read_timeout=cfg.llm_timeout,
                                     total_timeout=cfg.llm_timeout * 2))
        examples = []
        if cfg.store:
            from .store import FewShotStore
            examples = FewShotStore(cfg.store).load()
        _LLM_SOURCE = (LLMSource(client), examples)
    return _LLM_SOURCE


def _waypoints(ctx: _Context, opt_path) -> dict:
    """The source's waypoints: raw, valid (all), and for ``llm`` also without the store."""
    from .waypoints import clean_waypoints
    cfg, task = ctx.task.cfg, ctx.task
    out = {"raw": [], "valid": [], "valid_noincl": None, "source_ms": None, "llm_ms": None,
           "error": None}
    if cfg.source == "coarse":
        from .config import PlannerConfig
        from .sources import coarse_factor, coarse_waypoints
        t0 = time.perf_counter()
        # The pooling factor the planner uses for this map.
        out["factor"] = coarse_factor(ctx.grid, PlannerConfig().coarse_extent)
        wps = coarse_waypoints(ctx.grid, ctx.start, ctx.goal, factor=out["factor"])
        out["source_ms"] = (time.perf_counter() - t0) * 1e3
        rep = clean_waypoints(wps, ctx.grid, ctx.start, ctx.goal, snap_radius=0)
        out["raw"], out["valid"] = [tuple(map(int, p)) for p in wps], list(rep.valid)
    elif cfg.source == "simulated":
        rng = np.random.default_rng([task.problem_seed, _family_code(task.family), task.n, 7,
                                     max(task.scen_index, 0)])
        pts = simulated_waypoints(opt_path, ctx.grid.shape, rng, cfg.simulated)
        rep = clean_waypoints(pts, ctx.grid, ctx.start, ctx.goal, snap_radius=3)
        out["raw"], out["valid"] = [tuple(p) for p in pts], list(rep.valid)
    else:
        source, examples = _llm_source(cfg)
        try:
            lw = source.waypoints(ctx.grid, ctx.start, ctx.goal, examples)
            out["raw"], out["valid"] = list(lw.report.raw), list(lw.report.valid)
            out["llm_ms"] = out["source_ms"] = lw.latency_s * 1e3
            if "wo_incl" in task.methods:
                if examples:
                    lw0 = source.waypoints(ctx.grid, ctx.start, ctx.goal, ())
                    out["valid_noincl"] = list(lw0.report.valid)
                    out["llm_ms_noincl"] = lw0.latency_s * 1e3
                else:
                    out["valid_noincl"] = list(out["valid"])
        except LLMError as exc:
            out["error"] = f"LLMError: {exc}"
            if exc.latency_s is not None:
                out["llm_ms"] = out["source_ms"] = exc.latency_s * 1e3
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
    from .grid import Grid
    from .search import plan_path, warmup
    warmup()
    b = np.zeros((12, 12), dtype=bool)
    b[2:10, 6] = True
    g = Grid.from_blocked(b)
    g.passable_flat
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
    from .waypoints import select_waypoints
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
            if cfg.source != "coarse":
                return None, None, None
            from .planner import COARSE_WEIGHT
            return (_compiled(ctx, valid, top_k=cfg.top_k, guidance="chain", reach=wp["factor"],
                              weight=COARSE_WEIGHT), cfg.time_limit, valid)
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
                f"{_clock(el)} elapsed, ~{_clock(eta)} left  {note}")
        if self.tty:
            self.stream.write("\r" + line[:120].ljust(120))
            if self.done == self.total:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _clock(s: float) -> str:
    s = int(s)
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"


def build_tasks(cfg: EvalConfig) -> List[Task]:
    """Every problem of the run in execution order (family, size, run)."""
    tasks = []
    if cfg.scen:
        _, scens = _load_scen(cfg.scen)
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
        return _ordered(rows), examples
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
    return _ordered(rows), examples


def _ordered(rows: List[dict]) -> List[dict]:
    """Rows in (family, size, run, method) order, whatever order the workers finished in."""
    order = {m: i for i, m in enumerate(METHODS)}
    return sorted(rows, key=lambda r: (r["family"], r["n"], r["run"], order[r["method"]]))


# ---------------------------------------------------------------------------
# Aggregation and tables
# ---------------------------------------------------------------------------

def aggregate(rows: Iterable[dict]) -> Dict[Tuple[str, int, str], dict]:
    """Per (family, n, method): counts and mean / std / max of the metrics."""
    groups: Dict[Tuple[str, int, str], List[dict]] = {}
    for r in rows:
        groups.setdefault((r["family"], r["n"], r["method"]), []).append(r)
    out = {}
    for key, rs in groups.items():
        ok = [r for r in rs if r["status"] == "ok"]
        st = {s: sum(1 for r in rs if r["status"] == s)
              for s in ("ok", "timeout", "skipped", "excluded", "fail", "n/a")}
        a = {"runs": len(rs), **{f"n_{k.replace('/', '')}": v for k, v in st.items()},
             "runs_ok": sorted(r["run"] for r in ok)}

        def stat(name, fn=np.mean, src=ok):
            vals = [r[name] for r in src if r.get(name) is not None]
            return float(fn(vals)) if vals else None
        a["pct_mean"] = stat("pct")
        a["pct_std"] = stat("pct", lambda v: np.std(v, ddof=1) if len(v) > 1 else 0.0)
        a["pct_max"] = stat("pct", np.max)
        a["time_mean"] = stat("time_s")
        a["time_median"] = stat("time_s", np.median)
        a["mem_mean"] = stat("mem_bytes")
        a["exp_mean"] = stat("expansions")
        a["wp_used_mean"] = stat("wp_used")
        a["wp_valid_mean"] = stat("wp_valid", src=rs)
        a["source_ms_mean"] = stat("source_ms", src=rs)
        a["llm_ms_mean"] = stat("llm_ms", src=rs)
        # Runs that hit the limit count as the limit: a lower bound of the mean.
        attempted = [r["time_s"] for r in ok] + [r["limit_s"] for r in rs
                                                  if r["status"] == "timeout" and r.get("limit_s")]
        a["time_lb"] = float(np.mean(attempted)) if attempted and st["timeout"] else None
        # The paper's "---": no run of the size finished within the limit.
        a["unfinished"] = st["ok"] == 0 and st["timeout"] + st["skipped"] > 0
        a["partial"] = st["ok"] > 0 and st["timeout"] + st["skipped"] > 0
        out[key] = a
    return out


def _fmt_time(v) -> str:
    if v is None:
        return "---"
    if v >= 100:
        return f"{v:.1f}"
    if v >= 0.01:
        return f"{v:.3f}".rstrip("0").rstrip(".") if v < 1 else f"{v:.2f}"
    return f"{v:.2g}" if v >= 1e-4 else f"{v:.1e}"


def _fmt(v, digits=2) -> str:
    return "---" if v is None else f"{v:.{digits}f}"


def _cell(a: Optional[dict], metric: str) -> str:
    if a is None:
        return "n/a"
    if a["n_na"] == a["runs"]:
        return "n/a"
    if a["n_excluded"] == a["runs"]:
        return "not run"
    if a["unfinished"]:
        return "---"
    if a["n_ok"] == 0:
        return "fail"
    v = a[{"time": "time_mean", "memory": "mem_mean", "pct": "pct_mean", "std": "pct_std",
           "max": "pct_max", "exp": "exp_mean"}[metric]]
    if metric == "time" and a["partial"] and a["time_lb"] is not None:
        # Some runs hit the limit: their mean is at least this.
        return ">= " + _fmt_time(a["time_lb"])
    if metric == "time":
        s = _fmt_time(v)
    elif metric == "memory":
        s = _fmt(None if v is None else v / 1e6, 3 if v is not None and v < 1e6 else 2)
    elif metric == "exp":
        s = "---" if v is None else f"{v:.0f}"
    else:
        s = _fmt(v)
    if a["partial"]:
        s += " (" + ", ".join(t for t in (f"{a['n_timeout']} t/o" if a["n_timeout"] else "",
                                          f"{a['n_skipped']} not run" if a["n_skipped"] else "") if t) + ")"
    if a["n_fail"]:
        s += f" ({a['n_fail']} failed)"
    return s


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def _csv_num(v):
    return "" if v is None else (f"{v:.6g}" if isinstance(v, float) else v)


def _sizes_of(agg, family) -> List[int]:
    return sorted({n for (f, n, _) in agg if f == family})


def speedup(rows, family, n, fast="illm", slow="llm_py", limits=None,
            stat=np.mean) -> Tuple[Optional[float], str]:
    """``stat(time of slow) / stat(time of fast)`` over the problems both ran (stat: mean).

    A run of ``slow`` that hit its time limit counts as the limit, and the
    ratio becomes a lower bound, written ``>= R``.

    Returns
    -------
    (float or None, str)
        The ratio (None when there is no common problem) and its text.
    """
    by: Dict[int, Dict[str, float]] = {}
    for r in rows:
        if r["family"] != family or r["n"] != n or r["method"] not in (fast, slow):
            continue
        lim = r.get("limit_s") or (limits or {}).get(slow)
        if r["status"] == "ok":
            by.setdefault(r["run"], {})[r["method"]] = r["time_s"]
        elif r["status"] == "timeout" and r["method"] == slow and lim:
            by.setdefault(r["run"], {})[slow] = -lim  # negative: a lower bound
    both = [v for v in by.values() if fast in v and slow in v]
    if not both:
        return None, "n/a"
    tf = float(stat([v[fast] for v in both]))
    bound = any(v[slow] < 0 for v in both)
    ratio = float(stat([abs(v[slow]) for v in both])) / tf if tf > 0 else None
    if ratio is None:
        return None, "n/a"
    return ratio, (">= " if bound else "") + _fmt_ratio(ratio)


def _fmt_ratio(r: Optional[float]) -> str:
    if r is None:
        return "n/a"
    return f"{r:,.0f}x" if r >= 100 else f"{r:.1f}x"


def write_outputs(cfg: EvalConfig, rows: List[dict], examples: List[dict], out: Path,
                  wall_s: float) -> dict:
    """Write every table (Markdown + CSV), ``runs.csv``, ``config.json``; return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    agg = aggregate(rows)
    fams = sorted({r["family"] for r in rows}, key=lambda f: (_family_code(f), f))
    src = cfg.source_label()
    limits = {"astar": cfg.astar_timeout, "llm_py": cfg.py_timeout, "wo_opt": cfg.py_timeout}
    py_note = ""
    fewer = [(LABELS[m], cfg.run_count(m)) for m in PY_METHODS
             if m in cfg.methods and cfg.run_count(m) < cfg.runs]
    if fewer:
        py_note = (" " + ", ".join(f"{lab} ran on the first {k}" for lab, k in fewer)
                   + f" of the {cfg.runs} problems per size; speedups compare the same problems.")
    notes = (f"Waypoint source: {src}.\n\n"
             f"{cfg.runs} problems per size (seeds {cfg.seed}..{cfg.seed + cfg.runs - 1}). "
             f"Search time: mean seconds of search (waypoint generation excluded). "
             f"Memory: mean tracemalloc peak (MB = 10^6 bytes) of a separate traced run, the same "
             f"accounting for every method (numpy arrays included). Path length: % of the Opt-A* "
             f"length. Time limits: A* {cfg.astar_timeout:g} s, LLM-A* (py) / w/o Opt-A* "
             f"{cfg.py_timeout:g} s per run (the paper: 10 min); \"---\": no run of the size "
             f"finished in time; \">= t\": some did not, counted as the limit (their other cells "
             f"say how many, \"t/o\", and how many were then not run); once {cfg.give_up:g} of "
             f"a method's runs at a size hit the limit it is not run on larger sizes.{py_note} "
             f"LLM-A* = compiled search, all "
             f"waypoints, whole OPEN re-scored on each target switch; LLM-A* (py) = the same "
             f"algorithm in plain Python with LLM-A*'s data structures.")
    md = [f"# illm-planner evaluate\n\n{notes}\n"]

    # runs.csv: everything measured
    cols = ["family", "n", "run", "seed", "method", "label", "status", "length", "pct", "time_s",
            "mem_bytes", "core_mem_bytes", "expansions", "wp_raw", "wp_valid", "wp_used",
            "wp_reached", "source", "source_ms", "llm_ms", "scen_optimal", "limit_s", "error"]
    _write_csv(out / "runs.csv", cols, [[_csv_num(r.get(c)) for c in cols] for r in rows])

    summary = {"families": {}, "source": src}
    planner_ran = any(r["method"] == "planner" and r["status"] == "ok" for r in rows)
    main_methods = [m for m in MAIN_METHODS if m in cfg.methods and (m != "planner" or planner_ran)]
    for fam in fams:
        sizes = _sizes_of(agg, fam)
        # -- main results (paper's Table main results / cross / bars)
        header = ["N"] + [f"{blk} {LABELS[m]}" for blk in ("Time (s)", "Memory (MB)", "Path (%)")
                          for m in main_methods]
        mrows, crows = [], []
        for n in sizes:
            cells = [str(n)]
            csvr = [n]
            for metric in ("time", "memory", "pct"):
                for m in main_methods:
                    a = agg.get((fam, n, m))
                    cells.append(_cell(a, metric))
                    key = {"time": "time_mean", "memory": "mem_mean", "pct": "pct_mean"}[metric]
                    if a is None or a["unfinished"]:
                        csvr.append("")
                    elif metric == "time" and a["partial"] and a["time_lb"] is not None:
                        csvr.append(">=" + str(_csv_num(a["time_lb"])))
                    else:
                        csvr.append(_csv_num(a[key]))
            mrows.append(cells)
            crows.append(csvr)
        _write_csv(out / f"main_{fam}.csv", header, crows)
        title = f"## Main results: {fam}"
        tbl = _md_table(header, mrows)
        (out / f"main_{fam}.md").write_text(f"{title}\n\n{notes}\n\n{tbl}\n")
        md.append(f"{title}\n\nWaypoint source: {src}.\n\n{tbl}\n")

        # -- details: expansions, failures, waypoints, source time
        dh = ["N", "method", "ok", "timeout", "skipped", "not run", "failed", "expansions",
              "path max (%)",
              "waypoints valid", "waypoints used", "source ms", "LLM ms"]
        drows = []
        for n in sizes:
            for m in cfg.methods:
                a = agg.get((fam, n, m))
                if a is None:
                    continue
                drows.append([n, LABELS[m], a["n_ok"], a["n_timeout"], a["n_skipped"],
                              a["n_excluded"] + a["n_na"], a["n_fail"],
                              _fmt(a["exp_mean"], 0), _fmt(a["pct_max"]), _fmt(a["wp_valid_mean"], 1),
                              _fmt(a["wp_used_mean"], 1), _fmt(a["source_ms_mean"], 2),
                              _fmt(a["llm_ms_mean"], 1)])
        _write_csv(out / f"details_{fam}.csv", dh, drows)
        (out / f"details_{fam}.md").write_text(f"## Details: {fam}\n\nWaypoint source: {src}.\n\n"
                                               + _md_table(dh, drows) + "\n")

        # -- robustness: path length std (and mean, max)
        rmethods = [m for m in ("illm", "llm_py", "llm") if m in cfg.methods]
        rh = ["Method"] + [str(n) for n in sizes]
        rrows = [[LABELS[m]] + [_cell(agg.get((fam, n, m)), "std") for n in sizes] for m in rmethods]
        rrows += [[LABELS[m] + " max"] + [_cell(agg.get((fam, n, m)), "max") for n in sizes]
                  for m in rmethods]
        _write_csv(out / f"robustness_{fam}.csv", rh, rrows)
        t = (f"## Path length std (%), {fam} (sample std over runs; 'max' rows: worst run)\n\n"
             f"Waypoint source: {src}.\n\n" + _md_table(rh, rrows) + "\n")
        (out / f"robustness_{fam}.md").write_text(t)
        md.append(t)

        # -- ablation (paper's Table ablation)
        ah = ["Metric", "Method"] + [str(n) for n in sizes]
        arows = []
        for metric, name in (("pct", "Path Length (%)"), ("time", "Search Time (s)"),
                             ("memory", "Memory (MB)")):
            for m in ABLATION_METHODS:
                lab = ABLATION_LABELS[m]
                if m not in cfg.methods:
                    arows.append([name, lab] + ["not run"] * len(sizes))
                    continue
                arows.append([name, lab] + [_cell(agg.get((fam, n, m)), metric) for n in sizes])
        _write_csv(out / f"ablation_{fam}.csv", ah, arows)
        incl_note = ("" if cfg.source == "llm" else
                     " w/o IncL (the LLM without the few-shot store) is not applicable to a "
                     "non-LLM source (n/a).")
        t = (f"## Ablation: {fam}\n\nWaypoint source: {src}.{incl_note} w/o LLM = Opt-A*; "
             f"w/o WDS = all waypoints with the top-k update; w/o Opt-A* = the selected "
             f"waypoints with LLM-A*'s plain-Python search.\n\n" + _md_table(ah, arows) + "\n")
        (out / f"ablation_{fam}.md").write_text(t)
        md.append(t)

        # -- summary numbers
        fsum = {}
        for n in sizes:
            a = agg.get((fam, n, "illm"))
            if a is None or not a["n_ok"]:
                continue
            entry = {"illm_time_s": a["time_mean"], "illm_pct": a["pct_mean"],
                     "source_ms": a["source_ms_mean"]}
            p = agg.get((fam, n, "planner"))
            if p is not None and p["n_ok"]:
                entry["planner_time_s"], entry["planner_pct"] = p["time_mean"], p["pct_mean"]
                entry["planner_vs_llm_py"], entry["planner_vs_llm_py_text"] = speedup(
                    rows, fam, n, "planner", "llm_py", limits)
            for other in ("llm_py", "llm", "astar", "opt"):
                r, text = speedup(rows, fam, n, "illm", other, limits)
                entry[f"vs_{other}"] = r
                entry[f"vs_{other}_text"] = text
                entry[f"vs_{other}_bound"] = text.startswith(">=")
                entry[f"vs_{other}_median"], entry[f"vs_{other}_median_text"] = speedup(
                    rows, fam, n, "illm", other, limits, stat=np.median)
            fsum[n] = entry
        summary["families"][fam] = fsum
        sh = ["N", "iLLM-A* time (s)", "iLLM-A* path (%)", "vs LLM-A* (py)", "vs LLM-A* (compiled)",
              "vs A*", "vs Opt-A*", "waypoint source (ms)", "vs LLM-A* (py), medians",
              "vs A*, medians"]
        srows = [[n, _fmt_time(e["illm_time_s"]), _fmt(e["illm_pct"]), e["vs_llm_py_text"],
                  e["vs_llm_text"], e["vs_astar_text"], e["vs_opt_text"], _fmt(e["source_ms"], 2),
                  e["vs_llm_py_median_text"], e["vs_astar_median_text"]]
                 for n, e in fsum.items()]
        if planner_ran:
            sh += ["planner time (s)", "planner path (%)", "planner vs LLM-A* (py)"]
            for row, e in zip(srows, fsum.values()):
                row += [_fmt_time(e.get("planner_time_s")), _fmt(e.get("planner_pct")),
                        e.get("planner_vs_llm_py_text", "n/a")]
        _write_csv(out / f"speedup_{fam}.csv", sh, srows)
        t = (f"## Speedup of iLLM-A* (ratio of mean search times), {fam}\n\nWaypoint source: {src}. "
             f"Over the problems both methods ran; '>= R': some runs of the slower method hit "
             f"its time limit and count as the limit. n/a: the slower method did not run "
             f"at this size (it hit its limit on a smaller one). Search times exclude the "
             f"waypoint source; its mean time is a column of its own. The 'medians' columns "
             f"divide median times instead (less sensitive to a few slow runs).\n\n"
             + _md_table(sh, srows) + "\n")
        (out / f"speedup_{fam}.md").write_text(t)
        md.append(t)

        # -- side by side with the paper
        if fam in _PAPER_TEXT:
            paper = paper_table(fam)
            ph = ["N", "metric"] + [f"{m} paper" for m in _PAPER_METHODS] + \
                 ["A* ours", "Opt-A* ours", "LLM-A* (py) ours", "LLM-A* ours", "iLLM-A* ours"]
            prow = []
            for n in sizes:
                for metric in ("time", "memory", "pct"):
                    pv = paper.get(n, {}).get(metric)
                    pcells = [("---" if pv[m] is None else f"{pv[m]:g}") if pv else ""
                              for m in _PAPER_METHODS]
                    ours = [_cell(agg.get((fam, n, m)), metric)
                            for m in ("astar", "opt", "llm_py", "llm", "illm")]
                    prow.append([n, metric] + pcells + ours)
            _write_csv(out / f"paper_vs_ours_{fam}.csv", ph, prow)
            t = (f"## Paper vs ours: {fam}\n\nPaper: Python on a Xeon Silver 4216, Qwen2.5-32B "
                 f"waypoints, 10 min limit. Ours: this machine, waypoint source: {src}; "
                 f"time in s, memory in MB, path in %.\n\n" + _md_table(ph, prow) + "\n")
            (out / f"paper_vs_ours_{fam}.md").write_text(t)
            md.append(t)

    # -- waypoint-selection study (paper's Table waypoint selection + appendix scores)
    sel = [m for m in SELECTION_METHODS if m in cfg.methods]
    scales = sorted({(f, n) for (f, n, m) in agg if m in sel})
    score_t: Dict[str, List[float]] = {m: [] for m in sel}
    score_m: Dict[str, List[float]] = {m: [] for m in sel}
    pct_all: Dict[str, List[float]] = {m: [] for m in sel}
    for (f, n) in scales:
        for metric, store in (("time_mean", score_t), ("mem_mean", score_m)):
            vals = {m: agg[(f, n, m)][metric] for m in sel
                    if (f, n, m) in agg and agg[(f, n, m)][metric] is not None}
            if not vals:
                continue
            hi, lo = max(vals.values()), min(vals.values())
            for m, v in vals.items():
                store[m].append((hi - v) / (hi - lo) if hi > lo else 1.0)
    for r in rows:
        if r["method"] in sel and r["status"] == "ok":
            pct_all[r["method"]].append(r["pct"])
    selh = ["Metric", "Method", "1", "2", "3", "4"]
    selrows = []
    for metric, data, fmt in (("Memory Score", score_m, lambda v: f"{np.mean(v):.3f}"),
                              ("Time Score", score_t, lambda v: f"{np.mean(v):.3f}"),
                              ("Path Length (%)", pct_all, lambda v: f"{np.mean(v):.2f}")):
        for s in SELECTION_STRATEGIES:
            cells = []
            for c in SELECTION_COUNTS:
                m = f"sel_{s}_{c}"
                cells.append(fmt(data[m]) if m in data and data[m] else "not run")
            selrows.append([metric, s.capitalize()] + cells)
    _write_csv(out / "selection.csv", selh, selrows)
    scale_txt = ", ".join(f"{f} N={n}" for f, n in scales) or "none"
    t = (f"## Waypoint selection (1-4 waypoints)\n\nWaypoint source: {src}. Scores per map scale: "
         f"(max - x) / (max - min) over the 16 strategy-count pairs of the scale's mean search time "
         f"or memory, averaged over the scales ({scale_txt}); path length: mean % of optimal over "
         f"all runs and scales. All selections use the top-k update. When a source gives no more "
         f"waypoints than the count, every strategy keeps them all.\n\n"
         + _md_table(selh, selrows) + "\n")
    (out / "selection.md").write_text(t)
    md.append(t)

    summary["wall_s"] = wall_s
    (out / "summary.md").write_text("\n".join(md))
    conf = dataclasses.asdict(cfg)
    conf["simulated"] = dataclasses.asdict(cfg.simulated)
    conf["source_label"] = src
    conf["wall_s"] = wall_s
    conf["llm_url"] = "(set)" if cfg.llm_url else ""
    (out / "config.json").write_text(json.dumps(conf, indent=2) + "\n")
    (out / "examples.json").write_text(json.dumps(examples) + "\n")
    summary["agg"] = agg
    return summary


def print_summary(cfg: EvalConfig, summary: dict, out: Path, stream=None) -> None:
    """The short stdout summary: iLLM-A* time, path and speedups per size."""
    stream = stream or sys.stdout
    print(f"waypoint source: {summary['source']}", file=stream)
    for fam, per in summary["families"].items():
        print(f"{fam}: iLLM-A* speedup (ratio of mean search times)", file=stream)
        for n, e in per.items():
            line = (f"  N={n:<5d} iLLM-A* {_fmt_time(e['illm_time_s'])} s, path {_fmt(e['illm_pct'])} % | "
                    f"vs LLM-A* (py) {e['vs_llm_py_text']}, vs LLM-A* (compiled) {e['vs_llm_text']}, "
                    f"vs A* {e['vs_astar_text']}, vs Opt-A* {e['vs_opt_text']}")
            if "planner_time_s" in e:
                line += (f" | planner {_fmt_time(e['planner_time_s'])} s, path "
                         f"{_fmt(e['planner_pct'])} %, vs LLM-A* (py) {e['planner_vs_llm_py_text']}")
            print(line, file=stream)
    took = f"{_clock(summary['wall_s'])} wall time" if summary["wall_s"] else "from saved runs"
    print(f"tables and figures in {out} ({took})", file=stream)


def evaluate(cfg: EvalConfig) -> dict:
    """Run the evaluation ``cfg`` describes and write every output file."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    tasks = build_tasks(cfg)
    rows, examples = execute(cfg, tasks)
    wall = time.monotonic() - t0
    summary = write_outputs(cfg, rows, examples, out, wall)
    if cfg.figures:
        from . import plots
        summary["figures"] = plots.write_figures(cfg, rows, examples, out)
    return summary


_INT_COLS = ("n", "run", "seed", "mem_bytes", "core_mem_bytes", "expansions", "wp_raw", "wp_valid",
             "wp_used", "wp_reached")
_FLOAT_COLS = ("length", "pct", "time_s", "source_ms", "llm_ms", "scen_optimal", "limit_s")


def load_runs(dirs: Sequence[str]) -> Tuple[List[dict], List[dict]]:
    """Rows of the ``runs.csv`` (and examples) of earlier output directories, merged.

    Raises
    ------
    InputError
        A directory has no readable ``runs.csv``.
    """
    merged: Dict[Tuple, dict] = {}
    examples: Dict[Tuple, dict] = {}
    for d in dirs:
        path = Path(d) / "runs.csv"
        try:
            with open(path, newline="") as f:
                for r in csv.DictReader(f):
                    row = {k: (v if v != "" else None) for k, v in r.items()}
                    for c in _INT_COLS:
                        if row.get(c) is not None:
                            row[c] = int(float(row[c]))
                    for c in _FLOAT_COLS:
                        if row.get(c) is not None:
                            row[c] = float(row[c])
                    if row.get("method") not in LABELS:
                        raise InputError(f"{path}: unknown method {row.get('method')!r}")
                    merged[(row["family"], row["n"], row["run"], row["method"])] = row
        except OSError as exc:
            raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
        except (KeyError, ValueError) as exc:
            raise InputError(f"{path}: not a runs.csv written by evaluate ({exc})") from None
        try:
            for ex in json.loads((Path(d) / "examples.json").read_text()):
                examples[(ex["family"], ex["n"])] = ex
        except (OSError, ValueError, KeyError):
            pass
    return _ordered(list(merged.values())), list(examples.values())


def tabulate(cfg: EvalConfig, dirs: Sequence[str]) -> dict:
    """Rebuild every output of ``cfg.out`` from the runs saved in ``dirs``."""
    rows, examples = load_runs(dirs)
    if not rows:
        raise InputError(f"no runs in {', '.join(dirs)}")
    present = {r["method"] for r in rows}
    cfg = dataclasses.replace(cfg, methods=tuple(m for m in METHODS if m in present),
                              runs=max(r["run"] for r in rows) + 1)
    out = Path(cfg.out)
    summary = write_outputs(cfg, rows, examples, out, 0.0)
    if cfg.figures:
        from . import plots
        summary["figures"] = plots.write_figures(cfg, rows, examples, out)
    return summary


def run(args: argparse.Namespace) -> int:
    """Entry point of ``illm-planner evaluate``; returns the exit code."""
    try:
        cfg = config_from_args(args)
    except ConfigError as exc:
        print(f"illm-planner evaluate: {exc}", file=sys.stderr)
        return 2
    try:
        summary = tabulate(cfg, args.tabulate) if getattr(args, "tabulate", None) else evaluate(cfg)
    except (InputError, PlanningError) as exc:
        print(f"illm-planner evaluate: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("illm-planner evaluate: interrupted", file=sys.stderr)
        return 130
    print_summary(cfg, summary, Path(cfg.out))
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``evaluate`` as a stand-alone program (``python -m illm_planner.evaluate``)."""
    parser = argparse.ArgumentParser(prog="illm-planner evaluate", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
