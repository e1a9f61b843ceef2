"""Figures against a real llama-cpp-python server (SmolLM2-135M); not a test.

    .venv/bin/python test/real_llm/measure_llm.py parse --prompts 20
    .venv/bin/python test/real_llm/measure_llm.py cancel

``parse``: the planner's own prompts (waypoint_source llm, no examples) on
N = 50 ``lines`` maps, once with ``llm_response_format auto`` (the schema
goes as llama-cpp-python's json_object form) and once with ``none`` (free
text); prints how many replies held a waypoint list the parser accepted
and how many gave usable waypoints (``source llm``).

``cancel``: a call cut at a 2 s deadline while the server generates a long
answer, then a short call; once streamed (the client's way), once
unstreamed (a plain POST with a 2 s read timeout), each on a fresh server.
"""

import argparse
import json
import pathlib
import sys
import time

import requests

HERE = pathlib.Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

from llama_server import MODEL_ALIAS, LlamaServer  # noqa: E402

from illm_planner.config import PlannerConfig  # noqa: E402
from illm_planner.evaluation.generate import make_problem  # noqa: E402
from illm_planner.guidance.errors import LLMError  # noqa: E402
from illm_planner.guidance.llm_client import LLMClient, LLMConfig  # noqa: E402
from illm_planner.planner import IllmPlanner  # noqa: E402

LONG = {"type": "object", "properties": {"numbers": {"type": "array", "items": {"type": "integer"},
                                                      "minItems": 40}}, "required": ["numbers"]}


def parse_rate(args) -> None:
    with LlamaServer(2048) as server:
        for mode in ("auto", "none"):
            cfg = PlannerConfig(waypoint_source="llm", llm_base_url=server.url, llm_model=MODEL_ALIAS,
                                llm_timeout=args.timeout, llm_max_tokens=args.max_tokens, llm_context_tokens=2048,
                                llm_response_format=mode, learning=False)
            parsed = usable = 0
            t0 = time.monotonic()
            with IllmPlanner(cfg) as planner:
                for seed in range(args.prompts):
                    p = make_problem("lines", args.size, seed)
                    res = planner.plan(p.to_grid(), p.start, p.goal)
                    call = res.as_dict()["llm"] or {}
                    ok = bool(call.get("points"))
                    parsed += ok
                    usable += res.source == "llm"
                    print(json.dumps({"mode": mode, "seed": seed, "format": call.get("response_format"),
                                      "parsed": ok, "source": res.source, "finish": call.get("finish_reason"),
                                      "fallback": res.fallback, "reply": (call.get("reply") or "")[:160],
                                      "llm_ms": res.llm_ms}), flush=True)
            print(f"SUMMARY mode={mode}: {parsed}/{args.prompts} replies parsed, {usable}/{args.prompts} "
                  f"usable (source llm), {time.monotonic() - t0:.0f} s", flush=True)


def cancel(args) -> None:
    msg = [{"role": "user", "content": "List 40 numbers."}]
    small = [{"role": "user", "content": "Say OK."}]
    for streamed in (True, False):
        with LlamaServer(2048) as server:
            cfg = LLMConfig(server.url, MODEL_ALIAS, max_tokens=400, response_format="json_object_schema",
                            total_timeout=600)
            with LLMClient(cfg) as client:
                client.complete(small, max_tokens=4)  # warm up
                base = client.complete(small, max_tokens=4).latency_s
                t0 = time.monotonic()
                if streamed:
                    try:
                        client.complete(msg, schema=LONG, timeout=2.0)
                    except LLMError:
                        pass
                else:
                    body = {"model": MODEL_ALIAS, "messages": msg, "max_tokens": 400, "stream": False,
                            "response_format": {"type": "json_object", "schema": LONG}}
                    try:
                        requests.post(server.url + "/chat/completions", json=body, timeout=(3, 2.0))
                    except requests.exceptions.ReadTimeout:
                        pass
                cut = time.monotonic() - t0
                nxt = client.complete(small, max_tokens=4, timeout=600).latency_s
            print(f"SUMMARY {'streamed' if streamed else 'unstreamed'}: idle short call {base:.2f} s; "
                  f"long call cut after {cut:.2f} s; the next short call took {nxt:.2f} s", flush=True)


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("parse")
    p.add_argument("--prompts", type=int, default=20)
    p.add_argument("--size", type=int, default=50)
    p.add_argument("--max-tokens", type=int, default=96)
    p.add_argument("--timeout", type=float, default=120.0)
    sub.add_parser("cancel")
    args = ap.parse_args()
    (parse_rate if args.what == "parse" else cancel)(args)


if __name__ == "__main__":
    main()
