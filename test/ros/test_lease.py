"""PlannerLease: a replaced planner is closed exactly once, when its last plan returns; a stale swap is refused."""

from illm_planner.config import PlannerConfig
from illm_planner.ros.lease import PlannerLease


def make():
    closed = []
    lease = PlannerLease(PlannerConfig(), "p1", close=closed.append)
    return lease, closed


def test_an_idle_replaced_planner_is_closed_at_once():
    lease, closed = make()
    assert lease.swap(PlannerConfig(top_k=5), "p2", None, expected_map=None)
    assert closed == ["p1"] and lease.current.planner == "p2" and lease.current.config.top_k == 5


def test_a_planner_in_use_is_closed_by_its_last_plan():
    lease, closed = make()
    a, b = lease.take(), lease.take()
    assert lease.swap(PlannerConfig(top_k=5), "p2", None, expected_map=None)
    assert closed == []
    lease.give_back(a)
    assert closed == []
    lease.give_back(b)
    assert closed == ["p1"]
    lease.give_back(lease.take())   # the current planner stays open
    assert closed == ["p1"]


def test_a_swap_made_for_a_map_that_was_replaced_meanwhile_changes_nothing():
    lease, closed = make()
    assert lease.set_map("m1")
    assert not lease.swap(PlannerConfig(top_k=5), "p2", "m0 regridded", expected_map="m0")
    assert (lease.current.planner, lease.current.map, closed) == ("p1", "m1", [])
    assert lease.swap(PlannerConfig(top_k=5), "p2", "m1 regridded", expected_map="m1")
    assert lease.current.map == "m1 regridded"


def test_a_map_converted_under_an_old_policy_is_not_made_current():
    lease, _ = make()
    assert not lease.set_map("m1", unless=lambda cur: True)
    assert lease.current.map is None
    assert lease.set_map("m1", unless=lambda cur: False)
    assert lease.take().map == "m1"
