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
"""

from __future__ import annotations

import http.server
import json
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

__all__ = ["Reply", "Recorded", "LLMServer", "chat_reply", "free_port"]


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
        Seconds to wait before answering.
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


class LLMServer:
    """Scripted chat-completions server; use as a context manager.

    Parameters
    ----------
    replies : iterable of Reply or dict
        The script; a dict is shorthand for ``Reply(body=dict)``.
    """

    def __init__(self, replies=()):
        # Reentrant: a wait_until predicate reads the properties, which lock too.
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)
        self._open = 0
        self._script: List[Reply] = []
        self._requests: List[Recorded] = []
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
    def remaining(self) -> int:
        """Scripted replies not used yet."""
        with self._lock:
            return len(self._script)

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

    def _next(self, rec: Recorded) -> Reply:
        with self._lock:
            self._requests.append(rec)
            self._changed.notify_all()
            if self._script:
                return self._script.pop(0)
        return Reply(500, {"error": {"message": "LLMServer: no scripted reply left"}})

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

            def _serve(self):
                length = int(self.headers.get("Content-Length") or 0)
                body = self.rfile.read(length) if length else b""
                rec = Recorded(self.command, self.path, {k.lower(): v for k, v in self.headers.items()}, body)
                reply = owner._next(rec)
                if reply.delay and owner._stop.wait(reply.delay):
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
                data = reply.payload()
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
                    if piece:
                        self.wfile.write(piece)
                        self.wfile.flush()
                    if reply.chunk_delay and i < n - 1 and owner._stop.wait(reply.chunk_delay):
                        self.close_connection = True
                        return

            do_POST = do_GET = _serve

        return Handler
