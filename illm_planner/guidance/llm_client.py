"""A small client for OpenAI-compatible chat-completion servers.

vLLM, Ollama (``/v1``), the llama.cpp server, LM Studio and hosted APIs all
answer ``POST {base_url}/chat/completions``; this client speaks only that
endpoint. What it adds over a bare ``requests.post``:

* explicit ``(connect, read)`` timeouts and one total deadline per call, so
  retries and a server trickling bytes can never hold a planner for longer
  than it budgeted;
* retries with exponential backoff on connection failures, HTTP 429 and
  5xx, honouring ``Retry-After`` up to a cap;
* a cap on the reply size, enforced while streaming, so a misbehaving
  server cannot exhaust memory;
* one :class:`~illm_planner.core.errors.LLMError` for every failure, its message
  naming the reason (timeout, HTTP status, bad JSON, no choices, ...);
* the API key is read from an environment variable at request time and
  only ever placed in the ``Authorization`` header: it is not stored on the
  client and never appears in a repr, log record or error message.

No ROS here: the node and the CLI wrap this client.
"""

from __future__ import annotations

import email.utils
import json
import logging
import math
import os
import time
import urllib.parse
from dataclasses import dataclass
from typing import List, Optional, Sequence

import requests
import urllib3

from ..core.errors import ConfigError, InputError, LLMError

__all__ = ["LLMConfig", "LLMReply", "LLMClient"]

log = logging.getLogger(__name__)

#: Bytes of an error reply quoted in the exception message.
_SNIPPET = 300
_CHUNK = 64 * 1024


def _sleep(seconds: float) -> None:
    """Wait between attempts (a seam tests replace to record the delays)."""
    time.sleep(seconds)


def _redact_url(url: str) -> str:
    """``url`` without any ``user:password@`` part."""
    parts = urllib.parse.urlsplit(url)
    if parts.username is None and parts.password is None:
        return url
    host = parts.hostname or ""
    if parts.port is not None:
        host = f"{host}:{parts.port}"
    return urllib.parse.urlunsplit((parts.scheme, "***@" + host, parts.path, parts.query, parts.fragment))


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
        Deadline for one :meth:`LLMClient.complete` call, retries and
        waits included; None means only the per-attempt timeouts apply.

    Raises
    ------
    ConfigError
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

    def __post_init__(self):
        if not isinstance(self.base_url, str):
            raise ConfigError(f"LLM base_url must be a string, got {type(self.base_url).__name__}")
        parts = urllib.parse.urlsplit(self.base_url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ConfigError(f"LLM base_url must be an http:// or https:// URL with a host, "
                              f"got {_redact_url(self.base_url)!r}")
        if not isinstance(self.model, str) or not self.model.strip():
            raise ConfigError(f"LLM model must be a non-empty string, got {self.model!r}")

        def number(name, lo, hi=math.inf, lo_open=False):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
                and (v > lo if lo_open else v >= lo) and v <= hi
            if not ok:
                bound = f"> {lo}" if lo_open else f">= {lo}"
                raise ConfigError(f"LLM {name} must be a finite number {bound}"
                                  + (f" and <= {hi}" if hi != math.inf else "") + f", got {v!r}")

        def integer(name, lo):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ConfigError(f"LLM {name} must be an integer >= {lo}, got {v!r}")

        number("temperature", 0.0, 2.0)
        integer("max_tokens", 1)
        number("connect_timeout", 0.0, lo_open=True)
        number("read_timeout", 0.0, lo_open=True)
        integer("retries", 0)
        number("backoff", 0.0)
        integer("max_response_bytes", 1)
        number("retry_after_cap", 0.0)
        if self.total_timeout is not None:
            number("total_timeout", 0.0, lo_open=True)
        if not isinstance(self.api_key_env, str) or not self.api_key_env:
            raise ConfigError(f"LLM api_key_env must name an environment variable, got {self.api_key_env!r}")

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
                f"total_timeout={self.total_timeout})")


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
    """

    text: str
    latency_s: float
    prompt_tokens: Optional[int]
    completion_tokens: Optional[int]
    model: str
    finish_reason: Optional[str] = None
    attempts: int = 1


class _Retryable(Exception):
    """An attempt failed in a way another attempt may fix."""

    def __init__(self, reason: str, retry_after: Optional[float] = None):
        super().__init__(reason)
        self.reason = reason
        self.retry_after = retry_after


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
    return int(v) if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else None


def _snippet(body: bytes) -> str:
    text = body[:_SNIPPET].decode("utf-8", errors="replace").strip()
    return text + ("..." if len(body) > _SNIPPET else "")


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
    its own client, or serialise calls.

    Examples
    --------
    >>> client = LLMClient(LLMConfig("http://127.0.0.1:11434/v1", "qwen2.5:32b"))  # doctest: +SKIP
    >>> client.complete(build_messages(query, examples)).text  # doctest: +SKIP
    """

    def __init__(self, config: LLMConfig, session: Optional[requests.Session] = None):
        if not isinstance(config, LLMConfig):
            raise ConfigError(f"LLMClient needs an LLMConfig, got {type(config).__name__}")
        self.config = config
        self._own_session = session is None
        self._session = session if session is not None else requests.Session()

    def __repr__(self) -> str:
        return f"LLMClient(url={_redact_url(self.config.url)!r}, model={self.config.model!r})"

    def close(self) -> None:
        """Close the session if this client created it."""
        if self._own_session:
            self._session.close()

    def __enter__(self) -> "LLMClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- public ----------------------------------------------------------------
    def complete(self, messages: Sequence[dict], *, timeout: Optional[float] = None) -> LLMReply:
        """Send chat messages and return the assistant's answer.

        Parameters
        ----------
        messages : sequence of dict
            OpenAI chat messages (``role``, ``content``), e.g. from
            :func:`illm_planner.guidance.prompt.build_messages`.
        timeout : float, optional
            Deadline for this call in seconds, replacing
            ``config.total_timeout``.

        Returns
        -------
        LLMReply

        Raises
        ------
        LLMError
            Connection failed or timed out, HTTP error status (after the
            retries for 429 / 5xx), reply too large, not JSON, without
            choices or without text, or the deadline passed.
        InputError
            When ``messages`` is malformed.
        """
        cfg = self.config
        payload = {"model": cfg.model, "messages": _check_messages(messages),
                   "temperature": cfg.temperature, "max_tokens": cfg.max_tokens, "stream": False}
        budget = cfg.total_timeout if timeout is None else float(timeout)
        if budget is not None and not (math.isfinite(budget) and budget > 0):
            raise InputError(f"LLM call timeout must be a finite number > 0, got {timeout!r}")
        key = os.environ.get(cfg.api_key_env, "").strip()
        if key and not (key.isascii() and key.isprintable() and " " not in key):
            # http.client would fail with an encoding error deep inside; the
            # message names the variable, never its value.
            raise LLMError(f"the API key in ${cfg.api_key_env} has characters an HTTP header cannot carry")
        t0 = time.monotonic()
        deadline = math.inf if budget is None else t0 + budget
        where = _redact_url(cfg.url)
        attempt = 0
        while True:
            attempt += 1
            try:
                try:
                    reply = self._attempt(payload, key, deadline, attempt)
                except _Retryable as exc:
                    if key:
                        exc.reason = exc.reason.replace(key, "***")
                    if attempt > cfg.retries:
                        raise LLMError(f"LLM request to {where} failed after {attempt} attempt(s): "
                                       f"{exc.reason}") from None
                    delay = exc.retry_after if exc.retry_after is not None else cfg.backoff * 2 ** (attempt - 1)
                    if time.monotonic() + delay >= deadline:
                        raise LLMError(f"LLM request to {where} failed after {attempt} attempt(s): "
                                       f"{exc.reason}; the next retry (in {delay:.2f} s) would pass the "
                                       f"{budget:g} s deadline") from None
                    log.warning("LLM attempt %d to %s failed (%s); retrying in %.2f s",
                                attempt, where, exc.reason, delay)
                    _sleep(delay)
                    continue
            except LLMError as exc:
                if key and key in str(exc):
                    # A server may echo request data in an error body.
                    raise LLMError(str(exc).replace(key, "***")) from None
                raise
            latency = time.monotonic() - t0
            text, prompt_tokens, completion_tokens, model, finish = reply
            log.debug("LLM reply from %s in %.3f s (%d attempt(s), %s prompt / %s completion tokens)",
                      where, latency, attempt, prompt_tokens, completion_tokens)
            return LLMReply(text=text, latency_s=latency, prompt_tokens=prompt_tokens,
                            completion_tokens=completion_tokens, model=model, finish_reason=finish,
                            attempts=attempt)

    # -- one HTTP exchange -----------------------------------------------------
    def _attempt(self, payload: dict, key: str, deadline: float, attempt: int):
        cfg = self.config
        where = _redact_url(cfg.url)
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise LLMError(f"LLM request to {where} ran out of time: the deadline passed "
                           f"before attempt {attempt}")
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if key:
            headers["Authorization"] = f"Bearer {key}"
        timeouts = (min(cfg.connect_timeout, remaining), min(cfg.read_timeout, remaining))
        log.debug("LLM attempt %d: POST %s (timeouts %.2f / %.2f s)", attempt, where, *timeouts)
        try:
            resp = self._session.post(cfg.url, json=payload, headers=headers, timeout=timeouts, stream=True)
        except requests.exceptions.ConnectTimeout:
            raise _Retryable(f"could not connect within {timeouts[0]:.3g} s") from None
        except requests.exceptions.ReadTimeout:
            # Not retried: the server is most likely still generating, and a
            # second request would only queue behind the first.
            raise LLMError(f"LLM at {where} sent no reply within the read timeout of "
                           f"{timeouts[1]:.3g} s") from None
        except requests.exceptions.ConnectionError as exc:
            raise _Retryable(f"connection failed ({_root_reason(exc)})") from None
        except requests.exceptions.RequestException as exc:
            raise LLMError(f"LLM request to {where} failed: {type(exc).__name__}: {_root_reason(exc)}") from None
        with resp:
            status = resp.status_code
            if status == 429 or status >= 500:
                body = self._read(resp, deadline, limit=_SNIPPET + 1, what="error reply", quiet=True)
                raise _Retryable(f"HTTP {status} {resp.reason or ''}".rstrip() + (f": {_snippet(body)}" if body else ""),
                                 _retry_after(resp.headers.get("Retry-After"), cfg.retry_after_cap))
            if not 200 <= status < 300:
                body = self._read(resp, deadline, limit=_SNIPPET + 1, what="error reply", quiet=True)
                raise LLMError(f"LLM at {where} answered HTTP {status} {resp.reason or ''}".rstrip()
                               + (f": {_snippet(body)}" if body else ""))
            body = self._read(resp, deadline, limit=cfg.max_response_bytes, what="reply")
        return self._parse(body)

    def _read(self, resp, deadline: float, *, limit: int, what: str, quiet: bool = False) -> bytes:
        """Up to ``limit`` bytes of the body; LLMError when larger (unless ``quiet``)."""
        where = _redact_url(self.config.url)
        declared = resp.headers.get("Content-Length")
        if not quiet and declared is not None and declared.isdigit() and int(declared) > limit:
            raise LLMError(f"LLM {what} from {where} is {int(declared)} bytes, more than "
                           f"max_response_bytes={limit}")
        # read1 returns whatever has arrived (at most _CHUNK bytes), so the
        # deadline is checked while a server trickles a body; iter_content
        # would block until a whole chunk or the end arrived.
        raw = resp.raw
        read1 = getattr(raw, "read1", None)
        pieces = iter(lambda: read1(_CHUNK, decode_content=True), b"") if read1 is not None \
            else resp.iter_content(chunk_size=_CHUNK)
        chunks, size = [], 0
        try:
            for chunk in pieces:
                chunks.append(chunk)
                size += len(chunk)
                if size > limit:
                    if quiet:
                        break
                    raise LLMError(f"LLM {what} from {where} exceeds max_response_bytes={limit}")
                if time.monotonic() > deadline:
                    raise LLMError(f"LLM {what} from {where} was still arriving when the deadline passed")
        except (requests.exceptions.RequestException, urllib3.exceptions.HTTPError, OSError) as exc:
            if quiet:
                return b"".join(chunks)
            if isinstance(exc, (urllib3.exceptions.ReadTimeoutError, TimeoutError)):
                raise LLMError(f"LLM {what} from {where} stalled for longer than the read timeout") from None
            raise LLMError(f"reading the LLM {what} from {where} failed: {_root_reason(exc)}") from None
        return b"".join(chunks)

    def _parse(self, body: bytes):
        where = _redact_url(self.config.url)
        try:
            data = json.loads(body)
        except ValueError:
            raise LLMError(f"LLM reply from {where} is not JSON: {_snippet(body)!r}") from None
        if not isinstance(data, dict):
            raise LLMError(f"LLM reply from {where} is JSON but not an object: {_snippet(body)!r}")
        choices = data.get("choices")
        if not isinstance(choices, list) or not choices:
            detail = f" (error: {str(data['error'])[:_SNIPPET]})" if data.get("error") else ""
            raise LLMError(f"LLM reply from {where} has no choices{detail}")
        first = choices[0] if isinstance(choices[0], dict) else {}
        message = first.get("message")
        text = message.get("content") if isinstance(message, dict) else None
        if isinstance(text, list):
            # Some servers send content as parts: [{"type": "text", "text": ...}].
            text = "".join(p.get("text", "") for p in text if isinstance(p, dict))
        if text is None:
            text = first.get("text")  # completion-style servers
        finish = first.get("finish_reason") if isinstance(first.get("finish_reason"), str) else None
        if not isinstance(text, str) or not text.strip():
            raise LLMError(f"LLM reply from {where} has no text in its first choice"
                           + (f" (finish_reason={finish})" if finish else ""))
        usage = data.get("usage") if isinstance(data.get("usage"), dict) else {}
        model = data.get("model") if isinstance(data.get("model"), str) and data.get("model") else self.config.model
        return (text, _int_or_none(usage.get("prompt_tokens")), _int_or_none(usage.get("completion_tokens")),
                model, finish)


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
