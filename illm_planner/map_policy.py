"""How map values become obstacles and costs: the map-policy fields of the config, ROS-free.

The node applies it to every map from the topic (distances in metres, one
cell = the map's resolution), the CLI to every map file (distances in
cells, one cell = 1): both call :meth:`MapPolicy.grid_kwargs` for the
loader or converter and :meth:`MapPolicy.finish` on the grid it returns, or
:meth:`MapPolicy.apply` to re-apply a changed policy to a grid they have.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .config import MAP_POLICY_FIELDS, PlannerConfig
from .core.errors import InputError
from .core.grid import Grid

__all__ = ["MapPolicy", "MAX_INFLATION_CELLS", "inflation_cells"]

#: Most inflation cells a map may need (robot_radius's 5 m bound at 5 mm per
#: cell). Past 16 cells inflation is a distance transform, linear in the map
#: whatever the radius; the cap keeps a degenerate resolution (1e-300 m)
#: from turning a radius into an astronomic cell count.
MAX_INFLATION_CELLS = 1000


def inflation_cells(robot_radius: float, resolution: float) -> int:
    """Obstacle inflation in cells for a robot radius in metres (rounded up).

    Raises
    ------
    InputError
        More than :data:`MAX_INFLATION_CELLS` cells at this resolution.
    """
    if robot_radius <= 0:
        return 0
    # The epsilon keeps 0.10 m / 0.05 m at 2 cells despite float rounding.
    cells = robot_radius / resolution - 1e-9
    if not cells <= MAX_INFLATION_CELLS:  # also refuses inf / nan from a tiny resolution
        raise InputError(f"robot_radius {robot_radius:g} m is {cells:.3g} cells at {resolution:g} m per cell; "
                         f"inflation is limited to {MAX_INFLATION_CELLS} cells")
    return int(math.ceil(cells))


@dataclass(frozen=True)
class MapPolicy:
    """Obstacles, hard and soft inflation and costs of a map (the config fields that say how).

    Distances are in one unit, the one ``cell_size`` is given in: metres in
    the node (``cell_size`` = the map's resolution), cells in the CLI
    (``cell_size`` = 1).

    Attributes
    ----------
    occupied_threshold : int
        Known values ``>=`` this are obstacles.
    allow_unknown : bool
        Unknown (-1) cells are free.
    robot_radius : float
        Hard inflation radius (rounded up to cells).
    inflation_radius : float
        Soft inflation (Nav2 inflation layer) out to this distance; 0: off.
    cost_scaling_factor : float
        Decay of the soft inflation cost per unit of distance.
    cost_weight : float
        The search's cost weight: above 0 the grid's costs are computed with the map, not in its first plan.
    """

    occupied_threshold: int = 65
    allow_unknown: bool = False
    robot_radius: float = 0.0
    inflation_radius: float = 0.0
    cost_scaling_factor: float = 3.0
    cost_weight: float = 0.0

    @classmethod
    def from_config(cls, config: PlannerConfig) -> "MapPolicy":
        """The policy of ``config`` (its fields marked ``map_policy``)."""
        return cls(**{name: getattr(config, name) for name in MAP_POLICY_FIELDS})

    def same_grid(self, other: "MapPolicy") -> bool:
        """Whether ``other`` builds the same grid (``cost_weight`` only weighs its costs in the search)."""
        return dataclasses.replace(self, cost_weight=other.cost_weight) == other

    def grid_kwargs(self, cell_size: float) -> dict:
        """Keyword arguments of :class:`~illm_planner.core.grid.Grid` and the map loaders.

        Raises
        ------
        InputError
            The hard inflation is more than :data:`MAX_INFLATION_CELLS` cells.
        """
        radius = inflation_cells(self.robot_radius, cell_size) if math.isfinite(cell_size) and cell_size > 0 else 0
        return dict(occupied_threshold=self.occupied_threshold, allow_unknown=self.allow_unknown,
                    inflation_radius=radius)

    def finish(self, grid: Grid, cell_size: float) -> Grid:
        """``grid`` with the soft inflation layer, its costs and clearance computed now (once per map)."""
        if self.inflation_radius > 0:
            grid = grid.with_costs(self.inflation_radius / cell_size, self.cost_scaling_factor * cell_size)
        # Computed here, with the map, not in the first plan.
        if self.cost_weight > 0:
            grid.costs  # noqa: B018
        grid.clearance  # noqa: B018 - for the plan's clearance figures
        return grid

    def apply(self, grid: Grid, cell_size: float) -> Grid:
        """The map of ``grid`` (its values and frame) under this policy."""
        return self.finish(Grid(grid.values, frame=grid.frame, **self.grid_kwargs(cell_size)), cell_size)

