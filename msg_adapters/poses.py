"""``geometry_msgs/PoseStamped`` -> cell, and path cells -> ``nav_msgs/Path``.

Frames are compared, never transformed: a pose in another frame than the
map's is refused (the node has no TF buffer, and silently treating an
``odom`` pose as a ``map`` pose would plan to the wrong place).
"""

from __future__ import annotations

import math
from typing import Sequence, Tuple

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path

from illm_planner.errors import InputError, OutOfBoundsError
from illm_planner.grid import Grid

from ._common import to_time_msg
from .occupancy import quaternion_from_yaw

__all__ = ["FrameMismatchError", "cell_from_pose", "path_from_cells", "pose_frame", "cells_from_path"]


class FrameMismatchError(InputError):
    """A pose is expressed in another frame than the map's."""


def pose_frame(pose_stamped: PoseStamped, grid: Grid) -> str:
    """The frame a pose is in; an empty frame id means the map's frame."""
    return pose_stamped.header.frame_id or grid.frame.frame_id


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
    FrameMismatchError
        The pose names another frame; the message names both frames.
    OutOfBoundsError
        The position is not finite or lies off the map.
    """
    frame = pose_frame(pose_stamped, grid)
    if frame != grid.frame.frame_id:
        raise FrameMismatchError(
            f"{what} is in frame {frame!r} but the map is in frame {grid.frame.frame_id!r} "
            "(the planner does not transform poses)")
    p = pose_stamped.pose.position
    return grid.world_to_cell(float(p.x), float(p.y), what)


def path_from_cells(cells, grid: Grid, start_pose: PoseStamped, goal_pose: PoseStamped,
                    stamp=None) -> Path:
    """A ``nav_msgs/Path`` in the map frame through the centres of ``cells``.

    Parameters
    ----------
    cells : array_like, shape (N, 2), N >= 1
        ``[x, y]`` cells from start to goal (as ``PlanResult.path``).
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
        coordinates already include the map's yaw); the last keeps the goal's
        orientation. A single-cell path gives two poses, start and goal.
    """
    pts = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if len(pts) == 0:
        raise InputError("path_from_cells needs at least one cell")
    wx, wy = grid.cell_to_world(pts[:, 0], pts[:, 1])
    xs = np.asarray(wx, dtype=float).reshape(-1).tolist()
    ys = np.asarray(wy, dtype=float).reshape(-1).tolist()
    zs = [0.0] * len(xs)
    if len(xs) == 1:
        # Start and goal share a cell: the path is the straight move between them.
        xs, ys, zs = xs * 2, ys * 2, zs * 2
    sp, gp = start_pose.pose.position, goal_pose.pose.position
    xs[0], ys[0], zs[0] = float(sp.x), float(sp.y), float(sp.z)
    last = (int(pts[-1, 0]), int(pts[-1, 1]))
    try:
        goal_cell = grid.world_to_cell(float(gp.x), float(gp.y), "goal")
    except OutOfBoundsError:
        goal_cell = None
    if goal_cell == last:
        xs[-1], ys[-1], zs[-1] = float(gp.x), float(gp.y), float(gp.z)

    n = len(xs)
    # Orientation of pose i = heading of segment i -> i+1; a zero-length
    # segment (start exactly at the goal) takes the orientation that follows.
    orientations = [None] * n
    go = goal_pose.pose.orientation
    orientations[-1] = type(go)(x=float(go.x), y=float(go.y), z=float(go.z), w=float(go.w))
    for i in range(n - 2, -1, -1):
        dx, dy = xs[i + 1] - xs[i], ys[i + 1] - ys[i]
        if dx == 0.0 and dy == 0.0:
            orientations[i] = orientations[i + 1]
        else:
            orientations[i] = quaternion_from_yaw(math.atan2(dy, dx))

    t = to_time_msg(stamp)
    frame_id = grid.frame.frame_id
    path = Path()
    path.header.frame_id = frame_id
    path.header.stamp = t
    poses = []
    # Filling the sub-messages PoseStamped() already made is about twice as fast
    # as building new ones; a 1000-cell path is built in a few milliseconds.
    for i in range(n):
        ps = PoseStamped()
        h = ps.header
        h.frame_id = frame_id
        h.stamp = t
        pos = ps.pose.position
        pos.x, pos.y, pos.z = xs[i], ys[i], zs[i]
        ps.pose.orientation = orientations[i]
        poses.append(ps)
    path.poses = poses
    return path


def cells_from_path(path: Path, grid: Grid) -> Sequence[Tuple[int, int]]:
    """The cells the poses of ``path`` lie in (for tests and the demo picture)."""
    return [grid.world_to_cell(p.pose.position.x, p.pose.position.y, "path pose") for p in path.poses]
