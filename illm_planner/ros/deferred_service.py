"""Answer a ROS service from worker threads, so no executor thread waits on the work.

rclpy sends a service's response as soon as its callback returns. Here the
callback only queues the request and returns; a worker fills the response
later. The executor hands every response to ``Service.send_response`` right
after the callback, with the request header the callback never sees, so
:meth:`DeferredService.attach` wraps that method: whichever of the worker
and the executor comes second sends the response. A full queue, or a
service that is stopping, answers at once instead.

No rclpy import: the node owns the service; this owns the queue and threads.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Callable, Dict, List, Optional

from .response_check import watch_send

__all__ = ["DeferredService"]

_STOP = object()
#: Pauses between sends of a response the middleware dropped because the client's
#: reader was not matched yet (see response_check.py). Each send itself waits up to
#: 100 ms for the match inside rclpy with the GIL held, stalling every thread of the
#: process, so there are few sends, far apart: 4 in all (0.4 s of stall per lost
#: response) over about 3.3 s, longer than the server's side of the discovery lagged
#: under load here, short enough that a client that never matches (incompatible QoS)
#: holds a thread briefly.
RESEND_PAUSES = (0.3, 1.0, 2.0)

#: ``serve(request, response)`` fills the response and returns what to run once it is sent, or None.
Serve = Callable[[object, object], Optional[Callable[[], None]]]
#: ``refuse(request, response, reason, error)`` makes the response a failure for ``reason``.
Refuse = Callable[[object, object, str, bool], None]


class _Job:
    """One accepted request: sent once it is served and its header is known."""

    __slots__ = ("request", "response", "header", "served", "after_send", "lock")

    def __init__(self, request, response):
        self.request = request
        self.response = response
        self.header = None
        self.served = False
        self.after_send: Optional[Callable[[], None]] = None
        self.lock = threading.Lock()


class DeferredService:
    """A bounded queue of service requests served by ``workers`` daemon threads.

    Parameters
    ----------
    serve : callable
        ``serve(request, response) -> after_send or None``, run on a worker.
    refuse : callable
        ``refuse(request, response, reason, error)``: fill a failure response.
    workers : int
        Threads serving requests.
    queue_size : int
        Requests accepted but not yet being served; beyond this a request is
        refused at once with ``NodeBusyError``.
    log : callable
        ``log(severity, text)``; must not raise.
    """

    def __init__(self, serve: Serve, refuse: Refuse, *, workers: int, queue_size: int,
                 log: Callable[[str, str], None], name: str = "worker"):
        self._serve = serve
        self._refuse = refuse
        self._log = log
        self._workers = workers
        self._queue_size = queue_size
        self._queue: "queue.Queue" = queue.Queue(maxsize=queue_size)
        self._jobs: Dict[int, _Job] = {}
        self._lock = threading.Lock()
        self._stopping = False
        self._refused_busy = 0
        self._dropped_sends = 0
        self._lost = 0
        self._send: Optional[Callable] = None
        self._stopped = threading.Event()  # wakes resends pausing between attempts
        self._resenders: List[threading.Thread] = []
        self._threads: List[threading.Thread] = [
            threading.Thread(target=self._work, name=f"{name}_{i}", daemon=True) for i in range(workers)]
        for t in self._threads:
            t.start()

    def attach(self, service) -> None:
        """Route ``service``'s responses through here (see the module notes)."""
        self._send = service.send_response

        def send_when_served(response, header):
            with self._lock:
                job = self._jobs.get(id(response))
            if job is None:  # answered in the callback (refused)
                self._send_then(response, header, None, on_executor=True)
                return
            with job.lock:
                job.header = header
                ready = job.served
            if ready:
                self._deliver(job, on_executor=True)

        service.send_response = send_when_served

    @property
    def pending(self) -> int:
        """Requests accepted and not yet answered."""
        with self._lock:
            return len(self._jobs)

    @property
    def delivery(self) -> Dict[str, int]:
        """``dropped_sends``: sends the middleware dropped (each sent again); ``lost``: responses never delivered."""
        with self._lock:
            return {"dropped_sends": self._dropped_sends, "lost": self._lost}

    # -- the service callback ---------------------------------------------------
    def on_request(self, request, response):
        """Queue the request; refuse it at once when stopping or full."""
        try:
            job = _Job(request, response)
            with self._lock:
                stopping = self._stopping
                if not stopping:
                    self._jobs[id(response)] = job
            if stopping:
                self._refuse(request, response, "ShuttingDownError: the node is shutting down", False)
                return response
            try:
                self._queue.put_nowait(job)
            except queue.Full:
                with self._lock:
                    del self._jobs[id(response)]
                    self._refused_busy += 1
                    refused = self._refused_busy
                self._refuse(request, response,
                             f"NodeBusyError: {self._queue_size} requests already queued for {self._workers} "
                             f"planning threads; try again later ({refused} refused so far)", False)
        except Exception as exc:  # noqa: BLE001 - a bug must cost one request, not the node
            self._refuse(request, response, f"internal error {type(exc).__name__}: {exc}", True)
        return response

    # -- workers ----------------------------------------------------------------
    def _work(self) -> None:
        while True:
            job = self._queue.get()
            if job is _STOP:
                return
            after_send = None
            try:
                if self._stopping:
                    self._refuse(job.request, job.response, "ShuttingDownError: the node is shutting down", False)
                else:
                    after_send = self._serve(job.request, job.response)
            except BaseException as exc:  # noqa: BLE001 - every accepted request gets an answer
                self._refuse(job.request, job.response, f"internal error {type(exc).__name__}: {exc}", True)
            finally:
                job.after_send = after_send
                with job.lock:
                    job.served = True
                    ready = job.header is not None
                if ready:
                    self._deliver(job, on_executor=False)
            # Not kept while waiting for the next request: a sent 4000 x 4000 plan is ~28,000
            # Python objects, whose freeing ran in the next request's time (1-2 ms of its wait
            # for a worker) and whose every garbage collection until then swept them again.
            job = after_send = None

    def _deliver(self, job: _Job, *, on_executor: bool) -> None:
        with self._lock:
            # Whoever removes the job sends its one answer: a worker, or stop() for a
            # plan abandoned at shutdown (whose worker may still finish later).
            if self._jobs.pop(id(job.response), None) is None:
                return
        self._send_then(job.response, job.header, job.after_send, on_executor=on_executor)

    def _send_then(self, response, header, after_send: Optional[Callable[[], None]], *, on_executor: bool) -> None:
        """Send, and run ``after_send`` once delivered; a dropped send is sent again.

        On an executor thread only the first send happens here: the resends
        (seconds of pauses) go to a thread of their own, so a refused request
        or a plan served before the executor handed over its header holds no
        executor thread. A worker sends again itself.
        """
        delivered = self._send_once(response, header, 1)
        if delivered is None:
            if on_executor:
                thread = threading.Thread(target=self._resend_then, args=(response, header, after_send),
                                          name="response_resend", daemon=True)
                with self._lock:
                    self._resenders = [t for t in self._resenders if t.is_alive()]
                    self._resenders.append(thread)
                thread.start()
                return
            delivered = self._resend(response, header)
        if delivered:
            self._after_send(after_send)

    def _resend_then(self, response, header, after_send: Optional[Callable[[], None]]) -> None:
        if self._resend(response, header):
            self._after_send(after_send)

    def _after_send(self, after_send: Optional[Callable[[], None]]) -> None:
        if after_send is None:
            return
        try:
            after_send()
        except Exception as exc:  # noqa: BLE001 - the response is out; only the extras failed
            self._log("warning", f"after sending a response: {type(exc).__name__}: {exc}")

    def _send_once(self, response, header, attempt: int) -> Optional[bool]:
        """True: delivered; False: the send failed (logged); None: dropped (or maybe), to send again."""
        try:
            with watch_send() as sent:
                self._send(response, header)
        except Exception as exc:  # noqa: BLE001 - e.g. the service was destroyed at shutdown
            self._log("warning", f"could not send a response: {type(exc).__name__}: {exc}")
            return False
        if sent.dropped:
            with self._lock:
                self._dropped_sends += 1
            if attempt == 1:
                self._log("warning", "a response was dropped: the client's response reader is not matched "
                                     f"yet ({sent.detail}); sending it again for up to {sum(RESEND_PAUSES):g} s")
            return None
        if sent.unsure and attempt == 1:
            # Another thread swapped the warnings state during the send (numba compiling
            # inside catch_warnings): a drop would have gone to its record. Sent again once
            # more; a client ignores an answer to a request no longer pending (rclpy, rclcpp).
            self._log("info", "could not tell whether a response was dropped (the warnings state changed "
                              "during the send); sending it again")
            return None
        if attempt > 1:
            self._log("info", f"response delivered at attempt {attempt}: the client's response "
                              "reader had not been matched yet")
        return True

    def _resend(self, response, header) -> bool:
        """Send again after each of :data:`RESEND_PAUSES` until delivered; False when lost."""
        attempt = 1
        for pause in RESEND_PAUSES:
            if self._stopped.wait(pause):  # shutdown stays bounded: no more pauses then
                break
            attempt += 1
            delivered = self._send_once(response, header, attempt)
            if delivered is not None:
                return delivered
        with self._lock:
            self._lost += 1
        self._log("error", f"response lost after {attempt} attempt(s): the client's response reader never "
                           "matched this service (a client that has gone, an incompatible QoS, or the node "
                           "is stopping); the client gets no answer to this request")
        return False

    # -- stopping ---------------------------------------------------------------
    def begin_stop(self) -> None:
        """Refuse new requests; a worker answers a queued one it takes "shutting down" (stop() answers the rest)."""
        with self._lock:
            self._stopping = True
        self._stopped.set()

    def stop(self, timeout: float) -> int:
        """Answer every accepted request, waiting at most ``timeout`` s for the workers; returns those still busy.

        Queued requests are answered "shutting down" here, at once, since
        every worker may be waiting (e.g. on an LLM answer). A request still
        being served when ``timeout`` ends gets that answer too, in a fresh
        response: its worker is a daemon thread, abandoned, and its late
        result goes nowhere.
        """
        self.begin_stop()
        deadline = time.monotonic() + timeout
        while True:
            try:
                job = self._queue.get_nowait()
            except queue.Empty:
                break
            if job is not _STOP:
                self._answer_stopping(job, job.response)
        for _ in self._threads:
            try:
                self._queue.put(_STOP, timeout=max(0.0, deadline - time.monotonic()))
            except queue.Full:  # refilled by requests racing begin_stop; answered below
                break
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        with self._lock:
            resenders = list(self._resenders)
        for t in resenders:  # woken by begin_stop: at most one more send each
            t.join(max(0.0, deadline - time.monotonic()))
        with self._lock:
            abandoned = list(self._jobs.values())
        for job in abandoned:
            self._answer_stopping(job, type(job.response)())
        return sum(t.is_alive() for t in self._threads)

    def _answer_stopping(self, job: _Job, response) -> None:
        """Fill ``response`` as "shutting down" and send it as ``job``'s one answer, unless it has one."""
        with job.lock:
            header = job.header
        if header is None:
            # The executor has not handed over the request header yet (the callback is
            # returning): a queued job is marked served, and the executor sends it.
            if response is job.response:
                self._refuse(job.request, response, "ShuttingDownError: the node is shutting down", False)
                with job.lock:
                    job.served = True
                    ready = job.header is not None
                if ready:
                    self._deliver(job, on_executor=False)
            return
        with self._lock:
            if self._jobs.pop(id(job.response), None) is None:
                return  # its worker answered meanwhile
        self._refuse(job.request, response, "ShuttingDownError: the node is shutting down", False)
        self._send_then(response, header, None, on_executor=False)
