"""``freenect`` driver: a Kinect v1 through libfreenect's async API, via ctypes (the only
module that loads libfreenect).

Depth arrives as 11-bit disparity-like raw values (2047 = no reading) and is converted to
millimetres with libfreenect's own raw-to-metric fit; RGB as 640x480 RGB888. Both come with
the device's uint32 timestamp (it wraps), handed through unchanged. libfreenect gives no
skeleton: the driver says so (``Capabilities.skeleton`` False) and its frames carry none.

The same code plays fakenect dumps (Debian's ``libfreenect0.5`` ships fakenect as a drop-in
``libfreenect.so.0.5`` under ``fakenect/``): ``FreenectDriver(library=fakenect_library())``
with the dump folder in the environment variable ``FAKENECT_PATH`` (set by the top layer
before the driver starts: library code does not touch the environment). Fakenect ends a
recording by returning -1 from ``process_events`` forever (the driver then reports
``finished``) and calls ``exit``/``abort`` on bad input, so callers run it in a child
process.
"""

from __future__ import annotations

import ctypes
import glob
import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinectd.drivers.base import Capabilities, DriverError, DriverFrame

log = logging.getLogger(__name__)

WIDTH_PX, HEIGHT_PX = 640, 480
RAW_NO_READING = 2047
LIBRARY = "libfreenect.so.0.5"

_DEPTH_BYTES = WIDTH_PX * HEIGHT_PX * 2
_VIDEO_BYTES = WIDTH_PX * HEIGHT_PX * 3
_CALLBACK = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint32)


def raw11_to_mm(raw: npt.NDArray[np.uint16]) -> npt.NDArray[np.uint16]:
    """Kinect v1 11-bit raw depth (H, W) -> millimetres (H, W) uint16, 0 = no reading.

    libfreenect's fit (``freenect_camera_to_world`` docs / OpenKinect wiki):
    z_m = 1 / (raw * -0.0030711016 + 3.3309495161), valid for raw < 1084 (~10 m).
    """
    r = raw.astype(np.float64)
    denom = r * -0.0030711016 + 3.3309495161
    with np.errstate(divide="ignore"):
        mm = np.where((raw < RAW_NO_READING) & (denom > 0), 1000.0 / denom, 0.0)
    return np.clip(np.rint(mm), 0, 65535).astype(np.uint16)


def fakenect_library() -> str:
    """Absolute path of Debian's fakenect build of libfreenect (DriverError if missing)."""
    found = sorted(glob.glob("/usr/lib/*/fakenect/libfreenect.so.0.5"))
    if not found:
        raise DriverError(
            "fakenect not found: install Debian's libfreenect0.5 (it ships "
            "/usr/lib/<arch>/fakenect/libfreenect.so.0.5)"
        )
    return found[0]


class RawTiltState(ctypes.Structure):
    """libfreenect's ``freenect_raw_tilt_state``: accelerometer counts, tilt in half degrees."""

    _fields_ = (
        ("accelerometer_x", ctypes.c_int16),
        ("accelerometer_y", ctypes.c_int16),
        ("accelerometer_z", ctypes.c_int16),
        ("tilt_angle", ctypes.c_int8),
        ("tilt_status", ctypes.c_int),
    )


class FrameMode(ctypes.Structure):
    """libfreenect's ``freenect_frame_mode`` (passed and returned by value)."""

    _fields_ = (
        ("reserved", ctypes.c_uint32),
        ("resolution", ctypes.c_int),
        ("format", ctypes.c_int32),  # union of video_format / depth_format
        ("bytes", ctypes.c_int32),
        ("width", ctypes.c_int16),
        ("height", ctypes.c_int16),
        ("data_bits_per_pixel", ctypes.c_int8),
        ("padding_bits_per_pixel", ctypes.c_int8),
        ("framerate", ctypes.c_int8),
        ("is_valid", ctypes.c_int8),
    )


RESOLUTION_MEDIUM = 1  # 640 x 480
DEPTH_11BIT = 0
DEPTH_REGISTERED = 4  # mm, aligned to the RGB image by libfreenect's registration tables


def registered_depth_mode(library: str = LIBRARY) -> FrameMode:
    """libfreenect's mode for 640 x 480 depth registered to RGB (DriverError if invalid)."""
    lib = _load(library)
    mode: FrameMode = lib.freenect_find_depth_mode(RESOLUTION_MEDIUM, DEPTH_REGISTERED)
    if not mode.is_valid:
        raise DriverError(f"{library}: no 640x480 registered depth mode")
    return mode


@dataclass(frozen=True)
class TiltState:
    accel_m_s2: tuple[float, float, float]  # libfreenect's calibrated (x, y, z)
    tilt_deg: float
    status: int  # 0 stopped, 1 at limit, 4 moving


def _bind(lib: ctypes.CDLL) -> None:
    vp, pp = ctypes.c_void_p, ctypes.POINTER(ctypes.c_void_p)
    signatures: dict[str, tuple[list[type], type | None]] = {
        "freenect_init": ([pp, vp], ctypes.c_int),
        "freenect_shutdown": ([vp], ctypes.c_int),
        "freenect_num_devices": ([vp], ctypes.c_int),
        "freenect_open_device": ([vp, pp, ctypes.c_int], ctypes.c_int),
        "freenect_open_device_by_camera_serial": ([vp, pp, ctypes.c_char_p], ctypes.c_int),
        "freenect_close_device": ([vp], ctypes.c_int),
        "freenect_set_depth_callback": ([vp, _CALLBACK], None),
        "freenect_set_video_callback": ([vp, _CALLBACK], None),
        "freenect_start_depth": ([vp], ctypes.c_int),
        "freenect_start_video": ([vp], ctypes.c_int),
        "freenect_stop_depth": ([vp], ctypes.c_int),
        "freenect_stop_video": ([vp], ctypes.c_int),
        "freenect_process_events": ([vp], ctypes.c_int),
        "freenect_set_tilt_degs": ([vp, ctypes.c_double], ctypes.c_int),
        "freenect_set_led": ([vp, ctypes.c_int], ctypes.c_int),
        "freenect_update_tilt_state": ([vp], ctypes.c_int),
        "freenect_get_tilt_state": ([vp], ctypes.POINTER(RawTiltState)),
        "freenect_get_tilt_degs": ([ctypes.POINTER(RawTiltState)], ctypes.c_double),
        "freenect_find_depth_mode": ([ctypes.c_int, ctypes.c_int], FrameMode),
        "freenect_set_depth_mode": ([vp, FrameMode], ctypes.c_int),
        "freenect_get_mks_accel": (
            [ctypes.POINTER(RawTiltState)] + [ctypes.POINTER(ctypes.c_double)] * 3,
            None,
        ),
    }
    for name, (args, res) in signatures.items():
        fn = getattr(lib, name)
        fn.argtypes = args
        fn.restype = res


def _load(library: str) -> ctypes.CDLL:
    try:
        lib = ctypes.CDLL(library)
    except OSError as exc:
        raise DriverError(f"cannot load {library}: {exc} (install libfreenect0.5)") from exc
    _bind(lib)
    return lib


class FreenectDriver:
    """One Kinect v1 (device ``index``) through libfreenect; pairs each depth frame with the
    next RGB frame and hands them out together, stamped with the depth frame's device time.

    With ``registered`` the device streams libfreenect's registered depth (millimetres on the
    RGB camera's grid, from the factory calibration the device reports) instead of raw 11-bit
    values. fakenect supports only raw depth: registering a fakenect dump is the capture
    process's ``software`` registration.
    """

    def __init__(
        self,
        index: int = 0,
        *,
        serial: str = "",
        library: str = LIBRARY,
        registered: bool = False,
    ) -> None:
        self._lib = _load(library)
        self._registered = registered
        self._ctx = ctypes.c_void_p()
        self._dev = ctypes.c_void_p()
        self._depth: tuple[int, npt.NDArray[np.uint16]] | None = None
        self._video: tuple[int, npt.NDArray[np.uint8]] | None = None
        self._finished = False
        self._frame_index = -1
        self.raw_depth: npt.NDArray[np.uint16] | None = None  # last raw frame, for tests/tools
        # Keep the C callbacks alive as long as the device may call them.
        self._depth_cb = _CALLBACK(self._on_depth)
        self._video_cb = _CALLBACK(self._on_video)
        self._open(index, serial)

    def _open(self, index: int, serial: str) -> None:
        if self._lib.freenect_init(ctypes.byref(self._ctx), None) < 0:
            raise DriverError("freenect_init failed")
        count = self._lib.freenect_num_devices(self._ctx)
        if serial:
            opened = self._lib.freenect_open_device_by_camera_serial(
                self._ctx, ctypes.byref(self._dev), serial.encode()
            )
            which = f"serial {serial}"
        else:
            opened = -1 if index >= count else self._open_index(index)
            which = f"#{index}"
        if opened < 0:
            self._lib.freenect_shutdown(self._ctx)
            raise DriverError(f"cannot open Kinect {which} through libfreenect ({count} found)")
        self._lib.freenect_set_depth_callback(self._dev, self._depth_cb)
        self._lib.freenect_set_video_callback(self._dev, self._video_cb)
        if self._registered:
            mode = self._lib.freenect_find_depth_mode(RESOLUTION_MEDIUM, DEPTH_REGISTERED)
            if not mode.is_valid or self._lib.freenect_set_depth_mode(self._dev, mode) < 0:
                raise DriverError("libfreenect: cannot select registered depth")
        if (
            self._lib.freenect_start_depth(self._dev) < 0
            or self._lib.freenect_start_video(self._dev) < 0
        ):
            raise DriverError("libfreenect: cannot start the depth and video streams")

    def _open_index(self, index: int) -> int:
        result: int = self._lib.freenect_open_device(self._ctx, ctypes.byref(self._dev), index)
        return result

    def _on_depth(self, dev: int, data: int, timestamp: int) -> None:
        # The buffer belongs to libfreenect once the callback returns: copy it now.
        raw = np.frombuffer(ctypes.string_at(data, _DEPTH_BYTES), dtype="<u2")
        self._depth = (int(timestamp), raw.reshape(HEIGHT_PX, WIDTH_PX).copy())

    def _on_video(self, dev: int, data: int, timestamp: int) -> None:
        rgb = np.frombuffer(ctypes.string_at(data, _VIDEO_BYTES), dtype=np.uint8)
        self._video = (int(timestamp), rgb.reshape(HEIGHT_PX, WIDTH_PX, 3).copy())

    @property
    def capabilities(self) -> Capabilities:
        return Capabilities(depth=True, rgb=True, skeleton=False)

    @property
    def finished(self) -> bool:
        return self._finished

    def read(self, timeout_s: float, max_events: int = 64) -> DriverFrame | None:
        """The next depth + RGB pair, processing at most ``max_events`` USB events.

        libfreenect's event loop blocks inside ``process_events`` (about a frame at most);
        ``timeout_s`` is honoured between events.
        """
        for _ in range(max_events):
            if self._depth is not None and self._video is not None:
                return self._pair(self._depth, self._video)
            if self._finished:
                return None
            if self._lib.freenect_process_events(self._ctx) < 0:
                self._finished = True  # fakenect: end of the recording; hardware: USB error
        return None

    def _pair(
        self, depth: tuple[int, npt.NDArray[np.uint16]], video: tuple[int, npt.NDArray[np.uint8]]
    ) -> DriverFrame:
        (ts, raw), (_, rgb) = depth, video
        self._depth = self._video = None
        self.raw_depth = raw
        self._frame_index += 1
        depth_mm = raw if self._registered else raw11_to_mm(raw)
        return DriverFrame(
            device_ts_us=ts, frame_index=self._frame_index, depth_mm=depth_mm, rgb=rgb
        )

    def set_tilt_deg(self, degrees: float) -> None:
        """Tilt the sensor (libfreenect clamps to the motor's +-31 degrees)."""
        if self._lib.freenect_set_tilt_degs(self._dev, float(degrees)) < 0:
            raise DriverError(f"freenect_set_tilt_degs({degrees}) failed")

    def set_led(self, option: int) -> None:
        """LED: 0 off, 1 green, 2 red, 3 yellow, 4 blink green, 6 blink red/yellow."""
        if self._lib.freenect_set_led(self._dev, int(option)) < 0:
            raise DriverError(f"freenect_set_led({option}) failed")

    def tilt_state(self) -> TiltState:
        """The motor's last reported state (``freenect_update_tilt_state`` first)."""
        if self._lib.freenect_update_tilt_state(self._dev) < 0:
            raise DriverError("freenect_update_tilt_state failed")
        state = self._lib.freenect_get_tilt_state(self._dev)
        x, y, z = ctypes.c_double(), ctypes.c_double(), ctypes.c_double()
        self._lib.freenect_get_mks_accel(state, ctypes.byref(x), ctypes.byref(y), ctypes.byref(z))
        return TiltState(
            accel_m_s2=(x.value, y.value, z.value),
            tilt_deg=float(self._lib.freenect_get_tilt_degs(state)),
            status=int(state.contents.tilt_status),
        )

    def close(self) -> None:
        if self._dev:
            self._lib.freenect_stop_depth(self._dev)
            self._lib.freenect_stop_video(self._dev)
            self._lib.freenect_close_device(self._dev)
            self._dev = ctypes.c_void_p()
        if self._ctx:
            self._lib.freenect_shutdown(self._ctx)
            self._ctx = ctypes.c_void_p()
