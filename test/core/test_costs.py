"""Costs in the search, the soft inflation layer, and taut (any-angle) paths.

Ground truth: the weighted plain-Python Dijkstra of
:func:`illm_planner.evaluation.baseline.dijkstra_reference`, brute-force
distances, and an independent segment / closed-square intersection test.
"""

import math

import numpy as np
import pytest
from path_checks import assert_grid_path, assert_polyline_free, start_queues_at

from illm_planner.core import kernels as K
from illm_planner.core.errors import InputError, MapError
from illm_planner.core.grid import INFLATED_COST, LETHAL_COST, Grid
from illm_planner.core.search import plan_path
from illm_planner.core.smoothing import clearance_stats, corners, polyline_cost, polyline_length, resample, taut_path
from illm_planner.evaluation.baseline import dijkstra_reference
from illm_planner.evaluation.generate import corridor_problem, make_problem

# -- helpers ------------------------------------------------------------------

def costed_grid(rng, h, w, density=0.2, cost_radius=None):
    v = np.where(rng.random((h, w)) < density, 100, 0).astype(np.int8)
    v = np.where(v == 0, rng.integers(0, 64, (h, w)), v).astype(np.int8)
    radius = float(rng.integers(0, 6)) if cost_radius is None else cost_radius
    return Grid(v, cost_radius=radius, cost_scaling=0.5, inflation_radius=int(rng.integers(0, 2)))


def random_query(rng, grid):
    free = np.argwhere(~grid.blocked)
    if len(free) < 2:
        return None
    a, b = rng.choice(len(free), 2, replace=False)
    return tuple(int(v) for v in free[a][::-1]), tuple(int(v) for v in free[b][::-1])


def reference_step_cost(path, costs, cost_weight):
    total = 0.0
    for (ax, ay), (bx, by) in zip(path[:-1], path[1:]):
        total += math.hypot(int(bx - ax), int(by - ay)) * (1 + cost_weight / 100 * int(costs[by, bx]))
    return total


# -- weighted optimality --------------------------------------------------------

@pytest.mark.parametrize("connectivity", [8, 4])
def test_plain_search_with_costs_is_optimal_for_the_weighted_cost(connectivity):
    rng = np.random.default_rng(10 + connectivity)
    checked = 0
    for _ in range(60):
        g = costed_grid(rng, *rng.integers(5, 35, 2))
        q = random_query(rng, g)
        if q is None:
            continue
        s, e = q
        cw = float(rng.choice([0.5, 2.0, 10.0]))
        ref = dijkstra_reference(g.blocked, s, connectivity, g.costs, cw)[e[1], e[0]]
        if not math.isfinite(ref):
            continue
        r = plan_path(g, s, e, connectivity=connectivity, cost_weight=cw)
        assert_grid_path(g.blocked, r.path, connectivity)
        assert abs(r.cost - ref) <= 1e-9 * max(1.0, ref), (r.cost, ref)
        assert r.cost == pytest.approx(reference_step_cost(r.path, g.costs, cw), rel=1e-12)
        checked += 1
    assert checked >= 20


@pytest.mark.parametrize("case", ["dense costs, cost_weight 0.01", "dense costs, cost_weight 100",
                                  "no costs, cost_weight 1e4"])
def test_weighted_queue_growth_keeps_the_search_exact(monkeypatch, case):
    # White-box: the weighted search's bucket ring and its near heap start at 16 entries, so
    # the kernel hands back HEAP_FULL and resumes in a grown queue many times over. On a map
    # without costs at cost_weight 1e4 every f of the front falls in one bucket: the near heap
    # outgrows the pool (a growth that dropped the near heap, or no check of its room, failed
    # only here: the other weighted tests never fill the first queue).
    start_queues_at(monkeypatch, 16)
    rng = np.random.default_rng(33)
    if case.startswith("no costs"):
        g, cw = Grid(np.zeros((130, 130), np.int8)).with_costs(4.0, 0.5), 1e4
        queries = [((0, 0), (129, 129)), ((0, 64), (129, 70))]
    else:
        g, cw = costed_grid(rng, 70, 70, density=0.1), float(case.split()[-1])
        queries = [q for q in (random_query(rng, g) for _ in range(6)) if q is not None]
    checked = 0
    for connectivity in (8, 4):
        for s, e in queries:
            ref = dijkstra_reference(g.blocked, s, connectivity, g.costs, cw)[e[1], e[0]]
            if not math.isfinite(ref):
                continue
            for landmarks in (True, False):
                r = plan_path(g, s, e, connectivity=connectivity, cost_weight=cw, landmarks=landmarks)
                assert_grid_path(g.blocked, r.path, connectivity)
                assert abs(r.cost - ref) <= 1e-9 * max(1.0, ref), (case, s, e, r.cost, ref)
                checked += r.peak_open > 16
    assert checked >= 4


def test_weighted_search_on_a_paper_map_matches_the_reference():
    prob = make_problem("lines", 120, 3)
    g = prob.to_grid().with_costs(8.0, 0.4)
    ref = dijkstra_reference(g.blocked, prob.start, 8, g.costs, 2.0)[prob.goal[1], prob.goal[0]]
    r = plan_path(g, prob.start, prob.goal, cost_weight=2.0)
    assert abs(r.cost - ref) <= 1e-9 * ref
    # Without the weight the same map plans its shortest path, which costs more.
    binary = plan_path(g, prob.start, prob.goal)
    assert binary.cost == binary.length
    assert reference_step_cost(binary.path, g.costs, 2.0) >= r.cost - 1e-9
    assert binary.length <= r.length + 1e-9


@pytest.mark.parametrize("guidance", ["paper", "chain"])
def test_guided_search_with_costs_uses_the_same_step_costs(guidance):
    rng = np.random.default_rng(7)
    for _ in range(25):
        g = costed_grid(rng, 30, 30, density=0.1)
        q = random_query(rng, g)
        if q is None:
            continue
        s, e = q
        ref = dijkstra_reference(g.blocked, s, 8, g.costs, 3.0)
        if not math.isfinite(ref[e[1], e[0]]):
            continue
        free = np.argwhere(~g.blocked & np.isfinite(ref))
        wps = [tuple(int(v) for v in free[i][::-1]) for i in rng.choice(len(free), 2)]
        r = plan_path(g, s, e, waypoints=wps, guidance=guidance, cost_weight=3.0,
                      weight=1.1 if guidance == "chain" else 1.0)
        assert_grid_path(g.blocked, r.path, 8)
        assert r.cost == pytest.approx(reference_step_cost(r.path, g.costs, 3.0), rel=1e-12)
        assert r.cost >= ref[e[1], e[0]] - 1e-9


def test_cost_weight_zero_is_the_binary_search_exactly():
    rng = np.random.default_rng(3)
    for _ in range(20):
        g = costed_grid(rng, 40, 40, cost_radius=4.0)
        binary = Grid(g.values, inflation_radius=g.inflation_radius)
        q = random_query(rng, g)
        if q is None:
            continue
        s, e = q
        for kw in ({}, {"waypoints": [e], "guidance": "paper"}):
            try:
                a = plan_path(g, s, e, cost_weight=0.0, **kw)
            except Exception as exc:  # noqa: BLE001 - the same failure on both
                with pytest.raises(type(exc)):
                    plan_path(binary, s, e, **kw)
                continue
            b = plan_path(binary, s, e, **kw)
            assert np.array_equal(a.path, b.path)
            assert a.length == b.length == a.cost
            assert a.expansions == b.expansions


def test_cost_weight_is_validated():
    g = Grid.from_blocked(np.zeros((4, 4), bool))
    for bad in (-1.0, float("nan"), float("inf"), True, "2"):
        with pytest.raises(InputError):
            plan_path(g, (0, 0), (3, 3), cost_weight=bad)
    with pytest.raises(InputError, match="jump point"):
        plan_path(g, (0, 0), (3, 3), cost_weight=1.0, algorithm="jps")


# -- distance transform and inflation layer ---------------------------------------

def brute_d2(obstacle):
    ys, xs = np.nonzero(obstacle)
    h, w = obstacle.shape
    yy, xx = np.mgrid[0:h, 0:w]
    return ((yy[..., None] - ys) ** 2 + (xx[..., None] - xs) ** 2).min(-1)


def test_squared_distance_is_exact():
    rng = np.random.default_rng(0)
    for _ in range(60):
        h, w = rng.integers(1, 30, 2)
        ob = rng.random((h, w)) < rng.random() * 0.2
        d2 = K.squared_distance(ob)
        if not ob.any():
            assert (d2 == K.EDT_NONE).all()
        else:
            assert np.array_equal(d2, brute_d2(ob))


def test_soft_inflation_follows_the_nav2_formula():
    v = np.zeros((40, 50), np.int8)
    v[20, 10:40] = 100
    v[5:9, 3] = 100
    v[30, 45] = 30  # a costmap value below the threshold is a cost
    g = Grid(v, inflation_radius=2, cost_radius=9.5, cost_scaling=0.3)
    d = np.sqrt(brute_d2(v >= 65))
    expect = np.where((d > 2) & (d <= 9.5), np.floor(INFLATED_COST * np.exp(-0.3 * (d - 2))), 0)
    expect[30, 45] = max(expect[30, 45], 30)
    expect[g.blocked] = LETHAL_COST
    assert np.array_equal(g.costs, expect.astype(np.uint8))
    assert g.blocked[d <= 2].all() and not g.blocked[d > 2].any()
    assert g.has_costs
    assert not Grid(v >= 65).has_costs
    with pytest.raises(ValueError):
        Grid(v, cost_radius=-1.0)


def test_clearance_is_the_distance_to_the_nearest_blocked_cell():
    v = np.zeros((20, 20), np.int8)
    v[5, 5] = 100
    g = Grid(v, inflation_radius=1)
    assert np.allclose(g.clearance, np.sqrt(brute_d2(g.blocked)))
    assert np.isinf(Grid(np.zeros((3, 3), np.int8)).clearance).all()
    mn, mean = clearance_stats(g, [(5, 7), (5, 9)])
    assert mn == pytest.approx(1.0) and mean == pytest.approx(2.0)


# -- taut paths -------------------------------------------------------------------

def test_segment_cost_is_the_line_integral():
    rng = np.random.default_rng(1)
    costs = rng.integers(0, 99, (20, 20)).astype(np.uint8)
    for _ in range(40):
        x0, y0, x1, y1 = (int(v) for v in rng.integers(0, 20, 4))
        got = K.segment_cost(costs.ravel(), 20, x0, y0, x1, y1, 0.03)
        t = (np.arange(200000) + 0.5) / 200000
        px, py = x0 + t * (x1 - x0), y0 + t * (y1 - y0)
        vals = costs[np.floor(py + 0.5).astype(int), np.floor(px + 0.5).astype(int)]
        ref = math.hypot(x1 - x0, y1 - y0) * float(np.mean(1 + 0.03 * vals))
        assert got == pytest.approx(ref, rel=1e-3, abs=1e-3)


@pytest.mark.parametrize("cost_weight", [0.0, 2.0])
def test_taut_paths_are_free_and_never_longer_or_costlier(cost_weight):
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(40):
        g = costed_grid(rng, *rng.integers(10, 45, 2), density=0.15, cost_radius=4.0)
        q = random_query(rng, g)
        if q is None:
            continue
        s, e = q
        try:
            r = plan_path(g, s, e, cost_weight=cost_weight)
        except Exception:  # noqa: BLE001 - disconnected
            continue
        taut = taut_path(g, r.path, cost_weight)
        assert tuple(taut[0]) == s and tuple(taut[-1]) == e
        assert_polyline_free(g.blocked, taut)
        assert polyline_length(taut) <= r.length + 1e-9
        assert polyline_cost(g, taut, cost_weight) <= polyline_cost(g, r.path, cost_weight) + 1e-9
        # The taut corners are cells of the grid path, in order.
        cells = [tuple(c) for c in r.path.tolist()]
        idx = [cells.index(tuple(c)) for c in taut.tolist()]
        assert idx == sorted(idx)
        checked += 1
    assert checked >= 20


def test_taut_path_on_open_ground_is_a_straight_line():
    g = Grid.from_blocked(np.zeros((10, 30), bool))
    r = plan_path(g, (0, 0), (29, 7))
    assert taut_path(g, r.path).tolist() == [[0, 0], [29, 7]]
    assert polyline_length(taut_path(g, r.path)) == pytest.approx(math.hypot(29, 7))
    assert len(corners(r.path)) == 3


def test_resample_keeps_vertices_and_spacing():
    pts = resample([(0, 0), (10, 0), (10, 3)], 1.0)
    assert pts[0].tolist() == [0, 0] and pts[-1].tolist() == [10, 3]
    assert [10.0, 0.0] in pts.tolist()
    gaps = np.hypot(*np.diff(pts, axis=0).T)
    assert gaps.max() <= 1.0 + 1e-12 and len(pts) == 14
    with pytest.raises(ValueError):
        resample([(0, 0), (1, 1)], 0.0)
    # Every segment on its own: a repeated vertex stays (one piece), a 5-long one is cut in 5 equal pieces.
    pts = resample([(0, 0), (0, 0), (3, 4), (3, 5)], 1.0)
    assert np.allclose(pts, [[0, 0], [0, 0], [0.6, 0.8], [1.2, 1.6], [1.8, 2.4], [2.4, 3.2], [3, 4], [3, 5]],
                       rtol=0, atol=1e-12)
    assert resample([(2, 3)]).tolist() == [[2, 3]]


# -- the corridor criterion -------------------------------------------------------

def test_cost_aware_path_keeps_clear_of_the_walls():
    prob = corridor_problem(100, 0)  # a serpentine corridor 10 cells wide
    grid = prob.to_grid().with_costs(6.0, 0.5)
    binary = plan_path(grid, prob.start, prob.goal)
    costed = plan_path(grid, prob.start, prob.goal, cost_weight=2.0)
    _, bin_mean = clearance_stats(grid, binary.path)
    _, cost_mean = clearance_stats(grid, costed.path)
    assert cost_mean >= 1.5 * bin_mean, (cost_mean, bin_mean)
    assert costed.length <= 1.10 * binary.length
    taut = taut_path(grid, costed.path, 2.0)
    assert clearance_stats(grid, resample(taut))[1] >= 1.5 * bin_mean


def test_weighted_search_without_the_radix_heap_is_optimal_too(monkeypatch):
    # Huge maps with large weights exceed the radix keys' range and use the 4-ary heap instead.
    import illm_planner.core.search as search
    monkeypatch.setattr(search, "_RADIX_LIMIT", 0)
    rng = np.random.default_rng(21)
    checked = 0
    for _ in range(40):
        g = costed_grid(rng, 30, 30, density=0.1)
        q = random_query(rng, g)
        if q is None:
            continue
        s, e = q
        ref = dijkstra_reference(g.blocked, s, 8, g.costs, 4.0)[e[1], e[0]]
        if not math.isfinite(ref):
            continue
        r = plan_path(g, s, e, cost_weight=4.0)
        assert abs(r.cost - ref) <= 1e-9 * max(1.0, ref)
        checked += 1
    assert checked >= 10


# -- what a soft layer and a taut path may cost (review of the merged issues) ---------------

def test_a_huge_soft_radius_costs_only_the_radius_that_matters():
    rng = np.random.default_rng(11)
    v = np.where(rng.random((40, 50)) < 0.05, 100, 0).astype(np.int8)
    # 1e9 cells: a table of every squared distance up to it would need 1e18 entries.
    huge = Grid(v, inflation_radius=1, cost_radius=1e9, cost_scaling=0.5)
    got = huge.costs
    # Beyond 1 + ln(98) / 0.5 + 1 cells the cost rounds to 0: the same layer as that radius.
    enough = Grid(v, inflation_radius=1, cost_radius=1 + math.log(98) / 0.5 + 1, cost_scaling=0.5)
    assert np.array_equal(got, enough.costs)
    # Without decay, every free cell within the radius costs the top: bounded by the map's diagonal.
    flat = Grid(v, inflation_radius=1, cost_radius=1e9, cost_scaling=0.0).costs
    assert (flat[~huge.blocked] == INFLATED_COST).all()


def test_a_taut_path_on_a_binary_map_reads_no_costs(monkeypatch):
    rng = np.random.default_rng(12)
    grid = Grid(np.where(rng.random((60, 60)) < 0.1, 100, 0).astype(np.int8), cost_radius=8.0,
                cost_scaling=0.3)
    grid.blocked_flat  # noqa: B018
    res = plan_path(grid, (0, 0), (59, 59)) if grid.is_free(0, 0) and grid.is_free(59, 59) else None
    path = res.path if res is not None else np.array([[1, 1], [2, 2], [3, 3]])

    def no_costs(*a, **k):
        raise AssertionError("the soft layer was computed for a binary-map taut path")
    monkeypatch.setattr(K, "inflation_costs", no_costs)
    monkeypatch.setattr(K, "merge_costs", no_costs)
    v = taut_path(grid, path, 0.0)
    assert polyline_cost(grid, v, 0.0) == pytest.approx(polyline_length(v))
    assert polyline_length(v) <= polyline_length(path) + 1e-9


def test_with_costs_shares_the_obstacles_and_builds_only_the_costs():
    rng = np.random.default_rng(13)
    v = np.where(rng.random((30, 40)) < 0.1, 100, 0).astype(np.int8)
    g = Grid(v, inflation_radius=2)
    g.clearance  # noqa: B018
    binary_costs = g.costs
    h = g.with_costs(5.0, 0.4)
    assert h.blocked is g.blocked and h.clearance is g.clearance
    ref = Grid(v, inflation_radius=2, cost_radius=5.0, cost_scaling=0.4)
    assert np.array_equal(h.costs, ref.costs) and not np.array_equal(h.costs, binary_costs)
    assert np.array_equal(g.costs, binary_costs)  # the original keeps its own layer
    with pytest.raises(MapError, match="cost_radius"):
        g.with_costs(float("nan"), 0.4)
