"""Aggregating the measured rows and writing the tables (Markdown and CSV) and the summary."""

import csv
import dataclasses
import json
import sys
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from .catalog import (
    ABLATION_LABELS,
    ABLATION_METHODS,
    LABELS,
    MAIN_METHODS,
    PAPER_METHODS,
    PAPER_TEXT,
    PY_METHODS,
    SELECTION_COUNTS,
    SELECTION_METHODS,
    SELECTION_STRATEGIES,
    paper_table,
)
from .runner import clock_text, family_code
from .settings import EvalConfig


def aggregate(rows: Iterable[dict]) -> Dict[Tuple[str, int, str], dict]:
    """Per (family, n, method): counts and mean / std / max of the metrics."""
    groups: Dict[Tuple[str, int, str], List[dict]] = {}
    for r in rows:
        groups.setdefault((r["family"], r["n"], r["method"]), []).append(r)
    out = {}
    for key, rs in groups.items():
        ok = [r for r in rs if r["status"] == "ok"]
        st = {s: sum(1 for r in rs if r["status"] == s)
              for s in ("ok", "timeout", "skipped", "excluded", "fail", "n/a")}
        a = {"runs": len(rs), **{f"n_{k.replace('/', '')}": v for k, v in st.items()},
             "runs_ok": sorted(r["run"] for r in ok)}

        def stat(name, fn=np.mean, src=ok):
            vals = [r[name] for r in src if r.get(name) is not None]
            return float(fn(vals)) if vals else None
        a["pct_mean"] = stat("pct")
        a["pct_std"] = stat("pct", lambda v: np.std(v, ddof=1) if len(v) > 1 else 0.0)
        a["pct_max"] = stat("pct", np.max)
        a["time_mean"] = stat("time_s")
        a["time_median"] = stat("time_s", np.median)
        a["mem_mean"] = stat("mem_bytes")
        a["exp_mean"] = stat("expansions")
        a["wp_used_mean"] = stat("wp_used")
        a["wp_valid_mean"] = stat("wp_valid", src=rs)
        a["source_ms_mean"] = stat("source_ms", src=rs)
        a["llm_ms_mean"] = stat("llm_ms", src=rs)
        # Runs that hit the limit count as the limit: a lower bound of the mean.
        attempted = [r["time_s"] for r in ok] + [r["limit_s"] for r in rs
                                                  if r["status"] == "timeout" and r.get("limit_s")]
        a["time_lb"] = float(np.mean(attempted)) if attempted and st["timeout"] else None
        # The paper's "---": no run of the size finished within the limit.
        a["unfinished"] = st["ok"] == 0 and st["timeout"] + st["skipped"] > 0
        a["partial"] = st["ok"] > 0 and st["timeout"] + st["skipped"] > 0
        out[key] = a
    return out


def _fmt_time(v) -> str:
    if v is None:
        return "---"
    if v >= 100:
        return f"{v:.1f}"
    if v >= 0.01:
        return f"{v:.3f}".rstrip("0").rstrip(".") if v < 1 else f"{v:.2f}"
    return f"{v:.2g}" if v >= 1e-4 else f"{v:.1e}"


def _fmt(v, digits=2) -> str:
    return "---" if v is None else f"{v:.{digits}f}"


def _cell(a: Optional[dict], metric: str) -> str:
    if a is None:
        return "n/a"
    if a["n_na"] == a["runs"]:
        return "n/a"
    if a["n_excluded"] == a["runs"]:
        return "not run"
    if a["unfinished"]:
        return "---"
    if a["n_ok"] == 0:
        return "fail"
    v = a[{"time": "time_mean", "memory": "mem_mean", "pct": "pct_mean", "std": "pct_std",
           "max": "pct_max", "exp": "exp_mean"}[metric]]
    if metric == "time" and a["partial"] and a["time_lb"] is not None:
        # Some runs hit the limit: their mean is at least this.
        return ">= " + _fmt_time(a["time_lb"])
    if metric == "time":
        s = _fmt_time(v)
    elif metric == "memory":
        s = _fmt(None if v is None else v / 1e6, 3 if v is not None and v < 1e6 else 2)
    elif metric == "exp":
        s = "---" if v is None else f"{v:.0f}"
    else:
        s = _fmt(v)
    if a["partial"]:
        s += " (" + ", ".join(t for t in (f"{a['n_timeout']} t/o" if a["n_timeout"] else "",
                                          f"{a['n_skipped']} not run" if a["n_skipped"] else "") if t) + ")"
    if a["n_fail"]:
        s += f" ({a['n_fail']} failed)"
    return s


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def _csv_num(v):
    return "" if v is None else (f"{v:.6g}" if isinstance(v, float) else v)


def _sizes_of(agg, family) -> List[int]:
    return sorted({n for (f, n, _) in agg if f == family})


def speedup(rows, family, n, fast="illm", slow="llm_py", limits=None,
            stat=np.mean) -> Tuple[Optional[float], str]:
    """``stat(time of slow) / stat(time of fast)`` over the problems both ran (stat: mean).

    A run of ``slow`` that hit its time limit counts as the limit, and the
    ratio becomes a lower bound, written ``>= R``.

    Returns
    -------
    (float or None, str)
        The ratio (None when there is no common problem) and its text.
    """
    by: Dict[int, Dict[str, float]] = {}
    for r in rows:
        if r["family"] != family or r["n"] != n or r["method"] not in (fast, slow):
            continue
        lim = r.get("limit_s") or (limits or {}).get(slow)
        if r["status"] == "ok":
            by.setdefault(r["run"], {})[r["method"]] = r["time_s"]
        elif r["status"] == "timeout" and r["method"] == slow and lim:
            by.setdefault(r["run"], {})[slow] = -lim  # negative: a lower bound
    both = [v for v in by.values() if fast in v and slow in v]
    if not both:
        return None, "n/a"
    tf = float(stat([v[fast] for v in both]))
    bound = any(v[slow] < 0 for v in both)
    ratio = float(stat([abs(v[slow]) for v in both])) / tf if tf > 0 else None
    if ratio is None:
        return None, "n/a"
    return ratio, (">= " if bound else "") + _fmt_ratio(ratio)


def _fmt_ratio(r: Optional[float]) -> str:
    if r is None:
        return "n/a"
    return f"{r:,.0f}x" if r >= 100 else f"{r:.1f}x"


def write_outputs(cfg: EvalConfig, rows: List[dict], examples: List[dict], out: Path,
                  wall_s: float) -> dict:
    """Write every table (Markdown + CSV), ``runs.csv``, ``config.json``; return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    agg = aggregate(rows)
    fams = sorted({r["family"] for r in rows}, key=lambda f: (family_code(f), f))
    src = cfg.source_label()
    limits = {"astar": cfg.astar_timeout, "llm_py": cfg.py_timeout, "wo_opt": cfg.py_timeout}
    py_note = ""
    fewer = [(LABELS[m], cfg.run_count(m)) for m in PY_METHODS
             if m in cfg.methods and cfg.run_count(m) < cfg.runs]
    if fewer:
        py_note = (" " + ", ".join(f"{lab} ran on the first {k}" for lab, k in fewer)
                   + f" of the {cfg.runs} problems per size; speedups compare the same problems.")
    notes = (f"Waypoint source: {src}.\n\n"
             f"{cfg.runs} problems per size (seeds {cfg.seed}..{cfg.seed + cfg.runs - 1}). "
             f"Search time: mean seconds of search (waypoint generation excluded). "
             f"Memory: mean tracemalloc peak (MB = 10^6 bytes) of a separate traced run, the same "
             f"accounting for every method (numpy arrays included). Path length: % of the Opt-A* "
             f"length. Time limits: A* {cfg.astar_timeout:g} s, LLM-A* (py) / w/o Opt-A* "
             f"{cfg.py_timeout:g} s per run (the paper: 10 min); \"---\": no run of the size "
             f"finished in time; \">= t\": some did not, counted as the limit (their other cells "
             f"say how many, \"t/o\", and how many were then not run); once {cfg.give_up:g} of "
             f"a method's runs at a size hit the limit it is not run on larger sizes.{py_note} "
             f"LLM-A* = compiled search, all "
             f"waypoints, whole OPEN re-scored on each target switch; LLM-A* (py) = the same "
             f"algorithm in plain Python with LLM-A*'s data structures. "
             f"The paper's setting: binary maps (cost_weight 0) and grid paths (smoothing off); "
             f"`evaluate --family corridors` shows costs and smoothing.")
    md = [f"# illm-planner evaluate\n\n{notes}\n"]

    # runs.csv: everything measured
    cols = ["family", "n", "run", "seed", "method", "label", "status", "length", "pct", "time_s",
            "mem_bytes", "core_mem_bytes", "expansions", "wp_raw", "wp_valid", "wp_used",
            "wp_reached", "source", "source_ms", "llm_ms", "examples_used", "prompt_tokens", "finish_reason",
            "scen_optimal", "limit_s", "error"]
    _write_csv(out / "runs.csv", cols, [[_csv_num(r.get(c)) for c in cols] for r in rows])

    summary = {"families": {}, "source": src}
    planner_ran = any(r["method"] == "planner" and r["status"] == "ok" for r in rows)
    main_methods = [m for m in MAIN_METHODS if m in cfg.methods and (m != "planner" or planner_ran)]
    for fam in fams:
        sizes = _sizes_of(agg, fam)
        # -- main results (paper's Table main results / cross / bars)
        header = ["N"] + [f"{blk} {LABELS[m]}" for blk in ("Time (s)", "Memory (MB)", "Path (%)")
                          for m in main_methods]
        mrows, crows = [], []
        for n in sizes:
            cells = [str(n)]
            csvr = [n]
            for metric in ("time", "memory", "pct"):
                for m in main_methods:
                    a = agg.get((fam, n, m))
                    cells.append(_cell(a, metric))
                    key = {"time": "time_mean", "memory": "mem_mean", "pct": "pct_mean"}[metric]
                    if a is None or a["unfinished"]:
                        csvr.append("")
                    elif metric == "time" and a["partial"] and a["time_lb"] is not None:
                        csvr.append(">=" + str(_csv_num(a["time_lb"])))
                    else:
                        csvr.append(_csv_num(a[key]))
            mrows.append(cells)
            crows.append(csvr)
        _write_csv(out / f"main_{fam}.csv", header, crows)
        title = f"## Main results: {fam}"
        tbl = _md_table(header, mrows)
        (out / f"main_{fam}.md").write_text(f"{title}\n\n{notes}\n\n{tbl}\n")
        md.append(f"{title}\n\nWaypoint source: {src}.\n\n{tbl}\n")

        # -- details: expansions, failures, waypoints, source time
        dh = ["N", "method", "ok", "timeout", "skipped", "not run", "failed", "expansions",
              "path max (%)",
              "waypoints valid", "waypoints used", "source ms", "LLM ms"]
        drows = []
        for n in sizes:
            for m in cfg.methods:
                a = agg.get((fam, n, m))
                if a is None:
                    continue
                drows.append([n, LABELS[m], a["n_ok"], a["n_timeout"], a["n_skipped"],
                              a["n_excluded"] + a["n_na"], a["n_fail"],
                              _fmt(a["exp_mean"], 0), _fmt(a["pct_max"]), _fmt(a["wp_valid_mean"], 1),
                              _fmt(a["wp_used_mean"], 1), _fmt(a["source_ms_mean"], 2),
                              _fmt(a["llm_ms_mean"], 1)])
        _write_csv(out / f"details_{fam}.csv", dh, drows)
        (out / f"details_{fam}.md").write_text(f"## Details: {fam}\n\nWaypoint source: {src}.\n\n"
                                               + _md_table(dh, drows) + "\n")

        # -- robustness: path length std (and mean, max)
        rmethods = [m for m in ("illm", "llm_py", "llm") if m in cfg.methods]
        rh = ["Method"] + [str(n) for n in sizes]
        rrows = [[LABELS[m]] + [_cell(agg.get((fam, n, m)), "std") for n in sizes] for m in rmethods]
        rrows += [[LABELS[m] + " max"] + [_cell(agg.get((fam, n, m)), "max") for n in sizes]
                  for m in rmethods]
        _write_csv(out / f"robustness_{fam}.csv", rh, rrows)
        t = (f"## Path length std (%), {fam} (sample std over runs; 'max' rows: worst run)\n\n"
             f"Waypoint source: {src}.\n\n" + _md_table(rh, rrows) + "\n")
        (out / f"robustness_{fam}.md").write_text(t)
        md.append(t)

        # -- ablation (paper's Table ablation)
        ah = ["Metric", "Method"] + [str(n) for n in sizes]
        arows = []
        for metric, name in (("pct", "Path Length (%)"), ("time", "Search Time (s)"),
                             ("memory", "Memory (MB)")):
            for m in ABLATION_METHODS:
                lab = ABLATION_LABELS[m]
                if m not in cfg.methods:
                    arows.append([name, lab] + ["not run"] * len(sizes))
                    continue
                arows.append([name, lab] + [_cell(agg.get((fam, n, m)), metric) for n in sizes])
        _write_csv(out / f"ablation_{fam}.csv", ah, arows)
        incl_note = ("" if cfg.uses_llm else
                     " w/o IncL (the LLM without the few-shot store) is not applicable to a "
                     "non-LLM source (n/a).")
        t = (f"## Ablation: {fam}\n\nWaypoint source: {src}.{incl_note} w/o LLM = Opt-A*; "
             f"w/o WDS = all waypoints with the top-k update; w/o Opt-A* = the selected "
             f"waypoints with LLM-A*'s plain-Python search.\n\n" + _md_table(ah, arows) + "\n")
        (out / f"ablation_{fam}.md").write_text(t)
        md.append(t)

        # -- summary numbers
        fsum = {}
        for n in sizes:
            a = agg.get((fam, n, "illm"))
            if a is None or not a["n_ok"]:
                continue
            entry = {"illm_time_s": a["time_mean"], "illm_pct": a["pct_mean"],
                     "source_ms": a["source_ms_mean"]}
            p = agg.get((fam, n, "planner"))
            if p is not None and p["n_ok"]:
                entry["planner_time_s"], entry["planner_pct"] = p["time_mean"], p["pct_mean"]
                entry["planner_vs_llm_py"], entry["planner_vs_llm_py_text"] = speedup(
                    rows, fam, n, "planner", "llm_py", limits)
            for other in ("llm_py", "llm", "astar", "opt"):
                r, text = speedup(rows, fam, n, "illm", other, limits)
                entry[f"vs_{other}"] = r
                entry[f"vs_{other}_text"] = text
                entry[f"vs_{other}_bound"] = text.startswith(">=")
                entry[f"vs_{other}_median"], entry[f"vs_{other}_median_text"] = speedup(
                    rows, fam, n, "illm", other, limits, stat=np.median)
            fsum[n] = entry
        summary["families"][fam] = fsum
        sh = ["N", "iLLM-A* time (s)", "iLLM-A* path (%)", "vs LLM-A* (py)", "vs LLM-A* (compiled)",
              "vs A*", "vs Opt-A*", "waypoint source (ms)", "vs LLM-A* (py), medians",
              "vs A*, medians"]
        srows = [[n, _fmt_time(e["illm_time_s"]), _fmt(e["illm_pct"]), e["vs_llm_py_text"],
                  e["vs_llm_text"], e["vs_astar_text"], e["vs_opt_text"], _fmt(e["source_ms"], 2),
                  e["vs_llm_py_median_text"], e["vs_astar_median_text"]]
                 for n, e in fsum.items()]
        if planner_ran:
            sh += ["planner time (s)", "planner path (%)", "planner vs LLM-A* (py)"]
            for row, e in zip(srows, fsum.values()):
                row += [_fmt_time(e.get("planner_time_s")), _fmt(e.get("planner_pct")),
                        e.get("planner_vs_llm_py_text", "n/a")]
        _write_csv(out / f"speedup_{fam}.csv", sh, srows)
        t = (f"## Speedup of iLLM-A* (ratio of mean search times), {fam}\n\nWaypoint source: {src}. "
             f"Over the problems both methods ran; '>= R': some runs of the slower method hit "
             f"its time limit and count as the limit. n/a: the slower method did not run "
             f"at this size (it hit its limit on a smaller one). Search times exclude the "
             f"waypoint source; its mean time is a column of its own. The 'medians' columns "
             f"divide median times instead (less sensitive to a few slow runs).\n\n"
             + _md_table(sh, srows) + "\n")
        (out / f"speedup_{fam}.md").write_text(t)
        md.append(t)

        # -- side by side with the paper
        if fam in PAPER_TEXT:
            paper = paper_table(fam)
            ph = ["N", "metric"] + [f"{m} paper" for m in PAPER_METHODS] + \
                 ["A* ours", "Opt-A* ours", "LLM-A* (py) ours", "LLM-A* ours", "iLLM-A* ours"]
            prow = []
            for n in sizes:
                for metric in ("time", "memory", "pct"):
                    pv = paper.get(n, {}).get(metric)
                    pcells = [("---" if pv[m] is None else f"{pv[m]:g}") if pv else ""
                              for m in PAPER_METHODS]
                    ours = [_cell(agg.get((fam, n, m)), metric)
                            for m in ("astar", "opt", "llm_py", "llm", "illm")]
                    prow.append([n, metric] + pcells + ours)
            _write_csv(out / f"paper_vs_ours_{fam}.csv", ph, prow)
            t = (f"## Paper vs ours: {fam}\n\nPaper: Python on a Xeon Silver 4216, Qwen2.5-32B "
                 f"waypoints, 10 min limit. Ours: this machine, waypoint source: {src}; "
                 f"time in s, memory in MB, path in %.\n\n" + _md_table(ph, prow) + "\n")
            (out / f"paper_vs_ours_{fam}.md").write_text(t)
            md.append(t)

    # -- waypoint-selection study (paper's Table waypoint selection + appendix scores)
    sel = [m for m in SELECTION_METHODS if m in cfg.methods]
    scales = sorted({(f, n) for (f, n, m) in agg if m in sel})
    score_t: Dict[str, List[float]] = {m: [] for m in sel}
    score_m: Dict[str, List[float]] = {m: [] for m in sel}
    pct_all: Dict[str, List[float]] = {m: [] for m in sel}
    for (f, n) in scales:
        for metric, store in (("time_mean", score_t), ("mem_mean", score_m)):
            vals = {m: agg[(f, n, m)][metric] for m in sel
                    if (f, n, m) in agg and agg[(f, n, m)][metric] is not None}
            if not vals:
                continue
            hi, lo = max(vals.values()), min(vals.values())
            for m, v in vals.items():
                store[m].append((hi - v) / (hi - lo) if hi > lo else 1.0)
    for r in rows:
        if r["method"] in sel and r["status"] == "ok":
            pct_all[r["method"]].append(r["pct"])
    selh = ["Metric", "Method", "1", "2", "3", "4"]
    selrows = []
    for metric, data, fmt in (("Memory Score", score_m, lambda v: f"{np.mean(v):.3f}"),
                              ("Time Score", score_t, lambda v: f"{np.mean(v):.3f}"),
                              ("Path Length (%)", pct_all, lambda v: f"{np.mean(v):.2f}")):
        for s in SELECTION_STRATEGIES:
            cells = []
            for c in SELECTION_COUNTS:
                m = f"sel_{s}_{c}"
                cells.append(fmt(data[m]) if m in data and data[m] else "not run")
            selrows.append([metric, s.capitalize()] + cells)
    _write_csv(out / "selection.csv", selh, selrows)
    scale_txt = ", ".join(f"{f} N={n}" for f, n in scales) or "none"
    t = (f"## Waypoint selection (1-4 waypoints)\n\nWaypoint source: {src}. Scores per map scale: "
         f"(max - x) / (max - min) over the 16 strategy-count pairs of the scale's mean search time "
         f"or memory, averaged over the scales ({scale_txt}); path length: mean % of optimal over "
         f"all runs and scales. All selections use the top-k update. When a source gives no more "
         f"waypoints than the count, every strategy keeps them all.\n\n"
         + _md_table(selh, selrows) + "\n")
    (out / "selection.md").write_text(t)
    md.append(t)

    summary["wall_s"] = wall_s
    (out / "summary.md").write_text("\n".join(md))
    conf = dataclasses.asdict(cfg)
    conf["simulated"] = dataclasses.asdict(cfg.simulated)
    conf["source_label"] = src
    conf["wall_s"] = wall_s
    conf["llm_base_url"] = "(set)" if cfg.llm_base_url else ""
    (out / "config.json").write_text(json.dumps(conf, indent=2) + "\n")
    (out / "examples.json").write_text(json.dumps(examples) + "\n")
    summary["agg"] = agg
    return summary


def print_summary(cfg: EvalConfig, summary: dict, out: Path, stream=None) -> None:
    """The short stdout summary: iLLM-A* time, path and speedups per size."""
    stream = stream or sys.stdout
    print(f"waypoint source: {summary['source']} (the paper's setting: cost_weight 0, smoothing off)",
          file=stream)
    for fam, per in summary["families"].items():
        print(f"{fam}: iLLM-A* speedup (ratio of mean search times)", file=stream)
        for n, e in per.items():
            line = (f"  N={n:<5d} iLLM-A* {_fmt_time(e['illm_time_s'])} s, path {_fmt(e['illm_pct'])} % | "
                    f"vs LLM-A* (py) {e['vs_llm_py_text']}, vs LLM-A* (compiled) {e['vs_llm_text']}, "
                    f"vs A* {e['vs_astar_text']}, vs Opt-A* {e['vs_opt_text']}")
            if "planner_time_s" in e:
                line += (f" | planner {_fmt_time(e['planner_time_s'])} s, path "
                         f"{_fmt(e['planner_pct'])} %, vs LLM-A* (py) {e['planner_vs_llm_py_text']}")
            print(line, file=stream)
    took = f"{clock_text(summary['wall_s'])} wall time" if summary["wall_s"] else "from saved runs"
    print(f"tables and figures in {out} ({took})", file=stream)

