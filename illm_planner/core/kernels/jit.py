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


def kernel(fn=None, **options):
    """``njit(**options)`` with the package-stamped cache; usable bare or with options."""
    if fn is None:
        return lambda f: kernel(f, **options)
    dispatcher = njit(**options)(fn)
    if options.get("cache") and FunctionCache is not None:
        dispatcher._cache = _package_cache(dispatcher.py_func)
    return dispatcher


def inline(fn):
    """A helper numba inlines into its callers (compiled with them, so nothing of its own to cache)."""
    return njit(inline="always")(fn)
