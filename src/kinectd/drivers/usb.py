"""Kinect v1 on the USB bus through pyusb (the only module that imports ``usb``).

Listing (``kinectd devices``) and the model 1414's motor device (``kinectd tilt`` / ``led``).
Vendor 0x045e. Xbox 360 Kinect (model 1414): camera 0x02ae (bcdDevice 267), motor 0x02b0,
audio 0x02ad; model 1473 reports camera 0x02ae with another bcdDevice and has no motor
device; Kinect for Windows: camera 0x02bf, motor 0x02c2, audio 0x02be / 0x02c3 / 0x02bb.
Tilt and LED are vendor control transfers on the 1414 motor, wIndex 0: set tilt 0x40/0x31
(wValue = int16(2 * degrees), clamped to +-31 degrees), set LED 0x40/0x06, read state
0xC0/0x32 (10 bytes: big-endian int16 accelerometer x, y, z at 819 counts per g in bytes
2-7, int8 tilt in half degrees in byte 8, status in byte 9). The 1473 and Kinect for Windows
tilt through a proprietary firmware on the audio device: reported, not supported.

``backend`` arguments take any pyusb backend; the tests pass one that emulates the devices.
"""

from __future__ import annotations

import errno
import struct
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import Any

import numpy as np
import numpy.typing as npt
import usb.core
import usb.util

from kinectd.drivers.base import DriverError
from kinectd.validation import ParamError

KINECT_VENDOR_ID = 0x045E
MODEL_1414_CAMERA_BCD = 267
MAX_TILT_DEG = 31.0
ACCEL_COUNTS_PER_G = 819.0
_TIMEOUT_MS = 1000
_GET_DESCRIPTOR = 6
_STRING_DESCRIPTOR = 3


class Model(Enum):
    XBOX_1414 = "1414"
    XBOX_1473 = "1473"
    KINECT_FOR_WINDOWS = "kinect-for-windows"


class Role(Enum):
    CAMERA = "camera"
    MOTOR = "motor"
    AUDIO = "audio"


class Led(IntEnum):
    OFF = 0
    GREEN = 1
    RED = 2
    YELLOW = 3
    BLINK_GREEN = 4
    BLINK_RED_YELLOW = 6


class TiltStatus(IntEnum):
    STOPPED = 0
    AT_LIMIT = 1
    MOVING = 4


_PRODUCTS: dict[int, tuple[Role, Model]] = {
    0x02B0: (Role.MOTOR, Model.XBOX_1414),
    0x02AD: (Role.AUDIO, Model.XBOX_1414),
    0x02AE: (Role.CAMERA, Model.XBOX_1414),  # or 1473: told apart by bcdDevice
    0x02C2: (Role.MOTOR, Model.KINECT_FOR_WINDOWS),
    0x02BE: (Role.AUDIO, Model.KINECT_FOR_WINDOWS),
    0x02C3: (Role.AUDIO, Model.KINECT_FOR_WINDOWS),
    0x02BB: (Role.AUDIO, Model.KINECT_FOR_WINDOWS),
    0x02BF: (Role.CAMERA, Model.KINECT_FOR_WINDOWS),
}
KINECT_PRODUCT_IDS = frozenset(_PRODUCTS)


class UsbKinectError(DriverError):
    """A Kinect USB operation failed; the text says which device and why."""


@dataclass(frozen=True)
class KinectUsbDevice:
    """One USB device of a Kinect. ``serial`` is None when it could not be read (then
    ``accessible`` is False and ``problem`` says why, e.g. missing udev permissions)."""

    role: Role
    model: Model
    product_id: int
    bus: int | None
    address: int | None
    port_numbers: tuple[int, ...]
    serial: str | None
    accessible: bool
    problem: str | None = None


@dataclass(frozen=True)
class MotorState:
    accel_g: npt.NDArray[np.float64]  # (3,) x, y, z in g
    tilt_deg: float | None  # None when the motor reports no angle (0x80)
    status: TiltStatus | int


def _model(device: Any) -> tuple[Role, Model]:
    role, model = _PRODUCTS[int(device.idProduct)]
    if int(device.idProduct) == 0x02AE and int(device.bcdDevice) != MODEL_1414_CAMERA_BCD:
        model = Model.XBOX_1473
    return role, model


def _read_serial(device: Any) -> tuple[str | None, str | None]:
    """(serial, None) or (None, why not). Asks for the language table itself first: pyusb
    turns a failure there into a bare ValueError, which would hide a permission problem."""
    try:
        device.ctrl_transfer(0x80, _GET_DESCRIPTOR, _STRING_DESCRIPTOR << 8, 0, 255, _TIMEOUT_MS)
        serial = usb.util.get_string(device, device.iSerialNumber) if device.iSerialNumber else ""
    except usb.core.USBError as exc:
        if exc.errno == errno.EACCES:
            return None, (
                "no permission (install drivers/51-kinectd-kinect.rules, see drivers/README.md)"
            )
        return None, f"USB error: {exc}"
    except ValueError as exc:
        return None, f"cannot read the serial number: {exc}"
    return serial, None


def _describe(device: Any) -> KinectUsbDevice:
    role, model = _model(device)
    serial, problem = _read_serial(device)
    return KinectUsbDevice(
        role=role,
        model=model,
        product_id=int(device.idProduct),
        bus=device.bus,
        address=device.address,
        port_numbers=tuple(int(p) for p in (device.port_numbers or ())),
        serial=serial,
        accessible=problem is None,
        problem=problem,
    )


def list_kinects(backend: Any = None) -> list[KinectUsbDevice]:
    """Every Kinect v1 USB device on the bus, in bus/address order."""
    found = usb.core.find(
        find_all=True,
        backend=backend,
        custom_match=lambda d: d.idVendor == KINECT_VENDOR_ID and d.idProduct in KINECT_PRODUCT_IDS,
    )
    devices = sorted(found or [], key=lambda d: (d.bus or 0, d.address or 0))
    return [_describe(d) for d in devices]


class Motor:
    """The model 1414's motor device: tilt, LED and accelerometer."""

    def __init__(self, device: Any) -> None:
        self._device = device

    @classmethod
    def open(cls, backend: Any = None, index: int = 0) -> Motor:
        """The ``index``-th 1414 motor on the bus (bus/address order)."""
        motors = usb.core.find(
            find_all=True, backend=backend, idVendor=KINECT_VENDOR_ID, idProduct=0x02B0
        )
        ordered = sorted(motors or [], key=lambda d: (d.bus or 0, d.address or 0))
        if index >= len(ordered):
            others = [k for k in list_kinects(backend) if k.role is Role.MOTOR]
            hint = (
                f"; found {', '.join(k.model.value for k in others)} motors, whose tilt needs "
                "the proprietary audio-device firmware (not supported)"
                if others
                else ""
            )
            raise UsbKinectError(
                f"no Kinect model 1414 motor device #{index} on the USB bus "
                f"({len(ordered)} found){hint}"
            )
        return cls(ordered[index])

    def _out(self, request: int, value: int) -> None:
        try:
            self._device.ctrl_transfer(0x40, request, value & 0xFFFF, 0, b"", _TIMEOUT_MS)
        except usb.core.USBError as exc:
            raise UsbKinectError(f"Kinect motor request 0x{request:02x} failed: {exc}") from exc

    def set_tilt_deg(self, degrees: float) -> float:
        """Ask for a tilt (clamped to +-31 degrees, half-degree steps); returns what was sent."""
        if not np.isfinite(degrees):
            raise ParamError("degrees", "a finite number", degrees)
        clamped = float(np.clip(degrees, -MAX_TILT_DEG, MAX_TILT_DEG))
        half_steps = round(2.0 * clamped)
        self._out(0x31, struct.unpack("<H", struct.pack("<h", half_steps))[0])
        return half_steps / 2.0

    def set_led(self, led: Led) -> None:
        self._out(0x06, int(Led(led)))

    def read_state(self) -> MotorState:
        try:
            raw = bytes(self._device.ctrl_transfer(0xC0, 0x32, 0, 0, 10, _TIMEOUT_MS))
        except usb.core.USBError as exc:
            raise UsbKinectError(f"Kinect motor state read failed: {exc}") from exc
        if len(raw) != 10:
            raise UsbKinectError(f"Kinect motor state: expected 10 bytes, got {len(raw)}")
        ax, ay, az = struct.unpack(">hhh", raw[2:8])
        tilt_half = struct.unpack("b", raw[8:9])[0]
        status = raw[9]
        try:
            status_value: TiltStatus | int = TiltStatus(status)
        except ValueError:
            status_value = status
        return MotorState(
            accel_g=np.array([ax, ay, az], dtype=np.float64) / ACCEL_COUNTS_PER_G,
            tilt_deg=None if tilt_half == -128 else tilt_half / 2.0,
            status=status_value,
        )


def format_devices(devices: list[KinectUsbDevice]) -> str:
    """The ``kinectd devices`` table."""
    if not devices:
        return "no Kinect v1 on the USB bus\n"
    lines = [f"{'model':<20} {'device':<7} {'id':<10} {'bus':>3} {'port':<8} serial / problem"]
    for k in devices:
        port = ".".join(str(p) for p in k.port_numbers) or "-"
        detail = k.serial if k.accessible else k.problem
        lines.append(
            f"{k.model.value:<20} {k.role.value:<7} 045e:{k.product_id:04x} "
            f"{k.bus if k.bus is not None else '-':>3} {port:<8} {detail}"
        )
    return "\n".join(lines) + "\n"
