"""``illm-planner evaluate``: the paper's tables and figures, measured on this machine.

One run puts the methods side by side on the same seeded problems:

==============  ==============================================================
``A*``          textbook A*, linear OPEN and CLOSED lists, plain Python
                (:func:`~illm_planner.evaluation.methods.linear_astar`), time-limited
``Opt-A*``      :func:`~illm_planner.core.search.plan_path`, plain (optimal) mode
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
import json
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from ..config import ConfigError
from ..core.errors import InputError, PlanningError
from .catalog import (
    ABLATION_METHODS,
    LABELS,
    MAIN_METHODS,
    METHODS,
    SELECTION_COUNTS,
    SELECTION_STRATEGIES,
)
from .runner import build_tasks, execute, ordered_rows, path_stats, run_task
from .settings import EvalConfig, add_arguments, config_from_args
from .tables import print_summary, write_outputs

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
    return ordered_rows(list(merged.values())), list(examples.values())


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
    if getattr(args, "family", None) == "corridors":
        from .corridors import run_corridors
        return run_corridors(cfg.sizes, cfg.runs, cfg.seed, cfg.out)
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
    """Run ``evaluate`` as a stand-alone program (``python -m illm_planner.evaluation.evaluate``)."""
    parser = argparse.ArgumentParser(prog="illm-planner evaluate", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
