"""A fusion worker on real ZeroMQ sockets (ipc under tmp) fed by publishers the test owns,
on a ManualClock: frames go in as raw multipart messages (so that the test can craft any),
skeletons come out on ``skeleton.unified``."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

from handshake import DEADLINE_S, wait_subscribed, wait_until
from kinectd.client import Subscriber
from kinectd.clock import ManualClock
from kinectd.config import Config
from kinectd.fusion.fuser import Fuser
from kinectd.fusion.params import FacingDetector, FusionParams
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.persons.fusion import PersonsFusion
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import FrameMessage, SkeletonMessage, frame_from_envelope
from kinectd.recording.mcap_file import read_recording
from kinectd.services.fusion import FusionService, FusionServiceParams, matcher_params
from kinectd.sync.matcher import MatcherParams
from kinectd.transport import DEFAULT_HWM, Transport, XPublisher

SENSORS = ("k0", "k1", "k2", "k3")
START_NS = 10**12
# Sets are stamped this far apart, more than the matcher's wait (50 ms), so that a set
# missing a sensor is fused before the next one is sent and the clock never goes back.
SET_SPACING_NS = 100_000_000


def geometric_params() -> FusionParams:
    """The default fusion with the geometric facing test: no face detector to load."""
    return FusionParams(
        facing=dataclasses.replace(FusionParams().facing, detector=FacingDetector.GEOMETRIC)
    )


def rig_matcher() -> MatcherParams:
    """The worker's default matcher for the four test sensors at 30 fps."""
    service = Config().service
    return matcher_params(SENSORS, 30.0, service.sync_tolerance_ms, service.sync_wait_ms)


def past_the_wait_s(params: MatcherParams) -> float:
    """Clock time after a set's frames that passes its deadline for a sensor that never
    sent one: half a period (a phase never learned), the budget, and 10 ms for the frames'
    arrival lag on the rig (5 ms)."""
    return (params.frame_period_ns // 2 + params.wait_budget_ns) / 1e9 + 0.01


def simulated_sets(
    folder: Path, seconds: float = 0.5, *, with_depth: bool = True
) -> list[list[FrameMessage]]:
    """Frames of 4 simulated sensors, grouped by capture order into sets of 4 (no RGB)."""
    rec = folder / "take.mcap"
    run_simulate(
        SimulateRequest(
            "builtin:walk_circle",
            rec,
            seconds=seconds,
            sensors=4,
            seed=5,
            with_rgb=False,
            with_depth=with_depth,
        ),
        Config(),
    )
    by_sensor: dict[str, list[FrameMessage]] = {s: [] for s in SENSORS}
    for r in read_recording(rec, topics=["frame."]):
        frame = frame_from_envelope(decode(r.parts))
        by_sensor[frame.sensor].append(frame)
    count = min(len(v) for v in by_sensor.values())
    return [[by_sensor[s][i] for s in SENSORS] for i in range(count)]


@dataclasses.dataclass
class Rig:
    service: FusionService
    clock: ManualClock
    publishers: list[XPublisher]
    skeletons: Subscriber
    _taken: int = 0  # skeletons received so far

    def serve_until(self, done: Callable[[], bool], timeout_s: float = 10.0) -> None:
        end = time.monotonic() + timeout_s
        while not done() and time.monotonic() < end:
            self.service.step()

    def settle(self) -> None:
        """Wait for the subscriptions (ZeroMQ's slow joiner): the worker's to every frame
        publisher, reported by their XPUB sockets, and ours to the skeletons, counted by
        the worker (serving its loop meanwhile)."""
        for publisher in self.publishers:
            wait_subscribed(publisher, ["frame."])

        def joined() -> bool:
            self.service.step()
            return self.service.subscriptions >= 1

        wait_until(joined, "the subscription to the skeletons", poll_s=0.0)

    def stamp(self, frame: FrameMessage, k: int, i: int) -> FrameMessage:
        """``frame`` as sensor i's capture of set k on the rig's clock."""
        return dataclasses.replace(frame, host_ts_ns=set_time_ns(k) + i * 1_000_000)

    def send_set(self, parts: Sequence[list[bytes]], k: int) -> None:
        """Send the messages of set k (in order, on the first publisher) and fuse it: the
        clock moves past the matcher's wait, so a set missing a sensor is fused too."""
        before = self.service.sets_fused
        for message in parts:
            self.publishers[0].send(message)
        self.clock.advance((set_time_ns(k) + 5_000_000 - self.clock.monotonic_ns()) / 1e9)
        self.serve_until(lambda: self.service.sets_fused > before, timeout_s=1.0)
        if self.service.sets_fused == before:
            self.clock.advance(past_the_wait_s(self.service.params.matcher))  # fuse what is there
            self.serve_until(lambda: self.service.sets_fused > before)

    def received(self) -> list[SkeletonMessage]:
        """Every skeleton published since the last call (the worker counts them)."""
        out: list[SkeletonMessage] = []
        deadline = time.monotonic() + DEADLINE_S
        while self._taken + len(out) < self.service.sets_fused:
            if time.monotonic() > deadline:
                pytest.fail(f"{self.service.sets_fused - self._taken} skeletons, {len(out)} came")
            m = self.skeletons.receive(timeout_s=0.5)
            if m is not None:
                out.append(m)
        self._taken += len(out)
        return out


def set_time_ns(k: int) -> int:
    return START_NS + k * SET_SPACING_NS


def make_rig(
    transport: Transport, tmp_path: Path, publishers: int = 1, *, persons: bool = False
) -> Rig:
    """The worker subscribed to ``publishers`` endpoints (frames0, frames1, ...); with
    ``persons``, fusing every body per person (``[fusion] persons = "many"``)."""
    clock = ManualClock(start_ns=START_NS)
    endpoints = [f"ipc://{tmp_path}/frames{i}" for i in range(publishers)]
    pubs = [transport.xpublisher(e, hwm=DEFAULT_HWM) for e in endpoints]
    inbox = transport.subscriber(endpoints, topics=["frame."])
    outbox = transport.xpublisher(f"ipc://{tmp_path}/skeletons", hwm=1000)
    params = geometric_params()
    service = FusionService(
        Fuser(params),
        FusionServiceParams(matcher=rig_matcher()),
        inbox,
        outbox,
        clock,
        persons=PersonsFusion(lambda: Fuser(params)) if persons else None,
    )
    skeletons = Subscriber(f"ipc://{tmp_path}/skeletons", transport=transport)
    rig = Rig(service, clock, pubs, skeletons)
    rig.settle()
    return rig
