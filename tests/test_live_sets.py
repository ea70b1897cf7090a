"""``kinectd fuse --sets live``'s core: the live worker's frame sets rebuilt from a recording's
frames (pure, over lists), and the comparison of offline skeletons with the live ones. The
whole path from a live session: tests/test_record_frames.py."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kinectd.fusion.types import SensorCalibration, SkeletonFlag
from kinectd.offline.live_sets import (
    LiveComparison,
    LiveSetStats,
    LiveSkeleton,
    live_sets,
    read_live_skeletons,
)
from kinectd.protocol.messages import FrameMessage, FusedFrame
from kinectd.recording.mcap_file import RecordingError, RecordingWriter

J = 20
PERIOD_NS = 33_333_333
SENSORS = ("k0", "k1")


def _frame(sensor: str, seq: int, offset_ns: int = 0) -> FrameMessage:
    return FrameMessage(
        sensor=sensor,
        seq=seq,
        frame_index=seq,
        device_ts_us=seq * 33_333,
        host_ts_ns=1_000_000_000 + seq * PERIOD_NS + offset_ns,
        wall_ts_ns=0,
        joints_m=np.zeros((J, 3), dtype=np.float32),
        states=np.zeros(J, dtype=np.uint8),
        calibration=SensorCalibration(),
    )


def _live(seq: int, frames: list[FrameMessage]) -> LiveSkeleton:
    members = tuple(FusedFrame(f.sensor, f.seq, f.host_ts_ns) for f in frames)
    return LiveSkeleton(seq, members, np.zeros((J, 3), dtype=np.float32), 0)


def _stream() -> list[FrameMessage]:
    """k0 and k1 (5 ms later) for seqs 0-5, in host-stamp order."""
    frames = [_frame(s, k, 5_000_000 * (s == "k1")) for k in range(6) for s in SENSORS]
    return sorted(frames, key=lambda f: f.host_ts_ns)


def test_the_workers_sets_come_back_in_its_order_with_their_own_members() -> None:
    frames = _stream()
    by_key = {(f.sensor, f.seq): f for f in frames}
    # Live, the worker paired k1's frame 1 with k0's frame 2 (a late frame, another cut),
    # skipped the sets of frames 3 and fused k0's frame 4 alone.
    plan = [
        _live(0, [by_key["k0", 0], by_key["k1", 0]]),
        _live(1, [by_key["k0", 2], by_key["k1", 1]]),
        _live(2, [by_key["k0", 4]]),
        _live(3, [by_key["k0", 5], by_key["k1", 5]]),
    ]
    stats = LiveSetStats()
    out = list(live_sets(frames, plan, SENSORS, stats))
    assert [live.seq for live, _ in out] == [0, 1, 2, 3]
    assert [[(f.sensor, f.seq) for f in members] for _, members in out] == [
        [("k0", 0), ("k1", 0)],
        [("k0", 2), ("k1", 1)],
        [("k0", 4)],
        [("k0", 5), ("k1", 5)],
    ]
    assert (stats.sets, stats.incomplete, stats.first_seq) == (4, 0, 0)


def test_a_set_whose_capture_the_recording_lacks_goes_out_without_it_and_is_counted() -> None:
    frames = _stream()
    by_key = {(f.sensor, f.seq): f for f in frames}
    plan = [_live(7 + k, [by_key["k0", k], by_key["k1", k]]) for k in range(3)]
    recorded = [f for f in frames if (f.sensor, f.seq) != ("k1", 1)]  # the recorder lost it
    stats = LiveSetStats()
    sets = live_sets(recorded, plan, SENSORS, stats)
    emitted = [(live.seq, len(members)) for live, members in sets]
    assert emitted == [(7, 2), (8, 1), (9, 2)]
    assert (stats.sets, stats.incomplete, stats.first_seq) == (3, 1, 7)


def test_frames_in_arrival_order_across_sensors_still_find_their_sets() -> None:
    # The recorder logs frames as they reach it: k0's come three periods late, after k1's
    # frames of stamps up to three periods later.
    frames = _stream()
    by_key = {(f.sensor, f.seq): f for f in frames}
    plan = [_live(k, [by_key["k0", k], by_key["k1", k]]) for k in range(6)]
    arrival = sorted(frames, key=lambda f: f.host_ts_ns + 3 * PERIOD_NS * (f.sensor == "k0"))
    assert arrival.index(by_key["k1", 3]) < arrival.index(by_key["k0", 1])
    stats = LiveSetStats()
    sets = list(live_sets(arrival, plan, SENSORS, stats))
    assert [len(members) for _, members in sets] == [2] * 6
    assert stats.incomplete == 0


def _consumed(frames: list[FrameMessage], counter: list[int]) -> Iterator[FrameMessage]:
    for frame in frames:
        counter[0] += 1
        yield frame


def test_a_sensor_that_stops_after_a_lost_capture_holds_the_sets_back_2_s_at_most() -> None:
    frames = [f for f in _stream() if f.sensor == "k0" or f.seq == 0]  # k1 stops after frame 0
    frames += [_frame("k0", k) for k in range(6, 100)]  # 3.3 s of k0 alone
    by_key = {(f.sensor, f.seq): f for f in _stream()}
    plan = [_live(0, [by_key["k0", 1], by_key["k1", 1]]), _live(1, [by_key["k0", 2]])]
    counter = [0]
    out = [
        (live.seq, len(members), counter[0])
        for live, members in live_sets(_consumed(frames, counter), plan, SENSORS, LiveSetStats())
    ]
    assert [(seq, n) for seq, n, _ in out] == [(0, 1), (1, 1)]
    # Out once k0 is 2 s past k1's missing frame 1 (60 frames later), not at the end.
    assert all(consumed < 70 for _, _, consumed in out), out


def test_a_frame_with_the_seq_of_a_live_member_but_another_stamp_is_not_taken() -> None:
    # A restarted capture counts its seqs from 0 again: the stamp tells its frames apart.
    frames = _stream()
    restarted = _frame("k1", 0, offset_ns=4 * PERIOD_NS)
    by_key = {(f.sensor, f.seq): f for f in frames}
    plan = [_live(0, [by_key["k0", 0], by_key["k1", 0]])]
    stream = sorted([*frames, restarted], key=lambda f: f.host_ts_ns)
    ((_, members),) = live_sets(stream, plan, SENSORS, LiveSetStats())
    assert members[1].host_ts_ns == by_key["k1", 0].host_ts_ns


def test_the_comparison_counts_equal_skeletons_and_the_largest_difference() -> None:
    rng = np.random.default_rng(3)
    positions = rng.normal(size=(J, 3))
    positions[4] = np.nan  # a joint neither side placed
    live = LiveSkeleton(0, (), positions.astype(np.float32), 0)
    comparison = LiveComparison()
    comparison.add(live, positions, 0)  # float64 offline, float32 live: equal
    moved = positions.copy()
    moved[2, 0] += 0.03
    comparison.add(replace(live, seq=1), moved, 0)
    comparison.add(replace(live, seq=2), positions, int(SkeletonFlag.PREDICTED))
    assert (comparison.compared, comparison.equal) == (3, 1)
    assert comparison.first_difference_seq == 1
    assert comparison.max_difference_m == pytest.approx(0.03, abs=1e-6)


def test_a_recording_without_live_skeletons_is_one_error_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "frames-only.mcap"
    with RecordingWriter(path):
        pass
    with pytest.raises(RecordingError, match=r"frames-only\.mcap: no skeleton\.unified"):
        read_live_skeletons([path])
