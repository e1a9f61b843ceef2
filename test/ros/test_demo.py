"""`make run`'s driver: the bundled map, and one real request through the node."""

import numpy as np

from illm_planner.core.maps import load_map_server_yaml
from illm_planner.ros.demo import DEMO_GOAL, DEMO_START, default_map_path, demo_grid, run_demo


def test_bundled_map_is_the_generated_one():
    path = default_map_path()
    grid = load_map_server_yaml(path)
    ref = demo_grid()
    np.testing.assert_array_equal(grid.values, ref.values)
    assert grid.frame == ref.frame
    assert (grid.width, grid.height, grid.frame.resolution) == (200, 200, 0.05)
    assert (grid.frame.origin_x, grid.frame.origin_y) != (0.0, 0.0)
    for what, (x, y) in (("start", DEMO_START), ("goal", DEMO_GOAL)):
        assert grid.is_free(*grid.world_to_cell(x, y, what)), what


def test_run_demo_plans_prints_and_draws(tmp_path, capsys):
    out = tmp_path / "demo.png"
    assert run_demo(["--out", str(out), "--timeout", "60"]) == 0
    text = capsys.readouterr().out
    for words in ("source: coarse", "waypoints: raw", "path:", " m (", "search", "expansions:"):
        assert words in text, words
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000


def test_run_demo_reports_an_unreachable_goal(tmp_path, capsys):
    # (3.775, -4.725) is the centre of a pallet in the staging area
    assert run_demo(["--goal", "3.775", "-4.725", "--out", "-", "--timeout", "60"]) == 1
    err = capsys.readouterr().err
    assert "no path" in err and "GoalOccupiedError" in err


def test_run_demo_refuses_bad_parameters(capsys):
    assert run_demo(["--param", "connectivity=6", "--out", "-"]) == 2
    assert "connectivity" in capsys.readouterr().err


def test_run_demo_uses_the_llm_from_the_environment(monkeypatch, capsys):
    from llm_server import LLMServer, Reply, chat_reply

    answer = "Generated Path: [[12, 15], [60, 98], [140, 157], [182, 187]]"
    with LLMServer([Reply(body=chat_reply(answer))]) as server:
        monkeypatch.setenv("ILLM_LLM_BASE_URL", server.url)
        monkeypatch.setenv("ILLM_LLM_MODEL", "demo-model")
        assert run_demo(["--out", "-", "--timeout", "60"]) == 0
        assert len(server.requests) == 1 and server.requests[0].json["model"] == "demo-model"
    out = capsys.readouterr().out
    assert "source: llm" in out and "fallback" not in out
