"""``illm-planner bench-guided``: what the waypoints buy, in figures.

On paper-style maps, the planner's guided search with the built-in
``coarse`` waypoints against plain Opt-A* on the same query in the same
process: expansions, search ms, the whole plan call's ms, source ms (the
coarse sketch), the search's allocated memory (MB: the plain search's
per-cell arrays, the guided search's tiles) and path length as % of
optimal. Each guided figure is the median of ``--repeat`` runs per map,
and the table shows the median over the maps: a single sub-millisecond
run is mostly noise on a shared machine. Then issue 17's target for the
guided search (MET / MISS), and barrier extraction plus prompt building
time (what the ``llm`` source pays before its HTTP call) per size.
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

__all__ = ["add_arguments", "run", "run_bench_guided", "target_line", "main", "TARGET_SEARCH_MS"]


def _best_ms(fn, repeat=3):
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
    return min(out)


#: Issue 17's target for the guided search, on the line maps.
TARGET_N = 450
TARGET_SEARCH_MS = 0.5
#: Maps the target is defined on (``make_problem('lines', 450, seed)``, seeds 0..4).
TARGET_MAPS = 5


def _median_runs(fn, repeat):
    """fn() ``repeat`` times; the median of each figure it returns, and of the call's wall ms."""
    rows = []
    for _ in range(repeat):
        t = time.perf_counter()
        figures = fn()
        rows.append((*figures, (time.perf_counter() - t) * 1e3))
    return [statistics.median(c) for c in zip(*rows)]


def _measure_map(planner: IllmPlanner, prob, repeat: int, plain_repeat: int) -> tuple:
    """One map's figures: plain and guided expansions, the medians of the timed runs, MB, length %."""
    grid = prob.to_grid()
    plains = [plan_path(grid, prob.start, prob.goal) for _ in range(plain_repeat)]
    plain, plain_ms = plains[0], statistics.median(r.search_ms for r in plains)
    guided = planner.plan(grid, prob.start, prob.goal)  # also builds the cached coarse map

    def plan():
        r = planner.plan(grid, prob.start, prob.goal)
        return r.search_ms, r.source_ms
    search_ms, source_ms, plan_ms = _median_runs(plan, repeat)
    return (plain.expansions, guided.expansions, plain_ms, search_ms, plan_ms, source_ms,
            plain.memory_bytes / 1e6, guided.memory_bytes / 1e6, 100 * guided.length / plain.length)


def target_line(family: str, seeds: int, guided_ms: Optional[float]) -> str:
    """The guided-search target with its verdict: MET, MISS, or not measured (and why)."""
    name = f"N={TARGET_N} guided search <= {TARGET_SEARCH_MS:g} ms"
    if guided_ms is None:
        return f"  {name:<40}{'-':>10}  not measured (--sizes has no {TARGET_N})"
    if family != "lines" or seeds < TARGET_MAPS:
        return (f"  {name:<40}{guided_ms:>7.3f} ms  not measured (defined on the lines family, "
                f"{TARGET_MAPS} maps: --family lines --seeds {TARGET_MAPS})")
    return f"  {name:<40}{guided_ms:>7.3f} ms  {'MET' if guided_ms <= TARGET_SEARCH_MS else 'MISS'}"


def run_bench_guided(sizes, seeds: int = TARGET_MAPS, family: str = "lines", repeat: int = 15) -> int:
    warmup()
    planner = IllmPlanner(PlannerConfig(waypoint_source="coarse", smooth=False))
    plain_repeat = min(repeat, 3)
    print(f"guided search with coarse waypoints vs plain Opt-A*, family {family}, {seeds} map(s) per size")
    print(f"times: the median over the maps of each map's median of {repeat} guided runs "
          f"({plain_repeat} plain); expansions, MB and length: means over the maps")
    print(f"{'N':>5} {'plain exp':>10} {'guided exp':>10} {'exp ratio':>9} {'plain ms':>9} "
          f"{'guided ms':>9} {'plan ms':>8} {'source ms':>9} {'speedup':>8} {'plain MB':>9} {'guided MB':>9} "
          f"{'length %':>9} {'max %':>7}")
    target_ms = None
    for n in sizes:
        rows = [_measure_map(planner, make_problem(family, n, seed), repeat, plain_repeat)
                for seed in range(seeds)]
        cols = list(zip(*rows))
        pe, ge, pb, gb, lp = (statistics.mean(cols[i]) for i in (0, 1, 6, 7, 8))
        pm, gm, am, sm = (statistics.median(cols[i]) for i in (2, 3, 4, 5))
        if n == TARGET_N:
            target_ms = gm
        print(f"{n:>5} {pe:>10.0f} {ge:>10.0f} {pe / ge:>8.1f}x {pm:>9.2f} {gm:>9.3f} {am:>8.2f} {sm:>9.2f} "
              f"{pm / (gm + sm):>7.1f}x {pb:>9.2f} {gb:>9.3f} {lp:>9.2f} {max(cols[8]):>7.2f}")
    print()
    print("target (issue 17; guided ms as above):")
    print(target_line(family, seeds, target_ms))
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
    parser.add_argument("--seeds", type=int, default=TARGET_MAPS, help="maps per size (seeds 0..N-1)")
    parser.add_argument("--family", choices=("lines", "cross", "bars"), default="lines")
    parser.add_argument("--repeat", type=int, default=15,
                        help="timed guided runs per map (their median is the map's figure)")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark on the parsed options; InputError on bad ``--sizes``."""
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        raise InputError(f"--sizes must be comma-separated integers, got {args.sizes!r}") from None
    for flag, value in (("--seeds", args.seeds), ("--repeat", args.repeat)):
        if value < 1:
            raise InputError(f"{flag} must be >= 1, got {value}")
    return run_bench_guided(sizes, args.seeds, args.family, args.repeat)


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
