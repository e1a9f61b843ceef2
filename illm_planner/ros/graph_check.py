"""A check of the ROS graph the node makes once after start-up: is its name taken twice?

Two nodes of one fully qualified name both serve the plan requests and both
take the parameter changes, and nothing in ROS refuses the second one; so the
node looks every few seconds for a while after start-up (discovery of the other
node may take a moment, or the other node may start later), and warns once.
"""

from __future__ import annotations

from typing import Callable

__all__ = ["schedule_duplicate_name_check"]


#: How many times the graph is looked at (every ``delay`` seconds) before the check gives up.
CHECKS = 15


def schedule_duplicate_name_check(node, delay: float, callback_group, log: Callable[[str, str], None]):
    """Check every ``delay`` seconds, :data:`CHECKS` times, whether another node has ``node``'s name.

    Warns once, then stops; returns the timer.
    """
    timer = None
    left = [CHECKS]

    def check() -> None:
        try:
            left[0] -= 1
            if left[0] <= 0:
                timer.cancel()
            me = (node.get_name(), node.get_namespace())
            count = sum(1 for entry in node.get_node_names_and_namespaces() if tuple(entry) == me)
            if count > 1:
                timer.cancel()
                log("warning", f"{count} nodes are named {node.get_fully_qualified_name()!r} on this graph: "
                               "each serves the plan requests and takes the parameter changes; give each "
                               "its own name (--ros-args -r __node:=NAME) or namespace")
        except Exception as exc:  # noqa: BLE001 - a check, never a reason to stop
            log("warning", f"could not check the graph for a node of the same name: {exc}")

    timer = node.create_timer(delay, check, callback_group=callback_group)
    return timer
