"""The few-shot example repository of the paper's incremental learning.

Episodes (map, query and the waypoints that worked) live in one JSON file::

    {"schema": 1, "episodes": [{...}, {...}]}

oldest first, at most ``capacity`` of them; a new one pushes out the
oldest. Several processes (a ROS node, an evaluation run) may share one
file: every read-modify-write holds an exclusive ``flock`` on a sibling
``<name>.lock`` file, and the file is replaced atomically, so no append is
lost and no reader ever sees half a file. A file that cannot be understood
is moved aside (bytes untouched) rather than overwritten; so is one holding
an episode the prompt could not use (its start off its own map, too many
segments, ...), and the good episodes go on without it. The same rules
(:func:`validate_episode`) guard ``append``, so what is stored stays
usable. Only regular files are read, never more than
:data:`MAX_STORE_BYTES`, and a FIFO never blocks the reader.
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
import re
import stat
import tempfile
import time
from numbers import Real
from typing import List, Optional, Tuple

from ..core.checks import is_finite_real, is_int
from ..core.errors import InputError, PlanningError
from ..core.files import FileTooLargeError, NotRegularFileError, file_kind, read_regular

__all__ = ["SCHEMA_VERSION", "REQUIRED_KEYS", "METRIC_KEYS", "MAX_EPISODE_SEGMENTS", "MAX_EPISODE_PATH",
           "MAX_EPISODE_BYTES", "MAX_STORE_BYTES", "FewShotStore", "StoreError", "validate_episode"]


class StoreError(PlanningError):
    """The few-shot store could not be read or written."""

_log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
#: Keys every episode must have.
REQUIRED_KEYS = ("start", "goal", "size", "horizontal", "vertical", "path", "source", "created")
#: Optional numeric keys (ratios against the Opt-A* baseline).
METRIC_KEYS = ("length_ratio", "time_ratio", "memory_ratio")
#: An episode's size limits. Every stored episode goes into every prompt,
#: so one huge episode would cost each plan its bytes twice over (read and
#: sent). A prompt carries at most ``prompt_max_segments`` barriers (300 by
#: default) and a path of a handful of waypoints; these leave ample room.
MAX_EPISODE_SEGMENTS = 2048
MAX_EPISODE_PATH = 1024
MAX_EPISODE_BYTES = 64 * 1024
#: Largest store file read: 1000 episodes (the largest capacity) at the
#: episode limit. Anything bigger was not written by this module.
MAX_STORE_BYTES = 1000 * MAX_EPISODE_BYTES
# A store write's temporary file (tempfile.mkstemp's 8 random characters)
# left by a crash is removed once it is this old and the lock is free.
STALE_TMP_SECONDS = 60.0


class _Invalid(Exception):
    """Internal: why a file's content is not a store."""


def _check_pair(v, what: str):
    if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(is_finite_real(c) for c in v)):
        raise StoreError(f"{what} must be a pair of finite numbers [x, y], got {v!r:.80}")


def _check_on_map(v, size, what: str):
    # The prompt's rule (prompt._inside): a point of an N x M map lies in [0, N) x [0, M).
    if not (0 <= v[0] < size[0] and 0 <= v[1] < size[1]):
        raise StoreError(f"{what} {list(v)!r:.80} is off the map of size {list(size)}")


def _check_segments(v, what: str):
    if not isinstance(v, (list, tuple)):
        raise StoreError(f"{what} must be a list of [a, b, c] segments, got {type(v).__name__}")
    if len(v) > MAX_EPISODE_SEGMENTS:
        raise StoreError(f"{what} has {len(v)} barrier segments, at most {MAX_EPISODE_SEGMENTS}")
    for i, seg in enumerate(v):
        if not (isinstance(seg, (list, tuple)) and len(seg) == 3 and all(is_finite_real(c) for c in seg)):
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
        >= 0, or None). Other JSON-serialisable keys are kept. The rules of
        the prompt that will show it apply: ``start``, ``goal`` and every
        path point lie on the map (``[0, width) x [0, height)``); at most
        :data:`MAX_EPISODE_SEGMENTS` segments per direction, :data:`MAX_EPISODE_PATH`
        path points and :data:`MAX_EPISODE_BYTES` bytes of JSON.

    Returns
    -------
    dict
        A copy with tuples turned into lists (what ``load`` will return).

    Raises
    ------
    StoreError
        Naming the first offending key and why.
    """
    try:
        return _validate_episode(episode)
    except RecursionError:
        # From repr() or json on a value nested thousands deep.
        raise StoreError("episode is nested too deeply to store") from None


def _validate_episode(episode) -> dict:
    if not isinstance(episode, dict):
        raise StoreError(f"an episode must be a dict, got {type(episode).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in episode]
    if missing:
        raise StoreError(f"episode is missing {', '.join(missing)}")
    _check_pair(episode["start"], "episode 'start'")
    _check_pair(episode["goal"], "episode 'goal'")
    size = episode["size"]
    size_ok = (is_int(size) and size > 0) or (
        isinstance(size, (list, tuple)) and len(size) == 2 and all(is_int(s) and s > 0 for s in size))
    if not size_ok:
        raise StoreError(f"episode 'size' must be a positive int or [width, height], got {size!r:.80}")
    dims = (size, size) if isinstance(size, int) else tuple(size)
    _check_on_map(episode["start"], dims, "episode 'start'")
    _check_on_map(episode["goal"], dims, "episode 'goal'")
    _check_segments(episode["horizontal"], "episode 'horizontal'")
    _check_segments(episode["vertical"], "episode 'vertical'")
    path = episode["path"]
    if not isinstance(path, (list, tuple)) or not path:
        raise StoreError("episode 'path' must be a non-empty list of [x, y]")
    if len(path) > MAX_EPISODE_PATH:
        raise StoreError(f"episode 'path' has {len(path)} points, at most {MAX_EPISODE_PATH}")
    for i, p in enumerate(path):
        _check_pair(p, f"episode 'path'[{i}]")
        _check_on_map(p, dims, f"episode 'path'[{i}]")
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
        if v is not None and not (is_finite_real(v) and v >= 0):
            raise StoreError(f"episode {k!r} must be a finite number >= 0 or null, got {v!r:.80}")
    try:
        # The round trip both proves serialisability and detaches the copy.
        text = json.dumps(episode, allow_nan=False)
        clean = json.loads(text)
    except (TypeError, ValueError) as exc:
        raise StoreError(f"episode is not JSON-serialisable: {exc}") from None
    if len(text) > MAX_EPISODE_BYTES:
        raise StoreError(f"episode is {len(text)} bytes as JSON, at most {MAX_EPISODE_BYTES}")
    return clean


def _reject_constant(name):
    raise ValueError(f"non-finite number {name} in JSON")


def _decode(data: bytes) -> Tuple[List[dict], List[str]]:
    """Valid episodes of a store file's bytes, and why each other one was skipped.

    Raises :class:`_Invalid` when the file as a whole is not a store.
    """
    try:
        doc = json.loads(data.decode("utf-8"), parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise _Invalid(f"not valid JSON ({exc})") from None
    except RecursionError:
        raise _Invalid("JSON nested too deeply") from None
    if not isinstance(doc, dict):
        raise _Invalid(f"top level is a {type(doc).__name__}, not an object")
    schema = doc.get("schema")
    if isinstance(schema, bool) or schema != SCHEMA_VERSION:
        raise _Invalid(f"schema is {schema!r}, expected {SCHEMA_VERSION}")
    episodes = doc.get("episodes")
    if not isinstance(episodes, list):
        raise _Invalid(f"'episodes' is a {type(episodes).__name__}, not a list")
    out, skipped = [], []
    for i, ep in enumerate(episodes):
        try:
            out.append(validate_episode(ep))
        except StoreError as exc:
            skipped.append(f"episode {i}: {exc}")
    return out, skipped


def _decode_all(data: bytes) -> List[dict]:
    """The episodes of a store that must be wholly valid (a seed)."""
    episodes, skipped = _decode(data)
    if skipped:
        raise _Invalid("; ".join(skipped))
    return episodes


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
    InputError
        ``capacity`` < 1 or ``lock_timeout`` <= 0, or ``path`` exists but is
        not a regular file (a FIFO, a device, a directory).
    StoreError
        ``seed_path`` cannot be read or is not a valid store.

    Notes
    -----
    Content that is not a valid store (bad JSON or UTF-8, nesting too deep,
    another schema version, larger than :data:`MAX_STORE_BYTES`) is renamed
    to ``<name>.corrupt-<UTC timestamp>`` with a warning, never deleted or
    overwritten; the store then continues from the seed or empty. A valid
    store holding episodes :func:`validate_episode` refuses is renamed the
    same way and rewritten with the good ones, each skipped one logged with
    its reason. An OS error reading or writing (permissions, disk full), or
    a path that stopped being a regular file, raises :class:`StoreError`
    instead, because moving the file would not help. Opening removes the
    temporary files a crashed write left (see ``_remove_stale_temporaries``).
    """

    def __init__(self, path, capacity: int = 10, seed_path=None, *, lock_timeout: float = 10.0):
        if not is_int(capacity) or capacity < 1:
            raise InputError(f"few-shot store capacity must be an integer >= 1, got {capacity!r}")
        if not (isinstance(lock_timeout, Real) and math.isfinite(lock_timeout) and lock_timeout > 0):
            raise InputError(f"lock_timeout must be a positive number of seconds, got {lock_timeout!r}")
        self._path = pathlib.Path(os.fspath(path))
        self._capacity = capacity
        self._lock_timeout = float(lock_timeout)
        self._lock_path = self._path.with_name(self._path.name + ".lock")
        try:
            mode = os.stat(self._path).st_mode
        except OSError:
            mode = None     # missing (an empty store) or unreachable (load says why)
        if mode is not None and not stat.S_ISREG(mode):
            # A FIFO would block every read, /dev/zero never ends: refuse the path itself.
            raise InputError(f"few-shot store path {str(self._path)!r} is not a regular file "
                              f"({file_kind(mode)})")
        self._seed: List[dict] = []
        self._seed_path = None if seed_path is None else pathlib.Path(os.fspath(seed_path))
        if self._seed_path is not None:
            try:
                data = read_regular(self._seed_path, MAX_STORE_BYTES)
            except NotRegularFileError as exc:
                raise StoreError(f"cannot read seed store {self._seed_path}: not a regular file "
                                 f"({exc.kind})") from None
            except FileTooLargeError as exc:
                raise StoreError(f"cannot read seed store {self._seed_path}: {exc.size} bytes, more than "
                                 f"any store ({MAX_STORE_BYTES})") from None
            except OSError as exc:
                raise StoreError(f"cannot read seed store {self._seed_path}: {exc.strerror or exc}") from None
            try:
                self._seed = _decode_all(data)
            except _Invalid as exc:
                raise StoreError(f"seed store {self._seed_path} is not a valid store: {exc}") from None
        self._remove_stale_temporaries()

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
        # whole old or a whole new file; only a file that needs repair takes
        # the lock, to re-check it before moving it aside.
        try:
            data = self._read_file()
        except FileTooLargeError:
            data = b""      # decided again under the lock
        if data is None:
            return copy.deepcopy(self._seed)[-self._capacity:]
        try:
            episodes, skipped = _decode(data)
            if not skipped:
                return episodes[-self._capacity:]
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

    def _read_file(self) -> Optional[bytes]:
        """The store file's bytes, or None when it does not exist.

        Raises :class:`StoreError` when it cannot be read or is not a
        regular file (never moved aside: renaming a device or a FIFO
        someone pointed the store at is not ours to do), :class:`FileTooLargeError`
        when it is larger than any store.
        """
        try:
            return read_regular(self._path, MAX_STORE_BYTES)
        except FileNotFoundError:
            return None
        except NotRegularFileError as exc:
            raise StoreError(f"cannot read few-shot store {self._path}: not a regular file ({exc.kind})") from None
        except FileTooLargeError:
            raise
        except OSError as exc:
            raise StoreError(f"cannot read few-shot store {self._path}: {exc.strerror or exc}") from None

    def _read_locked(self) -> List[dict]:
        continuing = f"from the seed {self._seed_path}" if self._seed_path else "empty"
        try:
            data = self._read_file()
        except FileTooLargeError as exc:
            aside = self._quarantine()
            _log.warning("few-shot store %s is %d bytes, more than any store (%d); moved it to %s "
                         "unread and continuing %s", self._path, exc.size, MAX_STORE_BYTES, aside.name, continuing)
            return copy.deepcopy(self._seed)
        if data is None:
            return copy.deepcopy(self._seed)
        try:
            episodes, skipped = _decode(data)
        except _Invalid as exc:
            aside = self._quarantine()
            _log.warning("few-shot store %s is corrupt (%s); moved it to %s and continuing %s",
                         self._path, exc, aside.name, continuing)
            return copy.deepcopy(self._seed)
        if skipped:
            # The original bytes go aside whole; the store keeps its good episodes.
            aside = self._quarantine()
            _log.warning("few-shot store %s: skipped %d episode(s) the prompt cannot use (%s); "
                         "the original file is kept as %s", self._path, len(skipped),
                         "; ".join(skipped), aside.name)
            if not episodes:
                return copy.deepcopy(self._seed)
            self._write_locked(episodes)
        return episodes

    def _remove_stale_temporaries(self) -> None:
        """Delete the temporary files crashed writes of this store left behind.

        Only names :meth:`_write_locked` makes (``.<name>.<8 random>.tmp``),
        only regular files older than :data:`STALE_TMP_SECONDS`, and only
        while holding the store's lock, taken without waiting: a writer
        holds it for as long as its temporary file exists.
        """
        pattern = re.compile(re.escape(f".{self._path.name}.") + r"[a-z0-9_]{8}\.tmp")
        directory = self._path.parent
        try:
            names = [n for n in os.listdir(directory) if pattern.fullmatch(n)]
        except OSError:
            return
        if not names:
            return
        try:
            fd = os.open(self._lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError:
            return
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                return      # a write is in progress, or the lock is unusable: leave them
            try:
                now = time.time()
                for name in names:
                    p = directory / name
                    try:
                        st = os.lstat(p)
                        if stat.S_ISREG(st.st_mode) and now - st.st_mtime > STALE_TMP_SECONDS:
                            os.unlink(p)
                            _log.info("removed %s, left by an interrupted write of %s", name, self._path)
                    except OSError:
                        continue
            finally:
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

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
