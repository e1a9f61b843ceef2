"""Run the node in a process: signals, executor thread, ordered shutdown.

rclpy's own signal handlers are not installed: they shut the context down
from inside the signal handler, under threads that may be mid-search, which
crashed the process about half of the time and could hang it. Here SIGINT
and SIGTERM only set a flag; the main thread, which does nothing but wait for
it, then shuts down in order with bounded waits (see
:meth:`~illm_planner.ros.node.IllmPlannerNode.stop_work`) and returns 0.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import threading
import time
import traceback
from typing import Any, Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from ..config import ConfigError

__all__ = ["run_node"]


_untracked_logged = [False]  # said once per process: every shutdown of this rclpy is the same


def _wait_for_callbacks(executor, timeout: float, log: Callable[[str], None]) -> bool:
    """Wait at most ``timeout`` s for the callbacks ``executor`` is running; False if some still run.

    ``Executor.shutdown(timeout_sec)`` is documented to wait for them, but in
    rclpy 7.1 (Jazzy) it tests its own shutdown flag after setting it, so it
    never waits: a map conversion or parameter change still running in the
    thread pool would see its node destroyed under it. The work counter it
    would have waited on is what is waited on here, where this rclpy has it;
    another rclpy's shutdown is trusted to have waited, and ``log`` says so once.
    """
    tracker = getattr(executor, "_work_tracker", None)
    if tracker is None or not hasattr(tracker, "wait"):
        if not _untracked_logged[0]:
            _untracked_logged[0] = True
            log(f"{type(executor).__name__} has no _work_tracker.wait (not rclpy 7.1's): the node is "
                "destroyed without waiting for callbacks its executor's shutdown may have left running")
        return True
    return bool(tracker.wait(timeout))


def _with_traceback(exc: BaseException) -> str:
    """``exc`` as Python prints it, traceback first: the message alone does not say which entity raced."""
    return "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)).rstrip()


def _enable_faulthandler() -> None:
    """Every thread's Python stack to stderr on a crash, when there is a stderr file to write to.

    A crash (SIGSEGV, SIGABRT, SIGBUS, SIGFPE, SIGILL) then leaves something to
    read: once a loaded machine's SIGTERM ended in rc -11 with nothing. A
    process started without a stderr (``sys.stderr`` None, or a stream with no
    file descriptor) runs without it rather than not starting.
    """
    if faulthandler.is_enabled():
        return
    try:
        faulthandler.enable(all_threads=True)
    except (RuntimeError, AttributeError, ValueError, OSError):  # no stderr, or no fileno()
        pass


def run_node(make_node: Callable[[], Any], *, args=None, logger_name: str, grace: float) -> int:
    """Build a node with ``make_node()`` and spin it until SIGINT, SIGTERM or an external shutdown.

    Parameters
    ----------
    make_node : callable
        Builds the node (after ``rclpy.init``); a ConfigError means invalid
        parameters. The node's ``stop_work()``, when it has one, is called
        first at shutdown.
    args : list of str, optional
        Command line arguments for ``rclpy.init``.
    logger_name : str
        Logger for the reasons the node did not start or the executor stopped.
    grace : float
        Seconds each shutdown step (executor, its thread) may take.

    Returns
    -------
    int
        0 on a signal or external shutdown (also when it comes during
        start-up), 2 when the parameters are invalid, 1 when the executor
        itself or a step of the shutdown failed (logged; the other steps
        still run, so the node is still shut down in order).
    """
    _enable_faulthandler()
    stop = [False]  # a plain flag: the handler may run while the main thread holds any lock

    def on_signal(signum, _frame):
        # Only a flag, also during start-up: an exception raised here can land where Python
        # ignores it (an import's lock callback, a __del__), and the signal was lost: a SIGTERM
        # during configure left the node running until killed. Start-up finishes, then stops.
        stop[0] = True

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    spin_thread = None
    spin_failed = []
    spin_during_shutdown = []
    shutdown_failed = []
    try:
        # Callbacks are short (plans run on the node's own workers): 4 threads
        # keep maps, parameters and the service from waiting on each other.
        executor = MultiThreadedExecutor(num_threads=max(4, os.cpu_count() or 1))
        try:
            node = make_node()
        except ConfigError as exc:
            rclpy.logging.get_logger(logger_name).fatal(f"not starting: {exc}")
            return 2
        executor.add_node(node)

        def spin():
            try:
                executor.spin()
            except ExternalShutdownException:
                pass
            except BaseException as exc:  # noqa: BLE001 - reported by the main thread
                # Once shutdown has begun, a callback that raised (rclpy re-raises it in the
                # spin) or the executor tearing down is part of stopping, not a failure to serve:
                # it is logged with its traceback, and the exit code stays 0 (under load, 3 of 47
                # start/plan/SIGTERM rounds had exited 1 without a word).
                (spin_during_shutdown if stop[0] else spin_failed).append(exc)
            finally:
                stop[0] = True

        if not stop[0]:  # else a signal came during start-up: the finally block shuts down in order
            spin_thread = threading.Thread(target=spin, name="illm_planner_executor", daemon=True)
            spin_thread.start()
        while not stop[0]:
            time.sleep(0.1)  # the signal handler runs between two sleeps
        if spin_failed:
            rclpy.logging.get_logger(logger_name).error("executor stopped: " + _with_traceback(spin_failed[0]))
    except Exception:
        # An external shutdown between two start-up steps: rcl then refuses to
        # create the next entity. That is a shutdown, not a crash.
        if rclpy.ok():
            raise
    finally:
        def wait_for_callbacks():
            for exc in spin_during_shutdown:
                log.warning("executor stopped during shutdown: " + _with_traceback(exc))
            if executor is not None and not _wait_for_callbacks(executor, grace, log.warning):
                log.warning(f"a callback still running after {grace:g} s: destroying the node under it")

        # Each step runs whatever the one before did: a step that raised skipped the rest,
        # and the process then died in rclpy's destructors (SIGABRT) instead of exiting.
        log = rclpy.logging.get_logger(logger_name)
        for step, run in (
                ("stopping the node's work", lambda: node is not None and getattr(node, "stop_work", lambda: None)()),
                ("shutting the executor down", lambda: executor is not None and executor.shutdown(timeout_sec=grace)),
                ("joining the executor thread", lambda: spin_thread is not None and spin_thread.join(grace)),
                ("waiting for callbacks", wait_for_callbacks),
                ("destroying the node", lambda: node is not None and node.destroy_node()),
                ("shutting rclpy down", rclpy.try_shutdown)):
            try:
                run()
            except Exception as exc:  # noqa: BLE001 - logged; the next steps still run
                shutdown_failed.append(exc)
                try:
                    log.error(f"{step} failed: {type(exc).__name__}: {exc}")
                except Exception:  # noqa: BLE001 - e.g. logging already shut down
                    pass
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 1 if spin_failed or shutdown_failed else 0

