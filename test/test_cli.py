"""``illm-planner`` in-process: plan (JSON fields, exit codes, --repeat, LLM flags), train, bench-guided.

Each test calls :func:`illm_planner.cli.main` with an argv list and reads what
it printed through ``capsys``; maps and scenario files are written to
``tmp_path``. The LLM is a scripted server on 127.0.0.1 (``test/llm_server.py``).
"""

import json
import os
import re
import statistics

import numpy as np
import pytest
from llm_server import LLMServer, Reply, chat_reply

from illm_planner import config as config_mod
from illm_planner import planner as planner_mod
from illm_planner.cli import main
from illm_planner.config import PlannerConfig
from illm_planner.core.maps import load_scenarios
from illm_planner.evaluation.baseline import dijkstra_reference
from illm_planner.guidance.store import validate_episode

# 10 x 8. Column 4 rows 2..6 and column 7 rows 4..7 are walls, row 4 columns
# 7..9 closes the pocket x 8..9, y 5..7 (unreachable from outside).
MAP_ROWS = [
    "..........",
    "..........",
    "....@.....",
    "....@.....",
    "....@..@@@",
    "....@..@..",
    "....@..@..",
    ".......@..",
]
BLOCKED = np.array([[c == "@" for c in r] for r in MAP_ROWS], dtype=bool)
# The prompt's barriers for this map, by hand: (7, 4) belongs to the longer vertical run.
MAP_H = "horizontal_barriers: [[4, 7, 9]]"
MAP_V = "vertical_barriers: [[4, 2, 6], [7, 4, 7]]"
PLAN_KEYS = {"start", "goal", "found", "length", "optimal", "expansions", "search_ms", "source",
             "waypoints", "fallback", "waypoints_raw", "waypoints_selected", "llm_ms", "stored"}


@pytest.fixture
def map_file(tmp_path):
    p = tmp_path / "small.map"
    p.write_text("type octile\nheight 8\nwidth 10\nmap\n" + "\n".join(MAP_ROWS) + "\n")
    return p


def run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def json_lines(out):
    return [json.loads(line) for line in out.splitlines() if line.strip()]


def optimal(start, goal, connectivity=8):
    return float(dijkstra_reference(BLOCKED, start, connectivity)[goal[1], goal[0]])


def check_path(path, start, goal):
    p = np.asarray(path)
    assert p[0].tolist() == list(start) and p[-1].tolist() == list(goal)
    assert not BLOCKED[p[:, 1], p[:, 0]].any()
    assert (np.abs(np.diff(p, axis=0)).max(axis=1) == 1).all()


# -- plan: one query -----------------------------------------------------------

def test_plan_json_fields(capsys, map_file):
    rc, out, err = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--json", "--path")
    assert rc == 0, err
    (o,) = json_lines(out)
    assert PLAN_KEYS | {"path"} <= set(o)
    assert o["start"] == [0, 7] and o["goal"] == [9, 0] and o["found"] is True
    assert o["length"] == pytest.approx(optimal((0, 7), (9, 0)), abs=1e-5)
    assert o["optimal"] is None
    assert isinstance(o["expansions"], int) and o["expansions"] > 0
    assert isinstance(o["search_ms"], float) and o["search_ms"] >= 0
    # No LLM anywhere: auto means coarse.
    assert o["source"] == "coarse" and o["fallback"] is None and o["llm_ms"] is None
    assert o["waypoints"] == o["waypoints_selected"] and o["waypoints"]
    assert all(not BLOCKED[y, x] for x, y in o["waypoints"])
    assert o["stored"] is None
    check_path(o["path"], (0, 7), (9, 0))
    assert o["length"] == pytest.approx(
        sum(np.hypot(*d) for d in np.diff(np.asarray(o["path"]), axis=0)), abs=1e-5)


def test_plan_none_is_optimal_and_text_output(capsys, map_file):
    rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--waypoints", "none")
    assert rc == 0
    m = re.search(r"\(0, 7\) -> \(9, 0\): length ([0-9.]+)", out)
    assert m, out
    assert float(m.group(1)) == pytest.approx(optimal((0, 7), (9, 0)), abs=1e-4)
    assert "source none" in out and "0 waypoint(s)" in out
    rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--waypoints", "none",
                     "--json")
    (o,) = json_lines(out)
    assert o["source"] == "none" and o["waypoints"] == [] and "path" not in o


def test_plan_connectivity_4(capsys, map_file):
    rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--waypoints", "none",
                     "--connectivity", 4, "--json", "--path")
    assert rc == 0
    (o,) = json_lines(out)
    assert o["length"] == pytest.approx(optimal((0, 7), (9, 0), 4), abs=1e-6)
    assert (np.abs(np.diff(np.asarray(o["path"]), axis=0)).sum(axis=1) == 1).all()


def test_plan_npy_map(capsys, tmp_path):
    p = tmp_path / "g.npy"
    np.save(p, np.where(BLOCKED, 100, 0).astype(np.int8))
    rc, out, _ = run(capsys, "plan", "--map", p, "--start", 0, 7, "--goal", 9, 0, "--waypoints", "none", "--json")
    assert rc == 0
    assert json_lines(out)[0]["length"] == pytest.approx(optimal((0, 7), (9, 0)), abs=1e-5)


def test_plan_tolerance(capsys, map_file):
    # (4, 4) is on the wall; (3, 4) and (5, 4) are 1 away, the smaller column wins.
    rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 4, 4, "--tolerance", 1.5,
                     "--json", "--path")
    assert rc == 0
    (o,) = json_lines(out)
    assert o["found"] and o["reached"] == [3, 4] and o["path"][-1] == [3, 4]


# -- plan: exit codes ------------------------------------------------------------

def test_missing_map_file_exits_2(capsys, tmp_path):
    rc, out, err = run(capsys, "plan", "--map", tmp_path / "nope.map", "--start", 0, 0, "--goal", 1, 1)
    assert rc == 2 and out == ""
    assert "nope.map" in err and "does not exist" in err


def test_malformed_map_file_exits_2(capsys, tmp_path):
    p = tmp_path / "bad.map"
    p.write_text("type octile\nheight 3\nwidth 4\nmap\n....\n..\n")
    rc, _, err = run(capsys, "plan", "--map", p, "--start", 0, 0, "--goal", 1, 0)
    assert rc == 2 and "bad.map" in err


@pytest.mark.parametrize("start,goal,needle", [
    ((10, 0), (9, 0), "start (10, 0) is off the map"),
    ((0, 0), (0, -1), "goal (0, -1) is off the map"),
    ((4, 3), (9, 0), "start (4, 3) is blocked"),
    ((0, 0), (4, 3), "goal (4, 3) is blocked"),
])
def test_bad_endpoints_exit_2(capsys, map_file, start, goal, needle):
    rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", *start, "--goal", *goal, "--json")
    assert rc == 2
    (o,) = json_lines(out)
    assert o["found"] is False and o["length"] is None and needle in o["error"]


def test_no_path_exits_3(capsys, map_file):
    rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 0, "--goal", 9, 7, "--json")
    assert rc == 3
    (o,) = json_lines(out)
    assert o["found"] is False and "no path" in o["error"]
    rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 0, "--goal", 9, 7)
    assert rc == 3 and "no path" in out


def test_start_without_goal_exits_2(capsys, map_file):
    rc, _, err = run(capsys, "plan", "--map", map_file, "--start", 0, 0)
    assert rc == 2 and "--goal" in err


@pytest.mark.parametrize("goal,flags,needle", [
    ((9, 0), ["--repeat", "0"], "--repeat"),
    ((9, 0), ["--select-count", "0"], "select_count"),
    ((9, 0), ["--tolerance", "-1"], "tolerance"),
    ((9, 0), ["--tolerance", "nan"], "tolerance"),
    ((4, 4), ["--tolerance", "inf"], "tolerance"),
])
def test_bad_numbers_exit_2(capsys, map_file, goal, flags, needle):
    rc, out, err = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", *goal, *flags, "--json")
    assert rc == 2
    assert needle in err + out


def test_negative_limit_exits_2(capsys, map_file, tmp_path):
    # --limit -1 must not mean "all but the last problem".
    scen = tmp_path / "s.scen"
    scen.write_text("version 1\n0\tsmall.map\t10\t8\t0\t7\t9\t0\t1\n0\tsmall.map\t10\t8\t0\t7\t3\t0\t1\n")
    rc, out, err = run(capsys, "plan", "--map", map_file, "--scen", scen, "--limit", -1, "--waypoints", "none",
                       "--json")
    assert rc == 2 and "--limit" in err


def test_unknown_choice_is_an_argparse_error(capsys, map_file):
    with pytest.raises(SystemExit) as info:
        main(["plan", "--map", str(map_file), "--start", "0", "0", "--goal", "1", "1", "--waypoints", "magic"])
    assert info.value.code == 2
    assert "--waypoints" in capsys.readouterr().err


# -- plan: scenarios ----------------------------------------------------------------

def test_plan_scen_file(capsys, map_file, tmp_path):
    scen = tmp_path / "small.scen"
    o1, o2 = optimal((0, 7), (9, 0)), optimal((3, 0), (6, 7))
    scen.write_text("version 1\n"
                    f"0\tsmall.map\t10\t8\t0\t7\t9\t0\t{o1:.8f}\n"
                    f"0\tsmall.map\t10\t8\t0\t0\t9\t7\t99\n"
                    f"0\tsmall.map\t10\t8\t3\t0\t6\t7\t{o2:.8f}\n")
    rc, out, _ = run(capsys, "plan", "--map", map_file, "--scen", scen, "--waypoints", "none", "--json")
    rows = json_lines(out)
    assert rc == 3, "one unreachable problem makes the run exit 3"
    assert [r["found"] for r in rows] == [True, False, True]
    assert rows[0]["optimal"] == pytest.approx(o1, abs=1e-7) and rows[1]["optimal"] == 99
    assert rows[0]["length"] == pytest.approx(o1, abs=1e-4)
    assert rows[2]["length"] == pytest.approx(o2, abs=1e-4)
    rc, out, _ = run(capsys, "plan", "--map", map_file, "--scen", scen, "--limit", 1, "--waypoints", "none",
                     "--json")
    assert rc == 0 and len(json_lines(out)) == 1


def test_plan_movingai_room_scen(capsys, movingai_dir):
    room = movingai_dir / "room"
    scen = room / "room-64-64-8-random-1.scen"
    rc, out, err = run(capsys, "plan", "--map", room / "room-64-64-8.map", "--scen", scen, "--limit", 5,
                       "--waypoints", "none", "--json")
    assert rc == 0, err
    rows = json_lines(out)
    expected = load_scenarios(scen)[:5]
    assert len(rows) == 5
    for row, s in zip(rows, expected):
        assert row["start"] == list(s.start) and row["goal"] == list(s.goal)
        assert row["found"] and row["source"] == "none"
        assert row["optimal"] == pytest.approx(s.optimal, abs=1e-9)
        assert row["length"] == pytest.approx(s.optimal, abs=1e-4)


# -- plan: --repeat -----------------------------------------------------------------

@pytest.fixture
def plan_calls(monkeypatch):
    """Record every IllmPlanner.plan call's search_ms."""
    calls = []
    orig = planner_mod.IllmPlanner.plan

    def counting(self, *a, **k):
        res = orig(self, *a, **k)
        calls.append(res.search_ms)
        return res

    monkeypatch.setattr(planner_mod.IllmPlanner, "plan", counting)
    return calls


def test_repeat_reports_the_median(capsys, map_file, plan_calls):
    rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--waypoints", "none",
                     "--repeat", 3, "--json")
    assert rc == 0
    (o,) = json_lines(out)
    assert len(plan_calls) == 3
    assert o["search_ms"] == pytest.approx(round(statistics.median(plan_calls), 4), abs=1e-9)


# -- plan: LLM flags -------------------------------------------------------------------

def test_waypoints_llm_without_url_exits_2(capsys, map_file):
    rc, out, err = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--waypoints", "llm")
    assert rc == 2 and out == ""
    assert "--llm-url" in err and "ILLM_LLM_BASE_URL" in err


def test_waypoints_llm_with_a_loopback_server(capsys, map_file, plan_calls):
    # Along the coarse plan's path (a detour is refused as longer than it).
    reply = "Generated Path: [[0, 7], [2, 5], [3, 2], [6, 0], [9, 0]]"
    with LLMServer([chat_reply(reply)]) as server:
        rc, out, err = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0,
                           "--waypoints", "llm", "--llm-url", server.url, "--model", "tiny",
                           "--repeat", 3, "--json", "--path")
        reqs = server.requests
    assert rc == 0, err
    (o,) = json_lines(out)
    assert o["source"] == "llm" and o["fallback"] is None
    assert isinstance(o["llm_ms"], float) and o["llm_ms"] > 0
    assert o["waypoints_raw"] == [[0, 7], [2, 5], [3, 2], [6, 0], [9, 0]]
    assert o["waypoints_selected"] == [[2, 5], [3, 2]] == o["waypoints"]
    check_path(o["path"], (0, 7), (9, 0))
    # An LLM answer is not repeated: one round trip, one plan.
    assert len(reqs) == 1 and len(plan_calls) == 1
    body = reqs[0].json
    assert body["model"] == "tiny"
    user = body["messages"][-1]["content"]
    for line in ("start: [0, 7]", "goal: [9, 0]", "map_size: [10, 8]", MAP_H, MAP_V):
        assert line in user


def test_plan_json_reports_the_llm_step(capsys, map_file):
    reply = '{"waypoints": [[0, 7], [3, 7], [5, 1], [8, 2], [9, 0]]}'
    with LLMServer([chat_reply(reply)]) as server:
        rc, out, err = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0,
                           "--llm-url", server.url, "--json", "--llm-context-tokens", 2048,
                           "--llm-max-tokens", 4000, "--llm-response-format", "json_object_schema")
        body = server.requests[0].json
    assert rc == 0, err
    (o,) = json_lines(out)
    llm = o["llm"]
    assert llm["reply"] == reply and llm["finish_reason"] == "stop"
    assert (llm["prompt_tokens"], llm["completion_tokens"], llm["examples_used"]) == (12, 7, 0)
    assert llm["context_tokens"] == 2048 and body["max_tokens"] == llm["max_tokens"] < 2048 - 600
    assert body["response_format"]["type"] == "json_object"
    assert llm["points"] == [[0, 7], [3, 7], [5, 1], [8, 2], [9, 0]]


def test_plan_json_reports_the_route_guard(capsys, map_file):
    # Up the left edge, then along the top: a third longer than the sketch; the guard refuses it.
    reply = '{"waypoints": [[0, 1], [0, 0]]}'
    outs = []
    for flags in ([], ["--no-llm-route-guard"], ["--llm-route-margin", 5]):
        with LLMServer([chat_reply(reply)]) as server:
            rc, out, err = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0,
                               "--llm-url", server.url, "--json", *flags)
        assert rc == 0, err
        outs.append(json_lines(out)[0])
    guarded, off, wide = outs
    assert guarded["source"] == "coarse" and "longer than the coarse sketch" in guarded["fallback"]
    assert guarded["llm"]["route_check"]["reason"] in guarded["fallback"]
    assert off["source"] == "llm" and off["llm"]["route_check"] is None
    assert wide["source"] == "llm" and wide["llm"]["route_check"]["margin"] == 5


def test_plan_text_names_the_llm_step(capsys, map_file):
    with LLMServer([chat_reply('{"waypoints": [[0, 7], [2, 5], [3, 2], [9, 0]]}')]) as server:
        rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0,
                         "--llm-url", server.url)
    assert rc == 0 and "source llm" in out
    assert "(0 example(s), 12 prompt tokens, finish stop)" in out


def test_plan_json_keeps_the_llm_answer_after_a_fallback(capsys, map_file):
    reply = "Generated Path: [[0, 7], [30, 70], [9, 0]]"
    with LLMServer([chat_reply(reply)]) as server:
        rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0,
                         "--llm-url", server.url, "--json")
    (o,) = json_lines(out)
    assert rc == 0 and o["source"] == "coarse" and "none is a usable waypoint" in o["fallback"]
    assert o["llm"]["reply"] == reply and o["llm"]["dropped"] == {"off_map": 1, "endpoint": 2}


def test_llm_url_from_the_environment(capsys, map_file, monkeypatch):
    with LLMServer([chat_reply("Generated Path: [[0, 7], [5, 1], [9, 0]]")]) as server:
        monkeypatch.setenv("ILLM_LLM_BASE_URL", server.url)
        monkeypatch.setenv("ILLM_LLM_MODEL", "env-model")
        rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--json")
        reqs = server.requests
    assert rc == 0
    (o,) = json_lines(out)
    assert o["source"] == "llm" and o["waypoints_selected"] == [[5, 1]]
    assert len(reqs) == 1 and reqs[0].json["model"] == "env-model"


def test_llm_failure_is_a_fallback_not_an_error(capsys, map_file):
    with LLMServer([Reply(500), Reply(500), Reply(500)]) as server:
        rc, out, err = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0,
                           "--llm-url", server.url, "--json")
    assert rc == 0
    (o,) = json_lines(out)
    assert o["found"] and o["source"] == "coarse"
    assert "HTTP 500" in o["fallback"] and o["llm_ms"] is None


def test_learn_flag_agrees_with_the_store_file(capsys, map_file, tmp_path):
    store = tmp_path / "store.json"
    with LLMServer([chat_reply("Generated Path: [[0, 7], [2, 5], [3, 2], [6, 0], [9, 0]]")]) as server:
        rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--llm-url",
                         server.url, "--store", store, "--learn", "--json")
    assert rc == 0
    (o,) = json_lines(out)
    assert isinstance(o["stored"], bool) and o["learn_reason"]
    assert o["learn_reason"].startswith("qualifies" if o["stored"] else "rejected")
    n = len(json.loads(store.read_text())["episodes"]) if store.exists() else 0
    assert n == int(o["stored"])
    rc, out, _ = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--waypoints", "coarse",
                     "--store", store, "--learn", "--json")
    (o,) = json_lines(out)
    assert o["stored"] is False and "not an LLM plan" in o["learn_reason"]


# -- train -------------------------------------------------------------------------------

_VERDICT = re.compile(r"^map (\d+)/(\d+) \(seed (\d+)\): (stored|rejected) - (.+); store holds (\d+)$")


def _check_train_output(out, store, maps):
    lines = out.strip().splitlines()
    verdicts = [_VERDICT.match(line) for line in lines[:-1]]
    assert all(verdicts), out
    assert [int(m.group(1)) for m in verdicts] == list(range(1, maps + 1))
    stored = [m.group(4) == "stored" for m in verdicts]
    for m in verdicts:
        assert m.group(5).startswith("qualifies" if m.group(4) == "stored" else "rejected")
    # The store's size after each map is the running count (capacity 10 > maps).
    assert [int(m.group(6)) for m in verdicts] == list(np.cumsum(stored))
    assert lines[-1] == f"{sum(stored)} of {maps} episodes stored in {store}"
    episodes = json.loads(store.read_text())["episodes"] if store.exists() else []
    assert len(episodes) == sum(stored)
    for ep in episodes:
        validate_episode(ep)
        assert ep["source"] == "coarse"
    return episodes


def test_train_coarse_teacher(capsys, tmp_path):
    store = tmp_path / "tmp" / "store.json"
    rc, out, err = run(capsys, "train", "--teacher", "coarse", "--maps", 3, "--size", 60, "--store", store)
    assert rc == 0, err
    _check_train_output(out, store, 3)


def test_train_coarse_teacher_with_relaxed_thresholds(capsys, tmp_path, monkeypatch):
    # train has no threshold flags; relax the defaults it starts from so that
    # episodes are actually stored and the file can be checked against the output.
    monkeypatch.setattr(config_mod, "PlannerConfig",
                        lambda: PlannerConfig(theta_length=1.0, theta_time=1e6, theta_memory=1e6))
    store = tmp_path / "store.json"
    rc, out, err = run(capsys, "train", "--teacher", "coarse", "--maps", 3, "--size", 60, "--store", store,
                       "--capacity", 2)
    assert rc == 0, err
    lines = out.strip().splitlines()
    assert lines[-1] == f"3 of 3 episodes stored in {store}"
    assert [line.rsplit(" ", 1)[1] for line in lines[:-1]] == ["1", "2", "2"]
    episodes = json.loads(store.read_text())["episodes"]
    assert len(episodes) == 2 and all(ep["source"] == "coarse" for ep in episodes)
    for ep in episodes:
        validate_episode(ep)
        assert ep["size"] == [60, 60]


def test_train_llm_teacher_skips_failed_answers(capsys, tmp_path):
    store = tmp_path / "store.json"
    with LLMServer([chat_reply("I would rather not.")]) as server:
        rc, out, _ = run(capsys, "train", "--maps", 1, "--size", 60, "--store", store, "--llm-url", server.url)
        assert len(server.requests) == 1
    assert rc == 0
    assert "map 1/1 (seed 0): skipped, LLM failed" in out
    assert out.strip().splitlines()[-1] == f"0 of 1 episodes stored in {store}"
    assert not store.exists()


@pytest.mark.parametrize("argv,needle", [
    (["--maps", "3"], "--llm-url"),          # --teacher llm is the default
    (["--teacher", "coarse", "--maps", "0"], "--maps"),
    (["--teacher", "coarse", "--size", "10"], "--size"),
    (["--teacher", "coarse", "--capacity", "0"], "store_capacity"),
])
def test_train_bad_input_exits_2(capsys, tmp_path, argv, needle):
    rc, out, err = run(capsys, "train", "--store", tmp_path / "s.json", *argv)
    assert rc == 2 and needle in err
    assert not (tmp_path / "s.json").exists()


# -- bench-guided -----------------------------------------------------------------------

def test_bench_guided_prints_its_table(capsys):
    rc, out, err = run(capsys, "bench-guided", "--sizes", 60, "--seeds", 1, "--repeat", 3)
    assert rc == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("guided search with coarse waypoints vs plain Opt-A*")
    assert "median of 3 guided runs" in lines[1]
    head = lines.index(next(line for line in lines if line.split()[:3] == ["N", "plain", "exp"]))
    assert lines[head].split()[9:13] == ["guided", "ms", "plan", "ms"]
    row = lines[head + 1].split()
    assert row[0] == "60" and len(row) == 13
    plain_exp, guided_exp = float(row[1]), float(row[2])
    assert plain_exp > 0 and guided_exp > 0
    assert row[3] == f"{plain_exp / guided_exp:.1f}x"
    search_ms, plan_ms = float(row[5]), float(row[6])
    assert 0 < search_ms < plan_ms, "the plan call includes its search"
    plain_mb, guided_mb = float(row[9]), float(row[10])
    assert plain_mb >= 60 * 60 * 10 / 1e6 and guided_mb > 0
    assert float(row[11]) >= 100.0 - 1e-9, "a guided path cannot beat the optimum"
    target = lines[lines.index("target (issue 17; guided ms as above):") + 1]
    assert "N=450 guided search <= 0.5 ms" in target and "not measured (--sizes has no 450)" in target
    prompt = lines.index(next(line for line in lines if line.startswith("prompt cost")))
    prow = lines[prompt + 2].split()
    assert prow[0] == "60" and len(prow) == 5 and int(prow[4]) <= int(prow[3])
    assert lines[-1].startswith("targets:")


def test_bench_guided_target_verdicts():
    from illm_planner.benchmarks.bench_guided import target_line
    assert target_line("lines", 5, 0.5).endswith("0.500 ms  MET")
    assert target_line("lines", 5, 0.51).endswith("0.510 ms  MISS")
    # The target is defined on five line maps: fewer maps or another family is no verdict.
    assert "not measured" in target_line("lines", 3, 0.2)
    assert "not measured" in target_line("cross", 5, 0.2)


def test_store_that_cannot_be_written_exits_4_not_no_path(tmp_path, capsys):
    from illm_planner.cli import main
    not_a_dir = tmp_path / "a_file"
    not_a_dir.write_text("")
    code = main(["train", "--teacher", "coarse", "--maps", "1", "--size", "60", "--theta-length", "1",
                 "--theta-time", "1", "--theta-memory", "1", "--store", str(not_a_dir / "store.json")])
    assert code == 4
    assert "few-shot store" in capsys.readouterr().err


def test_bench_guided_refuses_bad_sizes(capsys):
    from illm_planner.cli import main
    assert main(["bench-guided", "--sizes", "abc"]) == 2
    assert "--sizes must be comma-separated integers" in capsys.readouterr().err
    assert main(["bench-guided", "--sizes", "60", "--repeat", "0"]) == 2
    assert "--repeat must be >= 1" in capsys.readouterr().err


# -- unbounded reads (issue 12, item 7) ---------------------------------------------------

def _cli(capsys, *argv, timeout=30):
    """``main(argv)`` in a thread: a read that blocks fails the test instead of hanging the suite."""
    import threading
    done = {}
    t = threading.Thread(target=lambda: done.setdefault("rc", main([str(a) for a in argv])), daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), f"illm-planner {argv[0]} did not return within {timeout} s"
    out, err = capsys.readouterr()
    return done["rc"], out, err


@pytest.mark.parametrize("kind", ["fifo", "directory", "/dev/zero"])
def test_store_path_that_is_not_a_regular_file_exits_2(tmp_path, map_file, kind, capsys):
    if kind == "fifo":
        store = tmp_path / "store.json"
        os.mkfifo(store)
    elif kind == "directory":
        store = tmp_path / "store.json"
        store.mkdir()
    else:
        store = kind
    with LLMServer([chat_reply("Generated Path: [[0, 7], [5, 1], [9, 0]]")]) as server:
        rc, _, err = _cli(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0,
                          "--waypoints", "llm", "--llm-url", server.url, "--store", store)
    assert rc == 2, err
    assert "not a regular file" in err


def test_scen_for_another_map_size_exits_2(capsys, map_file, tmp_path):
    scen = tmp_path / "other.scen"
    scen.write_text("version 1\n0\tsmall.map\t64\t64\t0\t7\t9\t0\t12.0\n")
    rc, out, err = run(capsys, "plan", "--map", map_file, "--scen", scen, "--waypoints", "none")
    assert rc == 2 and out == ""
    assert "64 x 64 map" in err and "10 x 8" in err


@pytest.mark.parametrize("case", ["image-dev-zero", "npy-huge-header", "zip-named-npy", "map-fifo"])
def test_hostile_map_files_exit_2_with_a_reason(tmp_path, case, capsys):
    if case == "image-dev-zero":
        path = tmp_path / "m.yaml"
        path.write_text("image: /dev/zero\nresolution: 5e-2\norigin: [0, 0, 0]\n"
                        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
        needle = "not a regular file (a character device)"
    elif case == "npy-huge-header":
        path = tmp_path / "m.npy"
        with open(path, "wb") as f:
            np.lib.format.write_array_header_1_0(
                f, {"descr": "|i1", "fortran_order": False, "shape": (10 ** 10, 10 ** 10)})
        needle = "a map may have"
    elif case == "zip-named-npy":
        path = tmp_path / "m.npy"
        path.write_bytes(b"PK\x03\x04garbage")
        needle = "zip archive"
    else:
        path = tmp_path / "m.map"
        os.mkfifo(path)
        needle = "not a regular file (a FIFO)"
    rc, _, err = _cli(capsys, "plan", "--map", path, "--start", 0, 0, "--goal", 1, 1, "--waypoints", "none")
    assert rc == 2, err
    assert needle in err

def test_plan_smooth_costs_and_clearance_in_json(capsys, map_file):
    rc, out, err = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--json", "--path",
                       "--waypoints", "none")
    assert rc == 0, err
    (grid_o,) = json_lines(out)
    # Smoothing is off by default: `length` is the grid path's, `vertices` its turning cells.
    assert grid_o["smoothed"] is False and grid_o["cost"] == pytest.approx(grid_o["length"])
    assert grid_o["vertices"][0] == [0, 7] and grid_o["vertices"][-1] == [9, 0]
    assert 0 < grid_o["min_clearance"] <= grid_o["mean_clearance"]
    rc, out, err = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--json", "--path",
                       "--waypoints", "none", "--smooth")
    assert rc == 0, err
    (taut,) = json_lines(out)
    assert taut["smoothed"] is True and taut["path"] == grid_o["path"]
    v = np.asarray(taut["vertices"], dtype=float)
    assert taut["length"] == pytest.approx(float(np.hypot(*np.diff(v, axis=0).T).sum()), abs=1e-5)
    assert taut["length"] <= grid_o["length"] + 1e-9
    rc, out, err = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--json",
                       "--waypoints", "none", "--cost-weight", "5", "--inflation-radius", "3", "--cost-scaling",
                       "0.5")
    assert rc == 0, err
    (costed,) = json_lines(out)
    assert costed["cost"] > costed["length"] >= grid_o["length"] - 1e-9
    rc, _, err = run(capsys, "plan", "--map", map_file, "--start", 0, 7, "--goal", 9, 0, "--cost-weight", "-1")
    assert rc == 2 and "cost_weight" in err


def test_train_takes_the_llm_flags_plan_takes(capsys, tmp_path):
    # train once lacked --llm-context-tokens, --llm-max-tokens and --llm-response-format.
    store = tmp_path / "store.json"
    with LLMServer([chat_reply("I would rather not.")]) as server:
        rc, out, err = run(capsys, "train", "--maps", 1, "--size", 60, "--store", store, "--llm-url", server.url,
                           "--llm-context-tokens", 4096, "--llm-max-tokens", 40, "--llm-response-format", "none",
                           "--llm-prompt-throughput", 1e6, "--llm-timeout", 20)
        body = server.requests[0].json
    assert rc == 0, err
    # 40 is below what a 5-point answer may take: the flag caps it.
    assert body["max_tokens"] == 40 and "response_format" not in body


def test_verbose_plan_says_completion_tokens_were_not_reported(capsys, tmp_path, caplog):
    grid = tmp_path / "m.npy"
    np.save(grid, np.zeros((30, 30), dtype=bool))
    answer = chat_reply('{"waypoints": [[5, 5], [10, 12], [20, 20], [24, 26], [28, 28]]}', completion_tokens=None,
                        prompt_tokens=None)
    with LLMServer([Reply(body=answer)]) as server:
        with caplog.at_level("INFO"):
            rc, out, err = run(capsys, "-v", "plan", "--map", grid, "--start", 1, 1, "--goal", 28, 28,
                               "--waypoints", "llm", "--llm-url", server.url, "--json")
    assert rc == 0, err
    text = caplog.text + err
    assert "completion tokens not reported" in text and "None completion tokens" not in text


def test_plan_help_calls_llm_timeout_the_whole_steps_deadline(capsys):
    with pytest.raises(SystemExit):
        main(["plan", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "seconds per LLM request" not in out and "deadline in seconds of a plan with its LLM step" in out


def test_scen_for_another_map_of_the_same_size_exits_2(capsys, map_file, tmp_path):
    """Issue 18 item 11: it was planned on --map and its optimum reported against the wrong map."""
    scen = tmp_path / "other.scen"
    scen.write_text("version 1\n0\tmaps/other.map\t10\t8\t0\t7\t9\t0\t12.0\n")
    rc, out, err = run(capsys, "plan", "--map", map_file, "--scen", scen, "--waypoints", "none")
    assert rc == 2 and out == ""
    assert "problem 1 is for the map 'maps/other.map', not 'small.map'" in err
    # The same map in a directory, or converted to another format, is the same map.
    scen.write_text("version 1\n0\tdao/small.map\t10\t8\t0\t7\t9\t0\t12.0\n")
    rc, out, err = run(capsys, "plan", "--map", map_file, "--scen", scen, "--waypoints", "none")
    assert rc == 0, err
