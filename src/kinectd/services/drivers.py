"""Which driver a configured sensor runs on (the driver registry of the capture process)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

from kinectd.config import Registration, SensorConfig, SensorDriver, SkeletonSource
from kinectd.drivers.base import Driver, DriverError, Pacing
from kinectd.drivers.freenect import FreenectDriver, fakenect_library
from kinectd.drivers.replay import ReplayDriver, ReplayTiming
from kinectd.drivers.sim import SimDriver
from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.registration import DepthRegistration
from kinectd.tracking.tracker import SkeletonFromRgbd


def driver_factory(
    sensors: Sequence[SensorConfig],
    index: int,
    *,
    recording: Path | None = None,
    fast: bool = False,
    loop: bool = True,
    fakenect: bool = False,
    epoch_ns: int | None = None,
    timing: ReplayTiming | None = None,
) -> Callable[[], Driver]:
    """A function that opens the sensor's driver (called again after each failure).

    ``epoch_ns`` (replay, sim): when the take starts on the host's monotonic clock, shared
    by every sensor's capture process so that their frames stay simultaneous; ``timing``
    (replay): the rate, and the time origin and lap length a session's files share.

    With ``fakenect`` a freenect sensor plays the dump folder the top layer named in
    ``FAKENECT_PATH`` through Debian's fakenect build of libfreenect.

    A freenect sensor without a serial opens libfreenect's device number k for the k-th such
    sensor of the config; with a serial, that device.

    Raises DriverError at once for what no retry can fix (a replay without a recording, a
    driver this build lacks).
    """
    sensor = sensors[index]
    if fakenect:
        return _fakenect_factory(sensor)
    pacing = Pacing.FAST if fast else Pacing.REALTIME
    if sensor.driver is SensorDriver.SIM:
        return lambda: SimDriver(
            sensor.name,
            sensor.calibration(),
            index=index,
            pacing=pacing,
            loop=loop,
            epoch_ns=epoch_ns,
        )
    if sensor.driver is SensorDriver.REPLAY:
        if recording is None:
            raise DriverError(f"sensor {sensor.name!r}: the replay driver needs --recording FILE")
        return lambda: ReplayDriver(
            recording,
            sensor.name,
            pacing=pacing,
            loop=loop,
            epoch_ns=epoch_ns,
            timing=timing or ReplayTiming(),
        )
    if sensor.driver is SensorDriver.FREENECT:
        registered = sensor.registration is Registration.DEVICE
        device = _unpinned_rank(sensors, index)
        return lambda: FreenectDriver(device, serial=sensor.serial, registered=registered)
    if sensor.driver is SensorDriver.OPENNI2:
        # Imported here: the openni bindings load only for sensors that use them.
        from kinectd.drivers.openni2 import OpenNI2Driver  # noqa: PLC0415

        uri = sensor.serial.encode() or None
        nite_dir = sensor.nite_dir or None
        return lambda: OpenNI2Driver(uri, nite_dir=nite_dir)
    raise DriverError(f"sensor {sensor.name!r}: driver {sensor.driver.value!r} is not built yet")


def _unpinned_rank(sensors: Sequence[SensorConfig], index: int) -> int:
    """How many sensors of the same driver without a serial come before ``sensors[index]``."""
    kind = sensors[index].driver
    return sum(1 for s in sensors[:index] if s.driver is kind and not s.serial)


def _fakenect_factory(sensor: SensorConfig) -> Callable[[], Driver]:
    if sensor.driver is not SensorDriver.FREENECT:
        raise DriverError(
            f"sensor {sensor.name!r}: a fakenect dump plays only on a freenect sensor "
            f"(its driver is {sensor.driver.value!r})"
        )
    if sensor.registration is Registration.DEVICE:
        raise DriverError(
            f"sensor {sensor.name!r}: fakenect plays raw depth only; "
            'registration = "software" registers a dump'
        )
    library = fakenect_library()  # one device: the dump
    return lambda: FreenectDriver(0, library=library)


def frame_geometry(sensor: SensorConfig) -> tuple[SensorCalibration, DepthRegistration | None]:
    """The calibration of the driver's frames and the software registration to apply, if any.

    ``device`` registration hands over frames already on the RGB grid (their calibration is
    the registered one); ``software`` leaves it to the capture process.
    """
    calibration = sensor.calibration()
    if sensor.registration is Registration.DEVICE:
        return calibration.registered(), None
    if sensor.registration is Registration.SOFTWARE:
        registration = DepthRegistration(
            calibration.depth, calibration.rgb, calibration.rgb_from_depth
        )
        return calibration, registration
    return calibration, None


def published_calibration(sensor: SensorConfig) -> SensorCalibration:
    """The calibration the sensor's published frames carry (registered: the RGB camera's)."""
    calibration = sensor.calibration()
    if sensor.registration is Registration.NONE:
        return calibration
    return calibration.registered()


def skeleton_tracker(sensor: SensorConfig) -> SkeletonFromRgbd | None:
    """The RGB-D skeleton tracker of a sensor with ``skeleton = "blazepose"`` (None for the
    other sources), built for its frames as published (after any registration).

    Raises DriverError at once, naming the sensor and the install command, when the
    tracker's optional dependency (mediapipe) is not installed: no retry can fix that.
    """
    if sensor.skeleton is not SkeletonSource.BLAZEPOSE:
        return None
    # Imported here: mediapipe loads only in the capture processes that run the tracker.
    from kinectd.tracking.blazepose import (  # noqa: PLC0415
        BlazePoseTracker,
        TrackerUnavailableError,
    )

    try:
        source = BlazePoseTracker(max_people=sensor.max_people)
    except TrackerUnavailableError as exc:
        raise DriverError(f'sensor {sensor.name!r}: skeleton = "blazepose": {exc}') from exc
    return SkeletonFromRgbd(source, published_calibration(sensor), time.perf_counter)
