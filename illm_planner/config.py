"""The one frozen configuration object: every parameter declared once, and the pure function that validates it.

Each field of :class:`PlannerConfig` is declared with :func:`_param`: its
name, type and default are the field's, and the same line gives its
description, bounds or choices, whether it is re-applied to the current map
when it changes, whether the node lets it change after start-up, and its CLI
flag. Everything else reads :data:`PARAMETERS`, the table built from those
fields: :func:`validate_config`, the ROS node's ParameterDescriptors
(:mod:`illm_planner.ros.parameters`), the CLI and evaluation flags
(:func:`add_config_arguments`), ``config/illm_planner.yaml`` and the table in
``docs/ros2_node.md`` (:mod:`illm_planner.parameter_docs`, kept equal by a
test). Adding a parameter is one ``_param`` line here and its consumer.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from dataclasses import dataclass, field, fields
from typing import Any, Dict, Iterable, Mapping, Optional, Tuple

from .core.checks import is_finite_real, is_int
from .core.errors import InputError
from .guidance.llm_client import DEFAULT_PROMPT_THROUGHPUT, RESPONSE_FORMATS, redact_url
from .guidance.registry import FALLBACK_SOURCES, PLANNER_SOURCES, SOURCES
from .guidance.source import resolve_source

__all__ = ["ConfigError", "PlannerConfig", "validate_config", "config_from_mapping", "WAYPOINT_SOURCES",
           "SELECTION_STRATEGIES", "config_from_env", "Limits", "NUMERIC_LIMITS", "Parameter",
           "PARAMETERS", "MAP_POLICY_FIELDS", "READ_ONLY_FIELDS", "add_config_arguments",
           "config_changes_from_args"]

#: ``auto`` and every registered source the planner can run (guidance.registry).
WAYPOINT_SOURCES = ("auto",) + PLANNER_SOURCES
SELECTION_STRATEGIES = ("start", "uniform", "goal", "random", "all")
#: How the answer schema is sent (see :class:`illm_planner.guidance.llm_client.LLMConfig`).
LLM_RESPONSE_FORMATS = RESPONSE_FORMATS


class ConfigError(InputError):
    """A configuration value (a node parameter, a CLI setting) is out of range or inconsistent.

    Raised here and by what builds a planner from a config; the guidance code
    below refuses a bad argument with a plain :class:`InputError`.
    """


@dataclass(frozen=True)
class Limits:
    """The range of one numeric field: ``low <= value <= high`` (``low < value`` when ``low_open``).

    Integer fields may also have a ``step`` (allowed values ``low, low + step, ...``).
    """

    low: float
    high: float
    step: int = 1
    low_open: bool = False


@dataclass(frozen=True)
class Parameter:
    """One parameter of the planner and its node, as declared on its :class:`PlannerConfig` field.

    Attributes
    ----------
    name, type, default
        The field's name, type (bool, int, float, str, or tuple for a list of
        non-empty strings, a ROS string array) and default.
    description : str
        One line: what it does, with its unit.
    limits : Limits or None
        The range of a numeric parameter (every numeric one has a finite upper bound).
    choices : tuple
        The allowed values of a string parameter (empty: any string).
    map_policy : bool
        Changing it re-applies the map policy to the current map
        (:class:`illm_planner.map_policy.MapPolicy`).
    read_only : bool
        Fixed at the node's start-up.
    flags : tuple of str
        The CLI flags that set it (first is the main one); empty: node only.
    """

    name: str
    type: type
    default: Any
    description: str
    limits: Optional[Limits] = None
    choices: Tuple[str, ...] = ()
    map_policy: bool = False
    read_only: bool = False
    flags: Tuple[str, ...] = ()

    @property
    def node_description(self) -> str:
        """The description the node and its YAML file give: with "read-only after start-up" when it is."""
        return self.description + (" (read-only after start-up)" if self.read_only else "")

    @property
    def type_name(self) -> str:
        """``bool``, ``int``, ``float``, ``str`` or ``str[]`` (a list of strings)."""
        return "str[]" if self.type is tuple else self.type.__name__

    @property
    def span(self) -> str:
        """The range as text, e.g. ``1..100``, ``> 0..600``, ``4..8 step 4`` (empty without limits)."""
        lim = self.limits
        if lim is None:
            return ""
        low, high = (f"{int(lim.low)}", f"{int(lim.high)}") if self.type is int else (f"{lim.low:g}", f"{lim.high:g}")
        return f"{'> ' if lim.low_open else ''}{low}..{high}{f' step {lim.step}' if lim.step > 1 else ''}"


_NO_FLAG = ()


def _param(default, description: str, *, limits: Optional[Limits] = None, choices: Tuple[str, ...] = (),
           map_policy: bool = False, read_only: bool = False, flags: Optional[Tuple[str, ...]] = None):
    """A :class:`PlannerConfig` field and its :class:`Parameter` declaration (``flags=None``: ``--name``)."""
    meta = dict(description=description, limits=limits, choices=choices, map_policy=map_policy,
                read_only=read_only, flags=flags)
    return field(default=default, metadata={"parameter": meta})


@dataclass(frozen=True)
class PlannerConfig:
    """Every setting of the planner and its node.

    Distances the node exposes in metres (``robot_radius``, ``default_tolerance``,
    ``inflation_radius``; ``cost_scaling_factor`` is per metre) are converted
    to cells with the map's resolution when a map arrives. Each field's
    declaration (:func:`_param`) is the one place that parameter is described.
    """

    # -- map and motion model
    map_topic: str = _param("map", "OccupancyGrid topic to plan on",
                            read_only=True, flags=_NO_FLAG)
    max_map_cells: int = _param(
        64_000_000, "largest map taken from the topic, in cells (width x height); a larger one is refused "
        "before it is converted",
        limits=Limits(1, 1_000_000_000), flags=_NO_FLAG)
    occupied_threshold: int = _param(65, "map values >= this are obstacles", limits=Limits(1, 100),
                                     map_policy=True)
    allow_unknown: bool = _param(False, "plan through unknown (-1) cells", map_policy=True)
    robot_radius: float = _param(0.0, "obstacle inflation radius in metres (rounded up to cells)",
                                 limits=Limits(0.0, 5.0), map_policy=True, flags=_NO_FLAG)
    default_tolerance: float = _param(0.0, "goal tolerance in metres when a request asks for 0",
                                      limits=Limits(0.0, 100.0), flags=_NO_FLAG)
    connectivity: int = _param(8, "grid connectivity: 4 or 8 (8 = no corner cutting)",
                               limits=Limits(4, 8, step=4))
    # -- costs and smoothing
    cost_weight: float = _param(
        0.0, "a move of length d into a cell of cost v costs d*(1 + cost_weight*v/100); 0 = binary map",
        limits=Limits(0.0, 100.0), map_policy=True)
    inflation_radius: float = _param(
        0.0, "soft inflation (Nav2 inflation layer) out to this many metres; 0 = off",
        limits=Limits(0.0, 50.0), map_policy=True, flags=_NO_FLAG)
    cost_scaling_factor: float = _param(3.0, "soft inflation decay per metre beyond robot_radius",
                                        limits=Limits(0.0, 100.0), map_policy=True, flags=_NO_FLAG)
    smooth: bool = _param(True, "pull the path taut (any-angle) and resample it at the map resolution")
    # -- search
    top_k: int = _param(100, "OPEN entries re-scored at once on a waypoint switch", limits=Limits(1, 100_000))
    max_expansions: int = _param(0, "search expansion limit per plan, 0 = unlimited",
                                 limits=Limits(0, 1_000_000_000))
    time_limit: float = _param(5.0, "search time limit per plan in seconds, 0 = unlimited",
                               limits=Limits(0.0, 3600.0))
    # -- waypoints
    waypoint_source: str = _param(
        "auto", "auto | llm | coarse | none (auto = llm when llm_base_url is set, else coarse)",
        choices=WAYPOINT_SOURCES, flags=("--waypoints", "--waypoint-source"))
    fallback_source: str = _param("coarse", "coarse | none: used when the LLM fails", choices=FALLBACK_SOURCES)
    selection: str = _param("start", "waypoint selection: start | uniform | goal | random | all",
                            choices=SELECTION_STRATEGIES)
    select_count: int = _param(2, "waypoints kept by the selection", limits=Limits(1, 64))
    selection_seed: int = _param(0, "seed of the random selection", limits=Limits(0, 2 ** 31 - 1))
    snap_radius: int = _param(3, "cells an occupied waypoint may be moved to a free cell", limits=Limits(0, 1000))
    coarse_extent: int = _param(2048, "longest side of the coarse planner's pooled grid", limits=Limits(8, 4096))
    # -- LLM (OpenAI-compatible chat completions)
    llm_base_url: str = _param(
        # Read-only: anyone on the ROS graph could otherwise have the API key sent to their server.
        "", "OpenAI-compatible base URL (http:// or https://), empty = no LLM", read_only=True,
        flags=("--llm-url", "--llm-base-url"))
    llm_model: str = _param("", "LLM model name", flags=("--model", "--llm-model"))
    # Up to an hour: a 32k-token prompt on a CPU takes well over 10 minutes.
    llm_timeout: float = _param(
        30.0, "deadline in seconds of a plan with its LLM step (token counts, retries, the answer, the search)",
        limits=Limits(0.0, 3600.0, low_open=True))
    llm_api_key_env: str = _param(
        "ILLM_LLM_API_KEY", "name of the environment variable holding the LLM API key", read_only=True)
    llm_max_tokens: int = _param(1024, "cap on an LLM answer's tokens (5 points take ~90, selection all's 32 ~300)",
                                 limits=Limits(16, 131_072))
    llm_temperature: float = _param(0.0, "LLM sampling temperature", limits=Limits(0.0, 2.0))
    # The rules template alone is ~600 tokens.
    llm_context_tokens: int = _param(8192, "the LLM server's context size in tokens: prompt plus answer fit in it",
                                     limits=Limits(1536, 10_000_000))
    llm_response_format: str = _param(
        "auto", "how the answer schema is sent: auto | json_schema | json_object_schema | none",
        choices=LLM_RESPONSE_FORMATS)
    llm_prompt_throughput: float = _param(
        DEFAULT_PROMPT_THROUGHPUT, "prompt tokens/s assumed of an LLM server not measured yet: whether a plan "
        "has time to probe it (~50 for a small model on a few CPU cores)", limits=Limits(0.0, 1e7, low_open=True))
    llm_route_guard: bool = _param(
        True, "use no LLM waypoints whose route is longer than the coarse sketch's by over llm_route_margin, "
        "nor a path from them costlier than the coarse plan's by over llm_route_margin")
    llm_route_margin: float = _param(
        0.05, "how much longer (a fraction) the LLM's route may be than the coarse sketch's",
        limits=Limits(0.0, 10.0))
    prompt_max_extent: int = _param(500, "longest map side shown to the LLM; larger maps are pooled",
                                    limits=Limits(16, 4096))
    prompt_max_segments: int = _param(300, "most barrier segments in a prompt", limits=Limits(1, 10_000))
    # -- few-shot store and incremental learning
    store_path: str = _param("", "few-shot store JSON file; empty = no store (no examples, nothing learnt)",
                             flags=("--store", "--store-path"))
    store_capacity: int = _param(10, "most few-shot examples kept", limits=Limits(1, 1000),
                                 flags=("--store-capacity", "--capacity"))
    learning: bool = _param(True, "store plans that beat the plain baseline as few-shot examples", flags=_NO_FLAG)
    theta_length: float = _param(0.1, "learning threshold: relative path length gain", limits=Limits(0.0, 1e6))
    theta_time: float = _param(0.1, "learning threshold: relative search time gain", limits=Limits(0.0, 1e6))
    theta_memory: float = _param(0.1, "learning threshold: relative memory gain", limits=Limits(0.0, 1e6))
    # -- lifecycle and Nav2 planner_server (read by the node on configure; docs/nav2.md)
    autostart: bool = _param(True, "configure and activate at start-up (false: wait for nav2_lifecycle_manager)",
                             read_only=True, flags=_NO_FLAG)
    planner_ids: Tuple[str, ...] = _param(
        ("GridBased",), "planner ids a goal may name (empty planner_id = the planner)", read_only=True,
        flags=_NO_FLAG)
    global_frame: str = _param("map", "frame of the robot pose lookup (the map's frame)", read_only=True,
                               flags=_NO_FLAG)
    robot_base_frame: str = _param("base_link", "the robot's frame: use_start false plans from its pose",
                                   read_only=True, flags=_NO_FLAG)
    transform_tolerance: float = _param(0.3, "seconds a TF lookup waits for the transform",
                                        limits=Limits(0.0, 10.0), read_only=True, flags=_NO_FLAG)
    costmap_topic: str = _param(
        "", "nav2_msgs/Costmap topic used as the map (e.g. /global_costmap/costmap_raw); empty = none",
        read_only=True, flags=_NO_FLAG)

    def __repr__(self) -> str:
        # The generated repr would print llm_base_url with any user:key@ in it,
        # and every log line that shows the config would leak it.
        parts = []
        for f in fields(self):
            v = getattr(self, f.name)
            parts.append(f"{f.name}={redact_url(v)!r}" if f.name == "llm_base_url" else f"{f.name}={v!r}")
        return f"{type(self).__name__}({', '.join(parts)})"

    def replace(self, **changes) -> "PlannerConfig":
        """A validated copy with ``changes`` applied."""
        return validate_config(dataclasses.replace(self, **changes))

    @property
    def resolved_source(self) -> str:
        """The source ``waypoint_source`` names (:func:`~illm_planner.guidance.source.resolve_source`:
        ``auto`` is ``llm`` when an LLM base URL is configured, else ``coarse``)."""
        return resolve_source(self.waypoint_source, bool(self.llm_base_url))

    def runs_plain_searches(self, llm: Optional[bool] = None, store: Optional[bool] = None) -> bool:
        """Whether plans under this configuration run plain (unguided) searches of their map as a rule.

        What the weighted search's landmarks serve, so the map intake
        computes them only then: source ``none``; an LLM source with
        ``fallback_source`` ``none`` (each failed or refused answer) or, with
        an LLM, a few-shot store (learning's plain baseline of each LLM
        plan). The coarse source guides every search by its waypoints
        (bar a query whose sketch is one straight line, which computes the
        landmarks it picks itself). ``llm`` (an LLM is configured) defaults
        to ``llm_base_url`` set, ``store`` to ``store_path`` set with
        ``learning`` on.
        """
        llm = bool(self.llm_base_url) if llm is None else llm
        store = bool(self.store_path) and self.learning if store is None else store
        source = resolve_source(self.waypoint_source, llm)
        if not SOURCES[source].uses_llm:
            return source == "none"
        return self.fallback_source == "none" or (llm and store)

    def landmark_cost_weight(self, llm: Optional[bool] = None, store: Optional[bool] = None) -> float:
        """The ``cost_weight`` a map's landmark precompute is for: ``cost_weight``, or 0 (none) when
        plans run no plain searches (:meth:`runs_plain_searches`, same arguments): guided plans read none."""
        return self.cost_weight if self.runs_plain_searches(llm, store) else 0.0


def _declared(f: dataclasses.Field) -> Parameter:
    meta = dict(f.metadata["parameter"])
    if meta["flags"] is None:
        meta["flags"] = ("--" + f.name.replace("_", "-"),)
    return Parameter(name=f.name, type=type(f.default), default=f.default, **meta)


#: name -> :class:`Parameter`, in declaration order: the one table every consumer reads.
PARAMETERS: Dict[str, Parameter] = {f.name: _declared(f) for f in fields(PlannerConfig)}
#: Every numeric field's range (validate_config and the node's descriptors state the same numbers).
NUMERIC_LIMITS: Dict[str, Limits] = {p.name: p.limits for p in PARAMETERS.values() if p.limits is not None}
#: Fields that change how a map message becomes a grid: a change re-applies them to the current map.
MAP_POLICY_FIELDS = frozenset(p.name for p in PARAMETERS.values() if p.map_policy)
#: Fields the node fixes at start-up.
READ_ONLY_FIELDS = frozenset(p.name for p in PARAMETERS.values() if p.read_only)


def _value_problem(p: Parameter, v) -> Optional[str]:
    """Why ``v`` is not a valid value of ``p``, or None."""
    if p.type is bool:
        # bool("false") is True: a string here would silently free unknown space.
        return None if isinstance(v, bool) else f"{p.name} must be true or false, got {v!r}"
    if p.type is tuple:
        # A ROS string array; an empty list or an empty id could never be named by a goal.
        if not isinstance(v, tuple) or not v or not all(isinstance(s, str) and s for s in v):
            return f"{p.name} must be a non-empty list of non-empty strings, got {v!r}"
        return None
    if p.type is str:
        if not isinstance(v, str):
            return f"{p.name} must be a string, got {v!r}"
        if p.choices and v not in p.choices:
            return f"{p.name} must be one of {', '.join(p.choices)}, got {v!r}"
        return None
    lim = p.limits
    if p.type is int:
        if not is_int(v) or v < lim.low or v > lim.high or (v - lim.low) % lim.step:
            every = f" in steps of {lim.step}" if lim.step > 1 else ""
            return f"{p.name} must be an integer in {lim.low}..{lim.high}{every}, got {v!r}"
        return None
    if not is_finite_real(v) or (v <= lim.low if lim.low_open else v < lim.low) or v > lim.high:
        return f"{p.name} must be a finite number {'>' if lim.low_open else '>='} {lim.low:g} and <= {lim.high:g}, " \
               f"got {v!r}"
    return None


def _problems(cfg: PlannerConfig):
    for p in PARAMETERS.values():
        problem = _value_problem(p, getattr(cfg, p.name))
        if problem:
            yield problem
    # Rules between fields, or beyond one field's type and range.
    for name in ("map_topic", "global_frame", "robot_base_frame"):
        if getattr(cfg, name) == "":
            yield f"{name} must not be empty"
    if cfg.waypoint_source == "llm" and not cfg.llm_base_url:
        yield "waypoint_source is 'llm' but llm_base_url is empty"
    if cfg.llm_base_url and not str(cfg.llm_base_url).startswith(("http://", "https://")):
        yield f"llm_base_url must start with http:// or https://, got {redact_url(str(cfg.llm_base_url))!r}"


def validate_config(cfg: PlannerConfig) -> PlannerConfig:
    """Return ``cfg`` unchanged when every value is in range.

    Raises
    ------
    ConfigError
        Listing every problem found, separated by "; ".
    """
    problems = list(_problems(cfg))
    if problems:
        raise ConfigError("invalid configuration: " + "; ".join(problems))
    return cfg


_DEFAULTS = PlannerConfig()


def config_from_mapping(values: Mapping[str, Any], base: PlannerConfig | None = None) -> PlannerConfig:
    """Build a validated config from a mapping of field name -> value.

    Unknown keys are refused (a typo in a YAML file should not be silently
    ignored). Integers are accepted where floats are expected, a list where
    a tuple of strings is (a ROS string array arrives as a list).
    """
    base = base or _DEFAULTS
    unknown = sorted(set(values) - set(PARAMETERS))
    if unknown:
        raise ConfigError(f"unknown configuration key(s): {', '.join(unknown)}")
    coerced = {}
    for key, value in values.items():
        if PARAMETERS[key].type is float and is_int(value):
            value = float(value)
        elif PARAMETERS[key].type is tuple and isinstance(value, list):
            value = tuple(value)
        coerced[key] = value
    return validate_config(dataclasses.replace(base, **coerced))


def config_from_env(base: PlannerConfig | None = None, environ: Mapping[str, str] | None = None) -> PlannerConfig:
    """Apply ``ILLM_LLM_BASE_URL`` and ``ILLM_LLM_MODEL`` from the environment as defaults."""
    env = os.environ if environ is None else environ
    base = base or _DEFAULTS
    changes = {}
    if env.get("ILLM_LLM_BASE_URL") and not base.llm_base_url:
        changes["llm_base_url"] = env["ILLM_LLM_BASE_URL"]
    if env.get("ILLM_LLM_MODEL") and not base.llm_model:
        changes["llm_model"] = env["ILLM_LLM_MODEL"]
    return config_from_mapping(changes, base) if changes else validate_config(base)


def add_config_arguments(parser, names: Optional[Iterable[str]] = None,
                         defaults: Optional[Mapping[str, Any]] = None) -> None:
    """Add the CLI flag of every parameter in ``names`` (default: every one that has flags).

    A flag left out stays None (:func:`config_changes_from_args` skips it), so
    the config's default or the environment's applies, unless ``defaults``
    gives the flag its own. Booleans get ``--flag`` / ``--no-flag``; the range
    and choices are checked by :func:`validate_config`, with its reasons.
    """
    defaults = defaults or {}
    chosen = [PARAMETERS[n] for n in names] if names is not None else \
        [p for p in PARAMETERS.values() if p.flags]
    for p in chosen:
        default = defaults.get(p.name)
        shown = p.default if default is None else default
        unit = f"; {p.span}" if p.limits else ""
        text = f"{p.description} (default {shown!r}{unit})".replace("%", "%%")
        kw: Dict[str, Any] = dict(dest=p.name, default=default, help=text)
        if p.type is bool:
            kw["action"] = argparse.BooleanOptionalAction
        else:
            kw["type"] = p.type
            if p.choices:
                kw["choices"] = p.choices
            kw["metavar"] = p.name.upper()
        parser.add_argument(*p.flags, **kw)


def config_changes_from_args(args, names: Optional[Iterable[str]] = None) -> Dict[str, Any]:
    """name -> value of every parameter flag given on the command line (see :func:`add_config_arguments`)."""
    names = [p.name for p in PARAMETERS.values() if p.flags] if names is None else names
    return {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}
