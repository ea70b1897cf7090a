"""The capture process of one sensor: driver -> stamped ``frame.<sensor>`` messages on the bus.

It reads the driver, checks each frame (a wrong size or dtype is dropped and counted), stamps
it with the host's monotonic and wall clocks, attaches the calibration from the config and
publishes it. When the sensor goes away (``DriverError``) it reports it, closes the driver and
opens it again after a backoff that doubles up to a ceiling; it never busy-loops (every read
has a timeout). Status (fps, frames, drops, errors, the device-to-host clock offset) goes out
as ``status.capture.<sensor>`` every ``status_period_s``, each time after a
``calibration.<sensor>`` message (also sent whenever a driver opens).

The skeleton a frame carries comes from the sensor's ``skeleton`` setting: the driver's own,
none, or an RGB-D tracker (``kinectd.tracking``, BlazePose) run here, in this loop, on every
``skeleton_every``-th frame after registration; the frames between carry none
(``skeleton_valid`` False), so no skeleton is ever older than its frame's stamps. The
tracker's cost (median and p90 over the last ``tracker_window`` runs) goes into the status.

Protocol 1.3, features at the edge: ``frame.<sensor>`` is compact (skeleton, calibration and
the :class:`~kinectd.fusion.types.FrameFeatures` the capture computes from its own depth and
RGB: normals, surface depths, body box, face search). The images go out on
``depth.<sensor>`` / ``rgb.<sensor>`` (kinectd.protocol.images), before their frame, at
most at the sensor's ``depth_rate_hz`` / ``rgb_rate_hz``, and only while some subscriber's
subscription covers the topic (the socket is an XPUB that reports them): a capture that only
the fusion worker listens to encodes and sends no image at all.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from kinectd.clock import Clock
from kinectd.config import SkeletonSource
from kinectd.drivers.base import Driver, DriverError, DriverFrame
from kinectd.fusion.edge import EdgeFeatures, EdgeParams
from kinectd.fusion.params import FusionParams
from kinectd.fusion.types import FrameFeatures, SensorCalibration
from kinectd.geometry.camera import transform_points
from kinectd.geometry.registration import DepthRegistration
from kinectd.protocol.codec import encode
from kinectd.protocol.images import (
    DepthMessage,
    RgbMessage,
    depth_topic,
    encode_depth,
    encode_rgb,
    rgb_topic,
)
from kinectd.protocol.messages import (
    SKELETON_BLAZEPOSE,
    SKELETON_DRIVER,
    SKELETON_NONE,
    CalibrationMessage,
    CaptureStages,
    FrameMessage,
    TrackedBody,
    encode_calibration,
    encode_frame,
)
from kinectd.skeleton.topology import KINECT_V1
from kinectd.sync.offsets import ClockOffsetEstimator
from kinectd.systemd import Notifier
from kinectd.tracking.tracker import RgbdSkeleton
from kinectd.transport import Publisher, Transport, XPublisher
from kinectd.validation import ParamError

log = logging.getLogger(__name__)

# The capture PUB socket's high-water mark, in messages per subscriber. A subscriber that
# stalls pins this many messages in the capture process and then loses frames. A capture
# sends up to three messages a frame (depth.<sensor> ~0.9 MB with the player index,
# rgb.<sensor> ~0.9 MB, the compact frame.<sensor> ~10 KB) to a subscriber of all three
# (kinectd record --frames): 12 messages are four frames, ~7 MB here (~150 MB at ZeroMQ's
# usual 100). The fusion worker wants only the newest frames, and a subscriber that keeps
# reading buffers on its own side (its RCVHWM), so a short queue here loses nothing it would
# keep. ZMQ_CONFLATE (keep only the newest message) would be ideal but does not work with
# multipart messages, which every kinectd message is.
CAPTURE_HWM = 12


def capture_publisher(transport: Transport, endpoint: str) -> XPublisher:
    """The capture process's XPUB socket on ``endpoint`` (high-water mark CAPTURE_HWM): it
    reports subscriptions, so that images go out only while someone wants them."""
    return transport.xpublisher(endpoint, hwm=CAPTURE_HWM)


def edge_features(fusion: FusionParams) -> EdgeFeatures:
    """The capture's feature extraction for the fusion's parameters, with the face detector
    the fusion worker would build (kinectd.services.face_detectors; None: facing is
    geometric). Raises TrackerUnavailableError as build_face_detector does."""
    from kinectd.services.face_detectors import build_face_detector  # noqa: PLC0415 (cv2)

    return EdgeFeatures(EdgeParams.from_fusion(fusion), build_face_detector(fusion.facing))


class SubscriptionDemand:
    """Which topics some subscriber wants, from an XPUB socket's (un)subscription events
    (a prefix counted once per subscription; "" covers every topic)."""

    def __init__(self) -> None:
        self._counts: dict[bytes, int] = {}

    def update(self, events: list[tuple[bool, bytes]]) -> None:
        for subscribed, prefix in events:
            count = self._counts.get(prefix, 0) + (1 if subscribed else -1)
            if count > 0:
                self._counts[prefix] = count
            else:
                self._counts.pop(prefix, None)

    def wants(self, topic: str) -> bool:
        encoded = topic.encode("ascii")
        return any(encoded.startswith(prefix) for prefix in self._counts)


class RateGate:
    """Lets through at most ``rate_hz`` of a stream's stamps (None: all of them, 0: none).

    A stamp passes when it is at most half a period early for the next due time, so a
    stream at the gate's own rate passes whole despite jitter and a faster one is thinned
    evenly; after a gap the schedule restarts at the next stamp.
    """

    def __init__(self, rate_hz: float | None) -> None:
        if rate_hz is not None and not rate_hz >= 0:
            raise ParamError("image rate", "a number of Hz >= 0 (0: never)", rate_hz)
        self._period_ns = None if rate_hz is None or rate_hz == 0 else round(1e9 / rate_hz)
        self._off = rate_hz == 0
        self._due_ns: int | None = None

    def admit(self, stamp_ns: int) -> bool:
        if self._off:
            return False
        period = self._period_ns
        if period is None:
            return True
        if self._due_ns is not None and stamp_ns + period // 2 < self._due_ns:
            return False
        self._due_ns = (
            stamp_ns + period if self._due_ns is None else max(self._due_ns + period, stamp_ns)
        )
        return True


@dataclass(frozen=True)
class CaptureParams:
    read_timeout_s: float = 0.1
    backoff_initial_s: float = 0.5
    backoff_max_s: float = 10.0
    status_period_s: float = 1.0
    # Feed systemd's watchdog this often, and only while frames flow (None: no watchdog).
    watchdog_interval_s: float | None = None
    # What the calibration.<sensor> messages say about the sensor (from its config).
    driver_name: str = ""
    registration_name: str = "none"
    serial: str = ""
    # Where the frames' skeletons come from (the sensor's skeleton and skeleton_every).
    skeleton: SkeletonSource = SkeletonSource.DRIVER
    skeleton_every: int = 1
    # The status's tracker cost is over this many of the latest tracker runs.
    tracker_window: int = 300
    # The most depth./rgb. images a second (None: every frame's, 0: none), sent only while
    # a subscriber wants them (the sensor's depth_rate_hz / rgb_rate_hz).
    depth_rate_hz: float | None = None
    rgb_rate_hz: float | None = None

    def __post_init__(self) -> None:
        if self.skeleton_every < 1 or self.tracker_window < 1:
            raise ParamError(
                "skeleton_every and tracker_window",
                "integers >= 1",
                (self.skeleton_every, self.tracker_window),
            )


class RgbdTracker(Protocol):
    """A skeleton from one frame's RGB and depth (kinectd.tracking.tracker.SkeletonFromRgbd),
    built for the frames as they are published (registered ones: the RGB grid)."""

    def process(
        self,
        rgb: npt.NDArray[np.uint8],
        depth_mm: npt.NDArray[np.uint16],
        player_index: npt.NDArray[np.uint8] | None = None,
    ) -> RgbdSkeleton: ...


@dataclass
class TrackerStats:
    """The tracker's work since start, and the cost (s) of its latest runs."""

    frames: int = 0  # frames the tracker ran on
    no_person: int = 0  # ... where it found nobody
    no_skeleton: int = 0  # ... where it found someone but lifted no trunk joint
    no_images: int = 0  # frames due for tracking that lacked RGB or depth
    cost_s: deque[float] = field(default_factory=deque)

    def add(self, skeleton: RgbdSkeleton, window: int) -> None:
        self.frames += 1
        if skeleton.landmarks is None:
            self.no_person += 1
        elif not skeleton.skeleton_valid:
            self.no_skeleton += 1
        self.cost_s.append(skeleton.landmarks_s + skeleton.lifting_s)
        while len(self.cost_s) > window:
            self.cost_s.popleft()

    def cost_ms(self) -> dict[str, float | None]:
        """Median and p90 of the window, in ms (None before the first run)."""
        if not self.cost_s:
            return {"p50": None, "p90": None}
        p50, p90 = np.percentile(np.asarray(self.cost_s), [50.0, 90.0]) * 1e3
        return {"p50": round(float(p50), 2), "p90": round(float(p90), 2)}

    def header(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "no_person": self.no_person,
            "no_skeleton": self.no_skeleton,
            "no_images": self.no_images,
            "cost_ms": self.cost_ms(),
            "window": len(self.cost_s),
        }


@dataclass
class ImageStats:
    """Images published on depth./rgb. since start (frames whose images nobody wanted or
    the rate held back are not counted)."""

    depth: int = 0
    rgb: int = 0


@dataclass
class CaptureStats:
    images: ImageStats = field(default_factory=ImageStats)
    features: int = 0  # frames published with a feature block
    frames: int = 0
    corrupted: int = 0
    driver_errors: int = 0
    reconnects: int = 0
    last_error: str = ""
    clock_offset_ns: int | None = None
    fps: float = 0.0
    tracker: TrackerStats = field(default_factory=TrackerStats)


@dataclass(frozen=True)
class FrameSkeleton:
    """What a published frame carries as its skeleton: joints (J, 3) float32, states (J,),
    the body's id and the further bodies of the capture (protocol 1.4)."""

    joints_m: npt.NDArray[np.float32]
    states: npt.NDArray[np.uint8]
    valid: bool
    source: str
    body_id: int = 0
    other_bodies: tuple[TrackedBody, ...] = ()


def no_skeleton(source: str = SKELETON_NONE) -> FrameSkeleton:
    j = KINECT_V1.num_joints
    return FrameSkeleton(
        np.full((j, 3), np.nan, dtype=np.float32), np.zeros(j, dtype=np.uint8), False, source
    )


def driver_skeleton(frame: DriverFrame) -> FrameSkeleton:
    """The driver's own skeleton (none at all from a driver without one: freenect)."""
    if frame.joints_m is None:
        return no_skeleton(SKELETON_DRIVER)
    j = KINECT_V1.num_joints
    states = frame.states if frame.states is not None else np.zeros(j, dtype=np.uint8)
    return FrameSkeleton(
        frame.joints_m,
        states,
        frame.skeleton_valid,
        SKELETON_DRIVER,
        frame.body_id,
        frame.other_bodies,
    )


def tracked_skeleton(skeleton: RgbdSkeleton) -> FrameSkeleton:
    return FrameSkeleton(
        skeleton.joints_m.astype(np.float32),
        skeleton.states.astype(np.uint8),
        skeleton.skeleton_valid,
        SKELETON_BLAZEPOSE,
        skeleton.body_id,
        skeleton.other_bodies,
    )


def check_frame(frame: DriverFrame, calibration: SensorCalibration) -> str | None:
    """None if the frame is well formed for this sensor, else what is wrong."""
    depth_shape = (calibration.depth.height_px, calibration.depth.width_px)
    if frame.depth_mm is not None and (
        frame.depth_mm.shape != depth_shape or frame.depth_mm.dtype != np.uint16
    ):
        return f"depth {frame.depth_mm.dtype} {frame.depth_mm.shape}, expected uint16 {depth_shape}"
    rgb_shape = (calibration.rgb.height_px, calibration.rgb.width_px, 3)
    if frame.rgb is not None and (frame.rgb.shape != rgb_shape or frame.rgb.dtype != np.uint8):
        return f"rgb {frame.rgb.dtype} {frame.rgb.shape}, expected uint8 {rgb_shape}"
    j = KINECT_V1.num_joints
    if frame.joints_m is not None and frame.joints_m.shape != (j, 3):
        return f"joints {frame.joints_m.shape}, expected ({j}, 3)"
    if frame.states is not None and frame.states.shape != (j,):
        return f"states {frame.states.shape}, expected ({j},)"
    return None


def register_frame(
    frame: DriverFrame, registration: DepthRegistration, calibration: SensorCalibration
) -> DriverFrame:
    """The frame moved into the RGB camera's frame: depth (and the player mask) re-sampled on
    the RGB grid, joints transformed by ``rgb_from_depth``."""
    depth, players = frame.depth_mm, frame.player_index
    if depth is not None and players is not None:
        depth, players = registration.apply_with_labels(depth, players)
    elif depth is not None:
        depth = registration.apply(depth)
    joints = frame.joints_m
    if joints is not None:
        joints = transform_points(calibration.rgb_from_depth, joints).astype(np.float32)
    others = tuple(
        dataclasses.replace(
            b, joints_m=transform_points(calibration.rgb_from_depth, b.joints_m).astype(np.float32)
        )
        for b in frame.other_bodies
    )
    return dataclasses.replace(
        frame, depth_mm=depth, player_index=players, joints_m=joints, other_bodies=others
    )


class CaptureService:
    """Runs one sensor until ``should_stop()`` or the driver's stream ends."""

    def __init__(
        self,
        sensor: str,
        calibration: SensorCalibration,
        open_driver: Callable[[], Driver],
        publisher: Publisher,
        clock: Clock,
        params: CaptureParams = CaptureParams(),
        notifier: Notifier | None = None,
        registration: DepthRegistration | None = None,
        tracker: RgbdTracker | None = None,
        features: EdgeFeatures | None = None,
    ) -> None:
        """``tracker``: required with ``params.skeleton`` BLAZEPOSE (and only then), built
        for :attr:`published_calibration`. ``features``: computes each frame's feature block
        (None: frames go out without one). A ``publisher`` that is an XPublisher sends
        images only while subscribed; a plain one sends them at their rates regardless."""
        if (tracker is not None) != (params.skeleton is SkeletonSource.BLAZEPOSE):
            raise ValueError(
                f"{sensor}: a tracker goes with skeleton = 'blazepose' and only with it "
                f"(skeleton is {params.skeleton.value!r}, tracker {tracker!r})"
            )
        self.sensor = sensor
        self.calibration = calibration  # of the driver's frames
        self._registration = registration
        # Registered frames live in the RGB camera's frame and carry its calibration.
        self.published_calibration = (
            calibration if registration is None else calibration.registered()
        )
        self._open_driver = open_driver
        self._publisher = publisher
        self._clock = clock
        self._params = params
        self._offsets = ClockOffsetEstimator()
        self._seq = 0
        self._next_status_ns = 0
        self._recent_ns: deque[int] = deque()  # host stamps of the last second's frames
        self._notifier = notifier or Notifier(None)
        self._ready = False
        self._skeleton_source: bool | None = None  # unknown until a driver opened
        self._next_watchdog_ns = 0
        self._tracker = tracker
        self._features = features
        self._xpub = publisher if isinstance(publisher, XPublisher) else None
        self._demand = SubscriptionDemand()
        self._depth_gate = RateGate(params.depth_rate_hz)
        self._rgb_gate = RateGate(params.rgb_rate_hz)
        self.stats = CaptureStats()

    def run(self, should_stop: Callable[[], bool]) -> None:
        backoff_s = self._params.backoff_initial_s
        while not should_stop():
            driver = self._connect()
            if driver is None:
                self._wait(backoff_s, should_stop)
                backoff_s = min(2 * backoff_s, self._params.backoff_max_s)
                continue
            backoff_s = self._params.backoff_initial_s
            try:
                if self._pump(driver, should_stop):
                    return  # the stream ended (a recording played once)
            except DriverError as exc:
                self._failed(exc)
            finally:
                driver.close()
            self.stats.reconnects += 1

    def _wait(self, duration_s: float, should_stop: Callable[[], bool]) -> None:
        """Sleep ``duration_s`` in slices of the read timeout, so a stop request during a
        long backoff is honoured as fast as one during streaming."""
        end_ns = self._clock.monotonic_ns() + round(duration_s * 1e9)
        while not should_stop():
            left_s = (end_ns - self._clock.monotonic_ns()) / 1e9
            if left_s <= 0:
                return
            self._clock.sleep(min(left_s, self._params.read_timeout_s))

    def _connect(self) -> Driver | None:
        try:
            driver = self._open_driver()
        except DriverError as exc:
            self._failed(exc)
            return None
        self._skeleton_source = self._has_skeletons(driver)
        self._publish_calibration()
        return driver

    def _has_skeletons(self, driver: Driver) -> bool:
        """Whether this driver's frames will carry skeletons; warns when they will not."""
        caps, mode = driver.capabilities, self._params.skeleton
        if mode is SkeletonSource.NONE:
            return False
        if mode is SkeletonSource.BLAZEPOSE:
            if caps.rgb and caps.depth:
                return True
            log.warning(
                "%s: this driver gives no RGB or no depth: the tracker cannot run", self.sensor
            )
            return False
        if not caps.skeleton:
            log.warning(
                "%s: this driver gives no skeleton; its depth still serves the other sensors",
                self.sensor,
            )
        return caps.skeleton

    def _failed(self, exc: DriverError) -> None:
        self.stats.driver_errors += 1
        self.stats.last_error = str(exc)
        log.error("%s: %s (retrying)", self.sensor, exc)
        self._publish_status()

    def _pump(self, driver: Driver, should_stop: Callable[[], bool]) -> bool:
        """Publish frames until stopped (False) or the stream ends (True)."""
        while not should_stop():
            frame = driver.read(self._params.read_timeout_s)
            if frame is None:
                if driver.finished:
                    return True
            else:
                self._handle(frame)
            if self._clock.monotonic_ns() >= self._next_status_ns:
                self._publish_status()
        return False

    def _handle(self, frame: DriverFrame) -> None:
        problem = check_frame(frame, self.calibration)
        if problem is not None:
            self.stats.corrupted += 1
            log.warning("%s: dropped a corrupted frame: %s", self.sensor, problem)
            return
        # Both stamps before the tracker runs: they say when the frame came, not when its
        # skeleton was done.
        host_ns = self._clock.monotonic_ns()
        wall_ns = self._clock.wall_ns()
        self.stats.clock_offset_ns = self._offsets.update(frame.device_ts_us, host_ns)
        if self._registration is not None:
            frame = register_frame(frame, self._registration, self.calibration)
        skeleton = self._skeleton(frame)
        self._publish_images(frame, host_ns)
        message = FrameMessage(
            sensor=self.sensor,
            seq=self._seq,
            frame_index=frame.frame_index,
            device_ts_us=frame.device_ts_us,
            host_ts_ns=host_ns,
            wall_ts_ns=wall_ns,
            joints_m=skeleton.joints_m,
            states=skeleton.states,
            calibration=self.published_calibration,
            skeleton_valid=skeleton.valid,
            skeleton_source=skeleton.source,
            body_id=skeleton.body_id,
            other_bodies=skeleton.other_bodies,
            features=self._frame_features(frame, skeleton, host_ns),
            # Published: the last stamp before the message is encoded and sent (after the
            # features, which keyword order computes first).
            stages=CaptureStages(host_ns, self._clock.monotonic_ns()),
        )
        self._publisher.send(encode_frame(message))
        self._seq += 1
        self.stats.frames += 1
        self._count_fps(host_ns)
        self._frame_flowed(host_ns)

    def _frame_features(
        self, frame: DriverFrame, skeleton: FrameSkeleton, host_ns: int
    ) -> FrameFeatures | None:
        if self._features is None:
            return None
        if frame.depth_mm is None and skeleton.source == SKELETON_DRIVER:
            # A compact recording replayed: its features were computed from images it does
            # not hold, for the very skeleton it replays (a tracker's new one gets none).
            self.stats.features += frame.features is not None
            return frame.features
        try:
            features = self._features.compute(
                joints_m=skeleton.joints_m,
                states=skeleton.states,
                skeleton_valid=skeleton.valid,
                calibration=self.published_calibration,
                host_ts_ns=host_ns,
                depth_mm=frame.depth_mm,
                rgb=frame.rgb,
                player_index=frame.player_index,
            )
        except ValueError as exc:  # the fusion computes what it can from a frame without
            log.warning("%s: no features for frame %d: %s", self.sensor, self._seq, exc)
            return None
        self.stats.features += features is not None
        return features

    def wanted(self, topic: str) -> bool:
        """Whether a subscriber wants ``topic`` now (always, on a plain PUB socket)."""
        if self._xpub is None:
            return True
        self._demand.update(self._xpub.subscription_events())
        return self._demand.wants(topic)

    def _publish_images(self, frame: DriverFrame, host_ns: int) -> None:
        """The frame's depth and RGB on their topics (before the frame: see the joiner),
        each if it exists, is wanted and its rate allows."""
        seq = self._seq
        # The gate last: a frame nobody wanted does not use up the rate's slot.
        if (
            frame.depth_mm is not None
            and self.wanted(depth_topic(self.sensor))
            and self._depth_gate.admit(host_ns)
        ):
            depth = DepthMessage(self.sensor, seq, host_ns, frame.depth_mm, frame.player_index)
            self._publisher.send(encode_depth(depth))
            self.stats.images.depth += 1
        if (
            frame.rgb is not None
            and self.wanted(rgb_topic(self.sensor))
            and self._rgb_gate.admit(host_ns)
        ):
            self._publisher.send(encode_rgb(RgbMessage(self.sensor, seq, host_ns, frame.rgb)))
            self.stats.images.rgb += 1

    def _skeleton(self, frame: DriverFrame) -> FrameSkeleton:
        mode = self._params.skeleton
        if mode is SkeletonSource.DRIVER:
            return driver_skeleton(frame)
        # Counted on published frames: every n-th one the tracker sees gets a skeleton.
        if self._tracker is None or self.stats.frames % self._params.skeleton_every != 0:
            return no_skeleton()
        if frame.rgb is None or frame.depth_mm is None:
            self.stats.tracker.no_images += 1
            return no_skeleton()
        tracked = self._tracker.process(frame.rgb, frame.depth_mm, frame.player_index)
        self.stats.tracker.add(tracked, self._params.tracker_window)
        return tracked_skeleton(tracked)

    def _frame_flowed(self, host_ns: int) -> None:
        """systemd: READY at the first frame; the watchdog only ever fed by frames."""
        if not self._ready:
            self._notifier.notify(ready=1, status=f"{self.sensor}: frames flowing")
            self._ready = True
        interval = self._params.watchdog_interval_s
        if interval is not None and host_ns >= self._next_watchdog_ns:
            self._notifier.notify(watchdog=1)
            self._next_watchdog_ns = host_ns + round(interval * 1e9)

    def _count_fps(self, host_ns: int) -> None:
        recent = self._recent_ns
        recent.append(host_ns)
        while host_ns - recent[0] > 1_000_000_000:
            recent.popleft()
        self.stats.fps = float(len(recent) - 1)

    def _publish_calibration(self) -> None:
        message = CalibrationMessage(
            sensor=self.sensor,
            host_ts_ns=self._clock.monotonic_ns(),
            calibration=self.published_calibration,
            registration=self._params.registration_name,
            driver=self._params.driver_name,
            serial=self._params.serial,
        )
        self._publisher.send(encode_calibration(message))

    def _publish_status(self) -> None:
        self._publish_calibration()  # repeated, so that a late subscriber gets it too
        s = self.stats
        header = {
            "kind": "status",
            "component": f"capture.{self.sensor}",
            "host_ts_ns": self._clock.monotonic_ns(),
            "fps": s.fps,
            "frames": s.frames,
            "corrupted": s.corrupted,
            "driver_errors": s.driver_errors,
            "reconnects": s.reconnects,
            "last_error": s.last_error,
            "clock_offset_ns": s.clock_offset_ns,
            "skeleton_source": self._skeleton_source,
            "skeleton": self._params.skeleton.value,
            "skeleton_every": self._params.skeleton_every,
            "tracker": s.tracker.header() if self._tracker is not None else None,
            "images": {"depth": s.images.depth, "rgb": s.images.rgb},
            "features": s.features,
        }
        self._publisher.send(encode(f"status.capture.{self.sensor}", header))
        problem = f", last error: {s.last_error}" if s.last_error else ""
        self._notifier.notify(
            status=f"{self.sensor}: {s.fps:.0f} fps, {s.frames} frames, "
            f"{s.corrupted} corrupted, {s.driver_errors} driver errors"
            f"{self._tracker_status()}{problem}"
        )
        self._next_status_ns = self._clock.monotonic_ns() + round(
            self._params.status_period_s * 1e9
        )

    def _tracker_status(self) -> str:
        """The tracker's part of the systemd STATUS line ("" without a tracker)."""
        if self._tracker is None:
            return ""
        t = self.stats.tracker
        cost = t.cost_ms()
        timing = (
            "no run yet"
            if cost["p50"] is None
            else f"{cost['p50']:.1f} ms median, {cost['p90']:.1f} ms p90"
        )
        return (
            f", tracker every {self._params.skeleton_every}: {timing}, {t.frames} tracked, "
            f"{t.no_person} without a person"
        )
