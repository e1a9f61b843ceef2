"""Landmarks computed at map intake, in the background: plans after it compute none, plans during it wait for none.

The fill is held at a gate where a test needs it still running: the
Dijkstra's budgeted kernel is wrapped (it is looked up by the driver at
every budget), so no assertion rests on how fast anything runs.
"""

import os
import subprocess
import sys
import threading

import numpy as np
import pytest

from illm_planner.config import PlannerConfig
from illm_planner.core import landmarks as L
from illm_planner.core.grid import Grid
from illm_planner.core.kernels import landmarks as KL
from illm_planner.core.landmark_precompute import FILL_NICENESS, LandmarkPrecompute
from illm_planner.core.search import plan_path
from illm_planner.evaluation.baseline import dijkstra_reference
from illm_planner.evaluation.generate import make_problem
from illm_planner.planner import IllmPlanner

WAIT = 60.0  # bounds every wait (2 shared cores); never a speed assertion


def costed_map(n, seed):
    prob = make_problem("lines", n, seed)
    return prob, prob.to_grid().with_costs(8.0, 0.4)


class Gate:
    """Wraps the budgeted kernel: runs on ``grid`` block at ``gate`` and are counted."""

    def __init__(self, monkeypatch, grid):
        self.passable = grid.passable_flat
        self.gate = threading.Event()
        self.entered = threading.Event()
        self.calls = 0
        real = KL.lower_bound_run

        def gated(passable, *args):
            if passable is self.passable:
                self.niceness = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
                self.calls += 1
                self.entered.set()
                assert self.gate.wait(WAIT), "the test never opened the gate"
            return real(passable, *args)
        monkeypatch.setattr(KL, "lower_bound_run", gated)


def test_the_budgeted_dijkstra_equals_one_uninterrupted_run():
    """Paused every few cells, its pool grown from the Python side: the same distances to the bit."""
    rng = np.random.default_rng(5)
    for trial in range(6):
        v = rng.integers(0, 60, (37, 53)).astype(np.int8)
        v[rng.random(v.shape) < 0.2] = 100
        g = Grid(v, cost_radius=3.0, cost_scaling=0.5)
        source = int(np.flatnonzero(g.passable_flat)[trial])
        conn8 = bool(trial % 2)
        whole = np.empty(g.width * g.height, dtype=np.int32)
        top = KL.lower_bound_distances(g.passable_flat, g.costs_flat, 0.03, g.width, g.height, source, conn8,
                                       2.0 ** 20, whole, budget=1 << 40)
        assert top > 0 and (whole >= 0).sum() > 100
        for budget in (1, 7, 500):
            out = np.empty_like(whole)
            assert KL.lower_bound_distances(g.passable_flat, g.costs_flat, 0.03, g.width, g.height, source, conn8,
                                            2.0 ** 20, out, budget=budget) == top
            assert np.array_equal(out, whole)


def test_the_background_fill_writes_the_rows_a_query_would_compute():
    _, g = costed_map(90, 1)
    twin = g.with_costs(8.0, 0.4)          # same map and costs, its own cache
    pre = LandmarkPrecompute()
    assert pre.start(g, 2.0, 8) and pre.wait(WAIT) and pre.complete and pre.error is None
    filled = L.landmarks_for(g, 2.0, 8)
    assert pre.landmarks is filled and filled.used == len(filled.cells) == L.MAX_LANDMARKS
    synchronous = L.landmarks_for(twin, 2.0, 8)
    synchronous.compute(range(len(synchronous.cells)))
    for i in range(len(filled.cells)):
        (a, qa), (b, qb) = filled.distances(i), synchronous.distances(i)
        assert qa == qb and np.array_equal(a, b)


def test_a_plan_after_intake_uses_the_landmarks_and_computes_none():
    prob, g = costed_map(150, 2)
    ref = dijkstra_reference(g.blocked, prob.start, 8, g.costs, 2.0)[prob.goal[1], prob.goal[0]]
    cfg = PlannerConfig(waypoint_source="none", cost_weight=2.0, smooth=False)
    with IllmPlanner(cfg) as planner:
        planner.prepare(g)
        assert planner.landmarks.wait(WAIT) and planner.landmarks.complete
        r = planner.plan(g, prob.start, prob.goal).search
        assert r.landmarks >= 1 and r.landmark_ms == 0.0
        assert r.cost == pytest.approx(ref, rel=1e-12)
    assert not planner.landmarks.start(g, 2.0, 8)      # closed: its precompute is stopped for good
    # Without the intake the same plan computes its landmarks itself (what the stat measures).
    lazy = plan_path(g.with_costs(8.0, 0.4), prob.start, prob.goal, cost_weight=2.0)
    assert lazy.landmarks >= 1 and lazy.landmark_ms > 0.0 and lazy.cost == pytest.approx(ref, rel=1e-12)
    # The same heuristic: with every landmark computed either way, the very same path.
    twin = g.with_costs(8.0, 0.4)
    every = L.landmarks_for(twin, 2.0, 8)
    every.compute(range(len(every.cells)))
    again = plan_path(twin, prob.start, prob.goal, cost_weight=2.0)
    assert np.array_equal(again.path, r.path) and again.cost == r.cost and again.expansions == r.expansions


def test_a_plan_racing_the_precompute_waits_for_none_of_it(monkeypatch):
    prob, g = costed_map(120, 3)
    ref = dijkstra_reference(g.blocked, prob.start, 8, g.costs, 2.0)[prob.goal[1], prob.goal[0]]
    gate = Gate(monkeypatch, g)
    pre = LandmarkPrecompute()
    try:
        assert pre.start(g, 2.0, 8)
        assert gate.entered.wait(WAIT)     # the fill is inside its first Dijkstra, held there
        answered = []
        # Had the plan computed a landmark, or waited for the fill, it would block at the gate too.
        worker = threading.Thread(target=lambda: answered.append(
            plan_path(g, prob.start, prob.goal, cost_weight=2.0, time_limit=30.0)))
        worker.start()
        worker.join(WAIT)
        assert answered, "the plan waited for the precompute"
        assert gate.calls == 1
        if sys.platform.startswith("linux"):     # the fill yields the cores to the plans
            assert gate.niceness == min(19, os.getpriority(os.PRIO_PROCESS, 0) + FILL_NICENESS)
        r = answered[0]
        assert r.landmarks == 0 and r.landmark_ms == 0.0 and r.cost == pytest.approx(ref, rel=1e-12)
    finally:
        gate.gate.set()
    assert pre.wait(WAIT) and pre.complete
    after = plan_path(g, prob.start, prob.goal, cost_weight=2.0)
    assert after.landmarks >= 1 and after.landmark_ms == 0.0 and after.cost == pytest.approx(ref, rel=1e-12)


def test_a_new_map_cancels_the_old_fill_within_one_budget(monkeypatch):
    monkeypatch.setattr(KL, "LB_BUDGET", 64)   # a 120^2 Dijkstra: ~225 budgets
    _, old = costed_map(120, 4)
    _, new = costed_map(120, 5)
    gate = Gate(monkeypatch, old)
    pre = LandmarkPrecompute()
    assert pre.start(old, 2.0, 8) and gate.entered.wait(WAIT)
    old_fill = pre._fill
    assert pre.start(new, 2.0, 8)               # the next map: returns at once, the old fill still held
    assert old_fill.cancel.is_set()
    gate.gate.set()
    old_fill.thread.join(WAIT)
    assert not old_fill.thread.is_alive()
    # The budget in flight finished, then it stopped: no row written, no other budget or Dijkstra begun.
    assert gate.calls == 1
    assert L.landmarks_for(old, 2.0, 8).used == 0 and not old_fill.complete
    assert pre.wait(WAIT) and pre.complete and L.landmarks_for(new, 2.0, 8).used == L.MAX_LANDMARKS
    assert pre.stop(WAIT)


def test_the_same_map_and_key_keep_their_fill_and_a_new_cost_weight_or_stop_cancels_it():
    _, g = costed_map(80, 6)
    pre = LandmarkPrecompute()
    assert pre.start(g, 2.0, 8)
    first = pre._fill
    assert pre.start(g, 2.0, 8) and pre._fill is first
    assert pre.start(g, 3.0, 8) and pre._fill is not first and first.cancel.is_set()
    second = pre._fill
    assert not pre.start(g, 0.0, 8) and second.cancel.is_set() and pre._fill is None   # binary plans: none
    assert not pre.start(None, 2.0, 8)
    assert pre.start(g, 2.0, 4) and pre.wait(WAIT)
    assert pre.stop(WAIT) and not pre.start(g, 2.0, 8)      # stopped: nothing starts again


def test_the_fill_does_not_set_the_speed_queries_judge_their_time_limit_by(monkeypatch):
    # A niced background thread on a busy machine runs far slower than a query's own Dijkstras would.
    monkeypatch.setattr(L, "_SECONDS_PER_CELL", 150e-9)
    _, g = costed_map(300, 8)
    assert L.landmarks_for(g, 2.0, 8).fill() and L._SECONDS_PER_CELL == 150e-9


def test_the_fill_stays_under_the_byte_cap():
    _, g = costed_map(100, 7)
    cells = g.width * g.height
    lm = L.landmarks_for(g, 2.0, 8, max_bytes=3 * 4 * cells)
    assert lm.fill() and lm.used == 3 and lm.nbytes == 3 * 4 * cells


def test_a_process_exits_at_once_with_a_fill_running():
    # atexit handlers run after the interpreter has joined its non-daemon threads: a fill that exit
    # waited for would be complete (3 of 3) by then. Three Dijkstras over 9 M cells are seconds of work.
    script = (
        "import atexit\n"
        "import numpy as np\n"
        "from illm_planner.core.grid import Grid\n"
        "from illm_planner.core.landmark_precompute import FILL_NICENESS, LandmarkPrecompute\n"
        "from illm_planner.core import landmarks as L\n"
        "g = Grid(np.zeros((3000, 3000), np.int8)).with_costs(6.0, 0.3)\n"
        "pre = LandmarkPrecompute()\n"
        "assert pre.start(g, 2.0, 8)\n"
        "while pre.landmarks is None:\n"
        "    pre.wait(0.01)\n"
        "atexit.register(lambda: print('at exit', L.landmarks_for(g, 2.0, 8).used, 'of', len(pre.landmarks.dist)))\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=WAIT)
    assert done.returncode == 0, done.stderr
    words = done.stdout.split()
    assert words[:2] == ["at", "exit"] and words[3:] == ["of", "3"] and int(words[2]) < 3, done.stdout
