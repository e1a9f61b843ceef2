"""Start, plan, SIGTERM, in a loop, on a loaded machine (not a test: a bounded reproduction run).

Run: ``.venv/bin/python test/ros/sigterm_loop.py [--minutes 10] [--load 3] [--pythonpath DIR]``

Each round starts the installed node in its own process, publishes a
1500 x 1500 map with long walls, sends 6 GetPlan requests without waiting and
a second map, then sends SIGTERM (or SIGINT) after a random 0-2 s: mid map
conversion, mid search, or idle. Prints each round whose exit code is not 0,
that took over 10 s, or whose output has "Fatal Python error" or a
Traceback, and the counts. ``--pythonpath`` runs another copy of the
package in the node process (the code before a change); each round's output
then shows which copy ran (the "ready" line's traceback paths, if any).
"""

import argparse
import pathlib
import random
import signal
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent), str(HERE)]
import conftest  # noqa: E402,F401 - discovery on this host, a domain of its own
import numpy as np  # noqa: E402
from ros_harness import RosHarness  # noqa: E402
from test_node_hardening import NodeProcess, grid_msg  # noqa: E402

BURN = "import time\nt = time.time() + 1200\nwhile time.time() < t:\n    pass\n"


def walled_map(n, gap_row):
    v = np.zeros((n, n), dtype=np.int8)
    v[: n - 20, n // 3] = 100
    v[gap_row:, 2 * n // 3] = 100
    return grid_msg(v)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--load", type=int, default=3)
    ap.add_argument("--pythonpath", default="")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    # First on the node's sys.path: `python -m` would put the checkout (its cwd) before PYTHONPATH.
    prelude = f"import sys; sys.path.insert(0, {a.pythonpath!r})" if a.pythonpath else ""
    rng = random.Random(a.seed)
    burners = [subprocess.Popen([sys.executable, "-c", BURN]) for _ in range(a.load)]
    ros = RosHarness()
    n = 1500
    maps = [walled_map(n, 20), walled_map(n, 40)]
    start, goal = (0.125, 0.125), ((n - 3) * 0.05 + 0.025, (n - 3) * 0.05 + 0.025)
    rounds = bad = 0
    worst = 0.0
    t_end = time.monotonic() + a.minutes * 60
    try:
        while time.monotonic() < t_end:
            sig = rng.choice([signal.SIGTERM, signal.SIGTERM, signal.SIGINT])
            node = NodeProcess("learning:=true", "waypoint_source:=coarse", "time_limit:=5.0", prelude=prelude)
            try:
                ros.client.wait_for_service(timeout_sec=30.0)
                ros.publish_map(maps[0])
                for _ in range(6):
                    ros.client.call_async(ros.request(start, goal))
                ros.publish_map(maps[1])
                time.sleep(rng.uniform(0.0, 2.0))
                rc, seconds = node.stop(sig, timeout=30.0)
            finally:
                node.kill()
            rounds += 1
            worst = max(worst, seconds)
            out = node.output
            crashed = "Fatal Python error" in out or "Traceback" in out
            if rc != 0 or seconds > 10.0 or crashed:
                bad += 1
                print(f"round {rounds}: {signal.Signals(sig).name} -> rc {rc} after {seconds:.1f} s\n"
                      f"{out[-4000:]}\n---", flush=True)
    finally:
        for b in burners:
            b.kill()
        ros.close()
    print(f"{rounds} rounds, load {a.load}: {bad} bad (rc != 0, > 10 s, or a crash/traceback); "
          f"slowest exit {worst:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
