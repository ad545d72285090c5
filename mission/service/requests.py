"""Mission requests off Zenoh's threads: a bounded queue that Zenoh's callback only feeds (or refuses at once when full), and one worker that answers them in turn."""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable

from mission.errors import ConfigError, PlanningError, RequestError, StateError
from mission.service.common import REQUEST_QUEUE, log
from transport.errors import TransportError

ANSWERABLE = (ConfigError, PlanningError, RequestError, StateError, TransportError)  # refused with the reason; the service goes on


class RequestQueue:
    """``handle(payload, waited_s) -> reply`` answers each query; ``public(text)`` hides what a
    requester must not see (where the site file lies on the server). ``counts`` gets
    ``requests`` and ``errors``."""

    def __init__(self, handle: Callable[[bytes, float], dict], counts: dict, public: Callable[[str], str] = str):
        self.handle, self.counts, self.public = handle, counts, public
        self.queue: queue.Queue = queue.Queue(maxsize=REQUEST_QUEUE)
        self.closed = threading.Event()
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
                queued_at, query = self.queue.get(timeout=0.2)
            except queue.Empty:
                continue
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self.counts["requests"] += 1
            try:
                reply = self.handle(payload, time.monotonic() - queued_at)
                query.reply(query.key_expr, json.dumps(reply))
            except ANSWERABLE as exc:
                self.counts["errors"] += 1
                log.warning("request refused: %s", exc)
                query.reply_err(json.dumps({"error": self.public(str(exc))}))
            except Exception as exc:  # a bug must not stop the service
                self.counts["errors"] += 1
                log.exception("request failed")
                query.reply_err(json.dumps({"error": f"internal error: {exc}"}))
            finally:
                query.drop()

    def close(self, wait_s: float = 5.0) -> None:
        """Stop the worker (waiting ``wait_s`` for a request it is planning); requests still
        waiting are told so rather than left to time out."""
        self.closed.set()
        self.worker.join(timeout=wait_s)
        while True:
            try:
                _t, query = self.queue.get_nowait()
            except queue.Empty:
                return
            self._refuse(query, "the service is stopping")
