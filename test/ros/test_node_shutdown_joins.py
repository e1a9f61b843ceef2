"""Shutdown waits, bounded, for the work it would otherwise destroy the node under (rclpy Jazzy).

``Executor.shutdown(timeout_sec)`` in rclpy 7.1 returns without waiting for the
callbacks it is running, and the Nav2 goal workers are daemon threads nobody
joined: a map conversion or a goal still running when SIGINT/SIGTERM came saw
its node destroyed under it. The installed node runs in its own process; a
prelude makes a map callback, or a goal's plan, last 1 s (a 4000² map on a
loaded machine takes that) and print, when it ends, whether the node was
destroyed by then. Last, a crash in the node must leave its Python stacks to read.
"""

import signal
import time

import numpy as np
import pytest
from ros_harness import TIMEOUT, SerialActionClient, make_pose, wait_future
from test_node_hardening import grid_msg, node_process  # noqa: F401 - the fixture

SLOW_MAP = """
import time
import illm_planner.ros.node as node_module
_on_map = node_module.IllmPlannerNode._on_map
def _slow_on_map(self, msg):
    print("map callback started", flush=True)
    time.sleep(1.0)
    _on_map(self, msg)
    print(f"map callback ended, node destroyed: {self._destroyed}", flush=True)
node_module.IllmPlannerNode._on_map = _slow_on_map
"""

SLOW_GOAL = """
import time
from illm_planner.ros import nav2_server
_run = nav2_server.Nav2Server._run
def _slow_run(self, goal):
    print("goal plan started", flush=True)
    time.sleep(1.0)
    out = _run(self, goal)
    print(f"goal plan ended, node destroyed: {self._node._destroyed}", flush=True)
    return out
nav2_server.Nav2Server._run = _slow_run
"""


def small_map():
    v = np.zeros((40, 40), dtype=np.int8)
    v[5:35, 20] = 100
    return grid_msg(v)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_map_callback_running_at_a_signal_ends_before_the_node_is_destroyed(ros, node_process, sig):  # noqa: F811
    node = node_process("learning:=false", "waypoint_source:=none", prelude=SLOW_MAP)
    assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
    ros.publish_map(small_map())
    assert node.wait_for_line("map callback started", TIMEOUT), node.output
    rc, seconds = node.stop(sig, timeout=20.0)
    node.kill()  # joins the reader: the output is whole
    assert rc == 0, f"exit code {rc}\n{node.output[-3000:]}"
    assert seconds < 10.0, f"shutdown took {seconds:.1f} s"
    # Before: "node destroyed: True" (the executor's shutdown did not wait for the callback).
    assert "map callback ended, node destroyed: False" in node.output, node.output[-3000:]
    assert "Traceback" not in node.output, node.output


def test_a_nav2_goal_planning_at_a_signal_ends_before_the_node_is_destroyed(ros, node_process):  # noqa: F811
    pytest.importorskip("nav2_msgs", reason="make venv builds nav2_msgs into .venv")
    from action_msgs.msg import GoalStatus
    from nav2_msgs.action import ComputePathToPose

    node = node_process("learning:=false", "waypoint_source:=none", prelude=SLOW_GOAL)
    assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
    ros.publish_map(small_map())
    assert node.wait_for_line("map 1 accepted", TIMEOUT), node.output
    action = SerialActionClient(ros.client_node, ComputePathToPose, "compute_path_to_pose")
    assert action.wait_for_server(timeout_sec=TIMEOUT)
    goal = ComputePathToPose.Goal(goal=make_pose(1.8, 0.3), planner_id="GridBased")
    goal.start, goal.use_start = make_pose(0.3, 0.3), True
    handle = wait_future(action.send_goal_async(goal))
    assert handle.accepted
    result = action.result_async(handle)
    assert node.wait_for_line("goal plan started", TIMEOUT), node.output
    t0 = time.monotonic()
    rc, seconds = node.stop(signal.SIGTERM, timeout=20.0)
    node.kill()  # joins the reader: the output is whole
    assert rc == 0, f"exit code {rc}\n{node.output[-3000:]}"
    assert seconds < 10.0, f"shutdown took {seconds:.1f} s"
    # The goal got its result ("shutting down") at once, before the worker ended.
    res = wait_future(result, 5.0)
    assert res.status == GoalStatus.STATUS_ABORTED and "shutting down" in res.result.error_msg, res
    assert time.monotonic() - t0 < 10.0
    # Before: the daemon worker was never joined, the process exited with it asleep
    # (nothing printed) or it woke to a destroyed node.
    assert "goal plan ended, node destroyed: False" in node.output, node.output[-3000:]
    assert "Traceback" not in node.output, node.output


CRASH_ON_MAP = """
import ctypes
import illm_planner.ros.node as node_module
def _crash_on_map(self, msg):
    ctypes.string_at(0)  # a read of address 0: SIGSEGV
node_module.IllmPlannerNode._on_map = _crash_on_map
"""


def test_a_crash_in_the_node_leaves_every_threads_python_stack_on_stderr(ros, node_process):  # noqa: F811
    """Once a loaded machine's SIGTERM ended in rc -11 with nothing to read: the entry point enables faulthandler."""
    node = node_process("learning:=false", "waypoint_source:=none", prelude=CRASH_ON_MAP)
    ros.publish_map(small_map())
    rc = node.proc.wait(TIMEOUT)
    node.kill()
    assert rc == -signal.SIGSEGV, node.output[-3000:]
    assert "Fatal Python error: Segmentation fault" in node.output, node.output[-3000:]
    assert "in _crash_on_map" in node.output, node.output[-3000:]


FAILING_STOP = """
import illm_planner.ros.node as node_module
_stop_work = node_module.IllmPlannerNode.stop_work
def _failing_stop_work(self):
    _stop_work(self)
    raise RuntimeError("planted bug in stop_work")
node_module.IllmPlannerNode.stop_work = _failing_stop_work
"""


def test_a_shutdown_step_that_raises_is_logged_and_the_rest_still_run(ros, node_process):  # noqa: F811
    node = node_process("learning:=false", "waypoint_source:=none", prelude=FAILING_STOP)
    assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
    rc, seconds = node.stop(signal.SIGTERM, timeout=20.0)
    node.kill()  # joins the reader: the output is whole
    # Before: the exception left run_node's finally block with the executor and node alive: a
    # traceback and exit 1 with nothing destroyed, and once (test/ros/sigterm_loop.py, under load)
    # the process died in rclpy's destructors ("terminate called", SIGABRT, rc -6).
    assert rc == 1, f"exit code {rc}\n{node.output[-3000:]}"
    assert seconds < 10.0
    assert "stopping the node's work failed: RuntimeError: planted bug in stop_work" in node.output, node.output
    assert "Fatal Python error" not in node.output and "terminate called" not in node.output, node.output


SPIN_FAILS_WHILE_STOPPING = """
import time
import rclpy.executors as executors
import illm_planner.ros.node as node_module
stopping = []
_stop_work = node_module.IllmPlannerNode.stop_work
def _stop_work_marked(self):
    stopping.append(True)
    time.sleep(0.3)  # the spin thread turns at least once more before the executor is shut down
    _stop_work(self)
node_module.IllmPlannerNode.stop_work = _stop_work_marked
_spin_once = executors.MultiThreadedExecutor.spin_once
def _spin_once_failing(self, timeout_sec=None):
    if stopping:  # what rclpy does when a callback raised: re-raise it in the spin
        raise RuntimeError("planted: a callback failed while the node stopped")
    return _spin_once(self, timeout_sec=0.05)
executors.MultiThreadedExecutor.spin_once = _spin_once_failing
"""


def test_an_executor_failure_during_shutdown_is_logged_and_the_exit_stays_0(ros, node_process):  # noqa: F811
    node = node_process("learning:=false", "waypoint_source:=none", prelude=SPIN_FAILS_WHILE_STOPPING)
    assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
    assert len(ros.call((0.3, 0.3), (1.0, 1.0)).poses) == 0  # no map yet: answered, so the executor spins
    rc, seconds = node.stop(signal.SIGTERM, timeout=20.0)
    node.kill()  # joins the reader: the output is whole
    # Before: exit 1 and not a word (3 of 47 rounds of test/ros/sigterm_loop.py under load).
    assert rc == 0, f"exit code {rc}\n{node.output[-3000:]}"
    assert "executor stopped during shutdown" in node.output and "planted: a callback failed" in node.output, \
        node.output[-3000:]
    assert seconds < 10.0
