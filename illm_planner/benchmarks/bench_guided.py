"""``illm-planner bench-guided``: what the waypoints buy, in figures.

On paper-style maps, the planner's guided search with the built-in
``coarse`` waypoints against plain Opt-A* on the same query in the same
process: expansions, search ms, source ms (the coarse sketch), the
search's allocated memory (MB: the plain search's per-cell arrays, the
guided search's tiles) and path length as % of optimal; then barrier
extraction plus prompt building time (what the ``llm`` source pays
before its HTTP call) per size.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from typing import List, Optional

from ..config import PlannerConfig
from ..core.errors import InputError
from ..core.search import plan_path, warmup
from ..evaluation.generate import make_problem
from ..guidance.barriers import barriers_from_grid, prompt_view
from ..guidance.prompt import build_messages
from ..planner import IllmPlanner

__all__ = ["add_arguments", "run", "run_bench_guided", "main"]


def _best_ms(fn, repeat=3):
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
    return min(out)


def run_bench_guided(sizes, seeds: int = 3, family: str = "lines") -> int:
    warmup()
    planner = IllmPlanner(PlannerConfig(waypoint_source="coarse", smooth=False))
    print(f"guided search with coarse waypoints vs plain Opt-A*, family {family}, {seeds} map(s) per size")
    print(f"{'N':>5} {'plain exp':>10} {'guided exp':>10} {'exp ratio':>9} {'plain ms':>9} "
          f"{'guided ms':>9} {'source ms':>9} {'speedup':>8} {'plain MB':>9} {'guided MB':>9} "
          f"{'length %':>9} {'max %':>7}")
    for n in sizes:
        rows = []
        for seed in range(seeds):
            prob = make_problem(family, n, seed)
            grid = prob.to_grid()
            plain = plan_path(grid, prob.start, prob.goal)
            planner.plan(grid, prob.start, prob.goal)  # builds the cached coarse map once
            guided = planner.plan(grid, prob.start, prob.goal)
            rows.append((plain.expansions, guided.expansions, plain.search_ms, guided.search_ms,
                         guided.source_ms, plain.memory_bytes / 1e6, guided.memory_bytes / 1e6,
                         100 * guided.length / plain.length))
        pe, ge, pm, gm, sm, pb, gb, lp = (statistics.mean(c) for c in zip(*rows))
        print(f"{n:>5} {pe:>10.0f} {ge:>10.0f} {pe / ge:>8.1f}x {pm:>9.2f} {gm:>9.2f} {sm:>9.2f} "
              f"{pm / (gm + sm):>7.1f}x {pb:>9.2f} {gb:>9.3f} {lp:>9.2f} {max(r[7] for r in rows):>7.2f}")
    print()
    print("prompt cost: barrier extraction + prompt view + chat messages (llm source, before the HTTP call)")
    print(f"{'N':>5} {'barriers ms':>11} {'view+prompt ms':>14} {'segments':>9} {'in prompt':>9}")
    for n in sizes:
        prob = make_problem(family, n, 0)
        blocked = prob.blocked
        bar_ms = _best_ms(lambda blocked=blocked: barriers_from_grid(blocked))

        def prompt(blocked=blocked, prob=prob):
            view = prompt_view(blocked)
            build_messages(view.query(prob.start, prob.goal), [], view.dropped)
        p_ms = _best_ms(prompt)
        view = prompt_view(blocked)
        print(f"{n:>5} {bar_ms:>11.1f} {p_ms:>14.1f} {len(barriers_from_grid(blocked)):>9} "
              f"{len(view.barriers):>9}")
    print("\ntargets: at N >= 1000, >= 5x fewer expansions, mean length <= 103 % of optimal; "
          "barriers + prompt <= 100 ms at N = 4000")
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``illm-planner bench-guided``."""
    parser.add_argument("--sizes", default="450,1000,2000,4000")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--family", choices=("lines", "cross", "bars"), default="lines")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark on the parsed options; InputError on bad ``--sizes``."""
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        raise InputError(f"--sizes must be comma-separated integers, got {args.sizes!r}") from None
    return run_bench_guided(sizes, args.seeds, args.family)


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="illm-planner bench-guided", description=__doc__.split("\n")[0])
    add_arguments(parser)
    try:
        return run(parser.parse_args(argv))
    except InputError as exc:
        print(f"bench-guided: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
