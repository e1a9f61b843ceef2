"""The waypoint sources by name: the one place a source is registered.

The planner, the configuration check, the CLI's choices and the evaluation
all read :data:`SOURCES`, so a new source is its module (a
:class:`~illm_planner.guidance.source.WaypointSource` subclass) and one entry
in the list below.
"""

from __future__ import annotations

from typing import Dict, Type

from ..core.errors import InputError
from .coarse import CoarseSource
from .llm_source import LLMWaypointSource
from .simulated import SimulatedSource
from .source import NoWaypoints, WaypointSource

__all__ = ["SOURCES", "PLANNER_SOURCES", "FALLBACK_SOURCES", "make_source"]

#: Every source, by its ``name``, in the order the choices are listed.
SOURCES: Dict[str, Type[WaypointSource]] = {cls.name: cls for cls in (
    LLMWaypointSource,
    CoarseSource,
    NoWaypoints,
    SimulatedSource,
)}

#: What the planner may be configured with (not the ones needing an optimal path).
PLANNER_SOURCES = tuple(name for name, cls in SOURCES.items() if not cls.needs_reference)
#: What the planner may fall back to: sources that need neither an LLM nor an optimal path.
FALLBACK_SOURCES = tuple(name for name in PLANNER_SOURCES if not SOURCES[name].uses_llm)


def make_source(name: str, settings) -> WaypointSource:
    """The source registered as ``name``, built from ``settings`` (a PlannerConfig or alike).

    Raises
    ------
    InputError
        No source has that name.
    """
    try:
        cls = SOURCES[name]
    except KeyError:
        raise InputError(f"unknown waypoint source {name!r}; expected one of {', '.join(SOURCES)}") from None
    return cls(settings)
