"""The kernels' decorator: ``numba.njit`` with an on-disk cache keyed by the whole package.

numba keys a cached function by the source of its own file only, but the
kernels inline helpers from their sibling modules (:mod:`.common`,
:mod:`.heaps`, :mod:`.tiles`): a cache keyed per file would keep serving a
loop compiled against a helper that has since changed. :func:`kernel`
stamps every cache entry with a hash of all the package's sources instead,
so a change anywhere in it recompiles everything, and an unchanged
package loads whatever cache is next to it, whichever way it was installed
(the build fills one, see ``setup.py`` and :mod:`.precompile`).
"""

import hashlib
from pathlib import Path

from numba import njit

try:  # numba internals: without them, numba's own per-file cache stamp
    from numba.core.caching import FunctionCache, IndexDataCacheFile
except ImportError:  # pragma: no cover - a numba that moved them
    FunctionCache = IndexDataCacheFile = None
try:  # numba's (private) switch for its reference-counting runtime; without it, refcounts stay on
    from numba.core.options import DefaultOptions
    _NO_REFCOUNTS = {"_nrt": False} if hasattr(DefaultOptions, "_nrt") else {}
except ImportError:  # pragma: no cover - a numba that moved it
    _NO_REFCOUNTS = {}

_PACKAGE = Path(__file__).resolve().parent


def _package_stamp() -> str:
    h = hashlib.sha256()
    for p in sorted(_PACKAGE.glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


PACKAGE_STAMP = _package_stamp()


def _package_cache(py_func):
    """numba's per-function cache, its freshness stamp the package's hash rather than one file's."""
    cache = FunctionCache(py_func)
    cache._cache_file = IndexDataCacheFile(cache_path=cache.cache_path, filename_base=cache._impl.filename_base,
                                           source_stamp=PACKAGE_STAMP)
    return cache


def kernel(fn=None, *, refcounts=True, **options):
    """``njit(**options)`` with the package-stamped cache; usable bare or with options.

    ``refcounts=False`` compiles the kernel, and every helper it calls,
    without numba's reference counting of arrays. numba increfs an array
    when it enters a helper and decrefs it when it leaves, two atomic
    instructions and two calls each, and its pruning pass cannot remove the
    pair around a helper with a loop in it (a heap's sift). In a search
    loop that is every push and pop: the guided loop spent about a third
    of its time there (``illm-planner bench-guided``). Such a kernel must
    not allocate (numba refuses ``np.empty`` in it, at compile time) and
    touches only the arrays its caller passed in, which the caller keeps
    alive for the call.
    """
    if fn is None:
        return lambda f: kernel(f, refcounts=refcounts, **options)
    dispatcher = njit(**options, **({} if refcounts else _NO_REFCOUNTS))(fn)
    if options.get("cache") and FunctionCache is not None:
        dispatcher._cache = _package_cache(dispatcher.py_func)
    return dispatcher


def inline(fn):
    """A helper numba inlines into its callers (compiled with them, so nothing of its own to cache)."""
    return njit(inline="always")(fn)
