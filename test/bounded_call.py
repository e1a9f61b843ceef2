"""Calls that may block forever (a FIFO, a device) run in a thread, so a hang fails its test
instead of hanging the suite."""

import threading


def call_within(fn, timeout=10.0):
    """``fn()`` in a daemon thread: its value, or its exception re-raised; fails after ``timeout`` s."""
    out = {}

    def target():
        try:
            out["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            out["error"] = exc
    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), f"call did not return within {timeout} s"
    if "error" in out:
        raise out["error"]
    return out.get("value")
