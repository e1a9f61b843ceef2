"""``illm-planner``: the command line of illm_planner.

Subcommands
-----------
plan          plan on a map file (cells), one query or a MovingAI scenario file
train         the incremental-learning loop that fills the few-shot store
bench-search  Opt-A* speed and memory on paper-style maps (and MovingAI)
bench-guided  guided (coarse waypoints) vs plain search, and prompt building cost
evaluate      the paper's tables and figures, reproduced and extended
demo          the main job: the ROS 2 node answering a real plan request

Exit codes: 0 ok, 2 bad input, 3 no path, 4 the few-shot store could not be written.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import statistics
import sys
from typing import List, Optional

from .config import add_config_arguments
from .core.errors import (
    GoalOccupiedError,
    InputError,
    NoPathError,
    PlanningError,
    SearchLimitError,
    StartOccupiedError,
)
from .guidance.store import StoreError

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_INPUT, EXIT_NO_PATH, EXIT_STORE = 0, 2, 3, 4
#: --cost-scaling default, per cell: Nav2's 3.0 per metre at 0.05 m cells.
CLI_COST_SCALING = 0.15

# Subcommands owned by other modules: name -> (module, help).
_DELEGATED = {
    "bench-search": ("illm_planner.benchmarks.bench_search", "Opt-A* speed and memory on paper-style maps"),
    "bench-guided": ("illm_planner.benchmarks.bench_guided", "guided (coarse) vs plain search, prompt building cost"),
    "evaluate": ("illm_planner.evaluation.evaluate", "reproduce the paper's tables and figures"),
    "demo": ("illm_planner.ros.demo", "run the ROS 2 node on a built-in map and call it"),
}


def _config_from_args(args):
    """The config the parameter flags given (:func:`illm_planner.config.add_config_arguments`) make."""
    from .config import PlannerConfig, config_changes_from_args, config_from_env, config_from_mapping
    changes = config_changes_from_args(args)
    base = config_from_env(PlannerConfig())
    if changes.get("waypoint_source") == "llm" and not (changes.get("llm_base_url") or base.llm_base_url):
        raise InputError("--waypoints llm needs --llm-url or ILLM_LLM_BASE_URL")
    return config_from_mapping(changes, base)


def _cell_policy(args, cfg):
    """The map policy of ``plan``: the config's, with the distances of the cell flags (one cell = 1)."""
    from .map_policy import MAX_INFLATION_CELLS, MapPolicy
    if not 0 <= args.inflate <= MAX_INFLATION_CELLS:
        raise InputError(f"--inflate must be 0..{MAX_INFLATION_CELLS} cells, got {args.inflate}")
    if args.cost_scaling is not None and not (args.cost_scaling >= 0 and args.cost_scaling < float("inf")):
        raise InputError(f"--cost-scaling must be a finite number >= 0, got {args.cost_scaling}")
    if args.inflation_radius and not (args.inflation_radius > 0 and args.inflation_radius < float("inf")):
        raise InputError(f"--inflation-radius must be a finite number of cells >= 0, got {args.inflation_radius}")
    return MapPolicy(occupied_threshold=cfg.occupied_threshold, allow_unknown=cfg.allow_unknown,
                     robot_radius=float(args.inflate), inflation_radius=args.inflation_radius,
                     cost_scaling_factor=CLI_COST_SCALING if args.cost_scaling is None else args.cost_scaling,
                     cost_weight=cfg.cost_weight)


# -- plan ----------------------------------------------------------------------
def _add_plan(sub):
    p = sub.add_parser("plan", help="plan on a map file", description=(
        "Plan on a MovingAI .map, a map_server .yaml or an .npy grid. Cells are (x, y) = (column, row)."))
    p.add_argument("--map", required=True, help="map file (.map, .yaml/.yml, .npy)")
    q = p.add_mutually_exclusive_group(required=True)
    q.add_argument("--start", nargs=2, type=int, metavar=("X", "Y"))
    q.add_argument("--scen", help="MovingAI .scen file: plan every problem in it")
    p.add_argument("--goal", nargs=2, type=int, metavar=("X", "Y"))
    p.add_argument("--limit", type=int, default=0, help="with --scen: first K problems only")
    p.add_argument("--tolerance", type=float, default=0.0, help="goal tolerance in cells")
    p.add_argument("--repeat", type=int, default=1, help="repeat each search R times, report the median")
    p.add_argument("--path", action="store_true", help="include the path cells")
    p.add_argument("--json", action="store_true", help="one JSON object per query")
    p.add_argument("--learn", action="store_true", help="after planning with the LLM, evaluate and store the episode")
    p.add_argument("--inflate", type=int, default=0, help="inflate obstacles by R cells")
    c = p.add_argument_group("soft inflation (cells; the node takes metres)")
    c.add_argument("--inflation-radius", type=float, default=0.0,
                   help="soft inflation (Nav2 inflation layer) out to this many cells; 0 (default): off")
    c.add_argument("--cost-scaling", type=float, default=None,
                   help="soft inflation decay per cell beyond --inflate (default 0.15)")
    g = p.add_argument_group("parameters (as the node's; distances of the node in metres are the cell flags above)")
    add_config_arguments(g, defaults={"smooth": False})  # off: `length` is the grid path's
    p.set_defaults(func=_run_plan)


def _queries(args, grid):
    if args.scen:
        from .core.maps import check_scenarios, load_scenarios
        scen = load_scenarios(args.scen)
        check_scenarios(scen, grid, args.scen, map_path=args.map)
        if args.limit:
            scen = scen[: args.limit]
        return [(s.start, s.goal, s.optimal) for s in scen]
    if args.goal is None:
        raise InputError("--start needs --goal")
    return [(tuple(args.start), tuple(args.goal), None)]


def _run_plan(args) -> int:
    from .core.maps import load_map
    if args.repeat < 1:
        raise InputError(f"--repeat must be >= 1, got {args.repeat}")
    if args.limit < 0:
        raise InputError(f"--limit must be >= 0 (0: every problem), got {args.limit}")
    cfg = _config_from_args(args)
    policy = _cell_policy(args, cfg)
    grid = policy.finish(load_map(args.map, **policy.grid_kwargs(1.0)), 1.0)
    queries = _queries(args, grid)
    # Imported once the map and the queries are good: a bad file is refused in a
    # fraction of a second, without loading the search kernels.
    from .core.search import warmup
    from .planner import IllmPlanner
    planner = IllmPlanner(cfg)
    warmup()
    worst = EXIT_OK
    for start, goal, optimal in queries:
        out = {"start": list(start), "goal": list(goal), "found": False, "length": None,
               "optimal": optimal, "expansions": None, "search_ms": None, "source": None,
               "fallback": None, "waypoints": [], "waypoints_raw": [], "waypoints_selected": [],
               "llm_ms": None, "stored": None, "cost": None, "min_clearance": None,
               "mean_clearance": None, "llm": None}
        try:
            times = []
            result = None
            # An LLM answer is not repeated: each call costs a round trip.
            reps = 1 if cfg.resolved_source == "llm" else args.repeat
            for _ in range(reps):
                result = planner.plan(grid, start, goal, tolerance=args.tolerance)
                times.append(result.search_ms)
            out.update(result.as_dict(), found=True, search_ms=round(statistics.median(times), 4))
            out["waypoints"] = out["waypoints_selected"]
            if args.path:
                out["path"] = result.path.tolist()
            if args.learn:
                outcome = planner.learn(grid, start, goal, result, tolerance=args.tolerance)
                out["stored"] = outcome.stored
                out["learn_reason"] = outcome.reason
        except (NoPathError, GoalOccupiedError, StartOccupiedError, SearchLimitError) as exc:
            out["error"] = str(exc)
            worst = max(worst, EXIT_NO_PATH if isinstance(exc, (NoPathError, SearchLimitError)) else EXIT_INPUT)
        except InputError as exc:
            out["error"] = str(exc)
            worst = max(worst, EXIT_INPUT)
        _print_plan(out, args)
    return worst


def _print_plan(out, args):
    if args.json:
        print(json.dumps(out), flush=True)
        return
    head = f"{tuple(out['start'])} -> {tuple(out['goal'])}"
    if not out["found"]:
        print(f"{head}: no path: {out.get('error')}", flush=True)
        return
    opt = ""
    if out["optimal"]:
        opt = f" (optimal {out['optimal']:.4f}, {100 * out['length'] / out['optimal']:.2f} %)"
    fb = f", fallback: {out['fallback']}" if out["fallback"] else ""
    costs = f", cost {out['cost']:.4f}" if out.get("cost") is not None and args.cost_weight else ""
    print(f"{head}: length {out['length']:.4f}{opt}{costs}, {out['expansions']} expansions, "
          f"{out['search_ms']:.3f} ms search, source {out['source']}, "
          f"{len(out['waypoints_selected'])} waypoint(s){fb}"
          + (f", llm {out['llm_ms']:.0f} ms" if out["llm_ms"] is not None else "")
          + (f" ({out['llm']['examples_used']} example(s), {out['llm']['prompt_tokens']} prompt tokens, "
             f"finish {out['llm']['finish_reason']})" if out.get("llm") else "")
          + (f", stored: {out['stored']}" if out["stored"] is not None else ""), flush=True)
    if args.path and "path" in out:
        print("path:", out["path"])


# -- train ---------------------------------------------------------------------
def _add_train(sub):
    p = sub.add_parser("train", help="fill the few-shot store by incremental learning", description=(
        "Plan on K generated training maps with the configured LLM (or, with --teacher coarse, with "
        "the built-in coarse source) and store every episode that passes the length/time/memory "
        "thresholds; the store keeps the newest `capacity` episodes."))
    p.add_argument("--maps", type=int, default=10)
    p.add_argument("--size", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--family", choices=("lines", "cross", "bars"), default="lines")
    p.add_argument("--teacher", choices=("llm", "coarse"), default="llm",
                   help="who proposes waypoints: the LLM, or the coarse planner (no LLM needed)")
    add_config_arguments(p, ("store_path", "store_capacity", "theta_length", "theta_time", "theta_memory",
                             "llm_base_url", "llm_model", "llm_timeout", "llm_context_tokens", "llm_max_tokens",
                             "llm_response_format", "llm_prompt_throughput"))
    p.set_defaults(func=_run_train)


def _run_train(args) -> int:
    from .core.search import warmup
    from .evaluation.generate import make_problem
    from .planner import IllmPlanner
    from .train import coarse_episode
    if args.maps < 1 or args.size < 20:
        raise InputError("--maps must be >= 1 and --size >= 20")
    if not args.store_path:
        raise InputError("train needs --store FILE (the few-shot store to fill)")
    cfg = _config_from_args(args)
    if args.teacher == "llm" and not cfg.llm_base_url:
        raise InputError("--teacher llm needs --llm-url or ILLM_LLM_BASE_URL (or use --teacher coarse)")
    planner = IllmPlanner(cfg)
    warmup()
    stored = 0
    for i in range(args.maps):
        prob = make_problem(args.family, args.size, args.seed + i)
        grid = prob.to_grid()
        if args.teacher == "coarse":
            outcome = coarse_episode(planner, grid, prob.start, prob.goal)
        else:
            result = planner.plan(grid, prob.start, prob.goal, source="llm")
            if result.source != "llm":
                print(f"map {i + 1}/{args.maps} (seed {args.seed + i}): skipped, {result.fallback}", flush=True)
                continue
            outcome = planner.learn(grid, prob.start, prob.goal, result)
        stored += outcome.stored
        size = outcome.store_size if outcome.store_size is not None else len(planner.store)
        print(f"map {i + 1}/{args.maps} (seed {args.seed + i}): {'stored' if outcome.stored else 'rejected'}"
              f" - {outcome.reason}; store holds {size}", flush=True)
    print(f"{stored} of {args.maps} episodes stored in {args.store_path}", flush=True)
    return EXIT_OK


# -- main ----------------------------------------------------------------------
def build_parser(command: Optional[str] = None) -> argparse.ArgumentParser:
    """The ``illm-planner`` parser.

    Parameters
    ----------
    command : str, optional
        The subcommand about to run: only its module is imported among the
        delegated ones (``bench-search`` loads the search kernels, a second
        that ``plan`` refusing a bad map file should not pay). None imports
        them all.
    """
    parser = argparse.ArgumentParser(prog="illm-planner", description=__doc__.split("\n")[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_plan(sub)
    _add_train(sub)
    for name, (module, help_text) in _DELEGATED.items():
        p = sub.add_parser(name, help=help_text)
        if command is not None and name != command:
            continue
        try:
            mod = importlib.import_module(module)
        except ImportError as exc:  # pragma: no cover - a missing optional part
            p.set_defaults(func=lambda a, exc=exc, name=name: _missing(name, exc))
            continue
        mod.add_arguments(p)
        p.set_defaults(func=mod.run)
    return parser


def _missing(name, exc) -> int:
    print(f"illm-planner {name}: unavailable ({exc})", file=sys.stderr)
    return EXIT_INPUT


def main(argv: Optional[List[str]] = None) -> int:
    words = sys.argv[1:] if argv is None else argv
    parser = build_parser(next((w for w in words if not w.startswith("-")), ""))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"illm-planner {args.command}: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except StoreError as exc:
        # Not "no path": the plan may be fine, the store could not be written.
        print(f"illm-planner {args.command}: few-shot store: {exc}", file=sys.stderr)
        return EXIT_STORE
    except PlanningError as exc:
        print(f"illm-planner {args.command}: {exc}", file=sys.stderr)
        return EXIT_NO_PATH
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
