"""The time budget, abandoned prompts, trust and tokenizer calls against a real server (issue 19 item 7).

Marked ``real_llm`` (``make test-llm``). SmolLM2-135M on a shared 2-core
CPU reads a few thousand prompt tokens in tens of seconds to minutes: the
tests below are built around that slowness, not despite it. Each starts its
own server where what it checks depends on the server being idle.
"""

import re
import time

import pytest
from llama_server import MODEL_ALIAS, LlamaServer

from illm_planner.config import PlannerConfig
from illm_planner.evaluation.generate import make_problem
from illm_planner.guidance.barriers import prompt_view
from illm_planner.guidance.llm_client import LLMClient, LLMConfig
from illm_planner.guidance.waypoints import untrusted_reason
from illm_planner.planner import IllmPlanner

pytestmark = pytest.mark.real_llm

# uvicorn's access log, one line per request (a refused one's traceback names the path too).
TOKENIZE = re.compile(rb'"POST /extras/tokenize/count HTTP/1.1"')
CHAT = re.compile(rb'"POST /v1/chat/completions HTTP/1.1" 200')


def config(url, **kw):
    base = dict(waypoint_source="llm", fallback_source="coarse", llm_base_url=url, llm_model=MODEL_ALIAS,
                llm_context_tokens=8192, llm_max_tokens=96, learning=False)
    base.update(kw)
    return PlannerConfig(**base)


def server_log(server) -> bytes:
    server.log.flush()
    with open(server.log.name, "rb") as f:
        return f.read()


def test_a_timeout_while_the_prompt_is_read_then_the_next_plan_starts_at_once():
    # A wrong guess (a GPU's throughput) sends the whole N=450 query (~4000 tokens,
    # tens of seconds here) with a 4 s deadline: the plan returns by the deadline,
    # and the next one does not queue behind the prompt the server is still reading.
    problem = make_problem("lines", 450, 3)
    with LlamaServer(8192) as server:
        cfg = config(server.url, llm_timeout=4.0, llm_prompt_throughput=100_000.0)
        with IllmPlanner(cfg) as planner:
            t0 = time.monotonic()
            first = planner.plan(problem.to_grid(), problem.start, problem.goal)
            first_s = time.monotonic() - t0
            t0 = time.monotonic()
            second = planner.plan(problem.to_grid(), problem.start, problem.goal)
            second_s = time.monotonic() - t0
            chats = len(CHAT.findall(server_log(server)))
    assert first.source == "coarse" and "deadline" in first.fallback, first.fallback
    assert first_s < 4.0 + 1.5, f"the plan took {first_s:.1f} s with llm_timeout 4 s"
    assert second.source == "coarse" and "abandoned" in second.fallback, second.fallback
    assert second_s < 1.0, f"the next plan took {second_s:.1f} s"
    assert chats == 1, "a second prompt was sent while the first was still being read"
    # The unanswered call bounded the throughput: the next prompt is fitted to it.
    assert first.llm.prompt_throughput == 100_000.0
    print(f"first plan {first_s:.2f} s ({first.llm.prompt_tokens_counted} tokens), next plan "
          f"{second_s:.3f} s: {second.fallback}")


def test_with_a_measured_throughput_the_prompt_fits_the_deadline_and_the_server_stays_free():
    problem = make_problem("lines", 450, 4)
    with LlamaServer(8192) as server:
        warm = make_problem("lines", 50, 1)
        with IllmPlanner(config(server.url, llm_timeout=120.0)) as planner:
            planner.plan(warm.to_grid(), warm.start, warm.goal)  # measures the server
        rate, measured = LLMClient(LLMConfig(server.url, MODEL_ALIAS)).prompt_throughput()
        assert measured and rate > 0
        # Generous for this slow CPU (tens of tokens/s measured under load): the budget
        # is half of it, the rest is for the answer.
        timeout = 120.0
        with IllmPlanner(config(server.url, llm_timeout=timeout)) as planner:
            t0 = time.monotonic()
            first = planner.plan(problem.to_grid(), problem.start, problem.goal)
            first_s = time.monotonic() - t0
            t0 = time.monotonic()
            other = make_problem("lines", 450, 5)
            second = planner.plan(other.to_grid(), other.start, other.goal)
            second_s = time.monotonic() - t0
    for res, took in ((first, first_s), (second, second_s)):
        call = res.as_dict()["llm"]
        assert call["throughput_measured"] and call["time_budget_tokens"] is not None
        for unwanted in ("deadline", "abandoned", "reads about"):
            assert unwanted not in (res.fallback or ""), res.fallback
        assert call["reply"] is not None, res.fallback  # the server answered in time
        assert call["prompt_tokens_counted"] <= call["time_budget_tokens"]
        assert took < timeout + 1.5
        print(f"{took:.1f} s: throughput {call['prompt_throughput']:.0f} tokens/s, budget "
              f"{call['time_budget_tokens']}, prompt {call['prompt_tokens_counted']} tokens, scale "
              f"{call['scale']}, expected {call['expected_prompt_s']} s, source {res.source}, {res.fallback}")


def test_junk_answers_never_give_source_llm(tmp_path):
    # A store of solved 50 x 50 maps: the tiny model tends to echo them. Whatever it
    # answers, a copy or a counting list falls back with the reason, never source llm.
    from illm_planner.cli import main
    store = tmp_path / "store.json"
    assert main(["train", "--maps", "3", "--size", "50", "--teacher", "coarse", "--store", str(store),
                 "--theta-length", "10", "--theta-time", "10", "--theta-memory", "10"]) == 0
    refused = 0
    with LlamaServer(8192) as server:
        cfg = config(server.url, llm_timeout=180.0, store_path=str(store), llm_max_tokens=384)
        with IllmPlanner(cfg) as planner:
            examples = planner.store.load()
            for seed in range(3):
                p = make_problem("lines", 50, 20 + seed)
                res = planner.plan(p.to_grid(), p.start, p.goal)
                if res.source == "llm":
                    q = prompt_view(p.to_grid(), 500, 300).query(p.start, p.goal)
                    pts = [tuple(pt) for pt in res.llm.points]
                    assert untrusted_reason(pts, q, examples) is None, res.llm.reply
                else:
                    assert res.fallback
                    refused += "copied" in res.fallback or "not a route" in res.fallback
                print(f"seed {seed}: {res.source}, {res.fallback}, reply {((res.llm and res.llm.reply) or '')[:120]}")
    print(f"{refused} of 3 answers refused by the trust check")


def test_tokenizer_calls_per_plan(full_store):
    # A throughput guess this slow CPU can meet: the prompts are fitted small, answered, and
    # each plan after the first counts only its query.
    counts = []
    with LlamaServer(8192) as server:
        cfg = config(server.url, llm_timeout=120.0, store_path=str(full_store), llm_prompt_throughput=20.0)
        with IllmPlanner(cfg) as planner:
            for seed in range(2):
                p = make_problem("lines", 450, 30 + seed)
                before = len(TOKENIZE.findall(server_log(server)))
                res = planner.plan(p.to_grid(), p.start, p.goal)
                # the access log line is written when the answer is sent: wait for it
                time.sleep(0.5)
                counts.append(len(TOKENIZE.findall(server_log(server))) - before)
                print(f"seed {seed}: {counts[-1]} tokenizer call(s), {res.source}, "
                      f"examples {res.llm.examples_used if res.llm else None}, {res.fallback}")
        assert "abandoned" not in (res.fallback or "") and "deadline" not in (res.fallback or ""), res.fallback
    assert counts == [2, 1], counts
