"""``geometry_msgs/PoseStamped`` -> cell, and path cells -> ``nav_msgs/Path``.

Frames are compared, never transformed: a pose in another frame than the
map's is refused (the node has no TF buffer, and silently treating an
``odom`` pose as a ``map`` pose would plan to the wrong place).
"""

from __future__ import annotations

import contextlib
import gc
import math
import threading
from typing import Optional, Sequence, Tuple

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from nav_msgs.msg import Path
from std_msgs.msg import Header

from illm_planner.core.errors import InputError, OutOfBoundsError, short_repr
from illm_planner.core.grid import Grid

from ._common import frame_id_too_long, to_time_msg

__all__ = ["FrameMismatchError", "cell_from_pose", "path_from_cells", "pose_frame", "cells_from_path",
           "reply_frame_id"]


class FrameMismatchError(InputError):
    """A pose is expressed in another frame than the map's."""


def pose_frame(pose_stamped: PoseStamped, grid: Grid) -> str:
    """The frame a pose is in; an empty frame id means the map's frame."""
    return pose_stamped.header.frame_id or grid.frame.frame_id


def reply_frame_id(goal_pose: PoseStamped, grid: Optional[Grid]) -> str:
    """The frame id an answer's header names: the map's, else (no map yet) the goal's or ``map``.

    A goal frame id longer than :data:`MAX_FRAME_ID_BYTES` is not echoed (``map`` instead).
    """
    if grid is not None:
        return grid.frame.frame_id
    frame = goal_pose.header.frame_id
    return frame if frame and frame_id_too_long(frame, "goal") is None else "map"


def cell_from_pose(pose_stamped: PoseStamped, grid: Grid, what: str = "pose") -> Tuple[int, int]:
    """The cell ``(x, y)`` containing a pose's position.

    Parameters
    ----------
    pose_stamped : geometry_msgs.msg.PoseStamped
        In the map's frame, or with an empty frame id (taken as the map's frame).
    grid : Grid
        The map; its ``frame`` gives resolution, origin and yaw.
    what : str
        Name used in error messages ("start", "goal").

    Raises
    ------
    InputError
        The frame id is longer than :data:`MAX_FRAME_ID_BYTES` bytes.
    FrameMismatchError
        The pose names another frame; the message names both frames (cut
        to a readable length).
    OutOfBoundsError
        The position is not finite or lies off the map.
    InputError
        The height or the orientation has a non-finite component: a NaN
        there would be copied into the path (the goal's orientation is its
        last pose's).
    """
    too_long = frame_id_too_long(pose_stamped.header.frame_id, f"{what} header.frame_id")
    if too_long:
        raise InputError(too_long)
    frame = pose_frame(pose_stamped, grid)
    if frame != grid.frame.frame_id:
        raise FrameMismatchError(
            f"{what} is in frame {short_repr(frame)} but the map is in frame "
            f"{short_repr(grid.frame.frame_id)} (the planner does not transform poses)")
    p = pose_stamped.pose.position
    cell = grid.world_to_cell(float(p.x), float(p.y), what)
    if not math.isfinite(float(p.z)):
        raise InputError(f"{what} position z={p.z} is not finite")
    q = pose_stamped.pose.orientation
    if not all(math.isfinite(float(c)) for c in (q.x, q.y, q.z, q.w)):
        raise InputError(f"{what} orientation (x={q.x}, y={q.y}, z={q.z}, w={q.w}) is not finite")
    return cell


# -- fast message construction --------------------------------------------------
# The generated constructors build a default for every nested field first
# (PoseStamped() makes a Header, a Time, a Pose, a Point and a Quaternion only
# to have them replaced), which costs ~12 us per pose: 14 ms for a
# 1000-pose path, a third of a service round trip. Filling the generated
# classes' slots directly, in one loop, costs ~1.5 us per pose. It relies on
# rosidl_generator_py's layout (one ``_<field>`` slot per field plus
# ``_check_fields``), so it is verified against the public constructors once
# at import and not used when the two disagree (another ROS distribution, say).

def _poses_public(frame_id, stamp, xs, ys, zs, qx, qy, qz, qw) -> list:
    """PoseStamped messages through the generated constructors (the reference for the fast builder)."""
    return [PoseStamped(header=Header(stamp=stamp, frame_id=frame_id),
                        pose=Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=a, y=b, z=c, w=d)))
            for x, y, z, a, b, c, d in zip(xs, ys, zs, qx, qy, qz, qw)]


_new = object.__new__


def _poses_slots(frame_id, stamp, xs, ys, zs, qx, qy, qz, qw) -> list:
    """The same messages as :func:`_poses_public`, their slots filled directly."""
    poses = []
    append = poses.append
    # Locals, not globals, in the loop that runs once a pose: about 10 % of the build.
    new, header_t, point_t, quaternion_t, pose_t, stamped_t = _new, Header, Point, Quaternion, Pose, PoseStamped
    for x, y, z, a, b, c, d in zip(xs, ys, zs, qx, qy, qz, qw):
        h = new(header_t)
        h._check_fields = False
        h._stamp = stamp
        h._frame_id = frame_id
        pt = new(point_t)
        pt._check_fields = False
        pt._x = x
        pt._y = y
        pt._z = z
        q = new(quaternion_t)
        q._check_fields = False
        q._x = a
        q._y = b
        q._z = c
        q._w = d
        po = new(pose_t)
        po._check_fields = False
        po._position = pt
        po._orientation = q
        ps = new(stamped_t)
        ps._check_fields = False
        ps._header = h
        ps._pose = po
        append(ps)
    return poses


def _pick_builder():
    try:
        t = Time(sec=5, nanosec=7)
        sample = ("f", t, [1.5, 0.5], [-2.5, 1.0], [0.25, 0.0], [0.1, 0.0], [0.2, 0.0], [0.3, 0.6], [0.9, 0.8])
        fast, ref = _poses_slots(*sample), _poses_public(*sample)
        if fast == ref and repr(fast) == repr(ref) and fast[1].pose.orientation.w == 0.8:
            return _poses_slots
    except Exception:  # noqa: BLE001 - any mismatch: use the public constructors
        pass
    return _poses_public


_build_poses = _pick_builder()


_PAUSE_LOCK = threading.Lock()
_pause = {"depth": 0, "resume": False}  # builds inside a pause now; whether the collector was on before the first


@contextlib.contextmanager
def _collector_paused():
    """No garbage collection inside the block; the collector's own state is restored after.

    Every pose is six objects the cyclic collector tracks (28,000 for a
    4000-cell diagonal). Collections that run while they are being made scan
    them all and promote them to the old generations, so every few plans a
    full collection of the whole process ran inside the build: 80-110 ms in
    the node, whose heap holds numba's compiler. The poses hold no reference
    cycles; refcounting frees them, and whatever cycles other threads make
    meanwhile wait for the next collection.

    The collector is one per process and builds run at once (GetPlan and the
    Nav2 goal workers): the pauses nest under a lock, and the last one to end
    restores what the first one found. Each build reading and restoring the
    state by itself left the collector off for good when two interleaved.
    """
    with _PAUSE_LOCK:
        if _pause["depth"] == 0:
            _pause["resume"] = gc.isenabled()
            gc.disable()
        _pause["depth"] += 1
    try:
        yield
    finally:
        with _PAUSE_LOCK:
            _pause["depth"] -= 1
            if _pause["depth"] == 0 and _pause["resume"]:
                gc.enable()


def _orientations(ax: np.ndarray, ay: np.ndarray, goal_q):
    """Per-pose quaternions ``(qx, qy, qz, qw)`` as lists, see :func:`path_from_cells`.

    Pose ``i`` faces along the first segment ``i -> i+1`` or later that has a
    length (world coordinates already include the map's yaw). Where no such
    segment follows, and always for the last pose, it takes ``goal_q``, or
    without one the heading of the last move (identity when nothing moves).
    """
    n = len(ax)
    dx, dy = np.diff(ax), np.diff(ay)
    moving = (dx != 0.0) | (dy != 0.0)
    half = np.arctan2(dy, dx) / 2.0
    sz, cw = np.sin(half), np.cos(half)
    if goal_q is None:
        moves = np.flatnonzero(moving)
        goal_q = (0.0, 0.0, sz[moves[-1]], cw[moves[-1]]) if len(moves) else (0.0, 0.0, 0.0, 1.0)
    # Entry n-1 stands for the end orientation; each pose takes the first moving segment at or after it.
    first_move = np.where(np.append(moving, True), np.arange(n), n - 1)
    first_move = np.minimum.accumulate(first_move[::-1])[::-1]
    zeros = np.zeros(n - 1)
    return [np.append(along, end)[first_move].tolist() for along, end in zip((zeros, zeros, sz, cw), goal_q)]


def path_from_cells(cells, grid: Grid, start_pose: PoseStamped, goal_pose: PoseStamped,
                    stamp=None) -> Path:
    """A ``nav_msgs/Path`` in the map frame through the centres of ``cells``.

    Parameters
    ----------
    cells : array_like, shape (N, 2), N >= 1
        ``[x, y]`` cells from start to goal (as ``PlanResult.path``), or
        float points in cell units (integer = a cell centre), e.g. a taut
        path resampled with :func:`illm_planner.core.smoothing.resample`.
    grid : Grid
        The map the cells refer to.
    start_pose, goal_pose : geometry_msgs.msg.PoseStamped
        The request's poses (already checked to be in the map frame).
    stamp : builtin_interfaces.msg.Time or rclpy.time.Time, optional
        Stamp of the path and of every pose.

    Returns
    -------
    nav_msgs.msg.Path
        The first pose is at the start pose's position. The last is the goal
        pose's position when the path ends in the goal's cell; when it ends
        elsewhere (a goal tolerance moved it off an obstacle) it is the centre
        of the cell actually reached, so the path never ends inside an
        obstacle. Every pose but the last faces the next pose (world
        coordinates already include the map's yaw), the first one from the
        centre of its cell, i.e. along the path; the last keeps the goal's
        orientation, normalised. A goal quaternion of all zeros (no
        orientation given) makes the last pose face the way the path arrives,
        as Nav2's planners do with ``use_final_approach_orientation``. A
        single-cell path gives two poses, start and goal. Every pose's header
        is the path's (frame and stamp), as Nav2's NavFn and Smac 2D planners
        fill them; each pose is its own message (its header and pose can be
        changed alone), the stamp's ``Time`` object is shared.

    Raises
    ------
    InputError
        No cells, or a goal orientation that is not finite.
    """
    pts = np.asarray(cells)
    # Integer cells, or float points in cell units (a resampled taut path).
    pts = pts.astype(np.float64 if pts.dtype.kind == "f" else np.int64).reshape(-1, 2)
    if len(pts) == 0:
        raise InputError("path_from_cells needs at least one cell")
    go = goal_pose.pose.orientation
    gq = (float(go.x), float(go.y), float(go.z), float(go.w))
    if not all(math.isfinite(c) for c in gq):
        raise InputError(f"goal orientation (x={go.x}, y={go.y}, z={go.z}, w={go.w}) is not finite")
    wx, wy = grid.cell_to_world(pts[:, 0], pts[:, 1])
    ax = np.array(wx, dtype=np.float64).reshape(-1)
    ay = np.array(wy, dtype=np.float64).reshape(-1)
    if len(ax) == 1:
        # Start and goal share a cell: the path is the straight move between them.
        ax, ay = np.repeat(ax, 2), np.repeat(ay, 2)
    zs = [0.0] * len(ax)
    sp, gp = start_pose.pose.position, goal_pose.pose.position
    last = (int(math.floor(pts[-1, 0] + 0.5)), int(math.floor(pts[-1, 1] + 0.5)))
    try:
        goal_cell = grid.world_to_cell(float(gp.x), float(gp.y), "goal")
    except OutOfBoundsError:
        goal_cell = None
    if goal_cell == last:
        ax[-1], ay[-1], zs[-1] = float(gp.x), float(gp.y), float(gp.z)
    # The first pose faces along the path from its start cell's centre (the path's own
    # first point), not from the requested start, which may lie anywhere in that cell
    # (towards the next centre from a cell corner is 45 degrees off).
    if len(pts) == 1:
        ax[0], ay[0] = float(sp.x), float(sp.y)
    # Scaled by its largest component first: squaring 1e308 overflows (the norm
    # became inf and the goal's orientation (0, 0, 0, 0)), squaring 1e-200 underflows.
    largest = max(abs(c) for c in gq)
    goal_q = None
    if largest > 0.0:
        scaled = [c / largest for c in gq]
        norm = math.sqrt(sum(c * c for c in scaled))
        goal_q = tuple(c / norm for c in scaled)
    qx, qy, qz, qw = _orientations(ax, ay, goal_q)
    xs, ys = ax.tolist(), ay.tolist()
    xs[0], ys[0], zs[0] = float(sp.x), float(sp.y), float(sp.z)

    t = to_time_msg(stamp)
    frame_id = grid.frame.frame_id
    path = Path()
    path.header.frame_id = frame_id
    path.header.stamp = t
    with _collector_paused():
        path.poses = _build_poses(frame_id, t, xs, ys, zs, qx, qy, qz, qw)
    return path


def cells_from_path(path: Path, grid: Grid) -> Sequence[Tuple[int, int]]:
    """The cells the poses of ``path`` lie in (for tests and the demo picture)."""
    return [grid.world_to_cell(p.pose.position.x, p.pose.position.y, "path pose") for p in path.poses]
