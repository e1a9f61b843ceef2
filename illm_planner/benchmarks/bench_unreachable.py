"""How long a plan to a goal in another connected component takes, against the search it no longer runs.

Run: ``.venv/bin/python -m illm_planner.benchmarks.bench_unreachable [N ...]`` (default 2000). For
each N the goal sits in a closed room (walls 4 cells thick, as an obstacle inflated by a robot
radius) of an open N x N map, walls occupied, then unknown (blocked: ``allow_unknown`` false).
Printed per source (``coarse``, ``none``): the plan's time to its NoPathError on a new map
(the component labels are built there; the node builds them with the map) and again on the
same map; then, as the baseline in this process, what answered before the planner compared
the labels: the coarse sketch (``coarse`` only) and the final search, each flooding what the
start reaches.
"""

import sys
import time

import numpy as np

from illm_planner.config import PlannerConfig
from illm_planner.core.errors import NoPathError
from illm_planner.core.grid import Grid
from illm_planner.core.search import plan_path, warmup
from illm_planner.guidance.registry import make_source
from illm_planner.guidance.source import SourceJob
from illm_planner.planner import IllmPlanner


def closed_room(n: int, wall: int):
    v = np.zeros((n, n), dtype=np.int8)
    a, b = n - 400, n - 100
    v[a:b, a:a + 4] = v[a:b, b - 4:b] = wall
    v[a:a + 4, a:b] = v[b - 4:b, a:b] = wall
    return v, (10, 10), (n - 250, n - 250)


def _seconds(fn, *args, no_path: bool = True) -> float:
    """Seconds ``fn(*args)`` takes; it must end in NoPathError unless ``no_path`` is False (the sketch's way)."""
    t0 = time.perf_counter()
    try:
        fn(*args)
    except NoPathError:
        pass
    else:
        if no_path:
            raise RuntimeError("the goal was reachable")
    return time.perf_counter() - t0


def main(sizes) -> None:
    warmup()
    Grid(np.zeros((4, 4), dtype=np.int8))  # noqa: B018 - numpy and the grid code loaded before timing
    for n in sizes:
        for wall, what in ((100, "occupied"), (-1, "unknown")):
            values, start, goal = closed_room(n, wall)
            for source in ("coarse", "none"):
                config = PlannerConfig(waypoint_source=source, smooth=False)
                planner = IllmPlanner(config)
                grid = Grid(values)
                first = _seconds(planner.plan, grid, start, goal)
                again = _seconds(planner.plan, grid, start, goal)
                fresh = Grid(values)  # no labels, no pooled copies: what a plan met before
                sketch = 0.0
                if source == "coarse":
                    sketch = _seconds(make_source("coarse", config).propose, fresh, start, goal, SourceJob(),
                                      no_path=False)
                search = _seconds(plan_path, fresh, start, goal)
                print(f"N={n} walls {what}, source {source}: plan {first * 1e3:.1f} ms on a new map, "
                      f"{again * 1e3:.2f} ms again; before, the sketch {sketch * 1e3:.0f} ms + the search "
                      f"{search * 1e3:.0f} ms = {(sketch + search) / max(first, 1e-9):.0f}x the first plan",
                      flush=True)


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [2000])
