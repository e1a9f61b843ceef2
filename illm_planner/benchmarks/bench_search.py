"""``illm-planner bench-search``: speed and memory of the plain Opt-A* search core.

Figures, not tests: the numbers depend on the machine and its load. Two
workloads:

* the paper's random-line maps (``3 (N/50)^2`` one-cell-wide lines of
  length 10..50, random orientation; start and goal near opposite corners;
  :func:`illm_planner.evaluation.generate.make_problem` ``("lines", N, seed)``), for
  each ``N`` in ``--sizes`` and ``--seeds`` maps per size;
* any MovingAI ``--scen`` file given (its map is found next to it), checked
  against the optimal lengths the file lists.

On the random-line maps every method runs in this process on the same map:
``plan_path`` with ``algorithm="astar"`` (the default) and ``"jps"``; the
plain-Python :func:`illm_planner.evaluation.baseline.heapq_astar` with the same motion
model (for ``N <= --baseline-max-n``); and python-tcod's ``Pathfinder``
when ``import tcod`` works. tcod's ``SimpleGraph`` and its older ``AStar``
always allow corner cutting (even between two diagonal walls), so the
comparison uses a ``CustomGraph`` whose diagonal edges carry a per-node
condition "both orthogonal neighbours free": the same motion model, with
integer edge costs 10000 / 14142.

Timing rules: the JIT kernels are compiled (or loaded) before anything is
timed; ``plan_path`` is timed by its own ``search_time`` (validation
excluded); tcod is timed from ``Pathfinder(graph)`` to ``path_to`` (the
graph is built once per map, untimed); the baseline is timed around the
call. Each figure is the median of ``--repeat`` runs per map, then the
median over the maps of a size.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from ..core import search
from ..core.errors import PlanningError
from ..core.grid import Grid
from ..core.maps import check_scenarios, load_movingai_map, load_scenarios
from ..evaluation.baseline import heapq_astar
from ..evaluation.generate import MIN_SIZE, make_problem
from .tcod_reference import TCOD_CARDINAL, TCOD_DIAGONAL, tcod_graph
from .tcod_reference import import_tcod as _import_tcod
from .tcod_reference import median as _median
from .tcod_reference import tcod_query as _tcod_query

__all__ = ["add_arguments", "run", "bench_size", "bench_scen", "TARGETS", "PAPER_SECONDS_450"]

#: The paper's Python Opt-A* at N = 450, for scale.
PAPER_SECONDS_450 = 9.0

#: Issue targets for plain mode on the project's 2-core machine.
TARGETS = {
    "ms_450": 10.0,
    "ms_1000": 15.0,
    "ms_4000": 1000.0,
    "bytes_per_cell": 24.0,
    "speedup_vs_heapq": 25.0,
    "speedup_vs_tcod": 2.5,
}

ALGORITHMS = ("astar", "jps")
#: MovingAI optimal lengths are given to 8 decimals; anything worse is a wrong answer.
SCEN_TOLERANCE = 1e-4
#: Length agreement between methods on the generated maps (tcod's integer costs
#: can pick a different path whose true length differs by ~1e-5 relative).
LENGTH_TOLERANCE = 1e-6


def _valid_path(blocked: np.ndarray, path: np.ndarray, start, goal) -> bool:
    """Connected 8-neighbour steps, start to goal, no blocked cell, no corner cutting."""
    p = np.asarray(path, dtype=np.int64)
    if len(p) == 0 or tuple(p[0]) != tuple(start) or tuple(p[-1]) != tuple(goal):
        return False
    if blocked[p[:, 1], p[:, 0]].any():
        return False
    d = np.diff(p, axis=0)
    if len(d) and not (np.abs(d).max(axis=1) == 1).all():
        return False
    diag = (d[:, 0] != 0) & (d[:, 1] != 0)
    a, dd = p[:-1][diag], d[diag]
    return not (blocked[a[:, 1], a[:, 0] + dd[:, 0]].any() or blocked[a[:, 1] + dd[:, 1], a[:, 0]].any())


# -- measurements --------------------------------------------------------------------

def _warm_up() -> None:
    """Compile (or load from cache) every kernel used below, outside all timings."""
    search.warmup()
    tiny = Grid.from_blocked(np.zeros((8, 8), dtype=bool))
    for alg in ALGORITHMS:
        search.plan_path(tiny, (0, 0), (7, 5), algorithm=alg)


def _time_search(grid, start, goal, algorithm, repeat):
    runs, res = [], None
    for _ in range(repeat):
        res = search.plan_path(grid, start, goal, algorithm=algorithm)
        runs.append(res.search_time * 1e3)
    return {
        "ms": _median(runs),
        "runs_ms": runs,
        "expansions": res.expansions,
        "peak_open": res.peak_open,
        "memory_bytes": res.memory_bytes,
        "bytes_per_cell": res.memory_bytes / (grid.width * grid.height),
        "length": res.length,
        "ns_per_expansion": _median(runs) * 1e6 / max(1, res.expansions),
    }


def bench_map(blocked, start, goal, *, repeat=5, algorithms=ALGORITHMS, baseline=True,
              baseline_repeat=1, tcod_path=None) -> Dict[str, dict]:
    """All methods on one map; returns ``{method: figures}``."""
    grid = Grid.from_blocked(blocked)
    out = {}
    for alg in algorithms:
        out[alg] = _time_search(grid, start, goal, alg, repeat)
    if baseline:
        runs = []
        for _ in range(baseline_repeat):
            t0 = time.perf_counter()
            path, length, expansions = heapq_astar(blocked, start, goal)
            runs.append((time.perf_counter() - t0) * 1e3)
        out["heapq"] = {"ms": _median(runs), "runs_ms": runs, "expansions": expansions,
                        "length": length, "ns_per_expansion": _median(runs) * 1e6 / max(1, expansions)}
    if tcod_path is not None:
        graph = tcod_graph(tcod_path, blocked)
        runs, path = [], None
        for _ in range(repeat):
            sec, path = _tcod_query(tcod_path, graph, start, goal)
            runs.append(sec * 1e3)
        out["tcod"] = {"ms": _median(runs), "runs_ms": runs, "length": search.path_length(path),
                       "valid": _valid_path(np.asarray(blocked, dtype=bool), path, start, goal)}
    return out


def bench_size(n: int, *, seeds=3, repeat=5, algorithms=ALGORITHMS, baseline=True,
               baseline_repeat=1, tcod_path=None) -> dict:
    """Every method on ``seeds`` random-line maps of size ``n``; per-map and summary figures."""
    maps = []
    for seed in range(seeds):
        prob = make_problem("lines", n, seed)
        methods = bench_map(prob.blocked, prob.start, prob.goal, repeat=repeat, algorithms=algorithms,
                            baseline=baseline, baseline_repeat=baseline_repeat, tcod_path=tcod_path)
        maps.append({"seed": seed, "start": list(prob.start), "goal": list(prob.goal),
                     "methods": methods})
    ref_alg = algorithms[0]
    summary = {}
    for method in maps[0]["methods"]:
        rows = [m["methods"][method] for m in maps]
        s = {"ms": _median([r["ms"] for r in rows]),
             "length_mean": float(np.mean([r["length"] for r in rows])),
             # Disagreement with the optimal (plan_path) length on the same map.
             "max_length_error": max(abs(r["length"] - m["methods"][ref_alg]["length"])
                                     for r, m in zip(rows, maps))}
        if "expansions" in rows[0]:
            s["expansions"] = int(_median([r["expansions"] for r in rows]))
            s["ns_per_expansion"] = _median([r["ns_per_expansion"] for r in rows])
        if "bytes_per_cell" in rows[0]:
            s["bytes_per_cell"] = max(r["bytes_per_cell"] for r in rows)
        if "valid" in rows[0]:
            s["valid"] = all(r["valid"] for r in rows)
        summary[method] = s
    ours = summary[ref_alg]["ms"]
    for s in summary.values():
        s["time_vs_" + ref_alg] = s["ms"] / ours if ours else None
    return {"n": n, "cells": n * n, "seeds": seeds, "repeat": repeat, "reference": ref_alg,
            "maps": maps, "summary": summary}


def _scen_map_path(scen_path: Path, map_name: str) -> Path:
    p = scen_path.parent / map_name
    if p.is_file():
        return p
    p2 = scen_path.parent / Path(map_name).name
    if p2.is_file():
        return p2
    raise FileNotFoundError(f"{scen_path}: map {map_name!r} named by the scenarios is not next to it "
                            f"(looked for {p})")


def bench_scen(path, *, limit=0, algorithms=ALGORITHMS, tcod_path=None) -> dict:
    """One run of every (or the first ``limit``) scenario of a MovingAI ``.scen`` file."""
    scen_path = Path(path)
    scens = load_scenarios(scen_path)
    if limit > 0:
        scens = scens[:limit]
    if not scens:
        raise ValueError(f"{scen_path}: no scenarios")
    by_map: Dict[str, list] = {}
    for sc in scens:
        by_map.setdefault(sc.map_name, []).append(sc)
    results = {alg: {"ms": [], "expansions": [], "err": [], "failed": 0} for alg in algorithms}
    if tcod_path is not None:
        results["tcod"] = {"ms": [], "err": [], "invalid": 0, "failed": 0}
    map_files = []
    for map_name, group in by_map.items():
        map_file = _scen_map_path(scen_path, map_name)
        map_files.append(str(map_file))
        grid = load_movingai_map(map_file)
        check_scenarios(group, grid, scen_path)
        graph = tcod_graph(tcod_path, grid.blocked) if tcod_path is not None else None
        for sc in group:
            for alg in algorithms:
                r = results[alg]
                try:
                    res = search.plan_path(grid, sc.start, sc.goal, algorithm=alg)
                except PlanningError:
                    r["failed"] += 1
                    continue
                r["ms"].append(res.search_time * 1e3)
                r["expansions"].append(res.expansions)
                r["err"].append(abs(res.length - sc.optimal))
            if graph is not None:
                r = results["tcod"]
                sec, p = _tcod_query(tcod_path, graph, sc.start, sc.goal)
                if len(p) == 0 or tuple(p[0]) != tuple(sc.start):
                    # tcod answers an unreachable goal with a path of the goal alone.
                    r["failed"] += 1
                    continue
                r["ms"].append(sec * 1e3)
                r["err"].append(abs(search.path_length(p) - sc.optimal))
                r["invalid"] += not _valid_path(grid.blocked, p, sc.start, sc.goal)
    out = {"scen": str(scen_path), "maps": map_files, "problems": len(scens), "methods": {}}
    for method, r in results.items():
        m = {"mean_ms": float(np.mean(r["ms"])) if r["ms"] else None,
             "total_ms": float(np.sum(r["ms"])),
             "max_length_error": max(r["err"]) if r["err"] else None,
             "failed": r["failed"]}
        if "expansions" in r:
            m["mean_expansions"] = float(np.mean(r["expansions"])) if r["expansions"] else None
        if "invalid" in r:
            m["invalid"] = r["invalid"]
        out["methods"][method] = m
    return out


# -- reporting ---------------------------------------------------------------------

LABELS = {
    "astar": "opt-a* astar (default)",
    "jps": "opt-a* jps",
    "heapq": "heapq A* (plain Python)",
    "tcod": "tcod Pathfinder (no cut)",
}


def _fmt(v, spec, width):
    return f"{'-':>{width}}" if v is None else f"{format(v, spec):>{width}}"


def _size_table(r: dict) -> List[str]:
    ref = r["reference"]
    lines = [f"N = {r['n']}  ({r['cells']:,} cells; {r['seeds']} maps, seeds 0..{r['seeds'] - 1}; "
             f"median of {r['repeat']} runs per map, then over maps)",
             f"  {'method':<26}{'ms':>10}{'expansions':>12}{'ns/exp':>9}{'B/cell':>8}"
             f"{'length':>11}{'|dlen|':>9}{'time/' + ref:>12}"]
    for method, s in r["summary"].items():
        ratio = s.get("time_vs_" + ref)
        lines.append(
            f"  {LABELS.get(method, method):<26}{_fmt(s['ms'], '.2f', 10)}"
            f"{_fmt(s.get('expansions'), ',d', 12)}{_fmt(s.get('ns_per_expansion'), '.1f', 9)}"
            f"{_fmt(s.get('bytes_per_cell'), '.1f', 8)}{_fmt(s['length_mean'], '.3f', 11)}"
            f"{_fmt(s['max_length_error'], '.1e', 9)}{_fmt(ratio, '.2f', 11)}x")
        if method == "tcod" and not s.get("valid", True):
            lines.append("    ! tcod returned a path that cuts a corner or is not connected")
    summ = r["summary"]
    parts = []
    for method in ("heapq", "tcod"):
        if method in summ and summ[ref]["ms"]:
            ratio = summ[method]["ms"] / summ[ref]["ms"]
            parts.append(f"{ratio:.1f}x faster than {LABELS[method]}" if ratio >= 1
                         else f"{1 / ratio:.1f}x slower than {LABELS[method]}")
    if parts:
        lines.append(f"  -> opt-a* {ref} is " + ", ".join(parts))
    return lines


def _scen_table(r: dict) -> List[str]:
    lines = [f"MovingAI {r['scen']}  ({r['problems']} problems, one run each; map {', '.join(r['maps'])})",
             f"  {'method':<26}{'mean ms':>10}{'total ms':>11}{'mean exp':>11}{'max|len-opt|':>14}"
             f"{'failed':>8}"]
    for method, m in r["methods"].items():
        lines.append(f"  {LABELS.get(method, method):<26}{_fmt(m['mean_ms'], '.3f', 10)}"
                     f"{_fmt(m['total_ms'], '.1f', 11)}{_fmt(m.get('mean_expansions'), '.0f', 11)}"
                     f"{_fmt(m['max_length_error'], '.1e', 14)}{m['failed']:>8}")
        if m.get("invalid"):
            lines.append(f"    ! {m['invalid']} tcod path(s) cut a corner")
    return lines


def evaluate_targets(sizes: List[dict]) -> List[dict]:
    """Each issue target with the measured value (None when not measured) and pass/miss."""
    by_n = {r["n"]: r for r in sizes}
    out = []

    def add(name, limit, value, unit, better="low"):
        ok = None if value is None else (value <= limit if better == "low" else value >= limit)
        out.append({"target": name, "limit": limit, "value": value, "unit": unit, "ok": ok})

    for n, key in ((450, "ms_450"), (1000, "ms_1000"), (4000, "ms_4000")):
        r = by_n.get(n)
        add(f"N={n} search <= {TARGETS[key]:g} ms", TARGETS[key],
            r["summary"][r["reference"]]["ms"] if r else None, "ms")
    # Small maps are dominated by fixed minimum allocations: judge memory at paper sizes.
    bpc = [r["summary"][r["reference"]].get("bytes_per_cell") for r in sizes if r["n"] >= 450]
    add(f"peak search memory <= {TARGETS['bytes_per_cell']:g} B/cell (N >= 450)",
        TARGETS["bytes_per_cell"], max(bpc) if bpc else None, "B/cell")
    for method, key in (("heapq", "speedup_vs_heapq"), ("tcod", "speedup_vs_tcod")):
        ratios = [r["summary"][method]["ms"] / r["summary"][r["reference"]]["ms"]
                  for r in sizes if method in r["summary"]]
        add(f">= {TARGETS[key]:g}x {LABELS[method]} (worst size)", TARGETS[key],
            min(ratios) if ratios else None, "x", better="high")
    return out


def _targets_lines(targets: List[dict], sizes: List[dict]) -> List[str]:
    lines = ["Targets (plain mode, default algorithm, this machine):"]
    for t in targets:
        verdict = "not measured" if t["ok"] is None else ("PASS" if t["ok"] else "MISS")
        val = "-" if t["value"] is None else f"{t['value']:.2f} {t['unit']}"
        lines.append(f"  {t['target']:<46}{val:>16}  {verdict}")
    r450 = next((r for r in sizes if r["n"] == 450), None)
    scale = f"For scale: the paper's Python Opt-A* takes {PAPER_SECONDS_450:g} s at N=450"
    if r450:
        ms = r450["summary"][r450["reference"]]["ms"]
        scale += f"; this one takes {ms:.2f} ms there ({PAPER_SECONDS_450 * 1e3 / ms:,.0f}x less)."
    lines.append(scale)
    return lines


# -- command line --------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``illm-planner bench-search``."""
    parser.add_argument("--sizes", type=int, nargs="*", default=[450, 1000, 2000, 4000], metavar="N",
                        help="random-line map edge lengths (default: 450 1000 2000 4000; "
                             "'--sizes' alone: none, for --scen only)")
    parser.add_argument("--seeds", type=int, default=3, metavar="K",
                        help="maps per size, seeds 0..K-1 (default 3)")
    parser.add_argument("--repeat", type=int, default=5, metavar="R",
                        help="timed runs per map and method; the median is reported (default 5)")
    parser.add_argument("--algorithms", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS),
                        help="plan_path algorithms to time; the first is the reference (default: astar jps)")
    parser.add_argument("--baseline-max-n", type=int, default=1000, metavar="N",
                        help="run the plain-Python heapq A* only up to this size (default 1000; 0: never)")
    parser.add_argument("--baseline-repeat", type=int, default=1, metavar="R",
                        help="runs of the slow plain-Python baseline per map (default 1)")
    parser.add_argument("--no-tcod", action="store_true", help="skip python-tcod even if installed")
    parser.add_argument("--scen", action="append", default=[], metavar="FILE",
                        help="MovingAI .scen file (repeatable); its map must sit next to it")
    parser.add_argument("--limit", type=int, default=0, metavar="K",
                        help="use only the first K problems of each --scen file (default: all)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.add_argument("--cost-weight", type=float, default=0.0, metavar="W",
                        help="also time the weighted search with cost_weight W on the same maps with a soft "
                             "inflation layer, against W = 0 and tcod with the same costs (default 0: off)")
    parser.add_argument("--smooth", action="store_true",
                        help="also measure smoothing: taut length vs optimal and the time it adds, on the "
                             "line maps and every --scen file")
    parser.add_argument("--plain", action=argparse.BooleanOptionalAction, default=True,
                        help="the plain-search tables (default on; --no-plain with --cost-weight/--smooth "
                             "runs only those)")


def _check_args(args) -> List[str]:
    problems = []
    sizes = args.sizes or []
    if any(n < MIN_SIZE for n in sizes):
        problems.append(f"--sizes: every size must be >= {MIN_SIZE}, got {sizes}")
    for name, low in (("seeds", 1), ("repeat", 1), ("baseline_repeat", 1), ("limit", 0),
                      ("baseline_max_n", 0)):
        v = getattr(args, name)
        if v < low:
            problems.append(f"--{name.replace('_', '-')} must be >= {low}, got {v}")
    for f in args.scen:
        if not Path(f).is_file():
            problems.append(f"--scen {f}: no such file")
    if not sizes and not args.scen:
        problems.append("nothing to do: give --sizes and/or --scen")
    if not (args.cost_weight >= 0 and args.cost_weight < float("inf")):
        problems.append(f"--cost-weight must be a finite number >= 0, got {args.cost_weight}")
    return problems


def run(args) -> int:
    """Run the benchmark; print tables (or JSON); exit code 0, 1 on a wrong answer, 2 on bad input."""
    problems = _check_args(args)
    if problems:
        for p in problems:
            print(f"bench-search: {p}", file=sys.stderr)
        return 2
    out = sys.stdout
    tcod_path = None if args.no_tcod else _import_tcod()
    algorithms = tuple(dict.fromkeys(args.algorithms))
    header = [
        "bench-search: plain Opt-A* (illm_planner.core.search.plan_path), 8-connected, costs 1 / sqrt(2), "
        "no corner cutting",
        f"machine: {os.cpu_count()} CPUs, Python {platform.python_version()}, numpy {np.__version__}, "
        f"numba {_version('numba')}; JIT warm-up excluded from every timing",
    ]
    if args.sizes:
        header.append("maps: paper random lines, 3*(N/50)^2 one-cell lines of length 10..50, start/goal "
                      "near opposite corners (generate.make_problem('lines', N, seed))")
    if tcod_path is None:
        header.append("tcod: not available (" + ("--no-tcod" if args.no_tcod else "import tcod failed")
                      + "); no tcod comparison")
    else:
        header.append(f"tcod {_version('tcod')}: SimpleGraph and AStar cannot forbid corner cutting (they cut "
                      "corners, even between two diagonal walls), so the comparison uses a CustomGraph with a "
                      f"per-node condition on each diagonal edge: same motion model, integer costs "
                      f"{TCOD_CARDINAL}/{TCOD_DIAGONAL}; timed from Pathfinder() to path_to()")
    if not args.json:
        print("\n".join(header), file=out, flush=True)
    _warm_up()
    sizes = []
    for n in (args.sizes or []) if args.plain else []:
        r = bench_size(n, seeds=args.seeds, repeat=args.repeat, algorithms=algorithms,
                       baseline=n <= args.baseline_max_n, baseline_repeat=args.baseline_repeat,
                       tcod_path=tcod_path)
        sizes.append(r)
        if not args.json:
            print("", *_size_table(r), sep="\n", file=out, flush=True)
    extra = _cost_and_smooth_figures(args, tcod_path, out)
    scens = []
    for f in args.scen if args.plain else []:
        try:
            r = bench_scen(f, limit=args.limit, algorithms=algorithms, tcod_path=tcod_path)
        except (PlanningError, ValueError, OSError) as exc:
            print(f"bench-search: --scen {f}: {exc}", file=sys.stderr)
            return 2
        scens.append(r)
        if not args.json:
            print("", *_scen_table(r), sep="\n", file=out, flush=True)
    targets = evaluate_targets(sizes) if sizes else []
    wrong = _wrong_answers(sizes, scens)
    if args.json:
        json.dump({"header": header, "sizes": sizes, "scen": scens, "targets": targets,
                   "paper_seconds_450": PAPER_SECONDS_450, "wrong_answers": wrong, **extra}, out, indent=1)
        out.write("\n")
    else:
        if targets:
            print("", *_targets_lines(targets, sizes), sep="\n", file=out)
        for w in wrong:
            print(f"WRONG ANSWER: {w}", file=out)
    return 1 if wrong else 0


def _cost_and_smooth_figures(args, tcod_path, out) -> dict:
    """``--cost-weight`` and ``--smooth`` tables (see :mod:`illm_planner.benchmarks.bench_costs`)."""
    from .bench_costs import (
        COST_TARGETS,
        bench_costs_size,
        bench_smooth_scen,
        bench_smooth_size,
        costs_table,
        smooth_table,
    )
    extra = {}
    show = not args.json
    if args.cost_weight > 0:
        rows = []
        for n in args.sizes or []:
            r = bench_costs_size(n, args.cost_weight, seeds=args.seeds, repeat=args.repeat, tcod_path=tcod_path)
            rows.append(r)
            if show:
                print("", *costs_table(r), sep="\n", file=out, flush=True)
        extra["costs"] = rows
        if show and rows:
            print("", "Targets (costs):", file=out)
            for r in rows:
                if r["n"] in (1000, 4000):
                    ratio = r["summary"]["time_vs_binary"]
                    print(f"  N={r['n']} weighted search <= {COST_TARGETS['time_vs_binary']:g}x binary "
                          f"(landmarks cached){ratio:>8.2f} x  "
                          f"{'PASS' if ratio <= COST_TARGETS['time_vs_binary'] else 'MISS'}", file=out)
                    print(f"  N={r['n']} (no target) the first query on a map, computing its landmarks: "
                          f"{r['summary']['first_time_vs_binary']:.2f} x binary", file=out)
                    print(f"  N={r['n']} (no target) the first plan after map intake (landmarks precomputed): "
                          f"{r['summary']['intake_time_vs_binary']:.2f} x binary", file=out)
                if "random" in r["summary"]:
                    q = r["summary"]["random"]
                    ratio = q["costs_ms_vs_binary"]
                    print(f"  N={r['n']} weighted search <= {COST_TARGETS['time_vs_binary']:g}x binary on "
                          f"{q['queries']} random pairs {ratio:6.2f} x  "
                          f"{'PASS' if ratio <= COST_TARGETS['time_vs_binary'] else 'MISS'}", file=out)
                if r["n"] == 4000:
                    ms = r["summary"]["inflation_ms"]
                    print(f"  N=4000 inflation layer <= {COST_TARGETS['inflation_ms_4000']:g} ms"
                          f"{ms:>18.1f} ms  {'PASS' if ms <= COST_TARGETS['inflation_ms_4000'] else 'MISS'}",
                          file=out)
    if args.smooth:
        rows = [bench_smooth_size(n, seeds=args.seeds, repeat=args.repeat) for n in args.sizes or []]
        rows += [bench_smooth_scen(f, limit=args.limit) for f in args.scen]
        extra["smooth"] = rows
        if show and rows:
            print("", *smooth_table(rows), sep="\n", file=out, flush=True)
    return extra


def _wrong_answers(sizes, scens) -> List[str]:
    """Lengths that disagree with the optimum: a benchmark of wrong answers is worthless."""
    wrong = []
    for r in sizes:
        for method, s in r["summary"].items():
            if method == "tcod":
                continue  # integer costs may pick a path ~1e-5 longer; reported, not an error
            if s["max_length_error"] > LENGTH_TOLERANCE * max(1.0, s["length_mean"]):
                wrong.append(f"N={r['n']} {method}: length differs from {r['reference']} by "
                             f"{s['max_length_error']:.3g}")
    for r in scens:
        for method, m in r["methods"].items():
            if method == "tcod":
                continue
            if m["failed"] or (m["max_length_error"] or 0.0) > SCEN_TOLERANCE:
                wrong.append(f"{r['scen']} {method}: {m['failed']} failed, max |length - optimal| "
                             f"{m['max_length_error']}")
    return wrong


def _version(module: str) -> str:
    try:
        from importlib.metadata import version
        return version(module)
    except Exception:  # noqa: BLE001 - any failure: the version is unknown
        return "?"


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="illm-planner bench-search", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
