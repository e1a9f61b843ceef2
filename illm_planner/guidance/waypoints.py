"""Turn an LLM reply into waypoint cells the search can use.

Three steps, each usable on its own:

1. :func:`parse_waypoints` / :func:`parse_reply` find the ``[[x, y], ...]``
   list in free text (the paper's ``Generated Path:`` answer) without
   ``eval``; malformed items are skipped and counted, never fatal.
   :func:`untrusted_reason` tells an answer of the model's own from one
   copied out of the prompt or a trivial counting sequence.
2. :func:`clean_waypoints` maps prompt coordinates to map cells and drops
   or repairs what the search cannot use (off the map, inside obstacles,
   echoes of start and goal, duplicates), reporting every decision.
3. :func:`select_waypoints` keeps the few waypoints worth guiding the
   search with; the default is the paper's rule (at most two, the ones
   nearest the start, in path order).
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from typing import Callable, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from ..core.errors import InputError, OutOfBoundsError
from .errors import LLMError

__all__ = [
    "HIGH_COST",
    "MAX_TEXT_CHARS",
    "MAX_POINTS",
    "DROP_REASONS",
    "STRATEGIES",
    "ParseResult",
    "WaypointReport",
    "parse_reply",
    "parse_waypoints",
    "clean_waypoints",
    "nearest_open_cell",
    "select_waypoints",
    "untrusted_reason",
]

_log = logging.getLogger(__name__)

# Work on a runaway reply is bounded by these caps: the regex searches are
# C-speed over at most MAX_TEXT_CHARS, the Python-level token loop reads at
# most _MAX_CANDIDATES lists of _MAX_ITEMS items of _MAX_ITEM_TOKENS tokens.

#: Only the last this many characters of a reply are searched. The answer
#: of a (reasoning) model comes at the end.
MAX_TEXT_CHARS = 1_000_000
#: A list stops being read after this many valid points.
MAX_POINTS = 1000
#: How many candidate lists (from the end of the text) are tried at most.
_MAX_CANDIDATES = 16
#: Items (valid or skipped) read per list at most.
_MAX_ITEMS = 4 * MAX_POINTS
#: Tokens inside one item before it is taken for something other than a pair.
_MAX_ITEM_TOKENS = 16
#: How far after ``Generated Path:`` the list may start (markdown, fences).
_MARKER_WINDOW = 400

#: A waypoint on a free cell at least this costly (``Grid.costs``, 0..99) is
#: snapped like an occupied one when a cheaper cell lies within the snap radius.
HIGH_COST = 50
#: Keys of :attr:`WaypointReport.dropped`, always all present.
DROP_REASONS = ("non_finite", "malformed", "off_map", "blocked", "endpoint", "duplicate")
#: Names accepted by :func:`select_waypoints`.
STRATEGIES = ("start", "uniform", "goal", "random", "all")

Point = Tuple[float, float]
Cell = Tuple[int, int]

# -- parsing ---------------------------------------------------------------

_WS = re.compile(r"\s*")
_NUM = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_NONFINITE = r"[-+]?(?:nan|inf(?:inity)?)\b"
_NUMBER = re.compile(_NUM)
_NONFINITE_RE = re.compile(_NONFINITE, re.IGNORECASE)
# Some models quote numbers ("12"); accept them, quotes must match.
_QUOTED = re.compile(r"""(["'])\s*(""" + _NUM + "|" + _NONFINITE + r""")\s*\1""", re.IGNORECASE)
# JSON / Python values that are not numbers: the item is malformed, the list goes on.
_BAD_VALUE = re.compile(r"(?:null|none|true|false)\b|\"[^\"\n]{0,40}\"|'[^'\n]{0,40}'", re.IGNORECASE)
_MARKER = re.compile(r"generated[ _]?path\s*[:=]?", re.IGNORECASE)
# Start of a list of pairs: an opener followed by another opener; lookahead
# so overlapping starts (a list wrapped in another list) are all seen.
_LIST_START = re.compile(r"[\[(](?=\s*[\[(])")
_OPEN = "[("
_CLOSE = "])"


@dataclass(frozen=True)
class ParseResult:
    """What :func:`parse_reply` found in a reply.

    Attributes
    ----------
    points : list of (float, float)
        The valid pairs, in the order written.
    skipped : dict of str to int
        Items passed over, only the reasons that occurred: ``"non_finite"``
        (nan/inf), ``"arity"`` (not two numbers), ``"malformed"`` (null,
        strings, nested lists).
    truncated : bool
        The list ended before its closing bracket (cut-off reply or trailing
        prose such as ``...``); ``points`` holds the complete pairs before it.
    capped : bool
        Reading stopped at :data:`MAX_POINTS` points (or after
        ``4 * MAX_POINTS`` items, most of them unusable).
    source : str
        ``"marker"`` when the list followed ``Generated Path:``, else
        ``"last_list"``.
    """

    points: List[Point]
    skipped: Dict[str, int] = field(default_factory=dict)
    truncated: bool = False
    capped: bool = False
    source: str = "last_list"


def _scan_list(text: str, pos: int, end: int):
    """Read the list whose opening bracket is at ``pos``.

    Linear in the characters read; stops at the matching closer, at the
    first token that cannot belong to a list, at ``end`` or at a cap.
    Returns ``(points, skipped, truncated, capped, stop)``, ``stop`` being
    the position where reading ended.
    """
    points: List[Point] = []
    skipped = {"non_finite": 0, "arity": 0, "malformed": 0}
    truncated = capped = False
    pos += 1
    items = 0
    while True:
        if items >= _MAX_ITEMS:
            capped = True
            break
        pos = _WS.match(text, pos, end).end()
        if pos >= end:
            truncated = True
            break
        c = text[pos]
        if c == ",":
            pos += 1
            continue
        if c in _CLOSE:
            break
        if c not in _OPEN:
            # Prose or "..." inside the list: keep what came before.
            truncated = True
            break
        # One item: numbers up to its matching closer.
        pos += 1
        items += 1
        depth, values, bad, complete = 1, [], False, False
        for _ in range(_MAX_ITEM_TOKENS):
            pos = _WS.match(text, pos, end).end()
            if pos >= end:
                break
            c = text[pos]
            if c == ",":
                pos += 1
                continue
            if c in _CLOSE:
                pos += 1
                depth -= 1
                if depth == 0:
                    complete = True
                    break
                continue
            if c in _OPEN:
                pos += 1
                depth += 1
                bad = True
                continue
            m = _NUMBER.match(text, pos, end) or _NONFINITE_RE.match(text, pos, end)
            if m:
                values.append(float(m.group(0)))
                pos = m.end()
                continue
            m = _QUOTED.match(text, pos, end)
            if m:
                values.append(float(m.group(2)))
                pos = m.end()
                continue
            m = _BAD_VALUE.match(text, pos, end)
            if m:
                bad = True
                pos = m.end()
                continue
            break  # unreadable token inside an item
        if not complete:
            truncated = True
            break
        if bad or depth != 0:
            skipped["malformed"] += 1
        elif len(values) != 2:
            skipped["arity"] += 1
        elif not (math.isfinite(values[0]) and math.isfinite(values[1])):
            skipped["non_finite"] += 1
        else:
            points.append((values[0], values[1]))
            if len(points) >= MAX_POINTS:
                capped = True
                break
    return points, skipped, truncated, capped, pos


def _regions(text: str):
    """Text regions to search: after the last ``</think>``, never inside reasoning.

    A reasoning model drafts lists in its ``<think>`` block; only the final
    answer counts. An unclosed ``<think>`` (a reply cut off while reasoning)
    is reasoning up to the end, so nothing after it is read either.
    """
    cut = text.rfind("</think>")
    start = cut + len("</think>") if cut >= 0 else 0
    open_at = text.find("<think>", start)
    end = open_at if open_at >= 0 else len(text)
    yield start, end


def parse_reply(text) -> ParseResult:
    """Find the waypoint list in an LLM reply, with details.

    The list after the last ``Generated Path:`` marker that holds at least
    one valid pair wins; without one, the last ``[[x, y], ...]`` (or
    ``[(x, y), ...]``) list with a valid pair does, which covers the JSON
    object a schema asks for (``{"waypoints": [[x, y], ...]}``). Text inside
    a ``<think>`` block is never read: only the answer after the last
    ``</think>`` counts, and nothing after an unclosed ``<think>``.

    Accepts JSON and Python-literal syntax: ints, floats, exponents, signs,
    tuples, quoted numbers, trailing commas, any whitespace, code fences and
    prose around the list. Nothing is evaluated.

    Parameters
    ----------
    text : str or bytes
        The model's reply. Only the last :data:`MAX_TEXT_CHARS` characters
        are read.

    Returns
    -------
    ParseResult

    Raises
    ------
    LLMError
        ``"no waypoint list in the reply"`` when no list with a valid pair
        is found (the message adds what was skipped).
    TypeError
        ``text`` is neither str, bytes nor None.

    Notes
    -----
    A truncated list (the reply was cut off, or prose replaced the rest)
    still yields the complete pairs before the cut; ``truncated`` says so.
    """
    if text is None:
        raise LLMError("no waypoint list in the reply (the reply is empty)")
    if isinstance(text, (bytes, bytearray)):
        text = bytes(text[-4 * MAX_TEXT_CHARS:]).decode("utf-8", errors="replace")
    if not isinstance(text, str):
        raise TypeError(f"an LLM reply must be str or bytes, not {type(text).__name__}")
    if len(text) > MAX_TEXT_CHARS:
        text = text[-MAX_TEXT_CHARS:]
    best_failure = None  # skipped counts of a list that had no valid pair
    for region, end in _regions(text):
        for source in ("marker", "last_list"):
            found = []  # (start, stop, scan) of lists holding a valid pair
            starts = (_marker_starts if source == "marker" else _list_starts)(text, region, end)
            for start in starts:
                scan = _scan_list(text, start, end)
                if scan[0]:
                    found.append((start, scan[4], scan))
                    if source == "marker":
                        break  # the last marker with a usable list wins outright
                elif best_failure is None and any(scan[1].values()):
                    best_failure = scan[1]
            if found:
                # The last list that is not an item of an enclosing list:
                # "[[1, 2], [[5, 6]], [7, 8]]" is one list, not "[[5, 6]]".
                top = [f for f in found
                       if not any(o[0] < f[0] and o[1] >= f[1] for o in found)]
                points, skipped, truncated, capped, _ = max(top, key=lambda f: f[0])[2]
                if any(skipped.values()) or truncated or capped:
                    _log.debug("waypoint list from %s: %d points, skipped %s, truncated=%s, "
                               "capped=%s", source, len(points), skipped, truncated, capped)
                return ParseResult(points, {k: v for k, v in skipped.items() if v},
                                   truncated, capped, source)
    detail = ""
    if best_failure:
        detail = " (a list was found but every item was unusable: " + ", ".join(
            f"{k}={v}" for k, v in best_failure.items() if v) + ")"
    raise LLMError("no waypoint list in the reply" + detail)


def _marker_starts(text: str, region: int, end: int):
    """List openers right after each ``Generated Path:`` marker, last marker first."""
    marks = [m.end() for m in _MARKER.finditer(text, region, end)]
    for mark in reversed(marks[-_MAX_CANDIDATES:]):
        m = _LIST_START.search(text, mark, min(end, mark + _MARKER_WINDOW))
        if m:
            yield m.start()


def _list_starts(text: str, region: int, end: int):
    """Every position that opens a list of pairs, last first."""
    starts = [m.start() for m in _LIST_START.finditer(text, region, end)]
    yield from reversed(starts[-_MAX_CANDIDATES:])


def parse_waypoints(text) -> List[Point]:
    """The ``(x, y)`` pairs of the waypoint list in an LLM reply.

    See :func:`parse_reply` for the rules; this returns only the points.

    Parameters
    ----------
    text : str or bytes
        The model's reply.

    Returns
    -------
    list of (float, float)
        At least one pair, in the order written.

    Raises
    ------
    LLMError
        No list with a valid pair was found.

    Examples
    --------
    >>> parse_waypoints("Sure!\\nGenerated Path: [[1, 2], [3.5, 4], [5, 6],]")
    [(1.0, 2.0), (3.5, 4.0), (5.0, 6.0)]
    """
    return parse_reply(text).points


# -- cleaning --------------------------------------------------------------

@dataclass(frozen=True)
class WaypointReport:
    """Outcome of :func:`clean_waypoints`.

    Attributes
    ----------
    raw : list
        The points as given.
    valid : list of (int, int)
        Usable map cells ``(x, y)``, in the given order.
    dropped : dict of str to int
        Count per reason in :data:`DROP_REASONS` (every key present).
    snapped : int
        Points inside an obstacle that were moved to a free cell and kept.
    events : list of (point, str)
        ``(raw point, reason)`` for every point dropped or snapped, in order.
    """

    raw: list
    valid: List[Cell]
    dropped: Dict[str, int]
    snapped: int
    events: List[Tuple[object, str]]

    @property
    def n_dropped(self) -> int:
        """Total number of points dropped."""
        return sum(self.dropped.values())

    def summary(self) -> str:
        """One line for logs: kept, snapped and dropped counts."""
        drops = ", ".join(f"{k}={v}" for k, v in self.dropped.items() if v) or "none"
        return f"{len(self.valid)}/{len(self.raw)} waypoints kept, {self.snapped} snapped, dropped: {drops}"


def _round_half_up(v: float) -> int:
    # Python's round() rounds half to even; cells need one fixed rule.
    return int(math.floor(v + 0.5))


def _as_cell(p, what: str) -> Cell:
    try:
        x, y = p
        xi, yi = int(x), int(y)
    except (TypeError, ValueError, OverflowError):
        raise OutOfBoundsError(f"{what} must be an (x, y) cell, got {p!r}") from None
    if xi != x or yi != y:
        raise OutOfBoundsError(f"{what} must be an integer (x, y) cell, got {p!r}")
    return xi, yi


def nearest_open_cell(blocked: np.ndarray, x: int, y: int, radius: int,
                      costs: Optional[np.ndarray] = None) -> Optional[Cell]:
    """The free cell nearest ``(x, y)`` within Euclidean ``radius``, or None.

    With ``costs`` (``Grid.costs``), only cells costing less than
    :data:`HIGH_COST` count. Only the window around ``(x, y)`` is read, so a
    call costs the radius, not the map. Ties go to the smallest row, then
    the smallest column (row-major order), so the answer never depends on
    anything but the map.
    """
    h, w = blocked.shape
    x0, x1 = max(0, x - radius), min(w, x + radius + 1)
    y0, y1 = max(0, y - radius), min(h, y + radius + 1)
    window = blocked[y0:y1, x0:x1]
    dy = (np.arange(y0, y1) - y)[:, None]
    dx = (np.arange(x0, x1) - x)[None, :]
    d2 = dx * dx + dy * dy
    ok = ~window & (d2 <= radius * radius)
    if costs is not None:
        ok &= costs[y0:y1, x0:x1] < HIGH_COST
    if not ok.any():
        return None
    flat = int(np.argmin(np.where(ok, d2, np.iinfo(d2.dtype).max)))
    r, c = divmod(flat, x1 - x0)
    return x0 + c, y0 + r


def clean_waypoints(points: Iterable, grid, start, goal, *,
                    to_cell: Optional[Callable[[float, float], Tuple[float, float]]] = None,
                    snap_radius: int = 3, costs: Optional[np.ndarray] = None) -> WaypointReport:
    """Map parsed points to usable waypoint cells.

    Each point goes through, in this order: finite check (``non_finite``),
    shape check (``malformed``), ``to_cell`` and rounding half up, map
    bounds (``off_map``), obstacle check (snapped to the nearest free cell
    within ``snap_radius`` and kept, else ``blocked``), equality with start
    or goal (``endpoint``) and with an earlier kept cell (``duplicate``).

    Parameters
    ----------
    points : iterable of (float, float)
        Points in prompt coordinates, e.g. from :func:`parse_waypoints`.
    grid : Grid
        The map; ``grid.blocked`` decides what is an obstacle.
    start, goal : (int, int)
        Map cells of the planning query (to drop the LLM's echoes of them).
    to_cell : callable, optional
        ``to_cell(x, y) -> (cx, cy)`` from prompt coordinates to map cells
        (may return floats; they are rounded). Default: the identity. An
        :class:`OutOfBoundsError` it raises counts as ``off_map``.
    snap_radius : int, default 3
        Largest Euclidean distance, in cells, a point inside an obstacle may
        be moved; 0 drops every such point.
    costs : ndarray, shape (height, width), optional
        Traversal costs (``Grid.costs``), given when the search weighs them:
        a point on a free cell costing :data:`HIGH_COST` or more moves to the
        nearest cell below it within ``snap_radius`` (counted as snapped),
        and stays where it is when there is none.

    Returns
    -------
    WaypointReport

    Raises
    ------
    InputError
        ``snap_radius`` is negative or not an integer.
    OutOfBoundsError
        ``start`` or ``goal`` is not an integer cell.
    """
    if isinstance(snap_radius, bool) or int(snap_radius) != snap_radius or snap_radius < 0:
        raise InputError(f"snap_radius must be an integer >= 0 cells, got {snap_radius!r}")
    snap_radius = int(snap_radius)
    start_c, goal_c = _as_cell(start, "start"), _as_cell(goal, "goal")
    raw = list(points)
    dropped = {k: 0 for k in DROP_REASONS}
    events: List[Tuple[object, str]] = []
    valid: List[Cell] = []
    seen = set()
    snapped = 0
    blocked = grid.blocked

    def drop(p, reason):
        dropped[reason] += 1
        events.append((p, reason))

    for p in raw:
        try:
            px, py = p
            px, py = float(px), float(py)
        except (TypeError, ValueError, OverflowError):
            drop(p, "malformed")
            continue
        if not (math.isfinite(px) and math.isfinite(py)):
            drop(p, "non_finite")
            continue
        if to_cell is not None:
            try:
                cx, cy = to_cell(px, py)
                cx, cy = float(cx), float(cy)
            except OutOfBoundsError:
                drop(p, "off_map")
                continue
            if not (math.isfinite(cx) and math.isfinite(cy)):
                drop(p, "non_finite")
                continue
        else:
            cx, cy = px, py
        x, y = _round_half_up(cx), _round_half_up(cy)
        if not grid.in_bounds(x, y):
            drop(p, "off_map")
            continue
        moved = False
        if blocked[y, x]:
            cell = nearest_open_cell(blocked, x, y, snap_radius) if snap_radius else None
            if cell is None:
                drop(p, "blocked")
                continue
            x, y = cell
            moved = True
        elif costs is not None and snap_radius and costs[y, x] >= HIGH_COST:
            cell = nearest_open_cell(blocked, x, y, snap_radius, costs)
            if cell is not None:
                x, y = cell
                moved = True
        if (x, y) == start_c or (x, y) == goal_c:
            drop(p, "endpoint")
            continue
        if (x, y) in seen:
            drop(p, "duplicate")
            continue
        seen.add((x, y))
        valid.append((x, y))
        if moved:
            snapped += 1
            events.append((p, "snapped"))
    return WaypointReport(raw=raw, valid=valid, dropped=dropped, snapped=snapped, events=events)


# -- selection -------------------------------------------------------------

def _check_count(count) -> int:
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise InputError(f"waypoint count must be an integer >= 1, got {count!r}")
    return int(count)


def _nearest_indices(valid: Sequence, ref, count: int) -> List[int]:
    """Indices of the ``count`` points nearest ``ref``; ties keep path order."""
    pts = np.asarray(valid, dtype=float).reshape(-1, 2)
    d2 = ((pts - np.asarray(ref, dtype=float)) ** 2).sum(axis=1)
    order = np.argsort(d2, kind="stable")[:count]
    return sorted(int(i) for i in order)


# -- trust ----------------------------------------------------------------------

#: How :func:`untrusted_reason` begins when the list is a counting sequence, not a copy.
NOT_A_ROUTE = "it is not a route: "

def _pairs(rows, n: int) -> List[Tuple[int, int]]:
    out = []
    for r in rows:
        r = list(r)
        if len(r) >= n:
            out.append((int(round(float(r[0]))), int(round(float(r[1])))))
    return out


def _same_shape(core: Sequence[Tuple[int, int]], cand: Sequence[Tuple[int, int]]) -> bool:
    """``core`` is ``cand``, or (three points or more) ``cand`` moved by one offset."""
    if len(core) != len(cand) or not core:
        return False
    if len(core) < 3:
        return list(core) == list(cand)
    dx, dy = core[0][0] - cand[0][0], core[0][1] - cand[0][1]
    return all((a[0] - b[0], a[1] - b[1]) == (dx, dy) for a, b in zip(core, cand))


def _copy_variants(path: List[Tuple[int, int]]):
    """(what, points) of the ways an answer can hide a copy of ``path`` behind the query's ends."""
    for name, p in (("", path), ("reversed ", path[::-1])):
        yield f"the {name}path", p
        if len(p) >= 3:
            yield f"the {name}path without its first point", p[1:]
            yield f"the {name}path without its last point", p[:-1]
        if len(p) >= 3:
            yield f"the interior of the {name}path", p[1:-1]


def _on_segment(points: Sequence[Tuple[int, int]], start, goal, slack: float = 1.5) -> bool:
    """Every point within ``slack`` cells of the straight segment from ``start`` to ``goal``."""
    (sx, sy), (gx, gy) = start, goal
    dx, dy = gx - sx, gy - sy
    length2 = dx * dx + dy * dy
    for x, y in points:
        t = 0.0 if length2 == 0 else min(1.0, max(0.0, ((x - sx) * dx + (y - sy) * dy) / length2))
        if math.hypot(x - (sx + t * dx), y - (sy + t * dy)) > slack:
            return False
    return True


def _trivial(core: Sequence[Tuple[int, int]], start, goal) -> Optional[str]:
    """Why ``core`` is a counting sequence, a list with repeats or a detour through an end, or None."""
    seen = set()
    for p in core:
        if p in seen:
            # A route does not come back to where it was: such lists are filler.
            return f"it repeats the point {list(p)}"
        seen.add(p)
    for p, name in ((start, "start"), (goal, "goal")):
        if p in seen:
            return f"it passes the query's {name} {list(p)} between other points"
    if len(core) < 3:
        return None
    flat = [v for p in core for v in p]
    step = flat[1] - flat[0]
    if all(b - a == step for a, b in zip(flat, flat[1:])) and not _on_segment(core, start, goal):
        # Such numbers draw a diagonal line: a route only when it is the straight one.
        return f"its numbers count up in steps of {step} ({list(map(list, core[:3]))}, ...)"
    for axis, name in ((0, "column"), (1, "row")):
        other = 1 - axis
        if len({p[axis] for p in core}) == 1 and all(abs(b[other] - a[other]) == 1 for a, b in zip(core, core[1:])):
            line = core[0][axis]
            lo, hi = sorted((start[other], goal[other]))
            if start[axis] == goal[axis] == line and all(lo <= p[other] <= hi for p in core):
                return None  # the straight route itself, drawn cell by cell
            return f"it is one {name} of unit steps ({name} {line})"
    return None


def untrusted_reason(points: Sequence, query: dict, examples: Sequence[dict] = ()) -> Optional[str]:
    """Why ``points`` (prompt coordinates) are not an answer of the model's own, or None.

    Not an answer: a copy of a few-shot example's path (whole, moved by one
    offset, reversed, with its ends swapped for the query's, or only its
    interior), a point on an example's start or goal, a list of barrier
    rows of the query or an example, a counting sequence (``[[1, 2],
    [3, 4], ...]``, one row or column of unit steps that is not the
    straight route between the query's start and goal), a list that
    repeats a point, and one through the query's start or goal between
    other points. An example of the
    very task asked (same start and goal) may be copied: its path is a
    solution. The query's own start and goal around the list are ignored.
    """
    rounded = [(int(round(x)), int(round(y))) for x, y in points]
    # A point written twice in a row (or two that round to one cell) is a stutter the cleaning
    # drops, not a route that comes back; three times or more in a row is filler (real SmolLM2
    # replies), and so is a return to an earlier point (_trivial).
    for i in range(len(rounded) - 2):
        if rounded[i] == rounded[i + 1] == rounded[i + 2]:
            return NOT_A_ROUTE + f"it repeats the point {list(rounded[i])} again and again"
    answer = [p for i, p in enumerate(rounded) if i == 0 or p != rounded[i - 1]]
    if not answer:
        return None
    qs, qg = tuple(query["start"]), tuple(query["goal"])
    core = list(answer)
    if core and core[0] == qs:
        core = core[1:]
    if core and core[-1] == qg:
        core = core[:-1]
    for k, ex in enumerate(examples, 1):
        path = _pairs(ex["path"], 2)
        if not path or (path[0], path[-1]) == (qs, qg):
            continue
        for what, cand in _copy_variants(path):
            if _same_shape(core, cand):
                moved = len(core) >= 3 and core[0] != cand[0]
                return f"it repeats {what} of few-shot example {k}" + (", moved" if moved else "")
        ends = {path[0]: "start", path[-1]: "goal"}
        for p in core:
            if p in ends and p not in (qs, qg):
                return f"it has the {ends[p]} of few-shot example {k}, {list(p)}, as a waypoint"
    for case, what in [(query, "the query")] + [(ex, f"few-shot example {k}") for k, ex in enumerate(examples, 1)]:
        for key in ("horizontal", "vertical"):
            rows = _pairs(case.get(key, ()), 3)
            if len(answer) >= 2 and len(rows) >= 2 and answer == rows[:len(answer)]:
                return f"it lists the {key} barriers of {what}"
    trivial = _trivial(core, qs, qg)
    return NOT_A_ROUTE + trivial if trivial else None


def select_waypoints(valid: Sequence, start, goal, strategy: str = "start", count: int = 2,
                     seed: Optional[int] = None) -> list:
    """Keep the waypoints that will guide the search.

    When there are at most ``count`` waypoints every strategy keeps them
    all. Otherwise:

    ``"start"``
        The paper's rule: the ``count`` nearest the start (Euclidean).
    ``"goal"``
        The ``count`` nearest the goal.
    ``"uniform"``
        Evenly spaced over the list: index ``floor((i + 0.5) * n / count)``
        for ``i < count``, the centres of ``count`` equal strata (so one
        waypoint is the middle one, not the first).
    ``"random"``
        ``count`` distinct ones drawn by ``numpy.random.default_rng(seed)``.
    ``"all"``
        Every waypoint (``count`` is still validated).

    The result is always in path order (the order of ``valid``); distance
    ties go to the earlier waypoint.

    Parameters
    ----------
    valid : sequence of (x, y)
        Cleaned waypoints in path order (:attr:`WaypointReport.valid`).
    start, goal : (x, y)
        The planning query's start and goal cells.
    strategy : str, default "start"
        One of :data:`STRATEGIES` (case-insensitive).
    count : int, default 2
        How many to keep, >= 1.
    seed : int, optional
        Seed for ``"random"``; the same seed gives the same choice.

    Returns
    -------
    list of tuple
        The chosen waypoints.

    Raises
    ------
    InputError
        Unknown ``strategy`` or ``count`` < 1.
    """
    name = strategy.strip().lower() if isinstance(strategy, str) else strategy
    if name not in STRATEGIES:
        raise InputError(f"unknown waypoint selection strategy {strategy!r}; "
                          f"expected one of {', '.join(STRATEGIES)}")
    count = _check_count(count)
    items = [tuple(p) for p in valid]
    n = len(items)
    if name == "all" or n <= count:
        return items
    if name == "start":
        idx = _nearest_indices(items, start, count)
    elif name == "goal":
        idx = _nearest_indices(items, goal, count)
    elif name == "uniform":
        idx = [int(math.floor((i + 0.5) * n / count)) for i in range(count)]
    else:  # random
        rng = np.random.default_rng(seed)
        idx = sorted(int(i) for i in rng.choice(n, size=count, replace=False))
    return [items[i] for i in idx]
