"""Every request the node accepted is answered before it exits (issue 18, item 4).

The installed node runs in its own process (``python -m illm_planner.ros.node``);
its LLM is a loopback server that holds every reply, so all planning threads
wait on it while more requests queue behind them; then SIGINT.
"""

import signal
import threading
import time

import numpy as np
from nav_msgs.srv import GetPlan
from ros_harness import TIMEOUT
from test_node_hardening import LLM_ANSWER, grid_msg, node_process  # noqa: F401 - the fixture

from illm_planner.ros import node as node_module


def test_sigint_answers_every_accepted_request_while_every_plan_waits_on_the_llm(ros, node_process):  # noqa: F811
    from llm_server import LLMServer, Reply, chat_reply

    workers, queued = node_module.PLAN_WORKERS, 10
    total = workers + queued
    gate = threading.Event()  # never set before the signal: the LLM stalls
    with LLMServer([Reply(body=chat_reply(LLM_ANSWER), gate=gate, gate_timeout=60.0)
                    for _ in range(total)]) as server:
        node = node_process(f"llm_base_url:={server.url}", "waypoint_source:=llm", "learning:=false",
                            "llm_timeout:=60.0")
        # A deep response queue: 14 answers arrive at once (see SERVICE_QOS).
        client = ros.client_node.create_client(GetPlan, "/illm_planner/plan_path",
                                               qos_profile=node_module.SERVICE_QOS)
        assert client.wait_for_service(timeout_sec=TIMEOUT)
        v = np.zeros((36, 48), dtype=np.int8)
        v[0:28, 20] = 100
        ros.publish_map(grid_msg(v))
        assert node.wait_for_line("map 1 accepted", TIMEOUT), node.output
        start, goal = (0.2, 0.2), (2.1, 1.5)
        try:
            futures = [client.call_async(ros.request(start, goal)) for _ in range(workers)]
            assert server.wait_until(lambda s: len(s.requests) == workers, TIMEOUT), "the plans never asked"
            futures += [client.call_async(ros.request(start, goal)) for _ in range(queued)]
            # Every queued request has reached the node (the service callback ran for each).
            time.sleep(1.0)
            assert not any(f.done() for f in futures)
            rc, seconds = node.stop(signal.SIGINT, timeout=20.0)
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and not all(f.done() for f in futures):
                time.sleep(0.05)
        finally:
            gate.set()
        answered = [f.result() for f in futures if f.done()]
        assert rc == 0, f"exit code {rc} after {seconds:.1f} s\n{node.output[-3000:]}"
        assert len(answered) == total, (f"{len(answered)} of {total} requests answered before exit\n"
                                        f"{node.output[-3000:]}")
        assert all(len(r.plan.poses) == 0 for r in answered)
        # Queued ones are refused "shutting down"; the plans waiting on the LLM have their calls
        # cut by the shutdown's cancel (test_llm_cancel.py) and end cancelled.
        assert node.output.count("ShuttingDownError") + node.output.count("SearchCancelledError") >= total, \
            node.output[-3000:]
        assert seconds < 10.0, f"shutdown took {seconds:.1f} s"
