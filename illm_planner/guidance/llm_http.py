"""The HTTP side of the LLM client: deadline watchdog, event streams, error bodies.

Helpers of :mod:`illm_planner.guidance.llm_client`, kept apart so that the
client reads as the policy (retries, response_format, budget) and this as
the mechanics of one exchange with an OpenAI-compatible server.
"""

from __future__ import annotations

import contextlib
import email.utils
import json
import math
import re
import socket
import threading
import time
import urllib.parse
from dataclasses import dataclass
from typing import List, Optional, Tuple

import requests
import requests.adapters
import urllib3.connection
import urllib3.connectionpool

from ..core.checks import is_int
from .errors import LLMError


def redact_url(url) -> str:
    """``url`` without any ``user:password@`` part (``***@`` instead).

    Anything that is not a URL with credentials comes back as ``str(url)``.
    """
    url = str(url)
    try:
        parts = urllib.parse.urlsplit(url)
        if parts.username is None and parts.password is None:
            return url
        host = parts.hostname or ""
        if parts.port is not None:
            host = f"{host}:{parts.port}"
    except ValueError:
        # A malformed netloc (bad port, bad IPv6): hide everything before the last "@".
        head, sep, tail = url.rpartition("@")
        if not sep:
            return url
        scheme = head.split("://", 1)[0] + "://" if "://" in head else ""
        return scheme + "***@" + tail
    return urllib.parse.urlunsplit((parts.scheme, "***@" + host, parts.path, parts.query, parts.fragment))


#: Characters of an error reply quoted in the exception message.
SNIPPET = 300

class ContextLengthError(LLMError):
    """The server says the prompt plus ``max_tokens`` do not fit its context.

    Attributes
    ----------
    n_ctx : int or None
        The context size the server states in its answer, when it does.
    """

    def __init__(self, message: str, n_ctx: Optional[int] = None):
        super().__init__(message)
        self.n_ctx = n_ctx


def _retry_after(value: Optional[str], cap: float) -> Optional[float]:
    """Seconds to wait from a ``Retry-After`` header (seconds or HTTP date), capped."""
    if not value:
        return None
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError, IndexError):
            return None
        if when is None or when.tzinfo is None:
            return None
        seconds = when.timestamp() - time.time()
    if not math.isfinite(seconds):
        return None
    return min(max(seconds, 0.0), cap)


def _int_or_none(v) -> Optional[int]:
    return int(v) if is_int(v) and v >= 0 else None


def _redact(text: str, key: str) -> str:
    return text.replace(key, "***") if key else text


def _snippet(body, key: str = "") -> str:
    """The start of an error body, the API key redacted *before* the cut.

    Cutting first would leave the prefix of a key that straddles the cut.
    """
    text = body.decode("utf-8", errors="replace") if isinstance(body, bytes) else str(body)
    text = _redact(text, key).strip()
    return text[:SNIPPET] + ("..." if len(text) > SNIPPET else "")


# What servers say when the prompt does not fit: llama-cpp-python and vLLM
# ("This model's maximum context length is N tokens"), OpenAI
# ("context_length_exceeded"), llama.cpp's server ("exceeds the available
# context size", type "exceed_context_size_error", field "n_ctx").
_CONTEXT_MARKERS = ("maximum context length", "context_length_exceeded", "context window",
                    "available context size", "exceed_context_size", "context length")
_N_CTX = (re.compile(r"maximum context length is (\d+)"), re.compile(r"context window of (\d+)"),
          re.compile(r'"n_ctx"\s*:\s*(\d+)'), re.compile(r"n_ctx\D{0,4}(\d+)"))
# What a refusal of the response_format names (pydantic's validation error
# in llama-cpp-python: loc ('body', 'response_format', 'type')).
_FORMAT_MARKERS = ("response_format", "json_schema", "json_object", "schema", "grammar")


def _context_error(text: str) -> Optional[int]:
    """-1 when ``text`` is not a context-length complaint, else the n_ctx it states (or 0)."""
    low = text.lower()
    if not any(m in low for m in _CONTEXT_MARKERS):
        return -1
    for rx in _N_CTX:
        m = rx.search(low)
        if m:
            return int(m.group(1))
    return 0


_THINK = re.compile(r"<think>(.*?)</think>", re.DOTALL | re.IGNORECASE)


def _split_reasoning(content: str) -> Tuple[str, Optional[str]]:
    """``(answer, reasoning)``: ``<think>`` blocks moved out of the answer.

    An unclosed ``<think>`` (the reply was cut while reasoning) is all
    reasoning; a ``</think>`` without its opening tag (templates that put
    ``<think>`` in the prompt) ends the reasoning.
    """
    thoughts = [m.strip() for m in _THINK.findall(content)]
    answer = _THINK.sub("", content)
    low = answer.lower()
    if "<think>" in low:
        k = low.index("<think>")
        thoughts.append(answer[k + len("<think>"):].strip())
        answer = answer[:k]
    elif "</think>" in low:
        k = low.index("</think>")
        thoughts.insert(0, answer[:k].strip())
        answer = answer[k + len("</think>"):]
    thoughts = [t for t in thoughts if t]
    return answer.strip(), ("\n\n".join(thoughts) if thoughts else None)


def _content_text(value) -> Optional[str]:
    """Message / delta content as text (some servers send a list of parts)."""
    if isinstance(value, list):
        return "".join(p.get("text", "") for p in value if isinstance(p, dict) and isinstance(p.get("text"), str))
    return value if isinstance(value, str) else None


def _socket_of(resp) -> Optional[socket.socket]:
    """The socket under a streamed ``requests`` response, to set per-read timeouts on."""
    raw = getattr(resp, "raw", None)
    conn = getattr(raw, "_connection", None) or getattr(raw, "connection", None)
    sock = getattr(conn, "sock", None)
    if not isinstance(sock, socket.socket):
        fp = getattr(getattr(raw, "_fp", None), "fp", None)
        sock = getattr(getattr(fp, "raw", None), "_sock", None)
    return sock if isinstance(sock, socket.socket) else None


class _Watch:
    """The connections one attempt uses, shut down when its deadline passes.

    Per-read socket timeouts bound the body, but while ``requests`` reads
    the status line and headers nothing can look at the clock: a server
    dripping header bytes just under the read timeout would hold the call
    for as long as it likes. A timer shutting the socket down at the
    deadline ends every phase (connect, headers, body) on time.
    """

    current = threading.local()

    def __init__(self):
        self.connections: list = []
        self.fired = False
        self.cancelled = False
        self._lock = threading.Lock()

    def add(self, conn) -> None:
        with self._lock:
            self.connections.append(conn)
            fired = self.fired
        if fired:
            self._shut(conn)

    def fire(self) -> None:
        with self._lock:
            self.fired = True
            conns = list(self.connections)
        for conn in conns:
            self._shut(conn)

    @staticmethod
    def _shut(conn) -> None:
        sock = getattr(conn, "sock", None)
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


#: Seconds between two looks at a cancel event while a call runs (a cancelled call ends about this late).
CANCEL_POLL_S = 0.05


@contextlib.contextmanager
def watchdog(deadline: float, cancel: Optional[threading.Event] = None):
    """Shut down every connection the calls in this block open once ``deadline`` passes or ``cancel`` is set.

    Yields the :class:`_Watch` (``fired`` tells whether it cut the calls
    short, ``cancelled`` whether ``cancel`` did), or None for an infinite
    ``deadline`` and no ``cancel``. Only sessions mounting
    :class:`_WatchedAdapter` register their connections.
    """
    if not math.isfinite(deadline - time.monotonic()) and cancel is None:
        yield None
        return
    watch = _Watch()
    done = threading.Event()

    def guard():
        while True:
            left = max(deadline - time.monotonic(), 0.0)
            if done.wait(left if cancel is None else min(CANCEL_POLL_S, left)):
                return
            if cancel is not None and cancel.is_set():
                watch.cancelled = True
                break
            if time.monotonic() >= deadline:
                break
        watch.fire()

    thread = threading.Thread(target=guard, name="llm_watchdog", daemon=True)
    _Watch.current.watch = watch
    thread.start()
    try:
        yield watch
    finally:
        done.set()
        _Watch.current.watch = None


class NestedTooDeeply(ValueError):
    """A JSON document nested deeper than the parser can follow."""


def loads(data):
    """``json.loads``, with a document nested too deeply raised as :class:`NestedTooDeeply`.

    The C parser recurses once per level and ends in RecursionError around
    1,000 levels; from a server that is a bad reply like any other.
    """
    try:
        return json.loads(data)
    except RecursionError:
        raise NestedTooDeeply("JSON nested too deeply") from None


def _watched(base):
    class Watched(base):
        def request(self, *args, **kwargs):
            watch = getattr(_Watch.current, "watch", None)
            if watch is not None:
                watch.add(self)
            return super().request(*args, **kwargs)

    Watched.__name__ = Watched.__qualname__ = "Watched" + base.__name__
    return Watched


class _WatchedHTTPPool(urllib3.connectionpool.HTTPConnectionPool):
    ConnectionCls = _watched(urllib3.connection.HTTPConnection)


class _WatchedHTTPSPool(urllib3.connectionpool.HTTPSConnectionPool):
    ConnectionCls = _watched(urllib3.connection.HTTPSConnection)


class _WatchedAdapter(requests.adapters.HTTPAdapter):
    """An HTTPAdapter whose connections register with the attempt's :class:`_Watch`."""

    def init_poolmanager(self, *args, **kwargs):
        super().init_poolmanager(*args, **kwargs)
        self.poolmanager.pool_classes_by_scheme = {"http": _WatchedHTTPPool, "https": _WatchedHTTPSPool}


@dataclass
class _Answer:
    """What one successful exchange returned, before reasoning is split off."""

    content: Optional[str]
    reasoning: Optional[str]
    prompt_tokens: Optional[int]
    completion_tokens: Optional[int]
    model: Optional[str]
    finish_reason: Optional[str]
    pieces: int = 0              # streamed content pieces (about one token each) ...
    writing_s: float = 0.0       # ... and the seconds from the first to the last


# Tokenize endpoints, relative to the server root (base_url without /v1):
# (path, request body, how to read the count from the answer).
def _count_field(data) -> Optional[int]:
    return _int_or_none(data.get("count")) if isinstance(data, dict) else None


def _tokens_field(data) -> Optional[int]:
    toks = data.get("tokens") if isinstance(data, dict) else None
    return len(toks) if isinstance(toks, list) else None


_TOKENIZERS = (
    # llama-cpp-python's server
    ("/extras/tokenize/count", lambda text, model: {"input": text, "model": model}, _count_field),
    # vLLM (answers count, tokens and max_model_len)
    ("/tokenize", lambda text, model: {"model": model, "prompt": text},
     lambda d: _count_field(d) if _count_field(d) is not None else _tokens_field(d)),
    # llama.cpp's server
    ("/tokenize", lambda text, model: {"content": text}, _tokens_field),
)
_NO_TOKENIZER = -1
_TOKEN_CACHE_SIZE = 1024


def _response_format(form: str, schema: dict) -> dict:
    """The ``response_format`` request field for ``form``."""
    if form == "json_schema":
        return {"type": "json_schema", "json_schema": {"name": "answer", "schema": schema}}
    return {"type": "json_object", "schema": schema}


def _root_reason(exc: BaseException) -> str:
    """The innermost cause of a requests / urllib3 error, in one short line."""
    seen = set()
    cur = exc
    while True:
        nxt = getattr(cur, "reason", None) or cur.__cause__ or cur.__context__
        if nxt is None and cur.args and isinstance(cur.args[0], BaseException):
            nxt = cur.args[0]
        if not isinstance(nxt, BaseException) or id(nxt) in seen:
            break
        seen.add(id(cur))
        cur = nxt
    if isinstance(cur, OSError) and cur.strerror:
        return cur.strerror
    text = str(cur) or type(cur).__name__
    # urllib3 prefixes "<connection object at 0x...>: "; the rest is the reason.
    if ">: " in text:
        text = text.split(">: ", 1)[1]
    return text[:200]



class _EventStream:
    """A chat completion assembled from its server-sent events, one line at a time."""

    def __init__(self, where: str, key: str):
        self.where, self.key = where, key
        self.events = 0
        self.done = False
        self._content: List[str] = []
        self._reasoning: List[str] = []
        self._state = _Answer(None, None, None, None, None, None)
        self._first_piece: Optional[float] = None

    def feed(self, line: bytes) -> None:
        """Take one line of the stream; ``done`` turns True at ``data: [DONE]``."""
        if not line.startswith(b"data:"):
            return  # comments, event:, id:, retry: lines
        data = line[5:].strip()
        if data == b"[DONE]":
            self.done = True
            return
        try:
            obj = loads(data)
        except NestedTooDeeply:
            raise LLMError(f"LLM at {self.where} sent an event nested too deeply to read "
                           f"({len(data)} bytes)") from None
        except ValueError:
            raise LLMError(f"LLM at {self.where} sent an event that is not JSON: "
                           f"{_snippet(data, self.key)!r}") from None
        if not isinstance(obj, dict):
            raise LLMError(f"LLM at {self.where} sent an event that is not a JSON object: "
                           f"{_snippet(data, self.key)!r}")
        self.events += 1
        if obj.get("error"):
            err = obj["error"]
            text = _redact(err if isinstance(err, str) else json.dumps(err), self.key)
            n_ctx = _context_error(text)
            if n_ctx >= 0:
                raise ContextLengthError(f"LLM at {self.where} says the prompt does not fit its context "
                                         f"(in its event stream: {_snippet(text)})", n_ctx or None)
            raise LLMError(f"LLM at {self.where} reported an error in its event stream: {_snippet(text)}")
        state = self._state
        if isinstance(obj.get("model"), str) and obj["model"]:
            state.model = obj["model"]
        usage = obj.get("usage")
        if isinstance(usage, dict):
            state.prompt_tokens = _int_or_none(usage.get("prompt_tokens"))
            state.completion_tokens = _int_or_none(usage.get("completion_tokens"))
        choices = obj.get("choices")
        first = choices[0] if isinstance(choices, list) and choices and isinstance(choices[0], dict) else {}
        delta = first.get("delta") if isinstance(first.get("delta"), dict) else first.get("message")
        if isinstance(delta, dict):
            piece = _content_text(delta.get("content"))
            if piece:
                self._content.append(piece)
                self._piece()
            for field in ("reasoning_content", "reasoning"):
                if isinstance(delta.get(field), str) and delta[field]:
                    self._reasoning.append(delta[field])
                    break
        elif isinstance(first.get("text"), str):
            self._content.append(first["text"])
            self._piece()
        if isinstance(first.get("finish_reason"), str):
            state.finish_reason = first["finish_reason"]

    def _piece(self) -> None:
        now = time.monotonic()
        if self._first_piece is None:
            self._first_piece = now
        self._state.pieces += 1
        self._state.writing_s = now - self._first_piece

    def answer(self) -> _Answer:
        """The assembled answer; LLMError when the stream stopped before its end."""
        if self._state.finish_reason is None:
            # Every server we know ends a complete answer with a finish_reason;
            # llama-cpp-python cuts a stream short with a bare [DONE] when
            # another request waits (unless started with --interrupt_requests
            # False), and a dropped connection ends it with nothing.
            raise LLMError(f"LLM reply from {self.where} ended without a finish_reason"
                           + (" ([DONE] came early: another request may have interrupted it)" if self.done
                              else " (the connection closed mid-stream)")
                           + f" after {len(self._content)} piece(s)")
        self._state.content = "".join(self._content)
        self._state.reasoning = "".join(self._reasoning) or None
        return self._state


# -- reading a body ------------------------------------------------------------

#: Bytes asked of the socket per read.
CHUNK = 64 * 1024


class DeadlineError(LLMError):
    """The exchange ran out of time after the request was sent.

    The server may still be working on it (reading the prompt cannot be
    interrupted by a disconnect): the client's caller must not queue
    another long prompt behind it.
    """


class CancelledError(DeadlineError):
    """The caller cancelled the exchange (its plan was cancelled); the server may still be working on it."""


class ServerBusyError(LLMError):
    """Not sent: the server may still be reading a prompt abandoned earlier (a verdict on now, not on the request)."""


def _chunks(resp, deadline: float, *, where: str, read_timeout: float, what: str, quiet: bool = False):
    """The body as it arrives; no read waits past the deadline.

    read1 returns whatever has arrived (at most :data:`CHUNK` bytes); before
    each read the socket's timeout is set to the time left (at most the
    read timeout), so a server dripping a byte just under the read timeout
    still cannot keep the call past its deadline.
    """
    raw = resp.raw
    read1 = getattr(raw, "read1", None)
    sock = _socket_of(resp)
    if read1 is None:
        pieces = resp.iter_content(chunk_size=CHUNK)
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            if quiet:
                return
            raise DeadlineError(f"LLM {what} from {where} was still arriving when the deadline passed")
        try:
            # A response read to its end under "Connection: close" has
            # closed its socket already (fileno -1): then read1 just says b"".
            if sock is not None and sock.fileno() >= 0:
                sock.settimeout(max(min(read_timeout, left), 1e-3))
            chunk = read1(CHUNK, decode_content=True) if read1 is not None else next(pieces, b"")
        except (requests.exceptions.RequestException, urllib3.exceptions.HTTPError, OSError) as exc:
            if quiet:
                return
            if isinstance(exc, (urllib3.exceptions.ReadTimeoutError, TimeoutError,
                                requests.exceptions.Timeout)) or "timed out" in str(exc):
                if time.monotonic() >= deadline - 1e-3:
                    raise DeadlineError(f"LLM {what} from {where} was still arriving when the deadline "
                                        f"passed") from None
                raise DeadlineError(f"LLM {what} from {where} stalled for longer than the read "
                                    f"timeout") from None
            raise LLMError(f"reading the LLM {what} from {where} failed: {_root_reason(exc)}") from None
        if not chunk:
            return
        yield chunk


def read_body(resp, deadline: float, *, where: str, read_timeout: float, limit: int, what: str,
              quiet: bool = False) -> bytes:
    """Up to ``limit`` bytes of the body; LLMError when larger (unless ``quiet``)."""
    declared = resp.headers.get("Content-Length")
    if not quiet and declared is not None and declared.isdigit() and int(declared) > limit:
        raise LLMError(f"LLM {what} from {where} is {int(declared)} bytes, more than "
                       f"max_response_bytes={limit}")
    chunks, size = [], 0
    for chunk in _chunks(resp, deadline, where=where, read_timeout=read_timeout, what=what, quiet=quiet):
        chunks.append(chunk)
        size += len(chunk)
        if size > limit:
            if quiet:
                break
            raise LLMError(f"LLM {what} from {where} exceeds max_response_bytes={limit}")
    return b"".join(chunks)


def read_events(resp, deadline: float, key: str, *, where: str, read_timeout: float, limit: int,
                on_first_event=None) -> _Answer:
    """Assemble a streamed answer from its server-sent events.

    ``on_first_event()`` is called when the first event arrives (the server
    has read the prompt by then), even if the stream fails later.
    """
    stream = _EventStream(where, key)
    size, buf = 0, b""
    first = None
    for chunk in _chunks(resp, deadline, where=where, read_timeout=read_timeout, what="reply"):
        size += len(chunk)
        if size > limit:
            raise LLMError(f"LLM reply from {where} exceeds max_response_bytes={limit}")
        buf += chunk
        while not stream.done:
            nl = buf.find(b"\n")
            if nl < 0:
                break
            line, buf = buf[:nl].rstrip(b"\r"), buf[nl + 1:]
            stream.feed(line)
            if first is None and stream.events:
                first = time.monotonic()
                if on_first_event is not None:
                    on_first_event()
        if stream.done:
            break
    if not stream.done and buf.strip():
        stream.feed(buf.strip())
    if stream.events == 0:
        raise EmptyStream()
    answer = stream.answer()
    # What follows [DONE] is the end of the chunked body; reading it lets
    # the connection be reused instead of closed.
    read_body(resp, min(deadline, time.monotonic() + 0.05), where=where, read_timeout=read_timeout,
              limit=CHUNK, what="reply", quiet=True)
    return answer


class EmptyStream(Exception):
    """The server answered 200 with an event stream that held no event."""


def parse_body(body: bytes, key: str, *, where: str) -> _Answer:
    """The answer in an unstreamed chat-completion body."""
    try:
        data = loads(body)
    except NestedTooDeeply:
        raise LLMError(f"LLM reply from {where} is JSON nested too deeply to read "
                       f"({len(body)} bytes)") from None
    except ValueError:
        raise LLMError(f"LLM reply from {where} is not JSON: {_snippet(body, key)!r}") from None
    if not isinstance(data, dict):
        raise LLMError(f"LLM reply from {where} is JSON but not an object: {_snippet(body, key)!r}")
    choices = data.get("choices")
    if not isinstance(choices, list) or not choices:
        detail = f" (error: {_snippet(str(data['error']), key)})" if data.get("error") else ""
        raise LLMError(f"LLM reply from {where} has no choices{detail}")
    first = choices[0] if isinstance(choices[0], dict) else {}
    message = first.get("message") if isinstance(first.get("message"), dict) else {}
    text = _content_text(message.get("content"))
    if text is None and isinstance(first.get("text"), str):
        text = first["text"]  # completion-style servers
    reasoning = next((message[f] for f in ("reasoning_content", "reasoning")
                      if isinstance(message.get(f), str) and message[f]), None)
    finish = first.get("finish_reason") if isinstance(first.get("finish_reason"), str) else None
    usage = data.get("usage") if isinstance(data.get("usage"), dict) else {}
    model = data.get("model") if isinstance(data.get("model"), str) and data.get("model") else None
    return _Answer(text, reasoning, _int_or_none(usage.get("prompt_tokens")),
                   _int_or_none(usage.get("completion_tokens")), model, finish)
