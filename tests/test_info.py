"""``kinectd info``: counts, rates and dropped frames of a recording."""

from __future__ import annotations

from pathlib import Path

import pytest

from kinectd.cli import main
from kinectd.config import Config
from kinectd.offline.info import FrameCounter, recording_info
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.codec import decode
from kinectd.recording.mcap_file import read_recording


def test_frame_counter_counts_gaps_and_restarts() -> None:
    c = FrameCounter()
    for i in (0, 1, 2, 5, 6, 9, 0, 1):
        c.add(i)
    assert c.frames == 8
    assert c.dropped == 2 + 2
    assert c.restarts == 1
    assert c.drop_fraction == pytest.approx(4 / 12)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("info") / "r.mcap"
    request = SimulateRequest(
        "builtin:punches", out, seconds=3.0, sensors=3, seed=11, with_rgb=False
    )
    run_simulate(request, Config())
    return out


def test_info_matches_the_frame_indices(recording: Path) -> None:
    info = recording_info(recording)
    expected: dict[str, list[int]] = {}
    for rec in read_recording(recording, topics=["frame."]):
        expected.setdefault(rec.topic[6:], []).append(decode(rec.parts).header["frame_index"])
    assert set(info.sensors) == {"k0", "k1", "k2"}
    for sensor, indices in expected.items():
        counter = info.sensors[sensor]
        assert counter.frames == len(indices)
        assert counter.dropped == (indices[-1] - indices[0] + 1) - len(indices)
    topics = {t.topic: t for t in info.summary.topics}
    assert topics["frame.k0"].rate_hz == pytest.approx(30.0, rel=0.1)
    assert info.summary.metadata["motion"] == "builtin:punches"


def test_info_cli_prints_every_topic_and_reports_truncation(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["info", str(recording)]) == 0
    out = capsys.readouterr().out
    for topic in ("frame.k0", "frame.k2", "truth.k1"):
        assert topic in out
    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert main(["info", str(cut)]) == 0
    assert "truncated: readable up to byte" in capsys.readouterr().out


def test_stamp_gaps_count_the_frames_lost_between_them() -> None:
    from kinectd.offline.info import stamp_gap_drops

    period = 33_333_333
    stamps = [i * period for i in (0, 1, 2, 4, 5, 8, 9, 10)]  # 66 ms, then 100 ms
    assert stamp_gap_drops(stamps) == 1 + 2
    jitter = [0, 33_000_000, 70_000_000, 99_000_000, 134_000_000]  # 37 ms steps: no drop
    assert stamp_gap_drops(jitter) == 0
    assert stamp_gap_drops([5]) == 0


def test_info_counts_an_imported_takes_drops_from_its_host_stamps(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An import numbers its rows 0, 1, 2, ...: its 66 ms gaps are drops all the same."""
    import numpy as np

    from kinectd.offline.importers import ImportedTake, SensorTrack, write_take

    kept = np.array([i for i in range(30) if i not in (10, 20, 21)])
    times = (kept * 33_333_333).astype(np.int64)
    track = SensorTrack(times, np.zeros((len(kept), 20, 3)), np.full((len(kept), 20), 2, np.uint8))
    out = tmp_path / "take.mcap"
    write_take(ImportedTake("test", "stamps", {"k0": track}), out)
    counter = recording_info(out).sensors["k0"]
    assert counter.index_dropped == 0  # the indices count rows
    assert counter.dropped == 3
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "3 (10.0 %)*" in text
    assert "from host_ts_ns steps over 1.5 periods" in text


def test_a_live_recordings_drops_still_come_from_its_frame_indices(recording: Path) -> None:
    counter = recording_info(recording).sensors["k0"]
    assert not counter.by_stamps
    assert counter.dropped == counter.index_dropped
