"""Are a client's first GetPlan answers lost under load? (not a test: a bounded reproduction run)

Run: ``.venv/bin/python test/ros/first_answers.py [--fresh-nodes 25] [--fresh-clients 40] [--load 3]``

``--load`` busy loops run in subprocesses for the whole run. Then, with the
installed node in its own process (``python -m illm_planner.ros.node``):

* fresh nodes: a new node process each time, and the harness's client calls
  it right after ``wait_for_service`` (no map yet: the answer is immediate);
* fresh clients: one node process, a new client each time, the same call.

Each call waits 5 s for its answer (raw ``call_async``, no resend). Prints the
answers lost and how often the node said it dropped a response and sent it
again (see docs/ros2_node.md, "A client's first answers").
"""

import argparse
import pathlib
import subprocess
import sys
import threading
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent), str(HERE)]
import conftest  # noqa: E402,F401 - discovery on this host, a domain of its own
from nav_msgs.srv import GetPlan  # noqa: E402
from ros_harness import SERVICE, TIMEOUT, RosHarness  # noqa: E402
from test_node_hardening import NodeProcess  # noqa: E402

BURN = "import time\nt = time.time() + 900\nwhile time.time() < t:\n    pass\n"
WAIT = 5.0


def first_answer_lost(ros, client) -> bool:
    assert client.wait_for_service(timeout_sec=TIMEOUT), "plan_path never appeared"
    answered = threading.Event()
    client.call_async(ros.request((0.3, 0.3), (2.7, 0.3))).add_done_callback(lambda _f: answered.set())
    return not answered.wait(WAIT)


def node_said(out: str):
    drops = out.count("failed to send response") + out.count("a response was dropped")
    return drops, out.count("response delivered at attempt")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fresh-nodes", type=int, default=25)
    ap.add_argument("--fresh-clients", type=int, default=40)
    ap.add_argument("--load", type=int, default=3)
    a = ap.parse_args()
    burners = [subprocess.Popen([sys.executable, "-c", BURN]) for _ in range(a.load)]
    ros = RosHarness()
    try:
        lost = drops = resent = 0
        t0 = time.monotonic()
        for _ in range(a.fresh_nodes):
            node = NodeProcess("learning:=false", "waypoint_source:=none")
            try:
                lost += first_answer_lost(ros, ros.client.client)
            finally:
                node.kill()
            d, r = node_said(node.output)
            drops, resent = drops + d, resent + r
        print(f"fresh nodes: {a.fresh_nodes} runs, load {a.load}: {lost} first answers lost, "
              f"{drops} drops in the node, {resent} delivered by a resend ({time.monotonic() - t0:.0f} s)")
        node = NodeProcess("learning:=false", "waypoint_source:=none")
        try:
            lost = 0
            t0 = time.monotonic()
            for _ in range(a.fresh_clients):
                client = ros.client_node.create_client(GetPlan, SERVICE)
                lost += first_answer_lost(ros, client)
                ros.client_node.destroy_client(client)
        finally:
            node.kill()
        drops, resent = node_said(node.output)
        print(f"fresh clients: {a.fresh_clients} clients, load {a.load}: {lost} first answers lost, "
              f"{drops} drops in the node, {resent} delivered by a resend ({time.monotonic() - t0:.0f} s)")
    finally:
        for b in burners:
            b.kill()
        ros.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
