"""Lifecycle helpers for the planner node: a change_state that cannot kill it, and autostart.

rclpy 7.1's :class:`rclpy.lifecycle.LifecycleNode` passes a ``change_state``
request that carries only a transition id (nav2_lifecycle_manager's form)
straight to rcl; when the current state has no such transition rcl raises
``RCLError`` inside the service callback and the executor lets it out, so the
node dies. :func:`guard_change_state` puts a check in front: a transition the
current state lacks answers ``success=false`` and the node lives on.
"""

from __future__ import annotations

from typing import Callable, Optional

__all__ = ["guard_change_state", "available_transition_ids", "autostart", "PlannerLifecycle"]


def available_transition_ids(node) -> set:
    """Ids of the transitions the node's current state has."""
    return {t[0] for t in node._state_machine.available_transitions}


def guard_change_state(node, log: Callable[[str, str], None]) -> None:
    """Wrap ``node``'s ``change_state`` service callback so an impossible transition is refused.

    Parameters
    ----------
    node : rclpy.lifecycle.LifecycleNode
        Built with the communication interface (its ``change_state`` service exists).
    log : callable
        ``log(severity, text)``, must not raise.
    """
    service = node._service_change_state
    original = service.callback

    def change_state(request, response):
        state = node._state_machine.current_state[1]
        transition = request.transition
        if not transition.label and transition.id not in available_transition_ids(node):
            log("warning", f"change_state refused: transition id {transition.id} does not exist "
                           f"from state {state!r}")
            response.success = False
            return response
        try:
            return original(request, response)
        except Exception as exc:  # noqa: BLE001 - rcl refusing a transition must not kill the node
            log("warning", f"change_state refused from state {state!r}: {type(exc).__name__}: {exc}")
            response.success = False
            return response

    service.callback = change_state


def autostart(node) -> bool:
    """Configure and activate ``node`` now, as nav2_lifecycle_manager would; True when it ends active."""
    from rclpy.lifecycle import TransitionCallbackReturn

    if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
        return False
    return node.trigger_activate() == TransitionCallbackReturn.SUCCESS


class PlannerLifecycle:
    """The planner node's lifecycle (mixed in before :class:`rclpy.lifecycle.LifecycleNode`).

    configure makes the Nav2 entities (:class:`~.nav2_server.Nav2Server`),
    activate enables goals and the ``GetPlan`` service and forms the bond,
    deactivate refuses goals, stops the running ones and breaks the bond,
    cleanup releases what configure made, shutdown does what is left of
    both. Without the Nav2 interfaces the node serves ``GetPlan`` only and
    says why at start-up.
    """

    def _lifecycle_setup(self) -> None:
        self._lifecycle_active = False
        self._bond = None
        self._nav2 = None
        self.nav2_unavailable: Optional[str] = None
        guard_change_state(self, self._log)
        try:
            from .nav2_server import Nav2Server
        except ImportError as exc:
            self.nav2_unavailable = str(exc)
            self._log("warning", f"Nav2 interfaces unavailable ({exc}): serving GetPlan only "
                                 "(`make venv` builds nav2_msgs, tf2_msgs and bond into .venv)")
            return
        self._nav2 = Nav2Server(self)

    def _lifecycle_start(self) -> None:
        if not self.config.autostart:  # read-only: the start-up config's
            self._log("info", "autostart false: unconfigured, waiting for the lifecycle manager")
        elif not autostart(self):
            self._log("error", f"autostart failed: the node is {self._state_machine.current_state[1]!r}")

    @property
    def lifecycle_state(self) -> str:
        """``unconfigured``, ``inactive``, ``active`` or ``finalized``."""
        return self._state_machine.current_state[1]

    def _serve_if_active(self, request, response):
        """The GetPlan worker's entry: refused unless the node is active."""
        if not self._lifecycle_active:
            self._refuse(request, response, f"NotActiveError: the node is {self.lifecycle_state!r}, not active")
            return None
        return self._serve_leased(request, response)

    def _transition(self, what: str, step: Callable[[], None]):
        from rclpy.lifecycle import TransitionCallbackReturn

        try:
            step()
        except Exception as exc:  # noqa: BLE001 - a failed transition is reported, the node lives
            self._log("error", f"{what} failed: {type(exc).__name__}: {exc}")
            return TransitionCallbackReturn.FAILURE
        self._log("info", f"lifecycle: {what} done")
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state):
        return self._transition("configure", lambda: self._nav2 and self._nav2.configure())

    def _activate(self) -> None:
        # The bond first: an activation that fails there leaves goals and GetPlan refused.
        from .bond import make_bond
        try:
            self._bond = make_bond(self, self.get_name())
        except ImportError as exc:
            self._log("warning", f"no bond with the lifecycle manager (bond messages unavailable: {exc})")
        if self._nav2 is not None:
            self._nav2.activate()
        self._lifecycle_active = True

    def on_activate(self, state):
        return self._transition("activate", self._activate)

    def _deactivate(self) -> None:
        self._lifecycle_active = False
        if self._nav2 is not None:
            self._nav2.deactivate()
        bond, self._bond = self._bond, None
        if bond is not None:
            bond.shutdown()

    def on_deactivate(self, state):
        return self._transition("deactivate", self._deactivate)

    def on_cleanup(self, state):
        return self._transition("clean up", lambda: self._nav2 and self._nav2.cleanup())

    def on_shutdown(self, state):
        def shutdown():
            self._deactivate()
            if self._nav2 is not None and state.label != "unconfigured":
                self._nav2.cleanup()
        return self._transition("shut down", shutdown)

    def on_error(self, state):
        # Back to unconfigured: release what configure made too, or the next configure doubles it.
        def recover():
            self._deactivate()
            if self._nav2 is not None:
                self._nav2.cleanup()
        return self._transition("error recovery", recover)
