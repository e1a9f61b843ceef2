"""What worked for an LLM server, kept on disk so the next process need not find it again.

The client learns three things per server: the ``response_format`` form it
accepts (llama-cpp-python refuses the OpenAI form with HTTP 500 and a
traceback in its log, so probing every process is noisy and costs an
attempt), its prompt throughput (which the time budget fits the prompt to)
and its answer throughput (which the answer's length is fitted to). Both are written to one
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
import secrets
import threading
import time
from pathlib import Path
from typing import Dict, Optional, Tuple

from ..core.files import read_regular, write_atomic
from .errors import LLMError
from .llm_http import redact_url

__all__ = ["memory_path", "recall", "remember", "server_key", "Pace", "PACE", "KNEE_TOKENS",
           "DEFAULT_ANSWER_THROUGHPUT", "calibrate", "CALIBRATION_PROMPT", "CALIBRATION_SCHEMA"]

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
    for key in ("prompt_tokens_per_s", "answer_tokens_per_s", "busy_until", "busy_tokens", "busy_expected_s"):
        v = entry.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
            out[key] = (min(float(v), MAX_ANSWER_TOKENS_PER_S if key.startswith("answer") else MAX_TOKENS_PER_S)
                        if key.endswith("_per_s") else float(v))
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


#: Prompt tokens at which reading one more token costs twice what it costs
#: in a short prompt (attention grows with the context). Measured on
#: llama-cpp-python with SmolLM2-135M on one CPU thread: 1,097 tokens read in
#: 15.7 s, 6,397 in 210 s, i.e. ``t = n / r * (1 + n / 3000)``. A bigger
#: model spends more per token outside attention, so its knee lies further
#: out: this one errs on the slow side for it.
KNEE_TOKENS = 3000.0
#: Answer tokens per second assumed of a server before one was measured.
DEFAULT_ANSWER_THROUGHPUT = 10.0
#: No server reads or writes faster than this (tokens/s); a faster "measurement" is a burst-flushing
#: proxy, a cached answer or a corrupt file, and kept as it is it fits prompts to no time at all.
MAX_TOKENS_PER_S = 1e6
#: The same for one answer's writing (a stream of one request; the fastest servers write ~1e3).
MAX_ANSWER_TOKENS_PER_S = 1e4
#: The longest an abandoned prompt is taken to keep a server busy (a file from a clock far ahead).
MAX_BUSY_S = 3600.0


def _sane_rate(rate: float, limit: float = MAX_TOKENS_PER_S) -> float:
    return min(float(rate), limit)


class Pace:
    """What calls have shown of each server's speed, in this process.

    Reading a prompt of ``n`` tokens is modelled as ``n / rate * (1 + n /
    KNEE_TOKENS)`` seconds: ``rate`` (the throughput on short prompts) is
    what is learnt. Writing the answer: ``answer_rate`` tokens per second,
    slowed by the same factor for the prompt before it. Also the prompt a
    call abandoned before its first answer token: reading a prompt cannot be
    interrupted by a disconnect, so the server stays busy with it for its
    expected reading time, and another request would only queue behind it.
    Thread-safe; servers are keyed by the client's server key (base URL and
    model, as the memory file).
    """

    def __init__(self):
        self._lock = threading.Lock()
        self.throughput: Dict[str, float] = {}                 # measured short-prompt tokens/s
        self.answer_rate: Dict[str, float] = {}                # measured answer tokens/s
        self.busy: Dict[str, Tuple[float, int, float]] = {}    # until (monotonic), tokens, expected s
        self.last_busy: dict = {}                              # the last abandoned(), for the memory file
        self.abandon: Dict[str, Tuple[float, int]] = {}        # the last abandoned prompt: sent at, tokens

    def clear(self) -> None:
        with self._lock:
            self.throughput.clear()
            self.answer_rate.clear()
            self.busy.clear()
            self.abandon.clear()

    def recall(self, server: str, rate: Optional[float] = None, busy: Optional[dict] = None,
               answer_rate: Optional[float] = None) -> None:
        """Start from what an earlier process measured (unless this one has measured).

        ``busy``: the memory file's ``busy_until`` (wall clock), ``busy_tokens``
        and ``busy_expected_s`` of a prompt an earlier process abandoned.
        """
        with self._lock:
            if rate:
                self.throughput.setdefault(server, _sane_rate(rate))
            if answer_rate:
                self.answer_rate.setdefault(server, _sane_rate(answer_rate, MAX_ANSWER_TOKENS_PER_S))
            left = (busy or {}).get("busy_until", 0.0) - time.time()
            if left > 0 and server not in self.busy:
                tokens, expected = int(busy.get("busy_tokens", 0)), float(busy.get("busy_expected_s", left))
                left = min(left, expected, MAX_BUSY_S)  # never longer than the prompt was expected to take
                self.busy[server] = (time.monotonic() + left, tokens, max(expected, 1e-3))

    def rate(self, server: str, guess: float) -> Tuple[float, bool]:
        """``(tokens_per_s, measured)``: the measured short-prompt throughput, else ``guess``."""
        with self._lock:
            rate = self.throughput.get(server)
        return (rate, True) if rate else (guess, False)

    def answer_throughput(self, server: str) -> Tuple[float, bool]:
        """``(tokens_per_s, measured)`` of the answer, else :data:`DEFAULT_ANSWER_THROUGHPUT`."""
        with self._lock:
            rate = self.answer_rate.get(server)
        return (rate, True) if rate else (DEFAULT_ANSWER_THROUGHPUT, False)

    @staticmethod
    def reading_s(tokens: float, rate: float) -> float:
        """Seconds to read a prompt of ``tokens`` at short-prompt throughput ``rate``."""
        return tokens / rate * (1.0 + tokens / KNEE_TOKENS)

    @staticmethod
    def tokens_read_in(seconds: float, rate: float) -> int:
        """The longest prompt read in ``seconds`` (the inverse of :meth:`reading_s`)."""
        if seconds <= 0:
            return 0
        return int(0.5 * KNEE_TOKENS * (math.sqrt(1.0 + 4.0 * seconds * rate / KNEE_TOKENS) - 1.0))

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
                f"{left:.0f} s more (expected {expected:.0f} s in all); not sending it another one")

    def calibrated(self, server: str, tokens: int, seconds: float, answer_tokens: int,
                   answer_s: float) -> Tuple[float, Optional[float]]:
        """A probe of ``tokens`` got its first answer token after ``seconds``: set the rates from it.

        The probe's seconds include the request's fixed cost (a cold
        server's first request took 2.5 s more here), so the rate is on the
        slow side; answered prompts move it up. Returns ``(rate, answer_rate)`` (None when the
        probe's answer was too short to time).
        """
        rate = _sane_rate(tokens * (1.0 + tokens / KNEE_TOKENS) / max(seconds, 1e-3))
        written = None
        if answer_tokens >= 3 and answer_s > 0:
            written = _sane_rate(answer_tokens / max(answer_s, 1e-3), MAX_ANSWER_TOKENS_PER_S)
        with self._lock:
            self.throughput[server] = rate
            if written:
                self.answer_rate[server] = written
        return rate, written

    def answered(self, server: str, tokens: int, seconds: float, guess: float) -> Optional[float]:
        """A call of ``tokens`` got its first answer token after ``seconds``.

        A slower sample replaces the estimate at once (a prompt fitted to a
        rate the server no longer has would be abandoned); a faster one moves
        it half way, at most doubling: a server that had most of the prompt
        in its prefix cache answers far sooner than it would read a new
        prompt. Returns the new throughput when it moved by more than 10 % or
        the server was taken to be busy (worth writing to the memory file),
        else None.
        """
        if tokens < 1 or seconds <= 0:
            return None
        sample = tokens * (1.0 + tokens / KNEE_TOKENS) / seconds
        with self._lock:
            old = self.throughput.get(server)
            base = guess if old is None else old
            rate = _sane_rate(sample if sample < base else min(0.5 * (base + sample), 2.0 * base))
            self.throughput[server] = rate
            was_busy = self.busy.pop(server, None) is not None  # it answered: nothing of ours is left on it
            self.abandon.pop(server, None)
        return rate if old is None or abs(rate - old) > 0.1 * old or was_busy else None

    def wrote(self, server: str, tokens: int, seconds: float, prompt_tokens: int) -> Optional[float]:
        """An answer of ``tokens`` took ``seconds`` after its first token, behind ``prompt_tokens``.

        Slower replaces, faster moves half way, at most doubling (as :meth:`answered`). Returns
        the new answer rate (short-context tokens/s) when it moved by more
        than 10 %, else None.
        """
        if tokens < 3 or seconds <= 0:
            return None
        sample = tokens * (1.0 + prompt_tokens / KNEE_TOKENS) / seconds
        with self._lock:
            old = self.answer_rate.get(server)
            rate = _sane_rate(sample if old is None or sample < old else min(0.5 * (old + sample), 2.0 * old),
                              MAX_ANSWER_TOKENS_PER_S)
            self.answer_rate[server] = rate
        return rate if old is None or abs(rate - old) > 0.1 * old else None

    def abandoned(self, server: str, tokens: int, sent_at: float, guess: float) -> Optional[float]:
        """A call of ``tokens``, sent at ``sent_at``, ended without a first answer token.

        The server is taken to be busy with it until its expected reading
        time has passed. When the call already waited longer than expected,
        the throughput was too high: it becomes half of what the wait proves.
        Returns the lowered throughput, or None when it stands.
        """
        elapsed = time.monotonic() - sent_at
        rate, _ = self.rate(server, guess)
        slower = elapsed >= 0.9 * self.reading_s(tokens, rate)
        if slower:
            rate = min(rate, 0.5 * tokens * (1.0 + tokens / KNEE_TOKENS) / max(elapsed, 1e-3))
        expected = self.reading_s(tokens, rate)
        with self._lock:
            if slower:
                self.throughput[server] = rate
            self.busy[server] = (sent_at + expected, int(tokens), expected)
            self.abandon[server] = (sent_at, int(tokens))
        left = sent_at + expected - time.monotonic()
        log.info("LLM prompt of %d tokens abandoned after %.1f s; the server may be busy with it for "
                 "%.0f s more (%.0f tokens/s on short prompts)", tokens, elapsed, left, rate)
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
        need, left = self.reading_s(tokens, rate), deadline - time.monotonic()
        if left >= need:
            return None
        return (f"not asked again: the {max(left, 0.0):.1f} s left cannot fit the prompt's expected "
                f"{need:.1f} s of processing ({tokens} tokens at {rate:.0f} tokens/s on short prompts)")


#: The process's one :class:`Pace`, shared by every client.
PACE = Pace()


#: The probe :func:`calibrate` times: about 250 tokens with digit-splitting
#: tokenizers (a tiny one measures the request's fixed cost, not reading: a
#: 45-token probe showed 173 tokens/s on a warm server and 6 on a cold one,
#: where a 1,336-token prompt got 41), an answer forced by its schema to be a
#: dozen numbers.
CALIBRATION_PROMPT = ("Here are numbers: " + " ".join(str(i) for i in range(100, 160))
                      + '. Reply with the next twelve numbers as JSON {"numbers": [...]}.')

CALIBRATION_SCHEMA = {"type": "object", "properties": {"numbers": {
    "type": "array", "items": {"type": "integer"}, "minItems": 12, "maxItems": 12}}, "required": ["numbers"]}
CALIBRATION_ANSWER_TOKENS = 24
#: Tokens of the chat template around one user message (role markers, BOS).
CHAT_TEMPLATE_TOKENS = 16


def calibrate(client, *, timeout: float) -> Optional[Tuple[float, Optional[float]]]:
    """Time one short request to measure a server, unless it was measured already.

    Sends :data:`CALIBRATION_PROMPT` through ``client`` (an
    :class:`~illm_planner.guidance.llm_client.LLMClient`; the prompt is
    counted by the server's tokenizer when it has one) with
    :data:`CALIBRATION_SCHEMA` and a few answer tokens: the seconds to the
    first answer token give the prompt throughput (on the slow side: they
    include the request's fixed cost), the pieces after it the answer
    throughput. Both are kept in :data:`PACE` and in the memory file, so this
    happens once per server (and model). The probe also finds the
    ``response_format`` the server takes, on a request that costs it nothing.

    Returns
    -------
    (float, float or None) or None
        The measured prompt and answer throughputs, or None when the
        server was measured before (nothing sent).

    Raises
    ------
    LLMError
        The probe failed or did not finish within ``timeout`` seconds.
    """
    if client.prompt_throughput()[1]:
        return None
    t0 = time.monotonic()
    # A number of its own first: a server's prefix cache holding an earlier probe (one cut at
    # its deadline is still read to the end) would answer at once and seem thousands of times
    # faster than it reads (measured: 0.03 s for the 45 tokens, then a 7,608-token prompt
    # fitted to that was abandoned after 119 s).
    text = f"Probe {secrets.randbelow(10 ** 6):06d}. {CALIBRATION_PROMPT}"
    n = client.count_tokens(text, timeout=0.5 * timeout)
    n = (len(text) // 2 if n is None else n) + CHAT_TEMPLATE_TOKENS
    left = timeout - (time.monotonic() - t0)
    if left <= 0:
        raise LLMError(f"no time left of {timeout:.1f} s to measure the LLM server")
    # Without its token count: a probe cut at the deadline (a cold server's first request
    # took 2.5-3.8 s here) neither marks the server busy for long nor bounds its throughput
    # by that wait, which would keep every later prompt away; the next plan probes again.
    client.complete([{"role": "user", "content": text}], timeout=left,
                    max_tokens=CALIBRATION_ANSWER_TOKENS, schema=CALIBRATION_SCHEMA)
    sent_at, first_at, pieces, writing_s = client.last_timing  # of the attempt that was answered
    if first_at is None or sent_at is None:
        raise LLMError("the LLM server's probe answer came without a first token to time")
    rate, written = PACE.calibrated(client.memory_key, n, first_at - sent_at, max(0, pieces - 1), writing_s)
    url = getattr(client, "_server", "")
    remember(client.memory_key, redact_url(url), prompt_tokens_per_s=round(rate, 2),
             answer_tokens_per_s=None if written is None else round(written, 2))
    log.info("LLM server %s measured: %d-token probe read in %.2f s (%.0f tokens/s on short prompts), "
             "%d answer pieces in %.2f s (%s tokens/s)", redact_url(url), n, first_at - sent_at, rate,
             pieces, writing_s, "-" if written is None else f"{written:.1f}")
    return rate, written
