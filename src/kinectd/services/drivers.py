"""Which driver a configured sensor runs on (the driver registry of the capture process)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from kinectd.config import SensorConfig, SensorDriver
from kinectd.drivers.base import Driver, DriverError, Pacing
from kinectd.drivers.freenect import FreenectDriver
from kinectd.drivers.replay import ReplayDriver
from kinectd.drivers.sim import SimDriver


def driver_factory(
    sensor: SensorConfig,
    index: int,
    *,
    recording: Path | None = None,
    fast: bool = False,
    loop: bool = True,
) -> Callable[[], Driver]:
    """A function that opens the sensor's driver (called again after each failure).

    Raises DriverError at once for what no retry can fix (a replay without a recording, a
    driver this build lacks).
    """
    pacing = Pacing.FAST if fast else Pacing.REALTIME
    if sensor.driver is SensorDriver.SIM:
        return lambda: SimDriver(
            sensor.name, sensor.calibration(), index=index, pacing=pacing, loop=loop
        )
    if sensor.driver is SensorDriver.REPLAY:
        if recording is None:
            raise DriverError(f"sensor {sensor.name!r}: the replay driver needs --recording FILE")
        return lambda: ReplayDriver(recording, sensor.name, pacing=pacing, loop=loop)
    if sensor.driver is SensorDriver.FREENECT:
        return lambda: FreenectDriver(index)
    if sensor.driver is SensorDriver.OPENNI2:
        # Imported here: the openni bindings load only for sensors that use them.
        from kinectd.drivers.openni2 import OpenNI2Driver  # noqa: PLC0415

        uri = sensor.serial.encode() or None
        nite_dir = sensor.nite_dir or None
        return lambda: OpenNI2Driver(uri, nite_dir=nite_dir)
    raise DriverError(f"sensor {sensor.name!r}: driver {sensor.driver.value!r} is not built yet")
