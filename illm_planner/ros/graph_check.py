"""A check of the ROS graph the node makes once after start-up: is its name taken twice?

Two nodes of one fully qualified name both serve the plan requests and both
take the parameter changes, and nothing in ROS refuses the second one; so the
node looks once discovery has had a moment, and warns.
"""

from __future__ import annotations

from typing import Callable

__all__ = ["schedule_duplicate_name_check"]


def schedule_duplicate_name_check(node, delay: float, callback_group, log: Callable[[str, str], None]):
    """Check, once after ``delay`` seconds, whether another node has ``node``'s name; returns the timer."""
    timer = None

    def check() -> None:
        try:
            timer.cancel()
            me = (node.get_name(), node.get_namespace())
            count = sum(1 for entry in node.get_node_names_and_namespaces() if tuple(entry) == me)
            if count > 1:
                log("warning", f"{count} nodes are named {node.get_fully_qualified_name()!r} on this graph: "
                               "each serves the plan requests and takes the parameter changes; give each "
                               "its own name (--ros-args -r __node:=NAME) or namespace")
        except Exception as exc:  # noqa: BLE001 - a check, never a reason to stop
            log("warning", f"could not check the graph for a node of the same name: {exc}")

    timer = node.create_timer(delay, check, callback_group=callback_group)
    return timer
