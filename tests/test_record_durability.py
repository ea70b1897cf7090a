"""Recording durability: time-bounded chunks, kill -9 of ``kinectd record``, a full disk.

The kill -9 trials are bench/record_kill.py's (a real ``kinectd record`` on an ipc bus this
test publishes on); the full disk is a real 2 MB tmpfs, mounted here and removed after.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import cast

import pytest

from kinectd.clock import ManualClock
from kinectd.protocol.codec import decode
from kinectd.recording.mcap_file import (
    ReadStats,
    RecordingError,
    RecordingWriteError,
    RecordingWriter,
    read_recording,
)
from kinectd.services.record import Recorder
from kinectd.transport import Subscriber, Transport
from recording_harness import load_record_kill, mounted_tmpfs

SPAN_NS = 500_000_000
PERIOD_NS = 33_333_333


record_kill = load_record_kill()


def _seqs(path: Path) -> list[int]:
    return [int(decode(m.parts).header["seq"]) for m in read_recording(path)]


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    with mounted_tmpfs(tmp_path / "disk") as mount:
        yield mount


# ---------------------------------------------------------------- time-bounded chunks


def test_a_chunk_is_written_once_it_spans_the_bound(tmp_path: Path) -> None:
    path = tmp_path / "spans.mcap"
    writer = RecordingWriter(path, max_chunk_span_ns=SPAN_NS)
    for seq in range(15):  # 0.47 s: all in the open chunk, nothing but the header on disk
        writer.write(record_kill.skeleton_parts(seq, seq * PERIOD_NS), seq * PERIOD_NS)
    assert _seqs(path) == []
    writer.write(record_kill.skeleton_parts(15, SPAN_NS), SPAN_NS)  # spans the bound
    assert _seqs(path) == list(range(16))
    writer.write(record_kill.skeleton_parts(16, SPAN_NS + 1), SPAN_NS + 1)
    writer.flush_due(2 * SPAN_NS)  # a quiet bus, not long enough yet
    assert len(_seqs(path)) == 16
    writer.flush_due(2 * SPAN_NS + 1)
    assert _seqs(path) == list(range(17))
    writer.close()
    assert _seqs(path) == list(range(17))


def test_without_a_span_bound_chunks_close_by_size_only(tmp_path: Path) -> None:
    path = tmp_path / "size.mcap"
    with RecordingWriter(path) as writer:
        for seq in range(100):
            writer.write(record_kill.skeleton_parts(seq, seq * 10**9), seq * 10**9)
        writer.flush_due(10**12)
        assert _seqs(path) == []  # 100 s of log time, 200 kB: still one open chunk
        writer.flush()
        assert _seqs(path) == list(range(100))


class _Bus:
    """A subscriber whose recv gives one skeleton per 1/30 s of a ManualClock, for
    ``active_s``, then nothing (a quiet bus), and stops the run after ``total_s``."""

    def __init__(self, clock: ManualClock, active_s: float, total_s: float) -> None:
        self._clock, self._active_s, self._total_s = clock, active_s, total_s
        self.seq = 0

    def recv(self, timeout_s: float) -> list[bytes] | None:
        if self._clock.monotonic_ns() < self._active_s * 1e9:
            self._clock.advance(1 / 30)
            self.seq += 1
            parts: list[bytes] = record_kill.skeleton_parts(self.seq, self._clock.monotonic_ns())
            return parts
        self._clock.advance(timeout_s)
        return None

    def done(self) -> bool:
        return self._clock.monotonic_ns() >= self._total_s * 1e9


def test_the_recorder_fsyncs_every_second_and_writes_the_last_chunk_on_a_quiet_bus(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    synced: list[int] = []
    real_fsync = os.fsync

    def spy(fd: int) -> None:
        synced.append(fd)
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", spy)
    clock = ManualClock()
    bus = _Bus(clock, active_s=3.0, total_s=4.0)
    path = tmp_path / "quiet.mcap"
    writer = RecordingWriter(path, max_chunk_span_ns=SPAN_NS, fsync_on_close=True)
    recorder = Recorder(cast(Subscriber, bus), writer, clock)
    recorder.run(bus.done)
    # 3 s of messages and 1 s of quiet: every message is on disk before close...
    assert _seqs(path) == list(range(1, bus.seq + 1))
    assert len(synced) == 3  # ...fsynced at about 1 s, 2 s and 3 s while it grew
    writer.close()
    assert len(synced) == 4  # and once more on close, after the summary


def test_fsync_on_close_is_asked_for(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[int] = []
    monkeypatch.setattr(os, "fsync", synced.append)
    with RecordingWriter(tmp_path / "a.mcap"):
        pass
    assert synced == []  # an offline output: can be made again
    with RecordingWriter(tmp_path / "b.mcap", fsync_on_close=True):
        pass
    assert len(synced) == 1


# ---------------------------------------------------------------- kill -9


@pytest.mark.realtime
@pytest.mark.parametrize("kind", list(record_kill.Kind), ids=lambda k: k.value)
def test_kill_9_of_kinectd_record_loses_at_most_a_second(tmp_path: Path, kind: object) -> None:
    """A real recorder, SIGKILLed 2 s after its first chunk reached the disk: the file
    holds every message up to at most 1 s before the newest one published, without holes."""
    trial = record_kill.kill_trial(kind, tmp_path, record_s=2.0, sensors=1)
    assert trial.recorded > 0, trial
    assert trial.gaps == 0, trial
    assert trial.lost_s <= 1.0, trial


# ---------------------------------------------------------------- full disk


def _fill(writer: RecordingWriter, written: list[int]) -> None:
    """Skeletons of ~2 kB until the writer fails (a 2 MB disk is full long before 100 000)."""
    for seq in range(100_000):
        writer.write(record_kill.skeleton_parts(seq, seq * PERIOD_NS), seq * PERIOD_NS)
        written.append(seq)


def test_a_full_disk_raises_naming_the_file_and_keeps_the_earlier_chunks(
    small_disk: Path,
) -> None:
    path = small_disk / "full.mcap"
    writer = RecordingWriter(path, max_chunk_span_ns=SPAN_NS)
    written: list[int] = []
    with pytest.raises(RecordingWriteError) as raised:
        _fill(writer, written)
    seq = len(written)
    message = str(raised.value)
    assert str(path) in message
    assert "No space left on device" in message
    assert isinstance(raised.value, RecordingError)
    with pytest.raises(ValueError, match="closed"):
        writer.write(record_kill.skeleton_parts(seq, seq * PERIOD_NS), seq * PERIOD_NS)
    stats = ReadStats()
    got = [int(decode(m.parts).header["seq"]) for m in read_recording(path, stats=stats)]
    assert got == list(range(len(got)))
    assert seq - 2 * 16 < len(got) < seq  # only the chunk that did not fit is lost
    # Cut back to its last complete record: nothing half-written at the end.
    assert stats.truncated_at_byte == path.stat().st_size == raised.value.kept_bytes
    assert stats.damaged_records == 0


def _publish_until_exit(
    recorder: subprocess.Popen[bytes], endpoint: str, deadline_s: float = 60.0
) -> int:
    """Skeletons at ~600/s on ``endpoint`` until ``recorder`` exits; how many were sent."""
    transport = Transport()
    try:
        publisher = transport.publisher(endpoint, hwm=10_000)
        seq = 0
        end = time.monotonic() + deadline_s
        while recorder.poll() is None and time.monotonic() < end:
            for _ in range(20):
                publisher.send(record_kill.skeleton_parts(seq, time.monotonic_ns()))
                seq += 1
            time.sleep(1 / 30)  # pacing of the load, not a wait for a condition
        return seq
    finally:
        transport.close()


def test_kinectd_record_on_a_full_disk_exits_naming_the_file(
    small_disk: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    out = small_disk / "session.mcap"
    endpoint = f"ipc://{tmp_path}/bus"
    recorder = subprocess.Popen(
        [sys.executable, "-m", "kinectd", "record", "--endpoint", endpoint, "--out", str(out)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        sent = _publish_until_exit(recorder, endpoint)
        _, stderr = recorder.communicate(timeout=60)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
    assert recorder.returncode == 1, stderr.decode()
    error = stderr.decode()
    assert f"{out}: cannot write the recording: No space left on device" in error
    assert "Traceback" not in error
    with caplog.at_level(logging.ERROR):
        got = _seqs(out)
    assert len(got) > 100  # the earlier part, readable
    assert got == list(range(got[0], got[0] + len(got)))  # without holes
    assert got[-1] < sent
