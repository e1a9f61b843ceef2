"""illm-planner evaluate on tiny configurations, and the plain-Python baselines it compares."""

import argparse
import csv
import json
import math

import numpy as np
import pytest
from PIL import Image

from illm_planner.core.errors import SearchLimitError
from illm_planner.core.search import plan_path
from illm_planner.evaluation import catalog, runner, tables
from illm_planner.evaluation import evaluate as ev
from illm_planner.evaluation.baseline import dijkstra_reference
from illm_planner.evaluation.generate import make_problem
from illm_planner.evaluation.methods import (
    SimulatedParams,
    linear_astar,
    llm_astar_py,
    segments_for,
    simulated_waypoints,
)

S2 = math.sqrt(2)
TABLES = ["main_lines", "details_lines", "robustness_lines", "ablation_lines", "speedup_lines",
          "paper_vs_ours_lines", "selection"]
FIGURES = ["time_vs_n_lines.png", "memory_vs_n_lines.png", "cdf_path_lines.png", "example_lines.png"]


def parse(argv):
    p = argparse.ArgumentParser()
    ev.add_arguments(p)
    return p.parse_args(argv)


def evaluate(tmp_path, *extra, name="out"):
    out = tmp_path / name
    argv = ["--sizes", "50", "--runs", "2", "--astar-timeout", "10", "--py-timeout", "10",
            "--out", str(out), "--quiet"] + list(extra)
    assert ev.run(parse(argv)) == 0
    return out


def read_rows(out):
    with open(out / "runs.csv") as f:
        return list(csv.DictReader(f))


def grid_from(rows):
    return np.array([[c == "#" for c in r] for r in rows], dtype=bool)


def assert_valid(blocked, path, start, goal):
    assert runner.check_path(blocked, path, start, goal) is None


# -- the plain-Python baselines ------------------------------------------------

MAZE = grid_from([
    "..........",
    ".####.###.",
    ".#......#.",
    ".#.####.#.",
    "...#..#...",
    "####..###.",
    "..........",
    ".########.",
    "..........",
])


@pytest.mark.parametrize("start,goal", [((0, 0), (9, 8)), ((4, 4), (0, 8)), ((9, 0), (2, 2))])
def test_linear_astar_is_optimal(start, goal):
    r = linear_astar(MAZE, start, goal)
    dist = dijkstra_reference(MAZE, start)
    assert r.length == pytest.approx(dist[goal[1], goal[0]], abs=1e-9)
    assert_valid(MAZE, r.path, start, goal)


def test_linear_astar_refuses_corner_cutting():
    b = grid_from(["..#",
                   ".#.",
                   "..."])
    r = linear_astar(b, (0, 0), (2, 1))
    # (0,0)->(1,1) is blocked, the diagonal (1,2)->(2,1) would cut (1,1): go round.
    assert r.path == [(0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (2, 1)]


def test_llm_astar_py_takes_targets_strictly_in_order():
    b = np.zeros((30, 30), dtype=bool)
    segs = segments_for(b)
    fwd = llm_astar_py(30, 30, segs, (0, 0), (29, 0), [(10, 0), (20, 0)])
    assert fwd.waypoints_reached == 2 and fwd.length == 29.0
    # (10, 0) is generated while (20, 0) is the target, which does not count;
    # it counts when it is generated again, closed, after (20, 0): the search
    # is pulled back and expands a cell next to it.
    r = llm_astar_py(30, 30, segs, (0, 0), (29, 0), [(20, 0), (10, 0)])
    assert r.waypoints_reached == 2 and r.expansions > fwd.expansions
    assert_valid(b, r.path, (0, 0), (29, 0))


def test_llm_astar_py_is_attracted_by_its_target():
    b = np.zeros((40, 40), dtype=bool)
    segs = segments_for(b)
    plain = llm_astar_py(40, 40, segs, (0, 0), (39, 0), [])
    pulled = llm_astar_py(40, 40, segs, (0, 0), (39, 0), [(20, 12)])
    assert max(y for _, y in plain.path) == 0
    assert max(y for _, y in pulled.path) > 3


def test_llm_astar_py_collision_matches_the_grid():
    """Exact segment tests give the grid's motion model: no wall entered, no corner cut."""
    for seed in range(3):
        p = make_problem("bars", 60, seed)
        opt = plan_path(p.to_grid(), p.start, p.goal)
        r = llm_astar_py(60, 60, segments_for(p.blocked), p.start, p.goal, [])
        assert_valid(p.blocked, r.path, p.start, p.goal)
        assert runner.exact_length(r.path) >= opt.length - 1e-9


def test_llm_astar_py_corner_test():
    b = grid_from(["..#",
                   ".#.",
                   "..."])
    r = llm_astar_py(3, 3, segments_for(b), (0, 0), (2, 1), [])
    assert r.path == [(0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (2, 1)]


@pytest.mark.parametrize("fn", ["astar", "llm"])
def test_python_searches_stop_at_the_time_limit(fn):
    p = make_problem("lines", 100, 1)
    with pytest.raises(SearchLimitError, match="time limit"):
        if fn == "astar":
            linear_astar(p.blocked, p.start, p.goal, time_limit=1e-9)
        else:
            llm_astar_py(100, 100, segments_for(p.blocked), p.start, p.goal, [], time_limit=1e-9)


def test_simulated_waypoints_shape_and_determinism():
    p = make_problem("lines", 100, 3)
    path = plan_path(p.to_grid(), p.start, p.goal).path
    a = simulated_waypoints(path, (100, 100), np.random.default_rng(5))
    b = simulated_waypoints(path, (100, 100), np.random.default_rng(5))
    assert a == b
    assert a[0] == tuple(map(float, path[0])) and a[-1] == tuple(map(float, path[-1]))
    # 5..8 points, plus at most one redundant one.
    assert 5 <= len(a) <= 9
    assert all(0 <= x <= 99 and 0 <= y <= 99 for x, y in a)
    assert "not an LLM" in SimulatedParams().describe()


def test_check_path_reasons():
    b = grid_from(["..#",
                   ".#.",
                   "..."])
    assert "corner" in runner.check_path(b, [(1, 0), (2, 1)], (1, 0), (2, 1))
    assert "obstacle" in runner.check_path(b, [(0, 0), (1, 1)], (0, 0), (1, 1))
    assert "8 moves" in runner.check_path(b, [(0, 0), (0, 2)], (0, 0), (0, 2))
    assert "not" in runner.check_path(b, [(0, 0), (0, 1)], (0, 0), (0, 2))
    assert runner.exact_length([(0, 0), (1, 1), (1, 2)]) == 1 + S2


# -- the command ---------------------------------------------------------------

def test_every_table_and_figure_is_written(tmp_path, capsys):
    out = evaluate(tmp_path, "--source", "simulated")
    for t in TABLES:
        assert (out / f"{t}.md").stat().st_size > 0
        with open(out / f"{t}.csv") as f:
            assert len(list(csv.reader(f))) >= 2, t
    for fig in FIGURES:
        with Image.open(out / fig) as im:
            assert im.format == "PNG" and im.size[0] > 100
    for f in ("summary.md", "runs.csv", "config.json", "examples.json"):
        assert (out / f).stat().st_size > 0
    stdout = capsys.readouterr().out
    assert "N=50" in stdout and "vs LLM-A* (py)" in stdout and "vs A*" in stdout
    assert "vs Opt-A*" in stdout
    # every method ran on both problems
    rows = read_rows(out)
    assert {r["method"] for r in rows} == set(catalog.METHODS)
    assert len(rows) == 2 * len(catalog.METHODS)


def test_opt_astar_is_100_percent_and_nothing_beats_it(tmp_path):
    out = evaluate(tmp_path, "--source", "simulated", "--no-figures")
    rows = read_rows(out)
    opt = [r for r in rows if r["method"] == "opt"]
    assert opt and all(float(r["pct"]) == 100.0 for r in opt)
    ok = [r for r in rows if r["status"] == "ok"]
    assert all(float(r["pct"]) >= 100.0 for r in ok)
    # A* is optimal too: exactly the same cost
    assert all(float(r["pct"]) == 100.0 for r in ok if r["method"] == "astar")
    with open(out / "main_lines.csv") as f:
        table = list(csv.DictReader(f))
    assert float(table[0]["Path (%) Opt-A*"]) == 100.0
    assert "| 100.00 |" in (out / "main_lines.md").read_text()


def test_simulated_source_is_labelled_everywhere(tmp_path, capsys):
    out = evaluate(tmp_path, "--source", "simulated", "--no-figures")
    for t in TABLES:
        assert "simulated waypoints (not an LLM)" in (out / f"{t}.md").read_text(), t
    # parameters are printed with the results
    summary = (out / "summary.md").read_text()
    assert "noise=0.02" in summary and "p_outlier=0.1" in summary
    assert all(r["source"] == "simulated (not an LLM)" for r in read_rows(out))
    cfg = json.loads((out / "config.json").read_text())
    assert "not an LLM" in cfg["source_label"]
    assert "simulated waypoints (not an LLM)" in capsys.readouterr().out


def _deterministic(rows):
    drop = {"time_s", "source_ms", "llm_ms", "error", "mem_bytes"}
    return [{k: v for k, v in r.items() if k not in drop} for r in rows]


def test_same_seed_gives_the_same_tables(tmp_path):
    a = evaluate(tmp_path, "--source", "simulated", "--no-figures", "--seed", "4", name="a")
    # the second run in two spawned worker processes
    b = evaluate(tmp_path, "--source", "simulated", "--no-figures", "--seed", "4", "--jobs", "2",
                 name="b")
    ra, rb = read_rows(a), read_rows(b)
    assert _deterministic(ra) == _deterministic(rb)
    # Objects taken from CPython's free lists are not new allocations for
    # tracemalloc, so a few KB of a peak depend on what the process did before.
    for x, y in zip(ra, rb):
        if x["mem_bytes"]:
            assert float(y["mem_bytes"]) == pytest.approx(float(x["mem_bytes"]), abs=4096)
    for t in ("robustness_lines.md", "robustness_lines.csv", "selection.md"):
        text_a, text_b = (a / t).read_text(), (b / t).read_text()
        if t == "selection.md":  # its time and memory scores are measurements
            text_a, text_b = [[line for line in x.splitlines() if "Path Length" in line] for x in (text_a, text_b)]
        assert text_a == text_b, t
    c = evaluate(tmp_path, "--source", "simulated", "--no-figures", "--seed", "5", name="c")
    assert [r["length"] for r in read_rows(a)] != [r["length"] for r in read_rows(c)]


def test_coarse_source_and_ablation_not_applicable(tmp_path):
    out = evaluate(tmp_path, "--methods", "ablation", "--no-figures")
    rows = read_rows(out)
    assert {r["method"] for r in rows} == set(catalog.ABLATION_METHODS)
    assert all(r["status"] == "n/a" for r in rows if r["method"] == "wo_incl")
    text = (out / "ablation_lines.md").read_text()
    assert "coarse waypoints (no LLM)" in text and "not applicable" in text
    assert "| Path Length (%) | w/o IncL | n/a |" in text
    assert all(r["source_ms"] for r in rows if r["method"] == "illm")


def test_time_limit_gives_dashes_and_larger_sizes_are_skipped(tmp_path):
    out = tmp_path / "t"
    argv = ["--sizes", "100,150", "--runs", "2", "--methods", "astar,illm", "--astar-timeout",
            "1e-6", "--out", str(out), "--quiet", "--no-figures"]
    assert ev.run(parse(argv)) == 0
    rows = read_rows(out)
    astar = {(int(r["n"]), int(r["run"])): r["status"] for r in rows if r["method"] == "astar"}
    assert astar[(100, 0)] == "timeout"
    assert {astar[(150, 0)], astar[(150, 1)]} == {"skipped"}
    main = (out / "main_lines.md").read_text().splitlines()
    row100 = next(line for line in main if line.startswith("| 100 |"))
    assert row100.split("|")[2].strip() == "---"          # A* time
    speed = (out / "speedup_lines.md").read_text()
    assert ">= " in speed                                    # a lower bound at N=100
    assert "n/a" in next(line for line in speed.splitlines() if line.startswith("| 150 |"))


def test_py_runs_and_astar_runs_limit_the_python_baselines(tmp_path):
    out = tmp_path / "p"
    argv = ["--sizes", "50", "--runs", "3", "--py-runs", "2", "--astar-runs", "1", "--methods", "main",
            "--out", str(out), "--quiet", "--no-figures"]
    assert ev.run(parse(argv)) == 0
    rows = read_rows(out)
    status = {m: sorted((int(r["run"]), r["status"]) for r in rows if r["method"] == m)
              for m in ("astar", "llm_py")}
    assert status["astar"] == [(0, "ok"), (1, "excluded"), (2, "excluded")]
    assert status["llm_py"] == [(0, "ok"), (1, "ok"), (2, "excluded")]
    assert all(r["status"] == "ok" for r in rows if r["method"] in ("opt", "illm", "llm"))
    text = (out / "main_lines.md").read_text()
    assert "A* ran on the first 1, LLM-A* (py) ran on the first 2 of the 3 problems" in text
    # a method that did not run on every problem is not a time-out: no "---"
    assert "---" not in next(line for line in text.splitlines() if line.startswith("| 50 |"))


def test_movingai_scenarios(tmp_path):
    m = ["type octile", "height 8", "width 10", "map",
         "..........",
         ".@@@@@@@@.",
         "........@.",
         "@@@@@@..@.",
         "..........",
         ".@@@@@@@@@",
         "..........",
         "..........", ""]
    (tmp_path / "tiny.map").write_text("\n".join(m))
    # optimal lengths from the reference Dijkstra
    blocked = np.array([[c == "@" for c in r] for r in m[4:12]])
    probs = [((0, 0), (9, 7)), ((0, 7), (9, 0)), ((3, 2), (0, 6))]
    lines = ["version 1"]
    for (s, g) in probs:
        d = dijkstra_reference(blocked, s)[g[1], g[0]]
        lines.append(f"0\ttiny.map\t10\t8\t{s[0]}\t{s[1]}\t{g[0]}\t{g[1]}\t{d:.8f}")
    (tmp_path / "tiny.map.scen").write_text("\n".join(lines) + "\n")
    out = tmp_path / "s"
    argv = ["--scen", str(tmp_path / "tiny.map.scen"), "--runs", "3", "--methods", "astar,opt,illm",
            "--out", str(out), "--quiet"]
    assert ev.run(parse(argv)) == 0
    rows = read_rows(out)
    opt = [r for r in rows if r["method"] == "opt"]
    assert len(opt) == 3
    for r in opt:
        assert float(r["length"]) == pytest.approx(float(r["scen_optimal"]), abs=1e-6)
    assert all(r["family"] == "tiny.map.scen" for r in rows)
    assert (out / "main_tiny.map.scen.md").exists() and (out / "example_tiny.map.scen.png").exists()


def test_selection_scores_follow_the_appendix(tmp_path):
    cfg = ev.EvalConfig(sizes=(50, 100), runs=1, methods=("opt",) + catalog.SELECTION_METHODS)
    rows = []
    for n, scale in ((50, 1.0), (100, 10.0)):
        for i, m in enumerate(catalog.SELECTION_METHODS):
            rows.append({"family": "lines", "n": n, "run": 0, "method": m, "status": "ok",
                         "pct": 100.0 + i, "time_s": scale * (i + 1), "mem_bytes": 1000 * (i + 1),
                         "expansions": 1, "error": None})
    ev.write_outputs(cfg, rows, [], tmp_path, 0.0)
    with open(tmp_path / "selection.csv") as f:
        table = {(r["Metric"], r["Method"]): r for r in csv.DictReader(f)}
    # the first pair is the cheapest everywhere (score 1), the last the dearest (score 0)
    assert table[("Time Score", "Start")]["1"] == "1.000"
    assert table[("Memory Score", "Goal")]["4"] == "0.000"
    assert float(table[("Time Score", "Start")]["2"]) == pytest.approx(14 / 15, abs=1e-3)
    assert table[("Path Length (%)", "Start")]["1"] == "100.00"


def test_speedup_is_a_ratio_of_means_with_lower_bounds():
    rows = [{"family": "f", "n": 1, "run": 0, "method": "illm", "status": "ok", "time_s": 0.5},
            {"family": "f", "n": 1, "run": 1, "method": "illm", "status": "ok", "time_s": 1.5},
            {"family": "f", "n": 1, "run": 0, "method": "llm_py", "status": "ok", "time_s": 100.0},
            {"family": "f", "n": 1, "run": 1, "method": "llm_py", "status": "ok", "time_s": 300.0}]
    assert tables.speedup(rows, "f", 1)[0] == pytest.approx(200.0)
    rows[3] = dict(rows[3], status="timeout", time_s=None)
    r, text = tables.speedup(rows, "f", 1, limits={"llm_py": 60.0})
    assert r == pytest.approx(80.0) and text.startswith(">= ")


@pytest.mark.parametrize("argv,match", [
    (["--sizes", "10"], "must be >= 20"),
    (["--sizes", "50,abc"], "not an integer"),
    (["--methods", "dijkstra"], "unknown method"),
    (["--runs", "0"], "--runs"),
    (["--source", "llm"], "needs --llm-url"),
    (["--scen", "/nonexistent.scen"], "no such file"),
    (["--astar-timeout", "0"], "--astar-timeout"),
])
def test_bad_options_are_refused(tmp_path, capsys, argv, match, monkeypatch):
    monkeypatch.delenv("ILLM_LLM_BASE_URL", raising=False)
    monkeypatch.delenv("ILLM_LLM_MODEL", raising=False)
    args = parse(argv + ["--out", str(tmp_path / "x")])
    assert ev.run(args) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_llm_source_against_a_loopback_server(tmp_path):
    from llm_server import LLMServer, Reply, chat_reply
    answers = []
    for seed in (0, 1):
        p = make_problem("lines", 50, seed)
        path = plan_path(p.to_grid(), p.start, p.goal).path
        pts = [path[len(path) * k // 6].tolist() for k in range(1, 6)]
        answers.append(Reply(body=chat_reply(f"Generated Path: {[list(p.start)] + pts + [list(p.goal)]}")))
    with LLMServer(answers + [Reply(400)]) as server:
        out = tmp_path / "l"
        argv = ["--sizes", "50", "--runs", "3", "--source", "llm", "--llm-url", server.url,
                "--model", "m", "--methods", "opt,llm,illm,wo_incl", "--out", str(out), "--quiet",
                "--no-figures"]
        assert ev.run(parse(argv)) == 0
        assert len(server.requests) == 3
        assert "horizontal" in json.dumps(server.requests[0].json["messages"])
    rows = read_rows(out)
    illm = {int(r["run"]): r for r in rows if r["method"] == "illm"}
    assert illm[0]["status"] == "ok" and float(illm[0]["llm_ms"]) >= 0
    assert int(illm[0]["wp_valid"]) == 5 and int(illm[0]["wp_used"]) == 2
    # no store: the prompt has no learned examples either way, so w/o IncL applies
    assert {r["status"] for r in rows if r["method"] == "wo_incl" and r["run"] != "2"} == {"ok"}
    # the third request failed: a failure of every guided method, counted, not hidden
    assert illm[2]["status"] == "fail" and "LLMError" in illm[2]["error"]
    details = (out / "details_lines.md").read_text()
    assert "| 50 | iLLM-A* | 2 | 0 | 0 | 0 | 1 |" in details
    assert "llm: model 'm'" in (out / "main_lines.md").read_text()


def test_tabulate_merges_saved_runs(tmp_path):
    a = evaluate(tmp_path, "--methods", "astar", "--no-figures", name="a")
    b = evaluate(tmp_path, "--methods", "illm", "--no-figures", name="b")
    out = tmp_path / "merged"
    argv = ["--tabulate", str(a), str(b), "--out", str(out), "--quiet"]
    assert ev.run(parse(argv)) == 0
    rows = read_rows(out)
    assert sorted({r["method"] for r in rows}) == ["astar", "illm", "opt"]
    assert len(rows) == 6                      # Opt-A* of b replaced Opt-A* of a
    by = {(r["method"], r["run"]): r for r in rows}
    assert by[("astar", "0")]["length"] == by[("opt", "0")]["length"]
    assert "vs A*" in (out / "speedup_lines.md").read_text()
    assert (out / "example_lines.png").exists()
    assert ev.run(parse(["--tabulate", str(tmp_path / "none"), "--out", str(out), "--quiet"])) == 1


def test_planner_column_only_for_the_coarse_source(tmp_path):
    out = evaluate(tmp_path, "--methods", "main", "--no-figures", name="coarse")
    rows = read_rows(out)
    planner = [r for r in rows if r["method"] == "planner"]
    assert planner and all(r["status"] == "ok" and float(r["pct"]) >= 100 for r in planner)
    # the planner's configuration: every coarse corner guides the search
    assert all(r["wp_used"] == r["wp_valid"] for r in planner)
    assert "iLLM-A* (planner)" in (out / "main_lines.md").read_text()
    out = evaluate(tmp_path, "--methods", "main", "--source", "simulated", "--no-figures", name="sim")
    assert {r["status"] for r in read_rows(out) if r["method"] == "planner"} == {"n/a"}
    assert "iLLM-A* (planner)" not in (out / "main_lines.md").read_text()


def test_partial_time_outs_are_lower_bounds(tmp_path):
    cfg = ev.EvalConfig(sizes=(50,), runs=2, methods=("opt", "llm_py", "illm"))
    base = {"family": "lines", "n": 50, "error": None, "expansions": 1}
    rows = []
    for run in (0, 1):
        rows.append({**base, "run": run, "method": "opt", "status": "ok", "pct": 100.0, "time_s": 0.01,
                     "mem_bytes": 1000})
        rows.append({**base, "run": run, "method": "illm", "status": "ok", "pct": 101.0, "time_s": 0.001,
                     "mem_bytes": 1000})
    rows.append({**base, "run": 0, "method": "llm_py", "status": "ok", "pct": 103.0, "time_s": 1.0,
                 "mem_bytes": 500})
    rows.append({**base, "run": 1, "method": "llm_py", "status": "timeout", "limit_s": 60.0})
    ev.write_outputs(cfg, rows, [], tmp_path, 0.0)
    line = next(row for row in (tmp_path / "main_lines.md").read_text().splitlines() if row.startswith("| 50 |"))
    cells = [c.strip() for c in line.split("|")[1:-1]]
    assert ">= 30.50" in cells                      # (1 + 60) / 2
    assert "103.00 (1 t/o)" in cells
    speed = (tmp_path / "speedup_lines.md").read_text()
    assert ">= 30,500x" in speed


def test_guided_memory_is_below_opt_astar_on_a_larger_map(tmp_path):
    # The paper's memory claim: iLLM-A* explores a small part of the map and
    # (with tiled storage) allocates for that part only, while plain Opt-A*
    # stores every cell. Same accounting (tracemalloc peak) for both.
    out = tmp_path / "mem"
    argv = ["--sizes", "200", "--runs", "2", "--methods", "opt,llm,illm", "--source", "coarse",
            "--out", str(out), "--quiet", "--no-figures"]
    assert ev.run(parse(argv)) == 0
    rows = read_rows(out)
    for run in ("0", "1"):
        mem = {r["method"]: float(r["mem_bytes"]) for r in rows if r["run"] == run and r["status"] == "ok"}
        assert set(mem) == {"opt", "llm", "illm"}
        # 200 x 200 cells at >= 10 bytes each for the dense search
        assert mem["opt"] >= 200 * 200 * 10
        assert mem["illm"] < 0.5 * mem["opt"]
        assert mem["llm"] < 0.5 * mem["opt"]


def test_a_compiled_search_is_timed_by_the_median_of_its_runs():
    times = iter([9.0, 5.0, 1.0, 3.0, 2.0, 4.0])   # the first, traced run is not timed

    def call(_limit):
        return [(0, 0), (1, 0)], 2, next(times), {}
    res = runner._measure(call, 10.0, compiled=True)
    assert runner.COMPILED_REPEATS == 5
    assert res["status"] == "ok" and res["time_s"] == 3.0

    once = iter([7.0, 99.0])                         # plain Python: timed first, once

    def py_call(_limit):
        return [(0, 0), (1, 0)], 2, next(once), {}
    assert runner._measure(py_call, 10.0, compiled=False)["time_s"] == 7.0


# -- without matplotlib (issue 12, item 11) ---------------------------------------------

def test_figures_without_matplotlib_are_refused_before_any_work(tmp_path, monkeypatch, capsys):
    import sys
    monkeypatch.setitem(sys.modules, "matplotlib", None)     # import matplotlib -> ImportError
    out = tmp_path / "out"
    argv = ["--sizes", "50", "--runs", "1", "--methods", "opt", "--out", str(out), "--quiet"]
    assert ev.run(parse(argv)) == 2
    err = capsys.readouterr().err
    assert "matplotlib" in err and "illm_planner[plot]" in err and "--no-figures" in err
    assert not (out / "runs.csv").exists()                  # nothing was computed
    # Without figures the same run works.
    assert ev.run(parse(argv + ["--no-figures"])) == 0
    assert (out / "runs.csv").exists()

def test_corridors_family_tables_clearance_with_and_without_costs(tmp_path, capsys):
    from illm_planner.evaluation.corridors import corridor_rows
    from illm_planner.evaluation.evaluate import main as evaluate_main

    assert evaluate_main(["--family", "corridors", "--sizes", "100", "--runs", "2", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "corridors.md").read_text()
    assert "| 100 | costs |" in text and "| 100 | binary + smooth |" in text
    assert "Not one of the paper's tables" in capsys.readouterr().out
    rows = corridor_rows([100], 2)
    by = {(r["run"], r["variant"]): r for r in rows}
    for run in range(2):
        binary, costs = by[(run, "binary")], by[(run, "costs")]
        assert costs["mean_clearance"] >= 1.5 * binary["mean_clearance"]
        assert costs["pct"] <= 110.0 and binary["pct"] == pytest.approx(100.0)
        for name in ("binary", "costs"):
            assert by[(run, name + " + smooth")]["length"] <= by[(run, name)]["length"] + 1e-9
        assert by[(run, "costs + smooth")]["cost"] <= costs["cost"] + 1e-9


def _llm_answers(seeds, n=50):
    from llm_server import chat_reply
    out = {}
    for seed in seeds:
        p = make_problem("lines", n, seed)
        path = plan_path(p.to_grid(), p.start, p.goal).path
        pts = [path[len(path) * k // 6].tolist() for k in range(1, 6)]
        out[seed] = chat_reply(json.dumps({"waypoints": [list(p.start)] + pts + [list(p.goal)]}))
    return out


def _llm_argv(server, out, runs, *extra):
    return ["--sizes", "50", "--runs", str(runs), "--source", "llm", "--llm-url", server.url, "--model", "m",
            "--methods", "opt,illm", "--out", str(out), "--quiet", "--no-figures"] + list(extra)


def test_llm_answers_are_cached_so_a_rerun_and_a_resume_ask_nothing_twice(tmp_path):
    from llm_server import LLMServer, Reply
    answers = _llm_answers(range(4))
    cache = tmp_path / "cache"
    with LLMServer([Reply(body=answers[s]) for s in (0, 1)]) as server:
        assert ev.run(parse(_llm_argv(server, tmp_path / "a", 2, "--llm-cache", str(cache)))) == 0
        assert len(server.requests) == 2
    first = read_rows(tmp_path / "a")
    # Rerun, wider (an interrupted run resumed with more runs): only the new problems are asked.
    with LLMServer([Reply(body=answers[s]) for s in (2, 3)]) as server:
        argv = _llm_argv(server, tmp_path / "b", 4, "--llm-cache", str(cache), "--llm-concurrency", "2")
        assert ev.run(parse(argv)) == 0
        # Two requests in flight at once, for the two problems not in the cache.
        assert len(server.requests) == 2
        starts = {r.json["messages"][-1]["content"].rsplit("start: ", 1)[1].split("\n")[0]
                  for r in server.requests}
        assert len(starts) == 2
    again = read_rows(tmp_path / "b")
    ok = {int(r["run"]): r for r in again if r["method"] == "illm"}
    # (with two in flight the script's answers may go to either problem: only 0 and 1 are pinned)
    assert sorted(ok) == [0, 1, 2, 3] and ok[0]["status"] == ok[1]["status"] == "ok"
    # The cached answers give the same rows (timings aside) as the run that paid for them.
    for r in first:
        if r["method"] == "illm":
            assert ok[int(r["run"])]["wp_valid"] == r["wp_valid"] and ok[int(r["run"])]["length"] == r["length"]
    assert ok[0]["examples_used"] == "0" and int(ok[0]["prompt_tokens"]) > 0


def test_llm_failures_are_not_replayed_to_a_later_run(tmp_path):
    from llm_server import LLMServer, Reply
    answers = _llm_answers([0])
    cache = tmp_path / "cache"
    with LLMServer([Reply(400)]) as server:
        assert ev.run(parse(_llm_argv(server, tmp_path / "a", 1, "--llm-cache", str(cache)))) == 0
        assert len(server.requests) == 1  # the measuring pass reused the failure, did not ask again
    assert {r["status"] for r in read_rows(tmp_path / "a") if r["method"] == "illm"} == {"fail"}
    with LLMServer([Reply(body=answers[0])]) as server:
        assert ev.run(parse(_llm_argv(server, tmp_path / "b", 1, "--llm-cache", str(cache)))) == 0
        assert len(server.requests) == 1
    assert {r["status"] for r in read_rows(tmp_path / "b") if r["method"] == "illm"} == {"ok"}


def test_llm_progress_shows_an_eta(tmp_path, capsys):
    from llm_server import LLMServer, Reply
    answers = _llm_answers([0, 1])
    with LLMServer([Reply(body=answers[s]) for s in (0, 1)]) as server:
        argv = [a for a in _llm_argv(server, tmp_path / "a", 2) if a != "--quiet"]
        assert ev.run(parse(argv)) == 0
    err = capsys.readouterr().err
    assert "left" in err and "LLM lines N=50" in err and "2/2 answers usable, 2 request(s) sent" in err
    assert (tmp_path / "a" / "llm_cache").is_dir()


def test_llm_cache_key_covers_the_request(tmp_path):
    from illm_planner.evaluation.llm_cache import request_key
    from illm_planner.guidance.llm_client import LLMConfig
    cfg = LLMConfig("http://127.0.0.1:1/v1", "m")
    msgs = [{"role": "user", "content": "a"}]
    k = request_key(cfg, msgs, 100, {"type": "object"})
    assert k == request_key(LLMConfig("http://127.0.0.1:2/v1", "m"), msgs, 100, {"type": "object"})
    assert len({k, request_key(cfg, msgs, 101, {"type": "object"}), request_key(cfg, msgs, 100, None),
                request_key(LLMConfig("http://127.0.0.1:1/v1", "m2"), msgs, 100, {"type": "object"}),
                request_key(cfg, [{"role": "user", "content": "b"}], 100, {"type": "object"})}) == 5
