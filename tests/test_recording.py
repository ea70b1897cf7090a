"""MCAP session recordings: round trips, topic filters, metadata, truncation and damage."""

from __future__ import annotations

import logging
import os
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import ChunkIndex

from kinectd.fusion.types import SensorCalibration, SkeletonFlag, Terms, UnifiedSkeleton
from kinectd.protocol.codec import decode, encode, join_payload
from kinectd.protocol.messages import (
    FrameMessage,
    FusedFrame,
    SkeletonMessage,
    TruthMessage,
    encode_frame,
    encode_message,
    encode_skeleton,
    encode_truth,
    message_from_envelope,
    truth_from_envelope,
)
from kinectd.recording import (
    CheckedChunks,
    Compression,
    ReadStats,
    RecordedMessage,
    RecordingError,
    RecordingWriter,
    read_metadata,
    read_recording,
    summarize,
)

J = 20
FRAME_PERIOD_NS = 33_333_333
LOGGER = "kinectd.recording"


def _frame(seq: int, sensor: str = "k0", images: bool = False) -> FrameMessage:
    rng = np.random.default_rng(seq)
    return FrameMessage(
        sensor=sensor,
        seq=seq,
        frame_index=seq,
        device_ts_us=(seq * 33_333) % 2**32,
        host_ts_ns=1_000_000_000 + seq * FRAME_PERIOD_NS,
        wall_ts_ns=1_700_000_000_000_000_000 + seq * FRAME_PERIOD_NS,
        joints_m=rng.normal(size=(J, 3)).astype(np.float32),
        states=rng.integers(0, 3, size=J).astype(np.uint8),
        calibration=SensorCalibration(),
        depth_mm=rng.integers(0, 8000, size=(480, 640)).astype(np.uint16) if images else None,
        rgb=rng.integers(0, 256, size=(480, 640, 3)).astype(np.uint8) if images else None,
    )


def _truth(seq: int, sensor: str = "k0") -> TruthMessage:
    rng = np.random.default_rng(1000 + seq)
    return TruthMessage(
        sensor=sensor,
        seq=seq,
        exposure_ns=999_000_000 + seq * FRAME_PERIOD_NS,
        joints_world_m=rng.normal(size=(J, 3)),
    )


def _skeleton(seq: int) -> SkeletonMessage:
    rng = np.random.default_rng(2000 + seq)
    sensors = ("k0", "k1")
    quats = rng.normal(size=(J, 4))
    skeleton = UnifiedSkeleton(
        timestamp_us=1_000_000 + seq * 33_333,
        positions_m=rng.normal(size=(J, 3)),
        orientations_xyzw=quats / np.linalg.norm(quats, axis=1, keepdims=True),
        states=np.full(J, 2, dtype=np.uint8),
        source=rng.integers(-1, 2, size=J).astype(np.int16),
        weights=rng.random(size=(J, len(sensors))),
        joint_flags=np.zeros(J, dtype=np.uint8),
        flags=SkeletonFlag.GEOMETRIC_FALLBACK,
        sensors=sensors,
        facing=("k0",),
        heading_world=np.array([0.0, 0.0, 1.0]),
        terms=Terms(phi=1.5, psi=0.25, omega=0.0, f=1.75),
        normal_sources={"depth": 15, "skeleton": 5},
        faces_detected=("k0",),
    )
    return SkeletonMessage(
        method="unified",
        seq=seq,
        host_ts_ns=1_010_000_000 + seq * FRAME_PERIOD_NS,
        latency_ns=10_000_000,
        fused=(FusedFrame("k0", seq, 1_000_000_000 + seq * FRAME_PERIOD_NS),),
        skeleton=skeleton,
    )


def _session(n: int) -> list[tuple[list[bytes], int]]:
    """n frame sets of two sensors: frames, truths and a fused skeleton, in log-time order."""
    out = []
    for seq in range(n):
        t = 1_000_000_000 + seq * FRAME_PERIOD_NS
        for i, sensor in enumerate(("k0", "k1")):
            out.append((encode_frame(_frame(seq, sensor)), t + 2 * i))
            out.append((encode_truth(_truth(seq, sensor)), t + 2 * i + 1))
        out.append((encode_skeleton(_skeleton(seq)), t + 10))
    return out


def _write(
    path: Path,
    messages: list[tuple[list[bytes], int]],
    *,
    compression: Compression = Compression.ZSTD,
    chunk_size_bytes: int = 4 * 1024 * 1024,
    metadata: dict[str, str] | None = None,
) -> None:
    with RecordingWriter(
        path, compression=compression, chunk_size_bytes=chunk_size_bytes, metadata=metadata
    ) as w:
        for parts, t in messages:
            w.write(parts, t)


def _expected(messages: list[tuple[list[bytes], int]]) -> list[RecordedMessage]:
    return [RecordedMessage(p[0].decode(), t, t, list(p)) for p, t in messages]


@pytest.fixture(scope="module")
def small_session() -> list[tuple[list[bytes], int]]:
    return _session(60)


@pytest.fixture(scope="module")
def chunked_file(
    tmp_path_factory: pytest.TempPathFactory, small_session: list[tuple[list[bytes], int]]
) -> Path:
    """A recording of many small chunks (each a few messages), metadata first."""
    path = tmp_path_factory.mktemp("rec") / "chunked.mcap"
    _write(path, small_session, chunk_size_bytes=4096, metadata={"seed": "7", "motion": "walk"})
    return path


# ---------------------------------------------------------------- round trips


def test_round_trip_is_byte_for_byte_for_every_message_kind(tmp_path: Path) -> None:
    frame = encode_frame(_frame(3, images=True))
    truth = encode_truth(_truth(3))
    skeleton = encode_skeleton(_skeleton(3))
    path = tmp_path / "session.mcap"
    with RecordingWriter(path) as w:
        w.write(frame, 100, publish_time_ns=90)
        w.write(truth, 101)
        w.write(skeleton, 102, publish_time_ns=95)
    stats = ReadStats()
    got = list(read_recording(path, stats=stats))
    assert got == [
        RecordedMessage("frame.k0", 100, 90, [*frame]),
        RecordedMessage("truth.k0", 101, 101, [*truth]),
        RecordedMessage("skeleton.unified", 102, 95, [*skeleton]),
    ]
    assert stats == ReadStats(messages=3, bad_messages=0, damaged_records=0)
    decoded = message_from_envelope(decode(got[0].parts))
    assert isinstance(decoded, FrameMessage)
    assert decoded.depth_mm is not None
    assert decoded.rgb is not None
    assert decoded.depth_mm.shape == (480, 640)
    assert decoded.rgb.shape == (480, 640, 3)
    np.testing.assert_array_equal(decoded.rgb, _frame(3, images=True).rgb)
    assert encode_message(message_from_envelope(decode(got[2].parts))) == skeleton


def test_a_long_session_round_trips_in_file_order(
    chunked_file: Path, small_session: list[tuple[list[bytes], int]]
) -> None:
    got = list(read_recording(chunked_file))
    assert got == _expected(small_session)
    times = [m.log_time_ns for m in got]
    assert times == sorted(times)


@pytest.mark.parametrize("compression", list(Compression))
def test_every_compression_round_trips_and_is_what_the_chunks_say(
    tmp_path: Path, compression: Compression
) -> None:
    messages = _session(10)
    path = tmp_path / f"{compression.value}.mcap"
    _write(path, messages, compression=compression, chunk_size_bytes=8192)
    assert list(read_recording(path)) == _expected(messages)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert len(summary.chunk_indexes) > 1
    want = "" if compression is Compression.NONE else compression.value
    assert {c.compression for c in summary.chunk_indexes} == {want}


def test_the_mcap_librarys_own_reader_parses_the_file(
    chunked_file: Path, small_session: list[tuple[list[bytes], int]]
) -> None:
    with chunked_file.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_header().profile == "kinectd"
        got = [
            (channel.topic, channel.message_encoding, channel.metadata, m.log_time, m.data)
            for _, channel, m in reader.iter_messages()
        ]
        metadata = [(r.name, r.metadata) for r in reader.iter_metadata()]
        summary = reader.get_summary()
    want = [
        (p[0].decode(), "kinectd-v1", {"protocol": "1"}, t, join_payload(p))
        for p, t in small_session
    ]
    assert got == want
    assert metadata == [("kinectd", {"seed": "7", "motion": "walk"})]
    assert summary is not None
    assert summary.statistics is not None
    assert summary.statistics.message_count == len(small_session)
    assert {c.schema_id for c in summary.channels.values()} == {0}


# ---------------------------------------------------------------- topics, metadata, summary


def test_topics_filter_by_prefix(
    chunked_file: Path, small_session: list[tuple[list[bytes], int]]
) -> None:
    everything = _expected(small_session)
    frames = list(read_recording(chunked_file, topics=["frame."]))
    assert frames == [m for m in everything if m.topic.startswith("frame.")]
    assert {m.topic for m in frames} == {"frame.k0", "frame.k1"}
    one = list(read_recording(chunked_file, topics={"truth.k1", "skeleton.unified"}))
    assert one == [m for m in everything if m.topic in {"truth.k1", "skeleton.unified"}]
    assert list(read_recording(chunked_file, topics=[])) == []
    with pytest.raises(TypeError, match="collection"):
        read_recording(chunked_file, topics="frame.")


def test_metadata_is_read_back_and_absent_metadata_is_empty(
    chunked_file: Path, tmp_path: Path
) -> None:
    assert read_metadata(chunked_file) == {"seed": "7", "motion": "walk"}
    bare = tmp_path / "bare.mcap"
    _write(bare, _session(2))
    assert read_metadata(bare) == {}
    with pytest.raises(TypeError, match="strings"):
        RecordingWriter(tmp_path / "x.mcap", metadata={"seed": 7})  # type: ignore[dict-item]


def test_summary_counts_topics_rates_and_span(chunked_file: Path) -> None:
    s = summarize(chunked_file)
    assert [t.topic for t in s.topics] == [
        "frame.k0",
        "frame.k1",
        "skeleton.unified",
        "truth.k0",
        "truth.k1",
    ]
    assert {t.messages for t in s.topics} == {60}
    assert s.messages == 300
    for t in s.topics:
        assert t.rate_hz == pytest.approx(1e9 / FRAME_PERIOD_NS)
    k0 = s.topics[0]
    assert (k0.first_log_time_ns, k0.last_log_time_ns) == (
        1_000_000_000,
        1_000_000_000 + 59 * FRAME_PERIOD_NS,
    )
    assert s.start_ns == 1_000_000_000
    assert s.duration_ns == 59 * FRAME_PERIOD_NS + 10
    assert s.metadata == {"seed": "7", "motion": "walk"}
    assert s.stats.truncated_at_byte is None


def test_summary_of_an_empty_recording(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    RecordingWriter(path).close()
    s = summarize(path)
    assert (s.topics, s.messages, s.start_ns, s.duration_ns) == ((), 0, None, 0)
    one = tmp_path / "one.mcap"
    _write(one, _session(1)[:1])
    assert summarize(one).topics[0].rate_hz is None


# ---------------------------------------------------------------- writer contract


def test_writer_rejects_misuse(tmp_path: Path) -> None:
    parts = encode_truth(_truth(0))
    w = RecordingWriter(tmp_path / "w.mcap")
    w.write(parts, 10)
    with pytest.raises(ValueError, match="log-time order"):
        w.write(parts, 9)
    with pytest.raises(ValueError, match="uint64"):
        w.write(parts, -1)
    with pytest.raises(TypeError, match="integer"):
        w.write(parts, 10.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="topic"):
        w.write([b"", parts[1]], 11)
    with pytest.raises(ValueError, match="parts"):
        w.write([b"truth.k0"], 11)
    w.close()
    w.close()
    with pytest.raises(ValueError, match="closed"):
        w.write(parts, 12)
    with pytest.raises(ValueError, match="positive"):
        RecordingWriter(tmp_path / "c.mcap", chunk_size_bytes=0)


def test_finished_chunks_are_on_disk_before_close(tmp_path: Path) -> None:
    """A live (unclosed) recording reads as a truncated one holding every finished chunk."""
    path = tmp_path / "live.mcap"
    messages = _session(20)
    w = RecordingWriter(path, chunk_size_bytes=4096)
    for parts, t in messages:
        w.write(parts, t)
    stats = ReadStats()
    got = list(read_recording(path, stats=stats))
    # Frame sets are ~2.3 kB, so at most about two of them wait in the unfinished chunk.
    assert len(messages) - 2 * 5 <= len(got) <= len(messages)
    assert got == _expected(messages)[: len(got)]
    assert stats.truncated_at_byte == path.stat().st_size
    w.close()
    assert list(read_recording(path)) == _expected(messages)


def test_a_killed_recorder_loses_at_most_its_unfinished_chunk(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(
        f"""
        import os, signal
        from pathlib import Path
        from kinectd.protocol.messages import TruthMessage, encode_truth
        from kinectd.recording import RecordingWriter
        import numpy as np
        w = RecordingWriter(Path({str(path)!r}), chunk_size_bytes=4096, metadata={{"k": "v"}})
        for seq in range(200):
            msg = TruthMessage("k0", seq, seq, np.full((20, 3), float(seq)))
            w.write(encode_truth(msg), seq)
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    result = subprocess.run([sys.executable, "-c", script], check=False, timeout=60)
    assert result.returncode == -9
    stats = ReadStats()
    got = list(read_recording(path, stats=stats))
    seqs = [truth_from_envelope(decode(m.parts)).seq for m in got]
    assert seqs == list(range(len(got)))
    per_chunk = 4096 // len(join_payload(got[0].parts)) + 1
    assert len(got) >= 200 - per_chunk
    assert stats.truncated_at_byte is not None
    assert read_metadata(path) == {"k": "v"}


# ---------------------------------------------------------------- truncation and damage


def _chunk_indexes(path: Path) -> list[ChunkIndex]:
    """The file's chunks, from its own summary (read by the mcap library)."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return list(summary.chunk_indexes)


def _end(chunk: ChunkIndex) -> int:
    return int(chunk.chunk_start_offset + chunk.chunk_length)


def _cut_offsets(path: Path) -> list[int]:
    """Every ~1/50 of the file, the magic, around a middle chunk, inside the last chunk, and
    the tail (message indexes, summary, footer, trailing magic)."""
    size = path.stat().st_size
    chunks = _chunk_indexes(path)
    middle, last = chunks[len(chunks) // 2], chunks[-1]
    start = last.chunk_start_offset
    inside_last = [start, start + 1, start + 9, start + last.chunk_length // 2, _end(last) - 1]
    around_middle = [middle.chunk_start_offset + d for d in (-1, 0, 1)] + [_end(middle)]
    tail = [_end(last), size - 9, size - 8, size - 1]
    every_50th = range(0, size, max(1, size // 50))
    return sorted({*every_50th, *range(8), *around_middle, *inside_last, *tail})


def test_truncation_anywhere_yields_a_prefix_and_a_warning(
    chunked_file: Path,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    small_session: list[tuple[list[bytes], int]],
) -> None:
    original = _expected(small_session)
    data = chunked_file.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    recovered: list[int] = []
    header_end = _header_end(data)
    for cut in _cut_offsets(chunked_file):
        cut_path.write_bytes(data[:cut])
        caplog.clear()
        if cut < header_end:  # not even the header: nothing says this was a recording
            with pytest.raises(RecordingError, match=r"cut\.mcap"):
                read_recording(cut_path)
            continue
        stats = ReadStats()
        with caplog.at_level(logging.WARNING, logger=LOGGER):
            got = list(read_recording(cut_path, stats=stats))
        assert got == original[: len(got)], f"cut at {cut}"
        assert stats.truncated_at_byte is not None
        assert stats.truncated_at_byte <= cut
        assert stats.bad_messages == stats.damaged_records == 0
        warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        assert any("cut.mcap" in w and f"byte {stats.truncated_at_byte} " in w for w in warnings)
        recovered.append(len(got))
    assert recovered == sorted(recovered)
    size = len(data)
    midpoint = _recovered_at(data, size // 2, cut_path)
    assert len(original) // 3 < midpoint < len(original)
    # Cut right after the last chunk: only its message indexes and the summary are lost.
    last = _chunk_indexes(chunked_file)[-1]
    assert _recovered_at(data, _end(last), cut_path) == len(original)
    assert _recovered_at(data, _end(last) - 1, cut_path) < len(original)


def _header_end(data: bytes) -> int:
    """Where the Header record after the magic ends (the writer's first write)."""
    opcode, length = struct.unpack_from("<BQ", data, 8)
    assert opcode == 0x01
    return int(8 + 9 + length)


def _recovered_at(data: bytes, cut: int, path: Path) -> int:
    path.write_bytes(data[:cut])
    return len(list(read_recording(path)))


def test_metadata_survives_truncation_after_it(chunked_file: Path, tmp_path: Path) -> None:
    data = chunked_file.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 3])
    assert read_metadata(cut) == {"seed": "7", "motion": "walk"}
    cut.write_bytes(data[: _header_end(data) + 5])
    assert read_metadata(cut) == {}


def test_a_file_that_is_not_mcap_raises_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_bytes(b"these are not the bytes you are looking for")
    with pytest.raises(RecordingError, match=r"notes\.txt.*MCAP magic"):
        read_recording(path)
    with pytest.raises(RecordingError, match=r"notes\.txt"):
        read_metadata(path)
    with pytest.raises(RecordingError, match=r"notes\.txt"):
        summarize(path)
    assert issubclass(RecordingError, ValueError)


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (b"", r"empty\.mcap: empty file \(0 bytes\)"),
        (b"\x89MCA", r"empty\.mcap: .*ends at byte 4, inside the magic"),
        (b"\x89MCAP0\r\n", r"empty\.mcap: .*Header record.*ends at byte 8"),
        (b"\x89MCAP0\r\n" + bytes(range(200)), r"empty\.mcap: .*Header record.*found opcode-0x0"),
        (b"\x89MCAP0\r\n\x01" + (10**9).to_bytes(8, "little"), r"empty\.mcap: .*inside it"),
        (b"\x89MCAP0\r\n\x01\x03" + bytes(7) + b"abc", r"empty\.mcap: .*does not parse"),
    ],
)
def test_a_file_without_a_whole_header_is_not_a_recording(
    tmp_path: Path, data: bytes, expected: str
) -> None:
    """Empty, cut inside the magic or header, or magic then garbage: an error naming the
    file (the writer puts magic and header on disk first, so no recording looks like this)."""
    path = tmp_path / "empty.mcap"
    path.write_bytes(data)
    for read in (read_recording, read_metadata, summarize):
        with pytest.raises(RecordingError, match=expected):
            read(path)


def test_a_recording_cut_right_after_its_header_is_an_empty_truncated_one(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    whole = tmp_path / "whole.mcap"
    with RecordingWriter(whole) as w:
        w.write(encode_truth(_truth(0)), 1)
    data = whole.read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[: _header_end(data)])
    stats = ReadStats()
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert list(read_recording(path, stats=stats)) == []
    assert stats.truncated_at_byte == _header_end(data)
    assert "cut.mcap" in caplog.text


def test_a_corrupt_payload_is_skipped_counted_and_logged(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    good = encode_truth(_truth(0))
    short = [*good[:2], good[2][:-8]]  # the header promises 8 bytes more than there are
    garbage = [b"frame.k0", b"\xc1 not msgpack"]
    trailing = [*good, b"extra"]
    path = tmp_path / "bad.mcap"
    with RecordingWriter(path) as w:
        for t, parts in enumerate([good, short, garbage, good, trailing, good]):
            w.write(parts, t)
    stats = ReadStats()
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        got = list(read_recording(path, stats=stats))
    assert [m.log_time_ns for m in got] == [0, 3, 5]
    assert all(m.parts == good for m in got)
    assert (stats.messages, stats.bad_messages, stats.truncated_at_byte) == (3, 3, None)
    assert caplog.text.count("bad.mcap") >= 3
    assert "payload ends inside buffer" in caplog.text


@pytest.mark.parametrize("compression", list(Compression))
@pytest.mark.parametrize("back_fraction", [0.05, 0.5, 1.0])
def test_a_damaged_chunk_is_skipped_and_reading_goes_on(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, compression: Compression, back_fraction: float
) -> None:
    """A flipped byte inside a chunk's data (``back_fraction`` of it from its end): the
    decompressor or the chunk's CRC notices, and only that chunk's messages are lost."""
    messages = _session(30)
    path = tmp_path / "damaged.mcap"
    _write(path, messages, compression=compression, chunk_size_bytes=4096)
    chunks = _chunk_indexes(path)
    middle = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    data[_end(middle) - max(1, int(back_fraction * middle.compressed_size))] ^= 0xFF
    path.write_bytes(bytes(data))
    stats = ReadStats()
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        got = list(read_recording(path, stats=stats))
    lost = [
        m
        for m in _expected(messages)
        if middle.message_start_time <= m.log_time_ns <= middle.message_end_time
    ]
    assert got == [m for m in _expected(messages) if m not in lost]
    assert stats.damaged_records == 1
    assert f"CHUNK record at byte {middle.chunk_start_offset}" in caplog.text


def test_payload_helpers_are_what_the_file_holds(tmp_path: Path) -> None:
    """The recording payload is the codec's join_payload (no framing of its own)."""
    parts = encode("frame.x", {"kind": "test"}, {"a": np.arange(6, dtype=np.uint8)})
    path = tmp_path / "p.mcap"
    _write(path, [(parts, 5)])
    with path.open("rb") as f:
        [(_, _, message)] = list(make_reader(f).iter_messages())
    assert message.data == join_payload(parts)
    assert next(read_recording(path)).parts == parts


def test_a_reread_spares_the_crcs_that_passed_and_still_skips_a_damaged_chunk(
    tmp_path: Path,
) -> None:
    """``checked`` (a looped replay's): the first read remembers every chunk whose CRC
    passed; a read of the unchanged file gives the same messages; a damaged chunk is never
    remembered, so it is skipped every time; a rewritten file is checked afresh."""
    messages = _session(30)
    path = tmp_path / "loop.mcap"
    _write(path, messages, compression=Compression.NONE, chunk_size_bytes=4096)
    chunks = _chunk_indexes(path)
    checked = CheckedChunks()
    first = list(read_recording(path, checked=checked))
    assert checked.offsets == {c.chunk_start_offset for c in chunks}
    assert list(read_recording(path, checked=checked)) == first == _expected(messages)
    middle = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    data[_end(middle) - 10] ^= 0xFF  # inside the chunk's (uncompressed) data: only its CRC sees
    path.write_bytes(bytes(data))  # a new modification time: every chunk is checked again
    for _ in range(2):
        stats = ReadStats()
        got = list(read_recording(path, stats=stats, checked=checked))
        assert stats.damaged_records == 1
        assert len(got) < len(first)
        assert middle.chunk_start_offset not in checked.offsets


def test_a_reread_does_not_compute_the_crcs_again(tmp_path: Path) -> None:
    """The CRC is really spared: a byte flipped in place with the file's size and
    modification time put back (nothing a replay meets: shown to prove the saving) goes
    unnoticed by a reread with ``checked``, and is caught by a plain read."""
    messages = _session(30)
    path = tmp_path / "loop.mcap"
    _write(path, messages, compression=Compression.NONE, chunk_size_bytes=4096)
    checked = CheckedChunks()
    list(read_recording(path, checked=checked))
    st = path.stat()
    middle = _chunk_indexes(path)[1]
    data = bytearray(path.read_bytes())
    data[_end(middle) - 10] ^= 0xFF
    path.write_bytes(bytes(data))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    spared = ReadStats()
    list(read_recording(path, stats=spared, checked=checked))
    plain = ReadStats()
    list(read_recording(path, stats=plain))
    assert (spared.damaged_records, plain.damaged_records) == (0, 1)
