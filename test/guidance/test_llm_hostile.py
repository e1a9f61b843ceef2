"""A hostile LLM server, round 2 (issue 18 items 1, 2 and 8).

Each test drives the client or the planner against the loopback server of
test/llm_server.py doing what a hostile or old-fashioned server does:
dripping the tokenizer's headers, nesting JSON 100,000 deep, closing the
connection after an unstreamed answer.
"""

import time

import numpy as np
import pytest
from llm_server import LLMServer, Reply, chat_reply

from illm_planner.config import PlannerConfig
from illm_planner.core.grid import Grid
from illm_planner.guidance.errors import LLMError
from illm_planner.guidance.llm_client import LLMClient, LLMConfig
from illm_planner.planner import IllmPlanner

MESSAGES = [{"role": "user", "content": "start: [0, 0]\nGenerated Path:"}]
ANSWER = '{"waypoints": [[10, 2], [20, 27], [25, 20], [26, 25], [12, 8]]}'
DEEP = 100_000


def config(url, **kw):
    kw.setdefault("connect_timeout", 1.0)
    kw.setdefault("read_timeout", 2.0)
    kw.setdefault("backoff", 0.01)
    kw.setdefault("total_timeout", 5.0)
    return LLMConfig(url, "test-model", **kw)


def walled_grid():
    blocked = np.zeros((30, 30), dtype=bool)
    blocked[5:25, 15] = True
    return Grid.from_blocked(blocked)


def plan(srv, timeout=1.5):
    cfg = PlannerConfig(waypoint_source="llm", llm_base_url=srv.url, llm_model="m", llm_timeout=timeout,
                        llm_context_tokens=8192, learning=False)
    with IllmPlanner(cfg) as planner:
        t0 = time.monotonic()
        res = planner.plan(walled_grid(), (2, 2), (27, 27))
        return res, time.monotonic() - t0


# -- item 1: the tokenizer calls end at the step's deadline ---------------------------------

def test_count_tokens_against_dripping_headers_ends_at_its_timeout():
    # One byte every 0.5 s: each read is well inside the read timeout, so only a
    # deadline watchdog can end the call (before, it took ~50 s for ~100 header bytes).
    with LLMServer([], tokenizer=True, tokenizer_drip=0.5) as srv:
        client = LLMClient(config(srv.url, read_timeout=10.0))
        t0 = time.monotonic()
        assert client.count_tokens("a b c", timeout=1.0) is None
        elapsed = time.monotonic() - t0
    assert elapsed < 2.0, f"count_tokens took {elapsed:.1f} s with a 1 s timeout"


def test_count_tokens_without_a_timeout_is_still_bounded():
    with LLMServer([], tokenizer=True, tokenizer_drip=0.5) as srv:
        client = LLMClient(config(srv.url, read_timeout=1.0))
        t0 = time.monotonic()
        assert client.count_tokens("a b c") is None
        elapsed = time.monotonic() - t0
    assert elapsed < 3.0, f"count_tokens took {elapsed:.1f} s with read_timeout 1 s"


def test_plan_with_a_dripping_tokenizer_ends_by_llm_timeout():
    with LLMServer([Reply(body=chat_reply(ANSWER))] * 3, tokenizer=True, tokenizer_drip=0.5) as srv:
        res, elapsed = plan(srv, timeout=1.5)
    assert len(res.path) >= 2
    assert elapsed < 4.0, f"the plan took {elapsed:.1f} s with llm_timeout 1.5 s"


# -- item 2: nested 100,000 deep ------------------------------------------------------------

def nested(depth=DEEP) -> str:
    return "[" * depth + "]" * depth


def test_deeply_nested_unstreamed_reply_is_an_llm_error():
    with LLMServer([Reply(body=nested(), stream=False)]) as srv:
        with pytest.raises(LLMError, match="nested"):
            LLMClient(config(srv.url)).complete(MESSAGES)


def test_deeply_nested_event_is_an_llm_error():
    with LLMServer([Reply(events=['{"choices": ' + nested() + '}'])]) as srv:
        with pytest.raises(LLMError, match="nested"):
            LLMClient(config(srv.url)).complete(MESSAGES)


def test_deeply_nested_tokenizer_answer_is_no_count():
    with LLMServer([], tokenizer_body=nested().encode()) as srv:
        assert LLMClient(config(srv.url)).count_tokens("a b") is None


@pytest.mark.parametrize("streamed", [False, True])
def test_plan_with_a_deeply_nested_reply_falls_back_with_the_reason(streamed):
    reply = Reply(events=['{"choices": ' + nested() + '}']) if streamed else Reply(body=nested(), stream=False)
    with LLMServer([reply]) as srv:
        res, _ = plan(srv, timeout=5.0)
    assert res.source == "coarse" and "nested" in res.fallback, res.fallback
    assert len(res.path) >= 2


# -- item 8: Connection: close --------------------------------------------------------------

def test_unstreamed_reply_with_connection_close_is_read():
    reply = Reply(body=chat_reply(ANSWER), stream=False, headers={"Connection": "close"})
    with LLMServer([reply]) as srv:
        out = LLMClient(config(srv.url)).complete(MESSAGES)
    assert out.text == ANSWER


def test_tokenizer_with_connection_close_counts():
    with LLMServer([], tokenizer=True, tokenizer_close=True) as srv:
        client = LLMClient(config(srv.url))
        assert client.count_tokens("a b c d") == 4
