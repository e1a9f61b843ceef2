"""Method keys, labels and the paper's published figures that the evaluation compares with."""

from typing import Dict, Optional

from ..guidance.registry import SOURCES as REGISTERED

#: Method keys in table order, and their labels.
LABELS = {
    "astar": "A*",
    "opt": "Opt-A*",
    "llm": "LLM-A*",
    "llm_py": "LLM-A* (py)",
    "illm": "iLLM-A*",
    "planner": "iLLM-A* (planner)",
    "wo_incl": "w/o IncL",
    "wo_wds": "w/o WDS",
    "wo_opt": "w/o Opt-A*",
}
SELECTION_STRATEGIES = ("start", "uniform", "random", "goal")
SELECTION_COUNTS = (1, 2, 3, 4)
for _s in SELECTION_STRATEGIES:
    for _c in SELECTION_COUNTS:
        LABELS[f"sel_{_s}_{_c}"] = f"{_s.capitalize()} x{_c}"
METHODS = tuple(LABELS)
MAIN_METHODS = ("astar", "opt", "llm", "llm_py", "illm", "planner")
ABLATION_METHODS = ("illm", "opt", "wo_incl", "wo_wds", "wo_opt")
ABLATION_LABELS = {"illm": "iLLM-A*", "opt": "w/o LLM", "wo_incl": "w/o IncL",
                   "wo_wds": "w/o WDS", "wo_opt": "w/o Opt-A*"}
SELECTION_METHODS = tuple(k for k in METHODS if k.startswith("sel_"))
#: Plain-Python methods: time-limited, optionally run on fewer problems.
PY_METHODS = ("astar", "llm_py", "wo_opt")
GUIDED = tuple(k for k in METHODS if k not in ("astar", "opt"))
#: The registered waypoint sources that propose waypoints (``none`` does not).
SOURCES = tuple(name for name, cls in REGISTERED.items() if name != "none")
DEFAULT_SIZES = tuple(range(50, 451, 50))
#: The paper's per-run limit was 10 min; ours is shorter by default.
DEFAULT_PY_TIMEOUT = 60.0

# The paper's result tables (LaTeX source, shared/paper): per N, search time
# (s), memory (MB) and path length (%) for A*, Opt-A*, LLM-A*, iLLM-A*.
PAPER_TEXT = {
    "lines": """
        50 0.06 0.002 0.08 0.001 0.067 0.075 0.061 0.059 100.00 100.00 110.47 100.01
        100 1.11 0.07 0.91 0.04 1.22 1.84 1.13 0.64 100.00 100.00 101.69 101.03
        150 27.24 0.20 16.52 0.11 1.79 2.22 1.96 0.98 100.00 100.00 106.86 108.5
        200 89.71 0.50 34.65 0.11 3.32 3.35 2.43 1.02 100.00 100.00 112.3 103.26
        250 245.46 0.66 229.15 0.21 3.42 3.61 2.75 1.57 100.00 100.00 108.22 108.63
        300 --- 1.62 438.86 0.33 --- 8.69 5.17 2.14 --- 100.00 104.04 105.93
        350 --- 2.83 --- 0.41 --- 13.37 --- 2.23 --- 100.00 --- 106.17
        400 --- 3.75 --- 0.39 --- 14.10 --- 2.54 --- 100.00 --- 107.37
        450 --- 9.05 --- 0.79 --- 28.67 --- 3.62 --- 100.00 --- 108.00
    """,
    "cross": """
        50 0.51 0.01 0.04 0.002 0.078 0.15 0.14 0.07 100.00 100.00 102.20 101.29
        100 4.86 0.05 3.05 0.01 0.75 0.85 0.44 0.30 100.00 100.00 107.22 103.75
        150 29.35 0.18 19.30 0.10 1.78 2.23 2.74 1.11 100.00 100.00 107.33 105.83
        200 152.01 0.75 145.92 0.12 3.81 3.15 3.18 1.34 100.00 100.00 105.85 104.80
        250 170.48 0.585 375.92 0.16 3.94 3.67 3.87 1.56 100.00 100.00 104.74 109.28
        300 --- 1.40 --- 0.37 --- 8.16 --- 2.45 --- 100.00 --- 104.82
        350 --- 2.637 --- 0.842 --- 13.35 --- 3.23 --- 100.00 --- 107.91
        400 --- 5.477 --- 0.605 --- 17.36 --- 3.28 --- 100.00 --- 102.83
        450 --- 8.733 --- 0.800 --- 28.69 --- 3.37 --- 100.00 --- 109.42
    """,
    "bars": """
        50 0.77 0.012 0.19 0.003 0.33 0.39 0.24 0.15 100.00 100.00 108.78 100.00
        100 6.44 0.07 5.34 0.027 0.84 0.94 0.87 0.56 100.00 100.00 100.65 100.83
        150 31.55 0.22 25.31 0.11 1.79 2.22 1.78 1.05 100.00 100.00 110.06 107.67
        200 134.49 0.61 125.43 0.13 3.51 3.89 3.28 1.12 100.00 100.00 104.95 109.11
        250 217.65 0.585 436.23 0.27 3.75 4.08 5.14 2.11 100.00 100.00 106.86 108.41
        300 523.43 1.91 --- 0.27 7.25 9.08 --- 2.08 100.00 100.00 --- 103.20
        350 --- 2.96 --- 0.50 --- 13.40 --- 2.38 --- 100.00 --- 105.22
        400 --- 5.477 --- 0.58 --- 17.36 --- 2.64 --- 100.00 --- 107.75
        450 --- 8.733 --- 0.76 --- 28.69 --- 2.89 --- 100.00 --- 108.54
    """,
}
PAPER_METHODS = ("A*", "Opt-A*", "LLM-A*", "iLLM-A*")


def paper_table(family: str) -> Dict[int, Dict[str, Dict[str, Optional[float]]]]:
    """The paper's numbers for ``family``: ``{N: {metric: {method: value or None}}}``.

    ``metric`` is ``time`` (s), ``memory`` (MB) or ``pct`` (%); None is the
    paper's ``---`` (search time over 10 min).
    """
    out = {}
    for line in PAPER_TEXT[family].strip().splitlines():
        parts = line.split()
        vals = [None if v == "---" else float(v) for v in parts[1:]]
        out[int(parts[0])] = {m: dict(zip(PAPER_METHODS, vals[4 * i:4 * i + 4]))
                              for i, m in enumerate(("time", "memory", "pct"))}
    return out

