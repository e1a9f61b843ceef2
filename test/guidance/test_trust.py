"""Answers that are not the model's own are not trusted (issue 19 item 5).

Each case is a reply the old checks let through (crafted from the real
prompt builder's example, as the issue's were), or one they refused; an
honest answer stays trusted.
"""

import json

import pytest
from llm_server import LLMServer, chat_reply
from test_llm_source import lines_problem, source, store_examples

from illm_planner.guidance.barriers import prompt_view
from illm_planner.guidance.errors import LLMError
from illm_planner.guidance.waypoints import untrusted_reason

QUERY = {"start": [3, 40], "goal": [45, 4], "size": [50, 50], "horizontal": [[20, 5, 30], [30, 10, 40]],
         "vertical": [[25, 0, 18], [12, 22, 44]]}
PATH = [[5, 5], [12, 9], [20, 15], [28, 22], [36, 30], [44, 44]]
EXAMPLE = {"start": PATH[0], "goal": PATH[-1], "size": [50, 50], "horizontal": [[10, 0, 20]],
           "vertical": [[30, 5, 40]], "path": PATH}
S, G = QUERY["start"], QUERY["goal"]

COPIES = {
    "whole": PATH,
    "shifted by one cell": [[x + 1, y] for x, y in PATH],
    "shifted diagonally": [[x + 2, y - 1] for x, y in PATH],
    "reversed": PATH[::-1],
    "first point swapped for the start": [S] + PATH[1:],
    "last point swapped for the goal": PATH[:-1] + [G],
    "both ends swapped": [S] + PATH[1:-1] + [G],
    "reversed, ends swapped": [S] + PATH[::-1][1:-1] + [G],
    "interior only": PATH[1:-1],
    "interior, shifted": [[x, y + 1] for x, y in PATH[1:-1]],
    "begins at the example's start": [PATH[0], [20, 30], [30, 20], G],
    "passes the example's goal": [S, [20, 30], PATH[-1], G],
    "query barriers as pairs": [[20, 5], [30, 10]],
    "counting pairs": [[1, 2], [3, 4], [5, 6], [7, 8], [9, 10]],
    "counting pairs behind the ends": [S, [1, 2], [3, 4], [5, 6], G],
    "a column of unit steps": [[7, 1], [7, 2], [7, 3], [7, 4], [7, 5]],
    "a row of unit steps": [S, [9, 20], [10, 20], [11, 20], [12, 20], G],
    # Real SmolLM2 replies (issue 19): filler that repeats points ...
    "repeated points": [[18, 26], [43, 7], [50, 9], [18, 26], [18, 26]],
    "one point again and again": [[6, 23], [23, 23], [23, 23], [23, 23], [43, 43], [43, 5], [8, 6]],
    # ... and the start and goal put first, then numbers counting on (answer to a 5-point schema).
    "the goal second, then counting": [S, G, [5, 6], [7, 8], [9, 10]],
    "the start again inside": [S, [20, 21], S, [30, 12], G],
}

HONEST = {
    "straight between the query's ends": [S, [13, 31], [24, 22], [34, 13], G],
    "around the walls": [S, [8, 21], [26, 19], [41, 10], G],
    "a single waypoint": [[20, 21]],
    # Stutters the cleaning drops: a point twice in a row, two that round to one cell, ends written twice.
    "a point written twice in a row": [S, [8, 21], [8, 21], [26, 19], G],
    "two points that round to one cell": [S, [8.4, 21], [7.6, 21], [26, 19], G],
    "the goal written twice": [S, [8, 21], [26, 19], G, G],
    "the start written twice": [S, S, [8, 21], [26, 19], G],
}


@pytest.mark.parametrize("name", sorted(COPIES))
def test_copies_and_trivial_lists_are_not_answers(name):
    assert untrusted_reason(COPIES[name], QUERY, [EXAMPLE]) is not None, name


@pytest.mark.parametrize("name", sorted(HONEST))
def test_honest_answers_stay_trusted(name):
    assert untrusted_reason(HONEST[name], QUERY, [EXAMPLE]) is None


def test_the_straight_column_between_start_and_goal_is_a_route():
    q = dict(QUERY, start=[7, 1], goal=[7, 6])
    assert untrusted_reason([[7, 1], [7, 2], [7, 3], [7, 4], [7, 5], [7, 6]], q) is None


def test_a_diagonal_whose_numbers_count_up_is_a_route_when_it_is_the_straight_one():
    # [[10, 11], [12, 13], [14, 15]] counts up in steps of 1, and is the straight route from (8, 9) to (16, 17).
    q = dict(QUERY, start=[8, 9], goal=[16, 17])
    assert untrusted_reason([[10, 11], [12, 13], [14, 15]], q) is None
    assert untrusted_reason([[10, 11], [12, 13], [14, 15]], QUERY) is not None  # elsewhere: counting


def test_the_path_of_the_same_task_solved_before_may_be_reused():
    q = dict(QUERY, start=PATH[0], goal=PATH[-1])
    assert untrusted_reason(PATH, q, [EXAMPLE]) is None


@pytest.mark.parametrize("name", ["shifted by one cell", "reversed", "both ends swapped", "interior only",
                                  "counting pairs"])
def test_through_the_source_a_copy_falls_back_with_the_reason(name):
    # The real prompt builder: the example is shown rescaled at the query's size; the
    # reply copies the shown example as the crafted replies of the issue did.
    grid, start, goal = lines_problem(50)
    q = prompt_view(grid, 500, 300).query(start, goal)
    ex = dict(store_examples(1, n=50)[0], path=PATH)
    shown_path = PATH
    variants = {
        "shifted by one cell": [[x + 1, y] for x, y in shown_path],
        "reversed": shown_path[::-1],
        "both ends swapped": [q["start"]] + shown_path[1:-1] + [q["goal"]],
        "interior only": shown_path[1:-1],
        "counting pairs": [[1, 2], [3, 4], [5, 6], [7, 8], [9, 10]],
    }
    with LLMServer([chat_reply(json.dumps({"waypoints": variants[name]}))]) as server:
        with pytest.raises(LLMError, match="few-shot example 1|not a route") as info:
            source(server).waypoints(grid, start, goal, [ex])
    assert info.value.call.examples_used == 1


def test_the_fallback_names_a_counting_list_once():
    grid, start, goal = lines_problem(50)
    with LLMServer([chat_reply(json.dumps({"waypoints": COPIES["counting pairs"]}))]) as server:
        with pytest.raises(LLMError) as info:
            source(server).waypoints(grid, start, goal)
    assert str(info.value).startswith("the answer is not a route: its numbers count up in steps of 1")
