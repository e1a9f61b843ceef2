"""The kernels' on-disk cache is keyed by the whole kernels package, not by each kernel's own file."""

import importlib.util
import shutil
import sys

from illm_planner.core import kernels
from illm_planner.core.kernels import astar, jit


def _stamp_of(package_dir):
    """PACKAGE_STAMP as jit.py computes it for a copy of the package at ``package_dir``."""
    spec = importlib.util.spec_from_file_location("_jit_copy", package_dir / "jit.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["_jit_copy"] = mod
    try:
        spec.loader.exec_module(mod)
    finally:
        del sys.modules["_jit_copy"]
    return mod.PACKAGE_STAMP


def test_a_change_to_a_sibling_helper_module_changes_every_kernels_stamp(tmp_path):
    # astar.py inlines helpers of heaps.py: editing heaps.py must invalidate astar's cache too.
    copy = tmp_path / "kernels"
    shutil.copytree(jit._PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = _stamp_of(copy)
    assert before == jit.PACKAGE_STAMP
    (copy / "heaps.py").write_text((copy / "heaps.py").read_text() + "\n# a changed helper\n")
    assert _stamp_of(copy) != before


def test_the_kernels_are_cached_under_the_package_stamp():
    for dispatcher in (astar.astar_run, astar.astar_radix_run, kernels.string_pull, kernels.squared_distance):
        assert dispatcher._cache._cache_file._source_stamp == jit.PACKAGE_STAMP
