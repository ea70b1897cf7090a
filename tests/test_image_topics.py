"""Protocol 1.3 image topics: depth.<sensor> / rgb.<sensor>, compact frames with features,
images on demand at their configured rates, the joiner, and what the fusion worker makes of
them (real ZeroMQ sockets; the capture and fusion loops on a ManualClock)."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import pytest

from fusion_rig import geometric_params, rig_matcher, simulated_sets
from handshake import DEADLINE_S, received_until_end, wait_subscribed, wait_until
from kinectd.client import Subscriber
from kinectd.clock import ManualClock
from kinectd.config import Config, SensorConfig, SensorDriver
from kinectd.drivers.base import Capabilities, DriverFrame, Pacing
from kinectd.drivers.replay import ReplayDriver
from kinectd.fusion.edge import EdgeFeatures, EdgeParams
from kinectd.fusion.fuser import Fuser
from kinectd.fusion.params import FusionParams, NormalCloud
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.codec import ProtocolError, decode, encode
from kinectd.protocol.images import (
    DepthMessage,
    RgbMessage,
    decode_image,
    encode_depth,
    encode_rgb,
)
from kinectd.protocol.joining import MAX_PENDING, FrameJoiner, with_images
from kinectd.protocol.messages import (
    FrameMessage,
    decode_frame,
    encode_frame,
    encode_message,
    message_from_envelope,
)
from kinectd.services.capture import (
    CaptureParams,
    CaptureService,
    RateGate,
    SubscriptionDemand,
)
from kinectd.services.fusion import FusionService, FusionServiceParams, inbox_topics
from kinectd.services.record import COMPACT_TOPICS, record_topics
from kinectd.sim.rig import ring_rig
from kinectd.transport import DEFAULT_HWM, Transport, XPublisher
from kinectd.validation import ParamError
from test_fusion_service import _await_subscribers

CAL = ring_rig(1)[0]
H, W = CAL.depth.height_px, CAL.depth.width_px


@pytest.fixture(scope="module")
def take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One simulated 640 x 480 sensor with depth, RGB and player index (an old-format take:
    the images inside frame.k0)."""
    out = tmp_path_factory.mktemp("images") / "take.mcap"
    run_simulate(SimulateRequest("builtin:punches", out, seconds=1.0, sensors=1, seed=3), Config())
    return out


# ------------------------------------------------------------------ codec


def _depth(seq: int = 7, sensor: str = "k0") -> DepthMessage:
    rng = np.random.default_rng(seq)
    return DepthMessage(
        sensor,
        seq,
        123_456,
        rng.integers(0, 4000, (H, W)).astype(np.uint16),
        rng.integers(0, 3, (H, W)).astype(np.uint8),
    )


def _rgb(seq: int = 7, sensor: str = "k0") -> RgbMessage:
    rng = np.random.default_rng(seq + 1)
    return RgbMessage(sensor, seq, 123_456, rng.integers(0, 255, (H, W, 3)).astype(np.uint8))


def test_image_messages_round_trip_exactly_and_dispatch_by_topic() -> None:
    depth, rgb = _depth(), _rgb()
    back = decode_image(encode_depth(depth))
    assert isinstance(back, DepthMessage)
    assert (back.sensor, back.seq, back.host_ts_ns) == ("k0", 7, 123_456)
    np.testing.assert_array_equal(back.depth_mm, depth.depth_mm)
    np.testing.assert_array_equal(back.player_index, depth.player_index)
    no_players = decode_image(encode_depth(dataclasses.replace(depth, player_index=None)))
    assert isinstance(no_players, DepthMessage)
    assert no_players.player_index is None
    back_rgb = message_from_envelope(decode(encode_message(rgb)))
    assert isinstance(back_rgb, RgbMessage)
    np.testing.assert_array_equal(back_rgb.rgb, rgb.rgb)


@pytest.mark.parametrize(
    ("parts", "expected"),
    [
        (
            encode("depth.k0", {"sensor": "k0", "seq": 1, "host_ts_ns": 0}),
            "depth.k0: buffer 'depth_mm' missing",
        ),
        (
            encode(
                "depth.k0",
                {"sensor": "k1", "seq": 1, "host_ts_ns": 0},
                {"depth_mm": np.zeros((4, 4), np.uint16)},
            ),
            "header 'sensor' = 'k1', expected 'k0'",
        ),
        (
            encode(
                "depth.k0",
                {"sensor": "k0", "seq": 1, "host_ts_ns": 0},
                {"depth_mm": np.zeros((4, 4), np.float32)},
            ),
            "buffer 'depth_mm' has dtype <f4, expected <u2",
        ),
        (
            encode(
                "depth.k0",
                {"sensor": "k0", "seq": 1, "host_ts_ns": 0},
                {
                    "depth_mm": np.zeros((4, 4), np.uint16),
                    "player_index": np.zeros((4, 5), np.uint8),
                },
            ),
            "buffer 'player_index' has shape (4, 5), expected (4, 4)",
        ),
        (
            encode(
                "rgb.k0",
                {"sensor": "k0", "seq": -1, "host_ts_ns": 0},
                {"rgb": np.zeros((4, 4, 3), np.uint8)},
            ),
            "header 'seq' = -1, expected an integer >= 0",
        ),
        (
            encode(
                "rgb.k0",
                {"sensor": "k0", "seq": 1, "host_ts_ns": 0},
                {"rgb": np.zeros((4, 4), np.uint8)},
            ),
            "buffer 'rgb' has shape (4, 4), expected (H, W, 3)",
        ),
    ],
)
def test_bad_image_messages_are_rejected_by_name(parts: list[bytes], expected: str) -> None:
    with pytest.raises(ProtocolError, match=re_escape(expected)):
        decode_image(parts)


def re_escape(text: str) -> str:
    return re.escape(text)


# ------------------------------------------------------------------ joining


def _compact(seq: int = 7) -> FrameMessage:
    frame = simulated_frame()
    return dataclasses.replace(frame.without_images(), seq=seq)


def simulated_frame() -> FrameMessage:
    j = 20
    return FrameMessage(
        sensor="k0",
        seq=7,
        frame_index=7,
        device_ts_us=0,
        host_ts_ns=123_456,
        wall_ts_ns=0,
        joints_m=np.zeros((j, 3), np.float32),
        states=np.zeros(j, np.uint8),
        calibration=CAL,
    )


def test_joiner_puts_a_compact_frames_images_back_and_passes_old_frames_through() -> None:
    joiner = FrameJoiner()
    assert joiner.push(decode(encode_depth(_depth()))) is None
    assert joiner.push(decode(encode_rgb(_rgb()))) is None
    joined = joiner.push(decode(encode_frame(_compact())))
    assert joined is not None
    assert joined.depth_mm is not None
    assert joined.rgb is not None
    np.testing.assert_array_equal(joined.depth_mm, _depth().depth_mm)
    np.testing.assert_array_equal(joined.player_index, _depth().player_index)
    np.testing.assert_array_equal(joined.rgb, _rgb().rgb)
    assert joiner.joined == 2
    # An older capture's frame holds its images: unchanged.
    old = dataclasses.replace(_compact(8), depth_mm=_depth(8).depth_mm)
    passed = joiner.push(decode(encode_frame(old)))
    assert passed is not None
    np.testing.assert_array_equal(passed.depth_mm, old.depth_mm)
    # A frame whose images were not sent (a lower rate) comes without them.
    alone = joiner.push(decode(encode_frame(_compact(9))))
    assert alone is not None
    assert alone.depth_mm is None


def test_joiner_forgets_images_without_a_frame_and_stays_bounded() -> None:
    joiner = FrameJoiner()
    for seq in range(3):
        joiner.add_image(_depth(seq))
    joined = joiner.join(_compact(2))  # the frames of 0 and 1 were lost
    assert joined.depth_mm is not None
    assert joiner.unmatched == 2
    for seq in range(10, 10 + MAX_PENDING + 5):
        joiner.add_image(_depth(seq))
    assert joiner.unmatched == 2 + 5


def test_an_image_of_the_wrong_size_for_its_frame_is_dropped_and_counted() -> None:
    small = DepthMessage("k0", 7, 0, np.zeros((240, 320), np.uint16))
    with pytest.raises(ProtocolError, match=re_escape("depth.k0: image of shape (240, 320)")):
        with_images(_compact(), small, None)
    bad: list[ProtocolError] = []
    joiner = FrameJoiner(on_bad_image=bad.append)
    joiner.add_image(small)
    joiner.add_image(_rgb())
    joined = joiner.join(_compact())
    assert len(bad) == 1
    assert joined.depth_mm is None
    assert joined.rgb is not None


# ------------------------------------------------------------------ rates and demand


def test_rate_gate_thins_a_30_fps_stream_by_count() -> None:
    period_ns = round(1e9 / 30)

    def passed(rate_hz: float | None, frames: int = 300) -> int:
        gate = RateGate(rate_hz)
        return sum(gate.admit(k * period_ns) for k in range(frames))

    assert passed(None) == 300
    assert passed(0) == 0
    assert passed(30.0) == 300  # its own rate: every frame
    assert passed(10.0) in (100, 101)
    assert passed(5.0) in (50, 51)
    jittered = RateGate(30.0)  # +-10 ms of jitter still passes every frame of 30 fps
    rng = np.random.default_rng(1)
    stamps = np.arange(300) * period_ns + rng.integers(-(10**7), 10**7, 300)
    assert sum(jittered.admit(int(t)) for t in np.sort(stamps)) == 300
    with pytest.raises(ParamError):
        RateGate(-1.0)


def test_subscription_demand_counts_prefixes() -> None:
    demand = SubscriptionDemand()
    demand.update([(True, b"frame."), (True, b"depth.k0")])
    assert demand.wants("depth.k0")
    assert not demand.wants("rgb.k0")
    demand.update([(True, b"depth.k0"), (False, b"depth.k0")])
    assert demand.wants("depth.k0")  # a second subscriber still wants it
    demand.update([(False, b"depth.k0")])
    assert not demand.wants("depth.k0")
    demand.update([(True, b"")])  # subscribed to everything
    assert demand.wants("rgb.k0")


def test_record_topics_leave_the_images_out_unless_frames() -> None:
    assert not any(t.startswith(("depth.", "rgb.")) for t in record_topics(None, False))
    assert list(COMPACT_TOPICS) == record_topics(None, False)
    assert {"depth.", "rgb."} <= set(record_topics(None, True))
    assert record_topics(["skeleton."], True) == ["depth.", "rgb.", "skeleton."]
    assert "" not in record_topics(None, False)  # "" would make every capture send images


# ------------------------------------------------------------------ the capture process


class _Ticking:
    """A driver wrapper: each frame read moves the ManualClock on by one frame period, so
    the capture's host stamps are exactly 30 fps."""

    def __init__(self, inner: ReplayDriver, clock: ManualClock) -> None:
        self.inner, self.clock = inner, clock

    @property
    def capabilities(self) -> Capabilities:
        return self.inner.capabilities

    @property
    def finished(self) -> bool:
        return self.inner.finished

    def read(self, timeout_s: float) -> DriverFrame | None:
        frame = self.inner.read(timeout_s)
        if frame is not None:
            self.clock.advance(1 / 30)
        return frame

    def close(self) -> None:
        self.inner.close()


def _run_capture(
    take: Path,
    transport: Transport,
    tmp_path: Path,
    topics: list[str],
    params: CaptureParams | None = None,
    *,
    wait_for: Callable[[CaptureService], bool] | None = None,
) -> tuple[CaptureService, list[list[bytes]]]:
    endpoint = f"ipc://{tmp_path}/k0-{len(list(tmp_path.iterdir()))}.ipc"
    pub = transport.xpublisher(endpoint, hwm=DEFAULT_HWM)  # the test reads after the run
    sub = transport.subscriber([endpoint], topics=[*topics, "status."])
    clock = ManualClock(start_ns=10**12)
    service = CaptureService(
        "k0",
        CAL,
        lambda: _Ticking(ReplayDriver(take, "k0", pacing=Pacing.FAST), clock),
        pub,
        clock,
        params or CaptureParams(),
        features=EdgeFeatures(EdgeParams.from_fusion(geometric_params()), None),
    )
    wait_until(lambda: service.wanted("status.") and (wait_for is None or wait_for(service)), "sub")
    service.run(should_stop=lambda: False)
    messages = [p for p in received_until_end(pub, sub) if not p[0].startswith(b"status.")]
    return service, messages


def test_compact_frame_of_a_640x480_sensor_with_features_is_at_most_20_kb(
    take: Path, transport: Transport, tmp_path: Path
) -> None:
    service, messages = _run_capture(take, transport, tmp_path, ["frame."])
    assert messages
    assert all(m[0].startswith(b"frame.") for m in messages)
    sizes = [sum(len(p) for p in m) for m in messages]
    frames = [decode_frame(m) for m in messages]
    assert all(f.features is not None and f.depth_mm is None for f in frames)
    assert service.stats.features == len(frames)
    assert max(sizes) <= 20_000, max(sizes)
    # Nobody subscribed to the images: none was encoded or sent.
    assert service.stats.images.depth == service.stats.images.rgb == 0


def test_images_go_out_only_when_subscribed_at_their_configured_rate(
    take: Path, transport: Transport, tmp_path: Path
) -> None:
    params = CaptureParams(depth_rate_hz=10.0, rgb_rate_hz=0.0)
    service, messages = _run_capture(
        take,
        transport,
        tmp_path,
        ["frame.", "depth.", "rgb."],
        params,
        wait_for=lambda s: s.wanted("depth.k0") and s.wanted("rgb.k0"),
    )
    topics = [bytes(m[0]).decode() for m in messages]
    frames, depths = topics.count("frame.k0"), topics.count("depth.k0")
    assert frames >= 29
    # 10 of every 30 frames (+1: the first one passes at once), counted, not timed.
    assert frames // 3 <= depths <= frames // 3 + 1, (frames, depths)
    assert topics.count("rgb.k0") == 0  # rgb_rate_hz = 0: never
    assert service.stats.images.depth == depths
    # Each depth message precedes its frame and joins it.
    joiner = FrameJoiner()
    joined = [f for m in messages if (f := joiner.push(decode(m))) is not None]
    assert sum(f.depth_mm is not None for f in joined) == depths
    assert joiner.unmatched == 0


def test_replaying_a_new_recording_recomputes_the_recorded_features(
    take: Path, transport: Transport, tmp_path: Path
) -> None:
    """A 1.3 recording (compact frames + depth./rgb. written as the capture sent them)
    replays into DriverFrames with their images, and the replaying capture computes the
    same features as the live one did."""
    from kinectd.recording.mcap_file import RecordingWriter

    _, live = _run_capture(
        take,
        transport,
        tmp_path,
        ["frame.", "depth.", "rgb."],
        wait_for=lambda s: s.wanted("depth.k0") and s.wanted("rgb.k0"),
    )
    new = tmp_path / "new.mcap"
    with RecordingWriter(new) as writer:
        for i, parts in enumerate(live):
            writer.write(parts, 10**9 + i * 1000)
    recorded = [decode_frame(m) for m in live if m[0].startswith(b"frame.")]
    _, replayed_parts = _run_capture(new, transport, tmp_path, ["frame."])
    replayed = [decode_frame(m) for m in replayed_parts]
    assert len(replayed) == len(recorded) >= 29
    for a, b in zip(recorded, replayed, strict=True):
        assert a.features is not None
        assert b.features is not None
        np.testing.assert_array_equal(a.features.normals_sensor, b.features.normals_sensor)
        np.testing.assert_array_equal(a.features.surface_depth_m, b.features.surface_depth_m)
        np.testing.assert_array_equal(a.features.body_box_px, b.features.body_box_px)
        np.testing.assert_array_equal(a.joints_m, b.joints_m)
    # ... and the old-format take itself replays with its images.
    first = next(iter(ReplayDriver(take, "k0", pacing=Pacing.FAST)._messages()))[1]
    assert first.depth_mm is not None
    assert first.rgb is not None


def test_replaying_a_compact_recording_passes_its_recorded_features_on(
    take: Path, transport: Transport, tmp_path: Path
) -> None:
    """A recording made without --frames holds the features but not the images: the
    replaying capture sends the recorded features with the recorded skeleton, so the fusion
    of a replay is that of the live session."""
    from kinectd.recording.mcap_file import RecordingWriter

    _, live = _run_capture(take, transport, tmp_path, ["frame."])
    compact = tmp_path / "compact.mcap"
    with RecordingWriter(compact) as writer:
        for i, parts in enumerate(live):
            writer.write(parts, 10**9 + i * 1000)
    recorded = [decode_frame(m) for m in live]
    first = next(iter(ReplayDriver(compact, "k0", pacing=Pacing.FAST)._messages()))[1]
    assert first.depth_mm is None  # nothing to recompute the features from
    _, replayed_parts = _run_capture(compact, transport, tmp_path, ["frame."])
    replayed = [decode_frame(m) for m in replayed_parts]
    assert len(replayed) == len(recorded) >= 29
    for a, b in zip(recorded, replayed, strict=True):
        assert a.features is not None
        assert b.features is not None
        np.testing.assert_array_equal(a.features.normals_sensor, b.features.normals_sensor)
        np.testing.assert_array_equal(a.features.surface_depth_m, b.features.surface_depth_m)
        assert a.features.face == b.features.face
        np.testing.assert_array_equal(a.joints_m, b.joints_m)


def test_sensor_config_takes_image_rates() -> None:
    cfg = SensorConfig("k0", SensorDriver.SIM, position_m=(0, 1, 2), target_m=(0, 1, 0))
    assert cfg.depth_rate_hz is None
    assert cfg.rgb_rate_hz is None
    with pytest.raises(ParamError, match="depth_rate_hz"):
        dataclasses.replace(cfg, depth_rate_hz=-1.0)


# ------------------------------------------------------------------ the fusion worker


def _merged() -> FusionParams:
    params = geometric_params()
    return dataclasses.replace(
        params, normals=dataclasses.replace(params.normals, cloud=NormalCloud.MERGED)
    )


def _fusion(
    transport: Transport, tmp_path: Path, name: str, params: FusionParams
) -> tuple[FusionService, XPublisher, Subscriber, ManualClock]:
    clock = ManualClock(start_ns=10**12)
    frames = f"ipc://{tmp_path}/{name}-frames"
    pub = transport.xpublisher(frames, hwm=DEFAULT_HWM)
    inbox = transport.subscriber([frames], topics=inbox_topics(params))
    outbox = transport.xpublisher(f"ipc://{tmp_path}/{name}-skeletons", hwm=1000)
    service = FusionService(
        Fuser(params), FusionServiceParams(matcher=rig_matcher()), inbox, outbox, clock
    )
    skeletons = Subscriber(f"ipc://{tmp_path}/{name}-skeletons", transport=transport)
    wait_subscribed(pub, inbox_topics(params))
    _await_subscribers(service, 1)
    return service, pub, skeletons, clock


def _feed(
    service: FusionService,
    pub: XPublisher,
    clock: ManualClock,
    sets: list[list[list[list[bytes]]]],
) -> None:
    """Send each set's messages (per frame: its messages in order), fusing it before the
    next; stamps are those of the frames (set k at 10**12 + k * 100 ms)."""
    for k, messages in enumerate(sets):
        before = service.sets_fused
        for frame_messages in messages:
            for parts in frame_messages:
                pub.send(parts)
        clock.advance((10**12 + k * 100_000_000 + 5_000_000 - clock.monotonic_ns()) / 1e9)
        wait_until(partial(_fused_past, service, before), f"set {k} fused", poll_s=0.0)


def _fused_past(service: FusionService, before: int) -> bool:
    service.step()
    return service.sets_fused > before


def _stamped(frame: FrameMessage, k: int, i: int) -> FrameMessage:
    return dataclasses.replace(frame, host_ts_ns=10**12 + k * 100_000_000 + i * 1_000_000, seq=k)


def _positions(skeletons: Subscriber, count: int) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    while len(out) < count and (m := skeletons.receive(timeout_s=DEADLINE_S)) is not None:
        out.append(m.skeleton.positions_m)
    return out


@pytest.fixture(scope="module")
def sets(tmp_path_factory: pytest.TempPathFactory) -> list[list[FrameMessage]]:
    return simulated_sets(tmp_path_factory.mktemp("sets"))[:6]


def test_merged_fusion_of_compact_frames_and_depth_equals_that_of_full_frames(
    sets: list[list[FrameMessage]], transport: Transport, tmp_path: Path
) -> None:
    """The worker with merged normals subscribes to depth.* and joins it: compact frames
    (no features) + depth messages fuse to exactly the skeletons of old full frames."""
    assert inbox_topics(_merged()) == ["depth.", "frame."]
    full_service, full_pub, full_sub, full_clock = _fusion(transport, tmp_path, "full", _merged())
    full = [
        [[encode_frame(_stamped(f, k, i))] for i, f in enumerate(s)] for k, s in enumerate(sets)
    ]
    _feed(full_service, full_pub, full_clock, full)
    split_service, split_pub, split_sub, split_clock = _fusion(
        transport, tmp_path, "split", _merged()
    )
    split = []
    for k, s in enumerate(sets):
        row = []
        for i, f in enumerate(s):
            frame = _stamped(f, k, i)
            assert frame.depth_mm is not None
            depth = DepthMessage(f.sensor, k, frame.host_ts_ns, frame.depth_mm, frame.player_index)
            row.append([encode_depth(depth), encode_frame(frame.without_images())])
        split.append(row)
    _feed(split_service, split_pub, split_clock, split)
    a, b = _positions(full_sub, len(sets)), _positions(split_sub, len(sets))
    assert len(a) == len(b) == len(sets)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert split_service.bad_messages == {}


def test_frames_of_an_old_capture_without_features_or_images_still_fuse(
    sets: list[list[FrameMessage]], transport: Transport, tmp_path: Path
) -> None:
    params = geometric_params()
    assert inbox_topics(
        dataclasses.replace(
            params, normals=dataclasses.replace(params.normals, cloud=NormalCloud.OWN)
        )
    ) == ["frame."]
    service, pub, subscriber, clock = _fusion(transport, tmp_path, "old", params)
    bare = [
        [[encode_frame(_stamped(f, k, i).without_images())] for i, f in enumerate(s)]
        for k, s in enumerate(sets)
    ]
    _feed(service, pub, clock, bare)
    positions = _positions(subscriber, len(sets))
    assert len(positions) == len(sets)
    assert all(np.isfinite(p).all() for p in positions)
    assert service.bad_messages == {}


def test_bad_depth_and_rgb_messages_are_dropped_and_counted_by_the_fusion(
    sets: list[list[FrameMessage]], transport: Transport, tmp_path: Path
) -> None:
    service, pub, subscriber, clock = _fusion(transport, tmp_path, "bad", _merged())
    header = {"sensor": "k0", "seq": 0, "host_ts_ns": 0}
    bad = [
        encode("depth.k0", header, {"depth_mm": np.zeros((4, 4), np.float32)}),  # dtype
        encode("depth.k0", {**header, "sensor": "k1"}, {"depth_mm": np.zeros((4, 4), np.uint16)}),
        [b"depth.k0", b"\xc1 not msgpack"],
        # Well formed, but not the size of its frame's depth camera: dropped at the join.
        encode_depth(DepthMessage("k0", 0, 0, np.zeros((240, 320), np.uint16))),
    ]
    first = [[encode_frame(_stamped(f, 0, i).without_images())] for i, f in enumerate(sets[0])]
    first[0] = [*bad, *first[0]]
    _feed(service, pub, clock, [first])
    assert sum(service.bad_messages.values()) == len(bad), service.bad_messages
    assert service.sets_fused == 1  # ... and the set was fused all the same
    assert len(_positions(subscriber, 1)) == 1
