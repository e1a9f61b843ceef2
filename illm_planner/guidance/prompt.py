"""The waypoint prompt: static template, few-shot examples, task instructions.

iLLM-A* asks the LLM for waypoints with a prompt of three parts (the
paper's Modules I-III), restated here in our own words:

1. a *static template* (the system message): role, goal, rules (no contact
   with obstacles; at least :data:`MIN_POINTS` points including start and
   goal, interpolating when fewer; close to the geometric shortest path),
   the input and output formats and a plan / count / validate workflow;
2. *few-shot examples* drawn from the incremental store, each shown as an
   Input block and its ``Generated Path:`` answer;
3. *task instructions* with the current query, ending in ``Generated Path:``
   so the model continues with the list.

Unlike the paper's template, the input states the map size and spells out
the coordinate and barrier conventions, since a model cannot otherwise
know where the map ends or whether segment ends are blocked.

Everything here is pure: the same query and examples give the same text,
byte for byte, which the golden-file tests pin down.

A *case* is a dict with ``start`` and ``goal`` (``[x, y]``), ``size``
(``[width, height]`` or one int for a square map), ``horizontal``
(``[[y, x_start, x_end], ...]``) and ``vertical`` (``[[x, y_start, y_end],
...]``), all in prompt coordinates (see
:meth:`illm_planner.guidance.barriers.PromptMap.query`); an example also has
``path`` (``[[x, y], ...]``). Other keys (the store's metadata) are ignored.
"""

from __future__ import annotations

import math
import numbers
import re
from typing import List, Sequence

import numpy as np

from ..core.checks import is_int
from ..core.errors import InputError
from .barriers import barriers_from_grid

__all__ = ["MIN_POINTS", "MAX_ANSWER_POINTS", "SYSTEM_TEMPLATE", "TASK_INSTRUCTIONS", "render_case",
           "render_example", "build_messages", "build_prompt", "estimate_tokens", "answer_schema",
           "rescale_example"]

#: Fewest points (start and goal included) the answer must have; LLM-A* and iLLM-A* use 5.
MIN_POINTS = 5
#: Most points the answer schema allows: a few corners is all the planner uses,
#: and the bound keeps the answer within a small, known token budget.
MAX_ANSWER_POINTS = 32

SYSTEM_TEMPLATE = f"""\
# Role
You are a path-planning assistant with a strong background in computational geometry.

# Goal
From the start cell, the goal cell and the obstacles of a 2-D grid map, work out a short path \
from the start to the goal that avoids every obstacle, and give it as a list of points.

# Map conventions
- A point is a grid cell [x, y]: x is the column (0 on the left), y is the row (0 is the first row).
- map_size is [width, height]. Only cells with 0 <= x < width and 0 <= y < height are on the map; \
the path must stay on it.
- A horizontal barrier [y, x_start, x_end] blocks the cells of row y from column x_start to column \
x_end, both ends included.
- A vertical barrier [x, y_start, y_end] blocks the cells of column x from row y_start to row \
y_end, both ends included.

# Rules
1. No contact: no point may lie on a barrier, and the straight leg between two consecutive points \
must neither touch nor cross a barrier.
2. Enough points: the path has at least {MIN_POINTS} points, the start and the goal included. \
If it has fewer, add points on the longest legs, spaced evenly, so that the path stays smooth \
and gains no needless sharp turns.
3. Short: as long as rules 1 and 2 hold, the path should come as close as possible to the \
geometrically shortest route.

# Input format
start: [x, y]
goal: [x, y]
map_size: [width, height]
horizontal_barriers: [[y, x_start, x_end], ...]
vertical_barriers: [[x, y_start, y_end], ...]

# Output format
One line, exactly in this form (a JSON list of [x, y] pairs), starting with the start point \
and ending with the goal point:
Generated Path: [[x1, y1], [x2, y2], ..., [xN, yN]]

# Workflow
1. Plan: reason as an A* search would to find a shortest route around the barriers.
2. Count: make sure the path has at least {MIN_POINTS} points; if not, interpolate as rule 2 says.
3. Validate: before answering, check that the path keeps every rule."""

TASK_INSTRUCTIONS = """\
Now plan the path for the input below, using nothing but the data it gives. If the input is \
ambiguous or the rules cannot all be met, say which part is the problem. An answer whose path \
keeps every rule counts as a success."""

#: The line before the few-shot examples.
EXAMPLES_HEADER = "Here are solved examples of the same task."

_DROPPED_NOTE = (
    "Note: to keep this prompt short, {which} of this map {are} not listed, so some cells that "
    "look free may be blocked. Leave some clearance around the listed barriers.")


# -- validation and formatting ---------------------------------------------------

def _num(v, what: str) -> str:
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise InputError(f"{what} must be a number, got {v!r:.60}")
    if isinstance(v, numbers.Integral):
        return str(int(v))
    f = float(v)
    if not math.isfinite(f):
        raise InputError(f"{what} must be finite, got {v!r}")
    # Integral floats (from JSON stores or numpy) print as ints so the same
    # data always renders the same way.
    return str(int(f)) if f.is_integer() else repr(f)


def _seq(v, what: str) -> list:
    if hasattr(v, "tolist"):
        v = v.tolist()
    if not isinstance(v, (list, tuple)):
        raise InputError(f"{what} must be a list, got {type(v).__name__}")
    return list(v)


def _tuple(v, n: int, what: str) -> str:
    items = _seq(v, what)
    if len(items) != n:
        raise InputError(f"{what} must have {n} numbers, got {len(items)}")
    return "[" + ", ".join(_num(c, f"{what}[{i}]") for i, c in enumerate(items)) + "]"


def _tuples(v, n: int, what: str) -> str:
    rows = _seq(v, what)
    return "[" + ", ".join(_tuple(r, n, f"{what}[{i}]") for i, r in enumerate(rows)) + "]"


def _size(v, what: str) -> List[int]:
    if is_int(v):
        v = [v, v]
    items = _seq(v, what)
    if len(items) != 2 or any(not is_int(s) or s <= 0 for s in items):
        raise InputError(f"{what} must be a positive int or [width, height] of positive ints, got {v!r:.60}")
    return [int(s) for s in items]


def _inside(point, size, what: str) -> None:
    # Called after rendering, so point is two finite numbers by now.
    vals = _seq(point, what)
    x, y = float(vals[0]), float(vals[1])
    if not (0 <= x < size[0] and 0 <= y < size[1]):
        raise InputError(f"{what} [{_num(vals[0], what)}, {_num(vals[1], what)}] "
                         f"is off the map of size {size}")


def render_case(case: dict, what: str = "query") -> str:
    """The Input block of one case, five lines.

    Parameters
    ----------
    case : dict
        ``start``, ``goal``, ``size``, ``horizontal``, ``vertical`` (module docstring).
    what : str
        Names the case in error messages.

    Raises
    ------
    InputError
        When a key is missing or malformed, or start / goal lie off the map.
    """
    if not isinstance(case, dict):
        raise InputError(f"{what} must be a dict, got {type(case).__name__}")
    missing = [k for k in ("start", "goal", "size", "horizontal", "vertical") if k not in case]
    if missing:
        raise InputError(f"{what} is missing {', '.join(missing)}")
    size = _size(case["size"], f"{what} 'size'")
    lines = [
        "start: " + _tuple(case["start"], 2, f"{what} 'start'"),
        "goal: " + _tuple(case["goal"], 2, f"{what} 'goal'"),
        f"map_size: [{size[0]}, {size[1]}]",
        "horizontal_barriers: " + _tuples(case["horizontal"], 3, f"{what} 'horizontal'"),
        "vertical_barriers: " + _tuples(case["vertical"], 3, f"{what} 'vertical'"),
    ]
    _inside(case["start"], size, f"{what} 'start'")
    _inside(case["goal"], size, f"{what} 'goal'")
    return "\n".join(lines)


def render_example(example: dict, what: str = "example") -> str:
    """One few-shot example: its Input block and the answer it earned.

    Raises
    ------
    InputError
        When the case is malformed or ``path`` is missing or empty.
    """
    body = render_case(example, what)
    if "path" not in example:
        raise InputError(f"{what} is missing path")
    if not _seq(example["path"], f"{what} 'path'"):
        raise InputError(f"{what} 'path' is empty")
    return f"Input:\n{body}\nOutput:\nGenerated Path: {_tuples(example['path'], 2, what + ' path')}"


def _user_message(query: dict, examples: Sequence[dict], dropped_segments: int) -> str:
    if not is_int(dropped_segments) or dropped_segments < 0:
        raise InputError(f"dropped_segments must be an int >= 0, got {dropped_segments!r}")
    examples = _seq(examples, "examples")
    parts = []
    if examples:
        shown = [f"Example {i + 1}\n{render_example(ex, f'example {i + 1}')}" for i, ex in enumerate(examples)]
        parts.append(EXAMPLES_HEADER + "\n\n" + "\n\n".join(shown))
    parts.append(TASK_INSTRUCTIONS)
    if dropped_segments:
        one = dropped_segments == 1
        which = ("the shortest barrier segment" if one
                 else f"the {dropped_segments} shortest barrier segments")
        parts.append(_DROPPED_NOTE.format(which=which, are="is" if one else "are"))
    parts.append(f"Input:\n{render_case(query, 'query')}\nGenerated Path:")
    return "\n\n".join(parts)


def build_messages(query: dict, examples: Sequence[dict] = (), dropped_segments: int = 0) -> List[dict]:
    """The prompt as OpenAI chat messages: one user message.

    The rules travel in the user message because some chat templates drop
    a system message (llama-cpp-python's ``gemma`` format does): a model
    would then see the query without them. The static template comes
    first, then the examples in the given order, then the query, so a
    server's prefix cache reuses everything before the query between plans.

    Parameters
    ----------
    query : dict
        The case to solve (module docstring), in prompt coordinates.
    examples : sequence of dict
        Few-shot examples, shown in the given order; each needs ``path``.
    dropped_segments : int, default 0
        Segments left out by the budget (:attr:`PromptMap.dropped`); when
        positive the task says so.

    Returns
    -------
    list of dict
        ``[{"role": "user", "content": SYSTEM_TEMPLATE + examples + task +
        query}]``; the content ends with ``Generated Path:``.

    Raises
    ------
    InputError
        Naming the query or example (1-based) and the key that is wrong.
    """
    return [{"role": "user", "content": build_prompt(query, examples, dropped_segments)}]


def build_prompt(query: dict, examples: Sequence[dict] = (), dropped_segments: int = 0) -> str:
    """The whole prompt as one text, for completion-style models and logs.

    :data:`SYSTEM_TEMPLATE`, a blank line, then the examples, the task and
    the query. Same parameters and errors as :func:`build_messages`.
    """
    return SYSTEM_TEMPLATE + "\n\n" + _user_message(query, examples, dropped_segments)


# -- token budget --------------------------------------------------------------

_TOKEN = re.compile(r"\d|[A-Za-z]{1,6}|[^\sA-Za-z\d]|\s(?=[^\sA-Za-z])")


def estimate_tokens(text: str) -> int:
    """A pessimistic token count of ``text``, for servers that cannot tell.

    Every digit counts as a token (SmolLM2's, Qwen's and Gemma's tokenizers
    split numbers into digits), so does every run of up to six letters,
    every other non-space character, and a space before a digit or bracket.
    On the prompts built here SmolLM2's tokenizer counts 7-12 % fewer
    (N=450 query: 4071 against 4611), so a prompt that fits by this count
    fits the server.
    """
    return len(_TOKEN.findall(text))


def answer_schema(size, max_points: int = MAX_ANSWER_POINTS) -> dict:
    """JSON schema of the answer object, ``{"waypoints": [[x, y], ...]}``.

    Integer coordinates within the prompt map (``0 .. max(width, height) - 1``;
    servers that ignore ``minimum`` / ``maximum`` still get the bound on the
    count), between :data:`MIN_POINTS` (the prompt's rule 2) and ``max_points``
    points. With two allowed, SmolLM2 under llama.cpp's grammar answered
    two points (often ``[[1, 2], [3, 4]]``) every time.

    Parameters
    ----------
    size : int or [width, height]
        The prompt map size the query states.
    """
    width, height = _size(size, "size")
    coordinate = {"type": "integer", "minimum": 0, "maximum": max(width, height) - 1}
    point = {"type": "array", "items": coordinate, "minItems": 2, "maxItems": 2}
    return {"type": "object",
            "properties": {"waypoints": {"type": "array", "items": point,
                                         "minItems": MIN_POINTS, "maxItems": int(max_points)}},
            "required": ["waypoints"], "additionalProperties": False}


def _scaled(v: float, factor: float, limit: int) -> int:
    return min(max(int(math.floor(float(v) * factor + 0.5)), 0), limit - 1)


def rescale_example(example: dict, size) -> dict:
    """``example`` redrawn on a map of ``size`` (the query's prompt map size).

    An example shown in other coordinates than the query's makes a model
    answer in the example's coordinates (examples from 450 x 450 maps for a
    50 x 50 query came back off the map), so examples are shown at the
    query's size. Points scale with the map and round to cells; a segment
    keeps one line and scales its ends outward (``floor`` / ``ceil``), so a
    wall never opens a gap; the walls are redrawn on the new map and cut into
    segments again, so walls the scaling merges are listed once.

    Returns
    -------
    dict
        A new case with ``start``, ``goal``, ``size``, ``horizontal``,
        ``vertical`` and ``path``; the example itself when it already has
        that size.

    Raises
    ------
    InputError
        When the example or ``size`` is malformed.
    """
    render_example(example, "example")  # validates every key first
    to_w, to_h = _size(size, "size")
    from_w, from_h = _size(example["size"], "example 'size'")
    if (from_w, from_h) == (to_w, to_h):
        return example
    fx, fy = to_w / from_w, to_h / from_h

    def point(p):
        x, y = _seq(p, "point")
        return [_scaled(x, fx, to_w), _scaled(y, fy, to_h)]

    # The walls are drawn on a mask of the new size and decomposed again, so
    # walls that the scaling puts on top of each other become one segment.
    mask = np.zeros((to_h, to_w), dtype=bool)
    for key, across, along, n_across, n_along in (("horizontal", fy, fx, to_h, to_w),
                                                  ("vertical", fx, fy, to_w, to_h)):
        for r in _seq(example[key], "barriers"):
            c, a, b = (float(v) for v in _seq(r, "barrier"))
            line = _scaled(c, across, n_across)
            lo = min(max(int(math.floor(a * along)), 0), n_along - 1)
            hi = min(max(int(math.ceil((b + 1) * along)) - 1, lo), n_along - 1)
            if key == "horizontal":
                mask[line, lo:hi + 1] = True
            else:
                mask[lo:hi + 1, line] = True
    horizontal, vertical = barriers_from_grid(mask).to_lists()

    path = []
    for p in _seq(example["path"], "path"):
        q = point(p)
        if not path or q != path[-1]:
            path.append(q)
    return {"start": point(example["start"]), "goal": point(example["goal"]), "size": [to_w, to_h],
            "horizontal": horizontal, "vertical": vertical, "path": path}
