"""A response Fast DDS drops for a client whose reader is not matched is sent again, or said lost.

rmw_fastrtps waits at most 100 ms for the service's response writer to match the
requesting client's response reader, then drops the response with only a Python
warning (see illm_planner/ros/response_check.py). A client whose response reader
asks for a durability the service's writer does not offer never matches, so every
response to it is dropped: the installed node, in its own process, must say so,
give up within a bound and go on serving everyone else.
"""

import threading
import time

from nav_msgs.srv import GetPlan
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import SERVICE, TIMEOUT
from test_node_hardening import corridor_map, node_process, wait_plannable  # noqa: F401 - the fixture

from illm_planner.ros.deferred_service import RESEND_PAUSES

# The node's response writer is volatile: a transient-local reader is incompatible with it.
UNMATCHABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def test_a_response_that_can_never_be_delivered_is_reported_and_costs_a_bounded_wait(ros, node_process):  # noqa: F811
    node = node_process("learning:=false", "waypoint_source:=none")
    assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
    msg = corridor_map()
    good = ((0.3, 0.3), (2.7, 0.3))
    wait_plannable(ros, msg, *good)
    deaf = ros.client_node.create_client(GetPlan, SERVICE, qos_profile=UNMATCHABLE)
    since = len(node.lines)
    # Its transient-local request writer keeps the request until the node's reader matches it.
    lost = deaf.call_async(ros.request(*good))
    assert node.wait_for_line("a response was dropped", TIMEOUT, since), node.output[-3000:]
    t_dropped = time.monotonic()
    assert node.wait_for_line("response lost after", sum(RESEND_PAUSES) + 10.0, since), node.output[-3000:]
    # The resends (4 sends of 100 ms each, the pauses) took about 3.3 s, not the rest of the node's life.
    assert time.monotonic() - t_dropped < sum(RESEND_PAUSES) + 5.0
    assert not lost.done()
    # Everyone else is still served, at once.
    answered = threading.Event()
    ros.client.call_async(ros.request(*good)).add_done_callback(lambda _f: answered.set())
    assert answered.wait(10.0), node.output[-3000:]
    assert node.proc.poll() is None
    assert "Traceback" not in node.output, node.output
