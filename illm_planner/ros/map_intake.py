"""Maps from the topic: refused by size before conversion, converted under the map policy, counted.

No lock is held while a map converts: the node makes the new map current
only if the policy it was converted under is still the one in use.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional

from nav_msgs.msg import OccupancyGrid
from std_msgs.msg import Header

from msg_adapters import grid_from_occupancy_grid

from ..config import ConfigError
from ..core.errors import InputError, MapError
from ..core.grid import Grid
from ..guidance.route_guard import free_components
from ..map_policy import MapPolicy

__all__ = ["MapState", "convert_map", "reapply_policy", "with_components", "MapCounts"]


@dataclass(frozen=True)
class MapState:
    """The current map: swapped as one reference, never mutated.

    Attributes
    ----------
    grid : Grid
        Built with the config's map policy.
    header : std_msgs.msg.Header
        Header of the message it came from.
    generation : int
        1 for the first accepted map, +1 for every later one.
    remake : callable, optional
        ``remake(policy) -> Grid``: the grid made again from the message under
        another policy, for a message whose values mean something else than
        occupancy (a Nav2 costmap); None: :func:`reapply_policy` to the grid.
    """

    grid: Grid
    header: Header
    generation: int
    remake: Optional[Callable[[MapPolicy], Grid]] = None

    def under(self, old: MapPolicy, new: MapPolicy) -> "MapState":
        """This map (made under ``old``) under ``new``: the same message, header and generation.

        Raises
        ------
        ConfigError
            The map cannot take the new policy.
        """
        if self.remake is None or old.same_grid(new):
            return dataclasses.replace(self, grid=reapply_policy(self.grid, old, new))
        try:
            return dataclasses.replace(self, grid=self.remake(new))
        except InputError as exc:
            raise ConfigError(f"current map cannot use it: {exc}") from exc


def check_map_size(width: int, height: int, values: int, max_cells: int) -> None:
    """Raise MapError, before any conversion, for a map of more than ``max_cells`` cells (or values)."""
    if max(width * height, values) > max_cells:
        raise MapError(f"{width} x {height} cells ({values} values) is more than max_map_cells = {max_cells}; "
                       "raise max_map_cells to accept it")


def convert_map(msg: OccupancyGrid, policy: MapPolicy, max_cells: int) -> Grid:
    """The grid of ``msg`` under ``policy`` (metres: one cell is the map's resolution).

    Raises
    ------
    MapError
        At once, before any conversion, for more than ``max_cells`` cells (or
        values); else whatever the message or the policy cannot do.
    """
    check_map_size(int(msg.info.width), int(msg.info.height), len(msg.data), max_cells)
    grid = grid_from_occupancy_grid(msg, **policy.grid_kwargs(float(msg.info.resolution)))
    return with_components(policy.finish(grid, grid.frame.resolution))


def with_components(grid: Grid) -> Grid:
    """``grid`` with its free-space components labelled now, with the map, not in its first plan.

    Every plan compares the start's and the goal's (an unreachable goal is
    answered at once, see :func:`~illm_planner.guidance.route_guard.unreachable`).
    """
    free_components(grid)
    return grid


def reapply_policy(grid: Grid, old: MapPolicy, new: MapPolicy) -> Grid:
    """``grid`` (made under ``old``) under ``new``; the same grid when only the search's cost weight changed.

    Raises
    ------
    ConfigError
        The map cannot take the new policy (e.g. its inflation is too many cells).
    """
    if old.same_grid(new):
        if new.cost_weight > 0:
            grid.costs  # noqa: B018 - computed now, not in the next plan
        return grid
    try:
        return with_components(new.apply(grid, grid.frame.resolution))
    except InputError as exc:
        raise ConfigError(f"current map cannot use it: {exc}") from exc


class MapCounts:
    """Map messages handled and refused, and a wait for a number of them (tests, demo)."""

    def __init__(self):
        self._cond = threading.Condition()
        self.seen = 0
        self.rejected = 0

    def handled(self, rejected: bool) -> None:
        """One more message handled."""
        with self._cond:
            self.seen += 1
            self.rejected += bool(rejected)
            self._cond.notify_all()

    def wait(self, count: int, timeout: float) -> bool:
        """Wait until ``count`` messages were handled."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.seen < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True
