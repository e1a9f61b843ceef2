"""``geometry_msgs/PoseStamped`` -> cell, and path cells -> ``nav_msgs/Path``.

Frames are compared, never transformed: a pose in another frame than the
map's is refused (the node has no TF buffer, and silently treating an
``odom`` pose as a ``map`` pose would plan to the wrong place).
"""

from __future__ import annotations

import math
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
# classes' slots directly is ~15x faster. It relies on rosidl_generator_py's
# layout (one ``_<field>`` slot per field plus ``_check_fields``), so it is
# verified against the public constructors once at import and not used
# when the two disagree (another ROS distribution, say).

def _pose_stamped_public(frame_id, stamp, x, y, z, q) -> PoseStamped:
    ps = PoseStamped()
    ps.header.frame_id = frame_id
    ps.header.stamp = stamp
    p = ps.pose.position
    p.x, p.y, p.z = x, y, z
    ps.pose.orientation = q
    return ps


def _quaternion_public(x, y, z, w) -> Quaternion:
    return Quaternion(x=x, y=y, z=z, w=w)


_new = object.__new__


def _pose_stamped_slots(frame_id, stamp, x, y, z, q) -> PoseStamped:
    h = _new(Header)
    h._check_fields = False
    h._stamp = stamp
    h._frame_id = frame_id
    pt = _new(Point)
    pt._check_fields = False
    pt._x, pt._y, pt._z = x, y, z
    po = _new(Pose)
    po._check_fields = False
    po._position = pt
    po._orientation = q
    ps = _new(PoseStamped)
    ps._check_fields = False
    ps._header = h
    ps._pose = po
    return ps


def _quaternion_slots(x, y, z, w) -> Quaternion:
    q = _new(Quaternion)
    q._check_fields = False
    q._x, q._y, q._z, q._w = x, y, z, w
    return q


def _pick_constructors():
    try:
        t = Time(sec=5, nanosec=7)
        fast = _pose_stamped_slots("f", t, 1.5, -2.5, 0.25, _quaternion_slots(0.1, 0.2, 0.3, 0.9))
        ref = _pose_stamped_public("f", t, 1.5, -2.5, 0.25, _quaternion_public(0.1, 0.2, 0.3, 0.9))
        if fast == ref and repr(fast) == repr(ref) and fast.pose.orientation.w == 0.9:
            return _pose_stamped_slots, _quaternion_slots
    except Exception:  # noqa: BLE001 - any mismatch: use the public constructors
        pass
    return _pose_stamped_public, _quaternion_public


_pose_stamped, _quaternion = _pick_constructors()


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
        single-cell path gives two poses, start and goal.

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
    wx, wy = grid.cell_to_world(pts[:, 0], pts[:, 1])
    xs = np.asarray(wx, dtype=float).reshape(-1).tolist()
    ys = np.asarray(wy, dtype=float).reshape(-1).tolist()
    zs = [0.0] * len(xs)
    if len(xs) == 1:
        # Start and goal share a cell: the path is the straight move between them.
        xs, ys, zs = xs * 2, ys * 2, zs * 2
    # The path's own first point (its start cell's centre): the first pose faces along
    # the path from there, not from the requested start, which may lie anywhere in
    # that cell (towards the next centre from a cell corner is 45 degrees off).
    first_x, first_y = xs[0], ys[0]
    sp, gp = start_pose.pose.position, goal_pose.pose.position
    xs[0], ys[0], zs[0] = float(sp.x), float(sp.y), float(sp.z)
    last = (int(math.floor(pts[-1, 0] + 0.5)), int(math.floor(pts[-1, 1] + 0.5)))
    try:
        goal_cell = grid.world_to_cell(float(gp.x), float(gp.y), "goal")
    except OutOfBoundsError:
        goal_cell = None
    if goal_cell == last:
        xs[-1], ys[-1], zs[-1] = float(gp.x), float(gp.y), float(gp.z)

    n = len(xs)
    # Orientation of pose i = heading of segment i -> i+1 (world coordinates
    # already include the map's yaw); a zero-length segment (start exactly at
    # the goal) takes the orientation that follows.
    ax, ay = np.asarray(xs), np.asarray(ys)
    if len(pts) > 1:
        ax[0], ay[0] = first_x, first_y
    dx, dy = np.diff(ax), np.diff(ay)
    half = np.arctan2(dy, dx) / 2.0
    qz, qw = np.sin(half).tolist(), np.cos(half).tolist()
    still = ((dx == 0.0) & (dy == 0.0)).tolist()
    go = goal_pose.pose.orientation
    gq = (float(go.x), float(go.y), float(go.z), float(go.w))
    if not all(math.isfinite(c) for c in gq):
        raise InputError(f"goal orientation (x={go.x}, y={go.y}, z={go.z}, w={go.w}) is not finite")
    orientations = [None] * n
    # Scaled by its largest component first: squaring 1e308 overflows (the norm
    # became inf and the goal's orientation (0, 0, 0, 0)), squaring 1e-200 underflows.
    largest = max(abs(c) for c in gq)
    if largest > 0.0:
        scaled = [c / largest for c in gq]
        norm = math.sqrt(sum(c * c for c in scaled))
        orientations[-1] = _quaternion(*(c / norm for c in scaled))
    for i in range(n - 2, -1, -1):
        orientations[i] = orientations[i + 1] if still[i] else _quaternion(0.0, 0.0, qz[i], qw[i])
    # Without a goal orientation the end faces the way of the last move,
    # and a path without any move faces nowhere in particular (identity).
    for i in range(n):
        if orientations[i] is None:
            orientations[i] = orientations[i - 1] if i > 0 else _quaternion(0.0, 0.0, 0.0, 1.0)

    t = to_time_msg(stamp)
    frame_id = grid.frame.frame_id
    path = Path()
    path.header.frame_id = frame_id
    path.header.stamp = t
    poses = [_pose_stamped(frame_id, t, xs[i], ys[i], zs[i], orientations[i]) for i in range(n)]
    path.poses = poses
    return path


def cells_from_path(path: Path, grid: Grid) -> Sequence[Tuple[int, int]]:
    """The cells the poses of ``path`` lie in (for tests and the demo picture)."""
    return [grid.world_to_cell(p.pose.position.x, p.pose.position.y, "path pose") for p in path.poses]
