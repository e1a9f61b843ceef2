"""The evaluation's LLM cache reads its entries like every other file (issue 18 item 10).

A FIFO entry once hung ``evaluate``, a /dev/zero symlink was read until the
OOM killer came, wrong types and deep nesting ended in a traceback. Each is
now a cache miss with a warning: the server is asked, and its answer
replaces the bad entry.
"""

import json
import os

import pytest
from bounded_call import call_within
from llm_server import LLMServer, Reply, chat_reply

from illm_planner.evaluation.llm_cache import CachedClient, request_key
from illm_planner.guidance.llm_client import LLMClient, LLMConfig

MESSAGES = [{"role": "user", "content": "start: [0, 0]\nGenerated Path:"}]
ANSWER = '{"waypoints": [[1, 1], [2, 2]]}'


def entry_path(directory, client):
    key = request_key(client.config, MESSAGES, None, None)
    path = directory / key[:2] / f"{key}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def good_reply():
    return {"reply": {"text": "cached", "latency_s": 0.1, "prompt_tokens": 3, "completion_tokens": 2,
                      "model": "m"}}


BAD = {
    "fifo": None,
    "dev-zero": None,
    "nested": b"[" * 100_000 + b"]" * 100_000,
    "reply-text-a-number": json.dumps({"reply": dict(good_reply()["reply"], text=5)}).encode(),
    "latency-a-string": json.dumps({"reply": dict(good_reply()["reply"], latency_s="slow")}).encode(),
    "attempts-a-bool": json.dumps({"reply": dict(good_reply()["reply"], attempts=True)}).encode(),
    "error-a-list": json.dumps({"error": ["x"], "run_id": ""}).encode(),
    "n_ctx-a-string": json.dumps({"error": "x", "run_id": "", "context_length": True, "n_ctx": "8k"}).encode(),
    "a-list": b"[1, 2]",
    "not-utf8": b"\xff\xfe",
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_a_bad_cache_entry_is_a_miss_with_a_warning(tmp_path, caplog, kind):
    with LLMServer([Reply(body=chat_reply(ANSWER))]) as srv:
        cache = CachedClient(LLMClient(LLMConfig(srv.url, "m", total_timeout=5.0)), tmp_path)
        path = entry_path(tmp_path, cache)
        if kind == "fifo":
            os.mkfifo(path)
        elif kind == "dev-zero":
            os.symlink("/dev/zero", path)
        else:
            path.write_bytes(BAD[kind])
        reply = call_within(lambda: cache.complete(MESSAGES), timeout=10.0)
        assert len(srv.requests) == 1
    assert reply.text == ANSWER
    assert cache.misses == 1 and cache.hits == 0
    assert "LLM cache entry" in caplog.text and "asking again" in caplog.text
    # The answer replaced the bad entry: the next run is served from the cache.
    assert json.loads(path.read_text())["reply"]["text"] == ANSWER


def test_a_good_entry_is_still_a_hit(tmp_path):
    with LLMServer([]) as srv:
        cache = CachedClient(LLMClient(LLMConfig(srv.url, "m")), tmp_path)
        entry_path(tmp_path, cache).write_text(json.dumps(good_reply()))
        assert cache.complete(MESSAGES).text == "cached"
        assert srv.requests == [] and cache.hits == 1


def test_an_oversized_entry_is_a_miss(tmp_path, caplog, monkeypatch):
    import illm_planner.evaluation.llm_cache as llm_cache
    monkeypatch.setattr(llm_cache, "MAX_ENTRY_BYTES", 100)
    with LLMServer([Reply(body=chat_reply(ANSWER))]) as srv:
        cache = CachedClient(LLMClient(LLMConfig(srv.url, "m", total_timeout=5.0)), tmp_path)
        entry_path(tmp_path, cache).write_text(json.dumps(dict(good_reply(), pad="x" * 200)))
        assert cache.complete(MESSAGES).text == ANSWER
    assert "more than the 100 read" in caplog.text


def test_a_busy_server_refusal_is_not_kept_as_the_requests_failure(tmp_path):
    from illm_planner.guidance.errors import LLMError
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=3.0), Reply(body=chat_reply(ANSWER))]) as srv:
        client = LLMClient(LLMConfig(srv.url, "m", total_timeout=5.0))
        with pytest.raises(LLMError, match="deadline"):
            client.complete([{"role": "user", "content": "other"}], timeout=0.5, prompt_tokens=5000)
        cache = CachedClient(client, tmp_path)
        with pytest.raises(LLMError, match="abandoned"):
            cache.complete(MESSAGES, prompt_tokens=5000)
        assert not entry_path(tmp_path, cache).exists()
