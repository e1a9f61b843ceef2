"""A cancelled plan's LLM call ends at once, not at llm_timeout (a preempted or cancelled Nav2 goal).

The loopback server streams its answer in 40 pieces 0.25 s apart (10 s in all,
llm_timeout 30 s); the plan's cancel event is set once the server has the chat
request. Before, the call went on to the end of the stream and only the search
after it noticed the cancel.
"""

import threading
import time

import numpy as np
import pytest
from llm_server import LLMServer, Reply, chat_reply

from illm_planner.config import PlannerConfig
from illm_planner.core.errors import SearchCancelledError
from illm_planner.core.grid import Grid
from illm_planner.guidance.llm_client import LLMClient, LLMConfig
from illm_planner.guidance.llm_http import CancelledError
from illm_planner.planner import IllmPlanner

ANSWER = chat_reply('{"waypoints": [[10, 2], [20, 27]]}')
STREAM_S = 10.0


def slow_stream():
    return Reply(body=ANSWER, chunks=40, chunk_delay=STREAM_S / 40)


def cancel_when_asked(server, cancel):
    """Set ``cancel`` 0.3 s into the first chat request; returns a list that gets the time it was set."""
    when = []

    def watch():
        if server.wait_until(lambda s: len(s.requests) >= 1, 30.0):
            time.sleep(0.3)  # the stream has begun
            when.append(time.monotonic())
            cancel.set()
    threading.Thread(target=watch, daemon=True).start()
    return when


def test_a_cancelled_plan_stops_its_llm_call_and_the_server_sees_the_hang_up():
    blocked = np.zeros((30, 30), dtype=bool)
    blocked[5:25, 15] = True
    cancel = threading.Event()
    with LLMServer([slow_stream()] * 2) as srv:
        cfg = PlannerConfig(waypoint_source="llm", llm_base_url=srv.url, llm_model="m", llm_timeout=30.0,
                            llm_context_tokens=8192, learning=False, llm_prompt_throughput=1e5)
        with IllmPlanner(cfg) as planner:
            cancelled_at = cancel_when_asked(srv, cancel)
            with pytest.raises(SearchCancelledError):
                planner.plan(Grid.from_blocked(blocked), (2, 2), (27, 27), cancel=cancel)
            after_cancel = time.monotonic() - cancelled_at[0]
        assert srv.wait_until(lambda s: s.cancelled == 1, 5.0), "the server never saw the client hang up"
        assert len(srv.requests) == 1, "a cancelled call was retried"
    assert after_cancel < 3.0, f"the plan ended {after_cancel:.1f} s after its cancel (the stream takes {STREAM_S:g} s)"


def test_the_client_says_cancelled_not_deadline_and_a_cancel_before_sending_sends_nothing():
    with LLMServer([slow_stream()]) as srv:
        with LLMClient(LLMConfig(base_url=srv.url, model="m", prompt_throughput=1e5)) as client:
            cancel = threading.Event()
            cancelled_at = cancel_when_asked(srv, cancel)
            with pytest.raises(CancelledError, match="cancelled"):
                client.complete([{"role": "user", "content": "hi"}], timeout=30.0, cancel=cancel)
            assert time.monotonic() - cancelled_at[0] < 3.0
            with pytest.raises(CancelledError, match="before attempt 1"):
                client.complete([{"role": "user", "content": "hi"}], timeout=30.0, cancel=cancel)
        assert len(srv.requests) == 1


def test_a_cancel_during_the_retry_backoff_leaves_the_server_not_busy(tmp_path, monkeypatch):
    """The server answered 500 at once, so it holds no prompt; a cancel while the client waits
    to retry once recorded it busy with the refused 2000-token prompt (memory file included),
    and the next plan got ServerBusyError without asking it."""
    memory = tmp_path / "memory.json"
    monkeypatch.setenv("ILLM_LLM_MEMORY", str(memory))
    with LLMServer([Reply(500), Reply(body=ANSWER)]) as srv:
        config = LLMConfig(base_url=srv.url, model="m", prompt_throughput=1000.0, backoff=5.0, retries=2)
        with LLMClient(config) as client:
            cancel = threading.Event()
            cancel_when_asked(srv, cancel)  # 0.3 s after the 500: inside the 5 s backoff
            with pytest.raises(CancelledError, match="before attempt 2"):
                client.complete([{"role": "user", "content": "hi"}], timeout=30.0, prompt_tokens=2000,
                                cancel=cancel)
            assert client.busy_reason() is None
            # Nor for the next process: no busy time in the memory file.
            assert not memory.exists() or "busy_tokens" not in memory.read_text(), memory.read_text()
            reply = client.complete([{"role": "user", "content": "hi"}], timeout=30.0, prompt_tokens=2000)
        assert len(srv.requests) == 2
    assert reply.text
