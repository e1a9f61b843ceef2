"""Barrier extraction and the scaled prompt view (illm_planner.guidance.barriers)."""

import itertools

import numpy as np
import pytest

from illm_planner.core.errors import InputError, MapError
from illm_planner.core.grid import Grid
from illm_planner.guidance.barriers import Barriers, PromptMap, barriers_from_grid, pool_blocked, prompt_view


def cell_sets(bar):
    """Each segment as a frozenset of (x, y) cells, horizontal first."""
    out = []
    for y, x0, x1 in bar.horizontal.tolist():
        out.append(frozenset((x, y) for x in range(x0, x1 + 1)))
    for x, y0, y1 in bar.vertical.tolist():
        out.append(frozenset((x, y) for y in range(y0, y1 + 1)))
    return out


def assert_valid(blocked, bar):
    """The two contract properties, checked cell by cell."""
    sets = cell_sets(bar)
    union = set().union(*sets) if sets else set()
    expected = {(int(x), int(y)) for y, x in zip(*np.nonzero(blocked))}
    assert union == expected
    for i, j in itertools.permutations(range(len(sets)), 2):
        assert not sets[i] <= sets[j], f"segment {i} lies inside segment {j}"
    # Every segment is a run of obstacle cells (mask() agrees with the union).
    assert np.array_equal(bar.mask(blocked.shape), blocked)


def draw(shape, horizontal=(), vertical=()):
    b = np.zeros(shape, dtype=bool)
    for y, x0, x1 in horizontal:
        b[y, x0:x1 + 1] = True
    for x, y0, y1 in vertical:
        b[y0:y1 + 1, x] = True
    return b


def reference(blocked):
    """The ownership rule written as plain loops, for comparison."""
    h, w = blocked.shape
    hrun, vrun = {}, {}
    for y in range(h):
        x = 0
        while x < w:
            if blocked[y, x]:
                x0 = x
                while x < w and blocked[y, x]:
                    x += 1
                for c in range(x0, x):
                    hrun[(c, y)] = (y, x0, x - 1)
            x += 1
    for x in range(w):
        y = 0
        while y < h:
            if blocked[y, x]:
                y0 = y
                while y < h and blocked[y, x]:
                    y += 1
                for r in range(y0, y):
                    vrun[(x, r)] = (x, y0, y - 1)
            y += 1
    horizontal, vertical = set(), set()
    for cell, hr in hrun.items():
        vr = vrun[cell]
        if hr[2] - hr[1] >= vr[2] - vr[1]:
            horizontal.add(hr)
        else:
            vertical.add(vr)
    return sorted(map(list, horizontal)), sorted(map(list, vertical))


@pytest.mark.parametrize("seed", range(8))
def test_matches_the_loop_reference(seed):
    rng = np.random.default_rng(50 + seed)
    h, w = rng.integers(1, 25, size=2)
    blocked = rng.random((h, w)) < rng.uniform(0.05, 0.8)
    bar = barriers_from_grid(blocked)
    assert (bar.horizontal.tolist(), bar.vertical.tolist()) == reference(blocked)


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("density", [0.05, 0.3, 0.7])
def test_random_grids_cover_exactly_and_nest_nothing(seed, density):
    rng = np.random.default_rng(seed)
    h, w = rng.integers(1, 14, size=2)
    blocked = rng.random((h, w)) < density
    assert_valid(blocked, barriers_from_grid(blocked))


@pytest.mark.parametrize("seed", range(6))
def test_random_line_and_rectangle_maps(seed):
    rng = np.random.default_rng(100 + seed)
    b = np.zeros((30, 40), dtype=bool)
    for _ in range(12):
        x, y = rng.integers(0, 40), rng.integers(0, 30)
        if rng.random() < 0.2:
            b[y:y + rng.integers(1, 6), x:x + rng.integers(1, 6)] = True
        elif rng.random() < 0.5:
            b[y, x:x + rng.integers(1, 15)] = True
        else:
            b[y:y + rng.integers(1, 15), x] = True
    assert_valid(b, barriers_from_grid(b))


def test_crossing_lines_and_corners_come_back_as_drawn():
    horizontal = [[2, 1, 12], [9, 0, 6], [14, 3, 15]]
    vertical = [[4, 0, 12], [6, 9, 16], [17, 2, 7]]
    # (4,2) and (4,9) crossings, (6,9) a corner, (6,14) a crossing.
    b = draw((18, 20), horizontal, vertical)
    bar = barriers_from_grid(b)
    assert bar.horizontal.tolist() == horizontal
    assert bar.vertical.tolist() == vertical
    assert_valid(b, bar)


def test_collinear_touching_lines_merge():
    b = draw((6, 20), horizontal=[[1, 0, 4], [1, 5, 9], [1, 8, 13]], vertical=[[17, 0, 2], [17, 3, 5]])
    bar = barriers_from_grid(b)
    assert bar.horizontal.tolist() == [[1, 0, 13]]
    assert bar.vertical.tolist() == [[17, 0, 5]]


def test_t_junction_extends_the_stem_into_the_bar():
    b = draw((10, 10), horizontal=[[3, 0, 9]], vertical=[[5, 4, 8]])
    bar = barriers_from_grid(b)
    assert bar.horizontal.tolist() == [[3, 0, 9]]
    assert bar.vertical.tolist() == [[5, 3, 8]]


def test_isolated_cells_are_one_cell_horizontal_segments():
    b = np.zeros((5, 5), dtype=bool)
    b[0, 0] = b[2, 3] = b[4, 4] = True
    bar = barriers_from_grid(b)
    assert bar.horizontal.tolist() == [[0, 0, 0], [2, 3, 3], [4, 4, 4]]
    assert bar.vertical.shape == (0, 3)


@pytest.mark.parametrize("w,h", [(6, 3), (3, 6), (4, 4), (1, 5), (5, 1)])
def test_rectangle_becomes_its_rows_or_columns_whichever_fewer(w, h):
    b = np.zeros((10, 10), dtype=bool)
    b[2:2 + h, 1:1 + w] = True
    bar = barriers_from_grid(b)
    assert len(bar) == min(w, h)
    if w >= h:  # ties go to horizontal
        assert bar.horizontal.tolist() == [[y, 1, w] for y in range(2, 2 + h)]
    else:
        assert bar.vertical.tolist() == [[x, 2, 1 + h] for x in range(1, 1 + w)]
    assert_valid(b, bar)


def test_parallel_adjacent_lines_stay_lines():
    # Two touching horizontal lines must not sprout many 2-cell vertical stubs.
    b = draw((6, 20), horizontal=[[2, 0, 14], [3, 5, 19]])
    bar = barriers_from_grid(b)
    assert bar.horizontal.tolist() == [[2, 0, 14], [3, 5, 19]]
    assert bar.vertical.shape == (0, 3)


def test_empty_and_full_maps():
    assert len(barriers_from_grid(np.zeros((4, 7), dtype=bool))) == 0
    full = barriers_from_grid(np.ones((4, 7), dtype=bool))
    assert full.horizontal.tolist() == [[y, 0, 6] for y in range(4)]
    assert full.vertical.shape == (0, 3)


def test_runs_do_not_wrap_across_rows():
    b = np.zeros((3, 4), dtype=bool)
    b[0, 2:] = True
    b[1, :2] = True  # flat indices 2,3,4,5 are consecutive
    bar = barriers_from_grid(b)
    assert bar.horizontal.tolist() == [[0, 2, 3], [1, 0, 1]]


def test_accepts_a_grid_and_rejects_bad_masks():
    b = draw((5, 5), horizontal=[[1, 0, 3]])
    assert barriers_from_grid(Grid.from_blocked(b)) == barriers_from_grid(b)
    with pytest.raises(MapError, match="boolean"):
        barriers_from_grid(b.astype(np.int8))
    with pytest.raises(MapError, match="2-D"):
        barriers_from_grid(np.zeros(5, dtype=bool))
    with pytest.raises(MapError, match="2-D"):
        barriers_from_grid(np.zeros((0, 5), dtype=bool))


def test_barriers_are_immutable_and_validated():
    bar = Barriers([[1, 2, 3]], [])
    assert bar.horizontal.dtype == np.int32 and bar.vertical.shape == (0, 3)
    with pytest.raises(ValueError):
        bar.horizontal[0, 0] = 9
    with pytest.raises(InputError, match="ends before it starts"):
        Barriers([[1, 5, 3]], [])
    with pytest.raises(InputError, match=r"shape \(K, 3\)"):
        Barriers([[1, 2]], [])
    with pytest.raises(InputError, match="negative"):
        Barriers([], [[-1, 0, 3]])
    with pytest.raises(MapError, match="outside"):
        bar.mask((2, 2))
    assert repr(bar) == "Barriers(horizontal=1, vertical=0)"


# -- prompt view ---------------------------------------------------------------

@pytest.mark.parametrize("shape,extent,scale", [
    ((10, 10), 10, 1), ((10, 11), 10, 2), ((21, 10), 10, 3), ((20, 20), 10, 2),
    ((4000, 4000), 500, 8), ((4001, 100), 500, 9), ((1, 1), 1, 1),
])
def test_scale_is_the_smallest_that_fits(shape, extent, scale):
    pm = prompt_view(np.zeros(shape, dtype=bool), max_extent=extent)
    assert pm.scale == scale
    h, w = shape
    assert pm.size == (-(-w // scale), -(-h // scale))
    assert max(pm.size) <= extent
    if scale > 1:
        assert max(-(-w // (scale - 1)), -(-h // (scale - 1))) > extent


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("s", [1, 2, 3, 5])
def test_pooling_matches_block_any(seed, s):
    rng = np.random.default_rng(seed)
    h, w = rng.integers(1, 17, size=2)
    b = rng.random((h, w)) < 0.1
    pooled = pool_blocked(b, s)
    hc, wc = -(-h // s), -(-w // s)
    assert pooled.shape == (hc, wc)
    for py in range(hc):
        for px in range(wc):
            assert pooled[py, px] == b[py * s:(py + 1) * s, px * s:(px + 1) * s].any()


def test_prompt_barriers_describe_the_pooled_grid():
    b = draw((40, 50), horizontal=[[10, 0, 30], [31, 20, 49]], vertical=[[40, 0, 25]])
    pm = prompt_view(b, max_extent=10, max_segments=None)
    assert pm.scale == 5 and pm.dropped == 0
    assert np.array_equal(pm.barriers.mask(pm.pooled.shape), pm.pooled)
    assert pm.barriers.horizontal.tolist() == [[2, 0, 6], [6, 4, 9]]
    # Pooled, the vertical wall (rows 0..5) ends on the lower bar's row 6: a T.
    assert pm.barriers.vertical.tolist() == [[8, 0, 6]]


def test_cell_mapping_round_trips():
    pm = prompt_view(np.zeros((23, 17), dtype=bool), max_extent=5)
    assert pm.scale == 5 and pm.size == (4, 5)
    for px in range(4):
        for py in range(5):
            fx, fy = pm.from_prompt(px, py)
            assert 0 <= fx < 17 and 0 <= fy < 23
            assert pm.to_prompt(fx, fy) == (px, py)
    assert pm.from_prompt(0, 0) == (2, 2)
    # The last column block holds fine x 15..16 only: its centre is 15.
    assert pm.from_prompt(3, 4) == (15, 21)
    assert pm.to_prompt(16, 22) == (3, 4)


def test_from_prompt_rounds_and_clips_answers():
    pm = prompt_view(np.zeros((20, 20), dtype=bool), max_extent=4)
    assert pm.scale == 5
    assert pm.from_prompt(1.4, 1.6) == (7, 12)
    assert pm.from_prompt(-3, 99) == (2, 17)
    xs, ys = pm.from_prompt([0, 3], [3, 0])
    assert xs.tolist() == [2, 17] and ys.tolist() == [17, 2]
    with pytest.raises(InputError, match="not finite"):
        pm.from_prompt(float("nan"), 1)


def test_to_prompt_rejects_off_map_cells():
    pm = prompt_view(np.zeros((20, 20), dtype=bool), max_extent=4)
    with pytest.raises(InputError, match="off the 20 x 20 map"):
        pm.to_prompt(20, 0)
    with pytest.raises(InputError, match="not an integer"):
        pm.to_prompt(1.5, 0)
    px, py = pm.to_prompt(np.array([0, 19]), np.array([5, 9]))
    assert px.tolist() == [0, 3] and py.tolist() == [1, 1]


def test_segment_budget_keeps_the_longest():
    b = draw((20, 30), horizontal=[[0, 0, 9], [5, 0, 2], [10, 3, 25]], vertical=[[28, 2, 19], [15, 12, 13]])
    b[18, 2] = True
    full = prompt_view(b, max_extent=30, max_segments=None)
    assert full.total_segments == 6 and full.dropped == 0
    pm = prompt_view(b, max_extent=30, max_segments=3)
    assert pm.dropped == 3 and pm.total_segments == 6 and len(pm.barriers) == 3
    assert pm.barriers.horizontal.tolist() == [[0, 0, 9], [10, 3, 25]]
    assert pm.barriers.vertical.tolist() == [[28, 2, 19]]
    none = prompt_view(b, max_extent=30, max_segments=0)
    assert len(none.barriers) == 0 and none.dropped == 6


def test_query_is_plain_json_ready_data():
    b = draw((20, 20), horizontal=[[10, 0, 14]])
    pm = prompt_view(b, max_extent=10)
    q = pm.query((1, 1), (19, 19))
    assert q == {"start": [0, 0], "goal": [9, 9], "size": [10, 10], "horizontal": [[5, 0, 7]], "vertical": []}
    assert all(type(v) is int for v in q["start"] + q["horizontal"][0])


def test_prompt_view_on_a_grid_is_memoised_and_read_only():
    g = Grid.from_blocked(draw((12, 12), vertical=[[3, 0, 8]]))
    a = prompt_view(g, max_extent=6)
    assert prompt_view(g, max_extent=6) is a
    assert prompt_view(g, max_extent=4) is not a
    assert isinstance(a, PromptMap) and not a.pooled.flags.writeable


@pytest.mark.parametrize("kwargs,match", [
    ({"max_extent": 0}, "max_extent"), ({"max_extent": 2.5}, "max_extent"),
    ({"max_segments": -1}, "max_segments"), ({"max_segments": True}, "max_segments"),
])
def test_prompt_view_rejects_bad_limits(kwargs, match):
    with pytest.raises(InputError, match=match):
        prompt_view(np.zeros((4, 4), dtype=bool), **kwargs)
