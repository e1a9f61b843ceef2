"""The LLM step's time budget, work left on the server, tokenizer calls and the server memory (issue 19).

All against the loopback server of test/llm_server.py; "slow" servers are
scripted delays, so the throughputs here are small numbers by design.
"""

import json
import os
import time

import numpy as np
import pytest
from llm_server import LLMServer, Reply, chat_reply
from test_llm_hostile import config as hostile_config
from test_llm_source import answer_between, lines_problem, store_examples

from illm_planner.config import PlannerConfig
from illm_planner.core.grid import Grid
from illm_planner.evaluation.llm_cache import CachedClient
from illm_planner.guidance import llm_memory
from illm_planner.guidance.errors import LLMError
from illm_planner.guidance.llm_client import LLMClient
from illm_planner.guidance.llm_source import LLMSource
from illm_planner.planner import IllmPlanner

MESSAGES = [{"role": "user", "content": "start: [0, 0]\nGenerated Path:"}]
ANSWER = '{"waypoints": [[10, 2], [20, 27], [25, 20], [26, 25], [12, 8]]}'


def config(url, **kw):
    return hostile_config(url, **dict({"read_timeout": 5.0}, **kw))


def walled():
    blocked = np.zeros((30, 30), dtype=bool)
    blocked[5:25, 15] = True
    return Grid.from_blocked(blocked)


# -- item 2: never pile work on the server ------------------------------------------------

def test_a_prompt_abandoned_while_read_keeps_the_next_one_away():
    # The server takes 3 s before its first token; the call gives up at 0.5 s. At the
    # guessed 500 tokens/s a 5000-token prompt takes 10 s: for that long nothing more is sent.
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=3.0), Reply(body=chat_reply(ANSWER))]) as srv:
        client = LLMClient(config(srv.url))
        with pytest.raises(LLMError, match="deadline"):
            client.complete(MESSAGES, timeout=0.5, prompt_tokens=5000)
        assert client.busy_reason() is not None and "abandoned 5000-token prompt" in client.busy_reason()
        t0 = time.monotonic()
        with pytest.raises(LLMError, match="abandoned"):
            client.complete(MESSAGES, timeout=5.0, prompt_tokens=5000)
        assert time.monotonic() - t0 < 0.2
        assert len(srv.requests) == 1


def test_an_abandoned_prompt_longer_than_expected_lowers_the_estimate():
    # 100 tokens at the guessed 500 tokens/s would take 0.2 s; no token after 1 s says
    # the server reads at most 100 tokens/s; the estimate halves that.
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=3.0)]) as srv:
        client = LLMClient(config(srv.url))
        with pytest.raises(LLMError):
            client.complete(MESSAGES, timeout=1.0, prompt_tokens=100)
        rate, measured = client.prompt_throughput()
    assert measured and rate == pytest.approx(50, rel=0.15)


def test_an_answer_that_had_begun_leaves_nothing_behind():
    # Generation stops on disconnect: a call cut mid-answer does not keep the server busy.
    reply = Reply(body=chat_reply(ANSWER), chunks=20, chunk_delay=0.2)
    with LLMServer([reply]) as srv:
        client = LLMClient(config(srv.url))
        with pytest.raises(LLMError):
            client.complete(MESSAGES, timeout=1.0, prompt_tokens=5000)
        assert client.busy_reason() is None


def test_no_second_attempt_when_the_time_left_cannot_fit_the_prompt():
    # llama-cpp-python refuses the OpenAI form at once; the next form would need 20 s
    # to read 10,000 tokens at 500 tokens/s and only 5 s are left: it is not sent.
    with LLMServer([Reply(body=chat_reply(ANSWER))], refuse_formats=["json_schema"]) as srv:
        client = LLMClient(config(srv.url))
        with pytest.raises(LLMError, match="not asked again"):
            client.complete(MESSAGES, schema={"type": "object"}, prompt_tokens=10_000)
        assert len(srv.requests) == 1
        # A prompt the time left can hold is asked again in the next form.
        out = client.complete(MESSAGES, schema={"type": "object"}, prompt_tokens=100)
    assert out.response_format == "json_object_schema"


@pytest.mark.parametrize("status, retried", [(503, True), (429, True), (500, False)])
def test_retries_stay_for_busy_answers_not_for_a_request_the_server_worked_on(status, retried):
    with LLMServer([Reply(status), Reply(body=chat_reply(ANSWER))]) as srv:
        client = LLMClient(config(srv.url))
        if retried:
            assert client.complete(MESSAGES, prompt_tokens=10_000).attempts == 2
        else:
            with pytest.raises(LLMError, match="not asked again"):
                client.complete(MESSAGES, prompt_tokens=10_000)
        assert len(srv.requests) == (2 if retried else 1)


def test_plan_after_an_abandoned_prompt_falls_back_at_once_and_says_why():
    # The probe measured a fast server; then the server stalls (as a loaded one does).
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=6.0)] * 2) as srv:
        cfg = PlannerConfig(waypoint_source="llm", llm_base_url=srv.url, llm_model="m", llm_timeout=2.0,
                            llm_prompt_throughput=1e5, learning=False)
        with IllmPlanner(cfg) as planner:
            first = planner.plan(walled(), (2, 2), (27, 27))
            t0 = time.monotonic()
            second = planner.plan(walled(), (2, 3), (27, 26))
            elapsed = time.monotonic() - t0
        assert len(srv.requests) == 1
    assert first.source == "coarse" and "deadline" in first.fallback, first.fallback
    assert second.source == "coarse" and "abandoned" in second.fallback, second.fallback
    assert elapsed < 1.0


# -- item 1: the time budget -----------------------------------------------------------------

def test_throughput_is_measured_from_the_first_answer_token():
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=0.5)]) as srv:
        client = LLMClient(config(srv.url))
        assert client.prompt_throughput() == (500.0, False)
        client.complete(MESSAGES, prompt_tokens=1000)
        rate, measured = client.prompt_throughput()
    # 1000 tokens in 0.5-0.8 s is 1250-2000 tokens/s; the estimate goes half way from the
    # guess (500) but at most doubles per call (a prefix cache answers sooner than it reads).
    assert measured and rate == pytest.approx(1000.0)


def test_the_time_budget_drops_examples_then_pools_the_query():
    grid, start, goal = lines_problem(450)
    examples = store_examples(3)
    with LLMServer([Reply(body=chat_reply(answer_between(start, goal, scale=1)))] * 3) as srv:
        def call(rate, timeout):
            LLMClient.forget_servers()
            client = LLMClient(config(srv.url, response_format="none"))
            llm_memory.PACE.recall(client.memory_key, rate, answer_rate=1000.0)  # as measured
            try:
                return LLMSource(client, context_tokens=32768).waypoints(grid, start, goal, examples,
                                                                          timeout=timeout).call
            except LLMError as exc:
                return exc.call
        fast = call(1e6, 30.0)
        some = call(2500.0, 10.0)      # about 6000 tokens: the query and one example
        slow = call(100.0, 20.0)       # about 1000 tokens: the query with fewer walls, no example
    assert fast.examples_used == 3 and fast.scale == 1
    # 3/4 of the ~9.6 s left after a 5-point answer, read at 2500 tokens/s slowed past the knee.
    assert 0 < some.examples_used < 3 and some.scale == 1 and 5800 <= some.time_budget_tokens <= 6000
    assert some.prompt_tokens_counted <= some.time_budget_tokens
    assert slow.examples_used == 0 and (slow.scale > 1 or slow.dropped_segments > 0), slow
    assert slow.prompt_tokens_counted <= slow.time_budget_tokens
    assert slow.prompt_throughput == 100.0 and slow.throughput_measured is True


def test_a_server_measured_too_slow_for_even_the_smallest_prompt_is_not_asked():
    with LLMServer([]) as srv:
        client = LLMClient(config(srv.url))
        llm_memory.PACE.recall(client.memory_key, 5.0)  # as measured: 5 tokens/s
        with pytest.raises(LLMError, match="not sent: the LLM server .* smallest prompt") as info:
            LLMSource(client).waypoints(walled(), (2, 2), (27, 27), timeout=10.0)
        assert srv.requests == []
    assert info.value.call.throughput_measured and info.value.call.prompt_throughput == 5.0


def test_the_estimate_and_the_fitted_size_are_reported_with_the_plan():
    # On an open map the straight answer's path is the coarse plan's: it is used.
    with LLMServer([Reply(body=chat_reply(answer_between((2, 2), (27, 27))))]) as srv:
        cfg = PlannerConfig(waypoint_source="llm", llm_base_url=srv.url, llm_model="m", llm_timeout=4.0,
                            learning=False)
        with IllmPlanner(cfg) as planner:
            res = planner.plan(Grid.from_blocked(np.zeros((30, 30), dtype=bool)), (2, 2), (27, 27))
    assert res.source == "llm", res.fallback
    llm = res.as_dict()["llm"]  # as the CLI's --json and /diagnostics give it
    # The first plan measured the server (the probe), then fitted the prompt and the answer to it.
    assert llm["throughput_measured"] and len(srv.probe_requests) == 1
    assert llm["prompt_tokens_counted"] <= llm["time_budget_tokens"]
    assert llm["expected_prompt_s"] == pytest.approx(
        llm_memory.Pace.reading_s(llm["prompt_tokens_counted"], llm["prompt_throughput"]), abs=1e-3)
    assert llm["answer_points"] == 5 and llm["answer_throughput"] > 100


# -- item 4: tokenizer calls per plan ---------------------------------------------------

def test_at_most_two_tokenizer_calls_per_plan_and_one_once_the_store_is_counted():
    examples = store_examples(5, n=100)
    counts = []
    with LLMServer([], tokenizer=True) as srv:
        for seed in range(3):
            grid, start, goal = lines_problem(100, seed)
            srv.push(Reply(body=chat_reply(answer_between(start, goal))))
            before = len(srv.tokenize_requests)
            client = LLMClient(config(srv.url, response_format="none"))
            call = LLMSource(client).waypoints(grid, start, goal, examples, timeout=30.0).call
            counts.append(len(srv.tokenize_requests) - before)
            assert call.examples_used == 5 and call.token_counter == "server"
        # A new store version is counted once more.
        grid, start, goal = lines_problem(100, 7)
        srv.push(Reply(body=chat_reply(answer_between(start, goal))))
        before = len(srv.tokenize_requests)
        LLMSource(LLMClient(config(srv.url, response_format="none"))).waypoints(
            grid, start, goal, examples[:4], timeout=30.0)
        counts.append(len(srv.tokenize_requests) - before)
    # The first plan also counts the calibration probe (once per server: it is remembered).
    assert counts == [3, 1, 1, 2]


def test_no_tokenizer_call_when_the_evaluation_cache_answers(tmp_path):
    grid, start, goal = lines_problem(100, 3)
    examples = store_examples(2, n=100)

    def run(srv):
        client = CachedClient(LLMClient(config(srv.url, response_format="none")), tmp_path / "cache")
        return LLMSource(client).waypoints(grid, start, goal, examples), client

    with LLMServer([Reply(body=chat_reply(answer_between(start, goal)))], tokenizer=True) as srv:
        first, _ = run(srv)
        assert len(srv.tokenize_requests) == 2
    LLMClient.forget_servers()  # a new process: nothing learnt in memory
    with LLMServer([], tokenizer=True) as srv:
        again, cached = run(srv)
        assert srv.tokenize_requests == [] and srv.requests == []
    assert cached.hits == 1 and again.report.valid == first.report.valid


def test_the_evaluation_cache_reuses_an_answer_whatever_the_server_was_measured_at(tmp_path):
    # A prompt sized to a measured (or remembered) throughput would change the request, and
    # so its cache key, between runs: the evaluation's prompts are fitted to the context alone.
    grid, start, goal = lines_problem(450)
    examples = store_examples(3)

    def run(srv, rate):
        LLMClient.forget_servers()
        client = CachedClient(LLMClient(config(srv.url, response_format="none", prompt_throughput=rate)),
                              tmp_path / "cache")
        return LLMSource(client, context_tokens=32768).waypoints(grid, start, goal, examples,
                                                                  timeout=10.0).call, client

    with LLMServer([Reply(body=chat_reply(answer_between(start, goal, scale=1)))]) as srv:
        first, _ = run(srv, 1e6)
    with LLMServer([]) as srv:
        again, cached = run(srv, 100.0)   # would fit no example and a coarser query
        assert srv.requests == []
    assert cached.hits == 1 and again.examples_used == first.examples_used == 3


# -- item 6: what worked is remembered across processes -----------------------------------

def test_response_format_and_throughput_are_remembered_in_the_memory_file(tmp_path, monkeypatch):
    path = tmp_path / "memory.json"
    monkeypatch.setenv("ILLM_LLM_MEMORY", str(path))
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=0.2)] * 2, refuse_formats=["json_schema"]) as srv:
        LLMClient(config(srv.url)).complete(MESSAGES, schema={"type": "object"}, prompt_tokens=400)
        assert len(srv.requests) == 2
        LLMClient.forget_servers()  # the next process
        client = LLMClient(config(srv.url))
        assert client.learned_format() == "json_object_schema"
        assert client.prompt_throughput()[1] is True
        client.complete(MESSAGES, schema={"type": "object"}, prompt_tokens=400)
        assert len(srv.requests) == 3  # no refused json_schema attempt this time
    doc = json.loads(path.read_text())
    (entry,) = doc["servers"].values()
    assert entry["response_format"] == "json_object_schema" and entry["prompt_tokens_per_s"] > 0


@pytest.mark.parametrize("content", ["fifo", b"[" * 100_000 + b"]" * 100_000, b'{"schema": 1, "servers": []}',
                                     b'{"schema": 1, "servers": {"k": {"response_format": 3}}}', b"\xff"])
def test_a_bad_memory_file_is_ignored_with_a_warning(tmp_path, monkeypatch, caplog, content):
    path = tmp_path / "memory.json"
    if content == "fifo":
        os.mkfifo(path)
    else:
        path.write_bytes(content)
    monkeypatch.setenv("ILLM_LLM_MEMORY", str(path))
    t0 = time.monotonic()
    assert llm_memory.recall("k") == {}
    assert time.monotonic() - t0 < 1.0
    if content != b'{"schema": 1, "servers": {"k": {"response_format": 3}}}':
        assert "LLM server memory" in caplog.text


def test_memory_file_keeps_no_credentials(tmp_path, monkeypatch):
    path = tmp_path / "memory.json"
    monkeypatch.setenv("ILLM_LLM_MEMORY", str(path))
    with LLMServer([Reply(body=chat_reply(ANSWER))]) as srv:
        url = srv.url.replace("127.0.0.1", "user:s3cret@127.0.0.1")
        LLMClient(config(url)).complete(MESSAGES, schema={"type": "object"})
    assert "s3cret" not in path.read_text() and "***@127.0.0.1" in path.read_text()


def test_an_abandoned_prompt_keeps_the_next_process_away_too(tmp_path, monkeypatch):
    # Each CLI run is a process of its own: the busy server is remembered in the memory file.
    monkeypatch.setenv("ILLM_LLM_MEMORY", str(tmp_path / "memory.json"))
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=3.0), Reply(body=chat_reply(ANSWER))]) as srv:
        with pytest.raises(LLMError, match="deadline"):
            LLMClient(config(srv.url)).complete(MESSAGES, timeout=0.5, prompt_tokens=5000)
        LLMClient.forget_servers()  # the next process
        client = LLMClient(config(srv.url))
        assert "abandoned 5000-token prompt" in (client.busy_reason() or "")
        with pytest.raises(LLMError, match="abandoned"):
            client.complete(MESSAGES, prompt_tokens=5000)
        assert len(srv.requests) == 1


def test_a_tokenizer_stuck_behind_an_abandoned_prompt_extends_the_busy_time():
    # llama-cpp-python answers its tokenizer only between requests: a tokenizer that does
    # not answer after the abandoned prompt's expected time says it is still being read.
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=4.0)], tokenizer=True, tokenizer_delay=8.0) as srv:
        client = LLMClient(config(srv.url))
        with pytest.raises(LLMError, match="deadline"):
            client.complete(MESSAGES, timeout=1.0, prompt_tokens=400)   # expected 0.8 s at 500/s
        assert client._sent_at is not None, "the request was never sent"
        rate_after_call, _ = client.prompt_throughput()
        busy_until = llm_memory.PACE.busy[client.memory_key][0]
        time.sleep(max(0.0, busy_until - time.monotonic()) + 0.05)
        assert client.busy_reason() is None
        assert client.count_tokens("a b c", timeout=1.0) is None         # the tokenizer is stuck
        assert client.busy_reason() is not None
        rate, measured = client.prompt_throughput()
    assert measured and rate < rate_after_call


def test_a_refused_form_is_not_probed_again_even_when_the_call_then_times_out():
    # Each plan of a CPU server that timed out once re-sent the refused json_schema form first.
    with LLMServer([Reply(body=chat_reply(ANSWER), delay=2.0), Reply(body=chat_reply(ANSWER))],
                   refuse_formats=["json_schema"]) as srv:
        client = LLMClient(config(srv.url))
        with pytest.raises(LLMError, match="deadline"):
            client.complete(MESSAGES, schema={"type": "object"}, timeout=0.8)
        assert client.learned_format() == "json_object_schema"
        reply = client.complete(MESSAGES, schema={"type": "object"})
    assert reply.attempts == 1 and len(srv.requests) == 3


# -- client leftovers ---------------------------------------------------------------------

def test_a_tokenizer_answer_still_arriving_at_its_deadline_is_not_a_missing_endpoint(monkeypatch):
    # Before: the DeadlineError of a body still arriving counted as "no such endpoint", the
    # other endpoints were tried and the server was marked as having no tokenizer for the
    # whole process: every later count was an estimate.
    from illm_planner.guidance import llm_http
    with LLMServer([], tokenizer=True) as srv:
        client = LLMClient(config(srv.url))
        real = LLMClient._tokenize_once

        def late(self, *args, **kwargs):
            raise llm_http.DeadlineError("tokenize reply was still arriving when the deadline passed")

        monkeypatch.setattr(LLMClient, "_tokenize_once", late)
        assert client.count_tokens("a b c", timeout=1.0) is None
        monkeypatch.setattr(LLMClient, "_tokenize_once", real)
        assert client.count_tokens("a b c d", timeout=1.0) == 4


def test_the_wait_for_a_shared_client_is_the_plans_own_time():
    # Budget.paused() covered the wait for the shared client's lock too: a plan that waited
    # 1.5 s for it still had its whole time_limit of 0.5 s for the searches after.
    import threading

    from illm_planner.core.errors import SearchLimitError
    with LLMServer([Reply(body=chat_reply(ANSWER))]) as srv:
        client = LLMClient(config(srv.url))
        cfg = PlannerConfig(waypoint_source="llm", llm_base_url=srv.url, llm_model="m", llm_timeout=5.0,
                            time_limit=0.5, learning=False, llm_prompt_throughput=1e5)
        with IllmPlanner(cfg, llm=client) as planner:
            planner.plan(walled(), (2, 2), (27, 27))  # compiled, measured
            held = threading.Event()

            def hold():
                with planner._llm_lock:
                    held.set()
                    time.sleep(1.5)

            t = threading.Thread(target=hold)
            t.start()
            held.wait(5)
            with pytest.raises(SearchLimitError, match="time limit"):
                planner.plan(walled(), (2, 3), (27, 26))
            t.join()


def test_absurd_rates_from_a_file_or_a_measurement_are_bounded():
    """A corrupt memory file (1e308 tok/s), a proxy flushing a whole answer at once, a clock far
    ahead: each made every later plan raise OverflowError or fit prompts to no time at all."""
    clean = llm_memory._clean({"prompt_tokens_per_s": 1e308, "answer_tokens_per_s": 1e308,
                               "busy_until": time.time() + 3e7, "busy_tokens": 100, "busy_expected_s": 5.0})
    assert clean["prompt_tokens_per_s"] == llm_memory.MAX_TOKENS_PER_S
    assert clean["answer_tokens_per_s"] == llm_memory.MAX_ANSWER_TOKENS_PER_S
    pace = llm_memory.Pace()
    pace.recall("s", clean["prompt_tokens_per_s"], clean, clean["answer_tokens_per_s"])
    rate, _ = pace.rate("s", 500.0)
    assert 0 < pace.tokens_read_in(3600.0, rate) < 1e12  # int() of a finite number
    reason = pace.busy_reason("s")
    assert reason is not None and "about 5 s more" in reason  # not 30,000,000 s
    prompt_rate, answer_rate = pace.calibrated("t", 285, 1e-9, 24, 1e-9)
    assert prompt_rate <= llm_memory.MAX_TOKENS_PER_S and answer_rate <= llm_memory.MAX_ANSWER_TOKENS_PER_S
    assert pace.wrote("u", 19, 2e-5, 500) <= llm_memory.MAX_ANSWER_TOKENS_PER_S


def test_a_memory_file_with_an_absurd_rate_does_not_break_planning(tmp_path, monkeypatch):
    grid, start, goal = Grid(np.zeros((40, 40), np.int8)), (2, 2), (37, 37)
    path = tmp_path / "memory.json"
    monkeypatch.setenv("ILLM_LLM_MEMORY", str(path))
    with LLMServer([Reply(body=chat_reply("[[10, 10], [20, 20]]"))] * 3) as srv:
        key = llm_memory.server_key(srv.url, "m")
        path.write_text(json.dumps({"schema": llm_memory.SCHEMA, "servers": {key: {
            "url": srv.url, "prompt_tokens_per_s": 1e308, "answer_tokens_per_s": 1e308}}}))
        with IllmPlanner(PlannerConfig(llm_base_url=srv.url, llm_model="m", smooth=False)) as planner:
            res = planner.plan(grid, start, goal)
    assert len(res.path) > 0 and res.source in ("llm", "coarse")
