"""msg_adapters: conversions and validation without any node or executor."""

import array
import math
import threading

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Quaternion
from visualization_msgs.msg import Marker

from illm_planner.core.errors import InputError, MapError, OutOfBoundsError
from illm_planner.core.grid import Frame, Grid
from illm_planner.guidance.llm_source import LLMCall
from illm_planner.planner import PlanResult
from msg_adapters import (
    DIAGNOSTIC_NAME,
    FrameMismatchError,
    cell_from_pose,
    cells_from_path,
    diagnostics_from_failure,
    diagnostics_from_result,
    grid_from_occupancy_grid,
    markers_from_waypoints,
    occupancy_grid_from_grid,
    path_from_cells,
    quaternion_from_yaw,
    yaw_from_quaternion,
)


def make_msg(values, *, res=0.5, ox=1.0, oy=-2.0, yaw=0.0, frame="map"):
    values = np.asarray(values, dtype=np.int8)
    return occupancy_grid_from_grid(Grid(values, frame=Frame(res, ox, oy, yaw, frame)), Time(sec=3))


def pose(x, y, frame="map", yaw=None, q=None):
    p = PoseStamped()
    p.header.frame_id = frame
    p.pose.position.x = float(x)
    p.pose.position.y = float(y)
    if q is not None:
        p.pose.orientation = q
    elif yaw is not None:
        p.pose.orientation = quaternion_from_yaw(yaw)
    return p


def yaw_of(q):
    return yaw_from_quaternion(q)


def angle_diff(a, b):
    return abs(math.atan2(math.sin(a - b), math.cos(a - b)))


VALUES = np.array([[0, 0, 100, -1],
                   [0, 50, 70, 0],
                   [0, 0, 0, 0]], dtype=np.int8)


# --------------------------------------------------------------------------- OccupancyGrid -> Grid
class TestGridFromOccupancyGrid:
    def test_round_trip_keeps_values_frame_and_stamp(self):
        msg = make_msg(VALUES, res=0.05, ox=-3.5, oy=2.25, yaw=0.4, frame="world")
        assert msg.info.width == 4 and msg.info.height == 3
        assert msg.header.stamp.sec == 3 and msg.info.map_load_time.sec == 3
        g = grid_from_occupancy_grid(msg)
        np.testing.assert_array_equal(g.values, VALUES)
        assert g.frame.frame_id == "world"
        assert g.frame.resolution == pytest.approx(0.05)
        assert (g.frame.origin_x, g.frame.origin_y) == (-3.5, 2.25)
        assert g.frame.origin_yaw == pytest.approx(0.4)

    def test_policy_is_passed_to_the_grid(self):
        msg = make_msg(VALUES)
        g = grid_from_occupancy_grid(msg)
        # default threshold 65 and unknown blocked
        assert g.blocked.tolist() == [[False, False, True, True],
                                      [False, False, True, False],
                                      [False, False, False, False]]
        g2 = grid_from_occupancy_grid(msg, occupied_threshold=50, allow_unknown=True)
        assert g2.blocked.tolist() == [[False, False, True, False],
                                       [False, True, True, False],
                                       [False, False, False, False]]
        g3 = grid_from_occupancy_grid(msg, inflation_radius=1)
        assert g3.blocked[0, 1] and g3.blocked[1, 3] and not g3.blocked[2, 0]

    def test_grid_is_independent_of_the_message_buffer(self):
        msg = make_msg(VALUES)
        g = grid_from_occupancy_grid(msg)
        msg.data[0] = 100
        assert g.values[0, 0] == 0
        assert not g.values.flags.writeable

    def test_data_as_plain_list_is_accepted(self):
        msg = make_msg(VALUES)
        msg.data = [int(v) for v in VALUES.ravel()]
        np.testing.assert_array_equal(grid_from_occupancy_grid(msg).values, VALUES)

    def test_row_zero_is_at_the_origin(self):
        # Row 0 of data is the bottom row: cell (2, 0) is the 100 of the first row.
        g = grid_from_occupancy_grid(make_msg(VALUES, res=1.0, ox=0.0, oy=0.0))
        assert g.world_to_cell(2.5, 0.5) == (2, 0)
        assert g.values[0, 2] == 100

    def test_origin_yaw_is_honoured(self):
        # yaw 90 deg: the grid's x axis points along world +y.
        g = grid_from_occupancy_grid(make_msg(VALUES, res=1.0, ox=10.0, oy=20.0, yaw=math.pi / 2))
        wx, wy = g.cell_to_world(0, 0)
        assert (wx, wy) == (pytest.approx(9.5), pytest.approx(20.5))
        wx, wy = g.cell_to_world(3, 0)
        assert (wx, wy) == (pytest.approx(9.5), pytest.approx(23.5))
        assert g.world_to_cell(8.2, 23.9) == (3, 1)

    def test_size_mismatch_names_the_fields(self):
        msg = make_msg(VALUES)
        msg.data = array.array("b", [0] * 11)
        with pytest.raises(MapError, match=r"len\(data\).*4 \* 3 = 12, got 11"):
            grid_from_occupancy_grid(msg)

    @pytest.mark.parametrize("w,h", [(0, 3), (4, 0), (0, 0)])
    def test_empty_size_is_refused(self, w, h):
        msg = make_msg(VALUES)
        msg.info.width, msg.info.height = w, h
        msg.data = array.array("b")
        with pytest.raises(MapError, match=r"info.width and info.height must be > 0"):
            grid_from_occupancy_grid(msg)

    @pytest.mark.parametrize("res", [0.0, -0.05, float("nan"), float("inf")])
    def test_bad_resolution(self, res):
        msg = make_msg(VALUES)
        msg.info.resolution = res
        with pytest.raises(MapError, match=r"info.resolution must be finite and > 0, got"):
            grid_from_occupancy_grid(msg)

    @pytest.mark.parametrize("axis", ["x", "y", "z"])
    def test_non_finite_origin(self, axis):
        msg = make_msg(VALUES)
        setattr(msg.info.origin.position, axis, float("nan"))
        with pytest.raises(MapError, match=rf"info.origin.position.{axis} must be finite, got nan"):
            grid_from_occupancy_grid(msg)

    @pytest.mark.parametrize("q,match", [
        (Quaternion(x=0.0, y=0.0, z=0.0, w=0.0), "not a normalised quaternion"),
        (Quaternion(x=0.0, y=0.0, z=0.5, w=0.5), "not a normalised quaternion"),
        (Quaternion(x=0.0, y=0.0, z=float("nan"), w=1.0), "non-finite component"),
        (Quaternion(x=math.sin(0.2), y=0.0, z=0.0, w=math.cos(0.2)), "not a rotation about z"),
    ])
    def test_bad_orientation(self, q, match):
        msg = make_msg(VALUES)
        msg.info.origin.orientation = q
        with pytest.raises(MapError, match=rf"info.origin.orientation .*{match}"):
            grid_from_occupancy_grid(msg)

    @pytest.mark.parametrize("bad", [101, 127, -2, -128])
    def test_values_out_of_range(self, bad):
        msg = make_msg(VALUES)
        msg.data[5] = bad
        with pytest.raises(MapError, match=rf"-1..100, got {bad} at index 5 \(cell x=1, y=1\)"):
            grid_from_occupancy_grid(msg)

    def test_empty_frame_id(self):
        msg = make_msg(VALUES)
        msg.header.frame_id = ""
        with pytest.raises(MapError, match="header.frame_id is empty"):
            grid_from_occupancy_grid(msg)

    def test_map_error_is_an_input_error(self):
        assert issubclass(MapError, InputError) and issubclass(MapError, ValueError)


def test_quaternion_yaw_round_trip():
    for yaw in (-3.0, -1.0, 0.0, 0.5, math.pi / 2, 3.0):
        assert angle_diff(yaw_from_quaternion(quaternion_from_yaw(yaw)), yaw) < 1e-12
    # a slightly denormalised quaternion (YAML rounding) still gives its yaw
    q = quaternion_from_yaw(1.0)
    q.z *= 1.0004
    assert yaw_from_quaternion(q) == pytest.approx(1.0, abs=1e-3)


# --------------------------------------------------------------------------- PoseStamped -> cell
class TestCellFromPose:
    grid = Grid(np.zeros((4, 6), dtype=np.int8), frame=Frame(0.5, 1.0, -2.0, 0.0, "map"))

    def test_cell_of_a_pose(self):
        assert cell_from_pose(pose(1.1, -1.9), self.grid, "start") == (0, 0)
        assert cell_from_pose(pose(3.99, -0.01), self.grid, "start") == (5, 3)

    def test_empty_frame_means_the_map_frame(self):
        assert cell_from_pose(pose(2.3, -1.2, frame=""), self.grid, "goal") == (2, 1)

    def test_other_frame_is_refused_naming_both_frames(self):
        with pytest.raises(FrameMismatchError) as info:
            cell_from_pose(pose(2.3, -1.2, frame="odom"), self.grid, "goal")
        assert "'odom'" in str(info.value) and "'map'" in str(info.value) and "goal" in str(info.value)
        assert isinstance(info.value, InputError)

    @pytest.mark.parametrize("x,y", [(0.99, -1.0), (4.0, -1.0), (2.0, -2.01), (2.0, 0.0),
                                     (float("nan"), 0.0), (float("inf"), -1.0)])
    def test_off_map(self, x, y):
        with pytest.raises(OutOfBoundsError, match="start"):
            cell_from_pose(pose(x, y), self.grid, "start")

    def test_rotated_offset_map(self):
        g = Grid(np.zeros((4, 6), dtype=np.int8), frame=Frame(0.05, 2.0, 3.0, math.pi / 2, "map"))
        # cell (5, 1): centre at grid coords (0.275, 0.075) -> world (2 - 0.075, 3 + 0.275)
        assert cell_from_pose(pose(1.925, 3.275), g, "goal") == (5, 1)
        with pytest.raises(OutOfBoundsError):
            cell_from_pose(pose(2.1, 3.1), g, "goal")  # would be inside for yaw 0


# --------------------------------------------------------------------------- cells -> Path
class TestPathFromCells:
    grid = Grid(np.zeros((5, 5), dtype=np.int8), frame=Frame(1.0, 0.0, 0.0, 0.0, "map"))

    def test_positions_frames_and_orientations(self):
        cells = [(0, 0), (1, 1), (2, 1), (2, 2)]
        start = pose(0.2, 0.3, yaw=2.0)
        goal = pose(2.7, 2.6, yaw=-1.0)
        path = path_from_cells(np.array(cells, dtype=np.int32), self.grid, start, goal, Time(sec=7, nanosec=5))
        assert path.header.frame_id == "map" and path.header.stamp.sec == 7
        assert len(path.poses) == 4
        assert all(p.header.frame_id == "map" and p.header.stamp.nanosec == 5 for p in path.poses)
        xy = [(p.pose.position.x, p.pose.position.y) for p in path.poses]
        assert xy == [(0.2, 0.3), (1.5, 1.5), (2.5, 1.5), (2.7, 2.6)]
        yaws = [yaw_of(p.pose.orientation) for p in path.poses]
        assert yaws[0] == pytest.approx(math.pi / 4)  # along the path: cell (0, 0) -> (1, 1)
        assert yaws[1] == pytest.approx(0.0)
        assert yaws[2] == pytest.approx(math.atan2(1.1, 0.2))
        assert yaws[3] == pytest.approx(-1.0)  # the goal's own orientation
        assert cells_from_path(path, self.grid) == cells

    def test_orientation_follows_the_rotated_map(self):
        # yaw 90 deg: moving +x in cells is moving +y in the world.
        g = Grid(np.zeros((3, 5), dtype=np.int8), frame=Frame(0.05, 1.0, 2.0, math.pi / 2, "map"))
        cells = [(0, 1), (1, 1), (2, 1), (3, 1), (3, 2)]
        sx, sy = g.cell_to_world(0, 1)
        gx, gy = g.cell_to_world(3, 2)
        path = path_from_cells(cells, g, pose(sx, sy), pose(gx, gy, q=Quaternion(w=1.0)))
        yaws = [yaw_of(p.pose.orientation) for p in path.poses]
        for y in yaws[:3]:
            assert angle_diff(y, math.pi / 2) < 1e-9
        assert angle_diff(yaws[3], math.pi) < 1e-9  # +y in cells is -x in the world
        assert yaws[4] == pytest.approx(0.0)
        for p, c in zip(path.poses[1:-1], cells[1:-1]):
            assert (p.pose.position.x, p.pose.position.y) == pytest.approx(g.cell_to_world(*c))

    def test_the_first_pose_faces_along_the_path_from_anywhere_in_the_start_cell(self):
        """Issue 18 item 12: from the start cell's corner the first pose faced 45 degrees off (135 for 180)."""
        g = Grid(np.zeros((10, 10), dtype=np.int8), frame=Frame(0.05, 0.0, 0.0, 0.0, "map"))
        cells = [(4, 4), (3, 4), (2, 4), (1, 4)]          # straight towards -x
        for start in [(0.2, 0.2), (0.2, 0.2499), (0.2499, 0.2), (0.225, 0.225)]:
            path = path_from_cells(cells, g, pose(*start), pose(0.075, 0.225, yaw=math.pi))
            assert (path.poses[0].pose.position.x, path.poses[0].pose.position.y) == start
            assert angle_diff(yaw_of(path.poses[0].pose.orientation), math.pi) < 1e-9, start

    @pytest.mark.parametrize("q, unit", [((1e308, 1e308, 0.0, 0.0), (0.5 ** 0.5, 0.5 ** 0.5, 0.0, 0.0)),
                                         ((0.0, 0.0, -1e-200, 1e-200), (0.0, 0.0, -(0.5 ** 0.5), 0.5 ** 0.5)),
                                         ((0.0, 0.0, 3e300, 4e300), (0.0, 0.0, 0.6, 0.8))])
    def test_an_extreme_goal_quaternion_is_normalised_without_overflow(self, q, unit):
        """Issue 18 item 11: (1e308, 1e308, 0, 0) came back as (0, 0, 0, 0)."""
        goal = pose(2.5, 1.5, q=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
        last = path_from_cells([(0, 0), (1, 1), (2, 1)], self.grid, pose(0.5, 0.5), goal).poses[-1]
        o = last.pose.orientation
        assert (o.x, o.y, o.z, o.w) == pytest.approx(unit)

    def test_goal_moved_by_tolerance_ends_at_the_reached_cell(self):
        cells = [(0, 0), (1, 0), (2, 0)]
        goal = pose(3.4, 0.6, yaw=0.7)  # in cell (3, 0); the plan stopped at (2, 0)
        path = path_from_cells(cells, self.grid, pose(0.5, 0.5), goal)
        last = path.poses[-1].pose
        assert (last.position.x, last.position.y) == (2.5, 0.5)
        assert yaw_of(last.orientation) == pytest.approx(0.7)

    def test_single_cell_path_has_start_and_goal(self):
        path = path_from_cells([(1, 1)], self.grid, pose(1.1, 1.2), pose(1.9, 1.2, yaw=0.3))
        assert [(p.pose.position.x, p.pose.position.y) for p in path.poses] == [(1.1, 1.2), (1.9, 1.2)]
        assert yaw_of(path.poses[0].pose.orientation) == pytest.approx(0.0)
        assert yaw_of(path.poses[1].pose.orientation) == pytest.approx(0.3)

    def test_start_equal_to_goal_takes_the_goal_orientation(self):
        path = path_from_cells([(1, 1)], self.grid, pose(1.5, 1.5), pose(1.5, 1.5, yaw=1.2))
        assert [yaw_of(p.pose.orientation) for p in path.poses] == [pytest.approx(1.2)] * 2

    def test_no_cells(self):
        with pytest.raises(InputError):
            path_from_cells(np.zeros((0, 2), dtype=np.int32), self.grid, pose(0, 0), pose(1, 1))

    def test_a_pose_where_the_path_stands_still_faces_the_next_move(self):
        # Repeated points (zero-length segments) in the middle and at the end.
        cells = [(0, 0), (1, 0), (1, 0), (1, 0), (1, 1), (2, 2), (2, 2)]
        path = path_from_cells(cells, self.grid, pose(0.5, 0.5), pose(2.5, 2.5, yaw=-2.0))
        yaws = [yaw_of(p.pose.orientation) for p in path.poses]
        assert yaws[:5] == pytest.approx([0.0, math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 4])
        assert yaws[5:] == pytest.approx([-2.0, -2.0])  # nothing moves after (2, 2): the goal's orientation
        # Without a goal orientation the still end keeps the last move's heading.
        no_q = pose(2.5, 2.5, q=Quaternion(x=0.0, y=0.0, z=0.0, w=0.0))
        yaws = [yaw_of(p.pose.orientation) for p in path_from_cells(cells, self.grid, pose(0.5, 0.5), no_q).poses]
        assert yaws[4:] == pytest.approx([math.pi / 4] * 3)

    def test_building_a_long_path_runs_no_garbage_collection(self):
        """Issue 17 item 4: collections inside the build scanned its ~6 objects a pose (80-110 ms full ones).

        What is left is the one young-generation collection the first allocation after
        the build makes (the old builder ran 143 here, of every generation).
        """
        import gc

        cells = np.stack([np.arange(20000) % 5, np.arange(20000) // 4000], axis=1)
        start, goal = pose(0.5, 0.5), pose(0.5, 4.5)
        collections = []

        def count(phase, info):
            if phase == "start":
                collections.append(info["generation"])

        assert gc.isenabled()
        gc.collect()  # the young generation empty: what collects now is the build's own allocations
        gc.callbacks.append(count)
        try:
            path = path_from_cells(cells, self.grid, start, goal)
            during = list(collections)
            assert gc.isenabled()  # as it found it
            gc.disable()
            path_from_cells(cells[:10], self.grid, start, goal)
            assert not gc.isenabled()  # a program running without the collector keeps it off
        finally:
            gc.enable()
            gc.callbacks.remove(count)
        assert len(path.poses) == 20000
        assert during in ([], [0])

    def test_overlapping_builds_keep_the_collector_paused_until_the_last_ends(self):
        """Builds run at once (GetPlan, two Nav2 goal workers) and the collector is one per process.

        Each build restoring what it had read let the first to end switch the collector back on
        under the second, and an interleaving of the read and the disable left it off for good.
        """
        import gc

        from msg_adapters.poses import _collector_paused
        assert gc.isenabled()
        first, second = _collector_paused(), _collector_paused()
        try:
            first.__enter__()
            second.__enter__()
            first.__exit__(None, None, None)
            assert not gc.isenabled()  # the second build is still inside its pause
            second.__exit__(None, None, None)
            assert gc.isenabled()  # the last to end restores what the first found
        finally:
            gc.enable()
        errors = []

        def build_many():
            try:
                for _ in range(300):
                    with _collector_paused():
                        pass
            except Exception as exc:  # noqa: BLE001 - reported below
                errors.append(exc)
        threads = [threading.Thread(target=build_many) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        assert not errors and gc.isenabled()


# --------------------------------------------------------------------------- markers
def test_markers_from_waypoints():
    g = Grid(np.zeros((10, 10), dtype=np.int8), frame=Frame(0.1, 1.0, 1.0, 0.0, "map"))
    arr = markers_from_waypoints([(1, 1), (2, 2), (12, 3)], [(1, 1), (2, 2)], [(2, 2)], g, Time(sec=9))
    m = arr.markers
    assert len(m) == 4
    assert m[0].action == Marker.DELETEALL
    assert [x.ns for x in m[1:]] == ["raw", "valid", "selected"]
    assert all(x.type == Marker.SPHERE_LIST and x.action == Marker.ADD for x in m[1:])
    assert all(x.header.frame_id == "map" and x.header.stamp.sec == 9 for x in m)
    assert [len(x.points) for x in m[1:]] == [3, 2, 1]
    colours = {(x.color.r, x.color.g, x.color.b) for x in m[1:]}
    assert len(colours) == 3 and all(x.color.a > 0 for x in m[1:])
    assert len({x.id for x in m[1:]}) == 3
    p = m[3].points[0]
    assert (p.x, p.y) == (pytest.approx(1.25), pytest.approx(1.25))
    assert m[1].points[2].x == pytest.approx(2.25)  # an off-map raw waypoint is still drawn
    assert all(x.scale.x > 0 for x in m[1:])


def test_markers_without_waypoints():
    g = Grid(np.zeros((3, 3), dtype=np.int8))
    m = markers_from_waypoints([], [], [], g).markers
    assert len(m) == 4 and all(len(x.points) == 0 for x in m[1:])


# --------------------------------------------------------------------------- diagnostics
def plan_result(**changes) -> PlanResult:
    """A PlanResult as the planner returns one, with ``changes``."""
    path = np.array([[0, 0], [1, 1], [2, 1]], np.int32)
    base = dict(path=path, length=2.414, goal=(2, 1), source="coarse", fallback=None,
                waypoints_raw=[(1, 1), (5, 5), (9, 9)], waypoints_valid=[(1, 1), (5, 5)],
                waypoints_selected=[(1, 1)], dropped={"off_map": 1}, llm_ms=None, search_ms=1.25,
                expansions=42, memory_bytes=1000, node_memory_bytes=500, vertices=path)
    return PlanResult(**dict(base, **changes))


def test_diagnostics_from_result():
    arr = diagnostics_from_result(plan_result(), Time(sec=4), resolution=0.05)
    assert arr.header.stamp.sec == 4 and len(arr.status) == 1
    st = arr.status[0]
    assert st.name == DIAGNOSTIC_NAME and st.level == DiagnosticStatus.OK
    kv = {v.key: v.value for v in st.values}
    assert kv["source"] == "coarse" and kv["fallback"] == ""
    assert (kv["waypoints_raw"], kv["waypoints_valid"], kv["waypoints_selected"]) == ("3", "2", "1")
    assert kv["llm_ms"] == "n/a" and float(kv["search_ms"]) == 1.25 and kv["expansions"] == "42"
    assert float(kv["length_cells"]) == pytest.approx(2.414) and float(kv["length_m"]) == pytest.approx(0.121, abs=1e-3)
    assert kv["path_cells"] == "3" and kv["dropped"] == "off_map=1"


def test_diagnostics_with_fallback_warns():
    st = diagnostics_from_result(plan_result(source="coarse", fallback="llm timeout", llm_ms=30000.0)).status[0]
    assert st.level == DiagnosticStatus.WARN and "llm timeout" in st.message
    kv = {v.key: v.value for v in st.values}
    assert kv["fallback"] == "llm timeout" and float(kv["llm_ms"]) == 30000.0 and "length_m" not in kv


def test_diagnostics_carry_the_llm_step_also_after_a_fallback():
    call = LLMCall(examples_used=3, examples_available=10, max_tokens=900, response_format="json_object_schema",
                   reply="x" * 2000, prompt_tokens=4000, completion_tokens=900, finish_reason="length",
                   points=[(1, 2), (3, 4)], dropped={"off_map": 1}, prompt_throughput=61.25,
                   throughput_measured=True, time_budget_tokens=918, expected_prompt_s=14.2,
                   answer_throughput=28.94, answer_points=5)
    res = plan_result(source="coarse", fallback="LLM failed: cut off", llm_ms=900.0, llm=call)
    kv = {v.key: v.value for v in diagnostics_from_result(res).status[0].values}
    assert kv["llm_examples_used"] == "3/10" and kv["llm_prompt_tokens"] == "4000"
    assert kv["llm_completion_tokens"] == "900" and kv["llm_finish_reason"] == "length"
    assert kv["llm_response_format"] == "json_object_schema" and kv["llm_max_tokens"] == "900"
    assert kv["llm_waypoints"] == "2" and kv["llm_dropped"] == "off_map=1"
    assert (kv["llm_prompt_throughput"], kv["llm_time_budget_tokens"], kv["llm_expected_prompt_s"]) == \
        ("61.2", "918", "14.2")
    assert (kv["llm_answer_throughput"], kv["llm_answer_points"]) == ("28.94", "5")
    assert kv["llm_reply"].startswith("xxx") and len(kv["llm_reply"]) < 600
    # No LLM asked: no llm_ keys.
    assert not any(k.startswith("llm_") and k != "llm_ms" for k in
                   (v.key for v in diagnostics_from_result(plan_result()).status[0].values))


def test_diagnostics_from_failure():
    st = diagnostics_from_failure("NoPathError: no path").status[0]
    assert st.level == DiagnosticStatus.ERROR and "no path" in st.message


def test_path_messages_are_ordinary_messages():
    """The fast construction gives messages equal to public-constructor ones that (de)serialise."""
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message, serialize_message

    from msg_adapters import poses

    g = Grid(np.zeros((6, 6), dtype=np.int8), frame=Frame(0.5, -1.0, 2.0, 0.2, "map"))
    path = path_from_cells([(0, 0), (1, 1), (2, 1), (3, 2)], g, pose(-0.8, 2.2), pose(0.9, 3.3, yaw=0.5),
                           Time(sec=11, nanosec=3))
    back = deserialize_message(serialize_message(path), Path)
    assert back == path
    for p in path.poses:
        q = p.pose.orientation
        ref, = poses._poses_public(p.header.frame_id, p.header.stamp, [p.pose.position.x], [p.pose.position.y],
                                   [p.pose.position.z], [q.x], [q.y], [q.z], [q.w])
        assert p == ref and isinstance(p, PoseStamped) and repr(p) == repr(ref)
        assert p.header.stamp.sec == 11 and p.header.frame_id == "map"
        assert math.isclose(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0)
    assert poses._build_poses is poses._poses_slots  # the fast builder passed its check here
    # Poses are independent messages: changing one leaves the others alone.
    path.poses[1].pose.position.x = 99.0
    path.poses[1].header.frame_id = "other"
    assert path.poses[2].pose.position.x != 99.0 and path.poses[2].header.frame_id == "map"


# --------------------------------------------------------------------------- hostile requests (issue 12, item 11)
class TestHostileRequests:
    grid = Grid(np.zeros((5, 5), dtype=np.int8), frame=Frame(1.0, 0.0, 0.0, 0.0, "map"))

    @pytest.mark.parametrize("q", [Quaternion(x=0.0, y=0.0, z=float("nan"), w=1.0),
                                   Quaternion(x=0.0, y=0.0, z=0.0, w=float("inf"))], ids=["nan", "inf"])
    def test_a_non_finite_goal_orientation_is_refused(self, q):
        with pytest.raises(InputError, match="goal orientation .*not finite"):
            cell_from_pose(pose(2.5, 2.5, q=q), self.grid, "goal")

    def test_a_non_finite_height_is_refused(self):
        p = pose(2.5, 2.5)
        p.pose.position.z = float("nan")
        with pytest.raises(InputError, match="start position .*not finite"):
            cell_from_pose(p, self.grid, "start")

    def test_no_nan_ever_reaches_the_path(self):
        goal = pose(2.5, 0.5, q=Quaternion(x=0.0, y=0.0, z=float("nan"), w=1.0))
        with pytest.raises(InputError, match="not finite"):
            path_from_cells([(0, 0), (1, 0), (2, 0)], self.grid, pose(0.5, 0.5), goal)

    def test_a_zero_goal_quaternion_means_arrive_in_the_travel_direction(self):
        goal = pose(2.5, 2.5, q=Quaternion(x=0.0, y=0.0, z=0.0, w=0.0))
        assert cell_from_pose(goal, self.grid, "goal") == (2, 2)
        path = path_from_cells([(0, 0), (1, 1), (2, 2)], self.grid, pose(0.5, 0.5), goal)
        assert yaw_of(path.poses[-1].pose.orientation) == pytest.approx(math.pi / 4)
        same = path_from_cells([(2, 2)], self.grid, pose(2.5, 2.5), goal)
        assert [p.pose.orientation.w for p in same.poses] == [1.0, 1.0]      # nowhere to face: identity

    def test_a_goal_quaternion_off_unit_length_is_normalised(self):
        goal = pose(2.5, 0.5, q=Quaternion(x=0.0, y=0.0, z=0.0, w=3.0))
        path = path_from_cells([(0, 0), (1, 0), (2, 0)], self.grid, pose(0.5, 0.5), goal)
        assert path.poses[-1].pose.orientation.w == pytest.approx(1.0)

    def test_a_huge_frame_id_is_not_echoed_whole(self):
        frame = "x" * 10_000
        with pytest.raises(InputError) as ei:   # refused for its length before it is compared
            cell_from_pose(pose(2.5, 2.5, frame=frame), self.grid, "goal")
        assert len(str(ei.value)) < 400 and "10000 bytes" in str(ei.value)

    def test_a_huge_map_frame_id_is_not_echoed_whole(self):
        g = Grid(np.zeros((5, 5), dtype=np.int8), frame=Frame(1.0, 0.0, 0.0, 0.0, "m" * 10_000))
        with pytest.raises(OutOfBoundsError) as ei:
            cell_from_pose(pose(50.0, 2.5, frame=""), g, "goal")
        assert len(str(ei.value)) < 400

    def test_failure_diagnostics_cap_the_reason(self):
        st = diagnostics_from_failure("boom " + "y" * 50_000).status[0]
        assert len(st.message) < 2000 and len(st.values[0].value) < 2000
        assert st.message.startswith("no plan: boom")

    def test_a_map_with_an_absurd_origin_is_rejected_naming_it(self):
        msg = make_msg(VALUES)
        msg.info.origin.position.x = 1e308
        with pytest.raises(MapError, match="origin_x 1e\\+308 m is beyond"):
            grid_from_occupancy_grid(msg)


def test_diagnostics_carry_the_route_guard_verdict():
    from illm_planner.guidance.route_guard import RouteCheck
    call = LLMCall(points=[(1, 2)])
    refused = RouteCheck(llm_route=30.0, coarse_route=20.0, ratio=1.5, margin=0.05,
                         reason="the LLM's route is 50.0 % longer", check_ms=2.0)
    kv = {v.key: v.value for v in diagnostics_from_result(
        plan_result(llm=call, route_check=refused, fallback="LLM answer not used: ...")).status[0].values}
    assert kv["llm_route_check"] == "the LLM's route is 50.0 % longer"
    used = RouteCheck(llm_route=20.5, coarse_route=20.0, ratio=1.025, margin=0.05, reason=None, check_ms=2.0)
    kv = {v.key: v.value for v in diagnostics_from_result(plan_result(llm=call, route_check=used)).status[0].values}
    assert kv["llm_route_check"] == "used: route 20.5 cells against the coarse 20.0 (margin 5 %)"


def test_frame_ids_are_counted_in_utf8_bytes_and_capped():
    from msg_adapters import MAX_FRAME_ID_BYTES
    ok = "é" * (MAX_FRAME_ID_BYTES // 2)              # 2 bytes a character: exactly at the cap
    assert grid_from_occupancy_grid(make_msg(np.zeros((3, 3)), frame=ok)).frame.frame_id == ok
    with pytest.raises(MapError, match=r"header.frame_id is 258 bytes long, more than the 256"):
        grid_from_occupancy_grid(make_msg(np.zeros((3, 3)), frame=ok + "é"))
    grid = grid_from_occupancy_grid(make_msg(np.zeros((3, 3)), frame=ok))
    with pytest.raises(InputError, match=r"goal header.frame_id is \d+ bytes long") as err:
        cell_from_pose(pose(1.2, -1.8, frame="x" * (1 << 20)), grid, "goal")
    assert len(str(err.value)) < 200
