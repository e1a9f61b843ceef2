"""The Examples sections of the package's docstrings run, and print what they say.

Three of them had drifted (a path length from before the no-corner-cutting
rule, landmark counts from before the heuristic refused useless landmarks
and before there were sixteen candidates) with nothing to notice: a reader
copying them got other figures than the text promised.
"""

import doctest
import importlib
import pkgutil

import pytest

import illm_planner
import msg_adapters


def _modules():
    for pkg in (illm_planner, msg_adapters):
        yield pkg.__name__
        for info in pkgutil.walk_packages(pkg.__path__, prefix=pkg.__name__ + "."):
            yield info.name


def _with_examples():
    finder = doctest.DocTestFinder(exclude_empty=True)
    out = []
    for name in _modules():
        module = importlib.import_module(name)
        tests = [t for t in finder.find(module, name) if t.examples]
        if tests:
            out.append(name)
    return out


MODULES = _with_examples()


def test_the_package_has_docstring_examples_to_check():
    assert len(MODULES) >= 3, MODULES


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_print_what_they_say(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE, report=True, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples in {name} print something else"
