"""The waypoint source ``simulated``: an LLM stand-in for reproducible studies (not an LLM).

It needs an optimal path of the query (``job.reference_path``), so only the
evaluation runs it: 5-8 points near that path, with noise, redundant points
and occasional outliers, cleaned like a real answer.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import List, Tuple

import numpy as np

from ..core.errors import InputError
from ..core.grid import Grid
from .source import Guidance, SourceJob, WaypointSource
from .waypoints import clean_waypoints

__all__ = ["SimulatedSource", "SimulatedParams", "simulated_waypoints"]

Cell = Tuple[int, int]


@dataclass(frozen=True)
class SimulatedParams:
    """Parameters of the simulated waypoint source (an LLM stand-in, not an LLM).

    Attributes
    ----------
    min_points, max_points : int
        Points per answer, start and goal included (drawn uniformly).
    noise : float
        Standard deviation of the Gaussian offset of each interior point,
        as a fraction of the map edge.
    p_redundant : float
        Probability that the answer gets one extra point right next to
        another one (a redundant waypoint).
    p_outlier : float
        Probability, per interior point, that it is replaced by a uniformly
        random cell of the map.
    """

    min_points: int = 5
    max_points: int = 8
    noise: float = 0.02
    p_redundant: float = 0.3
    p_outlier: float = 0.1

    def describe(self) -> str:
        """One line for the result files."""
        return ("simulated waypoints (not an LLM): "
                + ", ".join(f"{k}={v}" for k, v in asdict(self).items())
                + "; interior points evenly spaced along an optimal path")


def simulated_waypoints(optimal_path, shape: Tuple[int, int], rng: np.random.Generator,
                        params: SimulatedParams = SimulatedParams()) -> List[Tuple[float, float]]:
    """An LLM-like answer made from an optimal path: start, noisy points, goal.

    Parameters
    ----------
    optimal_path : array_like, shape (K, 2)
        ``[x, y]`` cells of an optimal path.
    shape : (height, width)
        Map shape (outliers are drawn over it; points are clipped to it).
    rng : numpy.random.Generator
        The only source of randomness: same generator state, same answer.
    params : SimulatedParams

    Returns
    -------
    list of (float, float)
        Start first, goal last, like an LLM's ``Generated Path``; the
        interior points may be blocked, duplicated or far off the path,
        so they go through :func:`illm_planner.guidance.waypoints.clean_waypoints`
        like a real answer.
    """
    p = np.asarray(optimal_path, dtype=float).reshape(-1, 2)
    if len(p) < 2:
        raise InputError("the optimal path needs at least two cells")
    h, w = shape
    k = int(rng.integers(params.min_points, params.max_points + 1))
    seg = np.hypot(*np.diff(p, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    sigma = params.noise * max(h, w)
    interior = []
    for i in range(1, k - 1):
        s = arc[-1] * i / (k - 1)
        j = min(int(np.searchsorted(arc, s)), len(p) - 1)
        x, y = p[j] + rng.normal(0.0, sigma, size=2)
        if rng.random() < params.p_outlier:
            x, y = rng.uniform(0, w - 1), rng.uniform(0, h - 1)
        interior.append((float(np.clip(x, 0, w - 1)), float(np.clip(y, 0, h - 1))))
    if interior and rng.random() < params.p_redundant:
        j = int(rng.integers(len(interior)))
        x, y = interior[j]
        dx, dy = rng.integers(-2, 3, size=2)
        interior.insert(j + 1, (float(np.clip(x + dx, 0, w - 1)), float(np.clip(y + dy, 0, h - 1))))
    return [tuple(map(float, p[0]))] + interior + [tuple(map(float, p[-1]))]


class SimulatedSource(WaypointSource):
    """``simulated``: :func:`simulated_waypoints` around ``job.reference_path``, seeded by ``job.seed``.

    Reads ``settings.simulated`` (:class:`SimulatedParams`); every valid
    point guides (the evaluation selects from them itself).
    """

    name = "simulated"
    needs_reference = True
    label = "simulated waypoints (not an LLM)"

    def describe(self) -> str:
        return self.settings.simulated.describe()

    def propose(self, grid: Grid, start: Cell, goal: Cell, job: SourceJob) -> Guidance:
        if job.reference_path is None:
            raise InputError("the simulated source needs an optimal path of the query (job.reference_path)")
        rng = np.random.default_rng(list(job.seed))
        points = simulated_waypoints(job.reference_path, grid.shape, rng, self.settings.simulated)
        report = clean_waypoints(points, grid, start, goal, snap_radius=3)
        dropped = {k: int(v) for k, v in report.dropped.items() if v}
        return Guidance(self.name, raw=[tuple(p) for p in points], valid=list(report.valid),
                        selected=list(report.valid), dropped=dropped, search=dict(guidance="paper"))
