"""Cold start: seconds from launching a freshly installed node to its first plan.

Run: ``.venv/bin/python -m illm_planner.benchmarks.bench_cold_start [--source DIR] [--size 1000]``. For the
checkout ``DIR`` (default: this one) it prints two figures, each from a new
``illm_planner_node`` process (``python -m illm_planner.ros.node``) asked for
a plan on a paper-style N x N random-line map with the node's defaults
(coarse waypoints, smoothing on), timed from the process launch to the first
GetPlan response that holds a path:

* ``installed``: the checkout built as a wheel (``pip wheel --no-deps``, which
  runs its setup.py like ``pip install`` and ``colcon build`` do) and installed
  into an empty directory: what a fresh machine or container starts with;
* ``no cache``: the checkout's sources copied without any ``__pycache__``,
  so numba finds no cache at all and compiles what the node uses.

``NUMBA_CACHE_DIR`` is unset for the node (numba would use that directory
instead of the cache beside the sources), and the sources are writable, so
numba uses no user-wide cache either: nothing warmed by hand elsewhere counts. Run it once with ``--source``
pointing at a checkout of the base commit for the figures before a change.
Timings on a shared machine vary; this prints, it does not assert.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import threading
import time

from nav_msgs.srv import GetPlan

from msg_adapters import occupancy_grid_from_grid

from . import bench_node  # the client side and the map of the node benchmark

REPO = pathlib.Path(__file__).resolve().parents[2]

TARGET_S = 5.0


def _install(source: pathlib.Path, work: pathlib.Path) -> pathlib.Path:
    """Build ``source`` as a wheel and install it (no dependencies) into ``work/site``."""
    wheels, site = work / "wheels", work / "site"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(pip + ["wheel", "--no-deps", "-w", str(wheels), str(source)], check=True,
                   stdout=subprocess.DEVNULL)
    wheel = next(wheels.glob("illm_planner-*.whl"))
    subprocess.run(pip + ["install", "--no-deps", "--target", str(site), str(wheel)], check=True,
                   stdout=subprocess.DEVNULL)
    return site


def _copy_sources(source: pathlib.Path, work: pathlib.Path) -> pathlib.Path:
    """The checkout's packages without any compiled file or cache."""
    site = work / "src"
    for pkg in ("illm_planner", "msg_adapters"):
        shutil.copytree(source / pkg, site / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return site


def time_to_first_plan(site: pathlib.Path, size: int, cwd: pathlib.Path) -> float:
    """Seconds from launching the node (imported from ``site``) to its first answer with a path."""
    grid, start, goal = bench_node._problem_grid(size)
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(site))
    env.pop("NUMBA_CACHE_DIR", None)
    t0 = time.perf_counter()
    # cwd: an empty directory, so ``python -m`` finds the package only in ``site``.
    proc = subprocess.Popen([sys.executable, "-m", "illm_planner.ros.node", "--ros-args", *bench_node.NODE_PARAMS],
                            cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()  # drain logs
    client = bench_node._Client()
    try:
        if not client.client.wait_for_service(timeout_sec=bench_node.TIMEOUT):
            raise TimeoutError("service did not appear")
        client.pub.publish(occupancy_grid_from_grid(grid))
        req = GetPlan.Request()
        req.start, req.goal = bench_node._pose(grid, start), bench_node._pose(grid, goal)
        client.first_path(req)
        return time.perf_counter() - t0
    finally:
        client.close()
        proc.send_signal(2)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--source", type=pathlib.Path, default=REPO, help="checkout to install and start")
    ap.add_argument("--size", type=int, default=1000)
    ap.add_argument("--modes", nargs="+", choices=("installed", "no-cache"), default=["installed", "no-cache"])
    args = ap.parse_args(argv)
    source = args.source.resolve()
    with tempfile.TemporaryDirectory(prefix="illm_cold_") as tmp:
        work = pathlib.Path(tmp)
        for mode in args.modes:
            t = time.perf_counter()
            site = _install(source, work / mode) if mode == "installed" else _copy_sources(source, work / mode)
            prepared = time.perf_counter() - t
            cwd = work / mode / "cwd"
            cwd.mkdir(parents=True)
            seconds = time_to_first_plan(site, args.size, cwd)
            print(f"cold start {mode:9s} {source}: launch to first plan ({args.size}x{args.size}, defaults) "
                  f"{seconds:.2f} s (target <= {TARGET_S:g} s; install/copy took {prepared:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
