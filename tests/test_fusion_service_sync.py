"""The fusion worker's trust in time stamps and its overload behaviour, at the real seam: a
FusionService on real ZeroMQ sockets (ipc under tmp) fed by a test publisher, on a
ManualClock so that deadlines are deterministic. Handshakes count the frames the worker has
taken in; nothing here depends on wall time."""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from fusion_rig import geometric_params, rig_matcher
from kinectd.client import Subscriber
from kinectd.clock import ManualClock
from kinectd.fusion.fuser import Fuser
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import FrameMessage, encode_frame
from kinectd.services.buslog import BusLogHandler
from kinectd.services.fusion import FusionService, FusionServiceParams
from kinectd.sync.matcher import MatcherParams
from kinectd.transport import Publisher, Transport
from test_fusion_service import SENSORS, frame_sets  # noqa: F401 (the fixture)

PERIOD_NS = 33_333_333
T0_NS = 10**12
S = 10**9


@dataclasses.dataclass
class Rig:
    service: FusionService
    clock: ManualClock
    frames_out: Publisher
    skeletons: Subscriber
    sent: int = 0  # valid frames sent, for the handshake

    def frames_in(self) -> int:
        return sum(s["frames"] for s in self.service.status()["sensors"].values())

    def serve_until(self, done: Callable[[], bool], timeout_s: float = 10.0) -> None:
        end = time.monotonic() + timeout_s
        while not done() and time.monotonic() < end:
            self.service.step()
        assert done(), "the worker did not get there"

    def send(self, frame: FrameMessage) -> None:
        self.frames_out.send(encode_frame(frame))
        self.sent += 1

    def send_set(
        self, frames: list[FrameMessage], k: int, *, lag_ns: int = 5_000_000, **shift_ns: int
    ) -> None:
        """Set k, stamped 1 ms apart around k periods (sensor s moved by ``shift_ns[s]``);
        the clock then reads ``lag_ns`` after the set's first stamp, and the worker takes
        the frames in."""
        base_ns = T0_NS + k * PERIOD_NS
        for i, f in enumerate(frames):
            stamp_ns = base_ns + i * 1_000_000 + shift_ns.get(f.sensor, 0)
            self.send(dataclasses.replace(f, host_ts_ns=stamp_ns, seq=k))
        target_ns = base_ns + lag_ns
        self.clock.advance(max(target_ns - self.clock.monotonic_ns(), 0) / 1e9)
        self.serve_until(lambda: self.frames_in() == self.sent)

    def finish(self) -> None:
        """Let every pending set's deadline pass."""
        self.clock.advance(1.0)
        self.service.step()


@pytest.fixture
def rig(transport: Transport, tmp_path: Path) -> Rig:
    return _rig(transport, tmp_path, rig_matcher())


def _rig(transport: Transport, tmp_path: Path, matcher: MatcherParams) -> Rig:
    clock = ManualClock(start_ns=T0_NS)
    frames_out = transport.publisher(f"ipc://{tmp_path}/frames")
    inbox = transport.subscriber([f"ipc://{tmp_path}/frames"], topics=["frame."])
    outbox = transport.xpublisher(f"ipc://{tmp_path}/skeletons", hwm=1000)
    service = FusionService(
        Fuser(geometric_params()), FusionServiceParams(matcher=matcher), inbox, outbox, clock
    )
    skeletons = Subscriber(f"ipc://{tmp_path}/skeletons", transport=transport)
    rig = Rig(service, clock, frames_out, skeletons)
    # The subscriptions reach the publishers (ZeroMQ's slow joiner): a probe frame of a
    # sensor that is not configured comes back counted.
    probe = dataclasses.replace(_any_frame(), sensor="probe")

    def probed() -> bool:
        frames_out.send(encode_frame(probe))
        service.step()
        return service.bad_messages["unknown sensor"] > 0 and service.subscriptions > 0

    rig.serve_until(probed)
    return rig


_FRAME: list[FrameMessage] = []


def _any_frame() -> FrameMessage:
    return _FRAME[0]


@pytest.fixture(autouse=True)
def _remember_a_frame(frame_sets: list[list[FrameMessage]]) -> None:  # noqa: F811
    _FRAME[:] = [frame_sets[0][0]]


def _sync(rig: Rig) -> dict[str, object]:
    sync: dict[str, object] = rig.service.status()["sync"]
    return sync


# --------------------------------------------------------------------------------------
# Bounded trust in time stamps


@pytest.mark.parametrize("ahead_s", [15, 3600])
def test_a_frame_stamped_in_the_future_costs_at_most_one_set(
    rig: Rig,
    frame_sets: list[list[FrameMessage]],  # noqa: F811
    ahead_s: int,
) -> None:
    n = 40
    for k in range(n):
        frames = frame_sets[k % len(frame_sets)]
        if k == 10:  # a valid frame of k0 stamped far ahead, just before k0's real one
            wild = dataclasses.replace(
                frames[0], host_ts_ns=T0_NS + k * PERIOD_NS + ahead_s * S, seq=9999
            )
            rig.send(wild)
        rig.send_set(frames, k)
    rig.finish()
    status = rig.service.status()
    assert status["sync"]["dropped_future"] == 1
    assert rig.service.sets_fused == n  # every slot gave a set...
    assert status["complete_sets"] >= n - 1  # ... and at most one lost its k0 frame
    assert status["sync"]["dropped_backwards"] == 0


@pytest.mark.parametrize("step_s", [5.0, -3.0, 3600.0])
def test_a_clock_step_on_a_capture_host_is_reanchored_counted_and_logged(
    transport: Transport,
    rig: Rig,
    frame_sets: list[list[FrameMessage]],  # noqa: F811
    tmp_path: Path,
    step_s: float,
) -> None:
    handler = BusLogHandler(rig.service._outbox, "fusion", rig.clock)
    logging.getLogger().addHandler(handler)
    logs = transport.subscriber([f"ipc://{tmp_path}/skeletons"], topics=["log.fusion"])
    try:
        rig.serve_until(lambda: rig.service.subscriptions >= 2)
        n, step_at = 60, 20
        for k in range(n):
            shift = {"k1": round(step_s * S)} if k >= step_at else {}
            rig.send_set(frame_sets[k % len(frame_sets)], k, **shift)
        rig.finish()
        status = rig.service.status()
        assert status["sync"]["reanchored"] == 1
        assert rig.service.sets_fused == n  # the others never stalled
        # k1 is back within the re-anchoring run (8 frames, 0.27 s) plus one set.
        incomplete = n - status["complete_sets"]
        assert 1 <= incomplete <= MatcherParams(sensors=SENSORS).reanchor_frames + 1
        messages: list[str] = []
        rig.serve_until(lambda: _collect(logs, messages) and any("re-anch" in m for m in messages))
        (line,) = [m for m in messages if "re-anchored" in m]
        assert line.startswith("k1: its clock stepped")
        assert f"by {-step_s:+.3f} s" in line
    finally:
        logging.getLogger().removeHandler(handler)


def _collect(logs: object, into: list[str]) -> bool:
    while (parts := logs.recv(timeout_s=0.0)) is not None:  # type: ignore[attr-defined]
        into.append(decode(parts).header["message"])
    return True


# --------------------------------------------------------------------------------------
# Graceful overload


def test_frames_arriving_late_still_give_sets_and_full_sets_return_after(
    rig: Rig,
    frame_sets: list[list[FrameMessage]],  # noqa: F811
) -> None:
    def run(ks: range, lag_ns: Callable[[int], int]) -> tuple[int, int]:
        fused, complete = rig.service.sets_fused, rig.service.status()["complete_sets"]
        for k in ks:
            rig.send_set(frame_sets[k % len(frame_sets)], k, lag_ns=lag_ns(k))
        return (
            rig.service.sets_fused - fused,
            rig.service.status()["complete_sets"] - complete,
        )

    normal = run(range(0, 20), lambda k: 5_000_000)
    # The worker stalls 2.5 s, then gets every frame 2.5 s after its stamp (its host busy).
    loaded = run(range(20, 80), lambda k: 2_500_000_000)
    lags = _sync(rig)["arrival_lag_ms"]
    assert isinstance(lags, dict)
    assert all(2400 < lag < 2600 for lag in lags.values())
    # The load goes: the backlog drains (the clock moves 5 ms a set) until frames are on time.
    start_ns = rig.clock.monotonic_ns()
    draining = run(
        range(80, 170),
        lambda k: max(start_ns + (k - 79) * 5_000_000 - T0_NS - k * PERIOD_NS, 5_000_000),
    )
    after = run(range(170, 200), lambda k: 5_000_000)
    rig.finish()
    assert normal == (20, 20)
    # Output never stopped: while frames came 2.5 s late, nearly every slot gave a set.
    assert loaded[0] >= 55, loaded
    assert draining[0] + rig.service.sets_skipped >= 85, draining
    assert after == (30, 30)  # full sets again once the frames are on time
    assert _sync(rig)["reanchored"] == 0  # a delay is not a clock step


def test_a_backlog_of_ready_sets_is_skipped_to_the_newest(
    transport: Transport,
    frame_sets: list[list[FrameMessage]],  # noqa: F811
    tmp_path: Path,
) -> None:
    # k3 goes quiet but counts as live for 10 s, so sets wait for it until their deadlines.
    params = dataclasses.replace(
        rig_matcher(),
        absent_after_ns=10 * S,
        relearn_phase_after_ns=10 * S,
        max_ahead_ns=2 * S,
    )
    rig = _rig(transport, tmp_path, params)
    for k in range(5):
        rig.send_set(frame_sets[k], k)
    rig.serve_until(lambda: rig.service.sets_fused == 5)
    for k in range(5, 25):  # the clock stands still: no deadline passes while they come in
        for i, f in enumerate(frame_sets[k % len(frame_sets)][:3]):
            rig.send(dataclasses.replace(f, host_ts_ns=T0_NS + k * PERIOD_NS + i * 1_000_000))
    rig.serve_until(lambda: rig.frames_in() == rig.sent)
    assert rig.service.sets_fused == 5
    rig.clock.advance(1.0)  # the worker was away: every deadline has passed
    rig.service.step()
    # Sets 5..24 ready at once: only those within max_backlog_s (0.1 s, three periods) of
    # the newest are fused.
    assert rig.service.sets_fused == 5 + 4
    assert rig.service.sets_skipped == 16
    assert _sync(rig)["sets_skipped"] == 16
