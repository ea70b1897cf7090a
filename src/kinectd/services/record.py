"""``kinectd record``: subscribe to a running pipeline and write everything it says to MCAP.

Messages are written as they arrive, stamped with the recorder's monotonic receive time (MCAP
log time must not go backwards; each message keeps its own stamps in its header). A message
that is not a protocol message is dropped and counted, never written.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

from kinectd.clock import Clock
from kinectd.protocol.codec import ProtocolError, decode
from kinectd.recording.mcap_file import RecordingWriter
from kinectd.transport import Subscriber

log = logging.getLogger(__name__)


@dataclass
class RecordStats:
    messages: int = 0
    dropped: int = 0


class Recorder:
    def __init__(self, subscriber: Subscriber, writer: RecordingWriter, clock: Clock) -> None:
        self._subscriber = subscriber
        self._writer = writer
        self._clock = clock
        self._last_ns = 0
        self.stats = RecordStats()

    def run(self, should_stop: Callable[[], bool], poll_s: float = 0.1) -> None:
        while not should_stop():
            parts = self._subscriber.recv(timeout_s=poll_s)
            if parts is not None:
                self._write(parts)

    def _write(self, parts: list[bytes]) -> None:
        try:
            decode(parts)  # only well-formed protocol messages go into a recording
        except ProtocolError as exc:
            self.stats.dropped += 1
            log.warning("dropped a bad message: %s", exc)
            return
        self._last_ns = max(self._last_ns, self._clock.monotonic_ns())
        self._writer.write(parts, self._last_ns)
        self.stats.messages += 1
