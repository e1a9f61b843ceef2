"""Exceptions raised by illm_planner.

Every planning failure a caller can act on has its own class, so a ROS node
can log one line naming the reason and a CLI can map it to an exit code.
All derive from :class:`PlanningError`; bad input (maps, files, parameters)
derives from :class:`InputError` as well, so ``except ValueError`` keeps
working for callers that do not know this package.
"""

__all__ = [
    "PlanningError",
    "InputError",
    "MapError",
    "OutOfBoundsError",
    "StartOccupiedError",
    "GoalOccupiedError",
    "NoPathError",
    "SearchLimitError",
    "SearchCancelledError",
    "short_repr",
]


class PlanningError(Exception):
    """Base class of every error this package raises on purpose."""


class InputError(PlanningError, ValueError):
    """The caller gave something malformed."""


class MapError(InputError):
    """A map file or message cannot be turned into a grid."""


class OutOfBoundsError(InputError):
    """A start, goal or waypoint lies outside the map."""


class StartOccupiedError(PlanningError):
    """The start cell is an obstacle (or unknown while unknown is blocked)."""


class GoalOccupiedError(PlanningError):
    """The goal cell is an obstacle and no free cell lies within tolerance."""


class NoPathError(PlanningError):
    """Start and goal are not connected.

    Attributes
    ----------
    expansions : int or None
        Expansions the search spent finding out (every cell it could
        reach), when a search raised it; a plan's budget counts them.
    """

    def __init__(self, *args, expansions=None):
        super().__init__(*args)
        self.expansions = expansions


class SearchLimitError(PlanningError):
    """The search hit ``max_expansions`` or its deadline before the goal."""


class SearchCancelledError(SearchLimitError):
    """The caller's cancel event was set while the search ran (e.g. the node is shutting down)."""


def short_repr(value, limit: int = 64) -> str:
    """``repr(value)`` for a message, cut to about ``limit`` characters.

    Error messages and logs echo what a client sent (a frame id, a path);
    a 10 kB frame id would otherwise be copied whole into every log line
    and diagnostics message that names it.
    """
    text = repr(value)
    if len(text) <= limit:
        return text
    size = f" ({len(value)} characters)" if isinstance(value, (str, bytes)) else ""
    return text[:limit] + "..." + size
