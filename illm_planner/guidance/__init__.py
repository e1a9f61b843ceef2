"""Waypoint guidance: barriers, the prompt, the LLM client, waypoint parsing and selection,
the waypoint sources, the few-shot store and the learning thresholds.

Imports :mod:`illm_planner.core` only.
"""
