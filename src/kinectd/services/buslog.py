"""Log records on the bus: ``log.<component>`` messages, so that an operator's monitor (or a
recording) sees every process's warnings and errors beside its status.

A :class:`BusLogHandler` publishes records at WARNING and above as header-only messages
(``level``, ``logger``, ``message``, ``host_ts_ns``, ``wall_ts_ns``) through the process's
publisher. ZeroMQ sockets are not thread-safe, so records logged from any other thread than
the one that installed the handler are left to the other handlers (stderr, the journal).
At most ``max_per_s`` records a second go out, so a log storm cannot flood subscribers.
"""

from __future__ import annotations

import logging
import threading

from kinectd.clock import Clock
from kinectd.protocol.codec import ProtocolError, encode
from kinectd.transport import Publisher, TransportError

LOG_PREFIX = "log."


class BusLogHandler(logging.Handler):
    def __init__(
        self, publisher: Publisher, component: str, clock: Clock, max_per_s: int = 20
    ) -> None:
        super().__init__(level=logging.WARNING)
        self._publisher = publisher
        self._topic = LOG_PREFIX + component
        self._clock = clock
        self._thread = threading.get_ident()
        self._max_per_s = max_per_s
        self._window_start_ns = 0
        self._sent_in_window = 0
        self.dropped = 0  # over the rate limit

    def emit(self, record: logging.LogRecord) -> None:
        if threading.get_ident() != self._thread:
            return
        now_ns = self._clock.monotonic_ns()
        if now_ns - self._window_start_ns >= 1_000_000_000:
            self._window_start_ns, self._sent_in_window = now_ns, 0
        if self._sent_in_window >= self._max_per_s:
            self.dropped += 1
            return
        self._sent_in_window += 1
        header = {
            "kind": "log",
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage()[:2000],
            "host_ts_ns": now_ns,
            "wall_ts_ns": self._clock.wall_ns(),
        }
        try:
            self._publisher.send(encode(self._topic, header))
        except (ProtocolError, TransportError):
            self.handleError(record)
