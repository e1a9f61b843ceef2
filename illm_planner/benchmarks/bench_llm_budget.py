"""The LLM step against a real server: does a full few-shot store still fit, and is the answer used?

Builds a full store (``--store-size`` episodes of N=``--store-n`` maps, their
paths from the coarse source, as the learning step would store them), then
plans ``--maps`` problems per size with ``waypoint_source llm`` and prints,
per plan: source, fallback, examples used, prompt tokens (server usage or
the planner's count), the answer budget, finish reason, the structured-output
form, the LLM's round trip, the time budget (the server's prompt throughput
estimate, measured or the starting guess, the tokens it allows, the
expected reading time), the plan's wall time and the tokenizer requests it
sent. ``--timeouts 10,30,120`` repeats the whole run per ``llm_timeout``
(the throughput learnt carries over, as it would in one process); ``--fresh``
forgets it between timeouts. Then, with ``--cache-check``, the same plan
twice in a row (the second one after the server's prefix cache saw the
static template and examples): first and second latency and their ratio.

Needs a running OpenAI-compatible server; only 127.0.0.1 in this repository's
measurements::

    .venv/bin/python -m illm_planner.benchmarks.bench_llm_budget --url http://127.0.0.1:18765/v1 --model smollm2 \\
        --context 8192 --sizes 450,1000 --maps 3
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from illm_planner.config import PlannerConfig
from illm_planner.evaluation.generate import make_problem
from illm_planner.guidance.barriers import prompt_view
from illm_planner.guidance.coarse import coarse_waypoints
from illm_planner.guidance.llm_client import LLMClient
from illm_planner.planner import IllmPlanner

_TOKENIZE_REQUESTS = [0]


def _count_tokenize_requests():
    """Count every tokenize request the client sends (the figure issue 19 item 4 asks for)."""
    original = LLMClient._tokenize_once

    def counted(self, *args, **kwargs):
        _TOKENIZE_REQUESTS[0] += 1
        return original(self, *args, **kwargs)

    LLMClient._tokenize_once = counted


def full_store(count: int, n: int, extent: int = 500, segments: int = 300) -> list:
    out = []
    for seed in range(count):
        p = make_problem("lines", n, 1000 + seed)
        grid = p.to_grid()
        view = prompt_view(grid, extent, segments)
        q = view.query(p.start, p.goal)
        path = [q["start"]]
        for x, y in coarse_waypoints(grid, tuple(p.start), tuple(p.goal), factor=4):
            cell = list(view.to_prompt(x, y))
            if cell != path[-1]:
                path.append(cell)
        if q["goal"] != path[-1]:
            path.append(q["goal"])
        out.append(dict(q, path=path, source="llm"))
    return out


class _Store:
    """A read-only store holding given episodes (the planner only calls load())."""

    def __init__(self, episodes):
        self._episodes = episodes

    def load(self):
        return [dict(e) for e in self._episodes]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--url", required=True)
    ap.add_argument("--model", default="default")
    ap.add_argument("--context", type=int, default=8192)
    ap.add_argument("--max-tokens", type=int, default=1024)
    ap.add_argument("--sizes", default="450,1000")
    ap.add_argument("--maps", type=int, default=3)
    ap.add_argument("--store-size", type=int, default=10)
    ap.add_argument("--store-n", type=int, default=450)
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument("--timeouts", default=None, help="comma-separated llm_timeout values, one run each")
    ap.add_argument("--prompt-throughput", type=float, default=None, help="llm_prompt_throughput (starting guess)")
    ap.add_argument("--fresh", action="store_true", help="forget the measured throughput between timeouts")
    ap.add_argument("--no-wait", action="store_true",
                    help="plan at once even while the server may still read an abandoned prompt (the planner "
                         "then falls back); by default each plan waits for that to pass")
    ap.add_argument("--response-format", default="auto")
    ap.add_argument("--cache-check", action="store_true")
    ap.add_argument("--json", action="store_true", help="one JSON line per plan")
    args = ap.parse_args(argv)
    store = _Store(full_store(args.store_size, args.store_n))
    _count_tokenize_requests()
    timeouts = [float(t) for t in args.timeouts.split(",")] if args.timeouts else [args.timeout]
    rows = []
    for timeout in timeouts:
        if args.fresh:
            LLMClient.forget_servers()
        extra = {} if args.prompt_throughput is None else {"llm_prompt_throughput": args.prompt_throughput}
        cfg = PlannerConfig(waypoint_source="llm", llm_base_url=args.url, llm_model=args.model,
                            llm_context_tokens=args.context, llm_max_tokens=args.max_tokens,
                            llm_timeout=timeout, llm_response_format=args.response_format, **extra)
        planner = IllmPlanner(cfg, store=store)
        print(f"store: {args.store_size} episodes of N={args.store_n}; context {args.context}, "
              f"max_tokens {args.max_tokens}, model {args.model}, llm_timeout {timeout:g} s", flush=True)
        got = _plans(args, planner, timeout)
        planner.close()
        print(f"llm_timeout {timeout:g} s: source llm in {sum(r['source'] == 'llm' for r in got)}/{len(got)} "
              f"plans, plan times {', '.join(str(r['plan_s']) for r in got)} s, tokenizer requests "
              f"{', '.join(str(r['tokenize_requests']) for r in got)}", flush=True)
        rows += got
    used = sum(r["source"] == "llm" for r in rows)
    print(f"source llm in {used}/{len(rows)} plans", flush=True)
    if args.cache_check:
        # A different query on the same map size: the prompt shares the static template and the
        # examples (same order), only the query at the end differs.
        planner = IllmPlanner(cfg, store=store)
        n = int(args.sizes.split(",")[0])
        lat = []
        for seed in (50, 51, 52):
            p = make_problem("lines", n, seed)
            t0 = time.monotonic()
            planner.plan(p.to_grid(), tuple(p.start), tuple(p.goal))
            lat.append(time.monotonic() - t0)
        print(f"prefix cache: N={n} three different queries in a row, plan latency "
              + ", ".join(f"{t:.2f} s" for t in lat)
              + f"; second / first = {lat[1] / lat[0]:.2f}, third / first = {lat[2] / lat[0]:.2f}",
              flush=True)
        planner.close()
    return 0


def _wait_while_busy(args, limit: float = 900.0) -> float:
    """Sleep while the client takes the server to be busy with an abandoned prompt; seconds waited."""
    from illm_planner.guidance.llm_client import LLMConfig
    client = LLMClient(LLMConfig(args.url, args.model))
    t0 = time.monotonic()
    while client.busy_reason() and time.monotonic() - t0 < limit:
        time.sleep(1.0)
    return time.monotonic() - t0


def _plans(args, planner, timeout) -> list:
    rows = []
    for n in [int(s) for s in args.sizes.split(",")]:
        for seed in range(args.maps):
            p = make_problem("lines", n, seed)
            grid = p.to_grid()
            waited = 0.0 if args.no_wait else _wait_while_busy(args)
            before = _TOKENIZE_REQUESTS[0]
            t0 = time.monotonic()
            res = planner.plan(grid, tuple(p.start), tuple(p.goal))
            wall = time.monotonic() - t0
            llm = res.as_dict()["llm"] or {}
            row = {"timeout": timeout, "n": n, "seed": seed, "source": res.source, "fallback": res.fallback,
                   "examples_used": llm.get("examples_used"), "prompt_tokens": llm.get("prompt_tokens"),
                   "prompt_tokens_counted": llm.get("prompt_tokens_counted"),
                   "counter": llm.get("token_counter"), "max_tokens": llm.get("max_tokens"),
                   "completion_tokens": llm.get("completion_tokens"), "finish_reason": llm.get("finish_reason"),
                   "format": llm.get("response_format"), "segments": llm.get("query_segments"),
                   "dropped_segments": llm.get("dropped_segments"), "scale": llm.get("scale"),
                   "retries": llm.get("context_retries"), "llm_s": None if res.llm_ms is None
                   else round(res.llm_ms / 1e3, 2), "waypoints_valid": len(res.waypoints_valid),
                   "throughput": llm.get("prompt_throughput"), "measured": llm.get("throughput_measured"),
                   "time_budget_tokens": llm.get("time_budget_tokens"),
                   "expected_prompt_s": llm.get("expected_prompt_s"), "plan_s": round(wall, 2),
                   "answer_throughput": llm.get("answer_throughput"), "answer_points": llm.get("answer_points"),
                   "tokenize_requests": _TOKENIZE_REQUESTS[0] - before, "waited_busy_s": round(waited, 1),
                   "reply": (llm.get("reply") or "")[:160]}
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
            else:
                rate = row["throughput"]
                print(f"timeout {timeout:g} s, N={n} seed {seed}: "
                      + (f"(waited {waited:.0f} s for the server to finish an abandoned prompt) " if waited else "")
                      + f"source {row['source']}, plan {row['plan_s']} s, "
                      f"examples {row['examples_used']}/{args.store_size}, prompt {row['prompt_tokens']} tokens "
                      f"(counted {row['prompt_tokens_counted']} by {row['counter']}, "
                      f"{row['tokenize_requests']} tokenize request(s)), scale {row['scale']}, throughput "
                      f"{'-' if rate is None else f'{rate:.0f}'} tokens/s "
                      f"({'measured' if row['measured'] else 'guess'}), time budget "
                      f"{row['time_budget_tokens']} tokens, expected {row['expected_prompt_s']} s, "
                      f"answer {row['answer_points']} points at {row['answer_throughput']} tokens/s, "
                      f"max_tokens {row['max_tokens']}, finish {row['finish_reason']}, llm {row['llm_s']} s, "
                      f"{row['waypoints_valid']} usable waypoint(s)"
                      + (f", fallback: {row['fallback']}" if row["fallback"] else ""), flush=True)
    return rows


if __name__ == "__main__":
    sys.exit(main())
