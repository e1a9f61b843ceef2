"""The node's own /tf listener (used without tf2_ros) composes chains through a common ancestor."""

import math
import threading
import time

import pytest

pytest.importorskip("tf2_msgs", reason="make venv builds tf2_msgs into .venv")

import rclpy  # noqa: E402
from geometry_msgs.msg import TransformStamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from illm_planner.ros.tf_listener import TfListener, TransformError, apply  # noqa: E402
from msg_adapters import quaternion_from_yaw  # noqa: E402


def link(parent, child, x, y, yaw):
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id = parent, child
    t.transform.translation.x, t.transform.translation.y = x, y
    t.transform.rotation = quaternion_from_yaw(yaw)
    return t


@pytest.fixture
def tf():
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("tf_test", context=ctx)
    listener = TfListener(node)
    yield listener
    listener.destroy()
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def yaw_of(q):
    return 2.0 * math.atan2(q[2], q[3])


def test_chain_between_two_branches_and_its_inverse(tf):
    # map -> odom (rotated 90 deg), odom -> base_link, odom -> camera (rotated -90 deg).
    tf._on_tf(TFMessage(transforms=[link("map", "odom", 2.0, 1.0, math.pi / 2),
                                    link("/odom", "base_link", 1.0, 0.0, 0.0),
                                    link("odom", "camera", 0.0, 2.0, -math.pi / 2)]))
    t, q = tf.lookup("map", "base_link", 0.0)
    assert t[0] == pytest.approx(2.0) and t[1] == pytest.approx(2.0) and yaw_of(q) == pytest.approx(math.pi / 2)
    # camera <- base_link: base_link is at odom (1, 0); camera at odom (0, 2) facing -y of odom.
    t, q = tf.lookup("camera", "base_link", 0.0)
    assert (t[0], t[1]) == (pytest.approx(2.0), pytest.approx(1.0)) and yaw_of(q) == pytest.approx(math.pi / 2)
    # A pose 1 m ahead of the robot, in map.
    (x, y, _), _ = apply(tf.lookup("map", "base_link", 0.0), ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
    assert (x, y) == (pytest.approx(2.0), pytest.approx(3.0))
    (x, y, _), _ = apply(tf.lookup("base_link", "map", 0.0), ((2.0, 3.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
    assert (x, y) == (pytest.approx(1.0), pytest.approx(0.0))


def test_unconnected_frames_wait_then_fail_and_a_late_transform_is_found(tf):
    tf._on_tf(TFMessage(transforms=[link("map", "odom", 0.0, 0.0, 0.0)]))
    t0 = time.monotonic()
    with pytest.raises(TransformError, match="base_link"):
        tf.lookup("map", "base_link", 0.2)
    assert time.monotonic() - t0 >= 0.2
    threading.Timer(0.1, lambda: tf._on_tf(TFMessage(transforms=[link("odom", "base_link", 1.0, 0.0, 0.0)]))).start()
    t, _ = tf.lookup("map", "base_link", 5.0)
    assert t[0] == pytest.approx(1.0)
