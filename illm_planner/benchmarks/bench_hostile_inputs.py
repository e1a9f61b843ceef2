"""Figures for hostile inputs (issue 18, items 5, 9 and 11): time, peak RSS, output size.

Run: ``.venv/bin/python -m illm_planner.benchmarks.bench_hostile_inputs [--skip-node]``. Prints one line per case:

* the CLI (``illm-planner plan``, its own process) on a 3 GB sparse MovingAI
  ``.map`` (header 32768 x 32768), a map YAML naming a 3 GB sparse ``.pgm``
  (header P5 32768 x 32768) and a 537-byte "billion laughs" map YAML: exit
  code, seconds, the child's peak RSS and how many bytes it wrote to stderr;
* the node (``python -m illm_planner.ros.node``, its own process) sent a map
  whose frame id is 1 MB, then a plan request in that frame: whether the map
  was accepted, the answer's serialised bytes, the node's peak RSS (VmHWM).

The sparse files hold no disk blocks. Run on code from before issue 18 the
3 GB cases read the whole file (20-50 s, 6-19 GB): mind the machine.
Timings on a shared machine vary; this prints, it does not assert.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import threading
import time

REPO = pathlib.Path(__file__).resolve().parents[2]
GB3 = 3 << 30
YAML_TAIL = "resolution: 0.05\norigin: [0, 0, 0]\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


def _sparse(path: pathlib.Path, head: bytes, size: int = GB3) -> pathlib.Path:
    with open(path, "wb") as f:
        f.write(head)
        f.truncate(size)
    return path


def _laughs(levels: int = 8) -> str:
    lines = ['l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]" for i in range(1, levels)]
    return "\n".join(lines) + f"\nimage: *l{levels - 1}\n" + YAML_TAIL


def cli_cases(tmp: pathlib.Path):
    big_map = _sparse(tmp / "huge.map", b"type octile\nheight 32768\nwidth 32768\nmap\n")
    _sparse(tmp / "huge.pgm", b"P5\n32768 32768\n255\n")
    pgm_yaml = tmp / "huge_pgm.yaml"
    pgm_yaml.write_text("image: huge.pgm\n" + YAML_TAIL)
    laughs = tmp / "laughs.yaml"
    laughs.write_text(_laughs())
    return [("3 GB sparse .map", big_map), ("YAML naming a 3 GB .pgm", pgm_yaml),
            (f"{laughs.stat().st_size}-byte billion-laughs YAML", laughs)]


def run_cli(path: pathlib.Path):
    """Exit code, seconds, peak RSS (MB) and stderr bytes (and its start) of one ``plan`` run."""
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen([sys.executable, "-m", "illm_planner.cli", "plan", "--map", str(path),
                                 "--start", "0", "0", "--goal", "1", "1", "--waypoints", "none"],
                                cwd=REPO, stdout=subprocess.DEVNULL, stderr=err)
        _pid, status, usage = os.wait4(proc.pid, 0)  # this child's own peak RSS
        proc.returncode = os.waitstatus_to_exitcode(status)
        seconds = time.perf_counter() - t0
        size = err.tell()
        err.seek(0)
        head = err.read(160)
    return proc.returncode, seconds, usage.ru_maxrss / 1024, size, head


def node_huge_frame_id(frame_bytes: int = 1 << 20):
    """Accepted?, answer bytes, node VmHWM (MB) for a map and a request in a ``frame_bytes`` frame id."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from illm_planner.ros.domain import claim_domain_id
    claim_domain_id()
    import numpy as np
    import rclpy
    from nav_msgs.msg import OccupancyGrid
    from nav_msgs.srv import GetPlan
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import serialize_message

    from illm_planner.core.grid import Frame, Grid
    from illm_planner.ros.node import MAP_QOS
    from msg_adapters import occupancy_grid_from_grid

    frame = "f" * frame_bytes
    proc = subprocess.Popen([sys.executable, "-m", "illm_planner.ros.node"], cwd=REPO, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    lines = []
    ready = threading.Event()

    def read():
        for line in proc.stdout:
            lines.append(line[:300])
            if "ready in" in line:
                ready.set()

    threading.Thread(target=read, daemon=True).start()
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_hostile_client", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        if not ready.wait(120):
            raise RuntimeError("node never became ready")
        pub = node.create_publisher(OccupancyGrid, "map", MAP_QOS)
        client = node.create_client(GetPlan, "/illm_planner/plan_path")
        if not client.wait_for_service(timeout_sec=60):
            raise RuntimeError("no service")
        msg = occupancy_grid_from_grid(Grid(np.zeros((200, 200), np.int8), frame=Frame(0.05, 0, 0, 0, "map")))
        msg.header.frame_id = frame
        pub.publish(msg)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any("map 1 accepted" in ln or "map rejected" in ln
                                                      for ln in lines):
            time.sleep(0.1)
        accepted = any("map 1 accepted" in ln for ln in lines)
        req = GetPlan.Request()
        for pose, xy in ((req.start, (0.125, 0.125)), (req.goal, (9.875, 9.875))):
            pose.header.frame_id = frame
            pose.pose.position.x, pose.pose.position.y = xy
            pose.pose.orientation.w = 1.0
        done = threading.Event()
        future = client.call_async(req)
        future.add_done_callback(lambda _f: done.set())
        answer = serialize_message(future.result().plan) if done.wait(120) else None
        with open(f"/proc/{proc.pid}/status") as f:
            hwm = next(int(ln.split()[1]) for ln in f if ln.startswith("VmHWM")) / 1024
        reason = next((ln.strip()[-160:] for ln in lines if "map rejected" in ln), "")
        return accepted, None if answer is None else len(answer), hwm, reason
    finally:
        executor.shutdown(timeout_sec=5)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        proc.send_signal(2)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skip-node", action="store_true", help="only the CLI cases")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="illm_hostile_") as tmp:
        for name, path in cli_cases(pathlib.Path(tmp)):
            rc, seconds, peak, err_bytes, head = run_cli(path)
            print(f"cli {name}: exit {rc} after {seconds:.2f} s, peak RSS {peak:.0f} MB, {err_bytes} bytes on stderr: "
                  f"{head.decode('utf-8', 'replace').strip()[:120]}")
    if not args.skip_node:
        accepted, answer, hwm, reason = node_huge_frame_id()
        print(f"node 1 MB frame id: map {'accepted' if accepted else 'rejected'}, answer {answer} bytes, "
              f"node peak RSS {hwm:.0f} MB{'; ' + reason if reason else ''}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
