"""Latency per stage (issue 16 item 2): the stage stamps on the wire, the pure breakdown, and
real capture services feeding a real fusion worker over ZeroMQ (ipc under tmp) on the host's
monotonic clock: every skeleton's stamps in order, status.fusion's stages adding up to the
end-to-end latency, ``kinectd ctl status`` showing them. No wall-time asserts."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from fusion_rig import (
    SENSORS,
    START_NS,
    Rig,
    geometric_params,
    make_rig,
    rig_matcher,
    set_time_ns,
    simulated_sets,
)
from handshake import DEADLINE_S, wait_subscribed, wait_until
from kinectd.client import Subscriber
from kinectd.clock import ManualClock, SystemClock
from kinectd.config import SyncClock
from kinectd.drivers.base import Capabilities, DriverFrame
from kinectd.fusion.fuser import Fuser
from kinectd.protocol.codec import ProtocolError, decode, encode
from kinectd.protocol.messages import (
    CaptureStages,
    FrameMessage,
    FusedFrame,
    FusedFrameStages,
    SkeletonMessage,
    SkeletonStages,
    decode_frame,
    encode_frame,
    encode_skeleton,
    frame_from_envelope,
    skeleton_from_envelope,
)
from kinectd.services.capture import CaptureService
from kinectd.services.fusion import FusionService, FusionServiceParams
from kinectd.services.stages import (
    END_TO_END,
    STAGES,
    Receipts,
    StageWindow,
    stage_durations_ns,
    summary_ms,
)
from kinectd.status_summary import fusion_summary
from kinectd.transport import DEFAULT_HWM, Transport

MS = 1_000_000
PERIOD_NS = 33_333_334


@pytest.fixture(scope="module")
def frame_sets(tmp_path_factory: pytest.TempPathFactory) -> list[list[FrameMessage]]:
    return simulated_sets(tmp_path_factory.mktemp("stages"), 0.7, with_depth=False)


def _stages(*frames: tuple[int, int | None, int | None]) -> SkeletonStages:
    return SkeletonStages(
        tuple(FusedFrameStages(*f) for f in frames),
        fuse_start_ns=50 * MS,
        fused_ns=58 * MS,
        published_ns=59 * MS,
    )


# ------------------------------------------------------------------ the pure breakdown


def test_the_breakdown_follows_the_newest_capture_and_adds_up() -> None:
    # k1 exposed last (12 ms) but arrived first; its path is the skeleton's.
    stages = _stages((10 * MS, 11 * MS, 30 * MS), (12 * MS, 13 * MS, 20 * MS))
    durations = stage_durations_ns(stages)
    assert durations == {
        "capture": 1 * MS,
        "transport": 7 * MS,
        "matcher_wait": 30 * MS,
        "fuse": 8 * MS,
        "publish": 1 * MS,
        END_TO_END: 47 * MS,
    }
    assert sum(durations[s] for s in STAGES) == durations[END_TO_END]


def test_no_breakdown_without_the_newest_captures_stamps() -> None:
    # A 1.2 capture's frame: no publish stamp. A receipt the worker lost: no receive stamp.
    # Only the newest capture's path counts: an older frame without stamps does not matter.
    assert stage_durations_ns(_stages((10 * MS, None, 30 * MS), (12 * MS, 13 * MS, 20 * MS)))
    assert (
        stage_durations_ns(_stages((12 * MS, None, 20 * MS), (10 * MS, 11 * MS, 30 * MS))) is None
    )
    assert stage_durations_ns(_stages((12 * MS, 13 * MS, None))) is None
    assert stage_durations_ns(_stages()) is None


def test_window_means_add_up_to_the_end_to_end_mean_and_old_skeletons_leave() -> None:
    window = StageWindow(window_ns=3_000 * MS)
    rng = np.random.default_rng(3)
    for k in range(200):
        exposure = int(rng.integers(0, 10 * MS))
        publish = exposure + int(rng.integers(0, 3 * MS))
        receive = publish + int(rng.integers(0, 9 * MS))
        window.add(k * 10 * MS, _stages((exposure, publish, receive)))
    window.add(2_000 * MS, _stages((12 * MS, None, 20 * MS)))  # counted nowhere
    report = window.report(2_000 * MS)
    assert report["skeletons"] == 200
    mean_sum = sum(report[s]["mean"] for s in STAGES)  # type: ignore[index]
    assert mean_sum == pytest.approx(report[END_TO_END]["mean"], abs=0.01)  # type: ignore[index]
    assert report["fuse"] == {"p50": 8.0, "p95": 8.0, "p99": 8.0, "mean": 8.0}
    # 3 s later only what came after 2.0 s is left: none with a breakdown.
    later = window.report(5_001 * MS)
    assert later["skeletons"] == 0
    assert later["fuse"] == {"p50": None, "p95": None, "p99": None, "mean": None}


def test_summary_of_nothing_has_every_stage_as_none() -> None:
    summary = summary_ms([])
    assert set(summary) == {*STAGES, END_TO_END}
    assert all(v["p50"] is None and v["mean"] is None for v in summary.values())


def test_receipts_move_capture_stamps_onto_the_fusion_clock_and_stay_bounded(
    frame_sets: list[list[FrameMessage]],
) -> None:
    frame = dataclasses.replace(
        frame_sets[0][0], host_ts_ns=5 * MS, stages=CaptureStages(5 * MS, 7 * MS)
    )
    receipts = Receipts(sensors=1)
    receipts.add(frame, received_ns=1_009 * MS, clock_offset_ns=1_000 * MS)
    assert receipts.take(frame) == FusedFrameStages(1_005 * MS, 1_007 * MS, 1_009 * MS)
    # Taken once: a second take knows no receipt. A 1.2 frame has no publish stamp.
    old = dataclasses.replace(frame, stages=None)
    assert receipts.take(old) == FusedFrameStages(5 * MS, None, None)
    for k in range(500):  # frames the matcher dropped are never taken
        receipts.add(dataclasses.replace(frame, host_ts_ns=k), k, 0)
    assert len(receipts) == 64


# ------------------------------------------------------------------ the wire


def test_frame_stages_round_trip_and_an_older_frame_has_none(
    frame_sets: list[list[FrameMessage]],
) -> None:
    frame = dataclasses.replace(frame_sets[0][0], stages=CaptureStages(100, 250))
    parts = encode_frame(frame)
    assert decode(parts).header["stages_ns"] == {"exposure": 100, "published": 250}
    assert decode_frame(parts).stages == CaptureStages(100, 250)
    older = encode_frame(dataclasses.replace(frame, stages=None))
    assert "stages_ns" not in decode(older).header
    assert decode_frame(older).stages is None


@pytest.mark.parametrize(
    ("value", "problem"),
    [
        ([1, 2], "header 'stages_ns' = [1, 2], expected dict"),
        ({"exposure": 1}, "header 'stages_ns' lacks published"),
        ({"exposure": 1, "published": 2.5}, "must map exposure and published to integer ns"),
        ({"exposure": True, "published": 2}, "must map exposure and published to integer ns"),
    ],
)
def test_a_bad_frame_stages_block_is_named(
    frame_sets: list[list[FrameMessage]], value: object, problem: str
) -> None:
    env = decode(encode_frame(frame_sets[0][0]))
    env.header["stages_ns"] = value
    with pytest.raises(ProtocolError, match=r"frame\.k0: ") as err:
        frame_from_envelope(env)
    assert problem in str(err.value)


def _skeleton_message(
    frame_sets: list[list[FrameMessage]], stages: SkeletonStages | None
) -> SkeletonMessage:
    frames = frame_sets[0]
    skeleton = Fuser(geometric_params()).step([f.to_sensor_frame() for f in frames])
    fused = tuple(FusedFrame(f.sensor, f.seq, f.host_ts_ns) for f in frames)
    return SkeletonMessage("unified", 0, 60 * MS, 2 * MS, fused, skeleton, stages)


def test_skeleton_stages_round_trip(frame_sets: list[list[FrameMessage]]) -> None:
    stages = SkeletonStages(
        tuple(FusedFrameStages(k * MS, None if k == 2 else k * MS + 5, 40 * MS) for k in range(4)),
        fuse_start_ns=50 * MS,
        fused_ns=58 * MS,
        published_ns=59 * MS,
    )
    parts = encode_skeleton(_skeleton_message(frame_sets, stages))
    assert decode(parts).header["stages_ns"]["frames"][2] == [2 * MS, None, 40 * MS]
    assert skeleton_from_envelope(decode(parts)).stages == stages
    older = encode_skeleton(_skeleton_message(frame_sets, None))
    assert skeleton_from_envelope(decode(older)).stages is None


def test_skeleton_stages_of_another_length_than_fused_are_rejected(
    frame_sets: list[list[FrameMessage]],
) -> None:
    stages = SkeletonStages((FusedFrameStages(1, 2, 3),), 4, 5, 6)  # one entry, four fused
    env = decode(encode_skeleton(_skeleton_message(frame_sets, stages)))
    with pytest.raises(ProtocolError, match="one \\[exposure, capture_published or nil"):
        skeleton_from_envelope(env)


# ------------------------------------------------------------------ the summary


def test_ctl_status_summary_shows_the_stages_in_two_lines() -> None:
    def row(p50: float, mean: float) -> dict[str, float]:
        return {"p50": p50, "p95": p50, "p99": p50 + 1, "mean": mean}

    status = {
        "healthy": True,
        "stages_ms": {
            "skeletons": 88,
            "capture": row(0.4, 0.5),
            "transport": row(4.6, 5.1),
            "matcher_wait": row(1.2, 3.0),
            "fuse": row(4.7, 5.2),
            "publish": row(0.04, 0.05),
            "end_to_end": row(12.0, 13.85),
        },
    }
    lines = fusion_summary(status).splitlines()
    assert (
        "stages p50:    capture 0.4, transport 4.6, matcher wait 1.2, fuse 4.7, publish 0.0 ms"
        in lines
    )
    assert (
        "stages mean:   0.5 + 5.1 + 3.0 + 5.2 + 0.1 = 13.8 ms end to end (p99 13.0 ms; "
        "88 skeletons)" in lines
    )
    # Without stamped skeletons (1.2 captures) or from an older worker: no stage lines.
    assert "stages" not in fusion_summary({"healthy": True, "stages_ms": {"skeletons": 0}})
    assert "stages" not in fusion_summary({"healthy": True})


# ------------------------------------------------------------------ real sockets


class _OneFrame:
    """A driver that hands over one frame, then ends (a recording of one frame)."""

    capabilities = Capabilities(depth=False, rgb=False, skeleton=True)

    def __init__(self, frame: FrameMessage) -> None:
        self._frame: DriverFrame | None = DriverFrame(
            device_ts_us=frame.device_ts_us,
            frame_index=frame.frame_index,
            joints_m=frame.joints_m,
            states=frame.states,
            skeleton_valid=frame.skeleton_valid,
        )

    @property
    def finished(self) -> bool:
        return self._frame is None

    def read(self, timeout_s: float) -> DriverFrame | None:
        frame, self._frame = self._frame, None
        return frame

    def close(self) -> None:
        pass


def test_capture_to_skeleton_stamps_are_ordered_and_the_stages_add_up(
    frame_sets: list[list[FrameMessage]], transport: Transport, tmp_path: Path
) -> None:
    """Four real capture services publish stamped frames at 30 fps on this host's monotonic
    clock to a real fusion worker; every skeleton's stamps come in stage order."""
    clock = SystemClock()
    endpoints = [f"ipc://{tmp_path}/{s}" for s in SENSORS]
    publishers = [transport.xpublisher(e, hwm=DEFAULT_HWM) for e in endpoints]
    outbox = transport.xpublisher(f"ipc://{tmp_path}/skeletons", hwm=1000)
    service = FusionService(
        Fuser(geometric_params()),
        FusionServiceParams(matcher=rig_matcher()),
        transport.subscriber(endpoints, topics=["frame."]),
        outbox,
        clock,
    )
    skeletons = Subscriber(f"ipc://{tmp_path}/skeletons", transport=transport)
    for publisher in publishers:
        wait_subscribed(publisher, ["frame."])

    def joined() -> bool:
        service.step()
        return service.subscriptions >= 1

    wait_until(joined, "the subscription to the skeletons", poll_s=0.0)
    n = min(len(frame_sets), 12)
    captures = []
    for i, publisher in enumerate(publishers):
        takes = iter([frame_sets[k][i] for k in range(n)])
        first = frame_sets[0][i]
        captures.append(
            CaptureService(
                first.sensor,
                first.calibration,
                lambda takes=takes: _OneFrame(next(takes)),  # type: ignore[misc]
                publisher,
                clock,
            )
        )
    next_ns = clock.monotonic_ns()
    for _ in range(n):
        # A 30 fps source: the next set's exposure is a frame period after this one's.
        while clock.monotonic_ns() < next_ns:
            service.step()
        next_ns = clock.monotonic_ns() + PERIOD_NS
        before = service.sets_fused
        for capture in captures:
            capture.run(should_stop=lambda: False)  # returns once its one frame is out
        deadline = time.monotonic() + DEADLINE_S
        while service.sets_fused == before and time.monotonic() < deadline:
            service.step()
    # The last sets' deadlines pass on the real clock.
    end = time.monotonic() + DEADLINE_S
    while service.status()["sync"]["pending"] and time.monotonic() < end:
        service.step()
    status = service.status()
    received: list[SkeletonMessage] = []
    while len(received) < service.sets_fused:
        m = skeletons.receive(timeout_s=DEADLINE_S)
        assert m is not None, f"{len(received)} of {service.sets_fused} skeletons came"
        received.append(m)
    assert len(received) >= n // 2
    assert status["bad_messages"] == {}
    for m in received:
        stages = m.stages
        assert stages is not None
        assert len(stages.frames) == len(m.fused)
        assert stages.fused_ns == m.host_ts_ns  # the skeleton's own stamp: when it was made
        for fused, f in zip(m.fused, stages.frames, strict=True):
            assert f.exposure_ns == fused.host_ts_ns  # one host: the capture's clock
            assert f.capture_published_ns is not None
            assert f.received_ns is not None
            assert f.exposure_ns <= f.capture_published_ns <= f.received_ns
            assert f.received_ns <= stages.fuse_start_ns
        assert stages.fuse_start_ns <= stages.fused_ns <= stages.published_ns
        durations = stage_durations_ns(stages)
        assert durations is not None
        assert sum(durations[s] for s in STAGES) == durations[END_TO_END]
        # latency_ns ends when the set was fused, end_to_end when the skeleton went out
        # (both from the capture stamps, unless the matcher moved them: a process starved
        # for 150 ms looks like a clock step to it).
        if status["sync"]["reanchored"] == 0:
            assert durations[END_TO_END] - durations["publish"] == m.latency_ns
    breakdown = status["stages_ms"]
    assert 1 <= breakdown["skeletons"] <= len(received)
    means = [breakdown[s]["mean"] for s in STAGES]
    assert all(v >= 0.0 for v in means)
    assert sum(means) == pytest.approx(breakdown[END_TO_END]["mean"], abs=0.01)
    assert breakdown["fuse"]["p50"] > 0.0
    text = fusion_summary(status)
    assert "stages p50:    capture " in text
    assert " ms end to end (p99 " in text


def test_frames_without_stage_stamps_still_fuse_and_count_nowhere(
    frame_sets: list[list[FrameMessage]], transport: Transport, tmp_path: Path
) -> None:
    """A protocol 1.2 capture (no stages_ns): fused as before, its skeletons carry what the
    worker knows (exposure, receipt), status.fusion has no breakdown and no bad message."""
    rig = make_rig(transport, tmp_path)
    for k in range(3):
        frames = [rig.stamp(f, k, i) for i, f in enumerate(frame_sets[k])]
        assert all(f.stages is None for f in frames)
        rig.send_set([encode_frame(f) for f in frames], k)
    received = rig.received()
    assert len(received) == 3
    for m in received:
        assert m.stages is not None
        assert all(
            f.capture_published_ns is None and f.received_ns is not None for f in m.stages.frames
        )
        assert stage_durations_ns(m.stages) is None
    status = rig.service.status()
    assert status["bad_messages"] == {}
    assert status["stages_ms"]["skeletons"] == 0
    assert "stages" not in fusion_summary(status)


def test_a_bad_stages_block_on_the_bus_is_dropped_and_counted(
    frame_sets: list[list[FrameMessage]], transport: Transport, tmp_path: Path
) -> None:
    rig = make_rig(transport, tmp_path)
    env = decode(encode_frame(rig.stamp(frame_sets[0][0], 0, 0)))
    header = {k: v for k, v in env.header.items() if k not in ("v", "buffers")}
    header["stages_ns"] = {"exposure": "soon", "published": 1}
    rig.publishers[0].send(encode(env.topic, header, env.arrays))
    reason = "header 'stages_ns' must map exposure and published to integer ns"
    rig.serve_until(lambda: rig.service.bad_messages[reason] == 1)
    assert dict(rig.service.bad_messages) == {reason: 1}


def test_with_the_wall_sync_clock_capture_stamps_move_onto_the_fusion_monotonic_clock(
    frame_sets: list[list[FrameMessage]], transport: Transport, tmp_path: Path
) -> None:
    """Another host's capture: its monotonic clock 5 s behind the fusion host's, the wall
    clocks in step (NTP). Its stamps land on the fusion host's monotonic clock exactly."""
    clock = ManualClock(start_ns=START_NS)
    publisher = transport.xpublisher(f"ipc://{tmp_path}/frames", hwm=DEFAULT_HWM)
    service = FusionService(
        Fuser(geometric_params()),
        FusionServiceParams(matcher=rig_matcher(), sync_clock=SyncClock.WALL),
        transport.subscriber([f"ipc://{tmp_path}/frames"], topics=["frame."]),
        transport.xpublisher(f"ipc://{tmp_path}/skeletons", hwm=1000),
        clock,
    )
    rig = Rig(
        service, clock, [publisher], Subscriber(f"ipc://{tmp_path}/skeletons", transport=transport)
    )
    rig.settle()
    behind_ns = 5_000 * MS
    for k in range(2):
        parts = []
        for i, f in enumerate(frame_sets[k]):
            exposed_ns = set_time_ns(k) + i * MS  # on the fusion host's monotonic clock
            host_ns = exposed_ns - behind_ns
            stamped = dataclasses.replace(
                f,
                host_ts_ns=host_ns,
                wall_ts_ns=clock.wall_ns() - clock.monotonic_ns() + exposed_ns,
                stages=CaptureStages(host_ns, host_ns + MS // 2),
            )
            parts.append(encode_frame(stamped))
        rig.send_set(parts, k)  # received at set_time_ns(k) + 5 ms
    received = rig.received()
    assert len(received) == 2
    for k, m in enumerate(received):
        assert m.stages is not None
        assert m.stages.frames == tuple(
            FusedFrameStages(
                set_time_ns(k) + i * MS, set_time_ns(k) + i * MS + MS // 2, set_time_ns(k) + 5 * MS
            )
            for i in range(4)
        )
        durations = stage_durations_ns(m.stages)
        assert durations is not None
        assert durations["capture"] == MS // 2
        assert durations["transport"] == 5 * MS - 3 * MS - MS // 2  # newest: k3, at +3 ms
