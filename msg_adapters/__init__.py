"""Conversions between ROS 2 messages and the ROS-free planner types.

Pure functions: no node, no executor, no TF. This is the only package that
imports ROS message types on behalf of the planning core; ``illm_planner``
itself (except ``illm_planner.ros.node`` and the demo) never does.
"""

from .occupancy import (
                        MAX_FRAME_ID_BYTES,
                        grid_from_occupancy_grid,
                        occupancy_grid_from_grid,
                        quaternion_from_yaw,
                        yaw_from_quaternion,
)
from .poses import (
                        FrameMismatchError,
                        cell_from_pose,
                        cells_from_path,
                        path_from_cells,
                        pose_frame,
                        reply_frame_id,
)
from .viz import (
                        DIAGNOSTIC_NAME,
                        WAYPOINT_NAMESPACES,
                        diagnostics_from_failure,
                        diagnostics_from_result,
                        markers_from_waypoints,
)

__all__ = [
    "grid_from_occupancy_grid",
    "occupancy_grid_from_grid",
    "quaternion_from_yaw",
    "yaw_from_quaternion",
    "FrameMismatchError",
    "cell_from_pose",
    "cells_from_path",
    "path_from_cells",
    "pose_frame",
    "reply_frame_id",
    "MAX_FRAME_ID_BYTES",
    "markers_from_waypoints",
    "diagnostics_from_result",
    "diagnostics_from_failure",
    "DIAGNOSTIC_NAME",
    "WAYPOINT_NAMESPACES",
]
