"""``nav_msgs/OccupancyGrid`` <-> :class:`illm_planner.core.grid.Grid`.

The message is validated field by field before any array is built, so a
malformed map is refused with the field and its value instead of turning
into a wrong picture of the world. The origin's yaw is honoured (Nav2's
costmap ignores it); an origin rotated about any other axis is refused,
because a 2-D planner cannot represent it.
"""

from __future__ import annotations

import array
import math

import numpy as np
from geometry_msgs.msg import Quaternion
from nav_msgs.msg import OccupancyGrid

from illm_planner.core.errors import MapError
from illm_planner.core.grid import Frame, Grid

from ._common import MAX_FRAME_ID_BYTES, frame_id_too_long, to_time_msg

__all__ = ["grid_from_occupancy_grid", "occupancy_grid_from_grid", "yaw_from_quaternion",
           "quaternion_from_yaw", "MAX_FRAME_ID_BYTES"]

# A quaternion read from YAML or computed in float32 is a little off unit
# length; anything further off is a bug in the publisher, not rounding.
_QUAT_NORM_TOL = 1e-3
# Roll/pitch components this small are numerical noise of a planar rotation.
_QUAT_TILT_TOL = 1e-3


def yaw_from_quaternion(q, what: str = "orientation") -> float:
    """Yaw (rotation about z, radians) of a planar unit quaternion.

    Raises
    ------
    MapError
        When a component is not finite, the quaternion is not of unit length,
        or it rotates about an axis other than z.
    """
    comps = (q.x, q.y, q.z, q.w)
    if not all(math.isfinite(c) for c in comps):
        raise MapError(f"{what} has a non-finite component: (x={q.x}, y={q.y}, z={q.z}, w={q.w})")
    norm = math.sqrt(sum(c * c for c in comps))
    if abs(norm - 1.0) > _QUAT_NORM_TOL:
        raise MapError(f"{what} is not a normalised quaternion: (x={q.x}, y={q.y}, z={q.z}, w={q.w}) "
                       f"has norm {norm:.6g}")
    x, y, z, w = (c / norm for c in comps)
    if abs(x) > _QUAT_TILT_TOL or abs(y) > _QUAT_TILT_TOL:
        raise MapError(f"{what} is not a rotation about z (roll/pitch not supported by a 2-D map): "
                       f"(x={q.x}, y={q.y}, z={q.z}, w={q.w})")
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_from_yaw(yaw: float) -> Quaternion:
    """The unit quaternion of a rotation by ``yaw`` radians about z."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def _data_view(data, n_expected: int) -> np.ndarray:
    """``msg.data`` as an int8 numpy array without copying when possible.

    rclpy stores ``int8[]`` as ``array.array('b')``, which exposes the buffer
    protocol, so ``np.frombuffer`` is a zero-copy view; anything else (a list
    put there by a test or a mock) goes through ``np.asarray``.
    """
    if isinstance(data, array.array) and data.typecode == "b":
        return np.frombuffer(data, dtype=np.int8)
    arr = np.asarray(data)
    if arr.ndim != 1:
        raise MapError(f"data must be a flat sequence, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise MapError(f"data must hold integers, got dtype {arr.dtype}")
    if arr.size and (arr.min() < -128 or arr.max() > 127):
        raise MapError("data values must fit int8")
    return arr.astype(np.int8, copy=False)


def grid_from_occupancy_grid(msg: OccupancyGrid, *, occupied_threshold: int = 65,
                             allow_unknown: bool = False, inflation_radius: int = 0) -> Grid:
    """Convert and validate an occupancy grid message.

    Parameters
    ----------
    msg : nav_msgs.msg.OccupancyGrid
        The map. Row 0 of ``data`` is the row at the origin, as REP 103/map_server.
    occupied_threshold : int, default 65
        Known values ``>=`` this are obstacles.
    allow_unknown : bool, default False
        Whether cells with value -1 may be traversed.
    inflation_radius : int, default 0
        Obstacle inflation in cells (the node derives it from ``robot_radius``).

    Returns
    -------
    Grid
        An immutable grid owning a copy of the data (a later change of the
        message cannot change the grid), with ``frame`` taken from
        ``info.resolution``, ``info.origin`` (position and yaw) and
        ``header.frame_id``.

    Raises
    ------
    MapError
        Naming the offending field and its value: empty or inconsistent size,
        resolution not finite and > 0, non-finite origin, a quaternion that is
        not normalised or not planar, values outside -1..100, or a frame id
        that is empty or longer than :data:`MAX_FRAME_ID_BYTES` bytes.
    """
    info = msg.info
    width, height = int(info.width), int(info.height)
    if width <= 0 or height <= 0:
        raise MapError(f"info.width and info.height must be > 0, got {width} x {height}")
    n = len(msg.data)
    if n != width * height:
        raise MapError(f"len(data) must equal info.width * info.height = {width} * {height} = "
                       f"{width * height}, got {n}")
    res = float(info.resolution)
    if not (math.isfinite(res) and res > 0):
        raise MapError(f"info.resolution must be finite and > 0, got {res!r}")
    pos = info.origin.position
    for axis in ("x", "y", "z"):
        v = float(getattr(pos, axis))
        if not math.isfinite(v):
            raise MapError(f"info.origin.position.{axis} must be finite, got {v!r}")
    yaw = yaw_from_quaternion(info.origin.orientation, "info.origin.orientation")
    frame_id = msg.header.frame_id
    if not frame_id:
        raise MapError("header.frame_id is empty: a map must name the frame its origin is in")
    too_long = frame_id_too_long(frame_id, "header.frame_id")
    if too_long:
        raise MapError(too_long)

    flat = _data_view(msg.data, width * height)
    lo, hi = int(flat.min()), int(flat.max())
    if lo < -1 or hi > 100:
        bad = lo if lo < -1 else hi
        idx = int(np.argmax(flat == bad))
        raise MapError(f"data values must lie in -1..100, got {bad} at index {idx} "
                       f"(cell x={idx % width}, y={idx // width})")
    # Copy: the grid must stay immutable even if the caller reuses the message buffer.
    values = flat.reshape(height, width).copy()
    frame = Frame(resolution=res, origin_x=float(pos.x), origin_y=float(pos.y),
                  origin_yaw=yaw, frame_id=frame_id)
    return Grid(values, occupied_threshold=occupied_threshold, allow_unknown=allow_unknown,
                inflation_radius=inflation_radius, frame=frame)


def occupancy_grid_from_grid(grid: Grid, stamp=None) -> OccupancyGrid:
    """The message that :func:`grid_from_occupancy_grid` turns back into ``grid``'s values.

    ``stamp`` (``builtin_interfaces/Time`` or ``rclpy.time.Time``) goes into
    both ``header.stamp`` and ``info.map_load_time``.
    """
    msg = OccupancyGrid()
    t = to_time_msg(stamp)
    f = grid.frame
    msg.header.frame_id = f.frame_id
    msg.header.stamp = t
    msg.info.map_load_time = t
    msg.info.resolution = float(f.resolution)
    msg.info.width = int(grid.width)
    msg.info.height = int(grid.height)
    msg.info.origin.position.x = float(f.origin_x)
    msg.info.origin.position.y = float(f.origin_y)
    msg.info.origin.orientation = quaternion_from_yaw(f.origin_yaw)
    data = array.array("b")
    # frombytes avoids the per-element checks the generated setter runs on sequences.
    data.frombytes(np.ascontiguousarray(grid.values, dtype=np.int8).tobytes())
    msg.data = data
    return msg
