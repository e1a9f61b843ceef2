"""The config, planner and map a plan runs on, swapped together, and the count of plans using each planner.

A plan leases the current triple once and finishes on it, whatever changes
meanwhile. A parameter change swaps in a new (config, planner) and maybe a
re-applied map as one reference; the planner it replaced is closed (its
LLM sessions released) as soon as no plan uses it: at once when it is idle,
else by the last plan using it, when that plan returns, so the change never
waits for a slow LLM.

No rclpy import.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Callable, Dict, Generic, Optional, TypeVar

from ..config import PlannerConfig

__all__ = ["Active", "PlannerLease"]

MapT = TypeVar("MapT")


@dataclass(frozen=True)
class Active(Generic[MapT]):
    """What one plan runs on: the config, the planner built from it, and the map (None before one arrived)."""

    config: PlannerConfig
    planner: Any
    map: Optional[MapT]


class PlannerLease(Generic[MapT]):
    """The current :class:`Active`, and how many plans use each planner.

    Parameters
    ----------
    config, planner
        The start-up pair.
    close : callable
        ``close(planner)``: release a planner nothing uses any more; must not raise.
    """

    def __init__(self, config: PlannerConfig, planner, *, close: Callable[[Any], None]):
        self._close = close
        # Guards _current and _users: which planner each running plan uses,
        # so a replaced one is closed exactly once, when nothing uses it.
        self._lock = threading.Lock()
        self._current: Active[MapT] = Active(config, planner, None)
        self._users: Dict[int, int] = {}  # id(planner) -> plans using it (the planner is alive while counted)

    @property
    def current(self) -> Active[MapT]:
        """The triple a plan starting now would get (not counted as a use)."""
        return self._current

    def take(self) -> Active[MapT]:
        """The current triple, counted as in use until :meth:`give_back`."""
        with self._lock:
            active = self._current
            key = id(active.planner)
            self._users[key] = self._users.get(key, 0) + 1
            return active

    def give_back(self, active: Active[MapT]) -> None:
        """End a use; the last use of a replaced planner closes it."""
        planner = active.planner
        with self._lock:
            key = id(planner)
            left = self._users.pop(key) - 1
            if left:
                self._users[key] = left
            retired = left == 0 and self._current.planner is not planner
        if retired:
            self._close(planner)

    def set_map(self, new_map: MapT, unless: Optional[Callable[[Active[MapT]], bool]] = None) -> bool:
        """Make ``new_map`` current with the config in use, unless ``unless(current)`` says no.

        Returns False, changing nothing, when ``unless`` refused (e.g. the
        map was converted under a config that has since changed).
        """
        with self._lock:
            current = self._current
            if unless is not None and unless(current):
                return False
            self._current = Active(current.config, current.planner, new_map)
            return True

    def swap(self, config: PlannerConfig, planner, new_map: Optional[MapT], *, expected_map: Optional[MapT]) -> bool:
        """Make (config, planner, map) current, unless the map is no longer ``expected_map``.

        ``new_map`` is ``expected_map`` re-applied to ``config``; when another
        map arrived meanwhile nothing changes and False says so (re-apply to
        that one). The replaced planner is closed now if no plan uses it.
        """
        with self._lock:
            if self._current.map is not expected_map:
                return False
            old = self._current.planner
            self._current = Active(config, planner, new_map)
            retired = planner is not old and id(old) not in self._users
        if retired:
            self._close(old)
        return True

    def close_current(self) -> None:
        """Close the planner in use now (the node is going away), even if a plan still uses it."""
        self._close(self._current.planner)
