"""LLMClient against a real loopback HTTP server (test/llm_server.py)."""

import email.utils
import gzip
import logging
import time
import traceback

import pytest

import illm_planner.guidance.llm_client as llm_client
from illm_planner.core.errors import ConfigError, InputError, LLMError
from illm_planner.guidance.llm_client import LLMClient, LLMConfig, LLMReply
from llm_server import LLMServer, Reply, chat_reply, free_port

MESSAGES = [{"role": "system", "content": "plan"}, {"role": "user", "content": "start: [0, 0]\nGenerated Path:"}]
ANSWER = "Generated Path: [[0, 0], [1, 1], [2, 2], [3, 3], [4, 4]]"
KEY = "sk-test-5ecret-DO-NOT-LEAK"


def config(url, **kw):
    kw.setdefault("connect_timeout", 1.0)
    kw.setdefault("read_timeout", 2.0)
    kw.setdefault("backoff", 0.01)
    kw.setdefault("total_timeout", 5.0)
    return LLMConfig(url, "test-model", **kw)


@pytest.fixture
def sleeps(monkeypatch):
    """Record the client's retry delays instead of waiting them out."""
    delays = []
    monkeypatch.setattr(llm_client, "_sleep", delays.append)
    return delays


def test_good_answer_and_request_shape():
    with LLMServer([chat_reply(ANSWER, model="served-model", prompt_tokens=30, completion_tokens=9)]) as srv:
        with LLMClient(config(srv.url + "/", temperature=0.2, max_tokens=64)) as client:
            reply = client.complete(MESSAGES)
        (req,) = srv.requests
    assert isinstance(reply, LLMReply)
    assert reply.text == ANSWER
    assert (reply.prompt_tokens, reply.completion_tokens) == (30, 9)
    assert reply.model == "served-model" and reply.finish_reason == "stop" and reply.attempts == 1
    assert reply.latency_s >= 0
    assert req.method == "POST" and req.path == "/v1/chat/completions"
    assert req.json == {"model": "test-model", "messages": MESSAGES, "temperature": 0.2,
                        "max_tokens": 64, "stream": True, "stream_options": {"include_usage": True}}
    assert req.headers["content-type"] == "application/json"
    assert "authorization" not in req.headers


def test_missing_usage_and_model_fall_back():
    body = chat_reply(ANSWER, prompt_tokens=None, completion_tokens=None)
    del body["model"]
    with LLMServer([body]) as srv:
        reply = LLMClient(config(srv.url)).complete(MESSAGES)
    assert reply.prompt_tokens is None and reply.completion_tokens is None
    assert reply.model == "test-model"


def test_content_parts_and_completion_style_text():
    parts = chat_reply(None)
    parts["choices"][0]["message"]["content"] = [{"type": "text", "text": "Generated "},
                                                 {"type": "text", "text": "Path: [[1, 2]]"}]
    legacy = {"choices": [{"text": "Generated Path: [[3, 4]]", "finish_reason": "length"}]}
    with LLMServer([parts, legacy]) as srv:
        client = LLMClient(config(srv.url))
        assert client.complete(MESSAGES).text == "Generated Path: [[1, 2]]"
        r = client.complete(MESSAGES)
    assert r.text == "Generated Path: [[3, 4]]" and r.finish_reason == "length"


def test_gzip_reply_is_decoded():
    import json
    raw = gzip.compress(json.dumps(chat_reply(ANSWER)).encode())
    with LLMServer([Reply(body=raw, headers={"Content-Encoding": "gzip"})]) as srv:
        assert LLMClient(config(srv.url)).complete(MESSAGES).text == ANSWER


def test_http_500_then_success_is_retried(sleeps):
    with LLMServer([Reply(500), chat_reply(ANSWER)]) as srv:
        reply = LLMClient(config(srv.url, backoff=0.25)).complete(MESSAGES)
        assert len(srv.requests) == 2
    assert reply.text == ANSWER and reply.attempts == 2
    assert sleeps == [0.25]


def test_backoff_doubles(sleeps):
    with LLMServer([Reply(503), Reply(502), chat_reply(ANSWER)]) as srv:
        reply = LLMClient(config(srv.url, backoff=0.1, retries=2)).complete(MESSAGES)
    assert reply.attempts == 3 and sleeps == [0.1, 0.2]


def test_429_honours_retry_after(sleeps):
    with LLMServer([Reply(429, headers={"Retry-After": "1.5"}), chat_reply(ANSWER)]) as srv:
        reply = LLMClient(config(srv.url)).complete(MESSAGES)
    assert reply.text == ANSWER and sleeps == [1.5]


def test_retry_after_is_capped(sleeps):
    with LLMServer([Reply(429, headers={"Retry-After": "3600"}), chat_reply(ANSWER)]) as srv:
        LLMClient(config(srv.url, retry_after_cap=0.3)).complete(MESSAGES)
    assert sleeps == [0.3]


def test_retry_after_http_date():
    soon = email.utils.formatdate(time.time() + 4, usegmt=True)
    assert 2.0 <= llm_client._retry_after(soon, 10.0) <= 4.0
    assert llm_client._retry_after(email.utils.formatdate(time.time() - 60, usegmt=True), 10.0) == 0.0
    assert llm_client._retry_after("soon-ish", 10.0) is None
    assert llm_client._retry_after("-5", 10.0) == 0.0


def test_retries_run_out(sleeps):
    with LLMServer([Reply(500)] * 3) as srv:
        with pytest.raises(LLMError, match=r"failed after 3 attempt\(s\): HTTP 500.*scripted status 500"):
            LLMClient(config(srv.url, retries=2)).complete(MESSAGES)
        assert len(srv.requests) == 3
    assert len(sleeps) == 2


def test_client_errors_are_not_retried():
    with LLMServer([Reply(404, {"error": {"message": "model 'test-model' not found"}})]) as srv:
        with pytest.raises(LLMError, match=r"HTTP 404 Not Found: .*model 'test-model' not found"):
            LLMClient(config(srv.url)).complete(MESSAGES)
        assert len(srv.requests) == 1


def test_slower_than_read_timeout_fails_without_retry():
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=3.0), chat_reply(ANSWER)]) as srv:
        with pytest.raises(LLMError, match="no reply within the read timeout of 0.3 s"):
            LLMClient(config(srv.url, read_timeout=0.3)).complete(MESSAGES)
        assert len(srv.requests) == 1


def test_closed_port_fails_after_retries():
    url = f"http://127.0.0.1:{free_port()}/v1"
    with pytest.raises(LLMError, match=r"failed after 2 attempt\(s\): connection failed \(.*refused"):
        LLMClient(config(url, retries=1)).complete(MESSAGES)


def test_hang_up_is_a_connection_failure(sleeps):
    with LLMServer([Reply(hang_up=True), chat_reply(ANSWER)]) as srv:
        assert LLMClient(config(srv.url)).complete(MESSAGES).attempts == 2


@pytest.mark.parametrize("content_length", [True, False])
def test_huge_body_is_refused(content_length):
    with LLMServer([Reply(body=b"x" * 300_000, content_length=content_length)]) as srv:
        with pytest.raises(LLMError, match="max_response_bytes=100000"):
            LLMClient(config(srv.url, max_response_bytes=100_000)).complete(MESSAGES)


def test_body_just_under_the_cap_is_read():
    body = chat_reply("Generated Path: [[0, 0]]" + " " * 5000)
    with LLMServer([Reply(body=body, content_length=False, chunks=4)]) as srv:
        reply = LLMClient(config(srv.url, max_response_bytes=6000)).complete(MESSAGES)
    assert reply.text.startswith("Generated Path")


@pytest.mark.parametrize("body,match", [
    (b"<html>502 bad gateway</html>", "is not JSON: '<html>502 bad gateway</html>'"),
    (b"[1, 2]", "JSON but not an object"),
    ({"object": "chat.completion", "choices": []}, "has no choices"),
    ({"error": {"message": "context length exceeded"}}, r"has no choices \(error: .*context length exceeded"),
    (chat_reply(None, finish_reason="length"), r"has no text in its first choice \(finish_reason=length\)"),
    (chat_reply("   "), "has no text"),
])
def test_unusable_replies(body, match):
    with LLMServer([Reply(body=body)]) as srv:
        with pytest.raises(LLMError, match=match):
            LLMClient(config(srv.url)).complete(MESSAGES)


def test_trickling_reply_stops_at_the_deadline():
    reply = Reply(body=chat_reply(ANSWER), chunks=20, chunk_delay=0.1)
    with LLMServer([reply]) as srv:
        with pytest.raises(LLMError, match="still arriving when the deadline passed"):
            LLMClient(config(srv.url, read_timeout=1.0, total_timeout=0.4)).complete(MESSAGES)


def test_retry_that_would_pass_the_deadline_is_not_attempted(sleeps):
    with LLMServer([Reply(503, headers={"Retry-After": "5"}), chat_reply(ANSWER)]) as srv:
        with pytest.raises(LLMError, match=r"next retry \(in 5.00 s\) would pass the 1 s deadline"):
            LLMClient(config(srv.url, total_timeout=1.0)).complete(MESSAGES)
        assert len(srv.requests) == 1
    assert sleeps == []


def test_per_call_timeout_overrides_the_config():
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=3.0)]) as srv:
        with pytest.raises(LLMError, match=r"no reply before the deadline \(0.2 s were left\)"):
            LLMClient(config(srv.url, read_timeout=10.0, total_timeout=60.0)).complete(MESSAGES, timeout=0.2)


def test_bearer_header_from_the_named_env_var(monkeypatch):
    monkeypatch.setenv("MY_LLM_KEY", KEY)
    with LLMServer([chat_reply(ANSWER), chat_reply(ANSWER)]) as srv:
        LLMClient(config(srv.url, api_key_env="MY_LLM_KEY")).complete(MESSAGES)
        LLMClient(config(srv.url)).complete(MESSAGES)  # default env var unset: no header
        first, second = srv.requests
    assert first.headers["authorization"] == f"Bearer {KEY}"
    assert "authorization" not in second.headers


def test_key_never_leaks(monkeypatch, caplog, sleeps):
    monkeypatch.setenv("ILLM_LLM_API_KEY", KEY)
    caplog.set_level(logging.DEBUG)
    # A hostile or buggy server echoes the credentials in its error body.
    echo = Reply(500, {"error": f"bad credentials Bearer {KEY}"})
    with LLMServer([echo, echo]) as srv:
        cfg = config(srv.url, retries=1)
        client = LLMClient(cfg)
        with pytest.raises(LLMError) as info:
            client.complete(MESSAGES)
        assert srv.requests[0].headers["authorization"] == f"Bearer {KEY}"
    err = info.value
    seen = [repr(client), repr(cfg), str(err), repr(err), "".join(traceback.format_exception(err)), caplog.text]
    for text in seen:
        assert KEY not in text
    assert "***" in str(err) and "retrying" in caplog.text


def test_key_not_leaked_when_connection_fails(monkeypatch, caplog):
    monkeypatch.setenv("ILLM_LLM_API_KEY", KEY)
    caplog.set_level(logging.DEBUG)
    with pytest.raises(LLMError) as info:
        LLMClient(config(f"http://127.0.0.1:{free_port()}/v1", retries=0)).complete(MESSAGES)
    assert KEY not in "".join(traceback.format_exception(info.value)) + caplog.text


def test_unsendable_key_is_named_not_shown(monkeypatch):
    monkeypatch.setenv("ILLM_LLM_API_KEY", "sk-caf\u00e9-secret")
    with pytest.raises(LLMError, match=r"API key in \$ILLM_LLM_API_KEY has characters") as info:
        LLMClient(config("http://127.0.0.1:1/v1")).complete(MESSAGES)
    assert "secret" not in str(info.value)


def test_credentials_in_the_url_are_redacted():
    cfg = LLMConfig("https://user:pa55@llm.example.invalid/v1", "m")
    assert "pa55" not in repr(cfg) and "pa55" not in repr(LLMClient(cfg))
    assert "***@llm.example.invalid" in repr(cfg)


@pytest.mark.parametrize("kwargs,match", [
    ({"base_url": "llm.local:8000"}, "base_url must be an http"),
    ({"base_url": "ftp://host/v1"}, "base_url must be an http"),
    ({"model": " "}, "model must be a non-empty"),
    ({"temperature": -0.1}, "temperature"),
    ({"max_tokens": 0}, "max_tokens"),
    ({"connect_timeout": 0}, "connect_timeout must be a finite number > 0"),
    ({"read_timeout": float("inf")}, "read_timeout"),
    ({"retries": -1}, "retries"),
    ({"retries": 1.5}, "retries"),
    ({"max_response_bytes": 0}, "max_response_bytes"),
    ({"total_timeout": 0}, "total_timeout"),
    ({"api_key_env": ""}, "api_key_env"),
])
def test_config_is_validated(kwargs, match):
    args = {"base_url": "http://127.0.0.1:1/v1", "model": "m", **kwargs}
    with pytest.raises(ConfigError, match=match):
        LLMConfig(**args)


def test_config_defaults():
    cfg = LLMConfig("http://127.0.0.1:8000/v1/", "m")
    assert cfg.url == "http://127.0.0.1:8000/v1/chat/completions"
    assert (cfg.temperature, cfg.max_tokens, cfg.connect_timeout, cfg.read_timeout, cfg.retries,
            cfg.backoff, cfg.api_key_env, cfg.max_response_bytes) == (
        0.0, 1024, 3.0, 60.0, 2, 0.5, "ILLM_LLM_API_KEY", 1_000_000)


@pytest.mark.parametrize("messages", [[], "hello", [{"role": "user"}], [{"role": "user", "content": 3}]])
def test_bad_messages(messages):
    client = LLMClient(LLMConfig("http://127.0.0.1:1/v1", "m"))
    with pytest.raises(InputError, match="LLM message"):
        client.complete(messages)
