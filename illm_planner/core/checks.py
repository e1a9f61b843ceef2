"""The one test of "a number" every check of a value uses.

``bool`` is an ``int`` in Python, so ``isinstance(True, Real)`` holds and
``True`` would pass as 1; a ROS parameter or a JSON value of the wrong type
must be refused instead. Range checks stay with their callers (each says
which range in its own error message).
"""

from __future__ import annotations

import math
from numbers import Real

__all__ = ["is_finite_real", "is_int"]


def is_finite_real(value) -> bool:
    """True for a finite real number (int, float, numpy scalars), never for a bool, nan or inf."""
    return isinstance(value, Real) and not isinstance(value, bool) and math.isfinite(value)


def is_int(value) -> bool:
    """True for a Python ``int`` that is not a ``bool``."""
    return isinstance(value, int) and not isinstance(value, bool)
