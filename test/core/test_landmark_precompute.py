"""Landmarks computed at map intake, in the background: plans after it compute none, plans during it wait for none.

The fill is held at a gate where a test needs it still running: the
Dijkstra's budgeted kernel is wrapped (it is looked up by the driver at
every budget), so no assertion rests on how fast anything runs.
"""

import gc
import os
import subprocess
import sys
import threading
import weakref

import numpy as np
import pytest

from illm_planner.config import PlannerConfig
from illm_planner.core import kernels as K
from illm_planner.core import landmark_precompute as LP
from illm_planner.core import landmarks as L
from illm_planner.core.grid import Grid
from illm_planner.core.kernels import landmarks as KL
from illm_planner.core.landmark_precompute import FILL_NICENESS, LandmarkPrecompute
from illm_planner.core.search import plan_path
from illm_planner.evaluation.baseline import dijkstra_reference
from illm_planner.evaluation.generate import make_problem
from illm_planner.planner import IllmPlanner

WAIT = 60.0  # bounds every wait (2 shared cores); never a speed assertion


@pytest.fixture(autouse=True)
def fill_at_once(monkeypatch):
    """Fills start at once here (a map's settle time is the subject of one test, which sets its own)."""
    monkeypatch.setattr(LP, "FILL_SETTLE_S", 0.0, raising=False)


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


def test_a_plan_never_waits_for_a_fill_making_its_candidates(monkeypatch):
    """The fill held inside its candidates' ring scans: plans on its grid (octile) and on another are answered."""
    prob, g = costed_map(120, 9)
    other_prob, other = costed_map(100, 10)
    ref = dijkstra_reference(g.blocked, prob.start, 8, g.costs, 2.0)[prob.goal[1], prob.goal[0]]
    gate, entered = threading.Event(), threading.Event()
    real = L._candidates

    def gated(grid, k, *rest):
        if grid is g:
            entered.set()
            assert gate.wait(WAIT), "the test never opened the gate"
        return real(grid, k, *rest)
    monkeypatch.setattr(L, "_candidates", gated)
    pre = LandmarkPrecompute()
    answered = {}
    try:
        assert pre.start(g, 2.0, 8) and entered.wait(WAIT)
        workers = [threading.Thread(target=lambda n=name, gr=grid, p=p: answered.setdefault(
            n, plan_path(gr, p.start, p.goal, cost_weight=2.0))) for name, grid, p in
            (("other", other, other_prob), ("same", g, prob))]
        for w in workers:
            w.start()
        for w in workers:
            w.join(WAIT)
        assert set(answered) == {"other", "same"}, "a plan waited for the fill's candidates"
    finally:
        gate.set()
    # Another grid's plan made and computed its own landmarks; the fill's grid's plan ran on octile.
    assert answered["other"].landmarks >= 1 and answered["other"].landmark_ms > 0.0
    assert answered["same"].landmarks == 0 and answered["same"].cost == pytest.approx(ref, rel=1e-12)
    assert pre.wait(WAIT) and pre.complete and pre.landmarks is L.landmarks_for(g, 2.0, 8)
    assert pre.stop(WAIT)


def test_a_grid_holds_one_landmark_set_and_cost_weight_0_frees_it():
    _, g = costed_map(90, 11)
    pre = LandmarkPrecompute()
    sets = []
    for cw in (1.0, 2.0, 3.0):     # what the node's cost_weight changes do: the same grid object each time
        assert pre.start(g, cw, 8) and pre.wait(WAIT) and pre.complete
        sets.append(weakref.ref(pre.landmarks))
    gc.collect()
    assert [s() is None for s in sets] == [True, True, False]   # the byte cap holds for the grid, not per weight
    assert not pre.start(g, 0.0, 8)
    gc.collect()
    assert sets[2]() is None
    assert pre.stop(WAIT)


def test_the_intake_fills_only_for_configurations_that_run_plain_searches():
    _, g = costed_map(60, 12)
    url = "http://127.0.0.1:9"   # never called: nothing here plans
    for source, fallback, base_url, plain in (
            ("auto", "coarse", "", False), ("coarse", "coarse", "", False), ("none", "coarse", "", True),
            ("auto", "coarse", url, False), ("auto", "none", url, True), ("llm", "none", url, True)):
        cfg = PlannerConfig(waypoint_source=source, fallback_source=fallback, llm_base_url=base_url, cost_weight=2.0,
                            smooth=False)
        with IllmPlanner(cfg) as planner:
            planner.prepare(g)
            assert (planner.landmarks._fill is not None) is plain, (source, fallback)
        assert cfg.runs_plain_searches() is plain
    # With an LLM, a few-shot store means learning's plain baseline after each LLM plan (the node: with learning on).
    llm = dict(waypoint_source="auto", llm_base_url=url, cost_weight=2.0)
    assert not PlannerConfig(**llm).runs_plain_searches()
    assert PlannerConfig(**llm, store_path="examples.json").runs_plain_searches()
    assert not PlannerConfig(**llm, store_path="examples.json", learning=False).runs_plain_searches()
    assert not PlannerConfig(waypoint_source="auto", store_path="examples.json").runs_plain_searches()  # no LLM


def test_a_map_replaced_before_it_settles_starts_no_fill_and_its_plans_compute_their_own(monkeypatch):
    prob, g = costed_map(120, 13)
    _, g2 = costed_map(120, 14)
    fill_dijkstras = []
    real = KL.lower_bound_run

    def counted(*args):
        if threading.current_thread().name == "settling":
            fill_dijkstras.append(1)
        return real(*args)
    monkeypatch.setattr(KL, "lower_bound_run", counted)
    pre = LandmarkPrecompute(name="settling", settle=WAIT)
    assert pre.start(g, 2.0, 8)
    first = pre._fill
    r = plan_path(g, prob.start, prob.goal, cost_weight=2.0)
    assert r.landmarks >= 1 and r.landmark_ms > 0.0     # no fill runs yet: the plan computes the two it picks
    assert pre.start(g2, 2.0, 8)                        # the next costmap, before the first one settled
    first.thread.join(WAIT)
    assert not first.thread.is_alive() and not first.complete and first.landmarks is None
    assert L.landmarks_for(g, 2.0, 8).used == 2 and not fill_dijkstras   # only the plan's two
    assert pre.stop(WAIT) and not fill_dijkstras


def test_a_cancel_stops_the_candidates_between_their_ring_scans(monkeypatch):
    _, g = costed_map(120, 15)
    gate, entered, scans = threading.Event(), threading.Event(), []
    real = K.nearest_ring

    def gated(*args):
        if threading.current_thread().name == "scanning":
            scans.append(1)
            entered.set()
            assert gate.wait(WAIT), "the test never opened the gate"
        return real(*args)
    monkeypatch.setattr(K, "nearest_ring", gated)
    pre = LandmarkPrecompute(name="scanning")
    assert pre.start(g, 2.0, 8) and entered.wait(WAIT)
    fill = pre._fill
    pre.stop()
    gate.set()
    assert pre.stop(WAIT) and not fill.thread.is_alive()
    assert len(scans) == 1 and not fill.complete and fill.error is None    # no scan after the cancel
    assert L.landmarks_for(g, 2.0, 8).used == 0     # nothing cached by the cancelled build: made afresh


class CancelAfter:
    """A cancel event that reads set from its ``n``-th look on (a deterministic point inside a run)."""

    def __init__(self, n):
        self.looks, self.n = 0, n

    def is_set(self):
        self.looks += 1
        return self.looks >= self.n


def test_a_cancel_stops_a_dijkstra_while_it_marks_the_cells_unreached(monkeypatch):
    g = Grid(np.zeros((64, 64), np.int8)).with_costs(4.0, 0.5)
    monkeypatch.setattr(KL, "INIT_CHUNK", 256, raising=False)       # 16 chunks
    runs = []
    real = KL.lower_bound_run
    monkeypatch.setattr(KL, "lower_bound_run", lambda *a: runs.append(1) or real(*a))
    out = np.zeros(g.width * g.height, dtype=np.int32)
    cancel = CancelAfter(3)
    assert KL.lower_bound_distances(g.passable_flat, g.costs_flat, 0.02, g.width, g.height, 0, True, 2.0 ** 10,
                                    out, cancel) == KL.CANCELLED
    assert not runs and cancel.looks == 3 and (out[:2 * 256] == KL.UNREACHED).all() and (out[2 * 256:] == 0).all()


def test_a_fill_thread_that_cannot_start_leaves_no_fill_behind(monkeypatch):
    _, g = costed_map(40, 16)
    pre = LandmarkPrecompute()

    def refuse(self):
        raise RuntimeError("can't start new thread")
    monkeypatch.setattr(threading.Thread, "start", refuse)
    with pytest.raises(RuntimeError):
        pre.start(g, 2.0, 8)
    monkeypatch.undo()
    assert pre._fill is None and pre.landmarks is None and not pre.complete
    assert pre.start(g, 2.0, 8) and pre.wait(WAIT) and pre.complete       # a retry starts afresh
    assert pre.stop(WAIT)


def test_stop_waits_for_every_cancelled_fill_and_then_holds_none(monkeypatch):
    _, g1 = costed_map(100, 17)
    _, g2 = costed_map(100, 18)
    gate = Gate(monkeypatch, g1)
    pre = LandmarkPrecompute()
    assert pre.start(g1, 2.0, 8) and gate.entered.wait(WAIT)
    first = pre._fill
    try:
        assert pre.start(g2, 2.0, 8) and pre.wait(WAIT) and pre.complete   # the second is done, the first held
        second = weakref.ref(pre._fill)
        assert not pre.stop(0.0)       # the first, cancelled before, still runs
    finally:
        gate.gate.set()
    assert pre.stop(WAIT) and not first.thread.is_alive()
    del first
    gc.collect()
    assert second() is None and pre._fill is None    # a stopped precompute holds no grid and no tables
