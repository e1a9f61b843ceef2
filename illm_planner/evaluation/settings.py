"""``EvalConfig``: everything one evaluation run depends on, and the CLI flags that build it."""

import argparse
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple

from ..config import ConfigError, PlannerConfig, add_config_arguments, config_changes_from_args, config_from_mapping
from ..guidance.registry import SOURCES as REGISTERED
from ..guidance.registry import make_source
from ..guidance.simulated import SimulatedParams
from .catalog import (
    ABLATION_METHODS,
    DEFAULT_PY_TIMEOUT,
    DEFAULT_SIZES,
    LABELS,
    MAIN_METHODS,
    METHODS,
    PY_METHODS,
    SELECTION_METHODS,
    SOURCES,
)

#: The LLM settings of the llm source: the node's parameters of the same names.
_LLM_SETTINGS = ("llm_base_url", "llm_model", "llm_timeout", "llm_context_tokens", "llm_response_format",
                 "llm_max_tokens", "store_path")

@dataclass(frozen=True)
class EvalConfig:
    """Everything one evaluation run depends on (written to ``config.json``)."""

    families: Tuple[str, ...] = ("lines",)
    sizes: Tuple[int, ...] = DEFAULT_SIZES
    runs: int = 30
    methods: Tuple[str, ...] = METHODS
    source: str = "coarse"
    jobs: int = 1
    out: str = "out/eval"
    seed: int = 0
    astar_timeout: float = DEFAULT_PY_TIMEOUT
    py_timeout: float = DEFAULT_PY_TIMEOUT
    py_runs: int = 0
    astar_runs: int = 0
    give_up: float = 0.5
    time_limit: float = 600.0
    top_k: int = 100
    scen: Optional[str] = None
    simulated: SimulatedParams = SimulatedParams()
    llm_base_url: str = ""
    llm_model: str = ""
    llm_timeout: float = 60.0
    llm_concurrency: int = 1
    llm_cache: str = ""
    llm_context_tokens: int = 8192
    llm_response_format: str = "auto"
    llm_max_tokens: int = 1024
    run_id: str = ""
    store_path: str = ""
    figures: bool = True
    progress: bool = True

    @property
    def py_run_count(self) -> int:
        """Runs per size LLM-A* (py) and w/o Opt-A* get (0 in the flag: all)."""
        return self.runs if self.py_runs <= 0 else min(self.py_runs, self.runs)

    @property
    def astar_run_count(self) -> int:
        """Runs per size the plain-Python A* gets (0 in the flag: as LLM-A* (py))."""
        return self.py_run_count if self.astar_runs <= 0 else min(self.astar_runs, self.runs)

    def run_count(self, method: str) -> int:
        """Problems per size ``method`` runs on."""
        if method == "astar":
            return self.astar_run_count
        return self.py_run_count if method in PY_METHODS else self.runs

    def source_label(self) -> str:
        """How the tables name the waypoint source (its :meth:`~WaypointSource.describe`)."""
        return make_source(self.source, source_settings(self)).describe()

    @property
    def uses_llm(self) -> bool:
        """The source asks an LLM (so the run needs a server, and the store and w/o IncL apply)."""
        return REGISTERED[self.source].uses_llm


@dataclass(frozen=True)
class SourceSettings(PlannerConfig):
    """The settings the registered sources read: the planner's, with the run's LLM values.

    Attributes
    ----------
    simulated : SimulatedParams
        The ``simulated`` source's parameters.
    """

    simulated: SimulatedParams = SimulatedParams()


def source_settings(cfg: EvalConfig) -> SourceSettings:
    """What every source of the run is built from (the coarse source keeps the planner's defaults)."""
    return SourceSettings(llm_base_url=cfg.llm_base_url, llm_model=cfg.llm_model, llm_timeout=cfg.llm_timeout,
                          store_path=cfg.store_path,
                          llm_context_tokens=cfg.llm_context_tokens, llm_max_tokens=cfg.llm_max_tokens,
                          llm_response_format=cfg.llm_response_format, top_k=cfg.top_k,
                          simulated=cfg.simulated)


def _parse_sizes(text: str) -> Tuple[int, ...]:
    sizes = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        if ":" in part:  # start:stop:step, stop included
            bits = part.split(":")
            if len(bits) != 3:
                raise ConfigError(f"--sizes range {part!r} must be start:stop:step")
            a, b, c = (int(v) for v in bits)
            if c <= 0:
                raise ConfigError(f"--sizes range {part!r}: step must be > 0")
            sizes.extend(range(a, b + 1, c))
            continue
        try:
            sizes.append(int(part))
        except ValueError:
            raise ConfigError(f"--sizes: {part!r} is not an integer map size") from None
    if not sizes:
        raise ConfigError("--sizes: give at least one map size, e.g. 50,100,150")
    from .generate import MIN_SIZE
    bad = [s for s in sizes if s < MIN_SIZE]
    if bad:
        raise ConfigError(f"--sizes: map sizes must be >= {MIN_SIZE}, got {bad}")
    return tuple(sorted(set(sizes)))


def _parse_methods(text: str) -> Tuple[str, ...]:
    if text is None or str(text).strip().lower() in ("", "all"):
        return METHODS
    by_name = {v.lower(): k for k, v in LABELS.items()}
    by_name.update({k: k for k in LABELS})
    groups = {"main": MAIN_METHODS, "ablation": ABLATION_METHODS, "selection": SELECTION_METHODS}
    chosen = []
    for part in str(text).split(","):
        p = part.strip().lower()
        if not p:
            continue
        if p in groups:
            chosen.extend(groups[p])
        elif p in by_name or p.replace("-", "_") in by_name:
            chosen.append(by_name.get(p) or by_name[p.replace("-", "_")])
        else:
            raise ConfigError(f"--methods: unknown method {part.strip()!r}; choose from "
                              f"{', '.join(k for k in LABELS if not k.startswith('sel_'))}, "
                              f"main, ablation, selection, all")
    # Opt-A* is the reference every path length is measured against.
    chosen = set(chosen) | {"opt"}
    return tuple(k for k in METHODS if k in chosen)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``evaluate`` flags to ``parser``."""
    g = parser.add_argument_group("workload")
    g.add_argument("--family", default="lines", choices=("lines", "cross", "bars", "all", "corridors"),
                   help="map family (default lines; all = lines, cross and bars; corridors: the "
                        "cost-aware table, clearance and length with and without costs)")
    g.add_argument("--sizes", default=",".join(map(str, DEFAULT_SIZES)),
                   help="comma list of edge lengths N, or start:stop:step (default 50..450 step 50)")
    g.add_argument("--runs", type=int, default=30, help="problems per size (default 30)")
    g.add_argument("--seed", type=int, default=0, help="base seed; run r uses problem seed SEED + r")
    g.add_argument("--scen", metavar="FILE", default=None,
                   help="MovingAI .scen file (its .map next to it) instead of the map families; "
                        "--runs problems evenly spread over the file")
    m = parser.add_argument_group("methods")
    m.add_argument("--methods", default="all",
                   help="comma list of: " + ", ".join(k for k in LABELS if not k.startswith("sel_"))
                        + "; or main, ablation, selection, all (default). Opt-A* always runs.")
    m.add_argument("--source", default="coarse", choices=SOURCES,
                   help="waypoint source of the guided methods (default coarse; simulated is an "
                        "LLM stand-in, not an LLM)")
    m.add_argument("--astar-timeout", type=float, default=DEFAULT_PY_TIMEOUT,
                   help="seconds per run for the plain-Python A* (default 60; the paper used 600)")
    m.add_argument("--py-timeout", type=float, default=DEFAULT_PY_TIMEOUT,
                   help="seconds per run for LLM-A* (py) and w/o Opt-A* (default 60)")
    m.add_argument("--py-runs", type=int, default=0,
                   help="run the plain-Python methods on only the first K problems per size "
                        "(default 0: all)")
    m.add_argument("--astar-runs", type=int, default=0,
                   help="run the plain-Python A* on only the first K problems per size "
                        "(default 0: as --py-runs)")
    m.add_argument("--give-up", type=float, default=0.5,
                   help="a plain-Python method is not run on larger sizes once this fraction of "
                        "its runs at one size hit the time limit (default 0.5)")
    m.add_argument("--time-limit", type=float, default=600.0,
                   help="seconds per run for the compiled searches (default 600)")
    m.add_argument("--top-k", type=int, default=100, help="iLLM-A* delayed-update k (default 100)")
    s = parser.add_argument_group("simulated source (an LLM stand-in, not an LLM)")
    s.add_argument("--sim-noise", type=float, default=SimulatedParams.noise,
                   help="std of the waypoint offset, fraction of N (default %(default)s)")
    s.add_argument("--sim-outlier", type=float, default=SimulatedParams.p_outlier,
                   help="probability a waypoint is an outlier (default %(default)s)")
    s.add_argument("--sim-redundant", type=float, default=SimulatedParams.p_redundant,
                   help="probability of one redundant waypoint (default %(default)s)")
    llm = parser.add_argument_group("llm source")
    # The node's parameters, names and checks (illm_planner.config); a longer timeout by default.
    add_config_arguments(llm, _LLM_SETTINGS, defaults={
        **{name: getattr(PlannerConfig(), name) for name in _LLM_SETTINGS},
        "llm_base_url": os.environ.get("ILLM_LLM_BASE_URL", ""), "llm_model": os.environ.get("ILLM_LLM_MODEL", ""),
        "llm_timeout": 60.0})
    llm.add_argument("--llm-concurrency", type=int, default=1,
                     help="LLM requests in flight at once (default 1; a server with parallel slots takes more)")
    llm.add_argument("--llm-cache", default="",
                     help="answer cache directory (default OUT/llm_cache): a rerun, an interrupted run "
                          "resumed with the same flags, or another --out reusing it asks nothing twice")
    o = parser.add_argument_group("output")
    o.add_argument("--tabulate", nargs="+", metavar="DIR", default=None,
                   help="run nothing: rebuild the tables and figures from the runs.csv of earlier "
                        "--out directories (for a (family, N, run, method) in several, the last "
                        "one wins); give the flags those runs were made with")
    o.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    o.add_argument("--out", default="out/eval", help="output directory (default out/eval)")
    o.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    o.add_argument("--quiet", action="store_true", help="no progress bar")


def _matplotlib_available() -> bool:
    try:
        import matplotlib  # noqa: F401 - the `plot` extra
    except ImportError:
        return False
    return True


def config_from_args(args: argparse.Namespace) -> EvalConfig:
    """Validate the parsed flags into an :class:`EvalConfig`.

    Raises
    ------
    ConfigError
        Naming the flag and the reason.
    """
    problems = []
    if args.runs < 1:
        problems.append(f"--runs must be >= 1, got {args.runs}")
    if args.jobs < 1:
        problems.append(f"--jobs must be >= 1, got {args.jobs}")
    if args.seed < 0:
        problems.append(f"--seed must be >= 0, got {args.seed}")
    for flag in ("astar_timeout", "py_timeout", "time_limit"):
        v = getattr(args, flag)
        if not (math.isfinite(v) and v > 0):
            problems.append(f"--{flag.replace('_', '-')} must be a positive number of seconds, got {v}")
    if args.top_k < 1:
        problems.append(f"--top-k must be >= 1, got {args.top_k}")
    if args.py_runs < 0:
        problems.append(f"--py-runs must be >= 0, got {args.py_runs}")
    if not (0 < args.give_up <= 1):
        problems.append(f"--give-up must be a fraction in (0, 1], got {args.give_up}")
    if args.astar_runs < 0:
        problems.append(f"--astar-runs must be >= 0, got {args.astar_runs}")
    for flag in ("sim_noise", "sim_outlier", "sim_redundant"):
        v = getattr(args, flag)
        if not (math.isfinite(v) and v >= 0) or (flag != "sim_noise" and v > 1):
            problems.append(f"--{flag.replace('_', '-')} out of range: {v}")
    if REGISTERED[args.source].uses_llm and not (args.llm_base_url and args.llm_model):
        problems.append(f"--source {args.source} needs --llm-url and --model (or ILLM_LLM_BASE_URL / ILLM_LLM_MODEL)")
    if args.scen is not None and not Path(args.scen).is_file():
        problems.append(f"--scen: no such file {args.scen!r}")
    if args.llm_concurrency < 1:
        problems.append(f"--llm-concurrency must be >= 1, got {args.llm_concurrency}")
    try:
        config_from_mapping(config_changes_from_args(args, _LLM_SETTINGS))
    except ConfigError as exc:
        problems.append(str(exc))
    if args.store_path and not REGISTERED[args.source].uses_llm:
        problems.append("--store only applies to a source that asks an LLM (--source llm)")
    try:
        sizes = _parse_sizes(args.sizes)
    except ConfigError as exc:
        problems.append(str(exc))
        sizes = DEFAULT_SIZES
    try:
        methods = _parse_methods(args.methods)
    except ConfigError as exc:
        problems.append(str(exc))
        methods = METHODS
    if not args.no_figures and not _matplotlib_available():
        # Said now, not after the whole run when the figures are drawn.
        problems.append("the figures need matplotlib, which is not installed: "
                        "pip install 'illm_planner[plot]', or pass --no-figures for the tables alone")
    if problems:
        raise ConfigError("invalid evaluate options: " + "; ".join(problems))
    families = ("lines", "cross", "bars") if args.family in ("all", "corridors") else (args.family,)
    return EvalConfig(
        families=families, sizes=sizes, runs=args.runs, methods=methods, source=args.source,
        jobs=args.jobs, out=args.out, seed=args.seed, astar_timeout=args.astar_timeout,
        py_timeout=args.py_timeout, py_runs=args.py_runs, astar_runs=args.astar_runs,
        give_up=args.give_up, time_limit=args.time_limit,
        top_k=args.top_k, scen=args.scen,
        simulated=SimulatedParams(noise=args.sim_noise, p_outlier=args.sim_outlier,
                                  p_redundant=args.sim_redundant),
        llm_base_url=args.llm_base_url, llm_model=args.llm_model, llm_timeout=args.llm_timeout,
        llm_concurrency=args.llm_concurrency,
        llm_cache=args.llm_cache or str(Path(args.out) / "llm_cache"),
        llm_context_tokens=args.llm_context_tokens, llm_response_format=args.llm_response_format,
        llm_max_tokens=args.llm_max_tokens, run_id=f"{os.getpid()}-{time.time_ns()}",
        store_path=args.store_path, figures=not args.no_figures, progress=not args.quiet)

