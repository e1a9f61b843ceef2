"""What worked for an LLM server, kept on disk so the next process need not find it again.

The client learns two things per server: the ``response_format`` form it
accepts (llama-cpp-python refuses the OpenAI form with HTTP 500 and a
traceback in its log, so probing every process is noisy and costs an
attempt) and its prompt throughput (tokens per second to the first answer
token, which the time budget fits the prompt to). Both are written to one
small JSON file:

* ``$ILLM_LLM_MEMORY`` when set (``off`` or empty: nothing is read or written);
* else ``$XDG_CACHE_HOME/illm_planner/llm_servers.json``
  (``~/.cache/illm_planner/llm_servers.json``).

Servers are keyed by a hash of base URL and model, so credentials in a URL
never reach the file; the entry keeps the redacted URL for people reading
it. The file is read like every other file a user may have touched: a
regular file of bounded size, well-formed JSON, the expected types; anything
else is ignored with a warning and rewritten at the next write.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import threading
import time
from pathlib import Path
from typing import Dict, Optional, Tuple

from ..core.files import read_regular, write_atomic

__all__ = ["memory_path", "recall", "remember", "server_key", "Pace", "PACE"]

log = logging.getLogger(__name__)

SCHEMA = 1
#: Largest memory file read (a few hundred servers).
MAX_BYTES = 256 * 1024
_MAX_SERVERS = 256
_FORMS = ("json_schema", "json_object_schema", "none")
_lock = threading.Lock()


def memory_path() -> Optional[Path]:
    """The memory file, or None when ``$ILLM_LLM_MEMORY`` turns it off."""
    env = os.environ.get("ILLM_LLM_MEMORY")
    if env is not None:
        return None if env.strip() in ("", "off") else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "illm_planner" / "llm_servers.json"


def server_key(base_url: str, model: str) -> str:
    """The file's key of a server: a hash, so no credential in the URL is stored."""
    return hashlib.sha256(f"{base_url.rstrip('/')}\n{model}".encode("utf-8", "surrogatepass")).hexdigest()[:32]


def _clean(entry) -> Optional[dict]:
    if not isinstance(entry, dict):
        return None
    out = {}
    if isinstance(entry.get("url"), str):
        out["url"] = entry["url"][:300]
    if entry.get("response_format") in _FORMS:
        out["response_format"] = entry["response_format"]
    for key in ("prompt_tokens_per_s", "busy_until", "busy_tokens", "busy_expected_s"):
        v = entry.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
            out[key] = float(v)
    return out


def _load(path: Path) -> Dict[str, dict]:
    try:
        data = read_regular(path, MAX_BYTES)
    except FileNotFoundError:
        return {}
    except OSError as exc:
        log.warning("LLM server memory %s not read (%s); starting afresh", path, exc)
        return {}
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        log.warning("LLM server memory %s is not valid JSON (%s); starting afresh", path, type(exc).__name__)
        return {}
    servers = doc.get("servers") if isinstance(doc, dict) and doc.get("schema") == SCHEMA else None
    if not isinstance(servers, dict):
        log.warning("LLM server memory %s is not a schema %d memory file; starting afresh", path, SCHEMA)
        return {}
    out = {}
    for key, entry in list(servers.items())[:_MAX_SERVERS]:
        clean = _clean(entry)
        if isinstance(key, str) and clean:
            out[key] = clean
    return out


def recall(key: str) -> dict:
    """What the memory file holds for ``key``: ``response_format``, ``prompt_tokens_per_s`` (each optional)."""
    path = memory_path()
    if path is None:
        return {}
    with _lock:
        return dict(_load(path).get(key, {}))


def remember(key: str, url: str, **values) -> None:
    """Merge ``values`` into the file's entry for ``key``; a failure to write is logged, never raised."""
    path = memory_path()
    if path is None:
        return
    with _lock:
        servers = _load(path)
        entry = servers.pop(key, {})
        entry.update({k: v for k, v in values.items() if v is not None}, url=url)
        servers[key] = _clean(entry) or {}
        while len(servers) > _MAX_SERVERS:
            servers.pop(next(iter(servers)))
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(path, json.dumps({"schema": SCHEMA, "servers": servers}, indent=1).encode("utf-8"))
        except OSError as exc:
            log.warning("LLM server memory %s not written: %s", path, exc)


class Pace:
    """What calls have shown of each server's speed, in this process.

    The prompt throughput (tokens per second to the first answer token) and
    the prompt a call abandoned before its first answer token: reading a
    prompt cannot be interrupted by a disconnect, so the server stays busy
    with it for its expected reading time, and another request would only
    queue behind it. Thread-safe; servers are keyed by base URL.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self.throughput: Dict[str, float] = {}                 # measured tokens/s
        self.busy: Dict[str, Tuple[float, int, float]] = {}    # until (monotonic), tokens, expected s
        self.last_busy: dict = {}                              # the last abandoned(), for the memory file
        self.abandon: Dict[str, Tuple[float, int]] = {}        # the last abandoned prompt: sent at, tokens

    def clear(self) -> None:
        with self._lock:
            self.throughput.clear()
            self.busy.clear()
            self.abandon.clear()

    def recall(self, server: str, rate: Optional[float] = None, busy: Optional[dict] = None) -> None:
        """Start from what an earlier process measured (unless this one has measured).

        ``busy``: the memory file's ``busy_until`` (wall clock), ``busy_tokens``
        and ``busy_expected_s`` of a prompt an earlier process abandoned.
        """
        with self._lock:
            if rate:
                self.throughput.setdefault(server, float(rate))
            left = (busy or {}).get("busy_until", 0.0) - time.time()
            if left > 0 and server not in self.busy:
                tokens, expected = int(busy.get("busy_tokens", 0)), float(busy.get("busy_expected_s", left))
                self.busy[server] = (time.monotonic() + left, tokens, max(expected, 1e-3))

    def rate(self, server: str, guess: float) -> Tuple[float, bool]:
        """``(tokens_per_s, measured)``: the measured throughput, else ``guess``."""
        with self._lock:
            rate = self.throughput.get(server)
        return (rate, True) if rate else (guess, False)

    def busy_reason(self, server: str) -> Optional[str]:
        """Why no prompt should go to ``server`` now, or None."""
        with self._lock:
            busy = self.busy.get(server)
        if busy is None:
            return None
        until, tokens, expected = busy
        left = until - time.monotonic()
        if left <= 0:
            return None
        return (f"the LLM server may still be reading an abandoned {tokens}-token prompt for about "
                f"{left:.0f} s more (expected {expected:.0f} s at {tokens / expected:.0f} tokens/s); "
                f"not sending it another one")

    def answered(self, server: str, tokens: int, seconds: float, guess: float) -> Optional[float]:
        """A call of ``tokens`` got its first answer token after ``seconds``.

        The estimate moves half way to the sample, but at most doubles per
        call: a server that had most of the prompt in its prefix cache
        answers far sooner than it would read a new prompt. Returns the new
        throughput when it moved by more than 10 % or the server was taken
        to be busy (worth writing to the memory file), else None.
        """
        if tokens < 1 or seconds <= 0:
            return None
        sample = tokens / seconds
        with self._lock:
            old = self.throughput.get(server)
            base = guess if old is None else old
            rate = min(0.5 * (base + sample), 2.0 * base)
            self.throughput[server] = rate
            was_busy = self.busy.pop(server, None) is not None  # it answered: nothing of ours is left on it
            self.abandon.pop(server, None)
        return rate if old is None or abs(rate - old) > 0.1 * old or was_busy else None

    def abandoned(self, server: str, tokens: int, sent_at: float, guess: float) -> Optional[float]:
        """A call of ``tokens``, sent at ``sent_at``, ended without a first answer token.

        The server is taken to be busy with it until its expected reading
        time has passed. When the call already waited longer than expected,
        the throughput was too high: it becomes half of what the wait proves.
        Returns the lowered throughput, or None when it stands.
        """
        elapsed = time.monotonic() - sent_at
        rate, _ = self.rate(server, guess)
        slower = elapsed >= 0.9 * tokens / rate
        if slower:
            rate = min(rate, 0.5 * tokens / max(elapsed, 1e-3))
        expected = tokens / rate
        with self._lock:
            if slower:
                self.throughput[server] = rate
            self.busy[server] = (sent_at + expected, int(tokens), expected)
            self.abandon[server] = (sent_at, int(tokens))
        left = sent_at + expected - time.monotonic()
        log.info("LLM prompt of %d tokens abandoned after %.1f s; the server may be busy with it for "
                 "%.0f s more (%.0f tokens/s)", tokens, elapsed, left, rate)
        self.last_busy = {"busy_until": time.time() + left, "busy_tokens": int(tokens), "busy_expected_s": expected}
        return rate if slower else None

    def still_busy(self, server: str, guess: float) -> Optional[float]:
        """The server did not answer a quick request (its tokenizer) in time after a prompt was abandoned.

        llama-cpp-python serves its tokenizer only between requests: a
        tokenizer that does not answer says the abandoned prompt is still
        being read, longer than expected. The throughput is lowered as if
        that prompt's call had waited until now, and the server is busy for
        the new expected time. Returns the lowered throughput, or None when
        no prompt was abandoned (then another client may be using the server).
        """
        with self._lock:
            record = self.abandon.get(server)
        if record is None:
            return None
        sent_at, tokens = record
        return self.abandoned(server, tokens, sent_at, guess)

    def no_time_for(self, server: str, tokens: Optional[int], deadline: float, guess: float) -> Optional[str]:
        """Why a request of ``tokens`` prompt tokens cannot be read before ``deadline``, or None."""
        if not tokens:
            return None
        rate, _ = self.rate(server, guess)
        need, left = tokens / rate, deadline - time.monotonic()
        if left >= need:
            return None
        return (f"not asked again: the {max(left, 0.0):.1f} s left cannot fit the prompt's expected "
                f"{need:.1f} s of processing ({tokens} tokens at {rate:.0f} tokens/s)")


#: The process's one :class:`Pace`, shared by every client.
PACE = Pace()
