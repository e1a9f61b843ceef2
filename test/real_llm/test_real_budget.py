"""The time budget, abandoned prompts, trust and tokenizer calls against a real server (issue 19 item 7).

Marked ``real_llm`` (``make test-llm``). SmolLM2-135M on a shared 2-core
CPU reads a few thousand prompt tokens in tens of seconds to minutes: the
tests below are built around that slowness, not despite it. Each starts its
own server where what it checks depends on the server being idle.
"""

import re
import time

import pytest
from llama_server import MODEL_ALIAS, LlamaServer, LogWatch

from illm_planner.config import PlannerConfig
from illm_planner.evaluation.generate import make_problem
from illm_planner.guidance.barriers import prompt_view
from illm_planner.guidance.llm_client import LLMClient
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


def test_short_timeouts_send_nothing_the_server_cannot_finish_and_the_next_plan_starts_at_once(full_store):
    # The N=450 query with the full store on this slow CPU: a 4 s plan could not have the
    # server read even the smallest prompt. Before, the prompt went anyway, was abandoned at
    # the deadline (the plan came back 0.6-0.8 s after it) and the next plan sent nothing
    # ("still reading"). Now nothing unfinishable is sent, and every next plan starts at once.
    LLMClient.forget_servers()
    problem = make_problem("lines", 450, 3)
    grid = problem.to_grid()
    with LlamaServer(8192) as server, LogWatch(server) as watch:
        def plan(timeout, p=problem, g=grid):
            cfg = config(server.url, llm_timeout=timeout, llm_prompt_throughput=50.0, store_path=str(full_store))
            with IllmPlanner(cfg) as planner:
                t0 = time.monotonic()
                res = planner.plan(g, p.start, p.goal)
                took = time.monotonic() - t0
            time.sleep(0.3)  # the access log line of the last answer
            return res, took, watch.work_after(t0)

        unmeasured, took, work = plan(4.0)
        assert "not measured yet" in unmeasured.fallback and took < 4.0, (took, unmeasured.fallback)
        assert not any("chat/completions" in line for _, line in work), work
        measured, took, work = plan(60.0)     # probes the server, then asks it
        assert work and work[0][0] < 1.0, f"the plan's first request reached the server after {work[:2]}"
        call = measured.as_dict()["llm"]
        assert call["throughput_measured"] and call["reply"] is not None, measured.fallback
        assert call["prompt_tokens_counted"] <= call["time_budget_tokens"] and took < 60.0
        print(f"60 s plan: {took:.1f} s, throughput {call['prompt_throughput']:.0f} tokens/s, answer "
              f"{call['answer_throughput']} tokens/s, budget {call['time_budget_tokens']}, prompt "
              f"{call['prompt_tokens_counted']} tokens ({call['examples_used']} examples, scale {call['scale']}), "
              f"expected {call['expected_prompt_s']} s, source {measured.source}, {measured.fallback}")
        short, took, work = plan(4.0)          # measured now: the smallest prompt does not fit 4 s
        assert short.source == "coarse" and "not sent" in short.fallback and took < 4.0, (took, short.fallback)
        assert not any("chat/completions" in line for _, line in work), work
        small = make_problem("lines", 50, 1)
        after, took, work = plan(60.0, small, small.to_grid())
        assert work and work[0][0] < 1.0, f"the next plan's first request reached the server after {work[:2]}"
        assert after.llm.reply is not None, after.fallback
        print(f"4 s plan: {short.fallback}; the next plan's first request {work[0][0]:.2f} s after it began")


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
        cfg = config(server.url, llm_timeout=60.0, store_path=str(full_store), llm_prompt_throughput=20.0)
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
    # The first plan also counts the probe that measures the new server (once per server).
    assert counts == [3, 1], counts
