"""``kinectd record``: subscribe to a running pipeline and write everything it says to MCAP.

Messages are written as they arrive, stamped with the recorder's monotonic receive time (MCAP
log time must not go backwards; each message keeps its own stamps in its header). A message
that is not a protocol message is dropped and counted, never written.

Durability: a chunk is written once it spans :data:`CHUNK_SPAN_NS` of receive time, also
while the bus is quiet, and what is written is in the kernel at once, so a recorder killed
with SIGKILL loses only the last ~0.5 s it received (docs/recording.md has the measured
loss). The file is fsynced every :data:`FSYNC_INTERVAL_NS` while it grows, and on stop. A
write that fails (a full disk) stops the recorder with a RecordingWriteError naming the
file; the part written before stays readable.
"""

from __future__ import annotations

import errno
import logging
import os
import signal
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from kinectd.clock import Clock
from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.images import IMAGE_PREFIXES
from kinectd.recording.mcap_file import RecordingError, RecordingWriter
from kinectd.transport import Subscriber

log = logging.getLogger(__name__)

# The longest a received message waits in memory before its chunk goes to the kernel: what
# a kill -9 of the recorder can lose (plus what was still queued in its socket).
CHUNK_SPAN_NS: Final = 500_000_000
# How often what was written is fsynced (what a power loss can cost beyond the chunk span);
# ~3 ms per fsync of a skeleton-only stream, ~13 ms of two depth+RGB streams (bench/).
FSYNC_INTERVAL_NS: Final = 1_000_000_000
_STATUS_READ_BYTES: Final = 65536


# What the bus says besides the images (depth.*, rgb.*): the topics a recorder without
# --frames subscribes to. A subscription to "" would make every capture send its images.
COMPACT_TOPICS: Final = (
    "frame.",
    "calibration.",
    "truth.",
    "skeleton.",
    "status.",
    "log.",
    "eval.",
)


def record_topics(topics: Sequence[str] | None, frames: bool) -> list[str]:
    """The recorder's subscriptions: ``topics`` (None: everything the bus says), with the
    image topics only when ``frames`` (``kinectd record --frames``). The image topics come
    first, so that a capture that sees the frames' subscription has seen theirs too."""
    if topics:
        return [*IMAGE_PREFIXES, *topics] if frames else list(topics)
    return [*IMAGE_PREFIXES, *COMPACT_TOPICS] if frames else list(COMPACT_TOPICS)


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
        self._synced = (0, 0)  # (monotonic ns, bytes written) at the last fsync
        self.stats = RecordStats()

    def run(self, should_stop: Callable[[], bool], poll_s: float = 0.1) -> None:
        """Record until ``should_stop``; a RecordingWriteError (full disk) ends it too."""
        while not should_stop():
            parts = self._subscriber.recv(timeout_s=poll_s)
            if parts is not None:
                self._write(parts)
            now_ns = max(self._last_ns, self._clock.monotonic_ns())
            # On the log-time clock: a quiet bus must not keep the last messages in memory.
            self._writer.flush_due(now_ns)
            self._sync_due(now_ns)

    def _sync_due(self, now_ns: int) -> None:
        synced_ns, synced_bytes = self._synced
        written = self._writer.bytes_written
        if written != synced_bytes and now_ns - synced_ns >= FSYNC_INTERVAL_NS:
            self._writer.sync()
            self._synced = (now_ns, written)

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


def check_record_path(path: Path) -> None:
    """Raise RecordingError naming ``path`` and why unless a recording can be created there.

    Opens the file for writing the way the recorder will (creating it, not truncating an
    existing one), so the reason is the operating system's own.
    """
    if path.is_dir():
        raise RecordingError(f"{path}: cannot record there: it is a folder, not a file")
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o666)
    except OSError as exc:
        why = exc.strerror
        if exc.errno == errno.ENOENT:
            why = f"the folder {path.parent} does not exist"
        raise RecordingError(f"{path}: cannot record there: {why}") from exc
    os.close(fd)


class RecorderProcess:
    """``kinectd record`` in a child process: the fusion worker's ``record start/stop``.

    A child, so that compressing and writing hundreds of MB/s never delays the fusion loop,
    and a crash of either leaves the other running. ``argv`` is the command without
    ``--out``; files without a given path go to ``directory``, named by the wall clock.

    :meth:`start` checks that the file can be created (raising RecordingError naming it and
    why) before it starts the child, and returns at once: the fusion loop does not wait for
    the child's start-up. The child reports a fatal error (e.g. a full disk) on a pipe
    (``--status-fd``) before it exits; a child that ended without ``record stop`` leaves its
    reason in :attr:`error` (None again once a recording starts or stops normally).
    """

    def __init__(self, argv: Sequence[str], directory: Path, clock: Clock) -> None:
        self._argv = list(argv)
        self._directory = directory
        self._clock = clock
        self._process: subprocess.Popen[bytes] | None = None
        self._path: str | None = None
        self._status_fd: int | None = None  # read end of the child's status pipe
        self.error: str | None = None

    @property
    def active(self) -> str | None:
        """The file being recorded, None when no recorder runs (see :attr:`error`)."""
        process = self._process
        if process is not None and process.poll() is not None:
            self.error = self._ending(process)
            log.error("%s", self.error)
            self._forget()
        return self._path

    def start(self, path: str | None, *, frames: bool = False) -> str:
        """Record to ``path`` (None: a new file named by the wall clock in the folder);
        ``frames``: with the images too (``kinectd record --frames``)."""
        if self.active is not None:
            raise ValueError(f"already recording to {self._path}")
        if path is None:
            stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(self._clock.wall_ns() / 1e9))
            path = str(self._directory / f"kinectd-{stamp}.mcap")
        check_record_path(Path(path))
        read_fd, write_fd = os.pipe()
        try:
            self._process = subprocess.Popen(
                [
                    *self._argv,
                    "--out",
                    path,
                    "--status-fd",
                    str(write_fd),
                    *(["--frames"] if frames else []),
                ],
                stdin=subprocess.DEVNULL,
                pass_fds=(write_fd,),
            )
        except BaseException:
            os.close(read_fd)
            raise
        finally:
            os.close(write_fd)
        os.set_blocking(read_fd, False)
        self._status_fd, self._path, self.error = read_fd, path, None
        log.info("recording to %s (pid %d)", path, self._process.pid)
        return path

    def stop(self, timeout_s: float = 10.0) -> str:
        """Stop the recorder (SIGTERM: it writes the summary and fsyncs) -> the file.

        Raises ValueError when not recording (naming why the last recording ended, if it
        ended on its own), RecordingError when the recorder failed while stopping.
        """
        process, path = self._process, self.active
        if process is None or path is None:
            ended = f"; the last recording ended: {self.error}" if self.error else ""
            raise ValueError(f"not recording{ended}")
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log.error("recorder of %s did not stop within %.0f s: killed", path, timeout_s)
            process.kill()
            process.wait()
        failed = self._ending(process) if process.returncode != 0 else None
        self._forget()
        if failed is not None:
            raise RecordingError(failed)
        log.info("recorded %s", path)
        return path

    def _ending(self, process: subprocess.Popen[bytes]) -> str:
        """Why the recorder of the current file ended: its last status line, or its exit."""
        code = process.returncode
        if code is not None and code < 0:
            how = f"was killed by {signal.Signals(-code).name}"
        else:
            how = f"exited with code {code}"
        reason = self._status_line()
        return f"recorder of {self._path} {how}" + (f": {reason}" if reason else "")

    def _status_line(self) -> str | None:
        if self._status_fd is None:
            return None
        data = b""
        while True:
            try:
                chunk = os.read(self._status_fd, _STATUS_READ_BYTES)
            except BlockingIOError:
                break
            if not chunk:
                break
            data += chunk
        lines = [line for line in data.decode("utf-8", errors="replace").splitlines() if line]
        return lines[-1] if lines else None

    def _forget(self) -> None:
        if self._status_fd is not None:
            os.close(self._status_fd)
        self._process, self._path, self._status_fd = None, None, None

    def close(self) -> None:
        if self.active is None:
            return
        try:
            self.stop()
        except RecordingError as exc:
            log.error("%s", exc)
