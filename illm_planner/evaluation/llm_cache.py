"""An on-disk cache of LLM answers, so an evaluation never pays for the same answer twice.

A CPU-hosted model takes minutes per prompt; an evaluation that is
interrupted, rerun with other methods, or retabulated must not ask again.
:class:`CachedClient` wraps an :class:`~illm_planner.guidance.llm_client.LLMClient`
and keys each answer by the request: model, temperature, messages,
``max_tokens``, schema and response format (not the server's address, so a
server restarted on another port still hits). Each answer is one JSON file
``<dir>/<k[:2]>/<k>.json``, written atomically, so concurrent threads and
worker processes share the cache and an interrupted run loses at most the
answers in flight.

A failed request (timeout, HTTP error) is kept too, but replayed only to
the run that saw it (``run_id``): within a run a dead request is not
retried by every method that needs it; a later run asks again.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import threading
from pathlib import Path
from typing import Optional, Sequence

from ..core.files import write_atomic
from ..guidance.errors import LLMError
from ..guidance.llm_client import ContextLengthError, LLMClient, LLMReply

__all__ = ["CachedClient", "request_key"]

_REPLY_FIELDS = {f.name for f in dataclasses.fields(LLMReply)}


def request_key(config, messages: Sequence[dict], max_tokens: Optional[int], schema: Optional[dict]) -> str:
    """SHA-256 of everything in a request that can change the answer."""
    request = {"model": config.model, "temperature": config.temperature,
               "max_tokens": int(max_tokens if max_tokens is not None else config.max_tokens),
               "messages": [{"role": m["role"], "content": m["content"]} for m in messages],
               "schema": schema, "response_format": getattr(config, "response_format", None)}
    text = json.dumps(request, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class CachedClient:
    """An LLM client that answers a request it has answered before from disk.

    Parameters
    ----------
    client : LLMClient
        Asked on a cache miss.
    directory : str or Path
        Cache directory (created when missing).
    run_id : str
        Identifies this evaluation run: failures are replayed only to it.

    Attributes
    ----------
    hits, misses : int
        Answers served from the cache, and requests sent to the server.
    """

    def __init__(self, client: LLMClient, directory, run_id: str = ""):
        self.client = client
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.run_id = str(run_id)
        self.hits = 0
        self.misses = 0
        self._lock = threading.Lock()

    @property
    def config(self):
        return self.client.config

    def count_tokens(self, text: str, *, timeout: Optional[float] = None) -> Optional[int]:
        return self.client.count_tokens(text, timeout=timeout)

    def close(self) -> None:
        self.client.close()

    def _path(self, key: str) -> Path:
        return self.directory / key[:2] / f"{key}.json"

    def _load(self, key: str) -> Optional[dict]:
        try:
            data = json.loads(self._path(key).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None  # missing, or a torn / foreign file: ask again
        return data if isinstance(data, dict) else None

    def _store(self, key: str, entry: dict) -> None:
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, json.dumps(entry).encode("utf-8"))

    def complete(self, messages: Sequence[dict], *, timeout: Optional[float] = None,
                 max_tokens: Optional[int] = None, schema: Optional[dict] = None) -> LLMReply:
        """As :meth:`LLMClient.complete`, from the cache when this request was answered before."""
        key = request_key(self.config, messages, max_tokens, schema)
        entry = self._load(key)
        if entry is not None and "reply" in entry and isinstance(entry["reply"], dict):
            reply = entry["reply"]
            try:
                out = LLMReply(**{k: v for k, v in reply.items() if k in _REPLY_FIELDS})
            except TypeError:
                out = None
            if out is not None:
                with self._lock:
                    self.hits += 1
                return out
        if entry is not None and entry.get("error") and entry.get("run_id") == self.run_id:
            with self._lock:
                self.hits += 1
            if entry.get("context_length"):
                raise ContextLengthError(entry["error"], entry.get("n_ctx"))
            raise LLMError(entry["error"])
        with self._lock:
            self.misses += 1
        try:
            reply = self.client.complete(messages, timeout=timeout, max_tokens=max_tokens, schema=schema)
        except LLMError as exc:
            self._store(key, {"error": str(exc), "run_id": self.run_id,
                              "context_length": isinstance(exc, ContextLengthError),
                              "n_ctx": getattr(exc, "n_ctx", None)})
            raise
        self._store(key, {"reply": dataclasses.asdict(reply)})
        return reply
