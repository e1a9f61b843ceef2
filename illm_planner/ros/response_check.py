"""Notice a service response the middleware dropped, so its sender can send it again.

rmw_fastrtps (Jazzy) writes a response only once the service's response
writer has matched the requesting client's response reader. It waits for
that match at most the writer's ``max_blocking_time`` (100 ms by default),
then gives up with ``RMW_RET_TIMEOUT``; rclpy turns that into a
``RuntimeWarning`` "failed to send response (timeout)", raises nothing, and
the response is gone: the client's future never completes.

It happens on a client's first calls: ``wait_for_service`` checks the
client's side of the matching (its request writer and response reader each
matched), while the server's side is discovered separately, and lags behind
when the machine is loaded. Once one response has reached a client, its
reader is matched and later ones are not dropped this way.

rclpy warns in the thread that sent the response (the GIL is held through
the 100 ms wait). :func:`watch_send` marks that thread's warning on a record
the sender reads afterwards; any other warning goes on as before. No rclpy
import: only the warnings machinery.
"""

from __future__ import annotations

import threading
import warnings
from contextlib import contextmanager
from typing import Iterator, Optional

__all__ = ["DROPPED_RESPONSE_TEXT", "SendRecord", "watch_send"]

#: How rclpy's warning starts (rclpy/src/rclpy/service.cpp and action_server.cpp, Jazzy).
DROPPED_RESPONSE_TEXT = "failed to send response"

_local = threading.local()
_install_lock = threading.Lock()


class SendRecord:
    """What happened to one send on this thread: ``dropped`` and the middleware's ``detail``.

    ``unsure``: the hook or its filter was no longer in place after the send.
    Another thread inside ``warnings.catch_warnings`` (numba's compiler, pytest)
    swaps the process-wide warnings state, and a drop meanwhile goes to its
    record instead; the sender cannot tell, and should send again.
    """

    __slots__ = ("dropped", "detail", "unsure")

    def __init__(self) -> None:
        self.dropped = False
        self.detail: Optional[str] = None
        self.unsure = False


def _make_hook(previous):
    def showwarning(message, category, filename, lineno, file=None, line=None):
        record = getattr(_local, "record", None)
        if record is not None and issubclass(category, RuntimeWarning) and \
                str(message).startswith(DROPPED_RESPONSE_TEXT):
            record.dropped = True
            record.detail = str(message)
            return
        previous(message, category, filename, lineno, file, line)

    showwarning.illm_response_hook = True
    return showwarning


def _installed() -> bool:
    if not getattr(warnings.showwarning, "illm_response_hook", False):
        return False
    return any(f[0] == "always" and f[2] is RuntimeWarning and f[1] is not None
               and f[1].pattern == DROPPED_RESPONSE_TEXT for f in warnings.filters[:1])


def _install() -> None:
    # Checked at every send: a caller may have put back its own warnings state
    # since (pytest does, after each test), and then it is installed again.
    with _install_lock:
        if _installed():
            return
        if not getattr(warnings.showwarning, "illm_response_hook", False):
            warnings.showwarning = _make_hook(warnings.showwarning)
        # First among the filters, so every drop reaches the hook: the default action shows a
        # warning once per call site, and "error" would hand rclpy's C++ an exception it ignores.
        warnings.filterwarnings("always", message=DROPPED_RESPONSE_TEXT, category=RuntimeWarning)


@contextmanager
def watch_send() -> Iterator[SendRecord]:
    """``with watch_send() as sent: service.send_response(...)``; then ``sent.dropped`` says whether it was dropped."""
    if not _installed():
        _install()
    record = SendRecord()
    outer = getattr(_local, "record", None)
    _local.record = record
    try:
        yield record
    finally:
        _local.record = outer
    # A swap that is undone before this point goes unseen: catch_warnings puts back the very
    # objects it replaced, so nothing tells it happened.
    record.unsure = not record.dropped and not _installed()
