"""`make run`'s driver: the bundled map, and one real request through the node."""

import numpy as np
import pytest

from illm_planner.demo import DEMO_GOAL, DEMO_START, default_map_path, demo_grid, run_demo
from illm_planner.maps import load_map_server_yaml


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
