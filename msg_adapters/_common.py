"""Small helpers shared by the adapters."""

from __future__ import annotations

from builtin_interfaces.msg import Time

__all__ = ["to_time_msg"]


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
