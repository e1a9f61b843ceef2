"""PNG figures of ``illm-planner evaluate`` (matplotlib, Agg backend, no display).

* ``time_vs_n_<family>.png`` / ``memory_vs_n_<family>.png``: mean search
  time and peak memory against N per method, log scale (the paper's time
  and memory figure); sizes where a method hit its limit are left out.
* ``cdf_path_<family>.png``: CDF of the path length (% of optimal) of the
  guided methods over every run (the paper's CDF figure).
* ``example_<family>.png``: one problem with its waypoints and the paths of
  Opt-A*, LLM-A* and iLLM-A*.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List

import numpy as np

__all__ = ["write_figures"]
from ..guidance.registry import SOURCES
from .catalog import LABELS, MAIN_METHODS
from .generate import make_problem
from .runner import load_scen
from .tables import aggregate

_STYLE = {
    "astar": ("tab:gray", "s"), "opt": ("tab:blue", "o"), "llm": ("tab:orange", "^"),
    "llm_py": ("tab:red", "v"), "illm": ("tab:green", "D"), "wo_incl": ("tab:olive", "x"),
    "wo_wds": ("tab:purple", "P"), "wo_opt": ("tab:brown", "*"), "planner": ("tab:cyan", "h"),
}


def _plt():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def write_figures(cfg, rows: List[dict], examples: List[dict], out: Path) -> List[str]:
    """Write every figure into ``out``; return the file names written."""
    plt = _plt()
    out = Path(out)
    agg = aggregate(rows)
    fams = sorted({r["family"] for r in rows})
    written = []
    methods = [m for m in MAIN_METHODS + ("wo_wds", "wo_opt") if m in cfg.methods]
    src = SOURCES[cfg.source].label
    for fam in fams:
        sizes = sorted({n for (f, n, _) in agg if f == fam})
        for metric, key, ylabel, scale in (("time", "time_mean", "search time (s)", 1.0),
                                           ("memory", "mem_mean", "peak memory (MB)", 1e-6)):
            fig, ax = plt.subplots(figsize=(6.4, 4.4))
            for m in methods:
                pts = [(n, agg[(fam, n, m)][key] * scale) for n in sizes
                       if (fam, n, m) in agg and not agg[(fam, n, m)]["unfinished"]
                       and not agg[(fam, n, m)]["partial"]
                       and agg[(fam, n, m)][key]]
                if pts:
                    c, mk = _STYLE.get(m, ("black", "."))
                    ax.plot(*zip(*pts), marker=mk, color=c, label=LABELS[m])
            ax.set_yscale("log")
            ax.set_xlabel("map size N")
            ax.set_ylabel(ylabel)
            ax.set_title(f"{fam}: {metric} vs N ({src})", fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
            name = f"{metric}_vs_n_{fam}.png"
            fig.tight_layout()
            fig.savefig(out / name, dpi=110)
            plt.close(fig)
            written.append(name)

        fig, ax = plt.subplots(figsize=(6.4, 4.4))
        for m in [m for m in ("llm", "llm_py", "illm", "planner", "wo_wds", "wo_opt")
                  if m in cfg.methods]:
            v = np.sort([r["pct"] for r in rows if r["family"] == fam and r["method"] == m
                         and r["status"] == "ok"])
            if len(v):
                c, _ = _STYLE.get(m, ("black", "."))
                ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", color=c,
                        label=f"{LABELS[m]} (n={len(v)})")
        ax.set_xlabel("path length (% of optimal)")
        ax.set_ylabel("fraction of runs")
        ax.set_title(f"{fam}: CDF of path length, N = {sizes[0]}..{sizes[-1]} ({src})", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        name = f"cdf_path_{fam}.png"
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(name)

    for ex in examples:
        name = _example(plt, cfg, ex, out, src, LABELS)
        if name:
            written.append(name)
    return written


def _example(plt, cfg, ex: Dict, out: Path, src: str, labels) -> str:
    if cfg.scen:
        blocked = load_scen(cfg.scen)[0].blocked
    else:
        blocked = make_problem(ex["family"], ex["n"], ex["seed"]).blocked
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    ax.imshow(blocked, cmap="Greys", interpolation="nearest", origin="upper")
    for m, style in (("opt", ("tab:blue", "-")), ("llm", ("tab:orange", "--")),
                     ("llm_py", ("tab:red", ":")), ("illm", ("tab:green", "-")),
                     ("planner", ("tab:cyan", "-."))):
        p = ex["paths"].get(m)
        if p:
            p = np.asarray(p)
            ax.plot(p[:, 0], p[:, 1], style[1], color=style[0], lw=1.4, label=labels[m])
    if ex["valid"]:
        v = np.asarray(ex["valid"])
        ax.scatter(v[:, 0], v[:, 1], s=40, facecolors="none", edgecolors="tab:purple",
                   label="waypoints (all valid)")
    if ex["selected"]:
        s = np.asarray(ex["selected"])
        ax.scatter(s[:, 0], s[:, 1], s=40, marker="x", color="tab:green", label="selected")
    ax.scatter(*ex["start"], s=60, marker="o", color="black", zorder=5, label="start")
    ax.scatter(*ex["goal"], s=80, marker="*", color="black", zorder=5, label="goal")
    ax.set_title(f"{ex['family']} N={ex['n']} seed {ex['seed']} ({src})", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    name = f"example_{ex['family']}.png"
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name
