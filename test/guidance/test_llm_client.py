"""LLMClient against a real loopback HTTP server (test/llm_server.py)."""

import email.utils
import gzip
import logging
import time
import traceback

import pytest
from llm_server import LLMServer, Reply, chat_reply, fixture, free_port

import illm_planner.guidance.llm_client as llm_client
import illm_planner.guidance.llm_http as llm_http
from illm_planner.core.errors import InputError
from illm_planner.guidance.errors import LLMError
from illm_planner.guidance.llm_client import ContextLengthError, LLMClient, LLMConfig, LLMReply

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
    with LLMServer([Reply(body=parts, stream=False), Reply(body=legacy, stream=False)]) as srv:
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
    assert 2.0 <= llm_http._retry_after(soon, 10.0) <= 4.0
    assert llm_http._retry_after(email.utils.formatdate(time.time() - 60, usegmt=True), 10.0) == 0.0
    assert llm_http._retry_after("soon-ish", 10.0) is None
    assert llm_http._retry_after("-5", 10.0) == 0.0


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
    with LLMServer([Reply(body=body, content_length=False, chunks=4, stream=False)]) as srv:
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
        with pytest.raises(LLMError, match="deadline"):
            LLMClient(config(srv.url, read_timeout=1.0, total_timeout=0.4)).complete(MESSAGES)


def test_retry_that_would_pass_the_deadline_is_not_attempted(sleeps):
    with LLMServer([Reply(503, headers={"Retry-After": "5"}), chat_reply(ANSWER)]) as srv:
        with pytest.raises(LLMError, match=r"next retry \(in 5.00 s\) would pass the 1 s deadline"):
            LLMClient(config(srv.url, total_timeout=1.0)).complete(MESSAGES)
        assert len(srv.requests) == 1
    assert sleeps == []


def test_per_call_timeout_overrides_the_config():
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=3.0)]) as srv:
        with pytest.raises(LLMError, match="deadline"):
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
    with pytest.raises(InputError, match=match):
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


# -- streaming (server-sent events) -------------------------------------------------

def real_stream_lines():
    """The event stream llama-cpp-python sent (recorded), as the loopback server's raw lines."""
    rec = fixture("stream_include_usage")
    return [line for line in rec["lines"] if line], rec["assembled_content"]


def test_recorded_llama_cpp_stream_is_assembled():
    lines, content = real_stream_lines()
    with LLMServer([Reply(events=lines, done=False)]) as srv:
        reply = LLMClient(config(srv.url)).complete(MESSAGES)
        (req,) = srv.requests
    assert req.json["stream"] is True and req.headers["accept"].startswith("text/event-stream")
    assert reply.text == content == "I'm a friendly and helpful AI assistant."
    assert reply.raw == content and reply.finish_reason == "stop" and reply.model == "smollm2"
    # llama-cpp-python sends no usage in a stream, even when asked.
    assert reply.prompt_tokens is None and reply.completion_tokens is None


def test_stream_with_usage_event_and_many_pieces():
    body = chat_reply(ANSWER, prompt_tokens=41, completion_tokens=13)
    with LLMServer([Reply(body=body, chunks=7)]) as srv:
        reply = LLMClient(config(srv.url)).complete(MESSAGES)
    assert reply.text == ANSWER and (reply.prompt_tokens, reply.completion_tokens) == (41, 13)


def test_stream_without_stream_options_support():
    refusal = Reply(400, {"error": {"message": "Unrecognized request argument supplied: stream_options"}})
    with LLMServer([refusal, chat_reply(ANSWER), chat_reply(ANSWER)]) as srv:
        client = LLMClient(config(srv.url))
        assert client.complete(MESSAGES).text == ANSWER
        assert client.complete(MESSAGES).text == ANSWER
        first, second, third = srv.requests
    assert "stream_options" in first.json
    assert "stream_options" not in second.json and "stream_options" not in third.json  # remembered


def test_stream_cut_short_is_not_an_answer():
    # Recorded: llama-cpp-python ends a stream with a bare [DONE] when another request waits.
    lines = [line for line in fixture("stream_interrupted")["last_lines"] if line]
    with LLMServer([Reply(events=lines[:1] + lines[1:], done=False)]) as srv:
        with pytest.raises(LLMError, match=r"ended without a finish_reason \(\[DONE\] came early"):
            LLMClient(config(srv.url)).complete(MESSAGES)


def test_error_event_in_the_stream():
    events = [{"choices": [{"index": 0, "delta": {"role": "assistant"}}]},
              {"error": {"message": "model crashed", "code": 500}}]
    with LLMServer([Reply(events=events)]) as srv:
        with pytest.raises(LLMError, match="error in its event stream.*model crashed"):
            LLMClient(config(srv.url)).complete(MESSAGES)


def test_stream_abandoned_at_the_deadline_disconnects():
    # 40 pieces 0.1 s apart: 4 s of generating; the call may take 0.5 s.
    reply = Reply(body=chat_reply(ANSWER * 4), chunks=40, chunk_delay=0.1)
    with LLMServer([reply]) as srv:
        with pytest.raises(LLMError, match="deadline"):
            LLMClient(config(srv.url, total_timeout=0.5)).complete(MESSAGES)
        # The server sees the client go, so it stops generating (real servers do the same).
        assert srv.wait_until(lambda s: s.cancelled == 1, timeout=5.0)


def test_timed_out_stream_frees_a_single_slot_server_for_the_next_call():
    slow = Reply(body=chat_reply(ANSWER * 4), chunks=100, chunk_delay=0.1)  # 10 s of generating
    with LLMServer([slow, chat_reply(ANSWER)], serial=True) as srv:
        client = LLMClient(config(srv.url))
        with pytest.raises(LLMError):
            client.complete(MESSAGES, timeout=0.4)
        # The next call waits for the slot only until the server notices the
        # disconnect (its next write), not for the 10 s the first answer would take.
        reply = client.complete(MESSAGES, timeout=3.0)
    assert reply.text == ANSWER and srv.cancelled == 1


# -- one deadline for the whole call (issue 12 item 9) ------------------------------

def test_server_dripping_bytes_cannot_hold_the_call_past_its_deadline():
    # One byte every 0.4 s, under the 0.5 s read timeout: the whole reply,
    # headers included, would take far more than 10 s.
    drip = Reply(body=chat_reply(ANSWER), stream=False, drip=0.4)
    with LLMServer([drip]) as srv:
        client = LLMClient(config(srv.url, read_timeout=0.5, total_timeout=1.0, retries=0))
        t0 = time.monotonic()
        with pytest.raises(LLMError, match="deadline"):
            client.complete(MESSAGES)
        elapsed = time.monotonic() - t0
    assert elapsed < 2.0, f"the call took {elapsed:.1f} s with a 1.0 s deadline"


def test_dripping_event_stream_stops_at_the_deadline():
    drip = Reply(body=chat_reply(ANSWER), drip=0.3)
    with LLMServer([drip]) as srv:
        client = LLMClient(config(srv.url, read_timeout=0.5, total_timeout=1.0, retries=0))
        t0 = time.monotonic()
        with pytest.raises(LLMError, match="deadline"):
            client.complete(MESSAGES)
        assert time.monotonic() - t0 < 2.0


# -- structured output ------------------------------------------------------------

SCHEMA = {"type": "object", "properties": {"waypoints": {"type": "array", "items": {
    "type": "array", "items": {"type": "integer"}, "minItems": 2, "maxItems": 2}, "minItems": 1, "maxItems": 4}},
    "required": ["waypoints"]}
JSON_ANSWER = '{"waypoints": [[3, 4], [10, 12]]}'


@pytest.fixture(autouse=True)
def fresh_server_memory():
    LLMClient.forget_servers()
    yield
    LLMClient.forget_servers()


def test_auto_falls_back_from_json_schema_like_llama_cpp_python(sleeps):
    with LLMServer([chat_reply(JSON_ANSWER), chat_reply(JSON_ANSWER)], refuse_formats={"json_schema"}) as srv:
        client = LLMClient(config(srv.url))
        reply = client.complete(MESSAGES, schema=SCHEMA)
        again = client.complete(MESSAGES, schema=SCHEMA)
        forms = [r.json["response_format"] for r in srv.requests]
    assert reply.text == JSON_ANSWER and reply.response_format == "json_object_schema"
    # The refused form is not retried as if transient, and the next call starts from what worked.
    assert [f["type"] for f in forms] == ["json_schema", "json_object", "json_object"]
    assert forms[0]["json_schema"]["schema"] == SCHEMA and forms[1]["schema"] == SCHEMA
    assert again.response_format == "json_object_schema" and sleeps == []
    assert LLMClient(config(srv.url)).learned_format() == "json_object_schema"  # shared by every client


def test_auto_ends_with_no_response_format():
    with LLMServer([chat_reply("Generated Path: [[1, 1]]")],
                   refuse_formats={"json_schema", "json_object_schema"}) as srv:
        reply = LLMClient(config(srv.url)).complete(MESSAGES, schema=SCHEMA)
        forms = [r.json.get("response_format") for r in srv.requests]
    assert reply.response_format == "none" and len(forms) == 3 and forms[-1] is None


def test_json_schema_form_when_the_server_takes_it():
    with LLMServer([chat_reply(JSON_ANSWER)]) as srv:
        reply = LLMClient(config(srv.url)).complete(MESSAGES, schema=SCHEMA)
        (req,) = srv.requests
    assert reply.response_format == "json_schema"
    assert req.json["response_format"] == {"type": "json_schema", "json_schema": {"name": "answer", "schema": SCHEMA}}


def test_explicit_form_refused_is_an_error_without_retries(sleeps):
    with LLMServer([], refuse_formats={"json_schema"}) as srv:
        with pytest.raises(LLMError, match=r"refused response_format json_schema: HTTP 500.*Input should be "
                                           r"'text' or 'json_object'"):
            LLMClient(config(srv.url, response_format="json_schema")).complete(MESSAGES, schema=SCHEMA)
        assert len(srv.requests) == 1 and sleeps == []


@pytest.mark.parametrize("mode,expected", [("none", None), ("json_object_schema", "json_object")])
def test_fixed_forms(mode, expected):
    with LLMServer([chat_reply(JSON_ANSWER)]) as srv:
        reply = LLMClient(config(srv.url, response_format=mode)).complete(MESSAGES, schema=SCHEMA)
        (req,) = srv.requests
    assert (req.json.get("response_format") or {}).get("type") == expected
    assert reply.response_format == ("none" if mode == "none" else mode)


def test_no_schema_sends_no_response_format():
    with LLMServer([chat_reply(ANSWER)]) as srv:
        reply = LLMClient(config(srv.url)).complete(MESSAGES)
        (req,) = srv.requests
    assert "response_format" not in req.json and reply.response_format == "none"


def test_recorded_json_object_schema_answers_are_text():
    rec = fixture("json_object_schema_answers")
    bodies = [run["body"] for run in rec["runs"] if run["status"] == 200]
    with LLMServer([Reply(body=b, stream=False) for b in bodies]) as srv:
        client = LLMClient(config(srv.url, response_format="json_object_schema"))
        texts = [client.complete(rec["messages"], schema=SCHEMA).text for _ in bodies]
    assert texts == [b["choices"][0]["message"]["content"] for b in bodies]
    assert all(t.lstrip().startswith("{") for t in texts)


def test_max_tokens_per_call():
    with LLMServer([chat_reply(ANSWER)]) as srv:
        LLMClient(config(srv.url, max_tokens=1024)).complete(MESSAGES, max_tokens=77)
        assert srv.requests[0].json["max_tokens"] == 77
    with pytest.raises(InputError, match="max_tokens"):
        LLMClient(config("http://127.0.0.1:1/v1")).complete(MESSAGES, max_tokens=0)


# -- context length -----------------------------------------------------------------

def test_context_overflow_recorded_400_is_a_context_length_error(sleeps):
    rec = fixture("context_overflow")
    with LLMServer([Reply(rec["status"], rec["body"])]) as srv:
        match = "does not fit its context.*maximum context length is 2048"
        with pytest.raises(ContextLengthError, match=match) as info:
            LLMClient(config(srv.url)).complete(MESSAGES)
        assert len(srv.requests) == 1 and sleeps == []
    assert info.value.n_ctx == 2048 and isinstance(info.value, LLMError)


def test_context_overflow_when_streamed_gives_an_empty_stream():
    # llama-cpp-python answers a streamed request that does not fit with 200
    # and an empty event stream; the client asks once more unstreamed.
    long = [{"role": "user", "content": "word " * 3000}]
    with LLMServer([], n_ctx=2048) as srv:
        with pytest.raises(ContextLengthError) as info:
            LLMClient(config(srv.url)).complete(long, max_tokens=64)
        first, second = srv.requests
    assert first.json["stream"] is True and second.json["stream"] is False
    assert info.value.n_ctx == 2048 and "3000 in the messages" in str(info.value)


@pytest.mark.parametrize("body,n_ctx", [
    ({"error": {"message": "This model's maximum context length is 8192 tokens. However, you requested 9000 "
                           "tokens (8000 in the messages, 1000 in the completion).", "code": 400}}, 8192),  # vLLM
    ({"error": {"code": 400, "message": "the request exceeds the available context size, try increasing it",
                "type": "exceed_context_size_error", "n_prompt_tokens": 5000, "n_ctx": 4096}}, 4096),  # llama.cpp
    ({"error": {"message": "prompt too long", "code": "context_length_exceeded"}}, None),  # OpenAI
])
def test_context_errors_of_other_servers(body, n_ctx):
    with LLMServer([Reply(400, body)]) as srv:
        with pytest.raises(ContextLengthError) as info:
            LLMClient(config(srv.url)).complete(MESSAGES)
    assert info.value.n_ctx == n_ctx


# -- token counts ---------------------------------------------------------------------

def test_count_tokens_by_the_server_and_cached():
    with LLMServer([], tokenizer=True) as srv:
        client = LLMClient(config(srv.url))
        assert client.count_tokens("a b c d") == 4
        assert client.count_tokens("a b c d") == 4
        assert client.count_tokens("one two") == 2
        paths = [r.path for r in srv.tokenize_requests]
        assert srv.requests == []
    assert paths == ["/extras/tokenize/count", "/extras/tokenize/count"]


def test_count_tokens_without_a_tokenizer_asks_once():
    with LLMServer([]) as srv:
        client = LLMClient(config(srv.url))
        assert client.count_tokens("a b") is None
        n = len(srv.tokenize_requests)
        assert LLMClient(config(srv.url)).count_tokens("c d e") is None
        assert len(srv.tokenize_requests) == n == 3  # every known endpoint tried once, then never again


def test_count_tokens_of_an_unreachable_server_is_none_and_asked_again():
    client = LLMClient(config(f"http://127.0.0.1:{free_port()}/v1"))
    assert client.count_tokens("a") is None
    assert client._tokenizer.get(client._server) is None


# -- reasoning models ---------------------------------------------------------------

def test_think_blocks_are_not_the_answer():
    text = "<think>The goal is up and right, so [[9, 9]] maybe.</think>\n" + JSON_ANSWER
    with LLMServer([chat_reply(text)]) as srv:
        reply = LLMClient(config(srv.url)).complete(MESSAGES)
    assert reply.text == JSON_ANSWER and reply.raw == text
    assert reply.reasoning == "The goal is up and right, so [[9, 9]] maybe."


def test_reasoning_content_field_streamed_and_not():
    body = chat_reply(JSON_ANSWER)
    body["choices"][0]["message"]["reasoning_content"] = "first [[1, 1]], then"
    with LLMServer([body, Reply(body=body, stream=False)]) as srv:
        client = LLMClient(config(srv.url))
        streamed, plain = client.complete(MESSAGES), client.complete(MESSAGES)
    for reply in (streamed, plain):
        assert reply.text == JSON_ANSWER and reply.reasoning == "first [[1, 1]], then"


@pytest.mark.parametrize("content,text,reasoning", [
    ("<think>unfinished [[1, 2]]", None, "unfinished [[1, 2]]"),
    ("hidden [[5, 5]]</think>[[1, 1]]", "[[1, 1]]", "hidden [[5, 5]]"),
    ("<THINK>a</THINK>b<think>c</think>", "b", "a\n\nc"),
])
def test_split_reasoning(content, text, reasoning):
    assert llm_http._split_reasoning(content) == (text or "", reasoning)


def test_only_reasoning_is_no_answer():
    with LLMServer([chat_reply("<think>still thinking about [[1, 1]]", finish_reason="length")]) as srv:
        with pytest.raises(LLMError, match=r"no text in its first choice \(finish_reason=length\); it holds only "
                                           r"reasoning"):
            LLMClient(config(srv.url)).complete(MESSAGES)


# -- logging ---------------------------------------------------------------------------

def test_one_line_per_call_without_secrets(monkeypatch, caplog):
    monkeypatch.setenv("ILLM_LLM_API_KEY", KEY)
    caplog.set_level(logging.DEBUG, logger="illm_planner.guidance.llm_client")
    body = chat_reply(ANSWER, model="served", prompt_tokens=30, completion_tokens=9)
    with LLMServer([body]) as srv:
        url = srv.url.replace("http://", "http://bob:hunter2@")
        LLMClient(config(url)).complete(MESSAGES, schema=SCHEMA)
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("LLM call")]
    assert len(lines) == 1 and not [r for r in caplog.records if r.levelno >= logging.INFO]
    (line,) = lines
    for part in ("model=served", "format=json_schema", "prompt_tokens=30", "completion_tokens=9",
                 "finish_reason=stop", " ms"):
        assert part in line
    assert KEY not in caplog.text and "hunter2" not in caplog.text


# -- secrets (issue 12 item 10) --------------------------------------------------------

def test_key_echoed_across_the_snippet_cut_is_redacted(monkeypatch):
    monkeypatch.setenv("ILLM_LLM_API_KEY", KEY)
    # The key starts 5 bytes before the 300-byte cut.
    echo = Reply(400, ("x" * 295 + KEY + " was rejected").encode())
    with LLMServer([echo]) as srv:
        with pytest.raises(LLMError) as info:
            LLMClient(config(srv.url)).complete(MESSAGES)
    assert KEY[:5] not in str(info.value) and "***" in str(info.value)


def test_planner_config_repr_hides_url_credentials():
    from illm_planner.config import PlannerConfig
    cfg = PlannerConfig(llm_base_url="http://bob:hunter2@127.0.0.1:8000/v1")
    for text in (repr(cfg), str(cfg), f"{cfg}", repr([cfg])):
        assert "hunter2" not in text and "bob" not in text
    assert "llm_base_url='http://***@127.0.0.1:8000/v1'" in repr(cfg) and "llm_timeout=" in repr(cfg)
    assert cfg.llm_base_url == "http://bob:hunter2@127.0.0.1:8000/v1"  # the value itself is untouched
    assert repr(PlannerConfig()).startswith("PlannerConfig(map_topic='map', ")


def test_redact_url_forms():
    assert llm_client.redact_url("http://u:p@h:1/v1") == "http://***@h:1/v1"
    assert llm_client.redact_url("https://key@h/v1") == "https://***@h/v1"
    assert llm_client.redact_url("http://h/v1") == "http://h/v1"
    assert "secret" not in llm_client.redact_url("http://u:secret@h:notaport/v1")


def test_count_tokens_stops_at_its_timeout_and_asks_again_next_time():
    with LLMServer([], tokenizer=True, tokenizer_delay=3.0) as srv:
        client = LLMClient(config(srv.url))
        t0 = time.monotonic()
        assert client.count_tokens("a b", timeout=0.5) is None
        assert time.monotonic() - t0 < 2.0
        assert client.count_tokens("a b", timeout=0.0) is None  # no time left: not even asked
        assert client._tokenizer.get(client._server) is None     # not judged as having no tokenizer
