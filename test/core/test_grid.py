"""The grid model: values, obstacle policy, inflation, world <-> cell at cell centres."""

import math

import numpy as np
import pytest

from illm_planner.core.errors import MapError, OutOfBoundsError
from illm_planner.core.grid import Frame, Grid, inflate


def test_threshold_and_unknown_policy():
    v = np.array([[0, 64, 65, 100, -1]], dtype=np.int8)
    g = Grid(v)
    assert g.blocked.tolist() == [[False, False, True, True, True]]
    assert g.unknown.tolist() == [[False, False, False, False, True]]
    free_unknown = Grid(v, allow_unknown=True)
    assert free_unknown.blocked.tolist() == [[False, False, True, True, False]]
    assert free_unknown.values[0, 4] == -1  # unknown stays distinguishable
    assert free_unknown.describe_cell(4, 0) == "free"
    assert "unknown" in g.describe_cell(4, 0)
    assert "occupied" in g.describe_cell(2, 0)


def test_arrays_are_read_only():
    g = Grid(np.zeros((3, 3), dtype=np.int8))
    with pytest.raises(ValueError):
        g.blocked[0, 0] = True
    with pytest.raises(ValueError):
        g.values[0, 0] = 100


@pytest.mark.parametrize("values", [
    np.zeros((0, 3), dtype=np.int8),
    np.zeros(5, dtype=np.int8),
    np.array([[0, 120]], dtype=np.int8),
    np.array([[0, -2]], dtype=np.int8),
    np.array([[0, 300]]),
])
def test_bad_values_are_refused(values):
    with pytest.raises(MapError):
        Grid(values)


def test_inflation_is_a_euclidean_disk():
    b = np.zeros((9, 9), dtype=bool)
    b[4, 4] = True
    out = inflate(b, 2)
    ys, xs = np.nonzero(out)
    assert all((x - 4) ** 2 + (y - 4) ** 2 <= 4 for x, y in zip(xs, ys))
    assert out.sum() == 13  # the lattice points of a radius-2 disk
    assert Grid.from_blocked(b).blocked.sum() == 1
    assert Grid(np.where(b, 100, 0).astype(np.int8), inflation_radius=2).blocked.sum() == 13


def test_inflation_matches_brute_force_on_random_masks():
    rng = np.random.default_rng(3)
    for _ in range(20):
        b = rng.random((rng.integers(1, 25), rng.integers(1, 25))) < 0.15
        r = int(rng.integers(0, 4))
        ref = b.copy()
        for y, x in zip(*np.nonzero(b)):
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    if dx * dx + dy * dy <= r * r and 0 <= y + dy < b.shape[0] and 0 <= x + dx < b.shape[1]:
                        ref[y + dy, x + dx] = True
        assert (inflate(b, r) == ref).all()


def test_large_inflation_radii_use_a_distance_transform_with_the_same_disks(monkeypatch):
    import illm_planner.core.kernels as K
    from illm_planner.core.grid import STAMP_MAX_RADIUS
    rng = np.random.default_rng(5)
    b = rng.random((70, 90)) < 0.004
    b[35, 45] = True
    r = STAMP_MAX_RADIUS + 5
    ys, xs = np.mgrid[0:70, 0:90]
    ref = np.zeros_like(b)
    for y, x in zip(*np.nonzero(b)):
        ref |= (xs - x) ** 2 + (ys - y) ** 2 <= r * r
    stamped = np.zeros_like(b)
    K.stamp_disk(b, r, stamped)
    assert (stamped == ref).all()
    # Past STAMP_MAX_RADIUS no disk is stamped: the answer comes from the distance transform.
    monkeypatch.setattr(K, "stamp_disk", None)
    assert (inflate(b, r) == ref).all()


def test_world_cell_round_trip_at_cell_centres_with_yaw():
    f = Frame(resolution=0.05, origin_x=-3.0, origin_y=2.0, origin_yaw=math.pi / 6)
    g = Grid(np.zeros((40, 60), dtype=np.int8), frame=f)
    for x, y in [(0, 0), (59, 39), (17, 23)]:
        wx, wy = g.cell_to_world(x, y)
        assert g.world_to_cell(wx, wy) == (x, y)
    wx, wy = g.cell_to_world(0, 0)
    c, s = math.cos(math.pi / 6), math.sin(math.pi / 6)
    assert (wx, wy) == pytest.approx((-3.0 + 0.025 * c - 0.025 * s, 2.0 + 0.025 * s + 0.025 * c))


def test_off_map_and_non_cells_are_refused():
    g = Grid(np.zeros((4, 5), dtype=np.int8))
    with pytest.raises(OutOfBoundsError, match="off the map"):
        g.check_cell(5, 0, "goal")
    with pytest.raises(OutOfBoundsError, match="not an integer cell"):
        g.check_cell(float("nan"), 0, "start")
    with pytest.raises(OutOfBoundsError, match="not an integer cell"):
        g.check_cell(None, 0, "start")
    with pytest.raises(OutOfBoundsError, match="off the map"):
        g.world_to_cell(-0.01, 0.5)
    with pytest.raises(OutOfBoundsError, match="not a finite"):
        g.world_to_cell(float("inf"), 0.5)


@pytest.mark.parametrize("bad", [dict(resolution=0.0), dict(resolution=float("nan")), dict(origin_x=float("inf"))])
def test_bad_frames_are_refused(bad):
    with pytest.raises(MapError):
        Frame(**bad)


# -- absurd frames and far points (issue 12, item 11) ----------------------------------

def test_an_absurd_origin_is_refused_with_its_value():
    from illm_planner.core.grid import MAX_ORIGIN_M
    for kw in ({"origin_x": 1e308}, {"origin_y": -1e10}):
        with pytest.raises(MapError, match="origin_. .* m is beyond"):
            Frame(**kw)
    Frame(origin_x=-MAX_ORIGIN_M, origin_y=5e6)      # UTM-scale origins stay fine


@pytest.mark.parametrize("frame, point", [
    (Frame(resolution=0.05), (1e308, 0.0)),
    (Frame(resolution=1e-300), (1.0, 1.0)),
    (Frame(resolution=0.05, origin_x=-1e9), (1e308, -1e308)),
])
def test_world_to_cell_of_a_point_too_far_to_index_is_off_the_map(frame, point):
    g = Grid(np.zeros((4, 4), np.int8), frame=frame)
    with pytest.raises(OutOfBoundsError, match="off the map"):
        g.world_to_cell(*point, "start")
