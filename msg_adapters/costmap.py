"""``nav2_msgs/Costmap`` -> :class:`illm_planner.core.grid.Grid`, with Nav2's cost semantics.

Nav2 costs: 0 free, 1..252 graded (inflation decay), 253 inscribed (the robot's
centre there puts its footprint in an obstacle), 254 lethal, 255 unknown.
The grid's values are occupancy values, so: 253 and 254 become 100 (blocked
whatever the threshold), 255 becomes -1 (unknown: blocked unless
``allow_unknown``), and a graded cost ``c`` becomes ``1 + (c - 1) * (t - 2) / 251``
rounded, which keeps every graded cell below the occupied threshold ``t``
(free) while its traversal cost (:attr:`Grid.costs`, weighed by
``cost_weight``) keeps Nav2's order. A Nav2 costmap is already inflated: the
grid gets no inflation of its own.

Imports nav2_msgs only when called, so the package imports without it.
"""

from __future__ import annotations

import numpy as np

from illm_planner.core.errors import MapError
from illm_planner.core.grid import Frame, Grid

from .occupancy import yaw_from_quaternion

__all__ = ["grid_from_costmap", "NAV2_FREE", "NAV2_INSCRIBED", "NAV2_LETHAL", "NAV2_UNKNOWN"]

NAV2_FREE = 0
NAV2_INSCRIBED = 253
NAV2_LETHAL = 254
NAV2_UNKNOWN = 255


def _occupancy_table(occupied_threshold: int) -> np.ndarray:
    """Nav2 cost (0..255) -> occupancy value (-1..100)."""
    graded = np.arange(1, NAV2_INSCRIBED)
    table = np.empty(256, dtype=np.int8)
    table[NAV2_FREE] = 0
    table[1:NAV2_INSCRIBED] = np.rint(1 + (graded - 1) * (occupied_threshold - 2) / 251.0).astype(np.int8)
    table[NAV2_INSCRIBED] = table[NAV2_LETHAL] = 100
    table[NAV2_UNKNOWN] = -1
    return table


def grid_from_costmap(msg, *, occupied_threshold: int = 65, allow_unknown: bool = False) -> Grid:
    """Convert and validate a ``nav2_msgs/msg/Costmap``.

    Parameters
    ----------
    msg : nav2_msgs.msg.Costmap
        Row-major ``data`` from cell (0, 0) at ``metadata.origin``.
    occupied_threshold : int, default 65
        The grid's threshold (graded costs are mapped below it).
    allow_unknown : bool, default False
        Whether 255 (unknown) cells may be traversed.

    Raises
    ------
    MapError
        Naming the field: empty or inconsistent size, resolution not finite
        and > 0, non-finite origin, a non-planar origin rotation, an empty
        frame id.
    """
    meta = msg.metadata
    width, height = int(meta.size_x), int(meta.size_y)
    if width <= 0 or height <= 0:
        raise MapError(f"metadata.size_x and size_y must be > 0, got {width} x {height}")
    if len(msg.data) != width * height:
        raise MapError(f"len(data) must equal size_x * size_y = {width * height}, got {len(msg.data)}")
    res = float(meta.resolution)
    if not (np.isfinite(res) and res > 0):
        raise MapError(f"metadata.resolution must be finite and > 0, got {res!r}")
    pos = meta.origin.position
    if not all(np.isfinite(float(v)) for v in (pos.x, pos.y, pos.z)):
        raise MapError(f"metadata.origin.position must be finite, got ({pos.x}, {pos.y}, {pos.z})")
    yaw = yaw_from_quaternion(meta.origin.orientation, "metadata.origin.orientation")
    if not msg.header.frame_id:
        raise MapError("header.frame_id is empty: a costmap must name the frame its origin is in")
    costs = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(height, width)
    values = _occupancy_table(int(occupied_threshold))[costs]
    frame = Frame(resolution=res, origin_x=float(pos.x), origin_y=float(pos.y), origin_yaw=yaw,
                  frame_id=msg.header.frame_id)
    return Grid(values, occupied_threshold=occupied_threshold, allow_unknown=allow_unknown, frame=frame)
