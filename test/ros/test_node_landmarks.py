"""The node computes a weighted map's landmarks at map intake, in the background (core/landmark_precompute.py).

Over real rclpy (ros_harness.py). The planner factory keeps each plan's
result, so a test can read what the search reports (landmarks used, time
it spent computing them). Where the fill must still be running, its
budgeted kernel is held at a gate: nothing here asserts a speed.
"""

import gc
import threading
import weakref

import pytest
from builtin_interfaces.msg import Time
from ros_harness import TIMEOUT, make_pose

from illm_planner.core import landmark_precompute as LP
from illm_planner.core import landmarks as L
from illm_planner.core.grid import Frame, Grid
from illm_planner.core.kernels import landmarks as KL
from illm_planner.evaluation.baseline import dijkstra_reference
from illm_planner.evaluation.generate import make_problem
from illm_planner.planner import IllmPlanner
from msg_adapters import occupancy_grid_from_grid

RES = 0.05
# Soft inflation out to 10 cells, decay 0.3 per cell (the cost benchmark's), plain weighted plans.
PARAMS = {"cost_weight": 2.0, "inflation_radius": 10 * RES, "cost_scaling_factor": 0.3 / RES,
          "waypoint_source": "none", "smooth": False}


@pytest.fixture(autouse=True)
def fill_at_once(monkeypatch):
    """The node's fills start at once (no map here is replaced by a costmap stream)."""
    monkeypatch.setattr(LP, "FILL_SETTLE_S", 0.0, raising=False)


class Recording:
    """An IllmPlanner that keeps the result of every plan."""

    def __init__(self, cfg, results):
        self._planner = IllmPlanner(cfg)
        self._results = results

    def plan(self, *args, **kwargs):
        result = self._planner.plan(*args, **kwargs)
        self._results.append(result)
        return result

    def close(self):
        return self._planner.close()


def start(ros, results, **extra):
    return ros.start_planner({**PARAMS, **extra}, planner_factory=lambda cfg: Recording(cfg, results))


def line_map(n, seed):
    prob = make_problem("lines", n, seed)
    return prob, occupancy_grid_from_grid(Grid(prob.to_grid().values, frame=Frame(RES, 0.0, 0.0, 0.0, "map")),
                                          Time(sec=seed + 1))


def centre(cell):
    return make_pose((cell[0] + 0.5) * RES, (cell[1] + 0.5) * RES)


def optimum(grid, prob, cost_weight):
    return dijkstra_reference(grid.blocked, prob.start, 8, grid.costs, cost_weight)[prob.goal[1], prob.goal[0]]


def assert_plan_reads_ready_landmarks(ros, results, grid, prob, cost_weight):
    """A GetPlan on ``grid``: landmarks in its heuristic, none computed by the plan itself, the weighted optimum."""
    assert len(ros.call(centre(prob.start), centre(prob.goal)).poses) > 1
    r = results[-1].search
    assert r.landmarks >= 1 and r.landmark_ms == 0.0
    assert r.cost == pytest.approx(optimum(grid, prob, cost_weight), rel=1e-12)


def test_a_weighted_plan_after_map_intake_computes_no_landmark(ros):
    results = []
    node = start(ros, results)
    prob, msg = line_map(160, 1)
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    pre = node.landmark_precompute
    assert pre.wait(TIMEOUT) and pre.complete and pre.error is None
    grid = node.map_state.grid
    # On the very grid the plans get, for their cost_weight and connectivity: all 8 (the cap allows 8 at 160^2).
    assert pre.landmarks is L.landmarks_for(grid, 2.0, 8) and pre.landmarks.used == L.MAX_LANDMARKS
    assert_plan_reads_ready_landmarks(ros, results, grid, prob, 2.0)
    # A new cost_weight: the same grid, landmarks for the new weight, computed before the next plan needs them.
    weight_2 = weakref.ref(pre.landmarks)
    assert all(x.successful for x in ros.set_parameters({"cost_weight": 3.0}))
    assert node.map_state.grid is grid
    assert pre.wait(TIMEOUT) and pre.complete and pre.landmarks is L.landmarks_for(grid, 3.0, 8)
    gc.collect()
    assert weight_2() is None          # one landmark set a grid: the last weight's tables are let go
    weight_3 = weakref.ref(pre.landmarks)
    assert_plan_reads_ready_landmarks(ros, results, grid, prob, 3.0)
    # cost_weight 0: binary plans, nothing to precompute.
    assert all(x.successful for x in ros.set_parameters({"cost_weight": 0.0}))
    assert pre.landmarks is None
    gc.collect()
    assert weight_3() is None          # and freed once binary plans need none


def test_a_plan_racing_the_intake_fill_is_answered_and_a_new_map_cancels_the_fill(ros, monkeypatch):
    results = []
    node = start(ros, results)
    gate, entered, calls = threading.Event(), threading.Event(), []
    real = KL.lower_bound_run

    def gated(*args):           # every landmark Dijkstra from here on waits at the gate
        calls.append(threading.current_thread().name)
        entered.set()
        assert gate.wait(TIMEOUT), "the test never opened the gate"
        return real(*args)
    monkeypatch.setattr(KL, "lower_bound_run", gated)
    monkeypatch.setattr(KL, "LB_BUDGET", 64)   # the held budget is not a whole Dijkstra
    try:
        prob, msg = line_map(140, 2)
        ros.publish_map(msg)
        assert node.wait_for_maps(1, TIMEOUT) and entered.wait(TIMEOUT)
        grid = node.map_state.grid
        # Had the plan computed a landmark or waited for the fill, it would hang at the gate: answered instead.
        assert len(ros.call(centre(prob.start), centre(prob.goal)).poses) > 1
        r = results[-1].search
        assert r.landmarks == 0 and r.landmark_ms == 0.0
        assert r.cost == pytest.approx(optimum(grid, prob, 2.0), rel=1e-12)
        assert calls == ["illm_planner_landmarks"]        # only the fill's first budget, still held
        held = node.landmark_precompute._fill
        # The next map, taken in while the old fill is held: the old one is cancelled.
        prob2, msg2 = line_map(140, 3)
        ros.publish_map(msg2)
        assert node.wait_for_maps(2, TIMEOUT)
        assert held.cancel.is_set() and node.landmark_precompute._fill is not held
    finally:
        gate.set()
    held.thread.join(TIMEOUT)
    assert not held.thread.is_alive() and L.landmarks_for(grid, 2.0, 8).used == 0
    pre = node.landmark_precompute
    assert pre.wait(TIMEOUT) and pre.complete
    grid2 = node.map_state.grid
    assert pre.landmarks is L.landmarks_for(grid2, 2.0, 8) and pre.landmarks.used == L.MAX_LANDMARKS
    assert_plan_reads_ready_landmarks(ros, results, grid2, prob2, 2.0)


def test_shutdown_stops_the_fill(ros, monkeypatch):
    results = []
    node = start(ros, results)
    held, entered = [], threading.Event()
    real = KL.lower_bound_run

    def gated(*args):           # the fill's first budget returns only once the fill is cancelled
        entered.set()
        assert held and held[0].cancel.wait(TIMEOUT), "the fill was never cancelled"
        return real(*args)
    monkeypatch.setattr(KL, "lower_bound_run", gated)
    _, msg = line_map(120, 4)
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    fill = node.landmark_precompute._fill
    held.append(fill)
    assert entered.wait(TIMEOUT)          # inside its first Dijkstra: it cannot end by itself
    node.stop_work()
    assert fill.cancel.is_set() and not fill.thread.is_alive() and not fill.complete
    assert node.landmark_precompute._fill is None


def test_guided_plans_start_no_fill_until_the_source_runs_plain_searches(ros):
    results = []
    node = start(ros, results, waypoint_source="coarse")
    prob, msg = line_map(140, 5)
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    pre = node.landmark_precompute
    assert pre._fill is None          # coarse waypoints guide every search: the astar kernel reads no landmark
    assert len(ros.call(centre(prob.start), centre(prob.goal)).poses) > 1
    assert results[-1].source == "coarse" and results[-1].search.landmarks == 0
    assert all(x.successful for x in ros.set_parameters({"waypoint_source": "none"}))
    assert pre.wait(TIMEOUT) and pre.complete and pre.landmarks is L.landmarks_for(node.map_state.grid, 2.0, 8)
