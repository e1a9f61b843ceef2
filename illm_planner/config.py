"""The one frozen configuration object, and the pure function that validates it.

The ROS node builds a :class:`PlannerConfig` from its parameters, the CLI
from its flags; both go through :func:`validate_config`, so a bad value is
refused with the same reason wherever it comes from. The defaults here are
the ones shipped in ``config/illm_planner.yaml``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, fields
from typing import Any, Mapping

from .core.errors import ConfigError
from .guidance.llm_client import DEFAULT_PROMPT_THROUGHPUT, RESPONSE_FORMATS, redact_url

__all__ = ["PlannerConfig", "validate_config", "config_from_mapping", "WAYPOINT_SOURCES",
           "SELECTION_STRATEGIES", "config_from_env", "Limits", "NUMERIC_LIMITS"]

WAYPOINT_SOURCES = ("auto", "llm", "coarse", "none")
FALLBACK_SOURCES = ("coarse", "none")
SELECTION_STRATEGIES = ("start", "uniform", "goal", "random", "all")
#: How the answer schema is sent (see :class:`illm_planner.guidance.llm_client.LLMConfig`).
LLM_RESPONSE_FORMATS = RESPONSE_FORMATS


@dataclass(frozen=True)
class Limits:
    """The range of one numeric field: ``low <= value <= high`` (``low < value`` when ``low_open``).

    Integer fields may also have a ``step`` (allowed values ``low, low + step, ...``).
    """

    low: float
    high: float
    step: int = 1
    low_open: bool = False


#: Every numeric field's range. validate_config checks these and the node's
#: ParameterDescriptors state them, so both give the same numbers; a new
#: numeric field adds its line here. Upper bounds keep one value from costing
#: unbounded time or memory (an inflation disk of 1e4 m, a 1e308 timeout).
NUMERIC_LIMITS = {
    "occupied_threshold": Limits(1, 100),
    "robot_radius": Limits(0.0, 5.0),            # m; the node also caps it at 1000 cells
    "default_tolerance": Limits(0.0, 100.0),     # m
    "connectivity": Limits(4, 8, step=4),
    "cost_weight": Limits(0.0, 100.0),
    "inflation_radius": Limits(0.0, 50.0),       # m; costs only out to where they round to 0
    "cost_scaling_factor": Limits(0.0, 100.0),   # 1/m
    "top_k": Limits(1, 100_000),
    "max_expansions": Limits(0, 1_000_000_000),  # 0 = unlimited
    "time_limit": Limits(0.0, 3600.0),           # s, 0 = unlimited
    "select_count": Limits(1, 64),
    "selection_seed": Limits(0, 2 ** 31 - 1),
    "snap_radius": Limits(0, 1000),
    "coarse_extent": Limits(8, 4096),
    "llm_timeout": Limits(0.0, 3600.0, low_open=True),  # s; a 32k prompt on a CPU takes minutes
    "llm_max_tokens": Limits(16, 131_072),
    "llm_temperature": Limits(0.0, 2.0),
    "llm_context_tokens": Limits(1536, 10_000_000),  # the rules template alone is ~600 tokens
    "llm_prompt_throughput": Limits(0.0, 1e7, low_open=True),  # prompt tokens/s
    "prompt_max_extent": Limits(16, 4096),
    "prompt_max_segments": Limits(1, 10_000),
    "store_capacity": Limits(1, 1000),
    "theta_length": Limits(0.0, 1e6),
    "theta_time": Limits(0.0, 1e6),
    "theta_memory": Limits(0.0, 1e6),
}


@dataclass(frozen=True)
class PlannerConfig:
    """Every setting of the planner and its node.

    Distances the node exposes in metres (``robot_radius``, ``default_tolerance``,
    ``inflation_radius``; ``cost_scaling_factor`` is per metre) are converted
    to cells with the map's resolution when a map arrives.
    """

    # map and motion model
    map_topic: str = "map"
    occupied_threshold: int = 65
    allow_unknown: bool = False
    robot_radius: float = 0.0
    default_tolerance: float = 0.0
    connectivity: int = 8
    # costs and smoothing
    cost_weight: float = 0.0
    inflation_radius: float = 0.0
    cost_scaling_factor: float = 3.0
    smooth: bool = True
    # search
    top_k: int = 100
    max_expansions: int = 0
    time_limit: float = 5.0
    # waypoints
    waypoint_source: str = "auto"
    fallback_source: str = "coarse"
    selection: str = "start"
    select_count: int = 2
    selection_seed: int = 0
    snap_radius: int = 3
    coarse_extent: int = 2048
    # LLM
    llm_base_url: str = ""
    llm_model: str = ""
    llm_timeout: float = 30.0
    llm_api_key_env: str = "ILLM_LLM_API_KEY"
    llm_max_tokens: int = 1024
    llm_temperature: float = 0.0
    llm_context_tokens: int = 8192
    llm_response_format: str = "auto"
    llm_prompt_throughput: float = DEFAULT_PROMPT_THROUGHPUT
    prompt_max_extent: int = 500
    prompt_max_segments: int = 300
    # few-shot store and incremental learning
    store_path: str = ""
    store_capacity: int = 10
    learning: bool = True
    theta_length: float = 0.1
    theta_time: float = 0.1
    theta_memory: float = 0.1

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
        """``auto`` means ``llm`` when an LLM base URL is configured, else ``coarse``."""
        if self.waypoint_source == "auto":
            return "llm" if self.llm_base_url else "coarse"
        return self.waypoint_source


def _problems(cfg: PlannerConfig):
    def in_limits(name):
        v, lim = getattr(cfg, name), NUMERIC_LIMITS[name]
        low = f"{'>' if lim.low_open else '>='} {lim.low:g}"
        if isinstance(getattr(_DEFAULTS, name), int):
            if isinstance(v, bool) or not isinstance(v, int) or v < lim.low or v > lim.high \
                    or (v - lim.low) % lim.step:
                every = f" in steps of {lim.step}" if lim.step > 1 else ""
                yield f"{name} must be an integer in {lim.low}..{lim.high}{every}, got {v!r}"
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or (v <= lim.low if lim.low_open else v < lim.low) or v > lim.high:
            yield f"{name} must be a finite number {low} and <= {lim.high:g}, got {v!r}"

    def choice(name, options):
        v = getattr(cfg, name)
        if v not in options:
            yield f"{name} must be one of {', '.join(options)}, got {v!r}"

    for name in ("allow_unknown", "learning", "smooth"):
        if not isinstance(getattr(cfg, name), bool):
            # bool("false") is True: a string here would silently free unknown space.
            yield f"{name} must be true or false, got {getattr(cfg, name)!r}"
    for name in ("llm_model", "store_path", "llm_base_url"):
        if not isinstance(getattr(cfg, name), str):
            yield f"{name} must be a string, got {getattr(cfg, name)!r}"
    if not isinstance(cfg.map_topic, str) or not cfg.map_topic:
        yield f"map_topic must be a non-empty topic name, got {cfg.map_topic!r}"
    if cfg.connectivity not in (4, 8) or isinstance(cfg.connectivity, bool):
        yield f"connectivity must be 4 or 8, got {cfg.connectivity!r}"
    for name in NUMERIC_LIMITS:
        if name != "connectivity":
            yield from in_limits(name)
    yield from choice("waypoint_source", WAYPOINT_SOURCES)
    yield from choice("fallback_source", FALLBACK_SOURCES)
    yield from choice("selection", SELECTION_STRATEGIES)
    if cfg.waypoint_source == "llm" and not cfg.llm_base_url:
        yield "waypoint_source is 'llm' but llm_base_url is empty"
    if cfg.llm_base_url and not str(cfg.llm_base_url).startswith(("http://", "https://")):
        yield f"llm_base_url must start with http:// or https://, got {redact_url(str(cfg.llm_base_url))!r}"
    if not isinstance(cfg.llm_api_key_env, str):
        yield "llm_api_key_env must be an environment variable name"
    yield from choice("llm_response_format", LLM_RESPONSE_FORMATS)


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


_FIELD_NAMES = frozenset(f.name for f in fields(PlannerConfig))
_DEFAULTS = PlannerConfig()


def config_from_mapping(values: Mapping[str, Any], base: PlannerConfig | None = None) -> PlannerConfig:
    """Build a validated config from a mapping of field name -> value.

    Unknown keys are refused (a typo in a YAML file should not be silently
    ignored). Integers are accepted where floats are expected.
    """
    base = base or _DEFAULTS
    unknown = sorted(set(values) - _FIELD_NAMES)
    if unknown:
        raise ConfigError(f"unknown configuration key(s): {', '.join(unknown)}")
    coerced = {}
    for key, value in values.items():
        default = getattr(_DEFAULTS, key)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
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
