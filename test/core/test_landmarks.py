"""The weighted search's landmark heuristic: still optimal, admissible and consistent, cached per map.

Ground truth is independent of the kernels: the plain-Python Dijkstra of
:func:`illm_planner.evaluation.baseline.dijkstra_reference` for the optimal
cost, and below a plain-Python Dijkstra over the reversed moves (the cost
of reaching the goal from every cell) and one over the symmetric
lower-bound graph. Every comparison of the heuristic is in exact rational
arithmetic (:class:`fractions.Fraction`), with the step costs the search
adds (float64 ``d * (1 + cw * v)``); octile, a float ``a + b * sqrt2``, is
consistent only to its rounding (1e-12 relative is allowed for it).
"""

import heapq
import math
import threading
import time
from fractions import Fraction

import numpy as np
import pytest
from path_checks import assert_grid_path

from illm_planner.core import landmarks as L
from illm_planner.core.grid import Grid
from illm_planner.core.kernels.landmarks import lower_bound_distances
from illm_planner.core.search import plan_path
from illm_planner.evaluation.baseline import dijkstra_reference
from illm_planner.evaluation.generate import make_problem

SQRT2 = math.sqrt(2.0)
MOVES = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, 1), (1, -1), (-1, -1)]


def mixed_grid(rng, h, w, allow_unknown):
    """Obstacles, unknown cells and per-cell costmap values 1..64 (asymmetric moves), plus soft inflation."""
    r = rng.random((h, w))
    v = rng.integers(0, 65, (h, w))
    v = np.where(r < 0.15, 100, v)
    v = np.where((r >= 0.15) & (r < 0.22), -1, v).astype(np.int8)
    return Grid(v, allow_unknown=allow_unknown, cost_radius=float(rng.integers(0, 5)), cost_scaling=0.6)


def moves(blocked, x, y, conn8):
    """The planner's moves out of (x, y): free target, no corner cutting."""
    h, w = blocked.shape
    for dx, dy in MOVES[:8 if conn8 else 4]:
        nx, ny = x + dx, y + dy
        if not (0 <= nx < w and 0 <= ny < h) or blocked[ny, nx]:
            continue
        if dx and dy and (blocked[y, nx] or blocked[ny, x]):
            continue
        yield nx, ny, (1.0 if not (dx and dy) else SQRT2)


def step(d, cw, v):
    """What the search adds for a move of length d into a cell of cost v (the same float64 expression)."""
    return d * (1.0 + cw / 100.0 * float(v))


def cost_to_goal(grid, goal, cw, conn8):
    """Exact cost of the cheapest path from every cell to ``goal``: Dijkstra over the reversed moves."""
    h, w = grid.shape
    dist = np.full((h, w), math.inf)
    gx, gy = goal
    dist[gy, gx] = 0.0
    heap = [(0.0, gx, gy)]
    while heap:
        d, x, y = heapq.heappop(heap)
        if d > dist[y, x]:
            continue
        # A move a -> (x, y) exists exactly when (x, y) -> a does (the rule is symmetric); it costs entering (x, y).
        for ax, ay, length in moves(grid.blocked, x, y, conn8):
            nd = d + step(length, cw, grid.costs[y, x])
            if nd < dist[ay, ax]:
                dist[ay, ax] = nd
                heapq.heappush(heap, (nd, ax, ay))
    return dist


def lower_bound_reference(grid, source, cw, conn8):
    """Distances on the symmetric lower-bound graph (each edge the cheaper direction), in floats."""
    h, w = grid.shape
    dist = np.full((h, w), math.inf)
    sx, sy = source
    dist[sy, sx] = 0.0
    heap = [(0.0, sx, sy)]
    while heap:
        d, x, y = heapq.heappop(heap)
        if d > dist[y, x]:
            continue
        for nx, ny, length in moves(grid.blocked, x, y, conn8):
            nd = d + step(length, cw, min(grid.costs[y, x], grid.costs[ny, nx]))
            if nd < dist[ny, nx]:
                dist[ny, nx] = nd
                heapq.heappush(heap, (nd, nx, ny))
    return dist


def octile(x, y, gx, gy, conn8):
    dx, dy = abs(int(x) - int(gx)), abs(int(y) - int(gy))
    if not conn8:
        return Fraction(dx + dy)
    return Fraction(max(dx, dy) - min(dx, dy)) + Fraction(min(dx, dy) * SQRT2)


def heuristic(lm_arg, cell, x, y, goal, conn8):
    """The search's h in exact arithmetic: max(octile, |D(goal) - D(cell)| * q) over the query's landmarks."""
    dist, rows, at_goal, quantum = lm_arg
    h = octile(x, y, goal[0], goal[1], conn8)
    for i, row in enumerate(rows):
        h = max(h, abs(int(at_goal[i]) - int(dist[row, cell])) * Fraction(float(quantum[i])))
    return h


def random_free(rng, grid, count):
    free = np.argwhere(~grid.blocked)
    return [tuple(int(v) for v in free[i][::-1]) for i in rng.choice(len(free), count, replace=False)]


@pytest.mark.parametrize("connectivity", [8, 4])
@pytest.mark.parametrize("allow_unknown", [False, True])
def test_weighted_cost_with_landmarks_equals_an_independent_dijkstra(connectivity, allow_unknown):
    rng = np.random.default_rng(100 * connectivity + allow_unknown)
    checked = used = 0
    for _ in range(40):
        g = mixed_grid(rng, *rng.integers(6, 30, 2), allow_unknown)
        if (~g.blocked).sum() < 2:
            continue
        s, e = random_free(rng, g, 2)
        cw = float(rng.choice([0.5, 2.0, 10.0, 50.0]))
        ref = dijkstra_reference(g.blocked, s, connectivity, g.costs, cw)[e[1], e[0]]
        if not math.isfinite(ref):
            continue
        r = plan_path(g, s, e, connectivity=connectivity, cost_weight=cw)
        assert_grid_path(g.blocked, r.path, connectivity)
        assert abs(r.cost - ref) <= 1e-9 * max(1.0, ref), (r.cost, ref)
        octile_only = plan_path(g, s, e, connectivity=connectivity, cost_weight=cw, landmarks=False)
        assert abs(octile_only.cost - ref) <= 1e-9 * max(1.0, ref)
        lm = L.landmarks_for(g, cw, connectivity)
        used += len(lm.for_query(s[1] * g.width + s[0], e[1] * g.width + e[0])[1]) > 0
        checked += 1
    assert checked >= 20
    assert used >= checked // 2      # the landmarks were in the searches, not left out


@pytest.mark.parametrize("connectivity", [8, 4])
def test_the_heuristic_is_admissible_and_consistent_on_every_move(connectivity):
    conn8 = connectivity == 8
    rng = np.random.default_rng(7 + connectivity)
    edges = 0
    for trial in range(12):
        g = mixed_grid(rng, *rng.integers(6, 16, 2), allow_unknown=bool(trial % 2))
        if (~g.blocked).sum() < 2:
            continue
        cw = float(rng.choice([1.0, 5.0, 40.0]))
        lm = L.landmarks_for(g, cw, connectivity)
        for s, goal in [random_free(rng, g, 2) for _ in range(3)]:
            w = g.width
            arg = lm.for_query(s[1] * w + s[0], goal[1] * w + goal[0])
            to_goal = cost_to_goal(g, goal, cw, conn8)
            for y, x in np.argwhere(np.isfinite(to_goal)).tolist():
                ha = heuristic(arg, y * w + x, x, y, goal, conn8)
                assert ha <= Fraction(float(to_goal[y, x])) + Fraction(1, 10 ** 9), (x, y, goal)
                for nx, ny, length in moves(g.blocked, x, y, conn8):
                    hb = heuristic(arg, ny * w + nx, nx, ny, goal, conn8)
                    # The landmark terms are exact; octile's a + b*sqrt2 is a float, consistent to its rounding.
                    slack = Fraction(1, 10 ** 12) * max(1, ha)
                    assert ha <= Fraction(step(length, cw, g.costs[ny, nx])) + hb + slack, ((x, y), (nx, ny))
                    edges += 1
            assert heuristic(arg, goal[1] * w + goal[0], *goal, goal, conn8) == 0
    assert edges > 1000


def test_landmark_distances_are_the_lower_bound_graph_to_within_a_quantum_per_step():
    rng = np.random.default_rng(3)
    for conn in (8, 4):
        g = mixed_grid(rng, 25, 31, allow_unknown=False)
        lm = L.landmarks_for(g, 3.0, conn)
        for i, cell in enumerate(lm.cells):
            ref = lower_bound_reference(g, (int(cell) % g.width, int(cell) // g.width), 3.0, conn == 8).ravel()
            d, quantum = lm.distances(i)
            assert np.array_equal(d < 0, ~np.isfinite(ref))
            got = d[d >= 0] * quantum
            exact = ref[d >= 0]
            assert np.all(got <= exact + 1e-9)
            # floor per edge: at most one quantum lost per step of a path of at most (cells) steps
            assert np.all(got >= exact - g.width * g.height * quantum - 1e-9)


def test_a_distance_past_the_int32_range_is_reported_and_retried_coarser():
    # Cost 99 everywhere and cost_weight 1000: a step costs ~991x its length, far past 16x the
    # straight distance the first quantum is sized for.
    g = Grid(np.full((30, 40), 99, dtype=np.int8), occupied_threshold=100)
    out = np.empty(g.width * g.height, dtype=np.int32)
    assert lower_bound_distances(g.passable_flat, g.costs_flat, 10.0, g.width, g.height, 0, True,
                                 2.0 ** 24, out) == -1
    lm = L.landmarks_for(g, 1000.0, 8)
    d, quantum = lm.distances(0)
    ref = lower_bound_reference(g, (0, 0), 1000.0, True).ravel()
    assert abs(d[-1] * quantum - ref[-1]) <= 1e-6 * ref[-1]
    r = plan_path(g, (0, 0), (39, 29), cost_weight=1000.0)
    assert abs(r.cost - dijkstra_reference(g.blocked, (0, 0), 8, g.costs, 1000.0)[29, 39]) <= 1e-9 * r.cost


def all_distances(lm):
    return np.stack([d * q for d, q in (lm.distances(i) for i in range(len(lm.cells)))])


def test_landmarks_are_cached_per_map_cost_weight_and_connectivity():
    prob = make_problem("lines", 80, 1)
    g = prob.to_grid().with_costs(6.0, 0.4)
    first = L.landmarks_for(g, 2.0, 8)
    assert L.landmarks_for(g, 2.0, 8) is first
    other_weight = L.landmarks_for(g, 4.0, 8)
    assert other_weight is not first and not np.array_equal(all_distances(other_weight), all_distances(first))
    assert L.landmarks_for(g, 2.0, 4) is not first
    # New costs on the same obstacles: the landmarks are not carried over, and differ.
    recosted = g.with_costs(9.0, 0.2)
    assert not any(isinstance(k, tuple) and k[0] == "landmarks" for k in recosted._cache)
    again = L.landmarks_for(recosted, 2.0, 8)
    assert again is not first and not np.array_equal(all_distances(again), all_distances(first))
    # A new map (the node's next costmap) is a new Grid: nothing shared.
    values = g.values.copy()
    values[40, :] = 100
    values[40, 5] = 0
    moved = Grid(values).with_costs(6.0, 0.4)
    assert L.landmarks_for(moved, 2.0, 8) is not first
    assert plan_path(moved, prob.start, prob.goal, cost_weight=2.0).cost == pytest.approx(
        dijkstra_reference(moved.blocked, prob.start, 8, moved.costs, 2.0)[prob.goal[1], prob.goal[0]], rel=1e-9)


def test_a_query_computes_only_the_landmarks_it_uses():
    prob = make_problem("lines", 120, 0)
    g = prob.to_grid().with_costs(10.0, 0.3)
    plan_path(g, prob.start, prob.goal, cost_weight=2.0)
    lm = L.landmarks_for(g, 2.0, 8)
    assert lm.used == L.PER_QUERY and lm.nbytes == L.PER_QUERY * 4 * 120 * 120
    # The same query again computes nothing; the reverse one uses the same two.
    plan_path(g, prob.goal, prob.start, cost_weight=2.0)
    assert lm.used == L.PER_QUERY
    # Along the other diagonal: two more (the corners behind its ends).
    plan_path(g, (prob.start[0], prob.goal[1]), (prob.goal[0], prob.start[1]), cost_weight=2.0, tolerance=10.0)
    assert lm.used == 2 * L.PER_QUERY


def test_the_byte_cap_bounds_the_landmarks_computed_and_queries_then_use_those():
    prob = make_problem("lines", 100, 4)
    g = prob.to_grid().with_costs(8.0, 0.4)
    cells = g.width * g.height
    assert L.landmarks_for(g, 2.0, 8, max_bytes=4 * cells - 1) is None
    lm = L.landmarks_for(g, 2.0, 8, max_bytes=3 * 4 * cells)
    assert len(lm.cells) == L.MAX_LANDMARKS and lm.dist.shape == (3, cells)
    for i in range(len(lm.cells)):
        lm.distances(i)
    assert lm.used == 3 and lm.nbytes == 3 * 4 * cells and (lm.row >= 0).sum() == 3
    # Every query, whichever landmarks it would have picked, gets computed ones only, and the optimum.
    rng = np.random.default_rng(0)
    w = g.width
    for s, e in [random_free(rng, g, 2) for _ in range(10)]:
        dist, rows, at_goal, quantum = lm.for_query(s[1] * w + s[0], e[1] * w + e[0])
        assert set(rows.tolist()) <= {0, 1, 2} and lm.used == 3
    assert len(L.landmarks_for(g, 2.0, 8).cells) == L.MAX_LANDMARKS


def test_a_landmark_that_bounds_no_better_than_octile_is_left_out():
    # Open ground without costs: every bound is octile's at best, so no landmark is worth its lookups.
    values = np.zeros((40, 40), dtype=np.int8)
    values[:30, 20] = 100
    g = Grid(values).with_costs(3.0, 0.5)
    lm = L.landmarks_for(g, 2.0, 8)
    assert len(lm.for_query(35 * 40 + 5, 39 * 40 + 35)[1]) == 0      # below the wall's end: open ground
    # Round the wall from corner to corner: the landmarks there bound far more than octile.
    dist, rows, _, _ = lm.for_query(0, 39)
    assert len(rows) == L.PER_QUERY
    assert plan_path(g, (0, 0), (39, 0), cost_weight=2.0).expansions < 0.6 * plan_path(
        g, (0, 0), (39, 0), cost_weight=2.0, landmarks=False).expansions


def test_landmarks_cut_the_expansions_of_a_paper_map_at_the_same_cost():
    prob = make_problem("lines", 200, 2)
    g = prob.to_grid().with_costs(10.0, 0.3)
    octile_only = plan_path(g, prob.start, prob.goal, cost_weight=2.0, landmarks=False)
    with_landmarks = plan_path(g, prob.start, prob.goal, cost_weight=2.0)
    assert with_landmarks.cost == pytest.approx(octile_only.cost, rel=1e-12)
    assert with_landmarks.expansions < 0.7 * octile_only.expansions


def test_a_query_spends_at_most_a_quarter_of_its_time_limit_on_landmarks(monkeypatch):
    prob = make_problem("lines", 100, 5)
    g = prob.to_grid().with_costs(8.0, 0.4)
    ref = dijkstra_reference(g.blocked, prob.start, 8, g.costs, 2.0)[prob.goal[1], prob.goal[0]]
    # As if the last Dijkstra had run at 1 ms a cell: two landmarks of 10,000 cells would take 10 s
    # side by side (20 s one after the other on one core).
    monkeypatch.setattr(L, "_SECONDS_PER_CELL", 1e-3)
    r = plan_path(g, prob.start, prob.goal, cost_weight=2.0, time_limit=30.0)   # a quarter: 7.5 s
    lm = L.landmarks_for(g, 2.0, 8)
    assert lm.used == 0 and r.cost == pytest.approx(ref, rel=1e-12)
    r = plan_path(g, prob.start, prob.goal, cost_weight=2.0, time_limit=90.0)   # a quarter: 22.5 s
    assert lm.used == L.PER_QUERY and r.cost == pytest.approx(ref, rel=1e-12)
    assert L._SECONDS_PER_CELL == 1e-3       # 10,000 cells are too few to measure the speed by


def test_a_tiny_map_does_not_set_the_landmark_speed_the_next_map_is_judged_by(monkeypatch):
    """The node's warm-up plans on a 4x4 map: its fixed costs made the speed 17-50 us a cell,
    and every later query over ~15k cells with a time limit then skipped the landmarks."""
    monkeypatch.setattr(L, "_SECONDS_PER_CELL", 150e-9)
    tiny = Grid(np.zeros((4, 4), np.int8)).with_costs(2.0, 1.0)
    plan_path(tiny, (0, 0), (3, 3), cost_weight=2.0)
    assert L.landmarks_for(tiny, 2.0, 8).used >= 1 and L._SECONDS_PER_CELL == 150e-9
    prob = make_problem("lines", 300, 1)
    g = prob.to_grid().with_costs(8.0, 0.4)
    plan_path(g, prob.start, prob.goal, cost_weight=2.0, time_limit=5.0)
    assert L.landmarks_for(g, 2.0, 8).used >= 1
    assert L._SECONDS_PER_CELL < 5e-6  # measured on 90,000 cells


def test_a_query_whose_landmarks_are_computed_waits_for_no_other_query():
    prob = make_problem("lines", 100, 3)
    g = prob.to_grid().with_costs(8.0, 0.4)
    lm = L.landmarks_for(g, 2.0, 8)
    s, t = prob.start[1] * g.width + prob.start[0], prob.goal[1] * g.width + prob.goal[0]
    lm.for_query(s, t)
    answered = []
    with lm._lock:  # as while another query computes other landmarks
        worker = threading.Thread(target=lambda: answered.append(lm.for_query(s, t)))
        worker.start()
        worker.join(10)
    assert answered and len(answered[0][1]) >= 1


def test_two_first_queries_on_a_map_share_one_landmarks_object(monkeypatch):
    g = make_problem("lines", 60, 0).to_grid().with_costs(8.0, 0.4)
    slow = L._candidates

    def slow_candidates(grid, k, *rest):
        time.sleep(0.2)  # both threads inside the build at once
        return slow(grid, k, *rest)
    monkeypatch.setattr(L, "_candidates", slow_candidates)
    got = []
    threads = [threading.Thread(target=lambda: got.append(L.landmarks_for(g, 2.0, 8))) for _ in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(10)
    assert len(got) == 2 and got[0] is got[1]
