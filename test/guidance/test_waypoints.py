"""Parsing LLM replies, cleaning waypoints on a map, and selecting a subset."""

import math

import numpy as np
import pytest

from illm_planner.core.errors import InputError, OutOfBoundsError
from illm_planner.core.grid import Grid
from illm_planner.guidance.errors import LLMError
from illm_planner.guidance.waypoints import (
    DROP_REASONS,
    MAX_POINTS,
    MAX_TEXT_CHARS,
    STRATEGIES,
    clean_waypoints,
    parse_reply,
    parse_waypoints,
    select_waypoints,
)

# -- parsing ---------------------------------------------------------------

PAPER_ANSWER = ("Generated Path: [[94, 321], [217, 211], [341, 275], [464, 387], [588, 421], "
                "[650, 544], [706, 668]]")


def test_parses_the_papers_answer_format():
    pts = parse_waypoints(PAPER_ANSWER)
    assert pts == [(94.0, 321.0), (217.0, 211.0), (341.0, 275.0), (464.0, 387.0),
                   (588.0, 421.0), (650.0, 544.0), (706.0, 668.0)]
    assert all(isinstance(c, float) for p in pts for c in p)
    assert parse_reply(PAPER_ANSWER).source == "marker"


def test_prose_only_raises_llm_error():
    with pytest.raises(LLMError, match="no waypoint list in the reply"):
        parse_waypoints("I cannot find a path; the goal seems enclosed by [walls].")
    with pytest.raises(LLMError, match="no waypoint list"):
        parse_waypoints("")
    with pytest.raises(LLMError, match="no waypoint list"):
        parse_waypoints(None)


def test_marker_list_wins_over_later_lists():
    text = ("Generated Path: [[1, 1], [2, 2]]\n"
            "Explanation: the barriers [[5, 0, 9]] and [[3, 4], [4, 5]] were avoided.")
    assert parse_waypoints(text) == [(1, 1), (2, 2)]


def test_last_marker_is_used_when_the_model_restates_its_answer():
    text = "Generated Path: [[1, 1]]\nWait, better:\nGenerated Path: [[7, 7], [8, 8]]"
    assert parse_waypoints(text) == [(7, 7), (8, 8)]


def test_without_marker_the_last_list_wins():
    text = "First try [[0, 0], [1, 1]]. Corrected: [[2, 3], [4, 5]] is the answer."
    assert parse_waypoints(text) == [(2, 3), (4, 5)]
    assert parse_reply(text).source == "last_list"


def test_code_fence_and_markdown_around_the_list():
    text = "Here you go:\n**Generated Path:**\n```json\n[\n  [10, 20],\n  [30, 40]\n]\n```\nDone."
    assert parse_waypoints(text) == [(10, 20), (30, 40)]


def test_floats_signs_exponents_tuples_and_trailing_commas():
    text = "path = [(1.5, 2.25), (3., -4), (+5, 6e1), [.5, 7E-1],]"
    assert parse_waypoints(text) == [(1.5, 2.25), (3.0, -4.0), (5.0, 60.0), (0.5, 0.7)]


def test_tuple_of_tuples_and_quoted_numbers():
    assert parse_waypoints('(( 1 , 2 ),\n( 3 , 4 ))') == [(1, 2), (3, 4)]
    assert parse_waypoints('[["1", "2"], [\'3\', \'4\']]') == [(1, 2), (3, 4)]


def test_non_finite_and_wrong_arity_items_are_skipped_and_counted():
    text = "Generated Path: [[1, 2], [NaN, 3], [Infinity, 1], [-inf, 0], [1e999, 2], [4], [5, 6, 7], [8, 9]]"
    r = parse_reply(text)
    assert r.points == [(1, 2), (8, 9)]
    assert r.skipped == {"non_finite": 4, "arity": 2}
    assert all(math.isfinite(c) for p in r.points for c in p)


def test_null_strings_and_nested_items_are_malformed_not_fatal():
    r = parse_reply('[[1, 2], [null, 3], ["a", 4], [[5, 6]], [None, 1], [7, 8]]')
    assert r.points == [(1, 2), (7, 8)]
    assert r.skipped == {"malformed": 4}


def test_list_of_only_bad_items_raises_and_says_why():
    with pytest.raises(LLMError, match="non_finite=2"):
        parse_waypoints("Generated Path: [[nan, nan], [inf, 1]]")


def test_truncated_json_keeps_the_complete_pairs_before_the_cut():
    r = parse_reply("Generated Path: [[1, 2], [3, 4], [5,")
    assert r.points == [(1, 2), (3, 4)]
    assert r.truncated
    r = parse_reply("Generated Path: [[1, 2], [3, 4], ... and so on")
    assert r.points == [(1, 2), (3, 4)]
    assert r.truncated
    with pytest.raises(LLMError):
        parse_waypoints("Generated Path: [[1,")


def test_reasoning_block_drafts_lose_to_the_final_answer():
    text = "<think>Maybe Generated Path: [[9, 9], [8, 8]]? No.</think>\nFinal: [[1, 2], [3, 4]]"
    assert parse_waypoints(text) == [(1, 2), (3, 4)]
    # A reply cut off while reasoning has no answer: its drafts are not one.
    with pytest.raises(LLMError):
        parse_waypoints("<think>Generated Path: [[9, 9]]")


def test_waypoints_are_never_read_from_reasoning():
    # Before: with no list after </think>, the draft inside the block won.
    with pytest.raises(LLMError):
        parse_waypoints("<think>Generated Path: [[9, 9], [8, 8]]</think>\nI cannot solve this.")
    with pytest.raises(LLMError):
        parse_waypoints("Answer follows. <think>[[1, 2], [3, 4]]")
    assert parse_waypoints("[[1, 2], [3, 4]] <think>[[5, 6], [7, 8]]") == [(1, 2), (3, 4)]


def test_schema_answer_object_parses():
    assert parse_waypoints('{"waypoints": [[2, 3], [10, 12], [45, 40]]}') == [(2, 3), (10, 12), (45, 40)]
    assert parse_waypoints('{"waypoints":[[2,3],[4,5]]}\n') == [(2, 3), (4, 5)]
    assert parse_reply('{ "waypoints" : [ [ 1 , 2 ] , [ 3 , 4 ] ] }').points == [(1, 2), (3, 4)]


def test_empty_marker_list_falls_back_to_another_list():
    assert parse_waypoints("Generated Path: []\n but maybe [[1, 1], [2, 2]]") == [(1, 1), (2, 2)]


def test_bytes_are_decoded():
    assert parse_waypoints(b"Generated Path: [[1, 2]]") == [(1, 2)]


def test_non_text_is_a_type_error():
    with pytest.raises(TypeError, match="str or bytes"):
        parse_waypoints(123)


def test_huge_list_is_capped_at_max_points():
    text = "Generated Path: [" + "[1, 2], " * (MAX_POINTS + 500) + "]"
    r = parse_reply(text)
    assert len(r.points) == MAX_POINTS
    assert r.capped


def test_huge_prose_before_the_answer_is_skipped():
    text = "blah [ " * (MAX_TEXT_CHARS // 3) + "Generated Path: [[3, 4], [5, 6]]"
    assert len(text) > MAX_TEXT_CHARS
    assert parse_waypoints(text) == [(3, 4), (5, 6)]


def test_pathological_brackets_terminate_with_an_error():
    with pytest.raises(LLMError):
        parse_waypoints("[[" + "1 " * 200_000)
    with pytest.raises(LLMError):
        parse_waypoints("[(" * 100_000)


# -- cleaning --------------------------------------------------------------

def _grid():
    """8 x 6 map: a wall in column 4 (rows 0..4) and a solid 3x3 block at the right.

        x: 01234567
    y0     ....#...
    y1     ....#...
    y2     ....#...
    y3     ....#...
    y4     ....####
    y5     .....###
    """
    b = np.zeros((6, 8), dtype=bool)
    b[0:5, 4] = True
    b[4:6, 5:8] = True
    return Grid.from_blocked(b)


START, GOAL = (0, 0), (7, 0)


def test_clean_keeps_good_points_in_order_and_rounds_half_up():
    r = clean_waypoints([(1.4, 2.6), (2.5, 1.5), (3, 5)], _grid(), START, GOAL)
    assert r.valid == [(1, 3), (3, 2), (3, 5)]
    assert all(type(c) is int for p in r.valid for c in p)
    assert r.n_dropped == 0 and r.snapped == 0 and r.events == []
    assert r.raw == [(1.4, 2.6), (2.5, 1.5), (3, 5)]
    assert set(r.dropped) == set(DROP_REASONS)


def test_clean_snaps_wall_points_to_the_nearest_free_cell():
    # (4, 2) is in the wall; (3, 2) and (5, 2) are equally near: row-major tie-break -> (3, 2).
    r = clean_waypoints([(4, 2)], _grid(), START, GOAL)
    assert r.valid == [(3, 2)]
    assert r.snapped == 1
    assert r.events == [((4, 2), "snapped")]
    # (6, 5) is inside the block; (6, 3) and (4, 5) are both at distance 2: row 3 < row 5 wins.
    r = clean_waypoints([(6, 5)], _grid(), START, GOAL)
    assert r.valid == [(6, 3)]


def test_clean_drops_blocked_points_beyond_the_snap_radius():
    r = clean_waypoints([(6, 5), (4, 2)], _grid(), START, GOAL, snap_radius=1)
    assert r.valid == [(3, 2)]
    assert r.dropped["blocked"] == 1 and r.snapped == 1
    r = clean_waypoints([(4, 2)], _grid(), START, GOAL, snap_radius=0)
    assert r.valid == [] and r.dropped["blocked"] == 1


def test_clean_counts_every_reason():
    pts = [(1, 1),              # kept
           (-1, 2), (8, 0), (2, 6),   # off the map (width 8, height 6)
           (0, 0), (7.2, 0.4),  # start and goal echoes
           (1.2, 0.8),          # duplicate of (1, 1) after rounding
           (float("nan"), 1), (2, float("inf")),  # non-finite
           (1, 2, 3), "ab", None,    # malformed
           (6, 5),              # blocked with radius 1
           (2, 3)]              # kept
    r = clean_waypoints(pts, _grid(), START, GOAL, snap_radius=1)
    assert r.valid == [(1, 1), (2, 3)]
    assert r.dropped == {"non_finite": 2, "malformed": 3, "off_map": 3, "blocked": 1,
                         "endpoint": 2, "duplicate": 1}
    assert [reason for _, reason in r.events] == (
        ["off_map"] * 3 + ["endpoint"] * 2 + ["duplicate"] + ["non_finite"] * 2
        + ["malformed"] * 3 + ["blocked"])
    assert r.events[0] == ((-1, 2), "off_map")
    assert "2/14 waypoints kept" in r.summary()


def test_snapped_point_landing_on_a_kept_cell_is_a_duplicate():
    r = clean_waypoints([(3, 2), (4, 2)], _grid(), START, GOAL)
    assert r.valid == [(3, 2)]
    assert r.dropped["duplicate"] == 1 and r.snapped == 0


def test_to_cell_maps_prompt_coordinates():
    # Prompt space at twice the map resolution.
    r = clean_waypoints([(2, 4), (6.9, 9.1), (30, 30)], _grid(), START, GOAL,
                        to_cell=lambda x, y: (x / 2, y / 2))
    assert r.valid == [(1, 2), (3, 5)]
    assert r.dropped["off_map"] == 1

    def raising(x, y):
        raise OutOfBoundsError("outside the prompt frame")

    r = clean_waypoints([(1, 1)], _grid(), START, GOAL, to_cell=raising)
    assert r.valid == [] and r.dropped["off_map"] == 1


def test_clean_rejects_bad_arguments():
    with pytest.raises(InputError, match="snap_radius"):
        clean_waypoints([], _grid(), START, GOAL, snap_radius=-1)
    with pytest.raises(OutOfBoundsError, match="start"):
        clean_waypoints([], _grid(), (0.5, 0), GOAL)


# -- selection -------------------------------------------------------------

PATH = [(1, 1), (9, 9), (2, 2), (8, 8), (5, 5)]
S, G = (0, 0), (10, 10)


def test_start_strategy_is_the_papers_rule():
    assert select_waypoints(PATH, S, G) == [(1, 1), (2, 2)]            # path order
    assert select_waypoints(PATH, S, G, "start", 3) == [(1, 1), (2, 2), (5, 5)]
    assert select_waypoints(PATH[:2], S, G, "start", 2) == [(1, 1), (9, 9)]  # <= count: all


def test_goal_strategy():
    assert select_waypoints(PATH, S, G, "goal", 2) == [(9, 9), (8, 8)]
    assert select_waypoints(PATH, S, G, "goal", 1) == [(9, 9)]


def test_distance_ties_keep_the_earlier_waypoint():
    pts = [(3, 0), (0, 3), (1, 0)]
    assert select_waypoints(pts, S, G, "start", 2) == [(3, 0), (1, 0)]


def test_uniform_strategy_takes_strata_centres():
    pts = [(i, i) for i in range(10)]
    assert select_waypoints(pts, S, G, "uniform", 2) == [(2, 2), (7, 7)]
    assert select_waypoints(pts, S, G, "uniform", 1) == [(5, 5)]
    assert select_waypoints(pts, S, G, "uniform", 3) == [(1, 1), (5, 5), (8, 8)]
    assert select_waypoints(pts, S, G, "uniform", 9) == [(i, i) for i in range(10) if i != 4]


def test_uniform_indices_are_distinct_and_ordered():
    pts = [(i, 0) for i in range(7)]
    for k in range(1, 7):
        sel = select_waypoints(pts, S, G, "uniform", k)
        assert len(sel) == k and sel == sorted(set(sel))


def test_random_strategy_is_seeded_and_in_path_order():
    pts = [(i, 0) for i in range(20)]
    a = select_waypoints(pts, S, G, "random", 4, seed=7)
    b = select_waypoints(pts, S, G, "random", 4, seed=7)
    assert a == b
    assert len(a) == 4 and len(set(a)) == 4 and a == sorted(a)
    picks = {tuple(select_waypoints(pts, S, G, "random", 4, seed=s)) for s in range(10)}
    assert len(picks) > 1


def test_all_strategy_and_case_insensitivity():
    assert select_waypoints(PATH, S, G, "all", 1) == PATH
    assert select_waypoints(PATH, S, G, " Start ", 2) == [(1, 1), (2, 2)]
    assert set(STRATEGIES) == {"start", "uniform", "goal", "random", "all"}


def test_empty_input_gives_empty_output():
    for strategy in STRATEGIES:
        assert select_waypoints([], S, G, strategy, 2) == []


def test_selection_rejects_bad_strategy_and_count():
    with pytest.raises(InputError, match="unknown waypoint selection strategy 'nearest'"):
        select_waypoints(PATH, S, G, "nearest")
    for bad in (0, -1, 1.5, True):
        with pytest.raises(InputError, match="count"):
            select_waypoints(PATH, S, G, "start", bad)


def test_a_list_wrapped_in_another_list_is_read():
    assert parse_waypoints("[[[1, 2], [3, 4]]]") == [(1, 2), (3, 4)]


def test_clean_moves_points_off_high_cost_cells_when_a_cheaper_one_is_near():
    from illm_planner.guidance.waypoints import HIGH_COST
    v = np.zeros((10, 10), np.int8)
    v[:, 0] = 100
    grid = Grid(v, cost_radius=4.0, cost_scaling=0.3)
    assert grid.costs[5, 1] >= HIGH_COST and grid.costs[5, 4] < HIGH_COST
    plain = clean_waypoints([(1, 5)], grid, (9, 0), (9, 9))
    assert plain.valid == [(1, 5)] and plain.snapped == 0
    report = clean_waypoints([(1, 5), (6, 5)], grid, (9, 0), (9, 9), costs=grid.costs)
    (x, y), cheap = report.valid
    assert grid.costs[y, x] < HIGH_COST and math.hypot(x - 1, y - 5) <= 3 and report.snapped == 1
    assert cheap == (6, 5)
    # No cheaper cell within the radius: the point stays.
    assert clean_waypoints([(1, 5)], grid, (9, 0), (9, 9), costs=grid.costs, snap_radius=1).valid == [(1, 5)]
