"""The benchmarks package, and bench-search on tiny inputs: the output has its rows and its numbers make sense.

Only a tiny run (one small map, few repeats): the benchmark itself prints
figures; these tests check that it measures what it says.
"""

import argparse
import ast
import json
import pathlib
import re

import numpy as np
import pytest

import illm_planner.benchmarks as package
from illm_planner.benchmarks import bench_search as bench
from illm_planner.core.search import path_length


def run_bench(argv, capsys):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    code = bench.run(parser.parse_args(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def row(text, label):
    """Numbers of the table row starting with ``label`` ('-' for absent)."""
    for line in text.splitlines():
        if line.strip().startswith(label):
            cells = line.strip()[len(label):].split()
            return [None if c == "-" else float(c.rstrip("x").replace(",", "")) for c in cells]
    raise AssertionError(f"no row {label!r} in:\n{text}")


def test_tiny_table_run(capsys):
    code, out, err = run_bench(["--sizes", "80", "--seeds", "1", "--repeat", "3", "--no-tcod"], capsys)
    assert code == 0, err
    assert "N = 80  (6,400 cells; 1 maps" in out
    assert "tcod: not available (--no-tcod)" in out
    astar = row(out, bench.LABELS["astar"])
    jps = row(out, bench.LABELS["jps"])
    heapq = row(out, bench.LABELS["heapq"])
    # ms, expansions, ns/exp, B/cell, length, |dlen|, time/astar
    ms, exp, ns, bpc, length, dlen, ratio = astar
    assert ms > 0 and exp >= 10 and ns > 0
    assert ns == pytest.approx(ms * 1e6 / exp, rel=0.05)
    assert 1 <= bpc < 200
    assert length > 80 * 0.9                # start and goal sit near opposite corners
    assert dlen == 0 and ratio == 1.0
    assert jps[4] == pytest.approx(length, abs=1e-3) and jps[5] < 1e-6
    # The plain-Python baseline agrees on the length and is slower than the compiled core.
    assert heapq[4] == pytest.approx(length, abs=1e-3) and heapq[5] < 1e-6
    assert heapq[3] is None                 # no memory figure for the baseline
    assert heapq[6] > 1.0
    assert re.search(r"-> opt-a\* astar is [\d.]+x faster than heapq A\*", out)
    assert "Targets (plain mode" in out
    assert re.search(r"N=450 search <= 10 ms\s+-\s+not measured", out)
    assert re.search(r">= 25x heapq A\* \(plain Python\) \(worst size\)\s+[\d.]+ x\s+(PASS|MISS)", out)
    assert "For scale: the paper's Python Opt-A* takes 9 s at N=450" in out
    assert "WRONG ANSWER" not in out


def test_json_output_and_consistency(capsys):
    code, out, _ = run_bench(["--sizes", "60", "--seeds", "2", "--repeat", "2", "--no-tcod",
                              "--algorithms", "astar", "--json"], capsys)
    assert code == 0
    doc = json.loads(out)               # nothing but JSON on stdout
    assert doc["paper_seconds_450"] == 9.0 and doc["wrong_answers"] == []
    (size,) = doc["sizes"]
    assert size["n"] == 60 and size["cells"] == 3600 and len(size["maps"]) == 2
    assert set(size["summary"]) == {"astar", "heapq"}
    for m in size["maps"]:
        a = m["methods"]["astar"]
        assert len(a["runs_ms"]) == 2 and a["ms"] == pytest.approx(float(np.median(a["runs_ms"])))
        assert a["bytes_per_cell"] == pytest.approx(a["memory_bytes"] / 3600)
        assert abs(a["length"] - m["methods"]["heapq"]["length"]) < 1e-9
    s = size["summary"]
    assert s["astar"]["time_vs_astar"] == 1.0
    assert s["heapq"]["time_vs_astar"] == pytest.approx(s["heapq"]["ms"] / s["astar"]["ms"])
    names = [t["target"] for t in doc["targets"]]
    assert any(n.startswith("N=4000") for n in names) and len(names) == 6


def test_baseline_limited_by_size(capsys):
    code, out, _ = run_bench(["--sizes", "40", "--seeds", "1", "--repeat", "1", "--no-tcod",
                              "--baseline-max-n", "30"], capsys)
    assert code == 0
    assert not any(line.strip().startswith(bench.LABELS["heapq"]) for line in out.splitlines())
    assert bench.LABELS["astar"] in out
    assert re.search(r">= 25x heapq A\* .*not measured", out)


def test_movingai_scen_figures(capsys, movingai_dir):
    scen = movingai_dir / "room" / "room-64-64-8-random-1.scen"
    code, out, _ = run_bench(["--sizes", "--scen", str(scen), "--limit", "30", "--no-tcod"], capsys)
    assert code == 0
    assert "(30 problems, one run each" in out
    mean_ms, total_ms, mean_exp, err, failed = row(out, bench.LABELS["astar"])
    assert 0 < mean_ms <= total_ms and mean_exp >= 1
    assert err <= 1e-4 and failed == 0
    assert row(out, bench.LABELS["jps"])[3] <= 1e-4


@pytest.mark.parametrize("argv,msg", [
    (["--sizes", "10"], "every size must be >= 20"),
    (["--sizes", "50", "--seeds", "0"], "--seeds must be >= 1"),
    (["--sizes", "50", "--repeat", "0"], "--repeat must be >= 1"),
    (["--sizes", "--scen", "/nonexistent/x.scen"], "--scen /nonexistent/x.scen: no such file"),
    (["--sizes"], "nothing to do"),
])
def test_bad_arguments_exit_2(capsys, argv, msg):
    code, out, err = run_bench(argv, capsys)
    assert code == 2
    assert msg in err
    assert out == ""


def test_targets_verdicts():
    def size(n, ms, bpc, heapq=None, tcod=None):
        summ = {"astar": {"ms": ms, "bytes_per_cell": bpc}}
        if heapq is not None:
            summ["heapq"] = {"ms": heapq}
        if tcod is not None:
            summ["tcod"] = {"ms": tcod}
        return {"n": n, "reference": "astar", "summary": summ}

    t450, t1000, t4000, mem, vs_heapq, vs_tcod = bench.evaluate_targets(
        [size(450, 8.0, 20.0, heapq=400.0, tcod=30.0), size(1000, 20.0, 23.0, heapq=400.0),
         size(4000, 900.0, 25.0, tcod=2000.0)])
    assert t450["target"].startswith("N=450") and t450["value"] == 8.0 and t450["ok"] is True
    assert t1000["value"] == 20.0 and t1000["ok"] is False
    assert t4000["value"] == 900.0 and t4000["ok"] is True
    assert mem["value"] == 25.0 and mem["ok"] is False            # worst size counts
    assert "heapq" in vs_heapq["target"] and vs_heapq["value"] == pytest.approx(20.0)  # 400/20 at N=1000
    assert vs_heapq["ok"] is False
    assert "tcod" in vs_tcod["target"] and vs_tcod["value"] == pytest.approx(2000.0 / 900.0)
    assert vs_tcod["ok"] is False                                 # 3.75x at 450 but 2.2x at 4000
    # Nothing measured: no verdicts, rather than a PASS.
    assert all(x["ok"] is None and x["value"] is None
               for x in bench.evaluate_targets([size(100, 1.0, 30.0)])[:3])


def test_tcod_graph_has_our_motion_model():
    tcod_path = bench._import_tcod()
    if tcod_path is None:
        pytest.skip("python-tcod (the optional 'bench' extra) is not installed")
    blocked = np.array([[False, True], [False, False]])
    elapsed, path = bench._tcod_query(tcod_path, bench.tcod_graph(tcod_path, blocked), (0, 0), (1, 1))
    # No corner cutting past (1, 0): round by (0, 1), length 2.
    assert path.tolist() == [[0, 0], [0, 1], [1, 1]] and elapsed >= 0
    assert bench._valid_path(blocked, path, (0, 0), (1, 1))
    assert not bench._valid_path(blocked, np.array([[0, 0], [1, 1]]), (0, 0), (1, 1))
    closed = np.array([[False, True], [True, False]])
    _, path = bench._tcod_query(tcod_path, bench.tcod_graph(tcod_path, closed), (0, 0), (1, 1))
    assert len(path) == 0 or path.tolist()[0] != [0, 0]          # tcod's "unreachable"
    open_map = np.zeros((5, 7), dtype=bool)
    _, path = bench._tcod_query(tcod_path, bench.tcod_graph(tcod_path, open_map), (0, 0), (6, 4))
    assert path_length(path) == pytest.approx(2 + 4 * 2 ** 0.5)


def test_cost_and_smoothing_figures(capsys, movingai_dir):
    scen = movingai_dir / "room" / "room-64-64-8-random-1.scen"
    code, out, _ = run_bench(["--sizes", "60", "--seeds", "1", "--repeat", "1", "--cost-weight", "2",
                              "--smooth", "--no-plain", "--scen", str(scen), "--limit", "10"], capsys)
    assert code == 0
    assert "cost_weight 2 vs 0" in out and "inflation layer" in out
    ms0, exp0, len0, cost0 = row(out, "opt-a* cost_weight 0")
    ms2, exp2, len2, cost2 = row(out, "opt-a* cost_weight 2")
    assert cost0 == len0 and len2 >= len0 - 1e-6 and exp2 >= 1 and ms2 > 0
    assert "costs take" in out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("lines N = 60"))
    problems, mean_pct = line.split()[4:6]
    assert problems == "1" and float(mean_pct.rstrip("%")) <= 100.0
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("MovingAI room-64-64-8"))
    assert int(line.split()[2]) >= 9
    assert "taut/opt" in out


def test_the_cost_table_reports_octile_first_query_and_cached_landmarks(capsys):
    code, out, _ = run_bench(["--sizes", "80", "--seeds", "1", "--repeat", "1", "--cost-weight", "2",
                              "--no-plain", "--no-tcod"], capsys)
    assert code == 0
    _, exp0, _, _ = row(out, "opt-a* cost_weight 0")
    ms_oct, exp_oct, len_oct, cost_oct = row(out, "octile alone, cost_weight 2")
    ms_first, exp_first, _, cost_first = row(out, "first query, cost_weight 2")
    ms_lm, exp_lm, len_lm, cost_lm = row(out, "opt-a* cost_weight 2")
    # The same optimum three ways; the landmarks expand fewer cells than octile, the first query as many
    # as the later ones (times are the benchmark's to print, not a test's to compare: the machine is shared).
    assert cost_oct == cost_first == cost_lm and exp_first == exp_lm < exp_oct
    assert min(ms_oct, ms_first, ms_lm) > 0
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("landmarks: the first query computed"))
    first_ms, first_mb = (float(v) for v in re.findall(r"computed ([\d.]+) ms, ([\d.]+) MB", line)[0])
    count, all_ms, all_mb = re.findall(r"all a map may get \((\d+)\): ([\d.]+) ms, ([\d.]+) MB", line)[0]
    assert int(count) == 16 and float(all_ms) > 0 and first_ms > 0
    assert float(all_mb) == pytest.approx(16 * 4 * 80 * 80 / 1e6, abs=0.06) and first_mb <= float(all_mb)
    line = next(ln for ln in out.splitlines() if "random free start/goal pairs" in ln)
    assert float(re.findall(r"differs by ([\d.e+-]+) relative", line)[0]) <= 1e-9
    # The random pairs have a target line of their own, like the corner-to-corner query.
    target = next(ln for ln in out.splitlines() if "x binary on 10 random pairs" in ln)
    assert target.split()[-1] in ("PASS", "MISS") and float(target.split()[-3]) > 0
    # The map's intake precomputes all 16; the first plan after it spends nothing on landmarks.
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("first plan after map intake"))
    count, ms, on_landmarks = re.findall(
        r"precompute: (\d+) landmarks.*\): ([\d.]+) ms = .*binary, \d+ landmarks used, ([\d.]+) ms of it on", line)[0]
    assert int(count) == 16 and float(ms) > 0 and float(on_landmarks) == 0.0
    assert "racing the precompute" in line and "a precompute stopped" in line
    assert "the first plan after map intake (landmarks precomputed)" not in out   # a target line of N=1000/4000 only


def test_tcod_with_costs_finds_our_weighted_optimum():
    tcod_path = bench._import_tcod()
    if tcod_path is None:
        pytest.skip("python-tcod (the bench extra) is not installed")
    from illm_planner.benchmarks.bench_costs import tcod_cost_graph
    from illm_planner.core import kernels as K
    from illm_planner.core.search import plan_path
    from illm_planner.evaluation.generate import make_problem
    prob = make_problem("lines", 80, 1)
    grid = prob.to_grid().with_costs(6.0, 0.3)
    graph = tcod_cost_graph(tcod_path, grid, 2.0)
    pf = tcod_path.Pathfinder(graph)
    pf.add_root((prob.start[1], prob.start[0]))
    path = np.ascontiguousarray(pf.path_to((prob.goal[1], prob.goal[0]))[:, ::-1]).astype(np.int32)
    ours = plan_path(grid, prob.start, prob.goal, cost_weight=2.0).cost
    theirs = K.step_cost_sum(path, grid.costs_flat, grid.width, 0.02)
    assert theirs == pytest.approx(ours, rel=1e-4)  # integer costs: the same optimum to rounding


def test_every_benchmark_script_is_a_module_with_main():
    # One home: each script in illm_planner/benchmarks runs as `python -m illm_planner.benchmarks.NAME`.
    helpers = {"__init__", "bench_costs", "tcod_reference"}  # parts of bench_search, not scripts
    scripts = sorted(p for p in pathlib.Path(package.__file__).parent.glob("*.py") if p.stem not in helpers)
    assert len(scripts) >= 10
    for path in scripts:
        tree = ast.parse(path.read_text())
        assert any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body), path.name
        assert "if __name__ == \"__main__\":" in path.read_text(), path.name
        assert f"-m illm_planner.benchmarks.{path.stem}" in (ast.get_docstring(tree) or "") or \
            path.stem in ("bench_search", "bench_guided"), f"{path.name}: its Run: line"
