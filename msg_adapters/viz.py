"""Waypoints -> ``visualization_msgs/MarkerArray``; plan results -> ``diagnostic_msgs``."""

from __future__ import annotations

from typing import Iterable, Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from illm_planner.core.grid import Grid

from ._common import to_time_msg

__all__ = ["markers_from_waypoints", "diagnostics_from_result", "diagnostics_from_failure",
           "WAYPOINT_NAMESPACES", "DIAGNOSTIC_NAME", "HARDWARE_ID"]

DIAGNOSTIC_NAME = "illm_planner: plan"
HARDWARE_ID = "illm_planner"
#: Characters of the LLM's reply a diagnostic carries (diagnostic values are meant to be short).
LLM_REPLY_CHARS = 500
WAYPOINT_NAMESPACES = ("raw", "valid", "selected")

# raw = what the source proposed (grey), valid = survived snapping/dropping
# (blue), selected = what the search is guided through (green, largest).
_STYLE = {
    "raw": (ColorRGBA(r=0.6, g=0.6, b=0.6, a=0.8), 2.0),
    "valid": (ColorRGBA(r=0.1, g=0.4, b=1.0, a=0.9), 2.5),
    "selected": (ColorRGBA(r=0.0, g=0.85, b=0.2, a=1.0), 3.5),
}
# Spheres smaller than this are invisible in RViz on a fine map.
_MIN_DIAMETER_M = 0.05


def _points(cells, grid: Grid):
    arr = np.asarray(list(cells) if not isinstance(cells, np.ndarray) else cells, dtype=float)
    if arr.size == 0:
        return []
    arr = arr.reshape(-1, 2)
    wx, wy = grid.cell_to_world(arr[:, 0], arr[:, 1])
    return [Point(x=float(x), y=float(y), z=0.0) for x, y in zip(np.ravel(wx), np.ravel(wy))]


def markers_from_waypoints(raw: Iterable, valid: Iterable, selected: Iterable, grid: Grid,
                           stamp=None) -> MarkerArray:
    """Three ``SPHERE_LIST`` markers (namespaces raw, valid, selected), after a ``DELETEALL``.

    Parameters
    ----------
    raw, valid, selected : iterables of (x, y) cells
        Waypoints as proposed, as kept, and as used by the search. Raw ones may
        lie off the map; they are drawn where they would be.
    grid : Grid
        Gives the frame and the cell -> world conversion.
    stamp : builtin_interfaces.msg.Time or rclpy.time.Time, optional

    Returns
    -------
    visualization_msgs.msg.MarkerArray
        ``DELETEALL`` first so waypoints of an earlier plan disappear, then one
        marker per namespace, always present (possibly with no points).
    """
    t = to_time_msg(stamp)
    frame_id = grid.frame.frame_id
    out = MarkerArray()
    clear = Marker()
    clear.header.frame_id = frame_id
    clear.header.stamp = t
    clear.action = Marker.DELETEALL
    markers = [clear]
    for i, (ns, cells) in enumerate(zip(WAYPOINT_NAMESPACES, (raw, valid, selected))):
        color, cells_diameter = _STYLE[ns]
        d = max(_MIN_DIAMETER_M, cells_diameter * grid.frame.resolution)
        m = Marker()
        m.header.frame_id = frame_id
        m.header.stamp = t
        m.ns = ns
        m.id = i
        m.type = Marker.SPHERE_LIST
        m.action = Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = float(d)
        m.color = color
        m.points = _points(cells, grid)
        markers.append(m)
    out.markers = markers
    return out


def _fmt_ms(v: Optional[float]) -> str:
    return "n/a" if v is None else f"{float(v):.3f}"


def _opt(v) -> str:
    return "n/a" if v is None else str(v)


def diagnostics_from_result(result, stamp=None, *, resolution: Optional[float] = None) -> DiagnosticArray:
    """One ``DiagnosticStatus`` describing a finished plan.

    Parameters
    ----------
    result : PlanResult
        Read through its one serialisation, :meth:`PlanResult.as_dict
        <illm_planner.planner.PlanResult.as_dict>`.
    stamp : builtin_interfaces.msg.Time or rclpy.time.Time, optional
    resolution : float, optional
        Metres per cell, for ``length_m``.

    Notes
    -----
    Level OK, or WARN when the waypoint source fell back (e.g. the LLM was
    unreachable). Keys: source, fallback, waypoints_raw, waypoints_valid,
    waypoints_selected, dropped, llm_ms, search_ms, expansions, length_cells,
    length_m (when ``resolution`` is given), path_cells, memory_bytes; when
    the result has them cost, min_clearance and mean_clearance (metres when
    ``resolution`` is given, else cells); and
    when an LLM was asked (also after a fallback): llm_examples_used,
    llm_prompt_tokens, llm_completion_tokens, llm_max_tokens, llm_finish_reason,
    llm_response_format, llm_prompt_throughput (tokens/s, "(guess)" until
    measured), llm_time_budget_tokens, llm_expected_prompt_s, llm_answer_throughput
    (tokens/s), llm_answer_points (most points asked for), llm_waypoints
    (the LLM's points, count), llm_dropped, llm_reply (capped at
    :data:`LLM_REPLY_CHARS`), and llm_route_check (the route guard's verdict)
    when it ran.
    """
    t = to_time_msg(stamp)
    d = result.as_dict()
    fallback = d["fallback"]
    length = float(d["length"])
    values = [
        ("source", str(d["source"])),
        ("fallback", fallback or ""),
        ("waypoints_raw", str(len(d["waypoints_raw"]))),
        ("waypoints_valid", str(len(d["waypoints_valid"]))),
        ("waypoints_selected", str(len(d["waypoints_selected"]))),
        ("dropped", ", ".join(f"{k}={v}" for k, v in sorted(d["dropped"].items()))),
        ("llm_ms", _fmt_ms(d["llm_ms"])),
        ("search_ms", _fmt_ms(d["search_ms"])),
        ("expansions", str(d["expansions"])),
        ("length_cells", f"{length:.3f}"),
    ]
    if resolution is not None:
        values.append(("length_m", f"{length * float(resolution):.3f}"))
    values += [
        ("path_cells", str(d["path_cells"])),
        ("memory_bytes", str(d["memory_bytes"])),
    ]
    for key in ("cost", "min_clearance", "mean_clearance"):
        v = d[key]
        if v is not None:
            # Clearance is a distance: metres when the resolution is known (the node speaks metres).
            scale = float(resolution) if resolution is not None and key != "cost" else 1.0
            values.append((key, f"{float(v) * scale:.3f}"))
    llm = d["llm"]
    if llm:
        reply = llm["reply"] or ""
        values += [
            ("llm_examples_used", f"{_opt(llm['examples_used'])}/{_opt(llm['examples_available'])}"),
            ("llm_prompt_tokens", _opt(llm["prompt_tokens"])),
            ("llm_completion_tokens", _opt(llm["completion_tokens"])),
            ("llm_max_tokens", _opt(llm["max_tokens"])),
            ("llm_finish_reason", _opt(llm["finish_reason"])),
            ("llm_response_format", _opt(llm["response_format"])),
            # The time budget: the server's prompt throughput (measured or the
            # starting guess), the prompt tokens it allows, the expected reading time.
            ("llm_prompt_throughput", "n/a" if llm.get("prompt_throughput") is None else
             f"{float(llm['prompt_throughput']):.1f}" + ("" if llm.get("throughput_measured") else " (guess)")),
            ("llm_time_budget_tokens", _opt(llm.get("time_budget_tokens"))),
            ("llm_expected_prompt_s", _opt(llm.get("expected_prompt_s"))),
            # The answer fitted to the time left: its writing rate, the points it was asked for.
            ("llm_answer_throughput", _opt(llm.get("answer_throughput"))),
            ("llm_answer_points", _opt(llm.get("answer_points"))),
            ("llm_waypoints", str(len(llm["points"]))),
            ("llm_dropped", ", ".join(f"{k}={v}" for k, v in sorted(llm["dropped"].items()))),
            ("llm_reply", reply[:LLM_REPLY_CHARS] + ("..." if len(reply) > LLM_REPLY_CHARS else "")),
        ]
        check = llm["route_check"]
        if check:
            values.append(("llm_route_check", check["reason"] or
                           f"used: route {check['llm_route']:.1f} cells against the coarse "
                           f"{check['coarse_route']:.1f} (margin {100 * check['margin']:g} %)"))
    st = DiagnosticStatus()
    st.name = DIAGNOSTIC_NAME
    st.hardware_id = HARDWARE_ID
    if fallback:
        st.level = DiagnosticStatus.WARN
        st.message = f"planned with {values[0][1]} waypoints after fallback: {fallback}"
    else:
        st.level = DiagnosticStatus.OK
        st.message = f"planned with {values[0][1]} waypoints"
    st.values = [KeyValue(key=k, value=v) for k, v in values]
    arr = DiagnosticArray()
    arr.header.stamp = t
    arr.status = [st]
    return arr


# Longest failure reason copied into a diagnostics message: a reason built
# from what a client sent must not turn /diagnostics into an echo of it.
MAX_REASON_CHARS = 1000


def diagnostics_from_failure(reason: str, stamp=None) -> DiagnosticArray:
    """An ERROR ``DiagnosticStatus`` for a plan request that produced no path.

    The reason is cut to :data:`MAX_REASON_CHARS` characters.
    """
    reason = str(reason)
    if len(reason) > MAX_REASON_CHARS:
        reason = reason[:MAX_REASON_CHARS] + f"... ({len(reason)} characters)"
    st = DiagnosticStatus()
    st.name = DIAGNOSTIC_NAME
    st.hardware_id = HARDWARE_ID
    st.level = DiagnosticStatus.ERROR
    st.message = f"no plan: {reason}"
    st.values = [KeyValue(key="failure", value=reason)]
    arr = DiagnosticArray()
    arr.header.stamp = to_time_msg(stamp)
    arr.status = [st]
    return arr
