"""The capture process of one sensor: driver -> stamped ``frame.<sensor>`` messages on the bus.

It reads the driver, checks each frame (a wrong size or dtype is dropped and counted), stamps
it with the host's monotonic and wall clocks, attaches the calibration from the config and
publishes it. When the sensor goes away (``DriverError``) it reports it, closes the driver and
opens it again after a backoff that doubles up to a ceiling; it never busy-loops (every read
has a timeout). Status (fps, frames, drops, errors, the device-to-host clock offset) goes out
as ``status.capture.<sensor>`` every ``status_period_s``, each time after a
``calibration.<sensor>`` message (also sent whenever a driver opens).
"""

from __future__ import annotations

import dataclasses
import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kinectd.clock import Clock
from kinectd.drivers.base import Driver, DriverError, DriverFrame
from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import transform_points
from kinectd.geometry.registration import DepthRegistration
from kinectd.protocol.codec import encode
from kinectd.protocol.messages import (
    CalibrationMessage,
    FrameMessage,
    encode_calibration,
    encode_frame,
)
from kinectd.skeleton.topology import KINECT_V1
from kinectd.sync.offsets import ClockOffsetEstimator
from kinectd.systemd import Notifier
from kinectd.transport import Publisher

log = logging.getLogger(__name__)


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


@dataclass
class CaptureStats:
    frames: int = 0
    corrupted: int = 0
    driver_errors: int = 0
    reconnects: int = 0
    last_error: str = ""
    clock_offset_ns: int | None = None
    fps: float = 0.0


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
    return dataclasses.replace(frame, depth_mm=depth, player_index=players, joints_m=joints)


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
    ) -> None:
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
        self._skeleton_source = driver.capabilities.skeleton
        self._publish_calibration()
        if not driver.capabilities.skeleton:
            log.warning(
                "%s: this driver gives no skeleton; its depth still serves the other sensors",
                self.sensor,
            )
        return driver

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
        host_ns = self._clock.monotonic_ns()
        self.stats.clock_offset_ns = self._offsets.update(frame.device_ts_us, host_ns)
        if self._registration is not None:
            frame = register_frame(frame, self._registration, self.calibration)
        j = KINECT_V1.num_joints
        message = FrameMessage(
            sensor=self.sensor,
            seq=self._seq,
            frame_index=frame.frame_index,
            device_ts_us=frame.device_ts_us,
            host_ts_ns=host_ns,
            wall_ts_ns=self._clock.wall_ns(),
            joints_m=frame.joints_m
            if frame.joints_m is not None
            else np.full((j, 3), np.nan, dtype=np.float32),
            states=frame.states if frame.states is not None else np.zeros(j, dtype=np.uint8),
            calibration=self.published_calibration,
            skeleton_valid=frame.skeleton_valid and frame.joints_m is not None,
            depth_mm=frame.depth_mm,
            rgb=frame.rgb,
            player_index=frame.player_index,
        )
        self._publisher.send(encode_frame(message))
        self._seq += 1
        self.stats.frames += 1
        self._count_fps(host_ns)
        self._frame_flowed(host_ns)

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
        }
        self._publisher.send(encode(f"status.capture.{self.sensor}", header))
        problem = f", last error: {s.last_error}" if s.last_error else ""
        self._notifier.notify(
            status=f"{self.sensor}: {s.fps:.0f} fps, {s.frames} frames, "
            f"{s.corrupted} corrupted, {s.driver_errors} driver errors{problem}"
        )
        self._next_status_ns = self._clock.monotonic_ns() + round(
            self._params.status_period_s * 1e9
        )
