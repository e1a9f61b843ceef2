"""How long a plan to a sealed goal takes on a big open map, under the plan's limits.

Run: ``.venv/bin/python -m illm_planner.benchmarks.bench_plan_budget [N ...]`` (default 4000 8000). For each N the
goal sits in a sealed 5 x 5 pocket of an open N x N map; the coarse source plans with
``time_limit`` 0.5 s, then with ``max_expansions`` 1000, and the seconds to the
SearchLimitError are printed. ``time_limit`` and ``max_expansions`` bound the
whole plan (the coarse sketch, its retries at finer factors, the final search),
so both stay near 0.5 s or below, whatever N, once the map's pooled copies are
built (the first plan on a map builds them: about 0.4 s more at N = 8000); before they did (issue 18, item 3)
the same plans took 6.4 s and 7.2 s at N = 4000 (measured on the code before), and
issue 18 reports 24 s and 34 s at 8000.
"""

import sys
import time

import numpy as np

from illm_planner.config import PlannerConfig
from illm_planner.core.errors import PlanningError
from illm_planner.core.grid import Grid
from illm_planner.core.search import warmup
from illm_planner.planner import IllmPlanner


def sealed(n: int):
    b = np.zeros((n, n), dtype=bool)
    gx = gy = n - 20
    b[gy - 3:gy + 4, gx - 3] = b[gy - 3:gy + 4, gx + 3] = True
    b[gy - 3, gx - 3:gx + 4] = b[gy + 3, gx - 3:gx + 4] = True
    return Grid.from_blocked(b), (10, 10), (gx, gy)


def main(sizes) -> None:
    warmup()
    for n in sizes:
        grid, start, goal = sealed(n)
        for limits in (dict(time_limit=0.5), dict(time_limit=0.0, max_expansions=1000)):
            planner = IllmPlanner(PlannerConfig(waypoint_source="coarse", smooth=False, **limits))
            times = []
            for _ in range(2):  # the first plan on a map also builds its pooled copies (cached)
                t0 = time.perf_counter()
                try:
                    planner.plan(grid, start, goal)
                    outcome = "planned (unexpected)"
                except PlanningError as exc:
                    outcome = f"{type(exc).__name__}: {exc}"
                times.append(time.perf_counter() - t0)
            print(f"N={n} {limits}: {times[0]:.2f} s (again: {times[1]:.2f} s), {outcome[:100]}", flush=True)


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [4000, 8000])
