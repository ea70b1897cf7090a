"""The driver interface every sensor source implements, and what a driver hands over.

A driver yields :class:`DriverFrame`s: the sensor's own data and clocks (device timestamp,
frame counter). The capture process adds the host stamps, the calibration from the config
and the sequence number when it publishes (``FrameMessage``); a driver never touches the bus.

Shapes: J joints, H x W pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np
import numpy.typing as npt

from kinectd.errors import KinectdError
from kinectd.fusion.types import FrameFeatures
from kinectd.protocol.messages import TrackedBody


class Pacing(Enum):
    """How a driver that is not a live sensor hands out frames."""

    REALTIME = "realtime"  # at the recorded / simulated pace
    FAST = "fast"  # as fast as the reader takes them


class DriverError(KinectdError, RuntimeError):
    """The sensor went away or failed; the capture process reports it and retries."""


@dataclass(frozen=True)
class Capabilities:
    """What a driver's frames carry. ``skeleton`` False: no skeleton source (libfreenect)."""

    depth: bool
    rgb: bool
    skeleton: bool


@dataclass(frozen=True)
class DriverFrame:
    """One capture as the driver delivers it.

    ``device_ts_us`` is the sensor's own clock (uint32, wraps); ``frame_index`` its frame
    counter (skips lost frames). ``joints_m`` (J, 3) sensor frame and ``states`` (J,) uint8
    are None when the driver has no skeleton; ``depth_mm`` (H, W) uint16, ``rgb`` (H, W, 3)
    uint8, ``player_index`` (H, W) uint8 are None when absent. ``features``: what a replayed
    recording's frame carried (a compact recording has the features but not the images they
    were computed from); None from a live sensor. ``body_id`` and ``other_bodies``: the
    tracker's id of the body in ``joints_m`` and the further bodies it tracked (protocol 1.4;
    a replayed recording's, NiTE's further users).
    """

    device_ts_us: int
    frame_index: int
    depth_mm: npt.NDArray[np.uint16] | None = None
    rgb: npt.NDArray[np.uint8] | None = None
    joints_m: npt.NDArray[np.float32] | None = None
    states: npt.NDArray[np.uint8] | None = None
    skeleton_valid: bool = False
    player_index: npt.NDArray[np.uint8] | None = None
    features: FrameFeatures | None = None
    body_id: int = 0
    other_bodies: tuple[TrackedBody, ...] = ()


class Driver(Protocol):
    """A sensor source.

    ``read`` returns the next frame, or None when none arrived within ``timeout_s``. A
    finite source (a recording played once) sets ``finished`` when it has nothing more.
    ``close`` releases the device (``contextlib.closing`` makes any driver a context).
    Failures raise :class:`DriverError`.
    """

    @property
    def capabilities(self) -> Capabilities: ...

    @property
    def finished(self) -> bool: ...

    def read(self, timeout_s: float) -> DriverFrame | None: ...

    def close(self) -> None: ...
