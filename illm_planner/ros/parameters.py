"""The node's parameters: declared, read and changed from the one table, :data:`illm_planner.config.PARAMETERS`.

:func:`declare_parameters` declares one ROS parameter per config field, with
a ParameterDescriptor stating its description, range, default and whether
it is read-only, and returns the validated start-up config.
:class:`ParameterHandler` answers every later change: the whole set is
validated into one new config and handed to the node's ``apply`` in one
call, or refused with the reason, nothing applied. ``~/set_parameters``
(what ``ros2 param set`` and ``ros2 param load`` call) is answered the same
way, all or nothing (:class:`AllOrNothingParameterService`): a file that
contains one refused parameter (say, a read-only ``map_topic``) changes
nothing instead of half of the node's configuration.
"""

from __future__ import annotations

import threading
from typing import Callable, Dict, Optional

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
    ParameterNotDeclaredException,
)
from rclpy.parameter import Parameter as RosParameter
from rclpy.parameter_service import ParameterService

from ..config import PARAMETERS, ConfigError, Parameter, PlannerConfig, config_from_mapping
from ..core.errors import PlanningError
from ..guidance.llm_client import redact_url

__all__ = ["ros_default", "descriptor", "declare_parameters", "ParameterHandler", "AllOrNothingParameterService"]


def ros_default(p: Parameter):
    """``p``'s default as a ROS parameter value: a tuple of strings is declared as a string array (a list)."""
    return list(p.default) if p.type is tuple else p.default


def descriptor(p: Parameter) -> ParameterDescriptor:
    """The descriptor ``ros2 param describe`` shows for ``p``: description, range, default, read-only."""
    lim = p.limits
    span = f"range {p.span}, " if lim is not None else ""
    d = ParameterDescriptor(description=f"{p.node_description} ({span}default {ros_default(p)!r})",
                            read_only=p.read_only)
    if lim is not None and p.type is int:
        d.integer_range = [IntegerRange(from_value=int(lim.low), to_value=int(lim.high), step=lim.step)]
    elif lim is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(lim.low), to_value=float(lim.high))]
    return d


def _strip_name(text: str, name: str) -> str:
    return text[: -len(name) - 2] if text.endswith(f": {name}") else text


def declare_parameters(node) -> PlannerConfig:
    """Declare every parameter on ``node`` and return the config its values make.

    Raises
    ------
    ConfigError
        Listing every bad override (each is tried on its own) and every
        problem of the values taken together.
    """
    problems = []
    for p in PARAMETERS.values():
        try:
            node.declare_parameter(p.name, ros_default(p), descriptor(p))
        except InvalidParameterValueException as exc:
            # rclpy's text is "Invalid parameter value (v) for parameter. Reason: <why>: <name>".
            reason = _strip_name(str(exc).partition("Reason: ")[2] or str(exc), p.name)
            override = node._parameter_overrides.get(p.name)
            problems.append(f"{p.name}={None if override is None else override.value!r}: {reason}")
        except (InvalidParameterTypeException, ParameterException) as exc:
            problems.append(_strip_name(str(exc), p.name))
    # The declared ones (refused overrides fell back to no value) are checked together.
    values = {name: node.get_parameter(name).value for name in PARAMETERS if node.has_parameter(name)}
    try:
        config = config_from_mapping(values)
    except ConfigError as exc:
        problems.append(str(exc))
    if problems:
        raise ConfigError("invalid parameter(s) at start-up: " + "; ".join(problems))
    return config


def _shown(changes: Dict[str, object]) -> str:
    # A base URL may carry user:password@; never log it in clear.
    return ", ".join(f"{k}={redact_url(v) if k == 'llm_base_url' and isinstance(v, str) else v!r}"
                     for k, v in sorted(changes.items()))


class ParameterHandler:
    """Every parameter change of a node, validated as one set and applied by one call.

    Parameters
    ----------
    node : rclpy.node.Node
        Its on-set-parameters callback is registered here.
    current : callable
        ``() -> PlannerConfig``: the config in use.
    apply : callable
        ``(old, new) -> None``: make ``new`` the config in use;
        raises :class:`~illm_planner.core.errors.PlanningError` (e.g. the
        current map cannot take it) to refuse the change with its reason.
    log : callable
        ``(severity, text)``.
    """

    def __init__(self, node, *, current: Callable[[], PlannerConfig],
                 apply: Callable[[PlannerConfig, PlannerConfig], None],
                 log: Callable[[str, str], None]):
        self._current = current
        self._apply = apply
        self._log = log
        # One change at a time: each is validated against the config the previous one left.
        self._lock = threading.Lock()
        node.add_on_set_parameters_callback(self._on_set_parameters)

    def _on_set_parameters(self, params) -> SetParametersResult:
        try:
            reason = self._change({p.name: p.value for p in params if p.name in PARAMETERS})
        except Exception as exc:  # noqa: BLE001 - a bug refuses one change, never the node
            reason = f"internal error {type(exc).__name__}: {exc}"
            self._log("error", f"parameter change refused: {reason}")
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _change(self, changes: Dict[str, object]) -> Optional[str]:
        """None when ``changes`` were applied, else why nothing was."""
        if not changes:
            return None
        try:
            with self._lock:
                old = self._current()
                new = config_from_mapping(changes, base=old)
                if new != old:
                    self._apply(old, new)
        except PlanningError as exc:
            self._log("warning", f"parameter change refused: {exc}")
            return str(exc)
        self._log("info", "parameters updated: " + _shown(changes))
        return None


class AllOrNothingParameterService(ParameterService):
    """rclpy's parameter services, but ``~/set_parameters`` applies its whole request or none of it.

    rclpy sets a SetParameters request one parameter at a time, so a
    parameter file with one refused value is half applied. Here the request
    goes through ``set_parameters_atomically``: one result per parameter as
    the service promises, all successful or all refused with the reason.
    Create the node with ``start_parameter_services=False`` and this after it.
    """

    def _set_parameters_callback(self, request, response):
        node = self._get_node()
        try:
            result = node.set_parameters_atomically([RosParameter.from_parameter_msg(p) for p in request.parameters])
        except ParameterNotDeclaredException as exc:
            result = SetParametersResult(successful=False, reason=str(exc))
        if not result.successful and len(request.parameters) > 1:
            result.reason = f"nothing in this request was applied: {result.reason}"
        response.results = [SetParametersResult(successful=result.successful, reason=result.reason)
                            for _ in request.parameters]
        return response
