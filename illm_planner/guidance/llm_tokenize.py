"""Counting tokens with an LLM server's own tokenizer (:meth:`LLMClient.count_tokens`)."""

from __future__ import annotations

import hashlib
import logging
import os
import time
from typing import Optional

import requests

from ..core.errors import InputError
from . import llm_http as _http
from . import llm_memory
from .errors import LLMError
from .llm_http import redact_url

__all__ = ["count_tokens", "UNKNOWN_ENDPOINT", "FAILED"]

log = logging.getLogger("illm_planner.guidance.llm_client")

# What a tokenize request can end in besides a JSON answer.
UNKNOWN_ENDPOINT = object()
FAILED = object()
_LATE = object()


def count_tokens(client, text: str, timeout: Optional[float] = None) -> Optional[int]:
    """What :meth:`~illm_planner.guidance.llm_client.LLMClient.count_tokens` says, for ``client``."""
    if not isinstance(text, str):
        raise InputError(f"count_tokens needs a string, got {type(text).__name__}")
    cfg = client.config
    digest = (client._server, cfg.model, hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest())
    with client._memory_lock:
        if digest in client._token_counts:
            client._token_counts.move_to_end(digest)
            return client._token_counts[digest]
        known = client._tokenizer.get(client._server)
    if known == _http._NO_TOKENIZER or (timeout is not None and not timeout > 0):
        return None
    end = None if timeout is None else time.monotonic() + timeout
    root = client._server[:-3] if client._server.endswith("/v1") else client._server
    headers = {"Content-Type": "application/json", "Accept": "application/json"}
    key = os.environ.get(cfg.api_key_env, "").strip()
    if key and key.isascii() and key.isprintable() and " " not in key:
        headers["Authorization"] = f"Bearer {key}"
    for idx in ([known] if known is not None else range(len(_http._TOKENIZERS))):
        path, body, count = _http._TOKENIZERS[idx]
        wait = min(cfg.read_timeout, 10.0)
        if end is not None:
            wait = min(wait, end - time.monotonic())
            if wait <= 0:
                return None  # out of time, not a verdict on the server: asked again next time
        # Per-read timeouts cannot bound a server dripping its headers:
        # the watchdog shuts the socket when this request's time is up.
        with _http.watchdog(time.monotonic() + wait) as watch:
            try:
                data = client._tokenize_once(root + path, body(text, cfg.model), headers, wait)
            except _http.NestedTooDeeply:
                data = None
            except _http.DeadlineError:
                data = _LATE
            except (LLMError, ValueError, requests.exceptions.RequestException) as exc:
                data = exc
        # No answer in its time: the watchdog or the read timeout, whichever came first.
        if (watch is not None and watch.fired) or isinstance(data, requests.exceptions.ReadTimeout):
            log.debug("tokenize request to %s cut at its deadline", redact_url(root + path))
            new = llm_memory.PACE.still_busy(client.memory_key, float(cfg.prompt_throughput))
            if new is not None:
                client._remember(prompt_tokens_per_s=round(new, 2), **llm_memory.PACE.last_busy)
            return None  # out of time, not a verdict on the server: asked again next time
        if data is _LATE:
            # Its answer was still arriving when this call's time was up: out of
            # time, not a sign that the endpoint is missing (asked again next time).
            log.debug("tokenize answer from %s still arriving at its deadline", redact_url(root + path))
            return None
        if isinstance(data, requests.exceptions.RequestException):
            return None
        if data is UNKNOWN_ENDPOINT or isinstance(data, (LLMError, ValueError)):
            continue  # no such endpoint, not this request shape, or an unreadable answer
        if data is FAILED:
            return None
        n = count(data)
        if n is None or (n == 0 and text.strip()) or n > len(text.encode("utf-8", "surrogatepass")) + 64:
            continue  # answered, but not with a count of this text (no token is shorter than a byte)
        with client._memory_lock:
            client._tokenizer[client._server] = idx
            client._token_counts[digest] = n
            while len(client._token_counts) > _http._TOKEN_CACHE_SIZE:
                client._token_counts.popitem(last=False)
        return n
    with client._memory_lock:
        client._tokenizer[client._server] = _http._NO_TOKENIZER
    log.info("LLM server %s has no tokenize endpoint; token counts are estimated", redact_url(root))
    return None

