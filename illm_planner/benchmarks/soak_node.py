"""Soak the node: many clients at once while maps are republished and parameters change.

Run: ``.venv/bin/python -m illm_planner.benchmarks.soak_node [--clients 32] [--seconds 60] [--size 1000]``.

The node runs in its own process (``python -m illm_planner.ros.node``,
coarse waypoints, no learning). ``--clients`` clients, spread over
``--procs`` client processes (each its own rclpy context, so DDS and the
GIL are not one process's), call ``/illm_planner/plan_path`` back to back
with random start/goal pairs on a paper-style random-line map. Meanwhile
this process republishes the map every ``--map-period`` seconds,
alternating between two versions (the second adds a wall with gaps), and
every ``--param-period`` seconds toggles ``robot_radius`` between 0 and
one cell (which re-inflates the current map) and ``select_count``.

First one client calls alone for ``--baseline-seconds`` (the latency
baseline). Prints requests sent / answered / valid / failed (with the node's logged
reasons), unanswered ones, latency percentiles, the node's peak RSS, how
long parameter calls took, then the time the node takes to exit on SIGINT
and on SIGTERM while clients are still calling (and its exit codes).

A path is valid when it starts at the requested start, ends at the goal,
moves between neighbouring cells and stays on free cells of one of the two
map versions. A failure is an empty path; its reason is in the node's log.
Clients use ``SERVICE_QOS`` (a deep response queue): under Fast DDS every
client's response reader receives every response the service sends.

Timings on a shared machine vary; this prints, it does not assert.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from illm_planner.ros.domain import claim_domain_id

REPO = pathlib.Path(__file__).resolve().parents[2]

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
claim_domain_id()

import rclpy  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from nav_msgs.srv import GetPlan  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

from illm_planner.core.grid import Frame, Grid  # noqa: E402
from illm_planner.ros.node import MAP_QOS, SERVICE_QOS  # noqa: E402
from msg_adapters import occupancy_grid_from_grid  # noqa: E402

SERVICE = "/illm_planner/plan_path"
RES = 0.05
CALL_TIMEOUT = 60.0


# --------------------------------------------------------------------------- maps and queries
def maps(n: int):
    """Two versions of one map (blocked masks): a paper-style line map, and it with a gappy wall."""
    try:
        from illm_planner.evaluation.generate import make_problem

        a = make_problem("lines", n, 0).blocked.copy()
    except ImportError:
        rng = np.random.default_rng(0)
        a = rng.random((n, n)) < 0.02
    b = a.copy()
    x = n // 2
    b[:, x] = True
    for gap in range(n // 10, n, n // 5):
        b[gap:gap + max(3, n // 100), x] = False
    return a, b


def queries(a, b, count: int, seed: int = 0):
    """Start/goal cell pairs free on both map versions."""
    free = np.argwhere(~a & ~b)
    rng = np.random.default_rng(seed)
    picks = free[rng.integers(0, len(free), size=(count, 2))]
    return [((int(s[1]), int(s[0])), (int(g[1]), int(g[0]))) for s, g in picks]


def pose(cell):
    p = PoseStamped()
    p.header.frame_id = "map"
    p.pose.position.x = (cell[0] + 0.5) * RES
    p.pose.position.y = (cell[1] + 0.5) * RES
    p.pose.orientation.w = 1.0
    return p


def path_valid(path, start, goal, versions) -> bool:
    """Starts and ends where asked, steps between neighbours, all on free cells of one version."""
    pts = np.array([(p.pose.position.x, p.pose.position.y) for p in path.poses])
    if len(pts) < 2:
        return False
    if not (np.allclose(pts[0], [(start[0] + 0.5) * RES, (start[1] + 0.5) * RES]) and
            np.allclose(pts[-1], [(goal[0] + 0.5) * RES, (goal[1] + 0.5) * RES])):
        return False
    cells = np.floor(pts / RES).astype(np.int64)
    if np.abs(np.diff(cells, axis=0)).max() > 1:
        return False
    n = versions[0].shape[0]
    if cells.min() < 0 or cells.max() >= n:
        return False
    return any(not blocked[cells[:, 1], cells[:, 0]].any() for blocked in versions)


# --------------------------------------------------------------------------- client process
def run_clients(args) -> int:
    """One client process: ``--worker-clients`` callers back to back until stdin says stop."""
    a, b = maps(args.size)
    qs = queries(a, b, 1000, seed=args.worker_seed)
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(f"soak_clients_{os.getpid()}", context=ctx)
    executor = MultiThreadedExecutor(num_threads=2, context=ctx)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    clients = [node.create_client(GetPlan, SERVICE, qos_profile=SERVICE_QOS) for _ in range(args.worker_clients)]
    for c in clients:
        if not c.wait_for_service(timeout_sec=60):
            print(json.dumps({"error": "service not found"}), flush=True)
            return 1
    print("READY", flush=True)
    stop = threading.Event()
    lock = threading.Lock()
    stats = collections.Counter()
    latencies = []

    def caller(i, client):
        k = i
        while not stop.is_set():
            s, g = qs[k % len(qs)]
            k += len(clients)
            req = GetPlan.Request()
            req.start, req.goal = pose(s), pose(g)
            done = threading.Event()
            t0 = time.perf_counter()
            future = client.call_async(req)
            future.add_done_callback(lambda _f, done=done: done.set())
            with lock:
                stats["sent"] += 1
            if not done.wait(CALL_TIMEOUT):
                with lock:
                    stats["unanswered"] += 1
                continue
            ms = (time.perf_counter() - t0) * 1e3
            path = future.result().plan
            with lock:
                stats["answered"] += 1
                latencies.append(ms)
                if not path.poses:
                    stats["failed"] += 1
                elif path_valid(path, s, g, (a, b)):
                    stats["valid"] += 1
                else:
                    stats["invalid"] += 1

    threads = [threading.Thread(target=caller, args=(i, c), daemon=True) for i, c in enumerate(clients)]
    for t in threads:
        t.start()
    sys.stdin.readline()  # the parent says stop (or closes the pipe)
    stop.set()
    for t in threads:
        t.join(CALL_TIMEOUT + 5)
    print(json.dumps({"stats": dict(stats), "latencies": latencies}), flush=True)
    executor.shutdown(timeout_sec=5)
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    return 0


# --------------------------------------------------------------------------- the soak
class NodeProc:
    def __init__(self):
        env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "illm_planner.ros.node", "--ros-args", "-p", "waypoint_source:=coarse",
             "-p", "learning:=false"], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines = []
        ready = threading.Event()

        def read():
            for line in self.proc.stdout:
                self.lines.append(line)
                if "ready in" in line:
                    ready.set()
            ready.set()

        threading.Thread(target=read, daemon=True).start()
        if not ready.wait(120) or self.proc.poll() is not None:
            raise RuntimeError("node did not start:\n" + "".join(self.lines))
        self.peak_rss_kb = 0
        self._sampling = True
        threading.Thread(target=self._sample, daemon=True).start()

    def _sample(self):
        while self._sampling and self.proc.poll() is None:
            try:
                text = pathlib.Path(f"/proc/{self.proc.pid}/status").read_text()
                hwm = int(re.search(r"VmHWM:\s+(\d+)", text).group(1))
                self.peak_rss_kb = max(self.peak_rss_kb, hwm)
            except (OSError, AttributeError):
                pass
            time.sleep(0.5)

    def stop(self, sig) -> tuple:
        self._sampling = False
        t0 = time.perf_counter()
        self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(60)
        except subprocess.TimeoutExpired:
            rc = "hung (killed after 60 s)"
            self.proc.kill()
            self.proc.wait()
        return rc, time.perf_counter() - t0


def start_clients(args, total: int):
    per = [total // args.procs + (i < total % args.procs) for i in range(args.procs)]
    procs = []
    for i, m in enumerate(per):
        if m:
            procs.append(subprocess.Popen(
                [sys.executable, "-m", __spec__.name, "--worker-clients", str(m), "--worker-seed", str(i),
                 "--size", str(args.size)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True))
    for p in procs:
        line = p.stdout.readline()
        if "READY" not in line:
            raise RuntimeError(f"client process failed: {line!r}")
    return procs


def stop_clients(procs):
    results = []
    for p in procs:
        p.stdin.write("stop\n")
        p.stdin.flush()
    for p in procs:
        out, _ = p.communicate(timeout=CALL_TIMEOUT + 30)
        results.append(json.loads(out.strip().splitlines()[-1]))
    return results


class Driver:
    """This process: map publisher and parameter client."""

    def __init__(self, args):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("soak_driver", context=self.ctx)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.ctx)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()
        self.pub = self.node.create_publisher(OccupancyGrid, "map", MAP_QOS)
        a, b = maps(args.size)
        frame = Frame(RES, 0.0, 0.0, 0.0, "map")
        self.msgs = [occupancy_grid_from_grid(Grid.from_blocked(m, frame=frame)) for m in (a, b)]
        self.params = AsyncParameterClient(self.node, "illm_planner")

    def wait_params(self):
        if not self.params.wait_for_services(timeout_sec=60):
            raise RuntimeError("parameter services not found")

    def set_param(self, name, value) -> float:
        t0 = time.perf_counter()
        future = self.params.set_parameters([Parameter(name, value=value)])
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(60):
            return float("inf")
        return (time.perf_counter() - t0) * 1e3

    def close(self):
        self.executor.shutdown(timeout_sec=5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def percentile(values, q):
    return float(np.percentile(values, q)) if values else float("nan")


def soak(args) -> int:
    driver = Driver(args)
    node = NodeProc()
    try:
        driver.wait_params()
        driver.pub.publish(driver.msgs[0])
        time.sleep(1.0)
        # Baseline in the same run: one client alone, same queries.
        solo = start_clients(args, 1)
        time.sleep(args.baseline_seconds)
        solo_latencies = [ms for r in stop_clients(solo) for ms in r["latencies"]]
        clients = start_clients(args, args.clients)
        t0 = time.monotonic()
        next_map, next_param = t0 + args.map_period, t0 + args.param_period
        maps_sent, param_ms, toggle = 1, [], 0
        while time.monotonic() - t0 < args.seconds:
            now = time.monotonic()
            if now >= next_map:
                driver.pub.publish(driver.msgs[maps_sent % 2])
                maps_sent += 1
                next_map += args.map_period
            if now >= next_param:
                toggle ^= 1
                param_ms.append(driver.set_param("robot_radius", RES if toggle else 0.0))
                param_ms.append(driver.set_param("select_count", 3 if toggle else 2))
                next_param += args.param_period
            time.sleep(0.05)
        results = stop_clients(clients)
        elapsed = time.monotonic() - t0
        if toggle:
            driver.set_param("robot_radius", 0.0)
        peak_kb = node.peak_rss_kb
        alive = node.proc.poll() is None
        soak_lines = len(node.lines)
        # Shutdown under load: clients keep calling while the signal arrives.
        loaders = start_clients(args, args.clients)
        time.sleep(3.0)
        rc_int, t_int = node.stop(signal.SIGINT)
        node_out = "".join(node.lines)
        for p in loaders:
            p.kill()
        node2 = NodeProc()
        driver.pub.publish(driver.msgs[0])
        loaders = start_clients(args, args.clients)
        time.sleep(3.0)
        rc_term, t_term = node2.stop(signal.SIGTERM)
        node2_out = "".join(node2.lines)
        for p in loaders:
            p.kill()
    finally:
        for proc in (node,) + ((node2,) if "node2" in locals() else ()):
            if proc.proc.poll() is None:
                proc.proc.kill()
        driver.close()

    stats = collections.Counter()
    latencies = []
    for r in results:
        stats.update(r["stats"])
        latencies.extend(r["latencies"])
    soak_out = node_out.splitlines()[:soak_lines]
    reasons = collections.Counter(m.group(1) for line in soak_out
                                  for m in re.finditer(r"plan_path failed: (internal error \w+|\w+)", line))
    print(f"soak: {args.clients} clients in {args.procs} processes, {elapsed:.0f} s, {args.size}x{args.size} map "
          f"republished {maps_sent - 1} times, {len(param_ms)} parameter changes")
    print(f"requests sent {stats['sent']}, answered {stats['answered']}, valid paths {stats['valid']}, "
          f"clear failures (empty path) {stats['failed']}, invalid paths {stats['invalid']}, "
          f"unanswered after {CALL_TIMEOUT:.0f} s {stats['unanswered']}")
    print("failure reasons logged by the node: " + (", ".join(f"{k} {v}" for k, v in reasons.most_common()) or "none"))
    print(f"latency ms: p50 {percentile(latencies, 50):.1f}, p90 {percentile(latencies, 90):.1f}, "
          f"p99 {percentile(latencies, 99):.1f}, max {max(latencies, default=float('nan')):.1f}; "
          f"throughput {stats['answered'] / elapsed:.1f} answers/s")
    print(f"baseline, one client alone: p50 {percentile(solo_latencies, 50):.1f} ms, "
          f"p99 {percentile(solo_latencies, 99):.1f} ms ({len(solo_latencies)} calls); under load p50 is "
          f"{percentile(latencies, 50) / percentile(solo_latencies, 50):.1f}x, p99 "
          f"{percentile(latencies, 99) / percentile(solo_latencies, 99):.1f}x")
    print(f"parameter set round trip ms: median {percentile(param_ms, 50):.1f}, max {max(param_ms, default=0):.1f}")
    print(f"node peak RSS {peak_kb / 1024:.0f} MB; node alive at the end of the soak: {alive}")
    print(f"shutdown under load ({args.clients} clients calling): SIGINT exit {rc_int} in {t_int:.2f} s, "
          f"SIGTERM exit {rc_term} in {t_term:.2f} s")
    for out in (node_out, node2_out):
        if "Traceback" in out:
            print("node printed a traceback:\n" + out[out.index("Traceback"):][:3000])
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=32)
    ap.add_argument("--procs", type=int, default=4, help="client processes the clients are spread over")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--size", type=int, default=1000)
    ap.add_argument("--map-period", type=float, default=5.0)
    ap.add_argument("--param-period", type=float, default=7.0)
    ap.add_argument("--baseline-seconds", type=float, default=5.0, help="one client alone first, for the ratio")
    ap.add_argument("--worker-clients", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--worker-seed", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker_clients:
        return run_clients(args)
    return soak(args)


if __name__ == "__main__":
    raise SystemExit(main())
