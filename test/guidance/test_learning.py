"""The paper's three admission conditions for a few-shot example."""

import math

import pytest

from illm_planner.core.errors import InputError
from illm_planner.guidance.learning import Verdict, qualifies, ratio


def test_a_good_run_qualifies_and_reports_ratios():
    v = qualifies(104, 100, 0.05, 1.0, 2, 40)
    assert isinstance(v, Verdict) and v.ok and bool(v)
    assert v.length_ratio == pytest.approx(0.04)
    assert v.time_ratio == pytest.approx(0.05)
    assert v.memory_ratio == pytest.approx(0.05)
    assert v.reason.startswith("qualifies")


def test_boundaries_are_inclusive():
    # 10/100, 1/10 and 4/40 are all exactly the double nearest 0.1.
    v = qualifies(110, 100, 1, 10, 4, 40)
    assert v.ok, v.reason
    assert qualifies(90, 100, 1, 10, 4, 40).ok  # shorter than the baseline counts by |L - Lb|


@pytest.mark.parametrize("args, failing", [
    ((111, 100, 1, 10, 4, 40), "length"),
    ((100, 100, 1.01, 10, 4, 40), "time"),
    ((100, 100, 1, 10, 4.01, 40), "memory"),
    ((89, 100, 1, 10, 4, 40), "length"),
])
def test_just_past_each_boundary_is_rejected(args, failing):
    v = qualifies(*args)
    assert not v.ok and not bool(v)
    assert v.reason.startswith("rejected") and failing in v.reason
    others = {"length", "time", "memory"} - {failing}
    assert not any(o in v.reason for o in others)


def test_all_failures_are_named():
    v = qualifies(200, 100, 5, 10, 30, 40)
    assert not v.ok
    assert all(k in v.reason for k in ("length", "time", "memory"))


def test_custom_thresholds():
    assert qualifies(120, 100, 5, 10, 20, 40, theta_length=0.2, theta_time=0.5, theta_memory=0.5).ok
    assert not qualifies(120, 100, 5, 10, 20, 40, theta_length=0.19, theta_time=0.5,
                         theta_memory=0.5).ok


def test_zero_baselines():
    # start == goal: both paths empty and nothing measured -> ratios 0, qualifies.
    v = qualifies(0, 0, 0, 0, 0, 0)
    assert v.ok and (v.length_ratio, v.time_ratio, v.memory_ratio) == (0.0, 0.0, 0.0)
    # A zero baseline cannot be matched by a positive measurement.
    v = qualifies(100, 100, 0.001, 0.0, 1, 10)
    assert not v.ok and v.time_ratio == math.inf and "time" in v.reason
    assert qualifies(3, 0, 0, 1, 0, 1).length_ratio == math.inf
    assert ratio(0, 0) == 0.0 and ratio(1, 0) == math.inf and ratio(1, 4) == 0.25


@pytest.mark.parametrize("bad", [-1, float("nan"), float("inf"), "1", None, True])
def test_bad_measurements_are_input_errors(bad):
    with pytest.raises(InputError, match="time_base"):
        qualifies(100, 100, 1, bad, 1, 10)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), "0.1", None])
def test_bad_thresholds_are_config_errors(bad):
    with pytest.raises(InputError, match="theta_memory"):
        qualifies(100, 100, 1, 10, 1, 10, theta_memory=bad)
