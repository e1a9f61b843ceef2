"""Errors of the guidance layer: a waypoint source that cannot deliver.

The planner catches :class:`SourceError` and falls back to its fallback
source; the LLM step travels up on the error's declared ``call`` field, so a
fallback still reports what was sent and received.
"""

from __future__ import annotations

from typing import Any, Optional

from ..core.errors import PlanningError

__all__ = ["SourceError", "LLMError"]


class SourceError(PlanningError):
    """A waypoint source could not propose waypoints (the planner falls back).

    Attributes
    ----------
    latency_s : float or None
        Seconds the source's LLM took to answer, when it did answer (an
        unusable answer still cost that long); None when no answer came.
    call : LLMCall or None
        What the LLM step sent and received
        (:class:`~illm_planner.guidance.llm_source.LLMCall`), when it got
        that far.
    """

    def __init__(self, *args, latency_s: Optional[float] = None, call: Optional[Any] = None):
        super().__init__(*args)
        self.latency_s = latency_s
        self.call = call


class LLMError(SourceError):
    """The LLM could not be reached or its answer was unusable."""
