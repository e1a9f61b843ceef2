"""Figures for issue 18 item 6: a huge map on the topic, and a parameter change during a conversion.

Run: ``.venv/bin/python -m illm_planner.benchmarks.bench_map_cap [--size 12000] [--repo DIR] [--param NAME:=VALUE]``.
Starts ``python -m illm_planner.ros.node`` from ``--repo`` (default this checkout; give an older checkout to
compare) in its own process, publishes one ``size`` x ``size`` free map (robot_radius 0.2 m) and prints

* ``map``: seconds from publishing to the node's "map ... accepted" / "map rejected" line, and that line;
* ``rss``: the node's peak resident memory (VmHWM) before and after;
* ``parameter``: the slowest of the ``select_count`` changes made while the map was handled.

Timings on a shared machine vary; this prints, it does not assert.
"""

from __future__ import annotations

import argparse
import os
import pathlib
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
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

from illm_planner.ros.node import MAP_QOS  # noqa: E402


def peak_rss_mb(pid: int) -> float:
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=12000)
    ap.add_argument("--repo", default=str(REPO))
    ap.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="another node parameter, e.g. max_map_cells:=200000000 to convert the map")
    args = ap.parse_args(argv)
    env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0")
    params = [a for p in ("learning:=false", "robot_radius:=0.2", *args.param) for a in ("-p", p)]
    proc = subprocess.Popen([sys.executable, "-m", "illm_planner.ros.node", "--ros-args", *params], cwd=args.repo,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines, ready, done = [], threading.Event(), threading.Event()

    def read():
        for line in proc.stdout:
            lines.append(line)
            if "ready in" in line:
                ready.set()
            if "map 1 accepted" in line or "map rejected" in line:
                done.set()
        ready.set()
        done.set()

    threading.Thread(target=read, daemon=True).start()
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_map_cap", context=ctx)
    executor = MultiThreadedExecutor(context=ctx)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        assert ready.wait(60.0), "".join(lines)
        client = AsyncParameterClient(node, "illm_planner")
        assert client.wait_for_services(timeout_sec=30.0)
        before = peak_rss_mb(proc.pid)
        n = args.size
        msg = OccupancyGrid()
        msg.header.frame_id = "map"
        msg.info.resolution = 0.05
        msg.info.width = msg.info.height = n
        msg.info.origin.orientation.w = 1.0
        msg.data = np.zeros(n * n, np.int8)
        pub = node.create_publisher(OccupancyGrid, "map", MAP_QOS)
        time.sleep(1.0)  # matched
        t0 = time.monotonic()
        pub.publish(msg)
        slowest, value = 0.0, 2
        while not done.wait(0.0) and time.monotonic() - t0 < 300:
            value = 5 - value
            t1 = time.monotonic()
            fut = client.set_parameters([Parameter("select_count", value=value)])
            while not fut.done() and time.monotonic() - t1 < 120:
                time.sleep(0.005)
            slowest = max(slowest, time.monotonic() - t1)
        seconds = time.monotonic() - t0
        line = next((x for x in lines if "map 1 accepted" in x or "map rejected" in x), "(no answer)").strip()
        print(f"map {n} x {n}: {seconds:.1f} s to the node's answer: {line[-200:]}")
        print(f"rss: node peak {before:.0f} MB before, {peak_rss_mb(proc.pid):.0f} MB after")
        print(f"parameter: slowest select_count change while the map was handled {slowest:.2f} s")
    finally:
        proc.send_signal(2)
        proc.wait(30)
        executor.shutdown(timeout_sec=5.0)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
