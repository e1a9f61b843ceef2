"""Transforms from ``/tf`` and ``/tf_static`` for the Nav2 server: robot pose and goals in other frames.

tf2_ros's Buffer is used when the ROS install has it (:func:`make_tf`);
PyPI has no tf2_ros, so :class:`TfListener` keeps the latest transform of
every child frame itself and composes the chain between two frames through
their common ancestor (e.g. a rotated map -> odom and odom -> base_link).
Lookups use the latest transforms, as Nav2's robot-pose lookup does (time
zero), waiting at most ``timeout`` seconds (``transform_tolerance``) for the
chain to become known.

A transform is ``(t, q)``: translation ``(x, y, z)`` and unit quaternion
``(x, y, z, w)``, mapping child-frame coordinates into the parent frame.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Dict, Tuple

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["TfListener", "TransformError", "compose", "invert", "apply", "make_tf"]

Vec = Tuple[float, float, float]
Quat = Tuple[float, float, float, float]
Transform = Tuple[Vec, Quat]
IDENTITY: Transform = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))

#: tf2_ros's listener QoS: /tf volatile, /tf_static transient local (a late listener gets them).
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
TF_STATIC_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Longest parent chain followed (a cycle in a broken tree must not hang a lookup).
_MAX_DEPTH = 100


class TransformError(Exception):
    """No transform between the two frames is known (within the timeout)."""


def _qmul(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _rotate(q: Quat, v: Vec) -> Vec:
    x, y, z, w = q
    vx, vy, vz = v
    # v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
    return (vx + 2 * (w * cx + y * cz - z * cy),
            vy + 2 * (w * cy + z * cx - x * cz),
            vz + 2 * (w * cz + x * cy - y * cx))


def compose(a: Transform, b: Transform) -> Transform:
    """``a * b``: first ``b``, then ``a`` (parent<-mid composed with mid<-child)."""
    (at, aq), (bt, bq) = a, b
    r = _rotate(aq, bt)
    return (at[0] + r[0], at[1] + r[1], at[2] + r[2]), _qmul(aq, bq)


def invert(a: Transform) -> Transform:
    """The inverse transform."""
    t, (x, y, z, w) = a
    qi = (-x, -y, -z, w)
    r = _rotate(qi, t)
    return (-r[0], -r[1], -r[2]), qi


def apply(a: Transform, pose: Transform) -> Transform:
    """A pose (position, orientation) expressed in ``a``'s child frame, in its parent frame."""
    return compose(a, pose)


def _normalised(q: Quat) -> Quat:
    n = math.sqrt(sum(c * c for c in q))
    if not math.isfinite(n) or n < 1e-9:
        raise TransformError(f"transform rotation {q} is not a quaternion")
    return tuple(c / n for c in q)  # type: ignore[return-value]


def from_msg(transform) -> Transform:
    """``geometry_msgs/Transform`` -> ``(t, q)``."""
    t, r = transform.translation, transform.rotation
    return (float(t.x), float(t.y), float(t.z)), _normalised((float(r.x), float(r.y), float(r.z), float(r.w)))


def _strip(frame: str) -> str:
    return frame[1:] if frame.startswith("/") else frame


class TfListener:
    """Latest transform of every frame from ``/tf`` and ``/tf_static``, composed on lookup.

    Parameters
    ----------
    node : rclpy.node.Node
        Subscribes the two topics (absolute names, as tf2_ros does).
    """

    def __init__(self, node):
        from tf2_msgs.msg import TFMessage

        self._node = node
        self._cond = threading.Condition()
        self._parents: Dict[str, Tuple[str, Transform]] = {}  # child -> (parent, parent<-child)
        self._subs = [node.create_subscription(TFMessage, "/tf", self._on_tf, TF_QOS),
                      node.create_subscription(TFMessage, "/tf_static", self._on_tf, TF_STATIC_QOS)]

    def _on_tf(self, msg) -> None:
        updates = {}
        for ts in msg.transforms:
            try:
                updates[_strip(ts.child_frame_id)] = (_strip(ts.header.frame_id), from_msg(ts.transform))
            except TransformError:
                continue  # one bad transform must not drop the others
        with self._cond:
            self._parents.update(updates)
            self._cond.notify_all()

    def _chain(self, frame: str) -> Dict[str, Transform]:
        """frame -> (ancestor <- frame) for every ancestor of ``frame``, itself included."""
        out = {frame: IDENTITY}
        acc = IDENTITY
        for _ in range(_MAX_DEPTH):
            link = self._parents.get(frame)
            if link is None or link[0] in out:
                break
            frame, step = link
            acc = compose(step, acc)
            out[frame] = acc
        return out

    def _try(self, target: str, source: str):
        up_source = self._chain(source)
        up_target = self._chain(target)
        for frame, root_from_target in up_target.items():
            root_from_source = up_source.get(frame)
            if root_from_source is not None:
                return compose(invert(root_from_target), root_from_source)
        return None

    def lookup(self, target: str, source: str, timeout: float) -> Transform:
        """``target <- source``, the latest known, waiting at most ``timeout`` s.

        Raises
        ------
        TransformError
            The frames are not connected after ``timeout``.
        """
        target, source = _strip(target), _strip(source)
        deadline = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while True:
                found = self._try(target, source)
                if found is not None:
                    return found
                left = deadline - time.monotonic()
                if left <= 0:
                    known = ", ".join(sorted(set(self._parents) | {p for p, _ in self._parents.values()}))
                    raise TransformError(f"no transform from {source!r} to {target!r} after {timeout:g} s "
                                         f"(frames known: {known or 'none'})")
                self._cond.wait(left)

    def destroy(self) -> None:
        """Unsubscribe."""
        for sub in self._subs:
            self._node.destroy_subscription(sub)
        self._subs = []


class _Tf2RosBuffer:
    """tf2_ros's Buffer and TransformListener behind :meth:`TfListener.lookup`'s signature."""

    def __init__(self, node):
        import tf2_ros

        self._tf2_ros = tf2_ros
        self._node = node
        self._buffer = tf2_ros.Buffer()
        self._listener = tf2_ros.TransformListener(self._buffer, node)

    def lookup(self, target: str, source: str, timeout: float) -> Transform:
        from rclpy.duration import Duration
        from rclpy.time import Time

        try:
            ts = self._buffer.lookup_transform(target, source, Time(), timeout=Duration(seconds=timeout))
        except self._tf2_ros.TransformException as exc:
            raise TransformError(str(exc)) from exc
        return from_msg(ts.transform)

    def destroy(self) -> None:
        self._listener.unregister()


def make_tf(node):
    """tf2_ros's buffer when importable (a ROS install), else this module's :class:`TfListener`."""
    try:
        import tf2_ros  # noqa: F401 - only probing
    except ImportError:
        return TfListener(node)
    return _Tf2RosBuffer(node)
