"""A scripted OpenAI-compatible HTTP server on 127.0.0.1, for tests.

Not a test module: tests import it (pytest puts ``test/`` on ``sys.path``)::

    from llm_server import LLMServer, Reply, chat_reply

    with LLMServer([Reply(500), Reply(body=chat_reply("Generated Path: [[0, 0]]"))]) as server:
        client = LLMClient(LLMConfig(server.url, "m"))
        ...
        assert server.requests[1].json["model"] == "m"

Each request takes the next scripted :class:`Reply` in order; once the
script is used up the server answers HTTP 500 with a JSON error, so a test
that asks more often than it planned fails loudly. Every request is
recorded (path, headers, body). The server runs in a daemon thread on a
free port; leaving the ``with`` block stops it and wakes any reply that is
still sleeping out its ``delay`` or waiting for its ``gate``.

:attr:`LLMServer.open_connections` counts the client connections the server
still holds open (keep-alive included), so a test can see a client close
its session; :meth:`LLMServer.wait_until` waits, bounded, for such a state.

It speaks like llama-cpp-python's server where a test needs it:

* a request with ``"stream": true`` gets a chat-completion body as
  server-sent events (``data: {...chat.completion.chunk...}`` lines, then
  ``data: [DONE]``), with ``chunks`` content pieces ``chunk_delay`` apart;
  a client that disconnects mid-stream is counted in
  :attr:`LLMServer.cancelled` and the stream stops (as the real server
  stops generating);
* ``refuse_formats`` answers those ``response_format`` forms with the
  recorded HTTP 500 validation error (``json_schema`` for llama-cpp-python)
  without using a scripted reply;
* ``n_ctx`` answers a prompt longer than that (in words) with the recorded
  context-length 400, or, streamed, with 200 and an empty event stream;
* ``tokenizer=True`` serves ``/extras/tokenize/count`` (words as tokens);
  otherwise tokenize paths answer 404. Tokenize calls never use the script
  and are recorded in :attr:`LLMServer.tokenize_requests`, not ``requests``;
  ``tokenizer_delay`` seconds pass before each tokenize answer;
  ``tokenizer_drip`` sends each tokenize answer (status line and headers
  included) one byte that many seconds apart, and ``tokenizer_close``
  answers with ``Connection: close`` (an HTTP/1.0-style server);
  ``tokenizer_body`` (bytes) is sent as every tokenize answer's 200 body;
* ``Reply(drip=s)`` sends the body one byte every ``s`` seconds;
* the planner's calibration probe (``llm_memory.CALIBRATION_PROMPT``) is
  answered like a fast server would, without using the script: twelve
  numbers in twelve pieces ``probe_piece_s`` apart after ``probe_delay``
  seconds (a refused ``response_format`` is refused as for any request); it
  is recorded in :attr:`LLMServer.probe_requests`, not ``requests``;
  ``probe=False`` leaves it to the script;
* ``serial=True`` serves one chat request at a time, like a single-slot
  model server: an unstreamed reply a client abandoned still holds the slot
  for its whole ``delay``.

The recorded bodies live in ``test/fixtures/llm/``.
"""

from __future__ import annotations

import http
import http.server
import json
import pathlib
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, List, Optional

from illm_planner.guidance.llm_memory import CALIBRATION_PROMPT

__all__ = ["Reply", "Recorded", "LLMServer", "chat_reply", "free_port", "fixture", "sse_events",
           "prompt_words"]

FIXTURES = pathlib.Path(__file__).resolve().parent / "fixtures" / "llm"


def fixture(name: str):
    """A recorded real-server exchange from ``test/fixtures/llm/<name>.json``."""
    return json.loads((FIXTURES / f"{name}.json").read_text())


def prompt_words(messages) -> int:
    """The fake tokenizer: whitespace-separated words over all message contents."""
    return sum(len(str(m.get("content", "")).split()) for m in messages or () if isinstance(m, dict))


def sse_events(body: dict, pieces: int = 1, include_usage: bool = False) -> List[dict]:
    """The chat.completion.chunk events llama-cpp-python streams for a chat-completion ``body``.

    One role event, the content in ``pieces`` parts, one event carrying the
    finish_reason, and (only when ``include_usage``) an OpenAI-style final
    event with ``usage`` and no choices.
    """
    choice = body["choices"][0]
    message = choice.get("message") or {}
    content = message.get("content") or ""
    if isinstance(content, list):
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    base = {"id": body.get("id", "chatcmpl-test"), "model": body.get("model", "test-model"),
            "created": body.get("created", 0), "object": "chat.completion.chunk"}

    def chunk(delta, finish=None):
        return {**base, "choices": [{"index": 0, "delta": delta, "logprobs": None, "finish_reason": finish}]}

    events = [chunk({"role": "assistant"})]
    for key in ("reasoning_content", "reasoning"):
        if message.get(key):
            events.append(chunk({key: message[key]}))
    n = max(1, pieces)
    step = -(-len(content) // n) if content else 0
    for i in range(n):
        if content[i * step:(i + 1) * step]:
            events.append(chunk({"content": content[i * step:(i + 1) * step]}))
    events.append(chunk({}, choice.get("finish_reason")))
    if include_usage and body.get("usage"):
        events.append({**base, "choices": [], "usage": body["usage"]})
    return events


def chat_reply(text: Optional[str], *, model: str = "test-model", prompt_tokens: Optional[int] = 12,
               completion_tokens: Optional[int] = 7, finish_reason: str = "stop") -> dict:
    """A chat-completions JSON object whose first choice says ``text``.

    ``prompt_tokens`` / ``completion_tokens`` of None leave ``usage`` out.
    """
    body = {
        "id": "chatcmpl-test",
        "object": "chat.completion",
        "created": 0,
        "model": model,
        "choices": [{"index": 0, "message": {"role": "assistant", "content": text},
                     "finish_reason": finish_reason}],
    }
    if prompt_tokens is not None or completion_tokens is not None:
        body["usage"] = {"prompt_tokens": prompt_tokens, "completion_tokens": completion_tokens,
                         "total_tokens": (prompt_tokens or 0) + (completion_tokens or 0)}
    return body


@dataclass
class Reply:
    """One scripted answer.

    Attributes
    ----------
    status : int
        HTTP status.
    body : dict, list, str, bytes or None
        dict / list are sent as JSON; None sends a JSON error object for
        status >= 400 and an empty body otherwise.
    headers : dict
        Extra response headers (e.g. ``{"Retry-After": "1"}``).
    delay : float
        Seconds to wait before answering; a client that hangs up meanwhile
        ends the wait (as a real server stops working on a dropped request).
    chunks : int
        Send the body in this many pieces ...
    chunk_delay : float
        ... with this many seconds between them (a slow, trickling server).
    content_length : bool
        When False, send no Content-Length and end the body by closing the
        connection, so the client cannot know the size in advance.
    hang_up : bool
        Close the connection without answering at all.
    gate : threading.Event or None
        Answer only once this event is set (after ``delay``), so a test
        decides when a call in flight may finish; waits at most
        ``gate_timeout`` seconds, then hangs up.
    gate_timeout : float
    stream : bool or None
        None: a 200 chat-completion body is streamed as server-sent events
        when the request asks for ``stream``; False: always one JSON body (a
        server that ignores ``stream``); True: always events.
    events : list or None
        Explicit server-sent events (dicts sent as JSON, str / bytes as they
        are), instead of the ones derived from ``body``; ``[DONE]`` follows
        unless ``done`` is False.
    done : bool
    drip : float
        When > 0, send the reply one byte at a time, this many seconds apart
        (an unstreamed reply drips its status line and headers too).
    """

    status: int = 200
    body: Any = None
    headers: Dict[str, str] = field(default_factory=dict)
    delay: float = 0.0
    chunks: int = 1
    chunk_delay: float = 0.0
    content_length: bool = True
    hang_up: bool = False
    gate: Optional[threading.Event] = None
    gate_timeout: float = 60.0
    stream: Optional[bool] = None
    events: Optional[list] = None
    done: bool = True
    drip: float = 0.0

    def payload(self) -> bytes:
        if isinstance(self.body, bytes):
            return self.body
        if isinstance(self.body, str):
            return self.body.encode("utf-8")
        if self.body is None:
            if self.status >= 400:
                return json.dumps({"error": {"message": f"scripted status {self.status}"}}).encode()
            return b""
        return json.dumps(self.body).encode("utf-8")


@dataclass
class Recorded:
    """One request the server received."""

    method: str
    path: str
    headers: Dict[str, str]  # keys lower-cased
    body: bytes

    @property
    def json(self):
        """The body parsed as JSON, or None when it is not JSON."""
        try:
            return json.loads(self.body)
        except ValueError:
            return None


def free_port() -> int:
    """A loopback port nothing listens on (bound once, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def handle_error(self, request, client_address):
        # Clients in these tests hang up on purpose (timeouts, size caps);
        # the resulting broken pipes are expected, not failures.
        pass


def _client_gone(connection: socket.socket) -> bool:
    """The client closed its side of ``connection`` (EOF waiting to be read); safe from any thread."""
    try:
        return connection.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
    except (BlockingIOError, InterruptedError):
        return False
    except OSError:
        return True


class LLMServer:
    """Scripted chat-completions server; use as a context manager.

    Parameters
    ----------
    replies : iterable of Reply or dict
        The script; a dict is shorthand for ``Reply(body=dict)``.
    """

    def __init__(self, replies=(), *, refuse_formats: Iterable[str] = (), n_ctx: Optional[int] = None,
                 tokenizer: bool = False, serial: bool = False, tokenizer_delay: float = 0.0,
                 tokenizer_drip: float = 0.0, tokenizer_close: bool = False,
                 tokenizer_body: Optional[bytes] = None, probe: bool = True, probe_delay: float = 0.0,
                 probe_piece_s: float = 0.001):
        # Reentrant: a wait_until predicate reads the properties, which lock too.
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)
        self._open = 0
        self._cancelled = 0
        self._in_flight: List[socket.socket] = []  # connections of chat requests being answered
        self._max_in_flight = 0
        self.refuse_formats = set(refuse_formats)
        self.n_ctx = n_ctx
        self.tokenizer = tokenizer
        self.tokenizer_delay = tokenizer_delay
        self.tokenizer_drip = tokenizer_drip
        self.tokenizer_close = tokenizer_close
        self.tokenizer_body = tokenizer_body
        self._slot = threading.Lock() if serial else None
        self._script: List[Reply] = []
        self._requests: List[Recorded] = []
        self._tokenize_requests: List[Recorded] = []
        self._probe_requests: List[Recorded] = []
        self.probe, self.probe_delay, self.probe_piece_s = probe, probe_delay, probe_piece_s
        self._stop = threading.Event()
        self._server: Optional[_Server] = None
        self._thread: Optional[threading.Thread] = None
        self.push(*replies)

    # -- script and records ----------------------------------------------------
    def push(self, *replies) -> None:
        """Append replies to the script."""
        with self._lock:
            self._script.extend(r if isinstance(r, Reply) else Reply(body=r) for r in replies)

    @property
    def requests(self) -> List[Recorded]:
        """A snapshot of the requests received so far."""
        with self._lock:
            return list(self._requests)

    @property
    def tokenize_requests(self) -> List[Recorded]:
        """A snapshot of the tokenize requests received so far."""
        with self._lock:
            return list(self._tokenize_requests)

    @property
    def cancelled(self) -> int:
        """Streamed replies the client hung up on before they were complete."""
        with self._lock:
            return self._cancelled

    @property
    def remaining(self) -> int:
        """Scripted replies not used yet."""
        with self._lock:
            return len(self._script)

    @property
    def max_in_flight(self) -> int:
        """Most chat requests worked on at once since :meth:`reset_max_in_flight`.

        Counted when a request arrives: it and every earlier one neither
        answered nor hung up on by its client.
        """
        with self._lock:
            return self._max_in_flight

    def reset_max_in_flight(self) -> None:
        """Start :attr:`max_in_flight` again (from zero)."""
        with self._lock:
            self._max_in_flight = 0

    def _chat_begins(self, connection) -> None:
        with self._changed:
            live = sum(not _client_gone(c) for c in self._in_flight) + 1
            self._in_flight.append(connection)
            self._max_in_flight = max(self._max_in_flight, live)

    def _chat_ends(self, connection) -> None:
        with self._changed:
            self._in_flight.remove(connection)

    @property
    def open_connections(self) -> int:
        """Client connections currently open on the server side."""
        with self._lock:
            return self._open

    def wait_until(self, pred, timeout: float) -> bool:
        """Wait at most ``timeout`` seconds for ``pred(server)`` to hold; its last value.

        ``pred`` is re-checked whenever a request arrives or a connection
        opens or closes.
        """
        with self._changed:
            return bool(self._changed.wait_for(lambda: pred(self), timeout))

    def _connection(self, delta: int) -> None:
        with self._changed:
            self._open += delta
            self._changed.notify_all()

    def _probe(self, rec: Recorded) -> Optional[Reply]:
        """The answer to the planner's calibration probe, or None when ``rec`` is not one."""
        body = rec.json if isinstance(rec.json, dict) else {}
        messages = body.get("messages") if isinstance(body.get("messages"), list) else []
        if not (self.probe and any(isinstance(m, dict) and CALIBRATION_PROMPT in str(m.get("content"))
                                   for m in messages)):
            return None
        self._probe_requests.append(rec)
        self._changed.notify_all()
        numbers = json.dumps({"numbers": list(range(100, 112))})
        return self._special(rec) or Reply(body=chat_reply(numbers), chunks=12, chunk_delay=self.probe_piece_s,
                                           delay=self.probe_delay)

    @property
    def probe_requests(self) -> List[Recorded]:
        """Calibration probes received (answered without the script)."""
        with self._lock:
            return list(self._probe_requests)

    def _next(self, rec: Recorded) -> Reply:
        with self._lock:
            probe = self._probe(rec)
            if probe is not None:
                return probe
            self._requests.append(rec)
            self._changed.notify_all()
            special = self._special(rec)
            if special is not None:
                return special
            if self._script:
                return self._script.pop(0)
        return Reply(500, {"error": {"message": "LLMServer: no scripted reply left"}})

    def _special(self, rec: Recorded) -> Optional[Reply]:
        """The dialect's own answer to ``rec`` (a refusal, a context overflow), or None."""
        body = rec.json if isinstance(rec.json, dict) else {}
        fmt = body.get("response_format")
        if isinstance(fmt, dict):
            form = "json_object_schema" if fmt.get("type") == "json_object" and "schema" in fmt else fmt.get("type")
            if form in self.refuse_formats or fmt.get("type") in self.refuse_formats:
                return Reply(500, fixture("json_schema_refused")["body"], stream=False)
        if self.n_ctx is not None:
            words = prompt_words(body.get("messages"))
            if words >= self.n_ctx:
                if body.get("stream"):
                    # What llama-cpp-python does: 200, event-stream headers, no event.
                    return Reply(events=[], done=False, stream=True)
                err = fixture("context_overflow")["body"]
                max_tokens = body.get("max_tokens") or 0
                err = json.loads(json.dumps(err).replace("2048", str(self.n_ctx))
                                 .replace("6096", str(words + max_tokens)).replace("6032", str(words))
                                 .replace("64 in the completion", f"{max_tokens} in the completion"))
                return Reply(400, err, stream=False)
        return None

    def _tokenize(self, rec: Recorded):
        with self._lock:
            self._tokenize_requests.append(rec)
            self._changed.notify_all()
        if self.tokenizer_delay:
            self._stop.wait(self.tokenizer_delay)
        if self.tokenizer_body is not None:
            return 200, self.tokenizer_body
        body = rec.json if isinstance(rec.json, dict) else {}
        if self.tokenizer and rec.path == "/extras/tokenize/count" and isinstance(body.get("input"), str):
            return 200, {"count": len(body["input"].split())}
        return 404, {"detail": "Not Found"}

    def _cancel(self) -> None:
        with self._changed:
            self._cancelled += 1
            self._changed.notify_all()

    # -- lifecycle ---------------------------------------------------------------
    @property
    def port(self) -> int:
        return self._server.server_address[1]

    @property
    def url(self) -> str:
        """Base URL to give the client (``.../v1``)."""
        return f"http://127.0.0.1:{self.port}/v1"

    def __enter__(self) -> "LLMServer":
        self._server = _Server(("127.0.0.1", 0), self._handler_class())
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
                                        name="LLMServer", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5)

    def _handler_class(self):
        owner = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, format, *args):  # noqa: A002 - stdlib signature
                pass

            def setup(self):
                super().setup()
                owner._connection(+1)

            def finish(self):
                try:
                    super().finish()
                finally:
                    owner._connection(-1)

            def _send_json(self, status, obj):
                data = obj if isinstance(obj, bytes) else json.dumps(obj).encode()
                if owner.tokenizer_drip > 0:
                    phrase = http.HTTPStatus(status).phrase
                    head = (f"HTTP/1.1 {status} {phrase}\r\nContent-Type: application/json\r\n"
                            f"Content-Length: {len(data)}\r\nConnection: close\r\n\r\n")
                    self.close_connection = True
                    self._write(head.encode() + data, owner.tokenizer_drip)
                    return
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                if owner.tokenizer_close:
                    self.send_header("Connection", "close")
                self.end_headers()
                self.wfile.write(data)

            def _serve(self):
                length = int(self.headers.get("Content-Length") or 0)
                body = self.rfile.read(length) if length else b""
                rec = Recorded(self.command, self.path, {k.lower(): v for k, v in self.headers.items()}, body)
                if "tokenize" in self.path:
                    self._send_json(*owner._tokenize(rec))
                    return
                reply = owner._next(rec)
                owner._chat_begins(self.connection)
                try:
                    if owner._slot is None:
                        self._answer(rec, reply)
                        return
                    with owner._slot:
                        self._answer(rec, reply)
                finally:
                    owner._chat_ends(self.connection)

            def _wait(self, seconds: float) -> bool:
                """Wait ``seconds``; True when the server stops or the client hangs up first."""
                deadline = time.monotonic() + seconds
                while True:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return False
                    if owner._stop.wait(min(0.05, left)) or _client_gone(self.connection):
                        return True

            def _write(self, data: bytes, drip: float) -> bool:
                """Send ``data`` (byte by byte when dripping); False when the client left."""
                try:
                    if drip <= 0:
                        self.wfile.write(data)
                        self.wfile.flush()
                        return True
                    for i in range(len(data)):
                        self.wfile.write(data[i:i + 1])
                        self.wfile.flush()
                        if owner._stop.wait(drip):
                            return False
                    return True
                except (BrokenPipeError, ConnectionResetError, ConnectionAbortedError):
                    return False

            def _stream(self, rec: Recorded, reply: Reply) -> None:
                req = rec.json if isinstance(rec.json, dict) else {}
                if reply.events is not None:
                    events = list(reply.events)
                else:
                    usage = bool((req.get("stream_options") or {}).get("include_usage"))
                    events = sse_events(reply.body, reply.chunks, include_usage=usage)
                self.send_response(200)
                for k, v in {"Content-Type": "text/event-stream; charset=utf-8", "Cache-Control": "no-store",
                             **reply.headers}.items():
                    self.send_header(k, v)
                self.send_header("Transfer-Encoding", "chunked")
                self.end_headers()
                lines = [e if isinstance(e, bytes) else (e if isinstance(e, str) else json.dumps(e)).encode()
                         for e in events]
                frames = [(line if line.startswith((b":", b"data:")) else b"data: " + line) + b"\r\n\r\n"
                          for line in lines]
                if reply.done:
                    frames.append(b"data: [DONE]\r\n\r\n")
                for i, frame in enumerate(frames):
                    chunk = b"%x\r\n%s\r\n" % (len(frame), frame)
                    if not self._write(chunk, reply.drip):
                        owner._cancel()
                        self.close_connection = True
                        return
                    if reply.chunk_delay and i < len(frames) - 1 and owner._stop.wait(reply.chunk_delay):
                        self.close_connection = True
                        return
                if not self._write(b"0\r\n\r\n", 0.0):
                    owner._cancel()
                    self.close_connection = True

            def _answer(self, rec: Recorded, reply: Reply):
                if reply.delay and self._wait(reply.delay):
                    self.close_connection = True
                    return
                if reply.gate is not None:
                    # Polled so that stopping the server also ends the wait.
                    deadline = time.monotonic() + reply.gate_timeout
                    while not reply.gate.wait(0.05):
                        if owner._stop.is_set() or time.monotonic() > deadline:
                            self.close_connection = True
                            return
                if reply.hang_up:
                    self.close_connection = True
                    return
                req = rec.json if isinstance(rec.json, dict) else {}
                chat = isinstance(reply.body, dict) and isinstance(reply.body.get("choices"), list) \
                    and reply.body["choices"] and reply.status == 200
                if reply.stream or reply.events is not None or (
                        reply.stream is None and chat and req.get("stream") is True):
                    self._stream(rec, reply)
                    return
                data = reply.payload()
                if reply.drip > 0:
                    # Status line and headers drip too: a client must bound
                    # its wait for them as well as for the body.
                    known = reply.status in http.HTTPStatus._value2member_map_
                    phrase = http.HTTPStatus(reply.status).phrase if known else ""
                    head = [f"HTTP/1.1 {reply.status} {phrase}", "Content-Type: application/json",
                            f"Content-Length: {len(data)}", "Connection: close"]
                    head += [f"{k}: {v}" for k, v in reply.headers.items()]
                    self.close_connection = True
                    self._write(("\r\n".join(head) + "\r\n\r\n").encode() + data, reply.drip)
                    return
                self.send_response(reply.status)
                headers = {"Content-Type": "application/json", **reply.headers}
                for k, v in headers.items():
                    self.send_header(k, v)
                if reply.content_length:
                    self.send_header("Content-Length", str(len(data)))
                else:
                    self.send_header("Connection", "close")
                    self.close_connection = True
                self.end_headers()
                n = max(1, reply.chunks)
                step = -(-len(data) // n) if data else 0
                for i in range(n):
                    piece = data[i * step:(i + 1) * step]
                    if piece and not self._write(piece, reply.drip):
                        self.close_connection = True
                        return
                    if reply.chunk_delay and i < n - 1 and owner._stop.wait(reply.chunk_delay):
                        self.close_connection = True
                        return

            do_POST = do_GET = _serve

        return Handler
