"""A small client for OpenAI-compatible chat-completion servers.

vLLM, Ollama (``/v1``), the llama.cpp server, llama-cpp-python's server, LM
Studio and hosted APIs all answer ``POST {base_url}/chat/completions``; this
client speaks that endpoint (plus the tokenize endpoints some of them have).
What it adds over a bare ``requests.post``:

* one deadline per call covering connecting, retries, waits and reading:
  every socket read waits at most for the time that is left, so a server
  trickling bytes can never hold a planner past the budget it set;
* streamed requests (``stream: true``, server-sent events): a call abandoned
  at its deadline closes the connection, and the servers above stop
  generating on disconnect instead of computing an answer nobody reads;
* structured output: a JSON schema for the answer sent in the
  ``response_format`` form the server accepts (``auto`` finds it and
  remembers it per server); a deterministic refusal is never retried as if
  it were transient;
* :class:`ContextLengthError` when the prompt does not fit the server's
  context, so a caller can shrink it; :meth:`LLMClient.count_tokens` asks the
  server's tokenizer where it has one;
* only the final answer counts: ``<think>`` blocks and ``reasoning_content``
  are kept apart from :attr:`LLMReply.text`;
* retries with exponential backoff on connection failures, HTTP 429 and
  5xx, honouring ``Retry-After`` up to a cap;
* a cap on the reply size, enforced while reading;
* one :class:`~illm_planner.core.errors.LLMError` for every failure, its message
  naming the reason (timeout, HTTP status, bad JSON, no choices, ...);
* the API key is read from an environment variable at request time and
  only ever placed in the ``Authorization`` header: it is not stored on the
  client and never appears in a repr, log record or error message (an error
  body echoing it is redacted before it is cut to a snippet).

No ROS here: the node and the CLI wrap this client.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
import urllib.parse
from collections import OrderedDict
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import requests
import requests.adapters

from ..core.checks import is_finite_real, is_int
from ..core.errors import InputError
from . import llm_http as _http
from . import llm_memory, llm_tokenize
from .errors import LLMError
from .llm_http import ContextLengthError, redact_url

__all__ = ["LLMConfig", "LLMReply", "LLMClient", "ContextLengthError", "RESPONSE_FORMATS", "redact_url"]

log = logging.getLogger(__name__)

#: Bytes of an error reply read (more than the snippet, so that a secret
#: echoed across the cut is redacted whole before the snippet is cut).
_ERROR_READ = 16 * 1024
#: Characters of the assistant's content kept in :attr:`LLMReply.raw`.
RAW_CAP = 4000

#: ``LLMConfig.response_format`` values; ``auto`` tries the forms in this order.
RESPONSE_FORMATS = ("auto", "json_schema", "json_object_schema", "none")
#: Prompt tokens per second assumed of a server before one has answered
#: (``LLMConfig.prompt_throughput``): the top of what a small model reads on a
#: few CPU cores (20-500 tokens/s), far below a GPU (thousands). Set it lower
#: for a CPU server. A server's answers replace it (and one not answered in
#: time bounds it), and the measured value is kept across processes (llm_memory).
DEFAULT_PROMPT_THROUGHPUT = 500.0
_FORMS = ("json_schema", "json_object_schema", "none")


_UNKNOWN_ENDPOINT = llm_tokenize.UNKNOWN_ENDPOINT
_FAILED = llm_tokenize.FAILED


def _sleep(seconds: float) -> None:
    """Wait between attempts (a seam tests replace to record the delays)."""
    time.sleep(seconds)


_redact_url = redact_url


@dataclass(frozen=True)
class LLMConfig:
    """Where the LLM is and how patiently to ask it.

    Parameters
    ----------
    base_url : str
        The OpenAI-compatible API root, e.g. ``http://127.0.0.1:8000/v1``
        (vLLM), ``http://127.0.0.1:11434/v1`` (Ollama). ``/chat/completions``
        is appended.
    model : str
        Model name sent with each request.
    temperature : float, default 0.0
        Sampling temperature, 0..2; 0 makes answers as repeatable as the
        server allows.
    max_tokens : int, default 1024
        Most tokens the reply may have.
    connect_timeout, read_timeout : float, default 3.0, 60.0
        Seconds to wait for the connection, and for each read on it.
    retries : int, default 2
        Extra attempts after a connection failure, 429 or 5xx.
    backoff : float, default 0.5
        First retry delay in seconds; doubles for each further retry.
    api_key_env : str, default "ILLM_LLM_API_KEY"
        Environment variable holding the API key; unset or empty sends no
        ``Authorization`` header (local servers need none).
    max_response_bytes : int, default 1_000_000
        Largest reply body accepted (after content decoding).
    retry_after_cap : float, default 10.0
        Longest ``Retry-After`` honoured, in seconds.
    total_timeout : float or None, default 120.0
        Deadline for one :meth:`LLMClient.complete` call: connecting,
        retries, waits and reading included; None means only the
        per-attempt timeouts apply.
    response_format : str, default "auto"
        How a JSON schema given to :meth:`LLMClient.complete` is sent:
        ``json_schema`` (the OpenAI form, vLLM, Ollama, hosted APIs),
        ``json_object_schema`` (llama-cpp-python's ``{"type": "json_object",
        "schema": ...}``), ``none`` (not sent), or ``auto``: try them in that
        order when a server refuses one, and remember per server what worked.
    prompt_throughput : float, default :data:`DEFAULT_PROMPT_THROUGHPUT`
        Prompt tokens per second assumed of the server until it has
        answered a call (then measured: tokens / seconds to the first
        answer token); the time budget fits prompts to it.

    Raises
    ------
    InputError
        When a value is out of range.
    """

    base_url: str
    model: str
    temperature: float = 0.0
    max_tokens: int = 1024
    connect_timeout: float = 3.0
    read_timeout: float = 60.0
    retries: int = 2
    backoff: float = 0.5
    api_key_env: str = "ILLM_LLM_API_KEY"
    max_response_bytes: int = 1_000_000
    retry_after_cap: float = 10.0
    total_timeout: Optional[float] = 120.0
    response_format: str = "auto"
    prompt_throughput: float = DEFAULT_PROMPT_THROUGHPUT

    def __post_init__(self):
        if not isinstance(self.base_url, str):
            raise InputError(f"LLM base_url must be a string, got {type(self.base_url).__name__}")
        parts = urllib.parse.urlsplit(self.base_url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise InputError(f"LLM base_url must be an http:// or https:// URL with a host, "
                              f"got {_redact_url(self.base_url)!r}")
        if not isinstance(self.model, str) or not self.model.strip():
            raise InputError(f"LLM model must be a non-empty string, got {self.model!r}")

        def number(name, lo, hi=math.inf, lo_open=False):
            v = getattr(self, name)
            ok = is_finite_real(v) and (v > lo if lo_open else v >= lo) and v <= hi
            if not ok:
                bound = f"> {lo}" if lo_open else f">= {lo}"
                raise InputError(f"LLM {name} must be a finite number {bound}"
                                  + (f" and <= {hi}" if hi != math.inf else "") + f", got {v!r}")

        def integer(name, lo):
            v = getattr(self, name)
            if not is_int(v) or v < lo:
                raise InputError(f"LLM {name} must be an integer >= {lo}, got {v!r}")

        number("temperature", 0.0, 2.0)
        integer("max_tokens", 1)
        number("connect_timeout", 0.0, lo_open=True)
        number("read_timeout", 0.0, lo_open=True)
        integer("retries", 0)
        number("backoff", 0.0)
        integer("max_response_bytes", 1)
        number("retry_after_cap", 0.0)
        number("prompt_throughput", 0.0, lo_open=True)
        if self.total_timeout is not None:
            number("total_timeout", 0.0, lo_open=True)
        if not isinstance(self.api_key_env, str) or not self.api_key_env:
            raise InputError(f"LLM api_key_env must name an environment variable, got {self.api_key_env!r}")
        if self.response_format not in RESPONSE_FORMATS:
            raise InputError(f"LLM response_format must be one of {', '.join(RESPONSE_FORMATS)}, "
                              f"got {self.response_format!r}")

    @property
    def url(self) -> str:
        """The chat-completions endpoint."""
        return self.base_url.rstrip("/") + "/chat/completions"

    def __repr__(self) -> str:
        # The default repr would print base_url, which may carry credentials.
        return (f"LLMConfig(base_url={_redact_url(self.base_url)!r}, model={self.model!r}, "
                f"temperature={self.temperature}, max_tokens={self.max_tokens}, "
                f"connect_timeout={self.connect_timeout}, read_timeout={self.read_timeout}, "
                f"retries={self.retries}, backoff={self.backoff}, api_key_env={self.api_key_env!r}, "
                f"max_response_bytes={self.max_response_bytes}, retry_after_cap={self.retry_after_cap}, "
                f"total_timeout={self.total_timeout}, response_format={self.response_format!r}, "
                f"prompt_throughput={self.prompt_throughput})")


@dataclass(frozen=True)
class LLMReply:
    """One answer of the LLM.

    Attributes
    ----------
    text : str
        The assistant message content.
    latency_s : float
        Wall time of the whole :meth:`LLMClient.complete` call, retries included.
    prompt_tokens, completion_tokens : int or None
        Token counts from the reply's ``usage``, when the server sends them.
    model : str
        The model the server says answered (else the configured one).
    finish_reason : str or None
        ``"stop"``, ``"length"`` (cut at ``max_tokens``), ... when given.
    attempts : int
        HTTP requests made, 1 when the first succeeded.
    raw : str
        The assistant content as received, ``<think>`` blocks included,
        capped at :data:`RAW_CAP` characters.
    reasoning : str or None
        The model's reasoning (a ``reasoning_content`` / ``reasoning``
        field, or ``<think>...</think>`` blocks), kept out of ``text``.
    response_format : str
        The structured-output form the request used: ``json_schema``,
        ``json_object_schema`` or ``none``.

    ``text`` is the final answer only: the content without reasoning.
    """

    text: str
    latency_s: float
    prompt_tokens: Optional[int]
    completion_tokens: Optional[int]
    model: str
    finish_reason: Optional[str] = None
    attempts: int = 1
    raw: str = ""
    reasoning: Optional[str] = None
    response_format: str = "none"


class _Retryable(Exception):
    """An attempt failed in a way another attempt may fix.

    ``reached``: the server took the request and may have worked on it (a
    5xx other than 503), unlike a connection failure, 429 or 503.
    """

    def __init__(self, reason: str, retry_after: Optional[float] = None, reached: bool = False):
        super().__init__(reason)
        self.reason = reason
        self.retry_after = retry_after
        self.reached = reached


class _Refused(Exception):
    """The server refused a request field (``response_format`` or ``stream_options``).

    Deterministic: the same request would be refused again.
    """

    def __init__(self, field: str, reason: str):
        super().__init__(reason)
        self.field = field
        self.reason = reason


_EmptyStream = _http.EmptyStream


def _check_messages(messages) -> List[dict]:
    if not isinstance(messages, (list, tuple)) or not messages:
        raise InputError("LLM messages must be a non-empty list of {'role', 'content'} dicts")
    for i, m in enumerate(messages):
        if not (isinstance(m, dict) and isinstance(m.get("role"), str) and isinstance(m.get("content"), str)):
            raise InputError(f"LLM message {i} must be a dict with string 'role' and 'content'")
    return [dict(m) for m in messages]


class LLMClient:
    """Ask an OpenAI-compatible server for chat completions.

    Parameters
    ----------
    config : LLMConfig
    session : requests.Session, optional
        Reused for every request (keep-alive); one is created when omitted
        and closed by :meth:`close`.

    Notes
    -----
    ``requests.Session`` is not documented as thread-safe: give each thread
    its own client, or serialise calls. What the client learns about a
    server (the response_format it accepts, its tokenize endpoint, token
    counts) is shared by every client in the process, keyed by base URL.

    Examples
    --------
    >>> client = LLMClient(LLMConfig("http://127.0.0.1:11434/v1", "qwen2.5:32b"))  # doctest: +SKIP
    >>> client.complete(build_messages(query, examples)).text  # doctest: +SKIP
    """

    # Per-server memory, shared by all clients (one per planner thread).
    _memory_lock = threading.Lock()
    _forms: Dict[str, str] = {}
    _no_stream_options: Dict[str, bool] = {}
    _tokenizer: Dict[str, int] = {}
    _token_counts: "OrderedDict[Tuple[str, str, str], int]" = OrderedDict()
    _recalled: set = set()                              # servers looked up in the memory file

    def __init__(self, config: LLMConfig, session: Optional[requests.Session] = None):
        if not isinstance(config, LLMConfig):
            raise InputError(f"LLMClient needs an LLMConfig, got {type(config).__name__}")
        self.config = config
        self._own_session = session is None
        if session is None:
            session = requests.Session()
            # A session the caller passed is left as it is: then only the
            # per-read timeouts bound the call, not the deadline watchdog.
            for prefix in ("http://", "https://"):
                session.mount(prefix, _http._WatchedAdapter())
        self._session = session
        self._server = config.base_url.rstrip("/")
        self._memory_key = llm_memory.server_key(self._server, config.model)
        self._sent_at: Optional[float] = None    # the last request of complete(), and ...
        self._first_at: Optional[float] = None   # ... when its first answer token came
        self._writing: Tuple[int, float] = (0, 0.0)   # its streamed answer: pieces, seconds first to last
        self._recall()

    def __repr__(self) -> str:
        return f"LLMClient(url={redact_url(self.config.url)!r}, model={self.config.model!r})"

    def close(self) -> None:
        """Close the session if this client created it."""
        if self._own_session:
            self._session.close()

    def __enter__(self) -> "LLMClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @classmethod
    def forget_servers(cls) -> None:
        """Forget what was learnt about every server (formats, tokenizers, counts)."""
        with cls._memory_lock:
            cls._forms.clear()
            cls._no_stream_options.clear()
            cls._tokenizer.clear()
            cls._token_counts.clear()
            cls._recalled.clear()
        llm_memory.PACE.clear()

    def learned_format(self) -> Optional[str]:
        """The response_format form that last worked with this server, if any."""
        with self._memory_lock:
            return self._forms.get(self._server)

    # -- what the server is like: remembered across processes ------------------
    def _recall(self) -> None:
        with self._memory_lock:
            if self._memory_key in self._recalled:
                return
            self._recalled.add(self._memory_key)
        known = llm_memory.recall(self._memory_key)
        with self._memory_lock:
            if "response_format" in known:
                self._forms.setdefault(self._server, known["response_format"])
        llm_memory.PACE.recall(self._memory_key, known.get("prompt_tokens_per_s"), known,
                               known.get("answer_tokens_per_s"))

    def _remember(self, **values) -> None:
        llm_memory.remember(self._memory_key, redact_url(self._server), **values)

    def prompt_throughput(self) -> Tuple[float, bool]:
        """``(tokens_per_s, measured)``: the server's prompt throughput, and whether it was measured.

        Measured from the calls it answered (prompt tokens over the seconds
        to the first answer token) or bounded by one it did not answer in
        time; until then ``config.prompt_throughput``.
        """
        return llm_memory.PACE.rate(self._memory_key, float(self.config.prompt_throughput))

    def busy_reason(self) -> Optional[str]:
        """Why no long prompt should go to this server now, or None (see :class:`llm_memory.Pace`)."""
        return llm_memory.PACE.busy_reason(self._memory_key)

    def answer_throughput(self) -> Tuple[float, bool]:
        """``(tokens_per_s, measured)``: how fast the server writes an answer (after a short prompt).

        Measured from the streamed answers it sent (pieces after the first
        over their seconds), else :data:`llm_memory.DEFAULT_ANSWER_THROUGHPUT`.
        """
        return llm_memory.PACE.answer_throughput(self._memory_key)

    def calibrate(self, *, timeout: float) -> Optional[Tuple[float, Optional[float]]]:
        """Measure the server with one short timed request, unless it was measured (:func:`llm_memory.calibrate`)."""
        return llm_memory.calibrate(self, timeout=timeout)

    @property
    def last_timing(self) -> Tuple[Optional[float], Optional[float], int, float]:
        """The last :meth:`complete`: when it was sent and got its first answer token
        (``time.monotonic()``, None when not), its streamed pieces and their seconds."""
        return self._sent_at, self._first_at, self._writing[0], self._writing[1]

    @property
    def memory_key(self) -> str:
        """What the server is known by, in this process and in the memory file (base URL and model)."""
        return self._memory_key

    def _learn_throughput(self, tokens: Optional[int]) -> None:
        if tokens and self._sent_at is not None and self._first_at is not None:
            new = llm_memory.PACE.answered(self._memory_key, tokens, self._first_at - self._sent_at,
                                           float(self.config.prompt_throughput))
            if new is not None:
                self._remember(prompt_tokens_per_s=round(new, 2), busy_until=0)  # 0: not busy
            pieces, writing_s = self._writing
            written = llm_memory.PACE.wrote(self._memory_key, pieces - 1, writing_s, tokens)
            if written is not None:
                self._remember(answer_tokens_per_s=round(written, 2))

    def _abandoned(self, tokens: Optional[int]) -> None:
        if tokens and self._sent_at is not None and self._first_at is None:
            # Not when the answer had begun: a disconnect stops generating.
            new = llm_memory.PACE.abandoned(self._memory_key, tokens, self._sent_at,
                                            float(self.config.prompt_throughput))
            # The next process (a CLI run) must not queue behind it either.
            self._remember(prompt_tokens_per_s=None if new is None else round(new, 2), **llm_memory.PACE.last_busy)

    def _no_time_for(self, tokens: Optional[int], deadline: float) -> Optional[str]:
        return llm_memory.PACE.no_time_for(self._memory_key, tokens, deadline, float(self.config.prompt_throughput))

    # -- public ----------------------------------------------------------------
    def complete(self, messages: Sequence[dict], *, timeout: Optional[float] = None,
                 max_tokens: Optional[int] = None, schema: Optional[dict] = None,
                 prompt_tokens: Optional[int] = None, cancel: Optional[threading.Event] = None) -> LLMReply:
        """Send chat messages and return the assistant's answer.

        Parameters
        ----------
        messages : sequence of dict
            OpenAI chat messages (``role``, ``content``), e.g. from
            :func:`illm_planner.guidance.prompt.build_messages`.
        timeout : float, optional
            Deadline for this call in seconds, replacing
            ``config.total_timeout``: connecting, retries, waits and
            reading all end by it.
        max_tokens : int, optional
            Most tokens of the answer for this call, replacing
            ``config.max_tokens``.
        schema : dict, optional
            A JSON schema the answer must follow, sent as
            ``config.response_format`` says; None sends none.
        prompt_tokens : int, optional
            The caller's count of the prompt. With it the client measures
            the server's prompt throughput from the answer, remembers how
            long an abandoned prompt keeps the server busy (and refuses to
            send another meanwhile, see :meth:`busy_reason`), and sends no
            second attempt of a request the server already took (a refused
            ``response_format``, a 5xx other than 503) when the time left
            cannot fit the prompt's expected processing.
        cancel : threading.Event, optional
            Set by the caller to give the call up (its plan was cancelled):
            the connection is shut down within about 50 ms, which makes a
            streaming server stop generating, and no retry follows.

        Returns
        -------
        LLMReply

        Raises
        ------
        ContextLengthError
            The server says the prompt plus ``max_tokens`` exceed its context.
        LLMError
            Connection failed or timed out, HTTP error status (after the
            retries for 429 / 5xx), response_format refused (by every form
            ``auto`` tries), reply too large, not JSON, without choices or
            without text, the deadline passed, or the server is still busy
            with an abandoned prompt (``prompt_tokens`` given). A cancelled
            call raises its subclass ``CancelledError``.
        InputError
            When ``messages``, ``timeout``, ``max_tokens`` or ``schema`` is malformed.
        """
        cfg = self.config
        msgs = _check_messages(messages)
        if prompt_tokens is not None and (not is_int(prompt_tokens) or prompt_tokens < 0):
            raise InputError(f"LLM prompt_tokens must be an integer >= 0, got {prompt_tokens!r}")
        if prompt_tokens:
            busy = self.busy_reason()
            if busy:
                raise _http.ServerBusyError(busy)
        if max_tokens is None:
            max_tokens = cfg.max_tokens
        elif not is_int(max_tokens) or max_tokens < 1:
            raise InputError(f"LLM max_tokens must be an integer >= 1, got {max_tokens!r}")
        if schema is not None and not isinstance(schema, dict):
            raise InputError(f"LLM schema must be a JSON schema dict, got {type(schema).__name__}")
        budget = cfg.total_timeout if timeout is None else timeout
        if budget is not None and not (is_finite_real(budget) and budget > 0):
            raise InputError(f"LLM call timeout must be a finite number > 0, got {timeout!r}")
        key = os.environ.get(cfg.api_key_env, "").strip()
        if key and not (key.isascii() and key.isprintable() and " " not in key):
            # http.client would fail with an encoding error deep inside; the
            # message names the variable, never its value.
            raise LLMError(f"the API key in ${cfg.api_key_env} has characters an HTTP header cannot carry")
        t0 = time.monotonic()
        deadline = math.inf if budget is None else t0 + budget
        where = redact_url(cfg.url)
        form = self._first_form(schema)
        with self._memory_lock:
            stream_options = not self._no_stream_options.get(self._server, False)
        attempt = failures = 0
        self._sent_at = self._first_at = None
        self._writing = (0, 0.0)
        try:
            while True:
                attempt += 1
                if cancel is not None and cancel.is_set():
                    raise _http.CancelledError(f"LLM request to {where} cancelled before attempt {attempt}")
                payload = {"model": cfg.model, "messages": msgs, "temperature": cfg.temperature,
                           "max_tokens": max_tokens, "stream": True}
                if stream_options:
                    payload["stream_options"] = {"include_usage": True}
                if form != "none":
                    payload["response_format"] = _http._response_format(form, schema)
                try:
                    try:
                        answer = self._attempt(payload, key, deadline, attempt, cancel)
                    except _EmptyStream:
                        answer = None
                    if answer is None:
                        # llama-cpp-python ends the stream without a word when
                        # the prompt does not fit its context; the same request
                        # unstreamed is refused at once and says why. The server
                        # closes the connection it used: do not reuse it.
                        log.debug("LLM at %s sent an empty event stream; asking again without streaming", where)
                        if self._own_session:
                            self._session.close()
                        payload["stream"] = False
                        payload.pop("stream_options", None)
                        attempt += 1
                        answer = self._attempt(payload, key, deadline, attempt, cancel)
                except _Refused as exc:
                    self._sent_at = None  # answered: the server holds no prompt of this call
                    if exc.field == "stream_options":
                        with self._memory_lock:
                            self._no_stream_options[self._server] = True
                        stream_options = False
                    else:
                        nxt = _FORMS[_FORMS.index(form) + 1] if cfg.response_format == "auto" else None
                        if nxt is None:
                            raise LLMError(f"LLM at {where} refused response_format {form}: {exc.reason}") from None
                        log.info("LLM at %s refused response_format %s; trying %s", where, form, nxt)
                        # A refusal is deterministic: the next call starts with the next form,
                        # whether or not this one gets an answer.
                        self._learn_form(form, nxt)
                        form = nxt
                    late = self._no_time_for(prompt_tokens, deadline)
                    if late:
                        raise LLMError(f"LLM at {where} refused {exc.field} ({exc.reason}); {late}") from None
                    continue
                except _Retryable as exc:
                    # Answered with a status, or the connection failed: either way the server is
                    # not reading this prompt, so a cancel during the backoff must not record it busy.
                    self._sent_at = None
                    failures += 1
                    reason = _http._redact(exc.reason, key)
                    if failures > cfg.retries:
                        raise LLMError(f"LLM request to {where} failed after {attempt} attempt(s): "
                                       f"{reason}") from None
                    late = self._no_time_for(prompt_tokens, deadline) if exc.reached else None
                    if late:
                        raise LLMError(f"LLM request to {where} failed ({reason}); {late}") from None
                    delay = exc.retry_after if exc.retry_after is not None else cfg.backoff * 2 ** (failures - 1)
                    if time.monotonic() + delay >= deadline:
                        raise LLMError(f"LLM request to {where} failed after {attempt} attempt(s): "
                                       f"{reason}; the next retry (in {delay:.2f} s) would pass the "
                                       f"{budget:g} s deadline") from None
                    log.warning("LLM attempt %d to %s failed (%s); retrying in %.2f s",
                                attempt, where, reason, delay)
                    if cancel is not None:
                        cancel.wait(delay)  # the loop's first test ends a cancelled call
                    else:
                        _sleep(delay)
                    continue
                break
            self._writing = (answer.pieces, answer.writing_s)
            reply = self._reply(answer, t0, attempt, form, where)
        except _http.DeadlineError as exc:
            self._abandoned(prompt_tokens)
            self._log_failure(exc, key, where, t0)
            raise
        except LLMError as exc:
            self._log_failure(exc, key, where, t0)
            raise
        self._learn_throughput(prompt_tokens)
        if schema is not None and cfg.response_format == "auto":
            self._learn_form(None, form)
        # DEBUG: the LLM source logs the step (examples, counted tokens) at INFO.
        log.debug("LLM call: model=%s format=%s prompt_tokens=%s completion_tokens=%s finish_reason=%s "
                 "%.0f ms, %d request(s), %s", reply.model, reply.response_format, reply.prompt_tokens,
                 reply.completion_tokens, reply.finish_reason, 1000 * reply.latency_s, reply.attempts, where)
        return reply

    def _learn_form(self, refused: Optional[str], form: str) -> None:
        """Remember ``form`` as the one to start with (unless another thread moved past it)."""
        with self._memory_lock:
            current = self._forms.get(self._server)
            if refused is not None and current is not None and _FORMS.index(current) > _FORMS.index(form):
                return
            self._forms[self._server] = form
        if current != form:
            self._remember(response_format=form)

    @staticmethod
    def _log_failure(exc: LLMError, key: str, where: str, t0: float) -> None:
        if key and key in str(exc):
            # A server may echo request data in an error body.
            exc.args = (str(exc).replace(key, "***"),) + exc.args[1:]
        log.debug("LLM call to %s failed after %.0f ms: %s", where, 1000 * (time.monotonic() - t0), exc)

    def count_tokens(self, text: str, *, timeout: Optional[float] = None) -> Optional[int]:
        """Tokens in ``text`` by the server's own tokenizer, or None when it has none.

        Asks llama-cpp-python's ``/extras/tokenize/count``, vLLM's and
        llama.cpp's ``/tokenize`` (at the server root, next to ``/v1``); the
        endpoint that answered is remembered per server, and so is a server
        without any (it is not asked again). Counts are cached per text.
        A server that cannot be reached gives None and is asked again next time.
        ``timeout`` (seconds, for all the requests together; the caller's
        deadline) ends the asking: None is returned, and the caller estimates.
        Chat-template tokens around each message are not included.
        """
        return llm_tokenize.count_tokens(self, text, timeout)

    def _tokenize_once(self, url: str, body: dict, headers: dict, wait: float):
        """One tokenize request: its JSON answer, :data:`_UNKNOWN_ENDPOINT` or :data:`_FAILED`."""
        resp = self._session.post(url, json=body, headers=headers,
                                  timeout=(min(self.config.connect_timeout, wait), wait), stream=True)
        with resp:
            if resp.status_code in (400, 404, 405, 422, 501):
                return _UNKNOWN_ENDPOINT
            if not 200 <= resp.status_code < 300:
                return _FAILED
            return _http.loads(self._read(resp, time.monotonic() + wait,
                                          limit=self.config.max_response_bytes, what="tokenize reply"))

    # -- helpers -----------------------------------------------------------------
    def _first_form(self, schema) -> str:
        mode = self.config.response_format
        if schema is None or mode == "none":
            return "none"
        if mode != "auto":
            return mode
        with self._memory_lock:
            return self._forms.get(self._server, _FORMS[0])

    def _reply(self, answer: _http._Answer, t0: float, attempts: int, form: str, where: str) -> LLMReply:
        content = answer.content or ""
        text, thought = _http._split_reasoning(content)
        reasoning = "\n\n".join(r for r in (answer.reasoning and answer.reasoning.strip(), thought) if r) or None
        if not text:
            raise LLMError(f"LLM reply from {where} has no text in its first choice"
                           + (f" (finish_reason={answer.finish_reason})" if answer.finish_reason else "")
                           + (f"; it holds only reasoning ({len(reasoning)} chars)" if reasoning else ""))
        return LLMReply(text=text, latency_s=time.monotonic() - t0, prompt_tokens=answer.prompt_tokens,
                        completion_tokens=answer.completion_tokens, model=answer.model or self.config.model,
                        finish_reason=answer.finish_reason, attempts=attempts, raw=content[:RAW_CAP],
                        reasoning=reasoning[:RAW_CAP] if reasoning else None, response_format=form)

    # -- one HTTP exchange -----------------------------------------------------
    def _attempt(self, payload: dict, key: str, deadline: float, attempt: int,
                 cancel: Optional[threading.Event] = None) -> _http._Answer:
        with _http.watchdog(deadline, cancel) as watch:
            try:
                answer = self._exchange(payload, key, deadline, attempt)
            except (LLMError, _Retryable, _Refused, _EmptyStream):
                if watch is not None and watch.fired:
                    raise self._cut(watch, attempt) from None
                raise
        if watch is not None and watch.fired:
            # The stream was cut by the watchdog: what arrived is not the whole answer.
            raise self._cut(watch, attempt)
        return answer

    def _cut(self, watch, attempt: int) -> _http.DeadlineError:
        where = redact_url(self.config.url)
        if watch.cancelled:
            return _http.CancelledError(f"LLM request to {where} cancelled by its caller (attempt {attempt})")
        return _http.DeadlineError(f"LLM request to {where} did not finish by the deadline (attempt {attempt})")

    def _exchange(self, payload: dict, key: str, deadline: float, attempt: int) -> _http._Answer:
        cfg = self.config
        where = redact_url(cfg.url)
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise LLMError(f"LLM request to {where} ran out of time: the deadline passed "
                           f"before attempt {attempt}")
        streamed = bool(payload.get("stream"))
        headers = {"Content-Type": "application/json",
                   "Accept": "text/event-stream, application/json" if streamed else "application/json"}
        if key:
            headers["Authorization"] = f"Bearer {key}"
        timeouts = (min(cfg.connect_timeout, remaining), min(cfg.read_timeout, remaining))
        log.debug("LLM attempt %d: POST %s (timeouts %.2f / %.2f s, stream=%s, response_format=%s)", attempt,
                  where, *timeouts, streamed, (payload.get("response_format") or {}).get("type", "none"))
        self._sent_at, self._first_at = time.monotonic(), None
        try:
            resp = self._session.post(cfg.url, json=payload, headers=headers, timeout=timeouts, stream=True)
        except requests.exceptions.ConnectTimeout:
            raise _Retryable(f"could not connect within {timeouts[0]:.3g} s") from None
        except requests.exceptions.ReadTimeout:
            # Not retried: the server is most likely still working on it, and a
            # second request would only queue behind the first.
            if time.monotonic() >= deadline - 1e-3:
                raise _http.DeadlineError(f"LLM at {where} sent no reply before the deadline "
                                          f"({timeouts[1]:.3g} s were left)") from None
            raise _http.DeadlineError(f"LLM at {where} sent no reply within the read timeout of "
                                      f"{timeouts[1]:.3g} s") from None
        except requests.exceptions.ConnectionError as exc:
            raise _Retryable(f"connection failed ({_http._root_reason(exc)})") from None
        except requests.exceptions.RequestException as exc:
            raise LLMError(f"LLM request to {where} failed: {type(exc).__name__}: {_http._root_reason(exc)}") from None
        # Leaving the block closes the connection: a call cut short at its
        # deadline disconnects, which makes a streaming server stop generating.
        with resp:
            status = resp.status_code
            if status >= 300:
                body = self._read(resp, deadline, limit=_ERROR_READ, what="error reply", quiet=True)
                self._refuse(status, resp, _http._redact(body.decode("utf-8", errors="replace"), key), payload)
            ctype = (resp.headers.get("Content-Type") or "").lower()
            if streamed and "text/event-stream" in ctype:
                return self._read_events(resp, deadline, key)
            # A server that ignores "stream" answers one JSON body, after it has
            # read the prompt and written the answer: its headers are the first sign.
            self._first_at = time.monotonic()
            return self._parse(self._read(resp, deadline, limit=cfg.max_response_bytes, what="reply"), key)

    def _refuse(self, status: int, resp, text: str, payload: dict) -> None:
        """Raise the error an HTTP error status means (``text`` is the redacted body)."""
        where = redact_url(self.config.url)
        snippet = _http._snippet(text)
        status_line = f"HTTP {status} {resp.reason or ''}".rstrip() + (f": {snippet}" if snippet else "")
        n_ctx = _http._context_error(text) if status >= 400 else -1
        if n_ctx >= 0:
            raise ContextLengthError(f"LLM at {where} says the prompt does not fit its context "
                                     f"({status_line})", n_ctx or None)
        low = text.lower()
        if status in (400, 422, 500):
            if "stream_options" in payload and "stream_options" in low:
                raise _Refused("stream_options", status_line)
            if "response_format" in payload and any(m in low for m in _http._FORMAT_MARKERS):
                raise _Refused("response_format", status_line)
        if status == 429 or status >= 500:
            raise _Retryable(status_line, _http._retry_after(resp.headers.get("Retry-After"),
                                                        self.config.retry_after_cap),
                             reached=status not in (429, 503))
        raise LLMError(f"LLM at {where} answered {status_line}")

    def _read(self, resp, deadline: float, *, limit: int, what: str, quiet: bool = False) -> bytes:
        return _http.read_body(resp, deadline, where=redact_url(self.config.url),
                               read_timeout=self.config.read_timeout, limit=limit, what=what, quiet=quiet)

    def _read_events(self, resp, deadline: float, key: str) -> _http._Answer:
        def first_event():
            self._first_at = time.monotonic()

        return _http.read_events(resp, deadline, key, where=redact_url(self.config.url),
                                 read_timeout=self.config.read_timeout, limit=self.config.max_response_bytes,
                                 on_first_event=first_event)

    def _parse(self, body: bytes, key: str = "") -> _http._Answer:
        return _http.parse_body(body, key, where=redact_url(self.config.url))
