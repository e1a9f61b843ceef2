"""A latched topic that serialises its message only when someone listens.

Serialising a ``nav_msgs/Path`` costs about as much as answering a plan with
it (rclpy converts every pose's Python objects, ~8 us a pose): publishing
each plan on ``plan`` doubled the node's per-plan message work although, in
a navigation stack, nobody may be subscribed. A transient-local publisher
with no subscriber only keeps the message for a late joiner; here the last
message is kept unsent instead and published when a subscriber matches,
which that late joiner receives the same way.
"""

from __future__ import annotations

import threading
from typing import Any, Callable, Optional

from rclpy.event_handler import PublisherEventCallbacks

__all__ = ["LatchedOnDemandPublisher"]


class LatchedOnDemandPublisher:
    """``node.create_publisher(msg_type, topic, qos)`` publishing only while a subscriber is matched.

    Parameters
    ----------
    node : rclpy.node.Node
    msg_type, topic, qos
        As for ``create_publisher``; ``qos`` should be transient local.
    log : callable
        ``log(severity, text)``, for a publish that fails in the matched callback.
    """

    def __init__(self, node, msg_type, topic: str, qos, log: Callable[[str, str], None]):
        self._lock = threading.Lock()
        self._unsent: Optional[Any] = None
        self._log = log
        self._pub = node.create_publisher(msg_type, topic, qos,
                                          event_callbacks=PublisherEventCallbacks(matched=self._on_matched))

    def publish(self, msg) -> None:
        """Publish ``msg`` now if a subscriber is matched, else keep it (replacing any kept one)."""
        with self._lock:  # against a subscriber matching between the count and the keeping
            if self._pub.get_subscription_count() > 0:
                self._unsent = None
                self._pub.publish(msg)
            else:
                self._unsent = msg

    def _on_matched(self, status) -> None:
        try:
            with self._lock:
                msg, self._unsent = self._unsent, None
                if msg is not None and status.current_count > 0:
                    self._pub.publish(msg)
        except Exception as exc:  # noqa: BLE001 - e.g. the context is shutting down
            self._log("warning", f"could not publish the last message on {self._pub.topic_name}: {exc}")
