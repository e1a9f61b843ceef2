"""The immutable occupancy grid every other module plans on.

Conventions (the same as ``nav_msgs/OccupancyGrid``):

* ``values`` is an ``int8`` array of shape ``(height, width)``, row-major,
  row 0 first; ``-1`` is unknown, ``0..100`` the occupancy probability.
* A cell is addressed as ``(x, y)`` with ``x`` the column and ``y`` the row.
* World coordinates of a cell are those of its centre:
  ``origin + R(yaw) @ ((x + 0.5) * res, (y + 0.5) * res)``.

A grid is never changed after construction: its arrays are read-only, so
one ``Grid`` can be shared by threads and swapped as one reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple

import numpy as np

from .checks import is_finite_real
from .errors import MapError, OutOfBoundsError, short_repr

__all__ = ["Frame", "Grid", "inflate", "MAX_ORIGIN_M", "INFLATED_COST", "LETHAL_COST"]

UNKNOWN = -1
#: Largest map origin coordinate accepted, in metres (Earth-scale UTM
#: coordinates are below 1e7; a double still resolves 1e-7 m at 1e9).
MAX_ORIGIN_M = 1e9
#: Cost of an obstacle cell in :attr:`Grid.costs` (Nav2's LETHAL_OBSTACLE on the 0..100 scale).
LETHAL_COST = 100
#: Largest inflation radius (cells) :func:`inflate` stamps disk by disk; beyond it, a distance transform.
STAMP_MAX_RADIUS = 16
#: Largest soft-inflation cost (Nav2's INSCRIBED_INFLATED_OBSTACLE - 1 on the 0..100 scale).
INFLATED_COST = 98


@dataclass(frozen=True)
class Frame:
    """Where the grid sits in the world.

    Parameters
    ----------
    resolution : float
        Edge length of one cell in metres (> 0).
    origin_x, origin_y : float
        World position of the outer corner of cell (0, 0).
    origin_yaw : float
        Rotation of the grid about the origin, radians.
    frame_id : str
        TF frame the world coordinates are expressed in.
    """

    resolution: float = 1.0
    origin_x: float = 0.0
    origin_y: float = 0.0
    origin_yaw: float = 0.0
    frame_id: str = "map"

    def __post_init__(self):
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise MapError(f"resolution must be finite and > 0, got {self.resolution!r}")
        for name in ("origin_x", "origin_y", "origin_yaw"):
            if not math.isfinite(getattr(self, name)):
                raise MapError(f"{name} must be finite, got {getattr(self, name)!r}")
        for name in ("origin_x", "origin_y"):
            v = getattr(self, name)
            if abs(v) > MAX_ORIGIN_M:
                raise MapError(f"{name} {v!r} m is beyond +-{MAX_ORIGIN_M:g} m: no map lies there, and "
                               "cell <-> world conversions would lose all precision or overflow")


def inflate(blocked: np.ndarray, radius: int) -> np.ndarray:
    """Dilate a boolean obstacle mask by a disk of ``radius`` cells.

    A cell becomes blocked when an obstacle cell lies within Euclidean
    distance ``radius`` (in cells, centre to centre). A small disk is
    stamped by the obstacle cells on a boundary (compiled), which costs the
    obstacles' outline times the disk's area; from :data:`STAMP_MAX_RADIUS`
    cells on, an exact distance transform, linear in the map's area whatever
    the radius, is cheaper (4000 x 4000 line map: 62 ms stamped vs 365 ms at
    3 cells, 1.7 s vs 0.36 s at 50, 24 s vs 0.25 s at 200).
    """
    if radius < 0:
        raise ValueError(f"inflation radius must be >= 0, got {radius}")
    if radius == 0 or not blocked.any():
        return blocked.copy()
    from .kernels import squared_distance, stamp_disk
    obstacles = np.ascontiguousarray(blocked, dtype=bool)
    if radius > STAMP_MAX_RADIUS:
        return squared_distance(obstacles) <= int(radius) ** 2
    out = np.zeros_like(blocked, dtype=bool)
    stamp_disk(obstacles, int(radius), out)
    return out


#: Cache entries that depend on the soft inflation layer (:meth:`Grid.with_costs` drops them), and the
#: first element of the tuple keys that do (the landmark distances of :mod:`.landmarks`).
_COST_CACHE_KEYS = ("costs", "costs_flat", "has_costs")
_COST_CACHE_KINDS = ("landmarks",)


def _depends_on_costs(key) -> bool:
    return key in _COST_CACHE_KEYS or (isinstance(key, tuple) and bool(key) and key[0] in _COST_CACHE_KINDS)


def _check_cost_layer(cost_radius, cost_scaling) -> None:
    for name, v in (("cost_radius", cost_radius), ("cost_scaling", cost_scaling)):
        if not is_finite_real(v) or v < 0:
            raise MapError(f"{name} must be a finite number >= 0, got {v!r}")


class Grid:
    """An immutable occupancy grid with the policy that turns values into obstacles.

    Parameters
    ----------
    values : array_like of int8, shape (height, width)
        Occupancy as in ``nav_msgs/OccupancyGrid``: -1 unknown, 0..100.
    occupied_threshold : int, default 65
        A known value ``>= occupied_threshold`` is an obstacle.
    allow_unknown : bool, default False
        When False, unknown cells are obstacles; when True they are free.
    inflation_radius : int, default 0
        Obstacles are grown by a disk of this many cells (robot radius).
    frame : Frame, optional
        Resolution, origin and frame id for world <-> cell conversion.
    cost_radius : float, default 0.0
        Soft inflation (Nav2's inflation layer), in cells: a free cell within
        this distance of an obstacle gets the traversal cost
        ``98 * exp(-cost_scaling * (d - inflation_radius))``. 0: off.
    cost_scaling : float, default 0.0
        Decay rate of the soft inflation cost, per cell.

    Attributes
    ----------
    values : ndarray of int8, read-only
        The occupancy values as given (unknown stays -1).
    blocked : ndarray of bool, read-only
        True where the planner may not go (threshold, unknown policy, inflation).
    """

    __slots__ = ("values", "blocked", "occupied_threshold", "allow_unknown",
                 "inflation_radius", "frame", "_cache", "__weakref__",
                 "cost_radius", "cost_scaling", "_obstacles")

    def __init__(self, values, *, occupied_threshold: int = 65, allow_unknown: bool = False,
                 inflation_radius: int = 0, frame: Frame | None = None,
                 cost_radius: float = 0.0, cost_scaling: float = 0.0):
        arr = np.asarray(values)
        if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
            raise MapError(f"grid values must be a non-empty 2-D array, got shape {arr.shape}")
        if arr.dtype != np.int8:
            if arr.dtype == np.bool_:
                arr = np.where(arr, 100, 0).astype(np.int8)
            else:
                if arr.size and (arr.min() < -1 or arr.max() > 100):
                    raise MapError("grid values must lie in -1..100 "
                                   f"(got {int(arr.min())}..{int(arr.max())})")
                arr = arr.astype(np.int8)
        elif arr.size and (arr.min() < -1 or arr.max() > 100):
            raise MapError("grid values must lie in -1..100 "
                           f"(got {int(arr.min())}..{int(arr.max())})")
        if not 1 <= int(occupied_threshold) <= 100:
            raise MapError(f"occupied_threshold must be in 1..100, got {occupied_threshold}")
        if int(inflation_radius) < 0:
            raise MapError(f"inflation_radius must be >= 0 cells, got {inflation_radius}")
        _check_cost_layer(cost_radius, cost_scaling)
        values = np.ascontiguousarray(arr)
        values.setflags(write=False)
        unknown = values == UNKNOWN
        blocked = values >= int(occupied_threshold)
        if not allow_unknown:
            blocked |= unknown
        obstacles = blocked
        blocked = inflate(blocked, int(inflation_radius))
        blocked.setflags(write=False)
        self._obstacles = obstacles
        self.cost_radius = float(cost_radius)
        self.cost_scaling = float(cost_scaling)
        self.values = values
        self.blocked = blocked
        self.occupied_threshold = int(occupied_threshold)
        self.allow_unknown = bool(allow_unknown)
        self.inflation_radius = int(inflation_radius)
        self.frame = frame if frame is not None else Frame()
        self._cache = {}

    # -- construction helpers -------------------------------------------------
    @classmethod
    def from_blocked(cls, blocked, frame: Frame | None = None) -> "Grid":
        """A grid whose obstacles are exactly the True cells of ``blocked``."""
        b = np.asarray(blocked, dtype=bool)
        return cls(np.where(b, 100, 0).astype(np.int8), frame=frame)

    def with_costs(self, cost_radius: float, cost_scaling: float) -> "Grid":
        """The same map and obstacle policy with another soft inflation layer (see ``cost_radius``).

        The obstacles, their inflation and every structure derived from them
        alone are shared, not built again: only the costs are new.
        """
        _check_cost_layer(cost_radius, cost_scaling)
        g = object.__new__(Grid)
        for name in ("values", "blocked", "occupied_threshold", "allow_unknown", "inflation_radius", "frame",
                     "_obstacles"):
            setattr(g, name, getattr(self, name))
        g.cost_radius = float(cost_radius)
        g.cost_scaling = float(cost_scaling)
        g._cache = {k: v for k, v in self._cache.items() if not _depends_on_costs(k)}
        return g

    # -- shape ----------------------------------------------------------------
    @property
    def width(self) -> int:
        return self.values.shape[1]

    @property
    def height(self) -> int:
        return self.values.shape[0]

    @property
    def shape(self) -> Tuple[int, int]:
        """``(height, width)``, numpy order."""
        return self.values.shape

    @property
    def unknown(self) -> np.ndarray:
        """Boolean mask of the cells whose value is -1."""
        return self.values == UNKNOWN

    def __repr__(self) -> str:
        return (f"Grid({self.width}x{self.height}, blocked={int(self.blocked.sum())}, "
                f"res={self.frame.resolution}, frame={short_repr(self.frame.frame_id)})")

    # -- cell queries ---------------------------------------------------------
    def in_bounds(self, x: int, y: int) -> bool:
        return 0 <= x < self.width and 0 <= y < self.height

    def check_cell(self, x: int, y: int, what: str = "cell") -> Tuple[int, int]:
        """Return ``(x, y)`` as ints or raise :class:`OutOfBoundsError` naming ``what``."""
        try:
            xi, yi = int(x), int(y)
        except (TypeError, ValueError, OverflowError):
            raise OutOfBoundsError(f"{what} ({x}, {y}) is not an integer cell") from None
        if xi != x or yi != y:
            raise OutOfBoundsError(f"{what} ({x}, {y}) is not an integer cell")
        if not self.in_bounds(xi, yi):
            raise OutOfBoundsError(
                f"{what} ({xi}, {yi}) is off the map (width {self.width}, height {self.height})")
        return xi, yi

    def is_free(self, x: int, y: int) -> bool:
        """True when ``(x, y)`` is on the map and not blocked."""
        return self.in_bounds(x, y) and not self.blocked[y, x]

    def describe_cell(self, x: int, y: int) -> str:
        """Why a cell is blocked, in words (for error messages)."""
        v = int(self.values[y, x])
        if v == UNKNOWN and not self.allow_unknown:
            return "unknown (allow_unknown is off)"
        if v != UNKNOWN and v >= self.occupied_threshold:
            return f"occupied (value {v} >= threshold {self.occupied_threshold})"
        if self.blocked[y, x]:
            return f"within the inflation radius ({self.inflation_radius} cells) of an obstacle"
        return "free"

    # -- world <-> cell -------------------------------------------------------
    def cell_to_world(self, x, y):
        """World coordinates of cell centres; works on scalars and arrays."""
        f = self.frame
        cx = (np.asarray(x, dtype=float) + 0.5) * f.resolution
        cy = (np.asarray(y, dtype=float) + 0.5) * f.resolution
        c, s = math.cos(f.origin_yaw), math.sin(f.origin_yaw)
        wx = f.origin_x + c * cx - s * cy
        wy = f.origin_y + s * cx + c * cy
        if np.ndim(wx) == 0:
            return float(wx), float(wy)
        return wx, wy

    def world_to_cell(self, wx: float, wy: float, what: str = "point") -> Tuple[int, int]:
        """The cell containing a world point; :class:`OutOfBoundsError` off the map."""
        if not (math.isfinite(wx) and math.isfinite(wy)):
            raise OutOfBoundsError(f"{what} ({wx}, {wy}) is not a finite position")
        f = self.frame
        dx, dy = wx - f.origin_x, wy - f.origin_y
        c, s = math.cos(f.origin_yaw), math.sin(f.origin_yaw)
        gx = (c * dx + s * dy) / f.resolution
        gy = (-s * dx + c * dy) / f.resolution
        if not (math.isfinite(gx) and math.isfinite(gy)):
            # A point so far away its cell index overflows: off the map, not an error of ours.
            raise OutOfBoundsError(f"{what} ({wx:.6g}, {wy:.6g}) in frame {short_repr(f.frame_id)} is off "
                                   "the map: too far from its origin")
        x, y = math.floor(gx), math.floor(gy)
        if not self.in_bounds(x, y):
            raise OutOfBoundsError(
                f"{what} ({wx:.3f}, {wy:.3f}) in frame {short_repr(f.frame_id)} is off the map: cell ({x}, {y}) "
                f"outside {self.width} x {self.height}")
        return int(x), int(y)

    # -- derived arrays, computed once per grid -------------------------------
    def cached(self, key, build):
        """Memoise a derived structure (summed-area table, pooled grid, ...) on this grid.

        Racing threads may both build it; they build the same value, and the
        last assignment wins, so no lock is needed.
        """
        try:
            return self._cache[key]
        except KeyError:
            value = build()
            self._cache[key] = value
            return value

    @property
    def blocked_flat(self) -> np.ndarray:
        """``uint8`` 1 = blocked, flat row-major: what the line-of-sight kernels read."""
        def build():
            a = np.ascontiguousarray(self.blocked.ravel().astype(np.uint8))
            a.setflags(write=False)
            return a
        return self.cached("blocked_flat", build)

    @property
    def costs(self) -> np.ndarray:
        """Traversal cost of every cell, ``uint8`` (height, width), read-only; computed once per grid.

        A free cell costs the larger of its map value (when that is
        ``1..occupied_threshold - 1``: a costmap's cost) and its soft
        inflation cost (see ``cost_radius``); 0 is free of cost. Blocked
        cells hold :data:`LETHAL_COST` (the search never enters them).
        """
        def build():
            from .kernels import inflation_costs, merge_costs
            soft = np.zeros((0, 0), dtype=np.uint8)
            if self.cost_radius > 0:
                soft = inflation_costs(np.ascontiguousarray(self._obstacles), float(self.inflation_radius),
                                       self.cost_radius, self.cost_scaling, float(INFLATED_COST))
            c = merge_costs(self.values, self.occupied_threshold, self.blocked, soft, LETHAL_COST)
            c.setflags(write=False)
            return c
        return self.cached("costs", build)

    @property
    def costs_flat(self) -> np.ndarray:
        """:attr:`costs` flat row-major: what the weighted search reads."""
        return self.cached("costs_flat", lambda: self.costs.reshape(-1))

    @property
    def has_costs(self) -> bool:
        """True when some free cell has a traversal cost above 0."""
        return self.cached("has_costs", lambda: bool((self.costs[~self.blocked] > 0).any()))

    @property
    def clearance(self) -> np.ndarray:
        """Distance in cells (centre to centre) from every cell to the nearest blocked cell, float32.

        ``inf`` everywhere on a map without a blocked cell; computed once per grid.
        """
        def build():
            from .kernels import EDT_NONE, squared_distance
            d2 = squared_distance(np.ascontiguousarray(self.blocked))
            d = np.sqrt(d2.astype(np.float32))
            d[d2 == EDT_NONE] = np.inf
            d.setflags(write=False)
            return d
        return self.cached("clearance", build)

    @property
    def passable_flat(self) -> np.ndarray:
        """``uint8`` 1 = free, 0 = blocked, flat row-major: what the search kernels read."""
        def build():
            a = np.ascontiguousarray((~self.blocked).ravel().astype(np.uint8))
            a.setflags(write=False)
            return a
        return self.cached("passable_flat", build)
