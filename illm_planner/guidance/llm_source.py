"""The waypoint source ``llm``: the paper's method.

Ask an OpenAI-compatible chat-completions server with the iLLM-A* prompt
(barriers, few-shot examples from the store), then parse, clean and map its
answer back to the map (:class:`LLMSource`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Optional, Sequence, Tuple

from ..core.checks import is_int
from ..core.errors import InputError, OutOfBoundsError
from ..core.grid import Grid
from .barriers import prompt_view
from .errors import LLMError
from .llm_client import ContextLengthError, LLMClient
from .llm_http import ServerBusyError
from .llm_memory import DEFAULT_ANSWER_THROUGHPUT, KNEE_TOKENS, Pace
from .prompt import (
    EXAMPLES_HEADER,
    MAX_ANSWER_POINTS,
    MIN_POINTS,
    SYSTEM_TEMPLATE,
    TASK_INSTRUCTIONS,
    answer_schema,
    build_messages,
    build_prompt,
    estimate_tokens,
    render_example,
    rescale_example,
)
from .source import Guidance, SourceJob, WaypointSource
from .waypoints import (
    NOT_A_ROUTE,
    WaypointReport,
    clean_waypoints,
    parse_reply,
    select_waypoints,
    untrusted_reason,
)

__all__ = ["LLMWaypointSource", "LLMSource", "LLMWaypoints", "LLMCall", "REPLY_CAP", "answer_points",
           "answer_tokens"]

Cell = Tuple[int, int]

log = logging.getLogger(__name__)


#: Characters of the LLM's reply kept for display (PlanResult, CLI JSON, /diagnostics).
REPLY_CAP = 2000
#: Fewest tokens the answer is given room for: the schema's 32 points at
#: three-digit coordinates take about 300 digit-split tokens.
MIN_ANSWER_TOKENS = 384
#: Tokens of the chat template around a message (role markers, BOS) and slack
#: for counting the prompt's pieces one by one.
TEMPLATE_TOKENS = 32
#: Fewest segments a query keeps before its map is pooled further instead.
MIN_QUERY_SEGMENTS = 16
#: Counts scaled from the estimate by a tokenizer's ratio are raised by this
#: much: the ratio of one text is not exactly that of another.
COUNT_MARGIN = 1.03
#: Share of the step's time left, after the answer's expected writing time,
#: that reading the prompt may be expected to take: slack for a server that
#: is slower now than when it was measured (other work on its cores).
PROCESSING_SHARE = 0.75
#: A prompt whose expected reading and shortest answer take more than this
#: share of the time left is not sent (it would be abandoned unread).
SEND_SHARE = 0.9
#: An unmeasured server is probed (:func:`~illm_planner.guidance.llm_memory.calibrate`)
#: only when the step has this many times the probe's reading time at the
#: starting guess left, or PROBE_MIN_S: the probe took 6.1 s on one loaded
#: CPU thread, 2.5 s more as a cold server's first request.
PROBE_SHARE_FACTOR = 4.0
PROBE_MIN_S = 10.0
CALIBRATION_TOKENS = 300
#: Seconds an answer costs besides its tokens (the grammar, the request).
ANSWER_FIXED_S = 0.3
#: Share of ``llm_timeout`` one tokenizer request may wait (at least
#: TOKENIZER_MIN_S): a tokenizer that takes longer means a busy server.
TOKENIZER_SHARE = 0.25
TOKENIZER_MIN_S = 2.0
#: Longest side of the coarsest query map the time budget pools to (the
#: context budget may pool to 16 cells).
TIME_MIN_EXTENT = 64


def answer_points(selection: str, select_count: int) -> int:
    """Most points the answer is asked for: what the selection can use, at least the prompt's minimum.

    The selection keeps ``select_count`` waypoints (the paper: the nearest
    the start), so beyond them, the start and the goal, more points only
    cost answer time; ``all`` uses every point.
    """
    if selection == "all":
        return MAX_ANSWER_POINTS
    return min(MAX_ANSWER_POINTS, max(MIN_POINTS, int(select_count) + 3))


def answer_tokens(points: int, extent: int) -> int:
    """Tokens an answer of ``points`` points on an ``extent``-cell prompt map may take.

    Every digit a token (:func:`estimate_tokens`), and a quarter more for
    the spaces a grammar lets the model put between them.
    """
    m = max(1, int(extent) - 1)
    text = '{"waypoints": [' + ", ".join(f"[{m}, {m}]" for _ in range(max(1, int(points)))) + "]}"
    return int(math.ceil(1.25 * estimate_tokens(text))) + 4


@dataclass(frozen=True)
class LLMCall:
    """What one LLM step sent and received; kept after a fallback too.

    Attributes
    ----------
    reply : str or None
        The assistant's answer as received (reasoning removed), capped at
        :data:`REPLY_CAP` characters; None when no answer came.
    finish_reason : str or None
    prompt_tokens : int or None
        The server's ``usage`` count when it sent one, else the budget's count.
    prompt_tokens_counted : int
        The budget's count of the prompt sent (server tokenizer or estimate).
    token_counter : str
        ``"server"`` (the server's tokenizer) or ``"estimate"`` (:func:`estimate_tokens`).
    completion_tokens : int or None
    examples_used, examples_available : int
        Few-shot examples in the prompt, and in the store.
    max_tokens : int
        The answer budget sent: what the context leaves, at most ``llm_max_tokens``.
    context_tokens : int
        The context size the prompt was fitted to.
    query_segments, dropped_segments, scale : int
        Barrier segments in the query, segments left out, fine cells per prompt cell.
    context_retries : int
        Requests repeated after the server answered a context-length error.
    response_format : str or None
        The structured-output form the request used.
    points : list of (int, int)
        The LLM's parsed points mapped to map cells (before cleaning).
    dropped : dict of str to int
        The LLM's points dropped by reason (and ``snapped``), when cleaned.
    latency_s : float or None
    prompt_throughput : float or None
        Prompt tokens per second the time budget assumed of the server.
    throughput_measured : bool
        Whether that was measured on this server (else the starting guess,
        ``llm_prompt_throughput``).
    time_budget_tokens : int or None
        Prompt tokens the server reads in its share of ``llm_timeout``
        (:data:`PROCESSING_SHARE`); the prompt was fitted to it.
    expected_prompt_s : float or None
        Seconds the prompt was expected to take to read at that throughput.
    answer_throughput : float or None
        Answer tokens per second assumed of the server (measured, or
        :data:`~illm_planner.guidance.llm_memory.DEFAULT_ANSWER_THROUGHPUT`).
    answer_points : int
        Most points the answer's schema allowed (fitted to the time left).
    """

    reply: Optional[str] = None
    finish_reason: Optional[str] = None
    prompt_tokens: Optional[int] = None
    prompt_tokens_counted: int = 0
    token_counter: str = "estimate"
    completion_tokens: Optional[int] = None
    examples_used: int = 0
    examples_available: int = 0
    max_tokens: int = 0
    context_tokens: int = 0
    query_segments: int = 0
    dropped_segments: int = 0
    scale: int = 1
    context_retries: int = 0
    response_format: Optional[str] = None
    points: list = field(default_factory=list)
    dropped: dict = field(default_factory=dict)
    latency_s: Optional[float] = None
    prompt_throughput: Optional[float] = None
    throughput_measured: bool = False
    time_budget_tokens: Optional[int] = None
    expected_prompt_s: Optional[float] = None
    answer_throughput: Optional[float] = None
    answer_points: int = 0

    def as_dict(self) -> dict:
        """Plain JSON-able values, for the CLI and the evaluation."""
        d = dataclasses.asdict(self)
        d["points"] = [list(map(int, p)) for p in self.points]
        return d


@dataclass(frozen=True)
class LLMWaypoints:
    """What the LLM source produced for one query.

    Attributes
    ----------
    report : WaypointReport
        Raw, valid (map cells, in order) and dropped waypoints with reasons.
    query : dict
        The prompt-space query (start, goal, size, barriers), for the store.
    prompt_path : list of [int, int]
        The LLM's path in prompt coordinates (start and goal added), for the store.
    raw_cells : list of (int, int)
        Every finite parsed point mapped to a map cell (before cleaning), for display.
    latency_s : float
    call : LLMCall
        Token counts, examples used, the reply and its finish reason.
    """

    report: WaypointReport
    query: dict
    prompt_path: list
    raw_cells: list
    latency_s: float
    call: LLMCall = field(default_factory=LLMCall, repr=False)


@dataclass(frozen=True)
class _Prompt:
    view: object
    query: dict
    shown: list          # the examples in the prompt (rescaled), in prompt order
    messages: list
    tokens: int          # counted prompt tokens, template allowance included
    context: int
    max_tokens: int
    time_tokens: Optional[int] = None   # the time budget it was fitted to
    points: int = MAX_ANSWER_POINTS     # most points the answer's schema allows


class LLMSource:
    """The ``llm`` waypoint source: fit the prompt to the context, ask, parse, check, clean.

    Parameters
    ----------
    client : LLMClient
    max_extent, max_segments : int
        Prompt scale limits (see :func:`illm_planner.guidance.barriers.prompt_view`);
        the budget may pool further and list fewer segments.
    snap_radius : int
        Cells within which a waypoint inside an obstacle is moved to free space.
    context_tokens : int, default 8192
        The server's context size: prompt and answer must fit in it.
    max_tokens : int, default 1024
        Most tokens the answer may take (``llm_max_tokens``).
    cost_aware : bool
        Also move waypoints off high-cost cells (the search weighs costs).
    answer_points : int, default :data:`MAX_ANSWER_POINTS`
        Most points asked for (:func:`answer_points`); fewer when the time
        left cannot hold the answer's tokens.

    Notes
    -----
    Fitting order: the query first (its shortest segments dropped, then its
    map pooled, until it leaves room for an answer), then as many examples
    as fit, newest first, each rescaled to the query's map size and, when
    it does not fit whole, shown with only its longest segments. Examples
    appear in store order (oldest first) after the static template, the
    query last, so a server's prefix cache reuses the shared part. Tokens
    are counted with the server's tokenizer when the client offers one
    (``count_tokens``), else estimated pessimistically.
    """

    def __init__(self, client: LLMClient, *, max_extent: int = 500, max_segments: int = 300,
                 snap_radius: int = 3, context_tokens: int = 8192, max_tokens: int = 1024,
                 cost_aware: bool = False, answer_points: int = MAX_ANSWER_POINTS):
        self.cost_aware = cost_aware
        self.answer_points = max(MIN_POINTS, int(answer_points))
        self.client = client
        self.max_extent = max_extent
        self.max_segments = max_segments
        self.snap_radius = snap_radius
        self.context_tokens = int(context_tokens)
        self.max_tokens = int(max_tokens)
        self._counter = "estimate"
        self._deadline: Optional[float] = None  # of the LLM step in progress (time.monotonic)
        self._example_ratio = 1.0               # server count / estimate of the store's text
        self._timeout: Optional[float] = None   # of the LLM step in progress
        self._rate: Optional[float] = None      # the server's prompt throughput, tokens/s ...
        self._measured = False                  # ... and whether it was measured
        self._answer_rate = DEFAULT_ANSWER_THROUGHPUT  # answer tokens/s

    # -- token budget -----------------------------------------------------------
    def _server_count(self, text: str) -> Optional[int]:
        """The server tokenizer's count of ``text`` (the client caches it), or None."""
        counter = getattr(self.client, "count_tokens", None)
        if counter is None:
            return None
        left = None if self._deadline is None else self._deadline - time.monotonic()
        if left is not None and self._timeout:
            # A tokenizer that does not answer quickly is a server still busy with
            # something else: it gets a share of the step, not all of it.
            left = min(left, max(TOKENIZER_MIN_S, TOKENIZER_SHARE * self._timeout))
        try:
            n = counter(text, timeout=left)
        except LLMError:
            return None
        return n if is_int(n) and n >= 0 else None

    def _calibrate(self, examples: Sequence[dict]) -> None:
        """Count the static template and every stored example, in one request per store version.

        What the tokenizer says of them, against :func:`estimate_tokens`, is
        the ratio every example piece is counted with afterwards (rescaled,
        cut to its longest walls): no further request. The client caches the
        count by text, so the next plan with the same store sends none.
        """
        pieces = [SYSTEM_TEMPLATE, TASK_INSTRUCTIONS, EXAMPLES_HEADER]
        for ex in examples:
            try:
                pieces.append(render_example(ex))
            except InputError:
                continue
        text = "\n\n".join(pieces)
        n = self._server_count(text)
        self._example_ratio = 1.0 if n is None else max(0.05, n / max(1, estimate_tokens(text)))

    def _count(self, text: str, ratio: float) -> int:
        """Tokens of ``text`` by the estimate scaled to the server's tokenizer, with a margin."""
        n = estimate_tokens(text)
        return n if ratio == 1.0 else int(math.ceil(n * ratio * COUNT_MARGIN))

    def _fit_query(self, grid: Grid, start: Cell, goal: Cell, budget: int, floor: Optional[int] = None,
                   min_extent: int = 16):
        """The largest query view whose prompt fits ``budget`` tokens (alone).

        Only the first, full-detail prompt is counted by the server; the
        smaller ones are estimated with the ratio it gave. The map is pooled
        down to ``min_extent`` cells at most; when nothing fits ``budget``
        but the smallest query fits ``floor``, that one is returned.
        """
        extent, segments = self.max_extent, self.max_segments
        ratio = None
        while True:
            view = prompt_view(grid, extent, segments)
            query = view.query(start, goal)
            text = build_prompt(query, [], view.dropped)
            if ratio is None:
                exact = self._server_count(text)
                self._counter = "estimate" if exact is None else "server"
                ratio = 1.0 if exact is None else max(0.05, exact / max(1, estimate_tokens(text)))
                n = estimate_tokens(text) if exact is None else exact
            else:
                n = self._count(text, ratio)
            if n <= budget:
                return view, query, n
            listed = len(view.barriers)
            if listed > MIN_QUERY_SEGMENTS:
                bare = self._count(build_prompt(dict(query, horizontal=[], vertical=[]), [],
                                                view.dropped + listed), ratio)
                per = max(1.0, (n - bare) / listed)
                keep = int((budget - bare) / per * 0.95)
                segments = max(MIN_QUERY_SEGMENTS, min(listed - 1, keep))
                continue
            if extent > min_extent and max(view.prompt_width, view.prompt_height) > min_extent:
                # Pooling merges neighbouring walls into fewer, longer segments.
                extent, segments = max(min_extent, extent // 2), self.max_segments
                continue
            if floor is not None and n <= floor:
                return view, query, n
            raise LLMError(f"the query does not fit a context of {self.context_tokens} tokens: "
                           f"{n} prompt tokens with {listed} segments on a {extent}-cell prompt map, "
                           f"budget {budget}")

    def _fit_example(self, example: dict, size, room: int):
        """``example`` rescaled to ``size``, cut to its longest segments to fit ``room``; or None."""
        try:
            ex = rescale_example(example, size)
        except InputError as exc:
            log.debug("few-shot example skipped: %s", exc)
            return None, 0
        ratio = self._example_ratio
        n = self._count(render_example(ex), ratio) + 8  # "Example k" and separators
        if n <= room:
            return ex, n
        segs = [("h", r) for r in ex["horizontal"]] + [("v", r) for r in ex["vertical"]]
        bare = self._count(render_example(dict(ex, horizontal=[], vertical=[])), ratio) + 8
        if not segs or bare >= room:
            return None, 0
        per = max(1.0, (n - bare) / len(segs))
        keep = int((room - bare) / per * 0.95)
        if keep < max(1, len(segs) // 4):
            return None, 0  # a sketch of a quarter of the walls would mislead more than help
        segs.sort(key=lambda s: -(s[1][2] - s[1][1]))
        kept = segs[:keep]
        ex = dict(ex, horizontal=[r for k, r in kept if k == "h"], vertical=[r for k, r in kept if k == "v"])
        n = self._count(render_example(ex), ratio) + 8
        return (ex, n) if n <= room else (None, 0)

    def fit(self, grid: Grid, start: Cell, goal: Cell, examples: Sequence[dict] = (),
            context: Optional[int] = None, max_examples: Optional[int] = None,
            time_tokens: Optional[int] = None) -> _Prompt:
        """Build the prompt that fits ``context`` tokens with room for the answer.

        ``time_tokens`` (the time budget: prompt tokens the server reads in
        its share of the deadline) caps the prompt too: examples go first,
        then the query's map is pooled; the smallest query is kept even
        when it is over the time budget (the caller decides whether to send it).
        Tokens are counted with at most two tokenizer requests: the store
        (template and examples, once per store version) and the query.

        Raises
        ------
        LLMError
            When even the smallest query does not fit the context.
        """
        context = self.context_tokens if context is None else int(context)
        reserve = min(self.max_tokens, max(MIN_ANSWER_TOKENS, context // 8))
        room_of_context = context - reserve - TEMPLATE_TOKENS
        budget = room_of_context if time_tokens is None else min(room_of_context, time_tokens - TEMPLATE_TOKENS)
        self._calibrate(examples)
        try:
            # The time budget pools the map less far than the context does: a
            # slow server gets a coarser map, not a meaningless one.
            view, query, n = self._fit_query(
                grid, start, goal, budget, floor=None if budget == room_of_context else room_of_context,
                min_extent=16 if budget == room_of_context else TIME_MIN_EXTENT)
        except LLMError:
            if budget == room_of_context:
                raise
            budget = room_of_context
            view, query, n = self._fit_query(grid, start, goal, budget)
        chosen = []  # (store index, example, tokens), newest first
        room = budget - n - self._count(EXAMPLES_HEADER + "\n\n", self._example_ratio) - 8
        limit = len(examples) if max_examples is None else max(0, int(max_examples))
        for i in range(len(examples) - 1, -1, -1):
            if len(chosen) >= limit or room <= 0:
                break
            ex, cost = self._fit_example(examples[i], query["size"], room)
            if ex is not None:
                chosen.append((i, ex, cost))
                room -= cost
        shown = [ex for _, ex, _ in sorted(chosen, key=lambda c: c[0])]
        messages = build_messages(query, shown, view.dropped)
        tokens = n + TEMPLATE_TOKENS
        if chosen:
            tokens += sum(cost for _, _, cost in chosen) + self._count(EXAMPLES_HEADER, self._example_ratio)
        return _Prompt(view=view, query=query, shown=shown, messages=messages, tokens=tokens,
                       context=context, max_tokens=max(1, min(self.max_tokens, context - tokens)))

    # -- the call ---------------------------------------------------------------
    def waypoints(self, grid: Grid, start: Cell, goal: Cell, examples: Sequence[dict] = (),
                  timeout: Optional[float] = None, cancel: Optional[threading.Event] = None) -> LLMWaypoints:
        """Ask the LLM for waypoints between ``start`` and ``goal``.

        On a context-length error the request is repeated once with half
        the examples (fitted to the context the server states, when it
        states one), then once without examples. ``cancel``, once set,
        ends the chat request in progress (see ``LLMClient.complete``).

        Raises
        ------
        LLMError
            The server failed, or the answer is not to be trusted (cut off,
            no points, copied from the prompt) or held no usable waypoint.
            Its ``latency_s`` is the round trip when an answer came, and its
            ``call`` an :class:`LLMCall` with what was sent and received.
        """
        examples = list(examples)
        t0 = time.monotonic()
        # Counting tokens asks the server too: it spends the step's time, not time of its own.
        self._deadline = None if timeout is None else t0 + timeout
        self._timeout = timeout
        context, limit, retries = self.context_tokens, None, 0
        throughput = getattr(self.client, "prompt_throughput", None)
        self._rate, self._measured = throughput() if throughput is not None else (None, False)
        busy_check = getattr(self.client, "busy_reason", None)
        busy = busy_check() if busy_check is not None else None
        if busy:
            # Even a tokenizer request would queue behind the abandoned prompt.
            raise ServerBusyError(busy, call=LLMCall(examples_available=len(examples), context_tokens=context,
                                                     prompt_throughput=self._rate,
                                                     throughput_measured=self._measured))
        self._measure(timeout, examples)
        while True:
            time_tokens = self._time_tokens()
            try:
                prompt = dataclasses.replace(self.fit(grid, start, goal, examples, context, limit, time_tokens),
                                             time_tokens=time_tokens)
            except LLMError as exc:
                raise LLMError(str(exc), call=LLMCall(
                    examples_available=len(examples), context_tokens=context, context_retries=retries,
                    prompt_throughput=self._rate, throughput_measured=self._measured,
                    time_budget_tokens=time_tokens)) from exc
            try:
                prompt = self._fit_answer(prompt)
            except LLMError as exc:  # not sent: the call says what would have been
                raise LLMError(str(exc), call=self._call(prompt, None, examples, retries)) from exc
            left = None if timeout is None else timeout - (time.monotonic() - t0)
            if left is not None and left <= 0:
                raise LLMError(f"the LLM step ran out of its {timeout:g} s before a retry",
                               call=self._call(prompt, None, examples, retries))
            busy = busy_check() if busy_check is not None else None
            if busy:
                # Found while counting: the tokenizer did not answer behind an abandoned prompt.
                raise ServerBusyError(busy, call=self._call(prompt, None, examples, retries))
            try:
                # Only a cancellable call is told: a client of another kind keeps its signature.
                reply = self.client.complete(prompt.messages, timeout=left, max_tokens=prompt.max_tokens,
                                             schema=answer_schema(prompt.query["size"], prompt.points),
                                             prompt_tokens=prompt.tokens,
                                             **({} if cancel is None else {"cancel": cancel}))
                break
            except ContextLengthError as exc:
                log.info("LLM context exceeded with %d example(s), %d counted prompt tokens "
                         "(server n_ctx %s): %s", len(prompt.shown), prompt.tokens, exc.n_ctx, exc)
                if retries >= 2:
                    raise LLMError(str(exc), call=self._call(prompt, None, examples, retries)) from exc
                retries += 1
                limit = len(prompt.shown) // 2 if retries == 1 else 0
                if exc.n_ctx and int(exc.n_ctx) < context:
                    context = int(exc.n_ctx)
                elif not prompt.shown:
                    # Nothing left to leave out and no size stated: the count was short.
                    context = int(context * 0.8)
            except LLMError as exc:
                raise LLMError(str(exc), latency_s=exc.latency_s,
                               call=self._call(prompt, None, examples, retries)) from exc
        return self._read_reply(reply, prompt, examples, retries, grid, start, goal)

    def _answer_s(self, prompt_tokens: int, answer: int) -> float:
        """Seconds to write ``answer`` tokens after a prompt of ``prompt_tokens`` (:class:`Pace`'s model)."""
        return ANSWER_FIXED_S + answer * (1.0 + prompt_tokens / KNEE_TOKENS) / self._answer_rate

    def _time_tokens(self) -> Optional[int]:
        """Prompt tokens the server reads in time to write the shortest answer before the deadline.

        None without a deadline or a throughput. The answer's time is taken
        at the prompt size found (one refinement: a longer prompt slows the
        answer too).
        """
        if self._deadline is None or not self._rate:
            return None
        left = self._deadline - time.monotonic()
        shortest = answer_tokens(MIN_POINTS, self.max_extent)
        n = 0
        for _ in range(2):
            n = Pace.tokens_read_in(PROCESSING_SHARE * (left - self._answer_s(n, shortest)), self._rate)
        return n

    def _fit_answer(self, prompt: _Prompt) -> _Prompt:
        """``prompt`` with its answer fitted to the time left: points and ``max_tokens``.

        Raises LLMError (nothing is sent) when the server, at its measured
        rates, cannot read the prompt and write the shortest answer in
        :data:`SEND_SHARE` of the time left: such a prompt would be abandoned
        while the server still reads it. With only a starting guess (a
        client that cannot measure the server) the prompt is sent anyway:
        its answer, or its timeout, measures the server.
        """
        if self._deadline is None or not self._rate:
            return prompt
        extent = max(prompt.query["size"]) if isinstance(prompt.query["size"], (list, tuple)) \
            else int(prompt.query["size"])
        left = self._deadline - time.monotonic()
        reading = Pace.reading_s(prompt.tokens, self._rate)
        shortest = answer_tokens(MIN_POINTS, extent)
        need = reading + self._answer_s(prompt.tokens, shortest)
        if self._measured and need > SEND_SHARE * left:
            raise LLMError(
                f"not sent: the LLM server (about {self._rate:.0f} prompt tokens/s on short prompts, "
                f"{self._answer_rate:.1f} answer tokens/s) would need {need:.1f} s to read the smallest "
                f"prompt ({prompt.tokens} tokens) and write a {MIN_POINTS}-point answer; {left:.1f} s "
                f"of llm_timeout are left")
        writing = max(0.0, SEND_SHARE * left - reading - ANSWER_FIXED_S)
        room = int(writing * self._answer_rate / (1.0 + prompt.tokens / KNEE_TOKENS))
        points = MIN_POINTS
        while points < self.answer_points and answer_tokens(points + 1, extent) <= room:
            points += 1
        # Room for the points asked (the grammar ends the answer there), not for what the time allows.
        max_tokens = max(1, min(prompt.max_tokens, answer_tokens(points, extent)))
        return dataclasses.replace(prompt, points=points, max_tokens=max_tokens)

    def _measure(self, timeout: Optional[float], examples) -> None:
        """Time the server once (the client's ``calibrate``) before any prompt is fitted to it."""
        calibrate = getattr(self.client, "calibrate", None)
        if self._deadline is not None and calibrate is not None and not self._measured:
            left = self._deadline - time.monotonic()
            need = min(PROBE_MIN_S, PROBE_SHARE_FACTOR * Pace.reading_s(CALIBRATION_TOKENS, self._rate))
            if left < need:
                # A probe cut at the deadline would still be read by the server, and the next
                # plan would wait behind it: not sent.
                raise LLMError(
                    f"not sent: the LLM server's speed is not measured yet and measuring it may take "
                    f"{need:.1f} s ({PROBE_SHARE_FACTOR:g} x a {CALIBRATION_TOKENS}-token probe at "
                    f"llm_prompt_throughput {self._rate:g} tokens/s, at most {PROBE_MIN_S:g} s); {left:.1f} s "
                    f"are left (a plan with a longer llm_timeout measures it once, and it is remembered)",
                    call=LLMCall(examples_available=len(examples), context_tokens=self.context_tokens,
                                 prompt_throughput=self._rate))
            try:
                calibrate(timeout=max(1e-3, self._deadline - time.monotonic()))
            except LLMError as exc:
                raise LLMError(f"the LLM server's speed is not known and measuring it failed: {exc}",
                               call=LLMCall(examples_available=len(examples), context_tokens=self.context_tokens,
                                            prompt_throughput=self._rate)) from exc
            self._rate, self._measured = self.client.prompt_throughput()
        rates = getattr(self.client, "answer_throughput", None)
        if rates is not None:
            self._answer_rate = rates()[0]

    def _call(self, prompt: _Prompt, reply, examples, retries, points=(), dropped=None) -> LLMCall:
        usage = getattr(reply, "prompt_tokens", None) if reply is not None else None
        text = getattr(reply, "text", None) if reply is not None else None
        return LLMCall(
            reply=None if text is None else text[:REPLY_CAP],
            finish_reason=getattr(reply, "finish_reason", None),
            prompt_tokens=usage if usage is not None else prompt.tokens,
            prompt_tokens_counted=prompt.tokens, token_counter=self._counter,
            completion_tokens=getattr(reply, "completion_tokens", None),
            examples_used=len(prompt.shown), examples_available=len(examples),
            max_tokens=prompt.max_tokens, context_tokens=prompt.context,
            query_segments=len(prompt.view.barriers), dropped_segments=prompt.view.dropped,
            scale=prompt.view.scale, context_retries=retries,
            response_format=getattr(reply, "response_format", None),
            points=list(points), dropped=dict(dropped or {}),
            latency_s=getattr(reply, "latency_s", None),
            prompt_throughput=self._rate, throughput_measured=self._measured,
            time_budget_tokens=prompt.time_tokens,
            expected_prompt_s=None if not self._rate else round(Pace.reading_s(prompt.tokens, self._rate), 3),
            answer_throughput=round(self._answer_rate, 2), answer_points=prompt.points)

    def _read_reply(self, reply, prompt: _Prompt, examples, retries, grid, start, goal) -> "LLMWaypoints":
        view, query = prompt.view, prompt.query

        def to_cell(px, py):
            # from_prompt clips to the map, which would turn a point far off the
            # map into a waypoint on its edge: off the prompt map is off the map.
            if not (-0.5 <= px < view.prompt_width - 0.5 and -0.5 <= py < view.prompt_height - 0.5):
                raise OutOfBoundsError(f"prompt point ({px:g}, {py:g}) is off the "
                                       f"{view.prompt_width} x {view.prompt_height} prompt map")
            return view.from_prompt(px, py)

        def cells(points):
            out = []
            for px, py in points:
                try:
                    out.append(tuple(int(v) for v in to_cell(px, py)))
                except (OutOfBoundsError, ValueError, TypeError, OverflowError, InputError):
                    continue
            return out

        def fail(message, points=(), dropped=None):
            # The answer was unusable but it came: its round trip is still reported.
            return LLMError(message, latency_s=reply.latency_s,
                            call=self._call(prompt, reply, examples, retries, cells(points), dropped))

        try:
            parsed = parse_reply(reply.text)
        except LLMError as exc:
            cut = " (cut off at max_tokens: finish_reason length)" if reply.finish_reason == "length" else ""
            raise fail(f"{exc}{cut}") from None
        if reply.finish_reason == "length":
            raise fail(f"the reply was cut off at max_tokens={prompt.max_tokens} (finish_reason length): "
                       f"its {len(parsed.points)} point(s) are not a whole answer", parsed.points)
        untrusted = untrusted_reason(parsed.points, prompt.query, prompt.shown)
        if untrusted:
            trivial = untrusted.startswith(NOT_A_ROUTE)
            what, why = ("is not a route", untrusted[len(NOT_A_ROUTE):]) if trivial else \
                ("is copied from the prompt", untrusted)
            raise fail(f"the answer {what}: {why}", parsed.points)
        report = clean_waypoints(parsed.points, grid, start, goal,
                                 to_cell=to_cell, snap_radius=self.snap_radius,
                                 costs=grid.costs if self.cost_aware else None)
        dropped = {k: int(v) for k, v in report.dropped.items() if v}
        if report.snapped:
            dropped["snapped"] = int(report.snapped)
        if not report.valid:
            raise fail(f"the LLM answered {len(parsed.points)} point(s) but none is a usable "
                       f"waypoint ({report.summary()})", parsed.points, dropped)
        prompt_path = [list(query["start"])]
        for x, y in report.valid:
            p = list(view.to_prompt(x, y))
            if p != prompt_path[-1]:
                prompt_path.append(p)
        if list(query["goal"]) != prompt_path[-1]:
            prompt_path.append(list(query["goal"]))
        raw_cells = cells(parsed.points)
        call = self._call(prompt, reply, examples, retries, raw_cells, dropped)
        completion = ("completion tokens not reported" if call.completion_tokens is None
                      else f"{call.completion_tokens} completion tokens")
        log.info("LLM call: %d example(s) of %d, %s prompt tokens (%s counted by %s), %s, finish %s, "
                 "format %s, %d point(s), %d usable, %.2f s; server read ~%.0f prompt tokens/s (%s), "
                 "time budget %s tokens",
                 call.examples_used, call.examples_available, call.prompt_tokens,
                 call.prompt_tokens_counted, call.token_counter, completion,
                 call.finish_reason, call.response_format, len(parsed.points), len(report.valid),
                 reply.latency_s, call.prompt_throughput or 0.0,
                 "measured" if call.throughput_measured else "starting guess",
                 "none" if call.time_budget_tokens is None else call.time_budget_tokens)
        return LLMWaypoints(report=report, query=query, prompt_path=prompt_path, raw_cells=raw_cells,
                            latency_s=reply.latency_s, call=call)


class LLMWaypointSource(WaypointSource):
    """``llm``: the paper's method, as a registered waypoint source.

    Asks the client ``job.llm`` lends with the store's examples
    (:class:`LLMSource`), then keeps at most ``select_count`` of the cleaned
    waypoints by ``selection`` (the paper: the nearest the start) for the
    ``paper`` guidance. Reads the ``prompt_*``, ``llm_*``, ``snap_radius``,
    ``cost_weight`` and selection settings.

    Raises
    ------
    LLMError
        No LLM configured, the server failed, or its answer is unusable; its
        ``call`` says what was sent and received.
    """

    name = "llm"
    uses_llm = True
    label = "LLM waypoints"

    def describe(self) -> str:
        return f"llm: model {self.settings.llm_model!r} (few-shot store: {self.settings.store_path or 'none'})"

    def propose(self, grid: Grid, start: Cell, goal: Cell, job: SourceJob) -> Guidance:
        cfg = self.settings
        if job.llm is None:
            raise LLMError("no LLM configured (llm_base_url is empty)")
        examples = list(job.examples())
        # A shared client's lock is waited for on the plan's time; the answer on llm_timeout's.
        with job.llm() as client, job.budget.paused():
            timeout = cfg.llm_timeout if job.llm_deadline is None else job.llm_deadline - time.monotonic()
            if timeout <= 0:
                raise LLMError(f"no time left of llm_timeout {cfg.llm_timeout:g} s for the LLM step "
                               f"(the plan's search before it, or the wait for the shared LLM client, took it)")
            # One deadline for the whole step, context-length retries included.
            got = LLMSource(client, max_extent=cfg.prompt_max_extent, max_segments=cfg.prompt_max_segments,
                            snap_radius=cfg.snap_radius, context_tokens=cfg.llm_context_tokens,
                            max_tokens=cfg.llm_max_tokens, cost_aware=cfg.cost_weight > 0,
                            answer_points=answer_points(cfg.selection, cfg.select_count),
                            ).waypoints(grid, start, goal, examples, timeout=timeout, cancel=job.budget.cancel)
        valid = [tuple(map(int, p)) for p in got.report.valid]
        selected = select_waypoints(valid, start, goal, cfg.selection, cfg.select_count, seed=cfg.selection_seed)
        return Guidance(self.name, raw=list(got.raw_cells), valid=valid, selected=selected,
                        dropped=dict(got.call.dropped), search=dict(guidance="paper"), call=got.call,
                        latency_s=got.latency_s, episode=dict(got.query, path=got.prompt_path, source="llm"))
