"""The llm waypoint source: token budget, trusted answers, what it reports (loopback server only)."""

import json

import pytest
from llm_server import LLMServer, Reply, chat_reply

from illm_planner.evaluation.generate import make_problem
from illm_planner.guidance.barriers import prompt_view
from illm_planner.guidance.errors import LLMError
from illm_planner.guidance.llm_client import LLMClient, LLMConfig
from illm_planner.guidance.llm_source import REPLY_CAP, LLMSource
from illm_planner.guidance.prompt import MAX_ANSWER_POINTS, estimate_tokens


def lines_problem(n, seed=1):
    p = make_problem("lines", n, seed)
    return p.to_grid(), tuple(p.start), tuple(p.goal)


def store_examples(count, n=450):
    """``count`` stored episodes as the learning step writes them (prompt space of N x N maps)."""
    out = []
    for seed in range(count):
        grid, start, goal = lines_problem(n, 100 + seed)
        q = prompt_view(grid, 500, 300).query(start, goal)
        mid = [(q["start"][0] + q["goal"][0]) // 2, (q["start"][1] + q["goal"][1]) // 2]
        out.append(dict(q, path=[q["start"], mid, q["goal"]], source="llm", tag=seed))
    return out


def source(server, context=8192, max_tokens=1024, **kw):
    client = LLMClient(LLMConfig(server.url, "m", response_format="none", retries=0))
    return LLMSource(client, context_tokens=context, max_tokens=max_tokens, **kw)


def answer_between(start, goal, n_points=5, scale=1):
    pts = [[int(start[0] + (goal[0] - start[0]) * i / (n_points - 1)) // scale,
            int(start[1] + (goal[1] - start[1]) * i / (n_points - 1)) // scale] for i in range(n_points)]
    return json.dumps({"waypoints": pts})


def sent(server, i=-1):
    body = server.requests[i].json
    return body, body["messages"][-1]["content"]


# -- token budget ----------------------------------------------------------------

@pytest.mark.parametrize("n, context", [(450, 8192), (1000, 8192), (450, 2048), (1000, 2048)])
def test_full_store_fits_the_context(n, context):
    # Before: the whole store went into the prompt (about 40,000 tokens at N=450)
    # and max_tokens 1024 was sent whatever the prompt left.
    grid, start, goal = lines_problem(n)
    examples = store_examples(10)
    with LLMServer([chat_reply(answer_between(start, goal, scale=-(-n // 500)))]) as server:
        got = source(server, context=context).waypoints(grid, start, goal, examples)
        body, text = sent(server)
    counted = estimate_tokens(text)
    assert counted + body["max_tokens"] <= context
    assert body["max_tokens"] <= 1024 and body["max_tokens"] >= 256
    call = got.call
    assert call.examples_available == 10 and 0 <= call.examples_used < 10
    assert text.count("Output:\nGenerated Path:") == call.examples_used
    assert call.max_tokens == body["max_tokens"] and call.context_tokens == context
    assert call.prompt_tokens == 12  # the server's usage wins over the count
    assert call.prompt_tokens_counted >= counted and call.token_counter == "estimate"


def test_an_example_too_big_is_shown_with_its_longest_walls():
    # N=450 query and N=450 examples at 8192: a whole example does not fit next to the query.
    grid, start, goal = lines_problem(450)
    examples = store_examples(10)
    with LLMServer([chat_reply(answer_between(start, goal))]) as server:
        got = source(server, context=8192).waypoints(grid, start, goal, examples)
        _, text = sent(server)
    assert got.call.examples_used == 1
    shown = text.split("Example 1\n", 1)[1].split("Now plan", 1)[0]
    newest = examples[-1]
    listed = shown.count("], [") + 1
    assert f"start: [{newest['start'][0]}, {newest['start'][1]}]" in shown
    assert listed < len(newest["horizontal"]) + len(newest["vertical"])
    longest = max(newest["horizontal"], key=lambda r: r[2] - r[1])
    assert json.dumps(longest) in shown


def test_more_context_holds_more_examples():
    grid, start, goal = lines_problem(150)
    examples = store_examples(10, n=150)
    used = {}
    for context in (2048, 8192, 32768):
        with LLMServer([chat_reply(answer_between(start, goal))]) as server:
            used[context] = source(server, context=context).waypoints(grid, start, goal, examples).call.examples_used
    assert used[2048] < used[8192] <= used[32768] == 10


def test_examples_newest_first_shown_in_store_order():
    grid, start, goal = lines_problem(150)
    examples = store_examples(6, n=150)
    with LLMServer([chat_reply(answer_between(start, goal))]) as server:
        got = source(server, context=4096).waypoints(grid, start, goal, examples)
        _, text = sent(server)
    k = got.call.examples_used
    assert 1 <= k < 6
    shown = [ex for ex in examples if f"start: [{ex['start'][0]}, {ex['start'][1]}]" in text]
    assert shown == examples[-k:]  # the newest k, oldest of them first
    # The static template first, the query last: a prefix cache keeps everything before it.
    assert text.startswith("# Role") and text.rstrip().endswith("Generated Path:")


def test_query_too_big_drops_segments_and_says_so():
    grid, start, goal = lines_problem(450)
    with LLMServer([chat_reply(answer_between(start, goal))]) as server:
        got = source(server, context=1536, max_tokens=256).waypoints(grid, start, goal)
        body, text = sent(server)
    assert got.call.dropped_segments > 0 and "not listed" in text
    assert estimate_tokens(text) + body["max_tokens"] <= 1536


def test_examples_are_shown_at_the_query_map_size():
    # Examples from 450 x 450 maps for a 50 x 50 query made the model answer off the map.
    grid, start, goal = lines_problem(50)
    with LLMServer([chat_reply(answer_between(start, goal))]) as server:
        source(server).waypoints(grid, start, goal, store_examples(2, n=450))
        _, text = sent(server)
    assert text.count("map_size: [50, 50]") == 3 and "map_size: [450" not in text


def test_context_length_error_retries_with_fewer_examples_then_none():
    grid, start, goal = lines_problem(150)
    examples = store_examples(4, n=50)
    overflow = {"error": {"message": "This model's maximum context length is 2048 tokens. However, you "
                          "requested 6096 tokens (6032 in the messages, 64 in the completion).",
                          "type": "invalid_request_error"}}
    with LLMServer([Reply(400, overflow), Reply(400, overflow),
                    chat_reply(answer_between(start, goal))]) as server:
        got = source(server, context=8192).waypoints(grid, start, goal, examples)
        counts = [r.json["messages"][-1]["content"].count("Output:") for r in server.requests]
        contexts = [estimate_tokens(r.json["messages"][-1]["content"]) + r.json["max_tokens"]
                    for r in server.requests]
    assert len(counts) == 3 and counts[0] == 4 and 0 < counts[1] < 4 and counts[2] == 0
    assert contexts[1] <= 2048 and contexts[2] <= 2048  # refitted to the n_ctx the server stated
    assert got.call.context_retries == 2 and got.call.examples_used == 0


def test_context_length_error_every_time_falls_back_with_the_reason():
    grid, start, goal = lines_problem(50)
    overflow = {"error": {"message": "This model's maximum context length is 2048 tokens."}}
    with LLMServer([Reply(400, overflow)] * 3) as server:
        with pytest.raises(LLMError, match="maximum context length") as info:
            source(server).waypoints(grid, start, goal, store_examples(2, n=50))
        assert len(server.requests) == 3
    assert info.value.call.context_retries == 2


# -- trust only a real answer ------------------------------------------------------

def test_schema_goes_with_the_request():
    grid, start, goal = lines_problem(50)
    with LLMServer([chat_reply(answer_between(start, goal))]) as server:
        client = LLMClient(LLMConfig(server.url, "m", response_format="json_object_schema"))
        got = LLMSource(client).waypoints(grid, start, goal)
        body, _ = sent(server)
    schema = body["response_format"]["schema"]
    assert schema["properties"]["waypoints"]["maxItems"] == MAX_ANSWER_POINTS
    assert schema["properties"]["waypoints"]["items"]["items"]["maximum"] == 49
    assert got.report.valid and got.call.response_format == "json_object_schema"


def test_reply_cut_off_at_length_is_not_trusted():
    # Before: the complete pairs before the cut came back as source llm.
    grid, start, goal = lines_problem(50)
    text = '{"waypoints": [[%d, %d], [20, 20], [30, 31], [' % start
    with LLMServer([chat_reply(text, finish_reason="length")]) as server:
        with pytest.raises(LLMError, match="cut off") as info:
            source(server).waypoints(grid, start, goal)
    call = info.value.call
    assert call.finish_reason == "length" and call.reply == text
    assert (20, 20) in call.points or len(call.points) >= 2


def test_a_copied_example_path_is_not_an_answer():
    grid, start, goal = lines_problem(50)
    ex = store_examples(1, n=50)[0]
    copy = json.dumps({"waypoints": ex["path"]})
    with LLMServer([chat_reply(copy)]) as server:
        with pytest.raises(LLMError, match="copied from the prompt.*few-shot example 1"):
            source(server).waypoints(grid, start, goal, [ex])


def test_a_list_of_barriers_is_not_an_answer():
    grid, start, goal = lines_problem(50)
    q = prompt_view(grid, 500, 300).query(start, goal)
    rows = q["horizontal"] or q["vertical"]
    text = "Generated Path: " + json.dumps(rows)  # triples: no pair among them
    with LLMServer([chat_reply(text)]) as server:
        with pytest.raises(LLMError, match="no waypoint list"):
            source(server).waypoints(grid, start, goal)
    pairs = [[r[0], r[1]] for r in rows]
    if len(pairs) >= 2:
        with LLMServer([chat_reply(json.dumps({"waypoints": pairs}))]) as server:
            with pytest.raises(LLMError, match="barriers of the query"):
                source(server).waypoints(grid, start, goal)


def test_reasoning_never_gives_the_waypoints():
    grid, start, goal = lines_problem(50)
    body = chat_reply("I cannot plan this.")
    body["choices"][0]["message"]["reasoning_content"] = answer_between(start, goal)
    with LLMServer([Reply(body=body)]) as server:
        with pytest.raises(LLMError, match="no waypoint list") as info:
            source(server).waypoints(grid, start, goal)
    assert info.value.call.reply == "I cannot plan this."


def test_long_reply_is_capped_in_the_report():
    grid, start, goal = lines_problem(50)
    text = "x" * (3 * REPLY_CAP) + " " + answer_between(start, goal)
    with LLMServer([chat_reply(text)]) as server:
        got = source(server).waypoints(grid, start, goal)
    assert len(got.call.reply) == REPLY_CAP and got.report.valid
