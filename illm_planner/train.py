"""Incremental learning without an LLM: coarse-source demonstrations for the store.

A freshly configured LLM learns from the few-shot store. ``illm-planner
train --teacher coarse`` fills it with episodes whose "LLM path" is the
coarse planner's corner path, written in prompt coordinates exactly as an
LLM answer would be, and admitted by the same three thresholds the paper
applies to LLM episodes: the waypoints, mapped back, cleaned and selected
as the ``llm`` source would, must guide Opt-A* to a path within
``theta_length`` of optimal using at most ``theta_time`` / ``theta_memory``
of plain Opt-A*'s time and memory. Each stored episode says ``"source":
"coarse"``.
"""

from __future__ import annotations

from .core.search import plan_path
from .guidance.barriers import prompt_view
from .guidance.coarse import coarse_factor, coarse_waypoints
from .guidance.learning import qualifies
from .guidance.waypoints import clean_waypoints, select_waypoints
from .planner import IllmPlanner, LearnOutcome, search_memory_bytes

__all__ = ["coarse_episode"]


def coarse_episode(planner: IllmPlanner, grid, start, goal) -> LearnOutcome:
    """Propose, judge and (when it qualifies) store one coarse demonstration."""
    cfg = planner.config
    if planner.store is None:
        return LearnOutcome(False, "no few-shot store configured")
    corners = coarse_waypoints(grid, start, goal, factor=coarse_factor(grid, cfg.coarse_extent))
    view = prompt_view(grid, cfg.prompt_max_extent, cfg.prompt_max_segments)
    query = view.query(start, goal)
    path = [list(query["start"])]
    for x, y in corners:
        p = list(view.to_prompt(x, y))
        if p != path[-1]:
            path.append(p)
    if path[-1] != list(query["goal"]):
        path.append(list(query["goal"]))
    report = clean_waypoints([tuple(p) for p in path[1:-1]], grid, start, goal,
                             to_cell=view.from_prompt, snap_radius=cfg.snap_radius)
    selected = select_waypoints(report.valid, start, goal, cfg.selection, cfg.select_count,
                                seed=cfg.selection_seed)
    guided = plan_path(grid, start, goal, waypoints=selected, connectivity=cfg.connectivity,
                       top_k=cfg.top_k, guidance="paper")
    base = plan_path(grid, start, goal, connectivity=cfg.connectivity)
    verdict = qualifies(guided.length, base.length, guided.search_ms, base.search_ms,
                        search_memory_bytes(guided), search_memory_bytes(base),
                        cfg.theta_length, cfg.theta_time, cfg.theta_memory)
    if not verdict.ok:
        return LearnOutcome(False, verdict.reason, verdict)
    episode = dict(query, path=path, source="coarse", length_ratio=verdict.length_ratio,
                   time_ratio=verdict.time_ratio, memory_ratio=verdict.memory_ratio)
    return LearnOutcome(True, verdict.reason, verdict, len(planner.store.append(episode)))
