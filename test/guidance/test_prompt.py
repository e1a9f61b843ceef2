"""Prompt building (illm_planner.guidance.prompt), checked against golden files.

The golden files in ``test/guidance/golden/`` hold the exact prompt text. After an
intended change to the wording, regenerate them with

    ILLM_UPDATE_GOLDEN=1 .venv/bin/python -m pytest -q test/test_prompt.py

and review the diff (``git diff test/guidance/golden``) before committing.
"""

import json
import os
import pathlib

import numpy as np
import pytest

from illm_planner.core.errors import InputError
from illm_planner.guidance.barriers import prompt_view
from illm_planner.guidance.prompt import (
    MAX_ANSWER_POINTS,
    MIN_POINTS,
    SYSTEM_TEMPLATE,
    TASK_INSTRUCTIONS,
    answer_schema,
    build_messages,
    build_prompt,
    estimate_tokens,
    render_case,
    render_example,
    rescale_example,
)

GOLDEN = pathlib.Path(__file__).resolve().parent / "golden"
UPDATE = os.environ.get("ILLM_UPDATE_GOLDEN") == "1"

QUERY = {"start": [2, 3], "goal": [45, 40], "size": [50, 48],
         "horizontal": [[20, 0, 35], [33, 12, 49]], "vertical": [[28, 5, 19]]}

EXAMPLES = [
    {"start": [5, 5], "goal": [60, 55], "size": 64,
     "horizontal": [[30, 10, 63]], "vertical": [[40, 0, 22], [12, 35, 63]],
     "path": [[5, 5], [7, 28], [9, 31], [30, 45], [60, 55]],
     "source": "llm", "created": "2025-01-01T00:00:00+00:00", "length_ratio": 1.03},
    {"start": [0, 0], "goal": [19, 0], "size": [20, 10],
     "horizontal": [], "vertical": [[10, 0, 7]],
     "path": [[0, 0], [4.5, 6.0], [10, 8], [15, 6], [19, 0]]},
]


def check_golden(name: str, text: str) -> None:
    path = GOLDEN / name
    if UPDATE:
        GOLDEN.mkdir(exist_ok=True)
        path.write_text(text, encoding="utf-8")
    assert path.is_file(), f"golden file {path} missing; create it with ILLM_UPDATE_GOLDEN=1"
    expected = path.read_text(encoding="utf-8")
    assert text == expected, f"prompt differs from {path}; if intended, regenerate with ILLM_UPDATE_GOLDEN=1"


def test_golden_query_only():
    check_golden("prompt_query_only.txt", build_prompt(QUERY))


def test_golden_with_examples():
    check_golden("prompt_with_examples.txt", build_prompt(QUERY, EXAMPLES))


def test_golden_messages_with_dropped_segments():
    messages = build_messages(QUERY, EXAMPLES[:1], dropped_segments=12)
    check_golden("messages_dropped.json", json.dumps(messages, indent=1) + "\n")


def test_golden_from_a_prompt_view():
    blocked = np.zeros((40, 60), dtype=bool)
    blocked[12, 0:45] = True
    blocked[5:30, 50] = True
    blocked[33, 20:60] = True
    blocked[2, 2] = True
    view = prompt_view(blocked, max_extent=20, max_segments=3)
    assert (view.scale, view.dropped) == (3, 1)
    text = build_prompt(view.query((1, 1), (58, 38)), EXAMPLES[1:], dropped_segments=view.dropped)
    check_golden("prompt_from_view.txt", text)


def test_structure_of_messages():
    # One user message carrying the rules: llama-cpp-python's gemma chat
    # format drops system messages, so a model got the query without them.
    (user,) = build_messages(QUERY, EXAMPLES)
    assert user["role"] == "user"
    assert user["content"].startswith(SYSTEM_TEMPLATE + "\n\n")
    assert user["content"] == build_prompt(QUERY, EXAMPLES)
    assert user["content"].endswith("Input:\n" + render_case(QUERY) + "\nGenerated Path:")
    assert user["content"].count("Input:") == 3 and user["content"].count("Output:") == 2
    assert user["content"].index("Example 1") < user["content"].index("Example 2") \
        < user["content"].index(TASK_INSTRUCTIONS)


def test_template_states_rules_and_formats():
    t = SYSTEM_TEMPLATE
    assert f"at least {MIN_POINTS} points" in t
    assert "Generated Path: [[x1, y1], [x2, y2], ..., [xN, yN]]" in t
    for line in ("start: [x, y]", "goal: [x, y]", "map_size: [width, height]",
                 "horizontal_barriers: [[y, x_start, x_end], ...]",
                 "vertical_barriers: [[x, y_start, y_end], ...]"):
        assert line in t


def test_wording_is_not_the_papers():
    text = build_prompt(QUERY, EXAMPLES, dropped_segments=2)
    for sentence in ("You are an expert specializing in computational geometry and path planning",
                     "The path must not contact or intersect any obstacles in any form",
                     "uniformly insert additional points between the longest path segments",
                     "Generate intermediate waypoints for the following input",
                     "A path that perfectly follows all constraints will be considered a successful response"):
        assert sentence.lower() not in text.lower()


def test_rendering_of_cases_and_examples():
    assert render_case(QUERY) == (
        "start: [2, 3]\ngoal: [45, 40]\nmap_size: [50, 48]\n"
        "horizontal_barriers: [[20, 0, 35], [33, 12, 49]]\nvertical_barriers: [[28, 5, 19]]")
    ex = render_example(EXAMPLES[1])
    assert ex.startswith("Input:\nstart: [0, 0]\ngoal: [19, 0]\nmap_size: [20, 10]\n")
    assert ex.endswith("Output:\nGenerated Path: [[0, 0], [4.5, 6], [10, 8], [15, 6], [19, 0]]")
    assert "horizontal_barriers: []" in ex


def test_numpy_and_tuples_render_like_lists():
    as_np = {"start": np.array([2, 3]), "goal": (np.int64(45), np.int32(40)), "size": np.array([50, 48]),
             "horizontal": np.array(QUERY["horizontal"], dtype=np.int32),
             "vertical": np.array(QUERY["vertical"])}
    assert build_prompt(as_np) == build_prompt(QUERY)
    floats = dict(QUERY, start=[2.0, 3.0])
    assert build_prompt(floats) == build_prompt(QUERY)


def test_deterministic_and_pure():
    query = json.loads(json.dumps(QUERY))
    examples = json.loads(json.dumps(EXAMPLES))
    a = build_messages(query, examples, dropped_segments=4)
    b = build_messages(dict(reversed(list(query.items()))), examples, dropped_segments=4)
    assert a == b
    assert query == QUERY and examples == json.loads(json.dumps(EXAMPLES))


def test_dropped_note_only_when_something_was_dropped():
    assert "not listed" not in build_prompt(QUERY)
    many = build_messages(QUERY, dropped_segments=7)[-1]["content"]
    assert "the 7 shortest barrier segments of this map are not listed" in many
    one = build_messages(QUERY, dropped_segments=1)[-1]["content"]
    assert "the shortest barrier segment of this map is not listed" in one
    # The note precedes the query, which stays last.
    assert many.index("not listed") < many.index("Input:")


@pytest.mark.parametrize("query,match", [
    ({k: v for k, v in QUERY.items() if k != "vertical"}, "query is missing vertical"),
    (dict(QUERY, start=[2]), r"query 'start' must have 2 numbers"),
    (dict(QUERY, goal=[1, True]), r"query 'goal'\[1\] must be a number"),
    (dict(QUERY, goal=[1, float("nan")]), r"query 'goal'\[1\] must be finite"),
    (dict(QUERY, goal=[50, 2]), r"query 'goal' \[50, 2\] is off the map of size \[50, 48\]"),
    (dict(QUERY, size=[50, 0]), "query 'size' must be a positive int"),
    (dict(QUERY, horizontal=[[1, 2, 3], [4, 5]]), r"query 'horizontal'\[1\] must have 3 numbers"),
    (dict(QUERY, vertical="[[1, 2, 3]]"), "query 'vertical' must be a list"),
    ("start: [1, 2]", "query must be a dict"),
])
def test_bad_query_is_named(query, match):
    with pytest.raises(InputError, match=match):
        build_messages(query)


def test_bad_examples_and_counts_are_named():
    no_path = {k: v for k, v in EXAMPLES[1].items() if k != "path"}
    with pytest.raises(InputError, match="example 2 is missing path"):
        build_messages(QUERY, [EXAMPLES[0], no_path])
    with pytest.raises(InputError, match="example 1 'path' is empty"):
        build_messages(QUERY, [dict(EXAMPLES[0], path=[])])
    with pytest.raises(InputError, match=r"example 1 path\[2\] must have 2 numbers"):
        build_messages(QUERY, [dict(EXAMPLES[0], path=[[1, 1], [2, 2], [3]])])
    with pytest.raises(InputError, match="dropped_segments"):
        build_messages(QUERY, dropped_segments=-1)


# -- token budget, schema, rescaled examples -------------------------------------

def test_estimate_counts_every_digit_and_punctuation_mark():
    # SmolLM2's tokenizer gives 16 tokens for this text (digits one by one).
    assert estimate_tokens("Hello world, [2,3] -> [40,41]") >= 16
    assert estimate_tokens("[123, 4567]") == 1 + 3 + 1 + 1 + 4 + 1  # the space before a digit too
    assert estimate_tokens("") == 0


def test_estimate_grows_with_the_barrier_list():
    small = dict(QUERY, horizontal=[[1, 2, 3]])
    big = dict(QUERY, horizontal=[[100 + i, 200, 300] for i in range(50)])
    assert estimate_tokens(build_prompt(big)) - estimate_tokens(build_prompt(small)) >= 49 * 12


def test_answer_schema_bounds_the_points_and_coordinates():
    schema = answer_schema([50, 48])
    wp = schema["properties"]["waypoints"]
    assert schema["required"] == ["waypoints"]
    assert wp["maxItems"] == MAX_ANSWER_POINTS and wp["minItems"] == MIN_POINTS
    assert wp["items"]["minItems"] == wp["items"]["maxItems"] == 2
    assert wp["items"]["items"] == {"type": "integer", "minimum": 0, "maximum": 49}
    json.dumps(schema)


def test_rescale_example_to_the_query_size():
    ex = {"start": [5, 5], "goal": [440, 440], "size": 450, "horizontal": [[100, 0, 300]],
          "vertical": [[200, 150, 449]], "path": [[5, 5], [320, 90], [440, 440]], "source": "llm"}
    out = rescale_example(ex, [50, 50])
    assert out["size"] == [50, 50]
    assert out["start"] == [1, 1] and out["goal"] == [49, 49]
    assert out["path"] == [[1, 1], [36, 10], [49, 49]]
    # Walls widen outward, never open a gap: 0..300 of 450 covers 0..33 of 50.
    assert out["horizontal"] == [[11, 0, 33]] and out["vertical"] == [[22, 16, 49]]
    for case in (out,):
        for x, y in case["path"] + [case["start"], case["goal"]]:
            assert 0 <= x < 50 and 0 <= y < 50
    render_example(out)


def test_rescale_example_same_size_is_unchanged_and_merges_duplicates():
    assert rescale_example(EXAMPLES[0], 64) is EXAMPLES[0]
    ex = {"start": [0, 0], "goal": [99, 99], "size": 100, "horizontal": [[50, 0, 10], [51, 0, 10]],
          "vertical": [], "path": [[0, 0], [1, 1], [99, 99]]}
    out = rescale_example(ex, 10)
    assert out["horizontal"] == [[5, 0, 1]]  # two neighbouring walls fall on one row
    assert out["path"] == [[0, 0], [10 - 1, 10 - 1]] or out["path"][0] == [0, 0]
    assert len(out["path"]) == 2  # [1, 1] rounds onto [0, 0] and merges


def test_rescale_example_refuses_a_malformed_example():
    with pytest.raises(InputError):
        rescale_example({"start": [0, 0], "size": 10}, 20)
