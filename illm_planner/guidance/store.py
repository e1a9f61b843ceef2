"""The few-shot example repository of the paper's incremental learning.

Episodes (map, query and the waypoints that worked) live in one JSON file::

    {"schema": 1, "episodes": [{...}, {...}]}

oldest first, at most ``capacity`` of them; a new one pushes out the
oldest. Several processes (a ROS node, an evaluation run) may share one
file: every read-modify-write holds an exclusive ``flock`` on a sibling
``<name>.lock`` file, and the file is replaced atomically, so no append is
lost and no reader ever sees half a file. A file that cannot be understood
is moved aside (bytes untouched) rather than overwritten.
"""

from __future__ import annotations

import contextlib
import copy
import datetime as _dt
import errno
import fcntl
import json
import logging
import math
import os
import pathlib
import tempfile
import time
from numbers import Real
from typing import List, Optional

from ..core.errors import ConfigError, StoreError

__all__ = ["SCHEMA_VERSION", "REQUIRED_KEYS", "METRIC_KEYS", "FewShotStore", "validate_episode"]

_log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
#: Keys every episode must have.
REQUIRED_KEYS = ("start", "goal", "size", "horizontal", "vertical", "path", "source", "created")
#: Optional numeric keys (ratios against the Opt-A* baseline).
METRIC_KEYS = ("length_ratio", "time_ratio", "memory_ratio")


class _Invalid(Exception):
    """Internal: why a file's content is not a store."""


def _is_number(v) -> bool:
    return isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(v)


def _check_pair(v, what: str):
    if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(_is_number(c) for c in v)):
        raise StoreError(f"{what} must be a pair of finite numbers [x, y], got {v!r:.80}")


def _check_segments(v, what: str):
    if not isinstance(v, (list, tuple)):
        raise StoreError(f"{what} must be a list of [a, b, c] segments, got {type(v).__name__}")
    for i, seg in enumerate(v):
        if not (isinstance(seg, (list, tuple)) and len(seg) == 3 and all(_is_number(c) for c in seg)):
            raise StoreError(f"{what}[{i}] must be three finite numbers, got {seg!r:.80}")


def validate_episode(episode) -> dict:
    """Check an episode and return a JSON-clean deep copy of it.

    Parameters
    ----------
    episode : dict
        ``start``, ``goal`` ([x, y] prompt coordinates), ``size`` (a positive
        int N, or [width, height]), ``horizontal`` ([[y, x0, x1], ...]),
        ``vertical`` ([[x, y0, y1], ...]), ``path`` (non-empty list of
        [x, y]), ``source`` (non-empty str such as ``"llm"`` or
        ``"coarse"``), ``created`` (ISO 8601 str); optional
        ``length_ratio``, ``time_ratio``, ``memory_ratio`` (finite numbers
        >= 0, or None). Other JSON-serialisable keys are kept.

    Returns
    -------
    dict
        A copy with tuples turned into lists (what ``load`` will return).

    Raises
    ------
    StoreError
        Naming the first offending key and why.
    """
    if not isinstance(episode, dict):
        raise StoreError(f"an episode must be a dict, got {type(episode).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in episode]
    if missing:
        raise StoreError(f"episode is missing {', '.join(missing)}")
    _check_pair(episode["start"], "episode 'start'")
    _check_pair(episode["goal"], "episode 'goal'")
    size = episode["size"]
    size_ok = (isinstance(size, int) and not isinstance(size, bool) and size > 0) or (
        isinstance(size, (list, tuple)) and len(size) == 2
        and all(isinstance(s, int) and not isinstance(s, bool) and s > 0 for s in size))
    if not size_ok:
        raise StoreError(f"episode 'size' must be a positive int or [width, height], got {size!r:.80}")
    _check_segments(episode["horizontal"], "episode 'horizontal'")
    _check_segments(episode["vertical"], "episode 'vertical'")
    path = episode["path"]
    if not isinstance(path, (list, tuple)) or not path:
        raise StoreError("episode 'path' must be a non-empty list of [x, y]")
    for i, p in enumerate(path):
        _check_pair(p, f"episode 'path'[{i}]")
    if not (isinstance(episode["source"], str) and episode["source"].strip()):
        raise StoreError(f"episode 'source' must be a non-empty string, got {episode['source']!r:.80}")
    created = episode["created"]
    try:
        if not isinstance(created, str):
            raise ValueError
        _dt.datetime.fromisoformat(created)
    except ValueError:
        raise StoreError(f"episode 'created' must be an ISO 8601 time string, got {created!r:.80}") from None
    for k in METRIC_KEYS:
        v = episode.get(k)
        if v is not None and not (_is_number(v) and v >= 0):
            raise StoreError(f"episode {k!r} must be a finite number >= 0 or null, got {v!r:.80}")
    try:
        # The round trip both proves serialisability and detaches the copy.
        return json.loads(json.dumps(episode, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise StoreError(f"episode is not JSON-serialisable: {exc}") from None


def _reject_constant(name):
    raise ValueError(f"non-finite number {name} in JSON")


def _decode(data: bytes) -> List[dict]:
    """Episodes of a store file's bytes, or :class:`_Invalid` saying why not."""
    try:
        doc = json.loads(data.decode("utf-8"), parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise _Invalid(f"not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise _Invalid(f"top level is a {type(doc).__name__}, not an object")
    schema = doc.get("schema")
    if isinstance(schema, bool) or schema != SCHEMA_VERSION:
        raise _Invalid(f"schema is {schema!r}, expected {SCHEMA_VERSION}")
    episodes = doc.get("episodes")
    if not isinstance(episodes, list):
        raise _Invalid(f"'episodes' is a {type(episodes).__name__}, not a list")
    out = []
    for i, ep in enumerate(episodes):
        try:
            out.append(validate_episode(ep))
        except StoreError as exc:
            raise _Invalid(f"episode {i}: {exc}") from None
    return out


def _encode(episodes: List[dict]) -> bytes:
    # One episode per line: valid JSON that diffs and greps well.
    lines = [json.dumps(ep, sort_keys=True, allow_nan=False) for ep in episodes]
    body = ",\n".join(lines)
    text = '{"schema": %d, "episodes": [\n%s\n]}\n' % (SCHEMA_VERSION, body) if lines else \
        '{"schema": %d, "episodes": []}\n' % SCHEMA_VERSION
    return text.encode("utf-8")


def _utc_now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class FewShotStore:
    """A bounded, process-safe JSON file of few-shot episodes.

    Parameters
    ----------
    path : str or os.PathLike
        The store file. A missing file is an empty store (or the seed); its
        directory is created on the first append.
    capacity : int, default 10
        Most episodes kept (the paper uses 10); >= 1. The oldest go first.
    seed_path : str or os.PathLike, optional
        A read-only store (e.g. shipped in ``config/``) used as the contents
        whenever ``path`` is missing or had to be moved aside as corrupt.
        It is read once, here, and must be valid.
    lock_timeout : float, default 10.0
        Seconds to wait for the file lock before :class:`StoreError`.

    Raises
    ------
    ConfigError
        ``capacity`` < 1 or ``lock_timeout`` <= 0.
    StoreError
        ``seed_path`` cannot be read or is not a valid store.

    Notes
    -----
    Content that is not a valid store (bad JSON or UTF-8, another schema
    version, malformed episodes) is renamed to
    ``<name>.corrupt-<UTC timestamp>`` with a warning, never deleted or
    overwritten; the store then continues from the seed or empty. An OS
    error reading or writing (permissions, disk full) raises
    :class:`StoreError` instead, because moving the file would not help.
    """

    def __init__(self, path, capacity: int = 10, seed_path=None, *, lock_timeout: float = 10.0):
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ConfigError(f"few-shot store capacity must be an integer >= 1, got {capacity!r}")
        if not (isinstance(lock_timeout, Real) and math.isfinite(lock_timeout) and lock_timeout > 0):
            raise ConfigError(f"lock_timeout must be a positive number of seconds, got {lock_timeout!r}")
        self._path = pathlib.Path(os.fspath(path))
        self._capacity = capacity
        self._lock_timeout = float(lock_timeout)
        self._lock_path = self._path.with_name(self._path.name + ".lock")
        self._seed: List[dict] = []
        self._seed_path = None if seed_path is None else pathlib.Path(os.fspath(seed_path))
        if self._seed_path is not None:
            try:
                data = self._seed_path.read_bytes()
            except OSError as exc:
                raise StoreError(f"cannot read seed store {self._seed_path}: {exc.strerror or exc}") from None
            try:
                self._seed = _decode(data)
            except _Invalid as exc:
                raise StoreError(f"seed store {self._seed_path} is not a valid store: {exc}") from None

    # -- properties -----------------------------------------------------------
    @property
    def path(self) -> pathlib.Path:
        """The store file."""
        return self._path

    @property
    def capacity(self) -> int:
        """Most episodes kept."""
        return self._capacity

    @property
    def seed_path(self) -> Optional[pathlib.Path]:
        """The seed store, if any."""
        return self._seed_path

    def __len__(self) -> int:
        return len(self.load())

    def __repr__(self) -> str:
        return f"FewShotStore({str(self._path)!r}, capacity={self._capacity})"

    # -- public API -----------------------------------------------------------
    def load(self) -> List[dict]:
        """The episodes, oldest first (at most ``capacity``, the newest ones).

        Returns
        -------
        list of dict
            Fresh copies; changing them does not change the store.

        Raises
        ------
        StoreError
            The file exists but cannot be read, or the lock timed out.
        """
        # Writers replace the file atomically, so an unlocked read sees a
        # whole old or a whole new file; only a corrupt-looking file needs
        # the lock, to re-check it before moving it aside.
        try:
            data = self._path.read_bytes()
        except FileNotFoundError:
            return copy.deepcopy(self._seed)[-self._capacity:]
        except OSError as exc:
            raise StoreError(f"cannot read few-shot store {self._path}: {exc.strerror or exc}") from None
        try:
            return _decode(data)[-self._capacity:]
        except _Invalid:
            pass
        with self._locked():
            return self._read_locked()[-self._capacity:]

    def append(self, episode: dict) -> List[dict]:
        """Add an episode as the newest, dropping the oldest beyond capacity.

        Parameters
        ----------
        episode : dict
            See :func:`validate_episode`. ``created`` is set to the current
            UTC time when absent.

        Returns
        -------
        list of dict
            The store's new contents, oldest first.

        Raises
        ------
        StoreError
            The episode is malformed (nothing is written), or the file
            cannot be written, or the lock timed out.
        """
        if isinstance(episode, dict) and "created" not in episode:
            episode = dict(episode, created=_utc_now_iso())
        clean = validate_episode(episode)
        with self._locked():
            episodes = self._read_locked()
            episodes.append(clean)
            episodes = episodes[-self._capacity:]
            self._write_locked(episodes)
        return copy.deepcopy(episodes)

    # -- internals ------------------------------------------------------------
    @contextlib.contextmanager
    def _locked(self):
        """Hold the exclusive lock on ``<name>.lock`` (bounded wait)."""
        try:
            self._path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self._lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise StoreError(f"cannot open lock file {self._lock_path}: {exc.strerror or exc}") from None
        try:
            deadline = time.monotonic() + self._lock_timeout
            delay = 0.001
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except OSError as exc:
                    if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                        raise StoreError(f"cannot lock {self._lock_path}: {exc.strerror or exc}") from None
                    if time.monotonic() >= deadline:
                        raise StoreError(f"timed out after {self._lock_timeout:g} s waiting for the lock "
                                         f"{self._lock_path} (another process holds it)") from None
                    time.sleep(delay)
                    delay = min(delay * 2, 0.05)
            try:
                yield
            finally:
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def _read_locked(self) -> List[dict]:
        try:
            data = self._path.read_bytes()
        except FileNotFoundError:
            return copy.deepcopy(self._seed)
        except OSError as exc:
            raise StoreError(f"cannot read few-shot store {self._path}: {exc.strerror or exc}") from None
        try:
            return _decode(data)
        except _Invalid as exc:
            aside = self._quarantine()
            _log.warning("few-shot store %s is corrupt (%s); moved it to %s and continuing %s",
                         self._path, exc, aside.name,
                         f"from the seed {self._seed_path}" if self._seed_path else "empty")
            return copy.deepcopy(self._seed)

    def _quarantine(self) -> pathlib.Path:
        """Rename the store file to ``<name>.corrupt-<UTC timestamp>`` (unique)."""
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
        base = self._path.with_name(f"{self._path.name}.corrupt-{stamp}")
        target, n = base, 1
        while target.exists():
            target = base.with_name(f"{base.name}-{n}")
            n += 1
        try:
            os.rename(self._path, target)
        except OSError as exc:
            raise StoreError(f"few-shot store {self._path} is corrupt and cannot be moved aside: "
                             f"{exc.strerror or exc}") from None
        return target

    def _write_locked(self, episodes: List[dict]) -> None:
        data = _encode(episodes)
        directory = self._path.parent
        try:
            mode = self._path.stat().st_mode & 0o777
        except OSError:
            mode = 0o644
        try:
            fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{self._path.name}.", suffix=".tmp")
        except OSError as exc:
            raise StoreError(f"cannot write few-shot store {self._path}: {exc.strerror or exc}") from None
        try:
            try:
                os.fchmod(fd, mode)
                view = memoryview(data)
                while view:
                    view = view[os.write(fd, view):]
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self._path)
        except OSError as exc:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise StoreError(f"cannot write few-shot store {self._path}: {exc.strerror or exc}") from None
        # The rename is durable only once the directory entry is on disk.
        try:
            dfd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
        except OSError:
            return
        try:
            os.fsync(dfd)
        except OSError:
            pass
        finally:
            os.close(dfd)
