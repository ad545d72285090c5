"""Mission requests off Zenoh's threads: a bounded queue that Zenoh's callback only feeds (or refuses at once when full), and one worker that answers them in turn.

Stopping: ``close`` wakes an idle worker at once; a request still being worked on after the
grace it is given is answered there and then (the service is stopping: the request was cut
short), and its worker, if it ever finishes, answers nothing more."""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable

from mission.errors import ConfigError, PlanningError, RequestError, StateError
from mission.service.common import REQUEST_QUEUE, ServiceStopping, log
from transport.errors import TransportError

ANSWERABLE = (ConfigError, PlanningError, RequestError, StateError, TransportError)  # refused with the reason; the service goes on
STOPPING = "the service is stopping: the request was cut short (it may be in part carried out; ask again once the service is back)"


class RequestQueue:
    """``handle(payload, waited_s) -> reply`` answers each query; ``public(text)`` hides what a
    requester must not see (where the site file lies on the server). ``counts`` gets
    ``requests`` and ``errors``."""

    def __init__(self, handle: Callable[[bytes, float], dict], counts: dict, public: Callable[[str], str] = str):
        self.handle, self.counts, self.public = handle, counts, public
        self.queue: queue.Queue = queue.Queue(maxsize=REQUEST_QUEUE)
        self.closed = threading.Event()
        self._answering = threading.Lock()  # who answers the query in hand: its worker, or close() cutting it short
        self._in_hand = None  # the query the worker is working on, until it is answered
        self.worker = threading.Thread(target=self._serve, name="missions", daemon=True)
        self.worker.start()

    def on_query(self, query) -> None:
        """Zenoh's thread: enqueue the request, or refuse it at once when the queue is full."""
        try:
            self.queue.put_nowait((time.monotonic(), query))
        except queue.Full:
            self.counts["requests"] += 1
            self.counts["errors"] += 1
            self._refuse(query, f"the service is busy: {REQUEST_QUEUE} requests wait already; ask again later")

    @staticmethod
    def _refuse(query, text: str) -> None:
        query.reply_err(json.dumps({"error": text}))
        query.drop()

    def _serve(self) -> None:
        while not self.closed.is_set():
            try:
                item = self.queue.get(timeout=0.2)
            except queue.Empty:
                continue
            if item is None or self.closed.is_set():  # (close's wake-up, or a request that came as it closed)
                if item is not None:
                    self._refuse(item[1], "the service is stopping")
                return
            queued_at, query = item
            with self._answering:
                self._in_hand = query
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self.counts["requests"] += 1
            try:
                reply = self.handle(payload, time.monotonic() - queued_at)
                self._answer(query, lambda: query.reply(query.key_expr, json.dumps(reply)))
            except ANSWERABLE as exc:
                self.counts["errors"] += 1
                log.warning("request refused: %s", exc)
                self._answer(query, lambda exc=exc: query.reply_err(json.dumps({"error": self.public(str(exc))})))
            except Exception as exc:  # a bug must not stop the service
                if isinstance(exc, ServiceStopping) or self.closed.is_set():  # (cut short: what it used is closing under it)
                    log.info("request dropped: the service is stopping (%s)", exc)
                    self._answer(query, lambda: query.reply_err(json.dumps({"error": STOPPING})))
                    continue
                self.counts["errors"] += 1
                log.exception("request failed")
                self._answer(query, lambda exc=exc: query.reply_err(json.dumps({"error": f"internal error: {exc}"})))

    def _answer(self, query, reply) -> None:
        """``reply()`` and drop the query, unless close() has cut it short already."""
        with self._answering:
            if self._in_hand is not query:
                return
            self._in_hand = None
            try:
                reply()
            finally:
                query.drop()

    def close(self, wait_s: float = 5.0) -> None:
        """Stop the worker, waiting ``wait_s`` for the request it is on; one it is still on
        then is answered as cut short, and requests still waiting are told the service is
        stopping, rather than left to time out."""
        self.closed.set()
        try:
            self.queue.put_nowait(None)  # (wakes an idle worker now; a full queue: the worker is busy, and sees ``closed`` next)
        except queue.Full:
            pass
        self.worker.join(timeout=wait_s)
        with self._answering:
            query, self._in_hand = self._in_hand, None
        if query is not None:
            log.warning("request cut short: the service is stopping")
            self._refuse(query, STOPPING)
        while True:
            try:
                item = self.queue.get_nowait()
            except queue.Empty:
                return
            if item is not None:
                self._refuse(item[1], "the service is stopping")
