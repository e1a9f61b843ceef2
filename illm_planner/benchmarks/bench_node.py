"""Figures for the node: service round trip, map conversion, start-up.

Run: ``.venv/bin/python -m illm_planner.benchmarks.bench_node [--calls 20] [--size 1000]``
(``--compare-with TREE``: only the round trip and the node's share, this node and the
node of another checkout side by side, see :func:`bench_compare`). Prints

* ``round trip``: median (and min/max) milliseconds from ``call_async`` to the
  response of ``/illm_planner/plan_path`` on a paper-style 1000 x 1000
  random-line map with the ``coarse`` waypoint source (target <= 40 ms), and
  next to it an estimate of the client's decode: the same answer's bytes
  decoded again in the client's process right after the call (rclpy turning
  them into Python messages, what a Python client pays inside the round
  trip; not timed inside the call itself, see :func:`_timed_call`);
* ``conversion``: median milliseconds of ``grid_from_occupancy_grid`` on a
  4000 x 4000 ``OccupancyGrid`` over 10 runs (target <= 150 ms);
* ``node's share``: of the same calls, milliseconds from the node's service
  callback receiving the request to ``send_response`` returning, i.e.
  planning, building and serialising the Path (target at 4000 x 4000:
  <= 60 ms; ``--large``), and its parts (see ``NODE_SHARE_PRELUDE``);
* ``ComputePathToPose round trip``: the same query as the Nav2 action (send goal,
  accepted, result) to the same node process, next to GetPlan's (when the
  Nav2 interfaces are importable), and the time from a cancel request to the
  CANCELED result of a long search (target <= 200 ms);
* ``start-up``: seconds from launching ``python -m illm_planner.ros.node`` to its
  "ready" log line (target <= 3 s).

The round trip is measured with the node in its own process, as a
navigation stack calls it; the same figure with node and client sharing one
process (and one GIL) and, at both sizes, the parts of a call in this process
(:func:`bench_parts`: planning, building the Path with the garbage collector
paused as the node does and left running as before, serialising, and the
Python client's deserialising) are printed too.

The last lines say ``MET`` or ``MISS`` for each target. Timings on a shared
machine vary; this prints, it does not assert.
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


def _timed_call(client, req):
    """One GetPlan call: round trip (ms), poses answered, and the client's decode of that answer (ms).

    The decode is rclpy's conversion of the response's bytes into Python messages, which the
    round trip spent inside rclpy's client: timed here, in the client's process, after the
    call, on the bytes of the same response (``serialize_message`` / ``deserialize_message``).
    """
    from rclpy.serialization import deserialize_message, serialize_message

    t = time.perf_counter()
    resp = _wait(client.call_async(req))
    ms = (time.perf_counter() - t) * 1e3
    data = serialize_message(resp)
    t = time.perf_counter()
    deserialize_message(data, GetPlan.Response)
    return ms, len(resp.plan.poses), (time.perf_counter() - t) * 1e3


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
        """Round trips (ms), the poses of an answer and the client's decode of each answer (ms)."""
        times, decodes, poses = [], [], 0
        for _ in range(calls):
            ms, poses, decode_ms = _timed_call(self.client, req)
            times.append(ms)
            decodes.append(decode_ms)
        if not poses:
            raise RuntimeError("the benchmark request found no path")
        return times, poses, decodes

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
# request to send_response returning, and its parts (wrapped at the module
# boundaries, so the node itself is not changed for this):
#   queue     request received -> a planning thread starts serving it
#   plan      IllmPlanner.plan (source = the waypoint source, search, rest =
#             smoothing, clearance, cost)
#   build     path_from_cells: the nav_msgs/Path of Python messages
#   serve     the rest of _serve_plan: stamp, pose checks, log line, learning
#   handoff   served -> send_response called (the executor hands the header over)
#   send      rclpy's send_response: converting every Python message to C and
#             DDS writing the response
#   gc        of all the above, the time in Python's garbage collector (any thread)
NODE_SHARE_PRELUDE = """
import gc, sys, threading, time
_gc = {"total": 0.0, "start": None}
def _gc_timer(phase, info):
    if phase == "start":
        _gc["start"] = time.perf_counter()
    elif _gc["start"] is not None:
        _gc["total"] += time.perf_counter() - _gc["start"]
gc.callbacks.append(_gc_timer)
from illm_planner import planner as _planner
from illm_planner.ros import deferred_service as _ds, node as _node
_marks, _current = {}, threading.local()
def _timed(fn, key):
    def timed(*args, **kwargs):
        t = time.perf_counter()
        out = fn(*args, **kwargs)
        marks = getattr(_current, "marks", None)
        if marks is not None:
            marks[key] = marks.get(key, 0.0) + time.perf_counter() - t
            if key == "plan":
                marks["source"], marks["search"] = out.source_ms / 1e3, out.search_ms / 1e3
        return out
    return timed
_planner.IllmPlanner.plan = _timed(_planner.IllmPlanner.plan, "plan")
_node.path_from_cells = _timed(_node.path_from_cells, "build")
_on_request, _send = _ds.DeferredService.on_request, _ds.DeferredService._send_once
_serve_plan = _node.IllmPlannerNode._serve_plan
def _timed_request(self, request, response):
    _marks[id(response)] = {"received": time.perf_counter(), "gc": _gc["total"]}
    return _on_request(self, request, response)
def _timed_serve(self, request, response, active):
    marks = _marks.get(id(response))
    if marks is not None:
        marks["serving"] = time.perf_counter()
    _current.marks = marks
    try:
        return _serve_plan(self, request, response, active)
    finally:
        _current.marks = None
        if marks is not None:
            marks["served"] = time.perf_counter()
def _timed_send(self, response, header, attempt):
    t = time.perf_counter()
    sent = _send(self, response, header, attempt)
    done = time.perf_counter()
    m = _marks.pop(id(response), None)
    if m is not None and "served" in m:
        parts = dict(queue=m["serving"] - m["received"], source=m.get("source", 0.0), search=m.get("search", 0.0),
                     rest=m.get("plan", 0.0) - m.get("source", 0.0) - m.get("search", 0.0),
                     build=m.get("build", 0.0),
                     serve=m["served"] - m["serving"] - m.get("plan", 0.0) - m.get("build", 0.0),
                     handoff=t - m["served"], send=done - t, gc=_gc["total"] - m["gc"])
        text = " ".join(f"{k}={v * 1e3:.3f}" for k, v in parts.items())
        # One write with its newline: the node's log lines share the pipe.
        sys.stdout.write(f"NODE_SHARE_MS {(done - m['received']) * 1e3:.3f} {len(response.plan.poses)} {text}\\n")
    return sent
_ds.DeferredService.on_request, _ds.DeferredService._send_once = _timed_request, _timed_send
_node.IllmPlannerNode._serve_plan = _timed_serve
from illm_planner.ros.node import main
raise SystemExit(main())
"""


class _TimedNode:
    """A node process run with :data:`NODE_SHARE_PRELUDE` from ``tree``; its shares collected as it logs them."""

    def __init__(self, tree: pathlib.Path, namespace: str = ""):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        args = ["-r", f"__ns:=/{namespace}"] if namespace else []
        if tree != REPO:
            env["PYTHONPATH"] = str(tree)  # its illm_planner and msg_adapters before the installed ones
        t0 = time.perf_counter()
        self.shares = []
        self.proc = subprocess.Popen([sys.executable, "-c", NODE_SHARE_PRELUDE, "--ros-args", *NODE_PARAMS, *args],
                                     cwd=tree, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for line in self.proc.stdout:
            if "ready in" in line:
                break
        else:
            self.stop()
            raise RuntimeError(f"node from {tree} exited before it was ready")
        self.launch_to_ready = time.perf_counter() - t0
        threading.Thread(target=self._read_logs, daemon=True).start()

    def _read_logs(self):
        for line in self.proc.stdout:
            if line.startswith("NODE_SHARE_MS "):
                words = line.split()
                try:
                    self.shares.append(dict([("total", float(words[1]))] + [
                        (k, float(v)) for k, v in (w.split("=") for w in words[3:])]))
                except ValueError:  # a line cut by another writer: not counted
                    pass

    def wait_shares(self, count: int, timeout: float = 5.0):
        deadline = time.monotonic() + timeout
        while len(self.shares) < count and time.monotonic() < deadline:
            time.sleep(0.05)

    def stop(self):
        self.proc.send_signal(2)
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def bench_round_trip(n: int, calls: int, nav2: bool = True):
    """Node in its own process (as a navigation stack would call it); client here.

    Returns the client's round trips (ms), the poses per answer, the seconds
    from launch to ready, the node's own share of each timed call (ms), the
    Nav2 action's figures (or None) and the client's decode of each answer (ms).
    """
    grid, start, goal = _problem_grid(n)
    node = _TimedNode(REPO)
    client = None
    try:
        client = _Client()
        if not client.client.wait_for_service(timeout_sec=TIMEOUT):
            raise TimeoutError("service did not appear")
        client.pub.publish(occupancy_grid_from_grid(grid))
        req = GetPlan.Request()
        req.start, req.goal = _pose(grid, start), _pose(grid, goal)
        client.first_path(req)  # also builds the per-map caches (pooled grid, tables)
        time.sleep(0.5)
        warm = len(node.shares)
        times, poses, decodes = client.timed_calls(req, calls)
        node.wait_shares(warm + calls)
        action = None
        if nav2 and client.action is not None:
            action = client.timed_goals(req, calls) + client.cancel_latencies(2000, 5)
            # With the coarse source the cancel may land in its sketch; with none, in the search itself.
            client.set_parameter("waypoint_source", "none")
            action += client.cancel_latencies(2000, 5, publish=False)
        return times, poses, node.launch_to_ready, node.shares[warm:], action, decodes
    finally:
        if client is not None:
            client.close()
        node.stop()


def bench_compare(other: pathlib.Path, n: int, calls: int):
    """The node of checkout ``other`` and this one at once, calls alternated: before/after under one load.

    ``other`` is a source tree of another commit (``git archive main | tar -x -C /tmp/base``) with the same
    node modules (those :data:`NODE_SHARE_PRELUDE` wraps); its numba cache is built on its first plan.
    Returns {"other" / "this": (round trips ms, node's shares, client's decodes ms)} and the poses of an answer.
    """
    grid, start, goal = _problem_grid(n)
    nodes, client = {}, None
    try:
        for name, tree in (("other", other), ("this", REPO)):
            nodes[name] = _TimedNode(tree, namespace=f"{name}_{os.getpid()}")
        client = _Client()
        req = GetPlan.Request()
        req.start, req.goal = _pose(grid, start), _pose(grid, goal)
        clients = {}
        for name in nodes:
            ns = f"/{name}_{os.getpid()}"
            clients[name] = client.node.create_client(GetPlan, f"{ns}/illm_planner/plan_path")
            if not clients[name].wait_for_service(timeout_sec=TIMEOUT):
                raise TimeoutError(f"{ns} service did not appear")
            client.node.create_publisher(OccupancyGrid, f"{ns}/map", MAP_QOS).publish(occupancy_grid_from_grid(grid))
        for name in nodes:
            deadline = time.monotonic() + TIMEOUT
            while not _wait(clients[name].call_async(req)).plan.poses:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"the {name} node never planned on the published map")
        time.sleep(0.5)
        warm = {name: len(node.shares) for name, node in nodes.items()}
        times = {name: [] for name in nodes}
        decodes = {name: [] for name in nodes}
        for i in range(calls):
            for name in (("other", "this") if i % 2 == 0 else ("this", "other")):
                ms, poses, decode_ms = _timed_call(clients[name], req)
                times[name].append(ms)
                decodes[name].append(decode_ms)
        for name, node in nodes.items():
            node.wait_shares(warm[name] + calls)
        return {name: (times[name], node.shares[warm[name]:], decodes[name]) for name, node in nodes.items()}, poses
    finally:
        if client is not None:
            client.close()
        for node in nodes.values():
            node.stop()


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


def bench_parts(n: int, runs: int = 15):
    """Where a round trip goes, in this process: planning, building, (de)serialising the response.

    ``build Path`` is the node's builder; ``build Path, collector running`` the
    same with Python's garbage collector left to run during the build, as it
    did before issue 17 (every few builds a full collection of the process).
    ``serialise`` is rclpy's conversion of the Python messages, what the
    node's ``send_response`` does before DDS writes the bytes; ``deserialise``
    what a Python client pays to decode the answer, and with its collector
    paused meanwhile (``gc.disable()`` around the call, its own choice).
    Returns {part: (median ms, max ms)} and the number of poses.
    """
    import contextlib
    import gc

    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message, serialize_message

    from illm_planner.config import PlannerConfig
    from illm_planner.planner import IllmPlanner
    from msg_adapters import path_from_cells
    from msg_adapters import poses as pose_builder

    grid, start, goal = _problem_grid(n)
    planner = IllmPlanner(PlannerConfig(waypoint_source="coarse", learning=False))
    parts = {k: [] for k in ("plan", "build Path", "build Path, collector running", "serialise", "deserialise",
                             "deserialise, collector paused")}
    planner.plan(grid, start, goal)
    start_pose, goal_pose = _pose(grid, start), _pose(grid, goal)
    paused = pose_builder._collector_paused

    def timed(key, fn, *args):
        t = time.perf_counter()
        out = fn(*args)
        parts[key].append((time.perf_counter() - t) * 1e3)
        return out

    for _ in range(runs):
        r = timed("plan", planner.plan, grid, start, goal)
        # What the node answers: r.poses (the taut path resampled, with the default smoothing).
        path = timed("build Path", path_from_cells, r.poses, grid, start_pose, goal_pose)
        pose_builder._collector_paused = contextlib.nullcontext
        try:
            timed("build Path, collector running", path_from_cells, r.poses, grid, start_pose, goal_pose)
        finally:
            pose_builder._collector_paused = paused
        data = timed("serialise", serialize_message, path)
        timed("deserialise", deserialize_message, data, Path)
        with paused():
            timed("deserialise, collector paused", deserialize_message, data, Path)
        gc.collect(0)  # what the paused decode left young, not charged to the next part
    return {k: (statistics.median(v), max(v)) for k, v in parts.items()}, len(path.poses)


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


def _share_text(shares) -> str:
    """The node's share (median, min, max) and the median of each of its parts."""
    if not shares:
        return "not measured"
    parts = ", ".join(f"{k} {statistics.median(s[k] for s in shares):.1f}" for k in shares[0] if k != "total")
    return f"{_median_text([s['total'] for s in shares])}; parts (median ms): {parts}"


def _verdict(what: str, value: float, target: float, unit: str, note: str = "") -> str:
    """``MET`` or ``MISS``: ``value`` against the target ``<= target``, one line."""
    return (f"{'MET ' if value <= target else 'MISS'} {what}: {value:.1f} {unit} (target <= {target:g} {unit})"
            + (f"; {note}" if note else ""))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=20)
    ap.add_argument("--size", type=int, default=1000)
    ap.add_argument("--large", type=int, default=4000, help="second map size for the node's share; 0 = skip")
    ap.add_argument("--compare-with", type=pathlib.Path, metavar="TREE",
                    help="only the node's share at both sizes, against the node of the checkout TREE "
                         "(e.g. `git archive main | tar -x -C /tmp/base`), both running, calls alternated")
    args = ap.parse_args(argv)

    if args.compare_with:
        verdicts = []
        for n in (args.size, args.large):
            if n:
                runs, poses = bench_compare(args.compare_with.resolve(), n, args.calls)
                print(f"{n}x{n}, {poses} poses, {args.calls} calls to each node, alternated:")
                for name, (times, shares, decodes) in runs.items():
                    print(f"  {name} ({args.compare_with if name == 'other' else REPO}): round trip "
                          f"{_median_text(times)} (the client's decode {_median_text(decodes)}); "
                          f"node's share {_share_text(shares)}")
                times, shares, decodes = runs["this"]
                if n == args.size:
                    verdicts.append(_verdict(f"round trip {n}x{n} (this)", statistics.median(times), 40.0, "ms",
                                             f"the client's decode alone {statistics.median(decodes):.1f} ms"))
                if n == args.large:
                    verdicts.append(_verdict(f"node's share {n}x{n} (this)",
                                             statistics.median(s["total"] for s in shares), 60.0, "ms"))
        print("\n".join(verdicts))
        return 0

    verdicts = []
    conv = bench_conversion()
    print(f"conversion 4000x4000: median {statistics.median(conv):.1f} ms "
          f"(min {min(conv):.1f}, max {max(conv):.1f}; target <= 150 ms)")
    verdicts.append(_verdict("conversion 4000x4000", statistics.median(conv), 150.0, "ms"))
    times, poses, launch, shares, action, decodes = bench_round_trip(args.size, args.calls)
    print(f"round trip {args.size}x{args.size} coarse, node in its own process, {args.calls} calls: "
          f"median {statistics.median(times):.1f} ms (min {min(times):.1f}, max {max(times):.1f}; "
          f"{poses} poses; target <= 40 ms)")
    print(f"  the client's decode of the same answer (its bytes decoded again in the client process): "
          f"{_median_text(decodes)}; round trip less the decode estimate, median "
          f"{statistics.median(t - d for t, d in zip(times, decodes)):.1f} ms")
    print(f"  node's share (request received to response sent): {_share_text(shares)}")
    verdicts.append(_verdict(f"round trip {args.size}x{args.size}", statistics.median(times), 40.0, "ms",
                             f"the client's decode alone {statistics.median(decodes):.1f} ms, "
                             f"the node's share {statistics.median(s['total'] for s in shares):.1f} ms"))
    if action is not None:
        a_times, a_poses, cancels, full, cancels_none, full_none = action
        print(f"ComputePathToPose round trip, same node and query, {args.calls} goals: median "
              f"{statistics.median(a_times):.1f} ms (min {min(a_times):.1f}, max {max(a_times):.1f}; {a_poses} "
              f"poses); {statistics.median(a_times) / statistics.median(times):.2f}x GetPlan's median")
        for source, c, f in (("coarse", cancels, full), ("none", cancels_none, full_none)):
            print(f"cancel, waypoint source {source}: request to CANCELED result, {len(c)} goals on 2000x2000 "
                  f"(the whole plan {f:.2f} s): median {statistics.median(c) * 1e3:.0f} ms, "
                  f"max {max(c) * 1e3:.0f} ms (target <= 200 ms)")
            verdicts.append(_verdict(f"cancel, source {source}, max", max(c) * 1e3, 200.0, "ms"))
    print(f"start-up: process launch to ready {launch:.2f} s (target <= 3 s)")
    verdicts.append(_verdict("start-up", launch, 3.0, "s"))
    if args.large:
        times, poses, _launch, shares, _action, decodes = bench_round_trip(args.large, args.calls, nav2=False)
        print(f"round trip {args.large}x{args.large} coarse: median {statistics.median(times):.1f} ms, {poses} poses "
              f"(the client's decode {_median_text(decodes)}); "
              f"node's share {_share_text(shares)} (target <= 60 ms)")
        verdicts.append(_verdict(f"node's share {args.large}x{args.large}",
                                 statistics.median(s["total"] for s in shares), 60.0, "ms"))
    times, ready = bench_in_process(args.size, args.calls)
    print(f"round trip, node and client in one process (one GIL): median {statistics.median(times):.1f} ms; "
          f"construct to service discoverable {ready:.2f} s")
    for n in (args.size, args.large):
        if n:
            parts, poses = bench_parts(n)
            print(f"parts {n}x{n}, {poses} poses, one process (median / max ms): "
                  + ", ".join(f"{k} {med:.1f} / {top:.1f}" for k, (med, top) in parts.items()))
    print("\n".join(verdicts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
