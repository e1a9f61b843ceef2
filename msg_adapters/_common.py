"""Small helpers shared by the adapters."""

from __future__ import annotations

from typing import Optional

from builtin_interfaces.msg import Time

from illm_planner.core.errors import short_repr

__all__ = ["to_time_msg", "MAX_FRAME_ID_BYTES", "frame_id_too_long"]

#: Longest frame id accepted on a map or a request, in UTF-8 bytes. Every pose
#: of an answer repeats the map's frame id: a 1 MB one made a 258 MB response.
#: TF frame names are short identifiers; 256 bytes leaves room for namespaces.
MAX_FRAME_ID_BYTES = 256


def frame_id_too_long(frame_id: str, what: str) -> Optional[str]:
    """Why ``frame_id`` is refused (more than :data:`MAX_FRAME_ID_BYTES` bytes), or None."""
    size = len(frame_id.encode("utf-8", "surrogatepass"))
    if size <= MAX_FRAME_ID_BYTES:
        return None
    return (f"{what} is {size} bytes long, more than the {MAX_FRAME_ID_BYTES} a frame id may have "
            f"({short_repr(frame_id, 32)})")


def to_time_msg(stamp) -> Time:
    """``builtin_interfaces/Time`` from a Time message, an ``rclpy.time.Time`` or None (zero)."""
    if stamp is None:
        return Time()
    if isinstance(stamp, Time):
        return stamp
    to_msg = getattr(stamp, "to_msg", None)
    if to_msg is not None:
        return to_msg()
    raise TypeError(f"stamp must be a builtin_interfaces/Time or rclpy.time.Time, got {type(stamp).__name__}")
