"""Compiled hot loops of the search, over flat arrays only (numba).

Every kernel is compiled by numba with an on-disk cache (:mod:`.jit`); the
entry points release the GIL (``nogil``): they touch only arrays their
caller owns, so the node's concurrent requests search in parallel. The
public wrappers are :mod:`illm_planner.core.search`,
:mod:`illm_planner.core.smoothing` and :mod:`illm_planner.core.grid`.

=================  ===============================================================
:mod:`.common`      status codes, resumable state, moves, heuristics, the cost
                    model (:func:`.common.step_factor`) and the cost hooks
:mod:`.heaps`       the 4-ary heap, the radix heap and the bucket ring
:mod:`.tiles`       the guided search's tiled node storage, path tracing
:mod:`.astar`       the guided / tiled A* loop and the plain radix A* loop
:mod:`.jps`         jump point search
:mod:`.segments`    supercover test, string pulling, segment and path costs
:mod:`.distance`    exact distance transform, inflation costs, robot-radius disks
:mod:`.rings`       nearest cell of a value, ring by ring (goal tolerance)
:mod:`.landmarks`   landmark distances on the lower-bound graph (the weighted
                    search's heuristic, :mod:`illm_planner.core.landmarks`)
=================  ===============================================================
"""

from .astar import astar_radix_run, astar_run, path_cost
from .common import (
    COST_SCALE,
    DIAG_STEP,
    EXHAUSTED,
    FOUND,
    HEAP_FULL,
    LIMIT,
    PAUSED,
    SQRT2,
    ST_EXP,
    ST_FOUND,
    ST_FREE,
    ST_GEN,
    ST_HEAP,
    ST_LAST,
    ST_LEN,
    ST_NEAR,
    ST_PEAK,
    ST_REACHED,
    ST_TILES,
    ST_TOUCHED,
    ST_USED,
    ST_WP,
    TILES_FULL,
    _h,
    _h2,
    _val,
    per_unit,
    step_factor,
)
from .distance import EDT_NONE, inflation_costs, merge_costs, squared_distance, stamp_disk
from .heaps import GEN_MASK, KEY_SCALE, NBUCKETS, RING, _pack, ring_shift
from .jps import jps_run, trace_jump_path
from .rings import NR_BEST, NR_D2, NR_LEN, NR_RING, NR_SEEN, nearest_ring
from .segments import polyline_cost, segment_cost, step_cost_sum, string_pull, supercover_free
from .tiles import TILE_BITS, TILE_CELLS, TILE_MASK, TILES_PER_EXPANSION, seed_start, trace_path

__all__ = [
    "COST_SCALE", "DIAG_STEP", "EDT_NONE", "EXHAUSTED", "FOUND", "GEN_MASK", "HEAP_FULL", "KEY_SCALE",
    "LIMIT", "NBUCKETS", "NR_BEST", "NR_D2", "NR_LEN", "NR_RING", "NR_SEEN", "PAUSED", "RING", "SQRT2",
    "ST_EXP", "ST_FOUND", "ST_FREE", "ST_GEN", "ST_HEAP", "ST_LAST", "ST_LEN", "ST_NEAR", "ST_PEAK", "ST_REACHED",
    "ST_TILES", "ST_TOUCHED", "ST_USED", "ST_WP", "TILES_FULL", "TILES_PER_EXPANSION", "TILE_BITS",
    "TILE_CELLS", "TILE_MASK", "_h", "_h2", "_pack", "_val", "astar_radix_run", "astar_run",
    "inflation_costs", "jps_run", "merge_costs", "nearest_ring", "path_cost", "per_unit",
    "polyline_cost", "ring_shift", "seed_start", "segment_cost", "squared_distance", "stamp_disk", "step_cost_sum",
    "step_factor", "string_pull", "supercover_free", "trace_jump_path", "trace_path",
]
