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
retried by every method that needs it; a later run asks again. Token counts
are kept as well (``<dir>/tokens/``), so a rerun answered from the cache
sends no tokenizer request either.

Entries are read like every other file a user may have touched
(:func:`~illm_planner.core.files.read_regular`): a regular file of at most
:data:`MAX_ENTRY_BYTES`, well-formed JSON of the expected shape and types. A
FIFO, a symlink to a device, a torn or foreign file is a cache miss with a
warning (and is overwritten by the answer that follows).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import threading
from pathlib import Path
from typing import Optional, Sequence, Tuple

from ..core.files import read_regular, write_atomic
from ..guidance.errors import LLMError
from ..guidance.llm_client import ContextLengthError, LLMClient, LLMReply
from ..guidance.llm_http import ServerBusyError

__all__ = ["CachedClient", "request_key", "MAX_ENTRY_BYTES"]

log = logging.getLogger(__name__)

#: Largest cache entry read: an answer is capped at max_response_bytes (1 MB
#: by default) and kept whole with its reasoning, twice that is plenty.
MAX_ENTRY_BYTES = 4 * 1024 * 1024

_STR, _OPT_STR, _OPT_INT, _NUM = (str,), (str, type(None)), (int, type(None)), (int, float)
#: LLMReply fields and the JSON types a cache entry may give them.
_REPLY_TYPES = {"text": _STR, "latency_s": _NUM, "prompt_tokens": _OPT_INT, "completion_tokens": _OPT_INT,
                "model": _STR, "finish_reason": _OPT_STR, "attempts": (int,), "raw": _STR,
                "reasoning": _OPT_STR, "response_format": _STR}
assert set(_REPLY_TYPES) == {f.name for f in dataclasses.fields(LLMReply)}


def _typed(value, types) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, float) and not math.isfinite(value):
        return False
    return isinstance(value, types)


def _reply_of(entry: dict) -> Optional[LLMReply]:
    """The LLMReply a cache entry holds, or None when its ``reply`` is not one."""
    reply = entry.get("reply")
    if not isinstance(reply, dict) or not isinstance(reply.get("text"), str):
        return None
    values = {k: reply[k] for k in _REPLY_TYPES if k in reply}
    if not all(_typed(v, _REPLY_TYPES[k]) for k, v in values.items()):
        return None
    try:
        return LLMReply(**values)
    except TypeError:  # a required field missing
        return None


def _error_of(entry: dict) -> Optional[Tuple[str, bool, Optional[int]]]:
    """``(message, context_length, n_ctx)`` of a cached failure, or None when it is not one."""
    error, n_ctx = entry.get("error"), entry.get("n_ctx")
    if not isinstance(error, str) or not error or not _typed(n_ctx, _OPT_INT):
        return None
    return error, entry.get("context_length") is True, n_ctx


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
        """As :meth:`LLMClient.count_tokens`, from the cache when this text was counted before."""
        key = "tokens/" + hashlib.sha256(f"{self.config.model}\n{text}".encode("utf-8", "surrogatepass")).hexdigest()
        entry = self._load(key)
        if entry is not None and _typed(entry.get("count"), (int,)) and entry["count"] >= 0:
            return entry["count"]
        n = self.client.count_tokens(text, timeout=timeout)
        if n is not None:
            self._store(key, {"count": int(n)})
        return n

    def prompt_throughput(self):
        """No throughput: the evaluation's prompts are fitted to the context alone.

        A prompt sized to a throughput measured live (or recalled from the
        server memory) would differ between runs for the same problem, and
        so would its cache key: a rerun would ask again instead of reusing.
        """
        return None, False

    def busy_reason(self) -> Optional[str]:
        return self.client.busy_reason()

    def close(self) -> None:
        self.client.close()

    def _path(self, key: str) -> Path:
        folder, _, name = key.rpartition("/")
        return self.directory / folder / name[:2] / f"{name}.json"

    def _load(self, key: str) -> Optional[dict]:
        """The entry for ``key``; None when missing or unreadable (then with a warning)."""
        path = self._path(key)
        try:
            data = read_regular(path, MAX_ENTRY_BYTES)
        except FileNotFoundError:
            return None
        except OSError as exc:
            log.warning("LLM cache entry %s not used (%s): asking again", path, exc)
            return None
        try:
            doc = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            reason = "nested too deeply" if isinstance(exc, RecursionError) else "not JSON"
            log.warning("LLM cache entry %s not used (%s): asking again", path, reason)
            return None
        if not isinstance(doc, dict):
            log.warning("LLM cache entry %s not used (a JSON %s, not an object): asking again",
                        path, type(doc).__name__)
            return None
        return doc

    def _store(self, key: str, entry: dict) -> None:
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, json.dumps(entry).encode("utf-8"))

    def complete(self, messages: Sequence[dict], *, timeout: Optional[float] = None,
                 max_tokens: Optional[int] = None, schema: Optional[dict] = None,
                 prompt_tokens: Optional[int] = None) -> LLMReply:
        """As :meth:`LLMClient.complete`, from the cache when this request was answered before."""
        key = request_key(self.config, messages, max_tokens, schema)
        entry = self._load(key)
        out = _reply_of(entry) if entry is not None else None
        if out is not None:
            with self._lock:
                self.hits += 1
            return out
        failure = _error_of(entry) if entry is not None else None
        if failure is not None and entry.get("run_id") == self.run_id:
            with self._lock:
                self.hits += 1
            message, context_length, n_ctx = failure
            if context_length:
                raise ContextLengthError(message, n_ctx)
            raise LLMError(message)
        if entry is not None and failure is None:
            log.warning("LLM cache entry %s not used (neither an answer nor a failure of the expected "
                        "types): asking again", self._path(key))
        with self._lock:
            self.misses += 1
        try:
            reply = self.client.complete(messages, timeout=timeout, max_tokens=max_tokens, schema=schema,
                                         prompt_tokens=prompt_tokens)
        except ServerBusyError:
            raise  # about the server's state now, not this request: not kept
        except LLMError as exc:
            self._store(key, {"error": str(exc), "run_id": self.run_id,
                              "context_length": isinstance(exc, ContextLengthError),
                              "n_ctx": getattr(exc, "n_ctx", None)})
            raise
        self._store(key, {"reply": dataclasses.asdict(reply)})
        return reply
