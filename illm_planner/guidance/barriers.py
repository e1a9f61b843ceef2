"""Obstacle cells as axis-aligned barrier segments, and the scaled map an LLM sees.

The LLM never sees the occupancy grid itself: it gets the obstacles as two
lists of closed segments, the format the LLM-A* and iLLM-A* prompts use,

* horizontal ``[y, x_start, x_end]``: cells ``(x_start..x_end, y)``,
* vertical ``[x, y_start, y_end]``: cells ``(x, y_start..y_end)``,

end points included. :func:`barriers_from_grid` turns a boolean obstacle
mask into such segments; :func:`prompt_view` first shrinks a large map to a
size a prompt can hold and caps the number of segments.

Decomposition rule
------------------
Every obstacle cell lies on exactly one maximal horizontal run (the longest
row stretch of obstacle cells through it) and one maximal vertical run.
The cell is *owned* by the longer of the two; on a tie the horizontal run
owns it. A run is emitted, whole, when it owns at least one cell. Hence:

* the union of the emitted segments is exactly the obstacle set (every
  cell's owner is emitted, and runs contain obstacle cells only);
* no segment's cells are a subset of another's: runs of one orientation are
  disjoint, a run of two or more cells cannot fit in a perpendicular one,
  and a one-cell run is only emitted (as horizontal ``[y, x, x]``) for a
  cell whose vertical run is one cell too, which is then not emitted;
* a map drawn from one-cell-wide lines that meet only by crossing or at
  corners gives those lines back, collinear touching lines merged, since
  each line owns the cells where nothing crosses it. A line that ends *on*
  another (a T) comes back one cell longer, reaching into the other line:
  the grid holds the same cells either way;
* a filled ``w x h`` rectangle becomes ``min(w, h)`` segments along its
  longer side, not ``w + h`` overlapping ones.

Segments may cross (a crossing cell belongs to both lines); that is what
the prompt should show.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from ..core.errors import InputError, MapError

__all__ = ["Barriers", "barriers_from_grid", "PromptMap", "prompt_view", "pool_blocked"]


def _segments(rows, name: str) -> np.ndarray:
    a = np.asarray(rows if rows is not None else np.empty((0, 3)), dtype=np.int64)
    if a.size == 0:
        a = a.reshape(0, 3)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name} barriers must have shape (K, 3), got {a.shape}")
    if a.shape[0] and (a[:, 2] < a[:, 1]).any():
        bad = a[np.argmax(a[:, 2] < a[:, 1])].tolist()
        raise InputError(f"{name} barrier {bad} ends before it starts")
    if a.shape[0] and (a < 0).any():
        bad = a[np.argmax((a < 0).any(axis=1))].tolist()
        raise InputError(f"{name} barrier {bad} has a negative coordinate")
    a = np.ascontiguousarray(a, dtype=np.int32)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Barriers:
    """Obstacles as closed axis-aligned segments.

    Parameters
    ----------
    horizontal : array_like of int, shape (K, 3)
        Rows ``[y, x_start, x_end]`` with ``x_start <= x_end``.
    vertical : array_like of int, shape (M, 3)
        Rows ``[x, y_start, y_end]`` with ``y_start <= y_end``.

    Notes
    -----
    Arrays are stored as read-only ``int32`` copies, so a ``Barriers`` can be
    cached and shared. Two instances compare equal when their arrays are.
    """

    horizontal: np.ndarray
    vertical: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "horizontal", _segments(self.horizontal, "horizontal"))
        object.__setattr__(self, "vertical", _segments(self.vertical, "vertical"))

    def __eq__(self, other):
        if not isinstance(other, Barriers):
            return NotImplemented
        return (np.array_equal(self.horizontal, other.horizontal)
                and np.array_equal(self.vertical, other.vertical))

    __hash__ = None

    def __len__(self) -> int:
        return len(self.horizontal) + len(self.vertical)

    def __repr__(self) -> str:
        return f"Barriers(horizontal={len(self.horizontal)}, vertical={len(self.vertical)})"

    @property
    def lengths(self) -> Tuple[np.ndarray, np.ndarray]:
        """Cell counts of the horizontal and of the vertical segments."""
        return (self.horizontal[:, 2] - self.horizontal[:, 1] + 1,
                self.vertical[:, 2] - self.vertical[:, 1] + 1)

    def to_lists(self) -> Tuple[list, list]:
        """Both segment lists as plain Python ints (JSON-ready)."""
        return self.horizontal.tolist(), self.vertical.tolist()

    def mask(self, shape: Tuple[int, int]) -> np.ndarray:
        """Boolean ``(height, width)`` array of the cells the segments cover.

        Raises
        ------
        MapError
            When a segment reaches outside ``shape``.
        """
        h, w = int(shape[0]), int(shape[1])
        out = np.zeros((h, w), dtype=bool)
        for name, segs, (lim_line, lim_span) in (("horizontal", self.horizontal, (h, w)),
                                                  ("vertical", self.vertical, (w, h))):
            if not len(segs):
                continue
            if segs[:, 0].max() >= lim_line or segs[:, 2].max() >= lim_span:
                raise MapError(f"a {name} barrier lies outside a {w} x {h} map")
            n = segs[:, 2] - segs[:, 1] + 1
            line = np.repeat(segs[:, 0], n)
            # Position inside each segment: a global ramp minus each segment's offset.
            span = np.repeat(segs[:, 1], n) + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))
            if name == "horizontal":
                out[line, span] = True
            else:
                out[span, line] = True
        return out


_EMPTY = np.empty((0, 3), dtype=np.int32)


def _as_blocked(blocked) -> np.ndarray:
    b = getattr(blocked, "blocked", blocked)
    b = np.asarray(b)
    if b.ndim != 2 or b.shape[0] == 0 or b.shape[1] == 0:
        raise MapError(f"obstacle mask must be a non-empty 2-D array, got shape {b.shape}")
    if b.dtype != np.bool_:
        raise MapError(f"obstacle mask must be boolean, got dtype {b.dtype}")
    return np.ascontiguousarray(b)


def barriers_from_grid(blocked) -> Barriers:
    """Decompose an obstacle mask into horizontal and vertical segments.

    Parameters
    ----------
    blocked : ndarray of bool, shape (H, W), or Grid
        True where a cell is an obstacle; a :class:`~illm_planner.core.grid.Grid`
        is read through its ``blocked`` mask.

    Returns
    -------
    Barriers
        Horizontal segments sorted by ``(y, x_start)``, vertical ones by
        ``(x, y_start)``. The ownership rule (module docstring) guarantees
        that their union is exactly the obstacle set and that no segment
        lies inside another.

    Raises
    ------
    MapError
        When ``blocked`` is not a non-empty 2-D boolean array.

    Notes
    -----
    Works on the sorted list of obstacle cells rather than on the full
    array, so after one ``flatnonzero`` pass the cost is linear in the
    number of obstacle cells; the column-major order for the vertical runs
    comes from a stable radix argsort of the column indices of the cells
    that have an obstacle above or below (about half of a line map).
    """
    b = _as_blocked(blocked)
    h, w = b.shape
    flat = b.ravel()
    idx = np.flatnonzero(flat)
    n = idx.size
    if n == 0:
        return Barriers(_EMPTY, _EMPTY)
    if h * w < 1 << 31:
        # Half the memory traffic for every gather below.
        idx = idx.astype(np.int32)
    ys, xs = np.divmod(idx, w)

    # Horizontal runs: consecutive flat indices, restarting at each row start.
    h_new = np.empty(n, dtype=bool)
    h_new[0] = True
    np.not_equal(np.diff(idx), 1, out=h_new[1:])
    h_new[1:] |= xs[1:] == 0
    h_start = np.flatnonzero(h_new)
    h_len = np.diff(np.append(h_start, n))
    h_len_cell = np.repeat(h_len, h_len)

    # Vertical runs. Only cells with an obstacle above or below are on a run
    # of two or more; the rest have vertical length 1 and need no sorting.
    # Reading the neighbours at sorted flat positions is nearly sequential.
    stacked = np.zeros(n, dtype=bool)
    up = idx >= w
    stacked[up] = flat[idx[up] - w]
    down = idx < (h - 1) * w
    stacked[down] |= flat[idx[down] + w]
    sel = np.flatnonzero(stacked)
    v_len_cell = np.ones(n, dtype=h_len.dtype)
    if sel.size:
        sx, sy = xs[sel], ys[sel]
        # A stable sort on x keeps y ascending within each column (the cells
        # come row-major); 16-bit keys make numpy use radix sort.
        key = sx.astype(np.uint16) if w <= 1 << 16 else sx
        order = np.argsort(key, kind="stable")
        cx, cy = sx[order], sy[order]
        cells = sel[order]
        v_new = np.empty(sel.size, dtype=bool)
        v_new[0] = True
        np.not_equal(np.diff(cy), 1, out=v_new[1:])
        v_new[1:] |= cx[1:] != cx[:-1]
        v_start = np.flatnonzero(v_new)
        v_len = np.diff(np.append(v_start, sel.size))
        v_len_cell[cells] = np.repeat(v_len, v_len)

    own_h = h_len_cell >= v_len_cell
    keep_h = np.logical_or.reduceat(own_h, h_start)
    hs, hl = h_start[keep_h], h_len[keep_h]
    horizontal = np.stack([ys[hs], xs[hs], xs[hs] + hl - 1], axis=1)
    if sel.size:
        keep_v = np.logical_or.reduceat(~own_h[cells], v_start)
        vs, vl = v_start[keep_v], v_len[keep_v]
        vertical = np.stack([cx[vs], cy[vs], cy[vs] + vl - 1], axis=1)
    else:
        vertical = _EMPTY
    return Barriers(horizontal, vertical)


def pool_blocked(blocked, scale: int) -> np.ndarray:
    """Max-pool an obstacle mask by ``scale`` x ``scale`` blocks.

    A coarse cell is blocked when any fine cell of its block is; blocks on
    the right and bottom edge may be partial.

    Parameters
    ----------
    blocked : ndarray of bool, shape (H, W), or Grid
    scale : int
        Block edge in fine cells, >= 1.

    Returns
    -------
    ndarray of bool, shape (ceil(H / scale), ceil(W / scale))
    """
    b = _as_blocked(blocked)
    s = int(scale)
    if s != scale or s < 1:
        raise InputError(f"pooling scale must be an integer >= 1, got {scale!r}")
    if s == 1:
        return b.copy()
    h, w = b.shape
    hc, wc = -(-h // s), -(-w // s)
    # OR strided slices together: reading whole rows keeps memory access
    # contiguous, several times faster than reducing a 4-D reshape.
    rows = np.zeros((hc, w), dtype=bool)
    for k in range(min(s, h)):
        part = b[k::s]
        rows[: part.shape[0]] |= part
    out = np.zeros((hc, wc), dtype=bool)
    for k in range(min(s, w)):
        part = rows[:, k::s]
        out[:, : part.shape[1]] |= part
    return out


@dataclass(frozen=True, eq=False)
class PromptMap:
    """A map as the LLM sees it: scaled down, as barriers, within a segment budget.

    Build with :func:`prompt_view`. Prompt coordinates are cells of the
    pooled grid; ``to_prompt`` / ``from_prompt`` convert between them and
    fine cells.

    Attributes
    ----------
    scale : int
        Fine cells per prompt cell along each axis.
    width, height : int
        Size of the fine map in cells.
    pooled : ndarray of bool, shape (prompt_height, prompt_width), read-only
        Max-pooled obstacle mask (what the barriers describe before the budget).
    barriers : Barriers
        The segments that go into the prompt, after the budget.
    dropped : int
        How many segments the budget left out (the shortest ones).
    total_segments : int
        Segment count before the budget.
    """

    scale: int
    width: int
    height: int
    pooled: np.ndarray
    barriers: Barriers
    dropped: int
    total_segments: int

    @property
    def prompt_width(self) -> int:
        return int(self.pooled.shape[1])

    @property
    def prompt_height(self) -> int:
        return int(self.pooled.shape[0])

    @property
    def size(self) -> Tuple[int, int]:
        """``(prompt_width, prompt_height)``, the map size the prompt states."""
        return self.prompt_width, self.prompt_height

    def __repr__(self) -> str:
        return (f"PromptMap({self.width}x{self.height} -> {self.prompt_width}x{self.prompt_height}, "
                f"scale={self.scale}, {self.barriers!r}, dropped={self.dropped})")

    def to_prompt(self, x, y):
        """Prompt cell of fine cell(s) ``(x, y)``.

        Parameters
        ----------
        x, y : int or array_like of int
            Fine cells on the map.

        Returns
        -------
        (int, int) or (ndarray, ndarray)
            ``(x // scale, y // scale)``.

        Raises
        ------
        InputError
            When a cell is off the fine map.
        """
        xa, ya = np.asarray(x), np.asarray(y)
        if not (np.issubdtype(xa.dtype, np.integer) and np.issubdtype(ya.dtype, np.integer)):
            if not (np.all(np.mod(xa, 1) == 0) and np.all(np.mod(ya, 1) == 0)):
                raise InputError(f"fine cell ({x}, {y}) is not an integer cell")
        xa, ya = xa.astype(np.int64), ya.astype(np.int64)
        if np.any((xa < 0) | (xa >= self.width) | (ya < 0) | (ya >= self.height)):
            raise InputError(f"fine cell ({x}, {y}) is off the {self.width} x {self.height} map")
        px, py = xa // self.scale, ya // self.scale
        if px.ndim == 0 and py.ndim == 0:
            return int(px), int(py)
        return px, py

    def from_prompt(self, px, py):
        """Fine cell at the centre of prompt cell(s) ``(px, py)``.

        Values are rounded to the nearest prompt cell (LLMs sometimes answer
        with fractions) and clipped to the pooled grid, so any finite answer
        maps onto the map. The centre is that of the block's part inside the
        map, which matters for the partial blocks on the right and bottom edge.

        Parameters
        ----------
        px, py : float or array_like of float
            Prompt coordinates.

        Returns
        -------
        (int, int) or (ndarray, ndarray)
            Fine cell(s), always on the map.

        Raises
        ------
        InputError
            When a coordinate is not finite.
        """
        pxa, pya = np.asarray(px, dtype=float), np.asarray(py, dtype=float)
        if not (np.all(np.isfinite(pxa)) and np.all(np.isfinite(pya))):
            raise InputError(f"prompt point ({px}, {py}) is not finite")
        s = self.scale
        bx = np.clip(np.floor(pxa + 0.5), 0, self.prompt_width - 1).astype(np.int64)
        by = np.clip(np.floor(pya + 0.5), 0, self.prompt_height - 1).astype(np.int64)
        fx = (bx * s + np.minimum(bx * s + s, self.width) - 1) // 2
        fy = (by * s + np.minimum(by * s + s, self.height) - 1) // 2
        if fx.ndim == 0 and fy.ndim == 0:
            return int(fx), int(fy)
        return fx, fy

    def query(self, start, goal) -> dict:
        """The prompt query for fine ``start`` and ``goal`` cells.

        Returns
        -------
        dict
            ``{"start", "goal", "size", "horizontal", "vertical"}`` in prompt
            coordinates, plain ints, as :func:`illm_planner.guidance.prompt.build_messages`
            expects.
        """
        horizontal, vertical = self.barriers.to_lists()
        return {
            "start": list(self.to_prompt(*start)),
            "goal": list(self.to_prompt(*goal)),
            "size": [self.prompt_width, self.prompt_height],
            "horizontal": horizontal,
            "vertical": vertical,
        }


def _budget(barriers: Barriers, max_segments: Optional[int]) -> Tuple[Barriers, int]:
    total = len(barriers)
    if max_segments is None or total <= max_segments:
        return barriers, 0
    hl, vl = barriers.lengths
    lengths = np.concatenate([hl, vl])
    # Stable sort on -length: among equal lengths the canonical order
    # (horizontal by (y, x), then vertical by (x, y)) decides, so the choice
    # is deterministic.
    keep = np.zeros(total, dtype=bool)
    keep[np.argsort(-lengths, kind="stable")[:max_segments]] = True
    nh = len(hl)
    return Barriers(barriers.horizontal[keep[:nh]], barriers.vertical[keep[nh:]]), total - max_segments


def prompt_view(blocked, max_extent: int = 500, max_segments: Optional[int] = 300) -> PromptMap:
    """Scale a map down for the prompt and describe it as barrier segments.

    Parameters
    ----------
    blocked : ndarray of bool, shape (H, W), or Grid
        Obstacle mask. A :class:`~illm_planner.core.grid.Grid` memoises the
        result on itself (``Grid.cached``), keyed by the two limits.
    max_extent : int, default 500
        Largest width and height, in prompt cells, the prompt may state.
        The scale is the smallest integer ``s`` with ``ceil(W / s)`` and
        ``ceil(H / s)`` both ``<= max_extent``.
    max_segments : int or None, default 300
        Most segments the prompt may list; the longest are kept. None means
        no limit.

    Returns
    -------
    PromptMap

    Raises
    ------
    InputError
        When a limit is not a positive integer (``max_segments`` may be 0).
    MapError
        When ``blocked`` is not a non-empty 2-D boolean array.

    Notes
    -----
    Max-pooling is conservative: a gap narrower than a block disappears in
    the prompt, so the LLM may route around a passage the search can use.
    The waypoints only guide the search, which still runs on the fine grid.
    """
    if isinstance(max_extent, bool) or int(max_extent) != max_extent or max_extent < 1:
        raise InputError(f"max_extent must be an integer >= 1, got {max_extent!r}")
    if max_segments is not None and (isinstance(max_segments, bool)
                                     or int(max_segments) != max_segments or max_segments < 0):
        raise InputError(f"max_segments must be an integer >= 0 or None, got {max_segments!r}")
    max_extent = int(max_extent)
    max_segments = None if max_segments is None else int(max_segments)
    cached = getattr(blocked, "cached", None)
    if cached is not None and hasattr(blocked, "blocked"):
        return cached(("prompt_view", max_extent, max_segments),
                      lambda: _prompt_view(blocked.blocked, max_extent, max_segments))
    return _prompt_view(blocked, max_extent, max_segments)


def _prompt_view(blocked, max_extent: int, max_segments: Optional[int]) -> PromptMap:
    b = _as_blocked(blocked)
    h, w = b.shape
    scale = max(1, -(-w // max_extent), -(-h // max_extent))
    pooled = pool_blocked(b, scale)
    pooled.setflags(write=False)
    full = barriers_from_grid(pooled)
    kept, dropped = _budget(full, max_segments)
    return PromptMap(scale=scale, width=w, height=h, pooled=pooled, barriers=kept,
                     dropped=dropped, total_segments=len(full))
