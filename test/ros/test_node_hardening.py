"""Nothing a client, a parameter or a signal sends may kill, hang or starve the node (issue 12).

Process-level failures (exit codes, signals, lost requests) are driven against
``python -m illm_planner.ros.node`` in its own process, with the clients here;
the rest use an in-process node on the test harness. Every wait is bounded.
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path as FsPath

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.srv import GetPlan
from rcl_interfaces.msg import ParameterType
from ros_harness import SERVICE, TIMEOUT, assert_path_collision_free, wait_future

from illm_planner import config as config_module
from illm_planner.config import NUMERIC_LIMITS, PlannerConfig
from illm_planner.core.errors import NoPathError, SearchCancelledError
from illm_planner.core.grid import Frame, Grid
from illm_planner.core.search import plan_path
from illm_planner.map_policy import inflation_cells
from illm_planner.ros import node as node_module
from msg_adapters import occupancy_grid_from_grid

REPO = FsPath(__file__).resolve().parents[2]
LLM_ANSWER = "Generated Path: [[4, 4], [20, 31], [42, 30]]"


class NodeProcess:
    """``python -m illm_planner.ros.node`` with ``-p`` parameters; its output collected."""

    def __init__(self, *params: str, prelude: str = ""):
        """``prelude``: Python run in the node's process before ``main()`` (to plant a fault)."""
        args = [a for p in params for a in ("-p", p)]
        env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0")
        if prelude:
            code = prelude + "\nfrom illm_planner.ros.node import main\nraise SystemExit(main())\n"
            cmd = [sys.executable, "-c", code]
        else:
            cmd = [sys.executable, "-m", "illm_planner.ros.node"]
        self.proc = subprocess.Popen([*cmd, "--ros-args", *args],
                                     cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        assert self.wait_for_line("ready in", TIMEOUT * 2), "node never became ready:\n" + self.output

    def _read(self):
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line)
                self._cond.notify_all()
        with self._cond:
            self.lines.append(None)  # EOF
            self._cond.notify_all()

    @property
    def output(self) -> str:
        with self._cond:
            return "".join(line for line in self.lines if line)

    def wait_for_line(self, text: str, timeout: float, since: int = 0) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if any(line and text in line for line in self.lines[since:]):
                    return True
                if None in self.lines or time.monotonic() > deadline:
                    return False
                self._cond.wait(max(0.0, min(0.5, deadline - time.monotonic())))

    def stop(self, sig=signal.SIGINT, timeout: float = TIMEOUT):
        """Send ``sig``; returns (exit code or None when it did not exit, seconds to exit)."""
        t0 = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            rc = None
        return rc, time.monotonic() - t0

    def kill(self):
        # SIGINT first: a killed process leaves its DDS endpoints announced until their lease
        # ends, and the next test's client could match the dead service instead of its own.
        if self.proc.poll() is None and self.stop(signal.SIGINT, timeout=10.0)[0] is None:
            self.proc.kill()
            self.proc.wait(TIMEOUT)
        self._reader.join(TIMEOUT)




@pytest.fixture
def node_process(request):
    started = []

    def start(*params, prelude=""):
        started.append(NodeProcess(*params, prelude=prelude))
        return started[-1]

    yield start
    for p in started:
        p.kill()
    rep = getattr(request.node, "rep_call", None)
    if rep is not None and rep.failed:
        # What the node said is the first thing to read when a request went unanswered
        # (Fast DDS logs "failed to send response (timeout)" when it drops a response).
        for i, p in enumerate(started):
            print(f"--- output of node process {i} ---\n{p.output}")


def grid_msg(values, res=0.05):
    return occupancy_grid_from_grid(Grid(values, frame=Frame(res, 0.0, 0.0, 0.0, "map")))


def corridor_map(n=60):
    v = np.zeros((n, n), dtype=np.int8)
    v[10:n - 10, n // 2] = 100
    return grid_msg(v)


def call_all(client_or_clients, requests, timeout):
    """Fire every request at once; returns the futures and how many were answered within ``timeout``."""
    clients = client_or_clients if isinstance(client_or_clients, list) else [client_or_clients] * len(requests)
    futures = [c.call_async(r) for c, r in zip(clients, requests)]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not all(f.done() for f in futures):
        time.sleep(0.05)
    return futures, sum(f.done() for f in futures)


def wait_plannable(ros, msg, start, goal, timeout=TIMEOUT):
    """Publish ``msg`` until the node (in its own process) answers with a path on it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ros.publish_map(msg)
        if len(ros.call(start, goal, timeout=timeout).poses) >= 2:
            return
        time.sleep(0.2)
    raise AssertionError("the node never planned on the published map")


# --------------------------------------------------------------------------- 1: two failures in a row
# A bug planted in the node's process: a start at x = 12345 raises where no planning error is
# expected. (Since the hardening of the pose checks no request from outside reaches one.)
PLANTED_BUG = """
import illm_planner.ros.node as node_module
_real = node_module.cell_from_pose
def _buggy(pose, *args, **kw):
    if pose.pose.position.x == 12345.0:
        raise RuntimeError("planted bug")
    return _real(pose, *args, **kw)
node_module.cell_from_pose = _buggy
"""


def test_an_internal_error_then_an_ordinary_failure_leave_the_process_serving(ros, node_process):
    node = node_process("learning:=false", prelude=PLANTED_BUG)
    assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
    msg = corridor_map()
    good = ((0.3, 0.3), (2.7, 0.3))
    wait_plannable(ros, msg, *good)
    # The planted bug is an internal error (logged as ERROR); off the map is an ordinary
    # failure (WARN). Before the fix the second severity from one log call site raised out
    # of the callback and the executor, and the process exited 1.
    for start in [(12345.0, 0.3), (-50.0, 0.3), (-50.0, 0.3), (12345.0, 0.3), (-50.0, 0.3)]:
        path = ros.call(start, good[1], timeout=10.0)
        assert len(path.poses) == 0
    path = ros.call(*good, timeout=10.0)
    assert len(path.poses) >= 2
    assert node.proc.poll() is None, node.output
    assert "internal error RuntimeError: planted bug" in node.output and "OutOfBoundsError" in node.output
    assert "Traceback" not in node.output, node.output


def test_log_severities_never_share_a_call_site(ros):
    """Any mix of failures, in any order, through the in-process node: every call answered."""
    node = ros.start_planner({"learning": False})
    msg = corridor_map()
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    for start in [(-50.0, 0.3), (1e308, 0.3), (-50.0, 0.3), (float("inf"), 0.3)]:
        assert len(ros.call(start, (2.7, 0.3), timeout=10.0).poses) == 0
    assert len(ros.call((0.3, 0.3), (2.7, 0.3), timeout=10.0).poses) >= 2


# --------------------------------------------------------------------------- 2: parameter bounds
def test_every_numeric_field_has_a_finite_upper_bound_the_descriptor_states(ros):
    defaults = PlannerConfig()
    numeric = {f for f in defaults.__dataclass_fields__
               if isinstance(getattr(defaults, f), (int, float)) and not isinstance(getattr(defaults, f), bool)}
    assert numeric == set(NUMERIC_LIMITS)
    node = ros.start_planner()
    for name, lim in NUMERIC_LIMITS.items():
        assert lim.low <= getattr(defaults, name) <= lim.high, name
        d = node.describe_parameter(name)
        if d.type == ParameterType.PARAMETER_INTEGER:
            (rng,) = d.integer_range
            assert (rng.from_value, rng.to_value, rng.step) == (lim.low, lim.high, lim.step), name
        else:
            (rng,) = d.floating_point_range
            assert (rng.from_value, rng.to_value) == (lim.low, lim.high), name
        # validate_config draws the same line: the bound passes, one step above is refused.
        above = lim.high + (1 if isinstance(lim.high, int) else lim.high * 1e-6)
        config_module.config_from_mapping({name: lim.high})
        with pytest.raises(config_module.ConfigError, match=name):
            config_module.config_from_mapping({name: above})


def test_huge_robot_radius_is_refused_and_the_process_lives(ros, node_process):
    node = node_process("learning:=false")
    assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
    rng = np.random.default_rng(0)
    v = np.where(rng.random((400, 400)) < 0.01, 100, 0).astype(np.int8)
    v[:3, :3] = v[-3:, -3:] = 0
    msg = grid_msg(v, res=0.01)
    start, goal = (0.005, 0.005), (3.995, 3.995)
    wait_plannable(ros, msg, start, goal)
    for radius in (1e308, 1e4, 5.01):
        res = ros.set_parameters({"robot_radius": radius}, timeout=10.0)[0]
        assert not res.successful, radius
    # Within the bound, 500 cells at 0.01 m per cell: a distance transform, not 500-cell disks
    # stamped round every obstacle (seconds, with the parameter call waiting).
    t0 = time.monotonic()
    res = ros.set_parameters({"robot_radius": 5.0}, timeout=10.0)[0]
    assert res.successful, res.reason
    assert time.monotonic() - t0 < 5.0
    assert ros.set_parameters({"robot_radius": 0.02}, timeout=10.0)[0].successful
    assert node.proc.poll() is None, node.output
    ros.call(start, goal, timeout=10.0)  # answered (the inflated map may well block the start)
    assert node.wait_for_line("inflation", 1.0) or "parameters updated: robot_radius=0.02" in node.output
    assert "Traceback" not in node.output, node.output


def test_a_map_too_fine_for_the_robot_radius_is_rejected():
    with pytest.raises(node_module.InputError, match="1000 cells"):
        inflation_cells(1.0, 1e-300)
    assert inflation_cells(0.1, 0.05) == 2


# --------------------------------------------------------------------------- 3: bursts
def test_a_burst_of_48_concurrent_clients_is_all_answered(ros, node_process):
    node = node_process("learning:=false", "waypoint_source:=none")
    # Under Fast DDS every client's response reader receives every response the service
    # sends and keeps its last `depth`: with the default 10, a client in a burst of 48
    # loses its own answer on its side. A client expecting bursts uses a deeper queue.
    clients = [ros.client_node.create_client(GetPlan, SERVICE, qos_profile=node_module.SERVICE_QOS)
               for _ in range(48)]
    assert all(c.wait_for_service(timeout_sec=TIMEOUT) for c in clients)
    rng = np.random.default_rng(1)
    v = np.where(rng.random((300, 300)) < 0.2, 100, 0).astype(np.int8)
    v[:4, :4] = v[-4:, -4:] = 0
    msg = grid_msg(v)
    start, goal = (0.025, 0.025), (14.975, 14.975)
    wait_plannable(ros, msg, start, goal)
    reqs = [ros.request(start, goal) for _ in clients]
    futures, answered = call_all(clients, reqs, 60.0)
    assert answered == len(clients), f"{answered} of {len(clients)} answered\n" + node.output[-3000:]
    for f in futures:
        assert len(f.result().plan.poses) >= 2
    assert node.proc.poll() is None


def gated_llm_node(ros, server, monkeypatch, queue_size):
    monkeypatch.setattr(node_module, "PLAN_QUEUE_SIZE", queue_size)
    node = ros.start_planner({"llm_base_url": server.url, "waypoint_source": "llm", "learning": False,
                              "llm_timeout": 30.0})
    v = np.zeros((36, 48), dtype=np.int8)
    v[0:28, 20] = 100
    msg = grid_msg(v)
    ros.publish_map(msg)
    assert node.wait_for_maps(1, TIMEOUT)
    return node, msg


def test_a_saturated_node_refuses_at_once_and_answers_every_accepted_request(ros, monkeypatch):
    from llm_server import LLMServer, Reply, chat_reply

    gate = threading.Event()
    workers, queued, extra = node_module.PLAN_WORKERS, 2, 3
    accepted = workers + queued
    with LLMServer([Reply(body=chat_reply(LLM_ANSWER), gate=gate) for _ in range(accepted)]) as server:
        node, msg = gated_llm_node(ros, server, monkeypatch, queued)
        diags = ros.subscribe(DiagnosticArray, "/diagnostics")
        start, goal = (0.2, 0.2), (2.1, 1.5)
        try:
            first = [ros.client.call_async(ros.request(start, goal)) for _ in range(workers)]
            assert server.wait_until(lambda s: len(s.requests) == workers, TIMEOUT), "the workers never asked"
            waiting = [ros.client.call_async(ros.request(start, goal)) for _ in range(queued)]
            deadline = time.monotonic() + TIMEOUT
            while node.plans_pending < accepted and time.monotonic() < deadline:
                time.sleep(0.02)
            # Every worker waits on the LLM and the queue is full: the next ones are refused
            # now, with the reason, not left waiting.
            refused = [ros.client.call_async(ros.request(start, goal)) for _ in range(extra)]
            for f in refused:
                assert len(wait_future(f, 10.0).plan.poses) == 0
            st = diags.wait_for(lambda m: m.status[0].level == DiagnosticStatus.ERROR).status[0]
            assert "NodeBusyError" in st.message
            assert not any(f.done() for f in first + waiting)
        finally:
            gate.set()
        for f in first + waiting:
            path = wait_future(f, TIMEOUT).plan
            assert len(path.poses) >= 2
            assert_path_collision_free(path, msg)


# --------------------------------------------------------------------------- 8: no starvation
def test_maps_and_parameters_are_served_while_every_plan_waits_on_the_llm(ros, monkeypatch):
    from llm_server import LLMServer, Reply, chat_reply

    gate = threading.Event()
    workers = node_module.PLAN_WORKERS
    with LLMServer([Reply(body=chat_reply(LLM_ANSWER), gate=gate) for _ in range(workers)]) as server:
        node, msg = gated_llm_node(ros, server, monkeypatch, node_module.PLAN_QUEUE_SIZE)
        start, goal = (0.2, 0.2), (2.1, 1.5)
        try:
            futures = [ros.client.call_async(ros.request(start, goal)) for _ in range(workers)]
            assert server.wait_until(lambda s: len(s.requests) == workers, TIMEOUT), "the plans never asked"
            # Every plan is waiting on the LLM; a new map and a parameter change still go through.
            ros.publish_map(msg)
            assert node.wait_for_maps(2, 5.0), "the map callback waited behind the plans"
            assert ros.set_parameters({"select_count": 3}, timeout=5.0)[0].successful
            assert node.config.select_count == 3
            assert not any(f.done() for f in futures)
        finally:
            gate.set()
        for f in futures:
            assert len(wait_future(f, TIMEOUT).plan.poses) >= 2


# --------------------------------------------------------------------------- 5: shutdown
def test_a_cancel_event_stops_a_search_between_budgets():
    v = np.zeros((400, 400), dtype=bool)
    v[:, 300] = True                     # the goal side is walled off: the search must exhaust ~120k cells
    grid = Grid.from_blocked(v)
    with pytest.raises(NoPathError):
        plan_path(grid, (0, 0), (399, 399))
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(SearchCancelledError, match="cancelled"):
        plan_path(grid, (0, 0), (399, 399), cancel=cancel)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_an_llm_call_and_learning_exits_0_quickly_and_keeps_the_store(
        ros, node_process, tmp_path, sig):
    """A plan waits on a slow LLM while the learning worker runs its baseline search on a big map."""
    from llm_server import LLMServer, Reply, chat_reply

    from illm_planner.guidance.store import FewShotStore

    store = tmp_path / "fewshot.json"
    gate = threading.Event()
    n = 1500
    answer = f"Generated Path: [[2, 2], [{n // 2}, {n - 3}], [{n - 3}, {n - 3}]]"
    replies = [Reply(body=chat_reply(answer)), Reply(body=chat_reply(answer), gate=gate)]
    with LLMServer(replies) as server:
        node = node_process(f"llm_base_url:={server.url}", "waypoint_source:=llm", f"store_path:={store}",
                            "llm_timeout:=60.0", "theta_length:=1000.0", "theta_time:=1000000.0",
                            "theta_memory:=1000000.0")
        assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
        v = np.zeros((n, n), dtype=np.int8)
        v[: n - 20, n // 3] = 100         # walls that make the plain baseline expand most of the map
        v[20:, 2 * n // 3] = 100
        msg = grid_msg(v)
        ros.publish_map(msg)
        assert node.wait_for_line("map 1 accepted", TIMEOUT)
        start, goal = (0.125, 0.125), ((n - 3) * 0.05 + 0.025, (n - 3) * 0.05 + 0.025)
        assert len(ros.call(start, goal).poses) >= 2
        since = len(node.lines)
        ros.client.call_async(ros.request(start, goal))      # waits on the gated LLM
        assert server.wait_until(lambda s: len(s.requests) == 2, TIMEOUT)
        try:
            rc, seconds = node.stop(sig, timeout=20.0)
        finally:
            gate.set()
        assert rc == 0, f"exit code {rc} after {seconds:.1f} s\n{node.output[-3000:]}"
        assert seconds < 10.0, f"shutdown took {seconds:.1f} s"
        assert "Traceback" not in node.output[since:], node.output
    # The store is either untouched or holds whole, valid examples.
    if store.exists():
        json.loads(store.read_text())
        assert all(ep["path"] for ep in FewShotStore(store).load())


FREEZE_WATCH = """
import gc, sys, threading, time
def _watch():
    deadline = time.monotonic() + 20.0
    while gc.get_freeze_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    sys.stdout.write(f"FROZEN {gc.get_freeze_count()}\\n")
threading.Thread(target=_watch, daemon=True).start()
"""


def test_the_node_process_keeps_its_start_up_heap_out_of_garbage_collections(ros, node_process):
    """Issue 17 item 4: ~130,000 objects of numba, rclpy and the message modules live as long as
    the process; every full collection swept them all (~50 ms), inside some request's time.
    The process entry freezes them once the node is built, and still answers plans.
    """
    node = node_process("learning:=false", prelude=FREEZE_WATCH)
    assert node.wait_for_line("FROZEN", 30.0), node.output
    frozen = int(node.output.split("FROZEN ")[1].split()[0])
    assert frozen > 10_000, node.output
    assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
    good = ((0.3, 0.3), (2.7, 0.3))
    wait_plannable(ros, corridor_map(), *good)
    assert len(ros.call(*good, timeout=10.0).poses) >= 2
