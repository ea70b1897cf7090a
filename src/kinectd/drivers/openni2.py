"""``openni2`` driver: depth and RGB from an OpenNI2 device (the only module that imports the
``openni`` bindings).

Debian ships OpenNI2 with the Dummy, OniFile, PS1080 and PSLink drivers (no Kinect v1 driver:
a Kinect v1 needs libfreenect's ``libFreenectDriver`` built separately); the bindings load
``libOpenNI2.so`` from ``library_dir``. Depth frames in 1 mm or 100 um units are converted to
mm; the device's 64-bit microsecond timestamps are handed out as the protocol's uint32 device
clock (wrapping). Skeletons need NiTE2, which is proprietary and in no package: without it the
driver reports no skeleton. With ``nite_dir`` (a NiTE2 installation) the first tracked user's
15 joints are mapped onto Kinect v1 (docs/topologies.md). NiTE reports millimetres in OpenNI's
world frame, whose +x points to the depth image's right; Kinect skeleton space's +x points to
its left (kinectd.geometry.camera), so x changes sign.

One device per process: OpenNI2 2.2 crashes on a failed open after another device was opened
and closed in the same process, and (measured with the Dummy device, with or without
``openni2.unload``) its exit-time teardown segfaults once any device was open. A capture
process on this driver must therefore leave with ``os._exit`` after closing it; that is not
wired into ``kinectd capture`` yet.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import numpy.typing as npt
from openni import nite2, openni2

from kinectd.drivers.base import Capabilities, DriverError, DriverFrame
from kinectd.protocol.messages import TrackedBody
from kinectd.skeleton.mapping import mapping_to_kinect_v1, nite_confidence_to_state, to_kinect_v1
from kinectd.skeleton.topologies import NITE

log = logging.getLogger(__name__)

DEFAULT_LIBRARY_DIR = "/usr/lib/x86_64-linux-gnu"
_WRAP = 1 << 32


def _depth_mm(frame: Any) -> npt.NDArray[np.uint16]:
    raw = np.frombuffer(frame.get_buffer_as_uint16(), dtype=np.uint16)
    depth = raw.reshape(frame.height, frame.width).copy()
    if frame.videoMode.pixelFormat == openni2.PIXEL_FORMAT_DEPTH_100_UM:
        return (depth // 10).astype(np.uint16)
    if frame.videoMode.pixelFormat != openni2.PIXEL_FORMAT_DEPTH_1_MM:
        raise DriverError(f"OpenNI2 depth format {frame.videoMode.pixelFormat} is not in mm")
    return depth


def _rgb(frame: Any) -> npt.NDArray[np.uint8]:
    if frame.videoMode.pixelFormat != openni2.PIXEL_FORMAT_RGB888:
        raise DriverError(f"OpenNI2 colour format {frame.videoMode.pixelFormat} is not RGB888")
    raw = np.frombuffer(frame.get_buffer_as_uint8(), dtype=np.uint8)
    return raw.reshape(frame.height, frame.width, 3).copy()


_NITE_SKELETON_TRACKED = 2
_NITE_USER_NEW = 3


class NiteSkeletons:
    """NiTE2's user tracker on an open OpenNI2 device (``nite`` is the ``openni.nite2``
    module, or a stand-in with its API)."""

    def __init__(self, device: Any, nite_dir: str, nite: Any = nite2) -> None:
        self._nite = nite
        try:
            nite.initialize(nite_dir)
            self._tracker = nite.UserTracker(device)
        except Exception as exc:  # the bindings raise their own error types
            raise DriverError(f"NiTE2 in {nite_dir!r}: {exc}") from exc
        self._mapping = mapping_to_kinect_v1(NITE)

    def read(self) -> tuple[TrackedBody, ...]:
        """Every tracked user as a body (NiTE's user id; Kinect v1 joints (20, 3) m and
        states (20,)), by id; none when nobody is tracked."""
        frame = self._tracker.read_frame()
        try:
            for user in frame.users:
                if user.state == _NITE_USER_NEW:
                    self._tracker.start_skeleton_tracking(user.id)
            bodies = [
                TrackedBody(int(user.id), *self._joints(user.skeleton))
                for user in frame.users
                if user.skeleton.state == _NITE_SKELETON_TRACKED
            ]
        finally:
            frame.close()  # NiTE keeps a frame until it is released
        return tuple(sorted(bodies, key=lambda b: b.body_id))

    def _joints(self, skeleton: Any) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8]]:
        pos = np.array([[-j.position.x, j.position.y, j.position.z] for j in skeleton.joints[:15]])
        conf = np.array([j.positionConfidence for j in skeleton.joints[:15]])
        joints, states = to_kinect_v1(pos / 1000.0, nite_confidence_to_state(conf), self._mapping)
        return joints.astype(np.float32), states

    def close(self) -> None:
        self._tracker.close()
        self._nite.unload()


class OpenNI2Driver:
    """One OpenNI2 device (``uri`` None: the first one; ``b"Dummy"``: the synthetic device).
    Each depth frame is paired with the newest colour frame and stamped with its own time."""

    def __init__(
        self,
        uri: bytes | None = None,
        library_dir: str = DEFAULT_LIBRARY_DIR,
        nite_dir: str | None = None,
        nite: Any = nite2,
    ) -> None:
        try:
            if not openni2.is_initialized():
                openni2.initialize(library_dir)
            self._device = openni2.Device(uri)
        except (openni2.InitializationError, openni2.OpenNIError, OSError) as exc:
            raise DriverError(f"OpenNI2 device {uri!r}: {exc}") from exc
        self._depth = self._device.create_depth_stream()
        self._color = self._device.create_color_stream()
        self._depth.start()
        self._color.start()
        self._latest_rgb: npt.NDArray[np.uint8] | None = None
        self._closed = False
        self._skeletons = NiteSkeletons(self._device, nite_dir, nite) if nite_dir else None

    @property
    def capabilities(self) -> Capabilities:
        return Capabilities(depth=True, rgb=True, skeleton=self._skeletons is not None)

    @property
    def finished(self) -> bool:
        return self._closed

    def read(self, timeout_s: float) -> DriverFrame | None:
        """The next depth frame (with the newest colour frame), None after ``timeout_s``."""
        try:
            for _ in range(4):  # a colour frame may come first
                ready = openni2.wait_for_any_stream([self._depth, self._color], timeout=timeout_s)
                if ready is None:
                    return None
                if ready is self._color:
                    self._latest_rgb = _rgb(self._color.read_frame())
                    continue
                frame = self._depth.read_frame()
                bodies = self._skeletons.read() if self._skeletons else ()
                # The lowest user id is the primary body (what a one-person fusion fuses).
                primary = bodies[0] if bodies else None
                return DriverFrame(
                    device_ts_us=int(frame.timestamp) % _WRAP,
                    frame_index=int(frame.frameIndex),
                    depth_mm=_depth_mm(frame),
                    rgb=self._latest_rgb,
                    joints_m=None if primary is None else primary.joints_m,
                    states=None if primary is None else primary.states,
                    skeleton_valid=primary is not None,
                    body_id=0 if primary is None else primary.body_id,
                    other_bodies=bodies[1:],
                )
        except openni2.OpenNIError as exc:
            raise DriverError(f"OpenNI2: {exc}") from exc
        return None

    def close(self) -> None:
        if self._closed:
            return
        if self._skeletons is not None:
            self._skeletons.close()
        # Streams first: a stream the bindings free after its device crashes OpenNI2.
        for stream in (self._depth, self._color):
            stream.stop()
            stream.close()
        self._device.close()
        self._closed = True
