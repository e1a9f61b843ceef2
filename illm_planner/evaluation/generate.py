"""Seeded map families of the paper's evaluation.

The paper (Evaluation, "Grid Map Settings" and "Scalability Analysis") uses
square ``N x N`` maps with ``3 * (N / 50)^2`` one-cell-wide line obstacles,
each 10..50 cells long and parallel to a random edge, and two harder
variants: one giant cross between start and goal, and three long parallel
bars that force several detours (giant obstacles 50..60 % of the edge).

Families:

``"lines"``
    Random lines only (:func:`random_lines`).
``"cross"``
    Random lines plus a cross centred between start and goal
    (:func:`with_cross`).
``"bars"``
    Random lines plus three bars (:func:`with_bars`).

Everything is drawn from ``numpy.random.default_rng`` seeded with
``(seed, family, n, attempt)``, so a ``(family, n, seed)`` triple always
gives the same map on every machine and numpy version that keeps
``PCG64`` streams stable. Arrays are ``bool``, indexed ``[y, x]``,
True = obstacle; cells are ``(x, y)``.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from ..core.errors import InputError, MapError, OutOfBoundsError
from ..core.grid import Frame, Grid

__all__ = [
    "FAMILIES",
    "MIN_SIZE",
    "Problem",
    "obstacle_count",
    "random_lines",
    "with_cross",
    "with_bars",
    "make_problem",
    "reachable_from",
    "connected",
]

FAMILIES = ("lines", "cross", "bars")
# Fixed codes instead of hash(family): str hashes are salted per process.
_FAMILY_CODE = {"lines": 1, "cross": 2, "bars": 3}

#: Smallest edge length accepted (the shortest random line is 10 cells).
MIN_SIZE = 20
LINE_MIN, LINE_MAX = 10, 50
GIANT_MIN, GIANT_MAX = 0.5, 0.6
#: Start and goal lie within this fraction of the edge from opposite corners.
CORNER_FRACTION = 0.05
#: Redraws allowed when start and goal end up disconnected.
MAX_ATTEMPTS = 100


def _round_half_up(x: float) -> int:
    return int(math.floor(x + 0.5))


def _check_size(n) -> int:
    try:
        ni = operator.index(n)
    except TypeError:
        raise InputError(f"map size n must be an integer, got {n!r}") from None
    if ni < MIN_SIZE:
        raise InputError(f"map size n must be >= {MIN_SIZE}, got {ni}")
    return ni


def _check_seed(seed) -> int:
    try:
        si = operator.index(seed)
    except TypeError:
        raise InputError(f"seed must be an integer, got {seed!r}") from None
    if si < 0:
        raise InputError(f"seed must be >= 0, got {si}")
    return si


def _check_family(family) -> str:
    if family not in _FAMILY_CODE:
        raise InputError(f"unknown map family {family!r}; choose one of {', '.join(FAMILIES)}")
    return family


def obstacle_count(n: int) -> int:
    """Number of random line obstacles on an ``n x n`` map: ``3 * (n / 50)^2``, rounded."""
    return _round_half_up(3.0 * (n / 50.0) ** 2)


def _rng(family: str, n: int, seed: int, attempt: int) -> np.random.Generator:
    return np.random.default_rng([seed, _FAMILY_CODE[family], n, attempt])


def _endpoints(rng: np.random.Generator, n: int):
    """Start near a random corner, goal near the opposite one."""
    m = max(1, _round_half_up(CORNER_FRACTION * n))
    corner = int(rng.integers(4))
    sx, sy = (int(v) for v in rng.integers(0, m + 1, size=2))
    gx, gy = (n - 1 - int(v) for v in rng.integers(0, m + 1, size=2))
    if corner & 1:
        sx, gx = n - 1 - sx, n - 1 - gx
    if corner & 2:
        sy, gy = n - 1 - sy, n - 1 - gy
    return (sx, sy), (gx, gy)


def _draw_lines(rng: np.random.Generator, blocked: np.ndarray, count: int) -> None:
    """Paint ``count`` axis-parallel one-cell-wide lines, each wholly on the map."""
    n = blocked.shape[0]
    if count == 0:
        return
    lengths = rng.integers(LINE_MIN, min(LINE_MAX, n) + 1, size=count)
    horizontal = rng.random(count) < 0.5
    # Start along the line so that all of it fits: its length stays as drawn.
    along = rng.integers(0, n - lengths + 1)
    across = rng.integers(0, n, size=count)
    for length, horiz, a, c in zip(lengths.tolist(), horizontal.tolist(),
                                   along.tolist(), across.tolist()):
        if horiz:
            blocked[c, a:a + length] = True
        else:
            blocked[a:a + length, c] = True


def _giant_length(rng: np.random.Generator, n: int) -> int:
    return int(rng.integers(math.ceil(GIANT_MIN * n), math.floor(GIANT_MAX * n) + 1))


def _draw_cross(rng, blocked, start, goal) -> None:
    n = blocked.shape[0]
    cx = (start[0] + goal[0]) // 2
    cy = (start[1] + goal[1]) // 2
    lh, lv = _giant_length(rng, n), _giant_length(rng, n)
    x0 = max(0, cx - lh // 2)
    y0 = max(0, cy - lv // 2)
    blocked[cy, x0:min(n, x0 + lh)] = True
    blocked[y0:min(n, y0 + lv), cx] = True


def _draw_bars(rng, blocked, start, goal) -> None:
    """Three bars across the start->goal direction, alternating the edge they touch.

    The first bar touches the edge the start is near, so the path has to
    leave that edge, cross back for the second, and again for the third.
    """
    n = blocked.shape[0]
    vertical = bool(rng.random() < 0.5)
    lengths = [_giant_length(rng, n) for _ in range(3)]
    # Coordinate along the bars at which the start sits (0 side or n-1 side).
    start_along = start[1] if vertical else start[0]
    start_low = start_along < n / 2
    for i, length in enumerate(lengths):
        pos = _round_half_up(n * (i + 1) / 4.0)
        low = start_low if i % 2 == 0 else not start_low
        lo, hi = (0, length) if low else (n - length, n)
        if vertical:
            blocked[lo:hi, pos] = True
        else:
            blocked[pos, lo:hi] = True


def _layout(family: str, n: int, seed: int, attempt: int, count: Optional[int] = None):
    """Obstacles (not yet cleared around the endpoints), start and goal."""
    rng = _rng(family, n, seed, attempt)
    start, goal = _endpoints(rng, n)
    blocked = np.zeros((n, n), dtype=bool)
    if family == "cross":
        _draw_cross(rng, blocked, start, goal)
    elif family == "bars":
        _draw_bars(rng, blocked, start, goal)
    _draw_lines(rng, blocked, obstacle_count(n) if count is None else count)
    return blocked, start, goal


def random_lines(n: int, seed: int, count: Optional[int] = None) -> np.ndarray:
    """The paper's random-line map.

    Parameters
    ----------
    n : int
        Edge length (>= :data:`MIN_SIZE`).
    seed : int
        Non-negative seed.
    count : int, optional
        Number of lines; default :func:`obstacle_count` ``(n)``.

    Returns
    -------
    ndarray of bool, shape (n, n)
        True on the lines. Each line is one cell wide, 10..50 cells long
        (at most ``n``), horizontal or vertical with equal probability, at a
        uniformly random position where all of it fits. Lines may overlap.
        This is the obstacle layout of ``make_problem("lines", n, seed)``
        before the cells around start and goal are cleared.
    """
    n, seed = _check_size(n), _check_seed(seed)
    if count is not None:
        try:
            count = operator.index(count)
        except TypeError:
            raise InputError(f"count must be an integer, got {count!r}") from None
        if count < 0:
            raise InputError(f"count must be >= 0, got {count}")
    return _layout("lines", n, seed, 0, count)[0]


def with_cross(n: int, seed: int) -> np.ndarray:
    """Random lines plus one giant cross between start and goal.

    The cross is one horizontal and one vertical one-cell-wide bar, each
    50..60 % of ``n`` long, crossing at the midpoint of the start and goal
    that :func:`make_problem` draws for ``("cross", n, seed)``; as start and
    goal sit near opposite corners, it blocks the straight line between them.

    Returns
    -------
    ndarray of bool, shape (n, n)
    """
    n, seed = _check_size(n), _check_seed(seed)
    return _layout("cross", n, seed, 0)[0]


def with_bars(n: int, seed: int) -> np.ndarray:
    """Random lines plus three long parallel bars.

    The bars are one cell wide, 50..60 % of ``n`` long, parallel to a random
    edge, at 1/4, 1/2 and 3/4 of the way across the start->goal direction.
    Each touches a map edge, alternating sides (the first touches the edge
    nearest the start), so a path must change sides three times.

    Returns
    -------
    ndarray of bool, shape (n, n)
    """
    n, seed = _check_size(n), _check_seed(seed)
    return _layout("bars", n, seed, 0)[0]


@dataclass(frozen=True, eq=False)
class Problem:
    """One generated planning problem.

    Attributes
    ----------
    family : str
        ``"lines"``, ``"cross"`` or ``"bars"``.
    n : int
        Edge length.
    seed : int
        The seed asked for.
    blocked : ndarray of bool, shape (n, n), read-only
        True = obstacle, indexed ``[y, x]``.
    start, goal : tuple of int
        ``(x, y)``; free and connected.
    attempt : int
        How many layouts were redrawn because start and goal were not
        connected (0 almost always); part of the RNG seed.
    """

    family: str
    n: int
    seed: int
    blocked: np.ndarray
    start: Tuple[int, int]
    goal: Tuple[int, int]
    attempt: int = 0

    def to_grid(self, frame: Frame | None = None) -> Grid:
        """The problem's map as a :class:`Grid` (values 0 / 100)."""
        return Grid.from_blocked(self.blocked, frame=frame)


def make_problem(family: str, n: int, seed: int) -> Problem:
    """Generate a map of ``family`` with a far-apart, connected start and goal.

    Parameters
    ----------
    family : {"lines", "cross", "bars"}
    n : int
        Edge length (>= :data:`MIN_SIZE`).
    seed : int
        Non-negative seed; the same triple always gives the same problem.

    Returns
    -------
    Problem
        Start within 5 % of the edge from a random corner, goal within 5 %
        from the opposite corner; the cells within ``max(2, n // 100)``
        (Chebyshev distance) of each are cleared. If start and goal are not
        connected the layout is redrawn with the next ``attempt`` number.

    Raises
    ------
    InputError
        Unknown family, bad ``n`` or ``seed``.
    MapError
        No connected layout in :data:`MAX_ATTEMPTS` draws (not expected for
        ``n >= MIN_SIZE``).
    """
    family, n, seed = _check_family(family), _check_size(n), _check_seed(seed)
    clear = max(2, n // 100)
    for attempt in range(MAX_ATTEMPTS):
        blocked, start, goal = _layout(family, n, seed, attempt)
        for x, y in (start, goal):
            blocked[max(0, y - clear):y + clear + 1, max(0, x - clear):x + clear + 1] = False
        if connected(blocked, start, goal):
            blocked.setflags(write=False)
            return Problem(family, n, seed, blocked, start, goal, attempt)
    raise MapError(f"could not generate a connected {family!r} map of size {n} with seed {seed} "
                   f"in {MAX_ATTEMPTS} attempts")


# ---------------------------------------------------------------------------
# Reachability
# ---------------------------------------------------------------------------

def _run_labels(free: np.ndarray):
    """Label maximal horizontal runs of free cells; 0 on blocked cells."""
    h, w = free.shape
    starts = free.copy()
    starts[:, 1:] &= ~free[:, :-1]
    labels = np.cumsum(starts.ravel(), dtype=np.int64).reshape(h, w)
    labels[~free] = 0
    return labels, int(labels.max()) if labels.size else 0


def reachable_from(blocked, start, *, stop_at=None) -> np.ndarray:
    """Cells reachable from ``start`` under the planner's motion model.

    With no corner cutting, every allowed diagonal move can be replaced by
    its two orthogonal moves, so 8-connected reachability equals
    4-connected reachability; that is what is computed.

    Parameters
    ----------
    blocked : array_like of bool, shape (h, w)
        True = obstacle, indexed ``[y, x]``.
    start : tuple of int
        ``(x, y)``; a blocked start reaches nothing.
    stop_at : tuple of int, optional
        Return as soon as this cell is reached (the mask is then partial).

    Returns
    -------
    ndarray of bool, shape (h, w)

    Notes
    -----
    Pure numpy: each round floods whole horizontal runs, then whole vertical
    runs, touching any reached cell, so the number of rounds is the number
    of turns a path needs, not its length.
    """
    free = ~np.asarray(blocked, dtype=bool)
    if free.ndim != 2:
        raise InputError(f"blocked must be a 2-D array, got shape {free.shape}")
    h, w = free.shape
    sx, sy = (int(v) for v in start)
    if not (0 <= sx < w and 0 <= sy < h):
        raise OutOfBoundsError(f"start ({sx}, {sy}) is off the {w} x {h} map")
    reached = np.zeros((h, w), dtype=bool)
    if not free[sy, sx]:
        return reached
    reached[sy, sx] = True
    hl, nh = _run_labels(free)
    vlt, nv = _run_labels(np.ascontiguousarray(free.T))
    vl = vlt.T
    count = 1
    while True:
        mark = np.zeros(nh + 1, dtype=bool)
        mark[hl[reached]] = True
        mark[0] = False
        reached = mark[hl]
        mark = np.zeros(nv + 1, dtype=bool)
        mark[vl[reached]] = True
        mark[0] = False
        reached = mark[vl]
        if stop_at is not None and reached[int(stop_at[1]), int(stop_at[0])]:
            return reached
        new_count = int(np.count_nonzero(reached))
        if new_count == count:
            return reached
        count = new_count


def connected(blocked, a, b) -> bool:
    """True when cells ``a`` and ``b`` (``(x, y)``) are free and mutually reachable."""
    arr = np.asarray(blocked, dtype=bool)
    h, w = arr.shape
    for what, (x, y) in (("a", a), ("b", b)):
        if not (0 <= x < w and 0 <= y < h):
            raise OutOfBoundsError(f"cell {what} ({x}, {y}) is off the {w} x {h} map")
    if arr[a[1], a[0]] or arr[b[1], b[0]]:
        return False
    return bool(reachable_from(arr, a, stop_at=b)[b[1], b[0]])



def corridor_problem(n: int, seed: int, width: Optional[int] = None) -> Problem:
    """A serpentine corridor: walls from alternate sides, each leaving a gap at the other end.

    For the cost-aware tables (not one of the paper's families): an
    ``n x n`` room crossed by one-cell walls about ``width + 1`` columns
    apart (default width ``n // 10``; the seed jitters each wall by up to
    ``width // 4`` columns and picks the side of the first gap), so the
    free space is one winding corridor about ``width`` cells wide. The
    shortest path runs from gap to gap along the walls; start and goal sit
    mid-height in the first and last lane.

    Raises
    ------
    InputError
        Bad ``n``, ``seed`` or ``width``.
    """
    n, seed = _check_size(n), _check_seed(seed)
    width = max(3, n // 10) if width is None else int(width)
    if width < 3 or 3 * width >= n:
        raise InputError(f"corridor width must be in 3..{(n - 1) // 3}, got {width}")
    rng = np.random.default_rng((seed, 4, n, width))
    blocked = np.zeros((n, n), dtype=bool)
    blocked[0, :] = blocked[-1, :] = blocked[:, 0] = blocked[:, -1] = True
    top = bool(rng.integers(2))
    jitter = width // 4
    walls = []
    x = width + 1
    while x < n - width - 1:
        xx = x + int(rng.integers(-jitter, jitter + 1))
        if walls and xx <= walls[-1] + 2:
            xx = walls[-1] + 3
        walls.append(xx)
        if top:
            blocked[:n - 1 - width, xx] = True
        else:
            blocked[1 + width:, xx] = True
        top = not top
        x += width + 1
    start = ((walls[0] if walls else n) // 2, n // 2)
    goal = (((walls[-1] if walls else 0) + n - 1) // 2, n // 2)
    blocked.setflags(write=False)
    return Problem("corridors", n, seed, blocked, start, goal)
