"""``illm-planner evaluate --family corridors``: clearance and length with and without costs.

Not one of the paper's tables (those keep binary maps and grid paths).
Each problem is a serpentine corridor (:func:`illm_planner.evaluation.generate.corridor_problem`,
corridors ``N // 10`` cells wide) with a soft inflation layer reaching
0.6 of the corridor width (decay ``5 / width`` per cell, no lethal band).
Plain search, four ways: binary (cost_weight 0) and weighted
(:data:`CORRIDOR_COST_WEIGHT`), each as the grid path and pulled taut. Per
size: length as % of the binary optimum, weighted cost, and the clearance
(cells from each path point to the nearest wall; taut paths resampled every
cell), mean over the problems.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import List, Sequence

import numpy as np

from ..core.search import plan_path, warmup
from ..core.smoothing import clearance_stats, polyline_cost, polyline_length, resample, taut_path
from .generate import corridor_problem

__all__ = ["CORRIDOR_COST_WEIGHT", "corridor_rows", "corridor_table", "run_corridors"]

CORRIDOR_COST_WEIGHT = 2.0
VARIANTS = (("binary", 0.0, False), ("binary + smooth", 0.0, True),
            ("costs", CORRIDOR_COST_WEIGHT, False), ("costs + smooth", CORRIDOR_COST_WEIGHT, True))


def corridor_rows(sizes: Sequence[int], runs: int, seed: int = 0) -> List[dict]:
    """One row per (size, run, variant)."""
    warmup()
    rows = []
    for n in sizes:
        for r in range(runs):
            prob = corridor_problem(n, seed + r)
            width = max(3, n // 10)
            grid = prob.to_grid().with_costs(0.6 * width, 5.0 / width)
            grid.costs  # noqa: B018 - built once per map, outside the timings
            base = plan_path(grid, prob.start, prob.goal)
            for name, cw, smooth in VARIANTS:
                res = base if cw == 0 else plan_path(grid, prob.start, prob.goal, cost_weight=cw)
                t0 = time.perf_counter()
                verts = taut_path(grid, res.path, cw) if smooth else res.path
                smooth_ms = (time.perf_counter() - t0) * 1e3 if smooth else 0.0
                points = resample(verts) if smooth else res.path
                mn, mean = clearance_stats(grid, points)
                rows.append({"n": n, "run": r, "seed": seed + r, "variant": name, "cost_weight": cw,
                             "smooth": smooth, "length": polyline_length(verts),
                             "pct": 100.0 * polyline_length(verts) / base.length,
                             "cost": polyline_cost(grid, verts, CORRIDOR_COST_WEIGHT),
                             "min_clearance": mn, "mean_clearance": mean,
                             "search_ms": res.search_ms, "smooth_ms": smooth_ms})
    return rows


def corridor_table(rows: List[dict]) -> List[str]:
    """Markdown table: per size and variant, means over the runs."""
    out = [f"| N | path | length (% of binary optimum) | cost (weight {CORRIDOR_COST_WEIGHT:g}) | "
           "mean clearance (cells) | min clearance (cells) | clearance vs binary | search ms |",
           "|---|---|---|---|---|---|---|---|"]
    for n in sorted({r["n"] for r in rows}):
        at = [r for r in rows if r["n"] == n]
        ref = np.mean([r["mean_clearance"] for r in at if r["variant"] == "binary"])
        for name, _, _ in VARIANTS:
            v = [r for r in at if r["variant"] == name]
            mean_c = float(np.mean([r["mean_clearance"] for r in v]))
            out.append(f"| {n} | {name} | {np.mean([r['pct'] for r in v]):.2f} | "
                       f"{np.mean([r['cost'] for r in v]):.1f} | {mean_c:.2f} | "
                       f"{np.mean([r['min_clearance'] for r in v]):.2f} | {mean_c / ref:.2f}x | "
                       f"{np.mean([r['search_ms'] + r['smooth_ms'] for r in v]):.2f} |")
    return out


def run_corridors(sizes: Sequence[int], runs: int, seed: int, out_dir) -> int:
    """Print the table, write ``corridors.md`` and ``corridors.csv`` under ``out_dir``."""
    rows = corridor_rows(sizes, runs, seed)
    head = (f"Corridors: serpentine corridors N/10 wide with a soft inflation layer; plain search with "
            f"cost_weight 0 (binary) and {CORRIDOR_COST_WEIGHT:g}, grid and taut paths; {runs} maps per size "
            f"(seeds {seed}..{seed + runs - 1}). Not one of the paper's tables.")
    table = corridor_table(rows)
    print(head, *table, sep="\n")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "corridors.md").write_text("# illm-planner evaluate --family corridors\n\n" + head + "\n\n"
                                      + "\n".join(table) + "\n")
    with open(out / "corridors.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"tables in {out / 'corridors.md'} and {out / 'corridors.csv'}")
    return 0
