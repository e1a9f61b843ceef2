"""The node's side of the bond nav2_lifecycle_manager keeps with every node it manages.

After activating a node the lifecycle manager waits (``bond_timeout`` / 2, 4 s by
default) for ``bond/msg/Status`` heartbeats on topic ``bond`` whose ``id`` is
the node's name and whose ``instance_id`` is not its own; without them it
aborts the bringup. bondpy does this when the ROS install has it; otherwise
:class:`HeartbeatBond` speaks the protocol itself: heartbeats with
``active=true`` every ``heartbeat_period``, a few with ``active=false`` when
the bond is broken (deactivate), and it notes the manager's own heartbeats
(:attr:`HeartbeatBond.sister_alive`).

Breaking a bond keeps sending ``active=false`` for a quarter of a second
(``DEAD_PUBLISH_PERIOD`` x 5) before its publisher goes: bondcpp matches a
status by bond id and "not its own instance", so a longer tail could break
the next bond a quick re-activation forms.
"""

from __future__ import annotations

import threading
import time
import uuid
from typing import Optional

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import QoSProfile, ReliabilityPolicy

__all__ = ["HeartbeatBond", "make_bond", "BOND_TOPIC", "HEARTBEAT_PERIOD", "HEARTBEAT_TIMEOUT"]

BOND_TOPIC = "bond"
#: nav2_util's LifecycleNode::createBond uses these.
HEARTBEAT_PERIOD = 0.1
HEARTBEAT_TIMEOUT = 4.0
#: When the bond is broken, ``active=false`` goes out this often (bondcpp's
#: DEAD_PUBLISH_PERIOD) this many times before the entities are released: a
#: writer destroyed right after publishing may never deliver.
DEAD_PUBLISH_PERIOD = 0.05
_DEAD_MESSAGES = 5


class HeartbeatBond:
    """A bond ``id`` = the node's name on topic ``bond``, without bondpy.

    Parameters
    ----------
    node : rclpy.node.Node
        Publishes and subscribes ``bond`` in its namespace.
    bond_id : str
        The lifecycle manager's bond id for this node: its name.
    """

    def __init__(self, node, bond_id: str):
        from bond.msg import Status

        self._status_type = Status
        self._node = node
        self.bond_id = bond_id
        self.instance_id = str(uuid.uuid4())
        self._lock = threading.Lock()
        self._sister_seen: Optional[float] = None
        self._broken = False
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # No QoS event handlers: rclpy's default ones are waitables that its 7.1 executor adds to
        # the wait set even when destroyed (by a deactivate on another thread) after it listed
        # them, and the InvalidHandle stops the executor; plain entities are skipped when destroyed.
        self._pub = node.create_publisher(Status, BOND_TOPIC, qos,
                                          event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        self._sub = node.create_subscription(Status, BOND_TOPIC, self._on_status, QoSProfile(depth=100),
                                             event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        self._timer = node.create_timer(HEARTBEAT_PERIOD, lambda: self._publish(True))
        self._publish(True)

    def _publish(self, active: bool) -> None:
        msg = self._status_type()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.id = self.bond_id
        msg.instance_id = self.instance_id
        msg.active = active
        msg.heartbeat_timeout = HEARTBEAT_TIMEOUT
        msg.heartbeat_period = HEARTBEAT_PERIOD
        try:
            self._pub.publish(msg)
        except Exception:  # noqa: BLE001 - the context may be shutting down
            pass

    def _on_status(self, msg) -> None:
        if msg.id != self.bond_id or msg.instance_id == self.instance_id:
            return
        with self._lock:
            self._sister_seen = time.monotonic() if msg.active else None

    @property
    def sister_alive(self) -> bool:
        """Whether the other side's heartbeat arrived within the heartbeat timeout."""
        with self._lock:
            seen = self._sister_seen
        return seen is not None and time.monotonic() - seen < HEARTBEAT_TIMEOUT

    def shutdown(self) -> None:
        """Break the bond: stop the heartbeats, tell the other side, release the entities. Idempotent."""
        if self._broken:
            return
        self._broken = True
        self._node.destroy_timer(self._timer)
        self._dead_left = _DEAD_MESSAGES
        self._timer = self._node.create_timer(DEAD_PUBLISH_PERIOD, self._publish_dead)
        self._publish_dead()

    def _publish_dead(self) -> None:
        self._publish(False)
        with self._lock:  # the timer and shutdown() may both be here
            self._dead_left -= 1
            timer = self._timer if self._dead_left <= 0 else None
            if timer is not None:
                self._timer = None
        if timer is not None:
            self._node.destroy_timer(timer)
            self._node.destroy_subscription(self._sub)
            self._node.destroy_publisher(self._pub)
            # Not kept: the node's start-up heap is frozen (node.main), and a frozen bond holding
            # its destroyed entities in a cycle would never be collected.
            self._sub = self._pub = None


def make_bond(node, bond_id: str):
    """bondpy's Bond (started) when the ROS install has bondpy, else a :class:`HeartbeatBond`.

    Both have ``shutdown()``. Raises ImportError when neither bondpy nor the
    ``bond`` messages are available.
    """
    try:
        from bondpy.bondpy import Bond
    except ImportError:
        return HeartbeatBond(node, bond_id)
    bond = Bond(node, BOND_TOPIC, bond_id)
    bond.set_heartbeat_period(HEARTBEAT_PERIOD)
    bond.set_heartbeat_timeout(HEARTBEAT_TIMEOUT)
    bond.start()
    return bond
