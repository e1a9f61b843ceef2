"""Time barrier extraction and prompt building on paper-style random-line maps.

Run: ``.venv/bin/python -m illm_planner.benchmarks.bench_barriers [N ...]``. Prints
milliseconds (best of several runs) for

* ``barriers``: :func:`barriers_from_grid` on the full N x N map,
* ``view``: :func:`prompt_view` (pool to <= 500 x 500, barriers, budget 300),
* ``prompt``: :func:`build_messages` for the view's query with 3 examples.

Maps follow the paper's evaluation: ``3 * (N / 50)^2`` one-cell-wide lines,
lengths 10..50, horizontal or vertical at random, from
``illm_planner.evaluation.generate.random_lines``; an inline generator of the same
family stands in when that module is absent.
"""

import sys
import time

import numpy as np

from illm_planner.guidance.barriers import barriers_from_grid, prompt_view
from illm_planner.guidance.prompt import build_messages


def inline_random_lines(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    count = int(round(3 * (n / 50) ** 2))
    blocked = np.zeros((n, n), dtype=bool)
    length = rng.integers(10, 51, size=count)
    horiz = rng.random(count) < 0.5
    fixed = rng.integers(0, n, size=count)
    first = rng.integers(0, n, size=count)
    # Cell k of line i sits at first[i] + k; clip lines at the map edge.
    offs = np.arange(length.sum()) - np.repeat(np.cumsum(length) - length, length)
    along = np.repeat(first, length) + offs
    across = np.repeat(fixed, length)
    h = np.repeat(horiz, length)
    ok = along < n
    blocked[across[ok & h], along[ok & h]] = True
    blocked[along[ok & ~h], across[ok & ~h]] = True
    return blocked


try:
    from illm_planner.evaluation.generate import random_lines  # noqa: E402
except ImportError:
    random_lines = inline_random_lines


def best_ms(fn, repeat=7):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main(sizes):
    examples = [{"start": [3, 4], "goal": [40, 41], "size": [50, 50],
                 "horizontal": [[10, 0, 30], [30, 20, 49]], "vertical": [[25, 5, 20]],
                 "path": [[3, 4], [12, 9], [32, 25], [40, 41]]}] * 3
    print(f"{'N':>6} {'cells':>9} {'segments':>9} {'barriers ms':>12} {'view ms':>8} "
          f"{'prompt ms':>10} {'scale':>6} {'dropped':>8} {'chars':>7}")
    for n in sizes:
        blocked = random_lines(n, 0)
        bar = barriers_from_grid(blocked)
        view = prompt_view(blocked)
        query = view.query((0, 0), (n - 1, n - 1))
        messages = build_messages(query, examples, dropped_segments=view.dropped)
        t_bar = best_ms(lambda blocked=blocked: barriers_from_grid(blocked))
        t_view = best_ms(lambda blocked=blocked: prompt_view(blocked))
        t_prompt = best_ms(lambda view=view, n=n: build_messages(view.query((0, 0), (n - 1, n - 1)), examples,
                                                                dropped_segments=view.dropped))
        chars = sum(len(m["content"]) for m in messages)
        print(f"{n:>6} {int(blocked.sum()):>9} {len(bar):>9} {t_bar:>12.1f} {t_view:>8.1f} "
              f"{t_prompt:>10.2f} {view.scale:>6} {view.dropped:>8} {chars:>7}")


if __name__ == "__main__":
    print(f"maps from {random_lines.__module__}.{random_lines.__name__}")
    main([int(a) for a in sys.argv[1:]] or [1000, 2000, 4000])
