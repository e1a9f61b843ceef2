"""Figures for the node: service round trip, map conversion, start-up.

Run: ``.venv/bin/python -m illm_planner.benchmarks.bench_node [--calls 20] [--size 1000]``. Prints

* ``round trip``: median (and min/max) milliseconds from ``call_async`` to the
  response of ``/illm_planner/plan_path`` on a paper-style 1000 x 1000
  random-line map with the ``coarse`` waypoint source (target <= 40 ms);
* ``conversion``: median milliseconds of ``grid_from_occupancy_grid`` on a
  4000 x 4000 ``OccupancyGrid`` over 10 runs (target <= 150 ms);
* ``node's share``: of the same calls, milliseconds from the node's service
  callback receiving the request to ``send_response`` returning, i.e.
  planning, building and serialising the Path (target at 4000 x 4000:
  <= 60 ms; ``--large``);
* ``ComputePathToPose round trip``: the same query as the Nav2 action (send goal,
  accepted, result) to the same node process, next to GetPlan's (when the
  Nav2 interfaces are importable), and the time from a cancel request to the
  CANCELED result of a long search (target <= 200 ms);
* ``start-up``: seconds from launching ``python -m illm_planner.ros.node`` to its
  "ready" log line (target <= 3 s).

The round trip is measured with the node in its own process, as a
navigation stack calls it; the same figure with node and client sharing one
process (and one GIL) and the parts of a call (planning, building the Path,
serialising and deserialising it) are printed too.

Timings on a shared machine vary; this prints, it does not assert.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import subprocess
import sys
import threading
import time

import numpy as np

from illm_planner.ros.domain import claim_domain_id

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "test"))  # ros_harness: SerialActionClient (in a checkout)

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
claim_domain_id()

import rclpy  # noqa: E402
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from nav_msgs.srv import GetPlan  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from illm_planner.core.grid import Frame, Grid  # noqa: E402
from illm_planner.ros.node import MAP_QOS, IllmPlannerNode  # noqa: E402
from msg_adapters import grid_from_occupancy_grid, occupancy_grid_from_grid, quaternion_from_yaw  # noqa: E402

TIMEOUT = 120.0


def _problem_grid(n: int):
    """A paper-style random-line map with far-apart start and goal."""
    frame = Frame(0.05, -10.0, -20.0, 0.0, "map")
    try:
        from illm_planner.evaluation.generate import make_problem

        p = make_problem("lines", n, 0)
        return Grid.from_blocked(p.blocked, frame=frame), p.start, p.goal
    except ImportError:
        rng = np.random.default_rng(0)
        blocked = np.zeros((n, n), dtype=bool)
        for _ in range(3 * (n // 50) ** 2):
            ln = int(rng.integers(10, 51))
            if rng.random() < 0.5:
                y, x = int(rng.integers(0, n)), int(rng.integers(0, n - ln))
                blocked[y, x:x + ln] = True
            else:
                y, x = int(rng.integers(0, n - ln)), int(rng.integers(0, n))
                blocked[y:y + ln, x] = True
        blocked[:20, :20] = blocked[-20:, -20:] = False
        return Grid.from_blocked(blocked, frame=frame), (5, 5), (n - 6, n - 6)


def _pose(grid: Grid, cell, yaw=0.0):
    from geometry_msgs.msg import PoseStamped

    p = PoseStamped()
    p.header.frame_id = "map"
    p.pose.position.x, p.pose.position.y = grid.cell_to_world(*cell)
    p.pose.orientation = quaternion_from_yaw(yaw)
    return p


def _wait(future, timeout=TIMEOUT):
    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    if not done.wait(timeout):
        raise TimeoutError(f"no answer within {timeout} s")
    return future.result()


class _Client:
    """A client process side: map publisher + GetPlan client in their own Context."""

    def __init__(self):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.ctx)
        self.node = rclpy.create_node("bench_client", context=self.ctx)
        self.pub = self.node.create_publisher(OccupancyGrid, "map", MAP_QOS)
        self.client = self.node.create_client(GetPlan, "/illm_planner/plan_path")
        self.action = None
        try:
            from nav2_msgs.action import ComputePathToPose
            from ros_harness import SerialActionClient
        except ImportError:
            pass  # no Nav2 interfaces: GetPlan figures only
        else:
            self.goal_type = ComputePathToPose.Goal
            self.action = SerialActionClient(self.node, ComputePathToPose, "compute_path_to_pose")
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def timed_calls(self, req, calls: int):
        times, poses = [], 0
        for _ in range(calls):
            t = time.perf_counter()
            resp = _wait(self.client.call_async(req))
            times.append((time.perf_counter() - t) * 1e3)
            poses = len(resp.plan.poses)
        if not poses:
            raise RuntimeError("the benchmark request found no path")
        return times, poses

    def timed_goals(self, req, calls: int):
        """ComputePathToPose round trips (send goal, accepted, result) for the same start and goal."""
        goal = self.goal_type(goal=req.goal, start=req.start, planner_id="GridBased", use_start=True)
        if not self.action.wait_for_server(timeout_sec=TIMEOUT):
            raise TimeoutError("compute_path_to_pose did not appear")
        times, poses = [], 0
        for _ in range(calls):
            t = time.perf_counter()
            handle = _wait(self.action.send_goal_async(goal))
            res = _wait(self.action.result_async(handle)).result
            times.append((time.perf_counter() - t) * 1e3)
            poses = len(res.path.poses)
        if not poses:
            raise RuntimeError(f"the benchmark goal found no path: {res.error_code} {res.error_msg}")
        return times, poses

    def set_parameter(self, name: str, value):
        from rclpy.parameter_client import AsyncParameterClient

        params = AsyncParameterClient(self.node, "illm_planner")
        if not params.wait_for_services(timeout_sec=TIMEOUT):
            raise TimeoutError("parameter services did not appear")
        _wait(params.set_parameters([Parameter(name, value=value)]))

    def cancel_latencies(self, n: int, runs: int, publish: bool = True):
        """Seconds from a cancel request to the CANCELED result of a search that would take long.

        An open ``n`` x ``n`` map whose goal is walled in: the search expands
        the whole map before it could answer NO_VALID_PATH.
        """
        from action_msgs.msg import GoalStatus

        values = np.zeros((n, n), dtype=np.int8)
        values[n - 20:n - 2, n - 20] = values[n - 20:n - 2, n - 3] = 100
        values[n - 20, n - 20:n - 2] = values[n - 3, n - 20:n - 2] = 100
        grid = Grid(values, frame=Frame(0.05, 0.0, 0.0, 0.0, "map"))
        if publish:
            self.pub.publish(occupancy_grid_from_grid(grid))
            time.sleep(3.0)  # the map arrives and is converted
        goal = self.goal_type(goal=_pose(grid, (n - 10, n - 10)), start=_pose(grid, (1, 1)), use_start=True)
        out, full = [], None
        t = time.perf_counter()
        res = _wait(self.action.result_async(_wait(self.action.send_goal_async(goal))))
        full = time.perf_counter() - t
        for _ in range(runs):
            handle = _wait(self.action.send_goal_async(goal))
            time.sleep(min(0.5, full / 3))
            t = time.perf_counter()
            _wait(self.action.cancel_async(handle))
            res = _wait(self.action.result_async(handle))
            if res.status != GoalStatus.STATUS_CANCELED:
                raise RuntimeError(f"the goal ended {res.status} before the cancel (search too quick)")
            out.append(time.perf_counter() - t)
        return out, full

    def first_path(self, req, timeout=TIMEOUT):
        """Call until the node has the map and answers with a path (the map may still be in flight)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if _wait(self.client.call_async(req)).plan.poses:
                return
        raise TimeoutError("the node never planned on the published map")

    def close(self):
        self.executor.shutdown(timeout_sec=10)
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


NODE_PARAMS = ["-p", "waypoint_source:=coarse", "-p", "learning:=false"]

# Run in the node's process before main(): print, per answered request, the
# node's own share of the round trip, from the service callback receiving the
# request to send_response returning (planning, building the Path and
# serialising it into DDS). The node itself is not changed for this.
NODE_SHARE_PRELUDE = """
import time
from illm_planner.ros import deferred_service as _ds
_received = {}
_on_request, _send = _ds.DeferredService.on_request, _ds.DeferredService._send_response
def _timed_request(self, request, response):
    _received[id(response)] = time.perf_counter()
    return _on_request(self, request, response)
def _timed_send(self, response, header):
    sent = _send(self, response, header)
    t0 = _received.pop(id(response), None)
    if t0 is not None:
        print(f"NODE_SHARE_MS {(time.perf_counter() - t0) * 1e3:.3f} {len(response.plan.poses)}", flush=True)
    return sent
_ds.DeferredService.on_request, _ds.DeferredService._send_response = _timed_request, _timed_send
from illm_planner.ros.node import main
raise SystemExit(main())
"""


def bench_round_trip(n: int, calls: int, nav2: bool = True):
    """Node in its own process (as a navigation stack would call it); client here.

    Returns the client's round trips (ms), the poses per answer, the seconds
    from launch to ready, and the node's own share of each timed call (ms).
    """
    grid, start, goal = _problem_grid(n)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", NODE_SHARE_PRELUDE, "--ros-args", *NODE_PARAMS],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    client = None
    shares = []

    def read_logs():
        for line in proc.stdout:
            if line.startswith("NODE_SHARE_MS "):
                shares.append(float(line.split()[1]))

    try:
        for line in proc.stdout:
            if "ready in" in line:
                break
        else:
            raise RuntimeError("node exited before it was ready")
        launch_to_ready = time.perf_counter() - t0
        threading.Thread(target=read_logs, daemon=True).start()
        client = _Client()
        if not client.client.wait_for_service(timeout_sec=TIMEOUT):
            raise TimeoutError("service did not appear")
        client.pub.publish(occupancy_grid_from_grid(grid))
        req = GetPlan.Request()
        req.start, req.goal = _pose(grid, start), _pose(grid, goal)
        client.first_path(req)  # also builds the per-map caches (pooled grid, tables)
        time.sleep(0.5)
        warm = len(shares)
        times, poses = client.timed_calls(req, calls)
        deadline = time.monotonic() + 5.0
        while len(shares) < warm + calls and time.monotonic() < deadline:
            time.sleep(0.05)
        action = None
        if nav2 and client.action is not None:
            action = client.timed_goals(req, calls) + client.cancel_latencies(2000, 5)
            # With the coarse source the cancel may land in its sketch; with none, in the search itself.
            client.set_parameter("waypoint_source", "none")
            action += client.cancel_latencies(2000, 5, publish=False)
        return times, poses, launch_to_ready, shares[warm:], action
    finally:
        if client is not None:
            client.close()
        proc.send_signal(2)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def bench_in_process(n: int, calls: int):
    """Node and client in one process: they share one GIL, so this is the pessimistic figure."""
    grid, start, goal = _problem_grid(n)
    ctx = Context()
    rclpy.init(context=ctx)
    executor = MultiThreadedExecutor(num_threads=4, context=ctx)
    nodes = []
    try:
        t0 = time.perf_counter()
        node = IllmPlannerNode(context=ctx, parameter_overrides=[Parameter("waypoint_source", value="coarse"),
                                                                  Parameter("learning", value=False)])
        nodes.append(node)
        client_node = rclpy.create_node("bench_client_inproc", context=ctx)
        nodes.append(client_node)
        pub = client_node.create_publisher(OccupancyGrid, "map", MAP_QOS)
        client = client_node.create_client(GetPlan, "/illm_planner/plan_path")
        for nd in nodes:
            executor.add_node(nd)
        threading.Thread(target=executor.spin, daemon=True).start()
        if not client.wait_for_service(timeout_sec=TIMEOUT):
            raise TimeoutError("service did not appear")
        ready = time.perf_counter() - t0
        pub.publish(occupancy_grid_from_grid(grid))
        if not node.wait_for_maps(1, TIMEOUT) or node.map_state is None:
            raise RuntimeError("map not accepted")
        req = GetPlan.Request()
        req.start, req.goal = _pose(grid, start), _pose(grid, goal)
        _wait(client.call_async(req))
        times = []
        for _ in range(calls):
            t = time.perf_counter()
            _wait(client.call_async(req))
            times.append((time.perf_counter() - t) * 1e3)
        return times, ready
    finally:
        executor.shutdown(timeout_sec=10)
        for nd in reversed(nodes):
            nd.destroy_node()
        rclpy.shutdown(context=ctx)


def bench_parts(n: int, runs: int = 10):
    """Where a round trip goes: planning, Path building, (de)serialising the response."""
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message, serialize_message

    from illm_planner.config import PlannerConfig
    from illm_planner.planner import IllmPlanner
    from msg_adapters import path_from_cells

    grid, start, goal = _problem_grid(n)
    planner = IllmPlanner(PlannerConfig(waypoint_source="coarse", learning=False))
    parts = {"plan": [], "build Path": [], "serialise": [], "deserialise": []}
    planner.plan(grid, start, goal)
    start_pose, goal_pose = _pose(grid, start), _pose(grid, goal)
    for _ in range(runs):
        t = time.perf_counter()
        r = planner.plan(grid, start, goal)
        t1 = time.perf_counter()
        # What the node answers: r.poses (the taut path resampled, with the default smoothing).
        path = path_from_cells(r.poses, grid, start_pose, goal_pose)
        t2 = time.perf_counter()
        data = serialize_message(path)
        t3 = time.perf_counter()
        deserialize_message(data, Path)
        t4 = time.perf_counter()
        for k, v in zip(parts, (t1 - t, t2 - t1, t3 - t2, t4 - t3)):
            parts[k].append(v * 1e3)
    return {k: statistics.median(v) for k, v in parts.items()}


def bench_conversion(n: int = 4000, runs: int = 10):
    rng = np.random.default_rng(1)
    values = np.where(rng.random((n, n)) < 0.2, 100, 0).astype(np.int8)
    values[rng.random((n, n)) < 0.05] = -1
    msg = occupancy_grid_from_grid(Grid(values, frame=Frame(0.05, 1.0, 2.0, 0.3, "map")))
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        grid_from_occupancy_grid(msg)
        times.append((time.perf_counter() - t) * 1e3)
    return times


def _median_text(ms) -> str:
    if not ms:
        return "not measured"
    return f"median {statistics.median(ms):.1f} ms (min {min(ms):.1f}, max {max(ms):.1f})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=20)
    ap.add_argument("--size", type=int, default=1000)
    ap.add_argument("--large", type=int, default=4000, help="second map size for the node's share; 0 = skip")
    args = ap.parse_args(argv)

    conv = bench_conversion()
    print(f"conversion 4000x4000: median {statistics.median(conv):.1f} ms "
          f"(min {min(conv):.1f}, max {max(conv):.1f}; target <= 150 ms)")
    times, poses, launch, shares, action = bench_round_trip(args.size, args.calls)
    print(f"round trip {args.size}x{args.size} coarse, node in its own process, {args.calls} calls: "
          f"median {statistics.median(times):.1f} ms (min {min(times):.1f}, max {max(times):.1f}; "
          f"{poses} poses; target <= 40 ms)")
    print(f"  node's share (request received to response sent): {_median_text(shares)}")
    if action is not None:
        a_times, a_poses, cancels, full, cancels_none, full_none = action
        print(f"ComputePathToPose round trip, same node and query, {args.calls} goals: median "
              f"{statistics.median(a_times):.1f} ms (min {min(a_times):.1f}, max {max(a_times):.1f}; {a_poses} "
              f"poses); {statistics.median(a_times) / statistics.median(times):.2f}x GetPlan's median")
        for source, c, f in (("coarse", cancels, full), ("none", cancels_none, full_none)):
            print(f"cancel, waypoint source {source}: request to CANCELED result, {len(c)} goals on 2000x2000 "
                  f"(the whole plan {f:.2f} s): median {statistics.median(c) * 1e3:.0f} ms, "
                  f"max {max(c) * 1e3:.0f} ms (target <= 200 ms)")
    print(f"start-up: process launch to ready {launch:.2f} s (target <= 3 s)")
    if args.large:
        times, poses, _launch, shares, _action = bench_round_trip(args.large, args.calls, nav2=False)
        print(f"round trip {args.large}x{args.large} coarse: median {statistics.median(times):.1f} ms, {poses} poses; "
              f"node's share {_median_text(shares)} (target <= 60 ms)")
    times, ready = bench_in_process(args.size, args.calls)
    print(f"round trip, node and client in one process (one GIL): median {statistics.median(times):.1f} ms; "
          f"construct to service discoverable {ready:.2f} s")
    parts = bench_parts(args.size)
    print("parts (median ms): " + ", ".join(f"{k} {v:.1f}" for k, v in parts.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
