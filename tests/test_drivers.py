"""Replay and sim drivers, pacing and looping, on real recordings and an injected clock."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Generator
from pathlib import Path

import numpy as np
import pytest

from kinectd.clock import ManualClock
from kinectd.config import Config
from kinectd.drivers.base import DriverError, DriverFrame, Pacing
from kinectd.drivers.paced import Anchor, PacedStream
from kinectd.drivers.replay import ReplayDriver
from kinectd.drivers.sim import SimDriver
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import FrameMessage, frame_from_envelope
from kinectd.recording.mcap_file import read_recording
from kinectd.sim.rig import ring_rig


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("drivers") / "r.mcap"
    request = SimulateRequest(
        "builtin:turn_in_place", out, seconds=1.0, sensors=2, seed=5, with_rgb=False
    )
    run_simulate(request, Config())
    return out


def _recorded(path: Path, sensor: str) -> list[tuple[int, FrameMessage]]:
    out = []
    for rec in read_recording(path, topics=[f"frame.{sensor}"]):
        msg = frame_from_envelope(decode(rec.parts))
        out.append((rec.log_time_ns, msg))
    return out


def _drain(driver: ReplayDriver | SimDriver, limit: int = 10_000) -> list[DriverFrame]:
    frames = []
    for _ in range(limit):
        f = driver.read(timeout_s=1.0)
        if f is None:
            if driver.finished:
                break
            continue
        frames.append(f)
    return frames


def test_replay_fast_gives_every_frame_bit_exact_then_ends(recording: Path) -> None:
    expected = _recorded(recording, "k1")
    driver = ReplayDriver(recording, "k1", pacing=Pacing.FAST)
    frames = _drain(driver)
    assert driver.finished
    assert driver.read(0.1) is None
    assert len(frames) == len(expected) > 20
    for got, (_, msg) in zip(frames, expected, strict=True):
        assert got.frame_index == msg.frame_index
        assert got.device_ts_us == msg.device_ts_us
        np.testing.assert_array_equal(got.depth_mm, msg.depth_mm)
        np.testing.assert_array_equal(got.joints_m, msg.joints_m)
    assert driver.capabilities.depth
    assert driver.capabilities.skeleton
    assert not driver.capabilities.rgb


def test_replay_realtime_sleeps_the_recorded_intervals(recording: Path) -> None:
    expected = _recorded(recording, "k0")
    clock = ManualClock(start_ns=5_000_000_000)
    driver = ReplayDriver(recording, "k0", clock=clock)
    frames = _drain(driver)
    assert len(frames) == len(expected)
    span_ns = expected[-1][0] - expected[0][0]
    assert clock.monotonic_ns() - 5_000_000_000 == pytest.approx(span_ns, abs=len(frames))


def test_replay_read_times_out_between_frames(recording: Path) -> None:
    clock = ManualClock()
    driver = ReplayDriver(recording, "k0", clock=clock)
    assert driver.read(timeout_s=1.0) is not None
    # The next frame is ~33 ms away: a 5 ms wait returns nothing and sleeps exactly 5 ms.
    assert driver.read(timeout_s=0.005) is None
    assert clock.slept_s[-1] == 0.005
    assert driver.read(timeout_s=1.0) is not None


def test_replay_loop_continues_counter_and_device_clock(recording: Path) -> None:
    n = len(_recorded(recording, "k0"))
    driver = ReplayDriver(recording, "k0", pacing=Pacing.FAST, loop=True)
    frames = [driver.read(1.0) for _ in range(2 * n + 3)]
    assert all(f is not None for f in frames)
    index = [f.frame_index for f in frames if f is not None]
    assert all(b > a for a, b in itertools.pairwise(index))
    device = np.array([f.device_ts_us for f in frames if f is not None], dtype=np.int64)
    steps = np.diff(device) % 2**32
    assert (steps > 0).all()
    assert steps.max() < 7 * 33_334  # the longest burst of drops, never a jump back
    assert not driver.finished


def test_replay_of_an_unknown_sensor_names_the_recorded_ones(recording: Path) -> None:
    with pytest.raises(DriverError, match=r"no frame\.k9 messages.*k0, k1"):
        ReplayDriver(recording, "k9")


def test_sim_driver_streams_one_sensor_reproducibly() -> None:
    cal = ring_rig(2)[1]
    a = SimDriver("k1", cal, index=1, seconds=0.5, with_rgb=False, pacing=Pacing.FAST, loop=False)
    b = SimDriver("k1", cal, index=1, seconds=0.5, with_rgb=False, pacing=Pacing.FAST, loop=False)
    c = SimDriver("k1", cal, index=2, seconds=0.5, with_rgb=False, pacing=Pacing.FAST, loop=False)
    fa, fb, fc = _drain(a), _drain(b), _drain(c)
    assert 10 <= len(fa) <= 16
    assert fa[0].depth_mm is not None
    assert fa[0].joints_m is not None
    np.testing.assert_array_equal(fa[3].joints_m, fb[3].joints_m)
    assert not np.array_equal(fa[3].joints_m, fc[3].joints_m)  # type: ignore[arg-type]


def test_sim_driver_loops_with_an_unbroken_counter() -> None:
    clock = ManualClock()
    driver = SimDriver("k0", ring_rig(1)[0], seconds=0.3, with_rgb=False, clock=clock)
    frames = [driver.read(1.0) for _ in range(25)]
    index = [f.frame_index for f in frames if f is not None]
    assert len(index) == 25
    assert all(b > a for a, b in itertools.pairwise(index))
    # ~30 fps in real time: 25 frames take ~0.8 s of the injected clock.
    assert 0.6e9 < clock.monotonic_ns() < 1.0e9
    driver.close()
    assert driver.finished


PERIOD_NS = 33_333_333


def _costly_lap(
    clock: ManualClock, cost_s: Callable[[int], float], count: int = 300
) -> Generator[tuple[int, DriverFrame], None, None]:
    """Items one period apart; item k takes ``cost_s(k)`` of the clock to produce (rendering,
    decoding, a stalled host)."""
    for k in range(count):
        clock.advance(cost_s(k))
        yield k * PERIOD_NS, DriverFrame(device_ts_us=k * 33_333, frame_index=k)


def _anchored(clock: ManualClock, cost_s: Callable[[int], float], late_s: float) -> PacedStream:
    """A stream whose item 0 was due ``late_s`` before now (a process that started late)."""
    anchor = Anchor(epoch_ns=clock.monotonic_ns() - round(late_s * 1e9), origin_ns=0)
    return PacedStream(
        lambda lap: _costly_lap(clock, cost_s),
        pacing=Pacing.REALTIME,
        loop=False,
        clock=clock,
        anchor=anchor,
    )


def test_an_anchored_stream_that_started_late_skips_to_catch_up() -> None:
    clock = ManualClock(start_ns=10**12)
    stream = _anchored(clock, lambda k: 0.001, late_s=2.0)  # cheap items: a recording
    frame = stream.read(timeout_s=1.0)
    assert frame is not None
    # ~2 s of frames skipped (less the 3 periods a late frame may be), and caught up.
    assert 50 <= stream.skipped <= 60
    assert frame.frame_index == stream.skipped
    assert stream.behind == 0
    got = [stream.read(timeout_s=1.0) for _ in range(10)]
    assert [f.frame_index for f in got if f is not None] == list(
        range(frame.frame_index + 1, frame.frame_index + 11)
    )


def test_an_anchored_stream_slower_than_real_time_plays_on_late() -> None:
    # Items that cost 40 ms against a 33 ms period (the simulator rendering on a busy host):
    # skipping them cannot catch up, so the stream must not skip for ever and publish nothing.
    clock = ManualClock(start_ns=10**12)
    stream = _anchored(clock, lambda k: 0.040, late_s=0.5)
    frames = [stream.read(timeout_s=1.0) for _ in range(100)]
    delivered = [f for f in frames if f is not None]
    assert len(delivered) >= 90
    assert stream.behind == 1
    assert stream.skipped == 1  # one skip showed that skipping does not catch up
    indices = [f.frame_index for f in delivered]
    assert indices == list(range(indices[0], indices[0] + len(indices)))


def test_a_stall_while_catching_up_does_not_leave_the_stream_behind() -> None:
    # A recording (cheap items) started 0.5 s late; while it skips to catch up, the host
    # stalls for 0.1 s on one item. It must still end up on the shared time line, so that
    # it is simultaneous with the other processes again.
    clock = ManualClock(start_ns=10**12)
    stream = _anchored(clock, lambda k: 0.1 if k == 5 else 0.001, late_s=0.5)
    got = [stream.read(timeout_s=1.0) for _ in range(40)]
    delivered = [f for f in got if f is not None]
    assert stream.behind == 1  # the stall made one skip look useless
    last_due_ns = 10**12 - 500_000_000 + delivered[-1].frame_index * PERIOD_NS
    assert abs(clock.monotonic_ns() - last_due_ns) < PERIOD_NS
    indices = [f.frame_index for f in delivered]
    assert indices == sorted(indices)


def _lap_starts(count: int, lap_ns: int | None, laps: int) -> list[tuple[int, int]]:
    """(clock time after the epoch, frame index) at which each lap's first item plays, for
    laps of ``count`` items one period apart, played in real time on a manual clock."""
    clock = ManualClock(start_ns=10**12)
    epoch_ns = clock.monotonic_ns()
    stream = PacedStream(
        lambda lap: (
            (k * PERIOD_NS, DriverFrame(device_ts_us=k * 33_333, frame_index=k))
            for k in range(count)
        ),
        pacing=Pacing.REALTIME,
        loop=True,
        clock=clock,
        anchor=Anchor(epoch_ns=epoch_ns, origin_ns=0, lap_ns=lap_ns),
    )
    starts = []
    for _ in range(laps):
        for k in range(count):
            frame = stream.read(timeout_s=1.0)
            assert frame is not None
            if k == 0:
                starts.append((clock.monotonic_ns() - epoch_ns, frame.frame_index))
    return starts


def test_looped_sensors_with_a_shared_lap_length_stay_together_lap_after_lap() -> None:
    """Two sensors of one 10 s take, one of which lost its last frame: looped on their own
    spans they drift a period apart per lap; on the take's length they stay together, and
    the lost frame shows as a gap in the counter."""
    take_ns = 300 * PERIOD_NS
    whole = _lap_starts(300, take_ns, laps=40)
    short = _lap_starts(299, take_ns, laps=40)
    assert [t for t, _ in whole] == [t for t, _ in short] == [k * take_ns for k in range(40)]
    assert short[1][1] - short[0][1] == 300  # 299 delivered + the one lost at the seam
    drifting = _lap_starts(299, None, laps=40)
    assert drifting[-1][0] == whole[-1][0] - 39 * PERIOD_NS  # unshared: 1.3 s off by lap 40


# A take of 90 periods; one of 89.75 (a simulated take's length in seconds); none (its own
# span in device time).
@pytest.mark.parametrize("lap_ns", [90 * PERIOD_NS, round(89.75 * PERIOD_NS), None])
def test_a_looped_stream_keeps_each_frames_device_to_host_offset_lap_after_lap(
    lap_ns: int | None,
) -> None:
    """Host stamps jitter (USB latency) around a steady device clock. Looped, every lap's
    frames keep the offset between their played time and their device stamp that they were
    recorded with, and a lap is a whole number of periods: the capture's clock-offset median
    then stays put, and so does the sensor's phase at the fusion's matcher (a walk of a few
    ms a lap made it drop frames)."""
    rng = np.random.default_rng(7)
    jitter_ns = rng.integers(0, 3_000_000, 90)  # 0-3 ms, seam frames included
    clock = ManualClock(start_ns=10**12)
    epoch_ns = clock.monotonic_ns()
    stream = PacedStream(
        lambda lap: (
            (
                k * PERIOD_NS + int(jitter_ns[k]),
                DriverFrame(device_ts_us=round(k * PERIOD_NS / 1000), frame_index=k),
            )
            for k in range(90)
        ),
        pacing=Pacing.REALTIME,
        loop=True,
        clock=clock,
        anchor=Anchor(epoch_ns=epoch_ns, origin_ns=0, lap_ns=lap_ns),
    )
    offsets_ns, device_us = [], []
    for _ in range(5 * 90):
        frame = stream.read(timeout_s=1.0)
        assert frame is not None
        offsets_ns.append(clock.monotonic_ns() - epoch_ns - frame.device_ts_us * 1000)
        device_us.append(frame.device_ts_us)
    laps = np.array(offsets_ns, dtype=np.int64).reshape(5, 90)
    # Lap after lap the same offsets, up to the device clock's microsecond.
    assert np.abs(laps - laps[0]).max() <= 1000, np.abs(laps - laps[0]).max(axis=1)
    steps_us = np.diff(device_us)  # whole periods at the seams too, never a jump back
    assert np.all(np.abs(steps_us - 33_333) <= 2), steps_us[np.abs(steps_us - 33_333) > 2]
