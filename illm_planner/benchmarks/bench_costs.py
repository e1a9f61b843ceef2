"""``bench-search --cost-weight W`` and ``--smooth``: what costs and smoothing cost.

Figures, not tests. Everything in one process, on the same maps as the
plain benchmark (the paper's random-line maps, ``make_problem("lines", N,
seed)``):

* **Costs** (``--cost-weight W``): the map gets a soft inflation layer
  (:data:`BENCH_INFLATION`: out to 10 cells, decay 0.3 per cell, no lethal
  band), timed once per map (``Grid.costs``: the distance transform and the
  cost table). Then plain ``plan_path`` at ``cost_weight`` 0 (binary, the
  radix heap over exact costs) and at ``W`` (float costs, radix heap): with
  octile alone, on the first query (which computes its landmarks, see
  :mod:`illm_planner.core.landmarks`) and with the landmarks cached; the
  first query after map intake (the node's and ``IllmPlanner.prepare``'s
  background precompute, :mod:`illm_planner.core.landmark_precompute`:
  one query sent as the map is taken in, racing the precompute, and one
  once it finished), the precompute's time and how soon a cancel stops
  it; the landmarks' time and memory; random start/goal pairs; and python-tcod's
  ``Pathfinder`` given the same per-cell costs (``CustomGraph`` with the
  no-corner-cutting condition, integer step costs
  ``round(100 * (1 + W v / 100))`` times 100 / 141), and its weighted
  cost checked against ours.
* **Smoothing** (``--smooth``): the taut path of the optimal grid path
  (:func:`illm_planner.core.smoothing.taut_path`), its length against the
  8-connected optimum and the time it adds against the search's, on the
  line maps and on any ``--scen`` file.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import List, Tuple

import numpy as np

from ..core import search
from ..core.grid import Grid
from ..core.kernels import per_unit, step_cost_sum, step_factor
from ..core.landmark_precompute import LandmarkPrecompute
from ..core.landmarks import landmarks_for
from ..core.maps import load_movingai_map, load_scenarios
from ..core.smoothing import polyline_length, taut_path
from ..evaluation.generate import make_problem
from .tcod_reference import median as _median
from .tcod_reference import tcod_graph, tcod_query

__all__ = ["BENCH_INFLATION", "bench_costs_size", "bench_smooth_size", "bench_smooth_scen",
           "costs_table", "smooth_table", "COST_TARGETS"]

#: Soft inflation of the cost benchmark: (radius in cells, decay per cell).
BENCH_INFLATION = (10.0, 0.3)
COST_TARGETS = {"time_vs_binary": 2.0, "inflation_ms_4000": 300.0, "smooth_share": 0.10}


def tcod_cost_graph(tcod_path, grid: Grid, cost_weight: float):
    """A tcod ``CustomGraph`` with our motion model and per-cell costs (integer, x100)."""
    mult = np.rint(100.0 * step_factor(per_unit(cost_weight), grid.costs.astype(np.float64))).astype(np.int32)
    # Admissible for its own costs: every step into a free cell costs at least 100 x its edge cost.
    return tcod_graph(tcod_path, grid.blocked, cell_cost=mult, cardinal=100, diagonal=141, heuristic_scale=100)


def _timed_runs(grid, prob, cost_weight, repeat, **options) -> dict:
    runs, res = [], None
    for _ in range(repeat):
        res = search.plan_path(grid, prob.start, prob.goal, cost_weight=cost_weight, **options)
        runs.append(res.search_ms)
    return {"ms": _median(runs), "expansions": res.expansions, "length": res.length, "cost": res.cost,
            "landmark_ms": res.landmark_ms, "landmarks": res.landmarks}


def _intake_runs(costed: Grid, prob, cost_weight) -> dict:
    """The map taken in (background precompute started), a query at once, then one once the fill is done."""
    grid = costed.with_costs(*BENCH_INFLATION)
    grid.costs  # noqa: B018 - made with the map, before the precompute starts (as the intake does)
    pre = LandmarkPrecompute(settle=0.0)   # a plan sent with the map races the fill itself, not its settle
    t0 = time.perf_counter()
    pre.start(grid, cost_weight, 8)
    racing = search.plan_path(grid, prob.start, prob.goal, cost_weight=cost_weight)
    pre.wait(3600.0)
    fill_ms = (time.perf_counter() - t0) * 1e3
    after = _timed_runs(grid, prob, cost_weight, 1)
    lm = pre.landmarks
    # How soon a cancel stops a fill: a new fill on a fresh grid, cancelled inside its first Dijkstra.
    fresh = grid.with_costs(*BENCH_INFLATION)
    fresh.costs  # noqa: B018
    again = LandmarkPrecompute(settle=0.0)
    again.start(fresh, cost_weight, 8)
    while again.landmarks is None and not again.wait(0.001):
        pass
    time.sleep(0.005)
    t1 = time.perf_counter()
    again.stop(60.0)
    cancel_ms = (time.perf_counter() - t1) * 1e3
    pre.stop()
    return {"racing_ms": racing.search_ms, "racing_landmarks": racing.landmarks,
            "racing_expansions": racing.expansions, "ms": after["ms"], "expansions": after["expansions"],
            "landmark_ms": after["landmark_ms"], "landmarks": after["landmarks"], "fill_ms": fill_ms,
            "count": lm.used if lm else 0,
            "mb": (lm.nbytes if lm else 0) / 1e6, "cancel_ms": cancel_ms, "cost": after["cost"]}


def _random_queries(binary, costed, cost_weight, count, rng) -> Tuple[dict, float]:
    """Summed time and expansions of ``count`` random free start/goal pairs (binary, octile, landmarks).

    Also returns the largest relative difference of the weighted optima with and without landmarks.
    """
    free = np.argwhere(~binary.blocked)
    sums = {name: {"ms": 0.0, "expansions": 0} for name in ("binary", "octile", "costs")}
    cost_error = 0.0
    for _ in range(count):
        a, b = rng.choice(len(free), 2, replace=False)
        s, e = tuple(int(v) for v in free[a][::-1]), tuple(int(v) for v in free[b][::-1])
        cost = {}
        for name, grid, cw, lm in (("binary", binary, 0.0, True), ("octile", costed, cost_weight, False),
                                   ("costs", costed, cost_weight, True)):
            r = search.plan_path(grid, s, e, cost_weight=cw, landmarks=lm)
            sums[name]["ms"] += r.search_ms
            sums[name]["expansions"] += r.expansions
            cost[name] = r.cost
        # Both weighted searches are exact: their optima must agree (octile's is the plain A* one).
        cost_error = max(cost_error, abs(cost["costs"] - cost["octile"]) / max(1.0, cost["octile"]))
    return sums, cost_error


def bench_costs_size(n: int, cost_weight: float, *, seeds=3, repeat=5, tcod_path=None,
                     random_queries=None) -> dict:
    """Binary vs weighted plain search (octile, then landmarks; tcod with the same costs) on ``seeds`` line maps.

    Per map: the weighted search with octile alone (what it was), the first
    weighted query with landmarks on a fresh grid (it computes the landmarks
    it picks: ``first``, precompute included) and then the steady state
    (``costs``, landmarks cached); the precompute of every landmark the map
    may get (``all``); and ``random_queries`` random free start/goal pairs
    (the benchmark's own queries run corner to corner, where corner
    landmarks fit best), after the fixed ones so their landmarks are warm.
    """
    if random_queries is None:
        random_queries = 10 if n <= 1000 else 3     # a 4000^2 pair takes seconds
    rows = []
    rng = np.random.default_rng(0)
    for seed in range(seeds):
        prob = make_problem("lines", n, seed)
        binary = prob.to_grid()
        costed = binary.with_costs(*BENCH_INFLATION)
        t0 = time.perf_counter()
        costed.costs  # noqa: B018 - the timed inflation layer
        inflation_ms = (time.perf_counter() - t0) * 1e3
        row = {"seed": seed, "inflation_ms": inflation_ms}
        row["binary"] = _timed_runs(binary, prob, 0.0, repeat)
        row["octile"] = _timed_runs(costed, prob, cost_weight, repeat, landmarks=False)
        row["first"] = _timed_runs(costed, prob, cost_weight, 1)
        lm = landmarks_for(costed, cost_weight, 8)
        row["first"].update(precompute_ms=lm.build_ms if lm else 0.0, precompute_mb=(lm.nbytes if lm else 0) / 1e6)
        row["costs"] = _timed_runs(costed, prob, cost_weight, repeat)
        row["intake"] = _intake_runs(costed, prob, cost_weight)
        fresh = costed.with_costs(*BENCH_INFLATION)
        fresh.costs  # noqa: B018 - not part of the landmarks' time
        every = landmarks_for(fresh, cost_weight, 8)
        if every is not None:
            every.compute(range(len(every.cells)))
            row["all"] = {"count": every.used, "ms": every.build_ms, "mb": every.nbytes / 1e6}
        if random_queries > 0:
            row["random"], row["random_cost_error"] = _random_queries(binary, fresh, cost_weight, random_queries,
                                                                      rng)
        if tcod_path is not None:
            graph = tcod_cost_graph(tcod_path, costed, cost_weight)
            runs, path = [], None
            for _ in range(repeat):
                sec, path = tcod_query(tcod_path, graph, prob.start, prob.goal)
                runs.append(sec * 1e3)
            path = path.astype(np.int32)
            tcost = float(step_cost_sum(path, costed.costs_flat, costed.width, per_unit(cost_weight)))
            row["tcod"] = {"ms": _median(runs), "cost": tcost}
        rows.append(row)
    summary = {"inflation_ms": _median([r["inflation_ms"] for r in rows])}
    for name in ("binary", "octile", "first", "costs", "intake", "all", "tcod"):
        if name in rows[0]:
            summary[name] = {k: _median([r[name][k] for r in rows]) for k in rows[0][name]}
    b = summary["binary"]
    for name, key in (("costs", ""), ("octile", "octile_"), ("first", "first_"), ("intake", "intake_")):
        summary[f"{key}time_vs_binary"] = summary[name]["ms"] / b["ms"]
        summary[f"{key}expansions_vs_binary"] = summary[name]["expansions"] / b["expansions"]
    summary["intake_racing_vs_binary"] = summary["intake"]["racing_ms"] / b["ms"]
    summary["cost_error"] = max(max(abs(r[k]["cost"] - r["octile"]["cost"]) for k in ("costs", "intake"))
                                / r["octile"]["cost"] for r in rows)
    if "random" in rows[0]:
        tot = {name: {k: sum(r["random"][name][k] for r in rows) for k in ("ms", "expansions")}
               for name in rows[0]["random"]}
        summary["random"] = {"queries": random_queries * len(rows),
                             "cost_error": max(r["random_cost_error"] for r in rows), **{
            f"{name}_{k}_vs_binary": tot[name][k] / tot["binary"][k] for name in ("octile", "costs")
            for k in ("ms", "expansions")}}
    if "tcod" in summary:
        summary["tcod_vs_costs"] = summary["tcod"]["ms"] / summary["costs"]["ms"]
        summary["tcod_cost_error"] = max(abs(r["tcod"]["cost"] - r["costs"]["cost"]) / r["costs"]["cost"]
                                         for r in rows)
    return {"n": n, "cost_weight": cost_weight, "seeds": seeds, "repeat": repeat, "maps": rows,
            "summary": summary}


def costs_table(r: dict) -> List[str]:
    s = r["summary"]
    cw = f"{r['cost_weight']:g}"
    lines = [f"N = {r['n']} with soft inflation (radius {BENCH_INFLATION[0]:g} cells, decay "
             f"{BENCH_INFLATION[1]:g}/cell), cost_weight {cw} vs 0 "
             f"({r['seeds']} maps, median of {r['repeat']} runs)",
             f"  inflation layer (distance transform + costs): {s['inflation_ms']:.1f} ms per map",
             f"  {'method':<36}{'ms':>10}{'expansions':>12}{'length':>11}{'cost':>11}"]
    for name, label in (("binary", "opt-a* cost_weight 0"), ("octile", f"octile alone, cost_weight {cw}"),
                        ("first", f"first query, cost_weight {cw}"),
                        ("costs", f"opt-a* cost_weight {cw}"), ("tcod", "tcod Pathfinder, same costs")):
        if name in s:
            m = s[name]
            exp = f"{int(m['expansions']):>12,d}" if "expansions" in m else f"{'-':>12}"
            length = f"{m['length']:>11.2f}" if "length" in m else f"{'-':>11}"
            lines.append(f"  {label:<36}{m['ms']:>10.2f}{exp}{length}{m['cost']:>11.2f}")
    line = (f"  -> costs take {s['time_vs_binary']:.2f}x the binary search's time "
            f"({s['expansions_vs_binary']:.2f}x its expansions) with the landmarks cached; octile alone "
            f"{s['octile_time_vs_binary']:.2f}x ({s['octile_expansions_vs_binary']:.2f}x); the first query, "
            f"which computes its landmarks, {s['first_time_vs_binary']:.2f}x")
    i = s["intake"]
    lines.append(f"  first plan after map intake (background precompute: {int(i['count'])} landmarks, "
                 f"{i['mb']:.1f} MB, one thread, {i['fill_ms']:.0f} ms): {i['ms']:.2f} ms = "
                 f"{s['intake_time_vs_binary']:.2f}x binary, {int(i['landmarks'])} landmarks used, "
                 f"{i['landmark_ms']:.1f} ms of it on landmarks; "
                 f"a plan sent with the map, racing the precompute: {i['racing_ms']:.2f} ms = "
                 f"{s['intake_racing_vs_binary']:.2f}x ({int(i['racing_landmarks'])} landmarks ready); "
                 f"cancelled 5 ms into its first Dijkstra, a precompute stopped {i['cancel_ms']:.1f} ms later")
    if "tcod_vs_costs" in s:
        line += (f"; tcod with the same costs takes {s['tcod_vs_costs']:.2f}x ours "
                 f"(its cost differs by {s['tcod_cost_error']:.1e} relative: integer costs)")
    lines.append(line)
    lines.append(f"  landmarks: the first query computed {s['first']['precompute_ms']:.1f} ms, "
                 f"{s['first']['precompute_mb']:.1f} MB (its two); all a map may get"
                 + (f" ({int(s['all']['count'])}): {s['all']['ms']:.1f} ms, {s['all']['mb']:.1f} MB"
                    if "all" in s else ": none (over the byte cap)")
                 + f"; weighted cost with and without them differs by {s['cost_error']:.1e} relative")
    if "random" in s:
        q = s["random"]
        lines.append(f"  {q['queries']} random free start/goal pairs: costs take {q['costs_ms_vs_binary']:.2f}x the "
                     f"binary time ({q['costs_expansions_vs_binary']:.2f}x expansions), octile alone "
                     f"{q['octile_ms_vs_binary']:.2f}x ({q['octile_expansions_vs_binary']:.2f}x), all landmarks "
                     f"cached; weighted cost with and without them differs by {q['cost_error']:.1e} relative")
    return lines


def _smooth_once(grid, start, goal, repeat):
    res = search.plan_path(grid, start, goal)
    runs, taut = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        taut = taut_path(grid, res.path)
        runs.append((time.perf_counter() - t0) * 1e3)
    return res, taut, _median(runs)


def bench_smooth_size(n: int, *, seeds=3, repeat=5) -> dict:
    """Taut length / optimal length and smoothing time / search time on line maps."""
    rows = []
    for seed in range(seeds):
        prob = make_problem("lines", n, seed)
        grid = prob.to_grid()
        res, taut, ms = _smooth_once(grid, prob.start, prob.goal, repeat)
        rows.append({"seed": seed, "optimal": res.length, "taut": polyline_length(taut),
                     "vertices": len(taut), "search_ms": res.search_ms, "smooth_ms": ms})
    return _smooth_summary(f"lines N = {n}", rows)


def bench_smooth_scen(path, *, limit=0, repeat=3) -> dict:
    """The same on a MovingAI scenario file (its first ``limit`` problems, 0 = all)."""
    scens = load_scenarios(path)
    if limit > 0:
        scens = scens[:limit]
    rows = []
    grids = {}
    for sc in scens:
        if sc.map_name not in grids:
            here = Path(path).parent
            name = here / sc.map_name
            grids[sc.map_name] = load_movingai_map(name if name.is_file() else here / Path(sc.map_name).name)
        grid = grids[sc.map_name]
        if sc.optimal == 0:
            continue
        res, taut, ms = _smooth_once(grid, sc.start, sc.goal, repeat)
        rows.append({"optimal": res.length, "taut": polyline_length(taut), "vertices": len(taut),
                     "search_ms": res.search_ms, "smooth_ms": ms})
    return _smooth_summary(f"MovingAI {Path(path).name}", rows)


def _smooth_summary(label, rows):
    ratio = [r["taut"] / r["optimal"] for r in rows]
    share = [r["smooth_ms"] / r["search_ms"] for r in rows if r["search_ms"] > 0]
    big = [r["smooth_ms"] / r["search_ms"] for r in rows if r["optimal"] >= 1000 and r["search_ms"] > 0]
    return {"label": label, "problems": len(rows), "rows": rows,
            "length_ratio_mean": float(np.mean(ratio)), "length_ratio_max": float(np.max(ratio)),
            "length_ratio_min": float(np.min(ratio)),
            "smooth_ms_mean": float(np.mean([r["smooth_ms"] for r in rows])),
            "search_ms_mean": float(np.mean([r["search_ms"] for r in rows])),
            "time_share_median": _median(share), "time_share_max": max(share) if share else None,
            "time_share_long_max": max(big) if big else None}


def smooth_table(results: List[dict]) -> List[str]:
    lines = ["Smoothing (taut path of the optimal 8-connected path; never longer, never through a blocked cell)",
             f"  {'maps':<36}{'problems':>9}{'taut/opt mean':>14}{'min':>8}{'max':>8}"
             f"{'smooth ms':>11}{'search ms':>11}{'added (median)':>16}"]
    for r in results:
        lines.append(f"  {r['label']:<36}{r['problems']:>9}{100 * r['length_ratio_mean']:>13.2f}%"
                     f"{100 * r['length_ratio_min']:>7.2f}%{100 * r['length_ratio_max']:>7.2f}%"
                     f"{r['smooth_ms_mean']:>11.3f}{r['search_ms_mean']:>11.3f}"
                     f"{100 * r['time_share_median']:>15.1f}%")
    return lines
