"""DeferredService without rclpy: a fake service standing in for the executor's send."""

import threading
import time
import warnings

from illm_planner.ros.deferred_service import RESEND_PAUSES, DeferredService
from illm_planner.ros.response_check import DROPPED_RESPONSE_TEXT, watch_send

TIMEOUT = 10.0


class FakeService:
    def __init__(self):
        self.sent = []
        self.cond = threading.Condition()

    def send_response(self, response, header):
        with self.cond:
            self.sent.append((response, header))
            self.cond.notify_all()

    def wait_sent(self, n):
        with self.cond:
            assert self.cond.wait_for(lambda: len(self.sent) >= n, TIMEOUT), self.sent
            return list(self.sent)


def make(workers=1, queue_size=1):
    gate = threading.Event()
    served, refused, published = [], [], []

    def serve(request, response):
        assert gate.wait(TIMEOUT)
        response["plan"] = f"plan for {request}"
        served.append(request)
        return lambda: published.append(request)

    def refuse(request, response, reason, error):
        response["plan"] = None
        refused.append((request, reason))

    ds = DeferredService(serve, refuse, workers=workers, queue_size=queue_size, log=lambda *_: None)
    svc = FakeService()
    ds.attach(svc)
    return ds, svc, gate, served, refused, published


def executor_call(ds, svc, request, header):
    """What rclpy does: the callback, then send_response with the header."""
    response = {}
    svc.send_response(ds.on_request(request, response), header)
    return response


def test_a_response_goes_out_once_whether_the_worker_or_the_header_comes_first():
    ds, svc, gate, served, refused, published = make()
    r1 = executor_call(ds, svc, "a", "h1")     # header first, the worker still blocked
    assert svc.sent == [] and ds.pending == 1
    gate.set()
    (sent,) = svc.wait_sent(1)
    assert sent == (r1, "h1") and r1["plan"] == "plan for a"
    # Worker first: the header arrives after the work is done.
    response = {}
    ds.on_request("b", response)
    deadline = threading.Event()
    while "b" not in served and not deadline.wait(0.01):
        pass
    svc.send_response(response, "h2")
    assert svc.wait_sent(2)[1] == (response, "h2")
    assert published == ["a", "b"] and ds.pending == 0 and not refused


def test_a_full_queue_is_refused_at_once_and_stop_answers_what_is_queued():
    ds, svc, gate, served, refused, published = make(workers=1, queue_size=1)
    executor_call(ds, svc, "running", "h1")
    while ds._queue.qsize():  # the worker took it and waits on the gate
        threading.Event().wait(0.01)
    executor_call(ds, svc, "queued", "h2")
    busy = executor_call(ds, svc, "extra", "h3")
    assert svc.sent == [(busy, "h3")] and busy["plan"] is None
    assert "NodeBusyError" in refused[0][1]
    ds.begin_stop()
    late = executor_call(ds, svc, "late", "h4")
    assert late["plan"] is None and "ShuttingDownError" in refused[1][1]
    gate.set()
    assert ds.stop(TIMEOUT) == 0
    sent = dict((h, r) for r, h in svc.wait_sent(4))
    assert sent["h1"]["plan"] == "plan for running"   # in flight: finished
    assert sent["h2"]["plan"] is None                  # queued: answered "shutting down"
    assert served == ["running"]


def test_stop_answers_queued_and_abandoned_requests_while_every_worker_is_blocked():
    """Issue 18 item 4: the workers never come back (a stalled LLM); each request still gets one answer."""
    ds, svc, gate, served, refused, published = make(workers=2, queue_size=8)
    for i in range(2):
        executor_call(ds, svc, f"running{i}", f"r{i}")
    while ds._queue.qsize():  # both workers took one and wait on the gate
        threading.Event().wait(0.01)
    for i in range(5):
        executor_call(ds, svc, f"queued{i}", f"q{i}")
    assert ds.stop(0.2) == 2                           # both workers still blocked
    sent = svc.wait_sent(7)
    assert sorted(h for _r, h in sent) == ["q0", "q1", "q2", "q3", "q4", "r0", "r1"]
    assert all(r["plan"] is None for r, _h in sent)
    assert sum("ShuttingDownError" in why for _req, why in refused) == 7
    gate.set()                                         # the late results go nowhere
    threading.Event().wait(0.3)
    assert len(svc.sent) == 7 and ds.pending == 0 and published == []


class DroppingService(FakeService):
    """Drops the first ``drops`` sends as rmw_fastrtps does for a client not matched yet:
    rclpy's RuntimeWarning, no exception, nothing sent."""

    def __init__(self, drops):
        super().__init__()
        self.drops = drops
        self.attempts = 0

    def send_response(self, response, header):
        self.attempts += 1
        if self.attempts <= self.drops:
            warnings.warn("failed to send response (timeout): client will not receive response, at "
                          "./src/rmw_response.cpp:154, at ./src/rcl/service.c:314", RuntimeWarning, stacklevel=1)
            return
        super().send_response(response, header)


def dropping(drops):
    logs = []
    ds = DeferredService(lambda req, resp: resp.update(plan=req), lambda *a: None, workers=1, queue_size=1,
                         log=lambda sev, text: logs.append((sev, text)))
    svc = DroppingService(drops)
    ds.attach(svc)
    return ds, svc, logs


def test_a_response_the_middleware_drops_for_an_unmatched_client_is_sent_again():
    ds, svc, logs = dropping(drops=3)
    response = executor_call(ds, svc, "a", "h1")
    (sent,) = svc.wait_sent(1)
    assert sent == (response, "h1") and svc.attempts == 4
    assert ds.delivery == {"dropped_sends": 3, "lost": 0}
    assert [sev for sev, _ in logs] == ["warning", "info"], logs
    assert "not matched yet" in logs[0][1] and "attempt 4" in logs[1][1]


def test_a_client_that_never_matches_costs_a_bounded_wait_and_an_error_line():
    ds, svc, logs = dropping(drops=100)
    t0 = time.monotonic()
    executor_call(ds, svc, "a", "h1")
    deadline = time.monotonic() + TIMEOUT
    while ds.delivery["lost"] == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert ds.delivery == {"dropped_sends": len(RESEND_PAUSES) + 1, "lost": 1}
    assert time.monotonic() - t0 < sum(RESEND_PAUSES) + 2.0
    assert logs[-1][0] == "error" and "response lost" in logs[-1][1]
    assert svc.sent == [] and ds.pending == 0


def test_the_send_check_takes_only_the_dropped_response_warning_of_its_own_thread():
    def warn_drop(text, watched, out):
        if watched:
            with watch_send() as sent:
                warnings.warn(f"{DROPPED_RESPONSE_TEXT} (timeout): {text}", RuntimeWarning, stacklevel=1)
            out.append(sent)
        else:
            warnings.warn(f"{DROPPED_RESPONSE_TEXT} (timeout): {text}", RuntimeWarning, stacklevel=1)

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        with watch_send() as sent:
            warnings.warn("something else", RuntimeWarning, stacklevel=1)
        assert not sent.dropped
        with watch_send() as sent:
            warnings.warn(f"{DROPPED_RESPONSE_TEXT} (timeout): x", RuntimeWarning, stacklevel=1)
        assert sent.dropped and sent.detail.endswith("x")
        # Outside a watched send (another thread's, an action server's) it is shown as before.
        warnings.warn(f"{DROPPED_RESPONSE_TEXT} (timeout): y", RuntimeWarning, stacklevel=1)
        # While this thread watches a send, another thread's drop is not taken for this one's,
        # whether that thread watches its own send or not.
        theirs = []
        with watch_send() as mine:
            for text, watched in (("unwatched", False), ("watched", True)):
                other = threading.Thread(target=warn_drop, args=(text, watched, theirs))
                other.start()
                other.join(TIMEOUT)
        assert not mine.dropped
        assert len(theirs) == 1 and theirs[0].dropped and theirs[0].detail.endswith("watched")
    assert [str(w.message) for w in seen] == ["something else", f"{DROPPED_RESPONSE_TEXT} (timeout): y",
                                              f"{DROPPED_RESPONSE_TEXT} (timeout): unwatched"]


class ThreadRecordingDroppingService(DroppingService):
    """A DroppingService that notes which thread made each attempt."""

    def __init__(self, drops):
        super().__init__(drops)
        self.threads = []

    def send_response(self, response, header):
        self.threads.append(threading.current_thread())
        super().send_response(response, header)


def test_a_response_dropped_on_an_executor_thread_is_sent_again_from_another_thread():
    """The executor's thread sends a refused request's answer, and a plan's served before it
    handed over the header: it sends once, and the seconds of resends run elsewhere."""
    ds, _svc, gate, _served, _refused, published = make(workers=1, queue_size=1)
    svc = ThreadRecordingDroppingService(drops=2)
    ds.attach(svc)
    executor_call(ds, svc, "running", "h1")
    while ds._queue.qsize():  # the worker took it and waits on the gate
        threading.Event().wait(0.01)
    executor_call(ds, svc, "queued", "h2")
    refused = executor_call(ds, svc, "extra", "h3")    # queue full: answered in the callback
    assert svc.wait_sent(1) == [(refused, "h3")] and svc.attempts == 3
    assert svc.threads[0] is threading.current_thread()
    assert all(t is not threading.current_thread() for t in svc.threads[1:]), svc.threads
    gate.set()
    svc.wait_sent(3)
    # Served before the header: the executor's send is again the first one only.
    svc.drops, svc.attempts, svc.threads = 1, 0, []
    response = {}
    ds.on_request("fast", response)
    while ds.pending and not response.get("plan"):
        threading.Event().wait(0.01)
    threading.Event().wait(0.05)                       # its worker marked it served
    svc.send_response(response, "h4")
    assert svc.wait_sent(4)[3] == (response, "h4")
    assert svc.threads[0] is threading.current_thread() and svc.threads[1] is not svc.threads[0]
    deadline = time.monotonic() + TIMEOUT
    while "fast" not in published and time.monotonic() < deadline:  # after_send runs once delivered
        time.sleep(0.01)
    assert published == ["running", "queued", "fast"]
    assert ds.delivery == {"dropped_sends": 3, "lost": 0}


def test_a_drop_during_another_threads_catch_warnings_is_sent_again():
    """numba compiles inside warnings.catch_warnings(record=True): while another thread is
    in it, a drop goes to that thread's record, unseen by the sender."""
    elsewhere = []

    class SwappedDuringSend(FakeService):
        attempts = 0

        def send_response(self, response, header):
            self.attempts += 1
            if self.attempts == 1:
                def enter():
                    cm = warnings.catch_warnings(record=True)
                    elsewhere.append((cm, cm.__enter__()))
                other = threading.Thread(target=enter)
                other.start()
                other.join(TIMEOUT)
                warnings.warn(f"{DROPPED_RESPONSE_TEXT} (timeout): x", RuntimeWarning, stacklevel=1)
                return
            super().send_response(response, header)

    logs = []
    ds = DeferredService(lambda req, resp: resp.update(plan=req), lambda *a: None, workers=1, queue_size=1,
                         log=lambda sev, text: logs.append((sev, text)))
    svc = SwappedDuringSend()
    ds.attach(svc)
    try:
        response = executor_call(ds, svc, "a", "h1")
        assert svc.wait_sent(1) == [(response, "h1")] and svc.attempts == 2
        assert any("could not tell" in text for _sev, text in logs), logs
    finally:
        for cm, _log in elsewhere:
            cm.__exit__(None, None, None)
    assert [str(w.message) for w in elsewhere[0][1]] == [f"{DROPPED_RESPONSE_TEXT} (timeout): x"]


def test_a_sent_response_is_not_kept_while_the_worker_waits_for_the_next_request():
    """Issue 17 item 4: the worker held its last job, so a sent plan (~28,000 Python objects at
    4000 x 4000) was freed only when the next request came, in that request's time, and
    every garbage collection until then swept it again.
    """
    import gc
    import weakref

    class Response:
        plan = None

    sent = threading.Event()

    class ForgetfulService:  # sends, keeps nothing (as rclpy's send_response)
        def send_response(self, response, header):
            sent.set()

    ds = DeferredService(lambda request, response: setattr(response, "plan", [object()]) or (lambda: None),
                         lambda *_: None, workers=1, queue_size=1, log=lambda *_: None)
    svc = ForgetfulService()
    ds.attach(svc)
    response = Response()
    gone = weakref.ref(response)
    svc.send_response(ds.on_request("a", response), "h")
    del response
    assert sent.wait(TIMEOUT)
    gc.disable()  # freed by its last reference going, not by a collection
    try:
        waited = 0.0
        while gone() is not None and waited < 2.0:  # the worker ends the job just after sending
            threading.Event().wait(0.01)
            waited += 0.01
    finally:
        gc.enable()
    assert gone() is None, "the worker still holds the sent response"
    assert ds.stop(TIMEOUT) == 0
