"""Fixtures shared by the node tests."""

import pytest
from ros_harness import RosHarness


@pytest.fixture
def ros():
    """A :class:`RosHarness` (own context, executor, map publisher and client), closed after the test."""
    h = RosHarness()
    try:
        yield h
    finally:
        h.close()
