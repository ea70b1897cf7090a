"""``kinectd record``: subscribe to a running pipeline and write everything it says to MCAP.

Messages are written as they arrive, stamped with the recorder's monotonic receive time (MCAP
log time must not go backwards; each message keeps its own stamps in its header). A message
that is not a protocol message is dropped and counted, never written.
"""

from __future__ import annotations

import logging
import signal
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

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


class RecorderProcess:
    """``kinectd record`` in a child process: the fusion worker's ``record start/stop``.

    A child, so that compressing and writing hundreds of MB/s never delays the fusion loop,
    and a crash of either leaves the other running. ``argv`` is the command without
    ``--out``; files without a given path go to ``directory``, named by the wall clock.
    """

    def __init__(self, argv: Sequence[str], directory: Path, clock: Clock) -> None:
        self._argv = list(argv)
        self._directory = directory
        self._clock = clock
        self._process: subprocess.Popen[bytes] | None = None
        self._path: str | None = None

    @property
    def active(self) -> str | None:
        if self._process is not None and self._process.poll() is not None:
            log.error("recorder of %s exited with %s", self._path, self._process.returncode)
            self._process, self._path = None, None
        return self._path

    def start(self, path: str | None) -> str:
        if self.active is not None:
            raise ValueError(f"already recording to {self._path}")
        if path is None:
            stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(self._clock.wall_ns() / 1e9))
            path = str(self._directory / f"kinectd-{stamp}.mcap")
        self._process = subprocess.Popen([*self._argv, "--out", path], stdin=subprocess.DEVNULL)
        self._path = path
        log.info("recording to %s (pid %d)", path, self._process.pid)
        return path

    def stop(self, timeout_s: float = 10.0) -> str:
        process, path = self._process, self.active
        if process is None or path is None:
            raise ValueError("not recording")
        process.send_signal(signal.SIGTERM)  # the recorder closes its file on SIGTERM
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        self._process, self._path = None, None
        log.info("recorded %s", path)
        return path

    def close(self) -> None:
        if self.active is not None:
            self.stop()
