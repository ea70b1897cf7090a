"""A pyusb backend that emulates Kinect v1 USB devices: the honest seam for the USB code.

Errors are raised as the libusb backend raises them: USBError(text, libusb code, errno).

pyusb's own ``usb.core`` runs unmodified on top of it (descriptors, string descriptors,
control transfers); only the bus is fake. The 1414 motor answers the vendor requests of
kinectd.drivers.usb's docstring and remembers tilt and LED.
"""

from __future__ import annotations

import errno
import struct
from dataclasses import dataclass, field
from typing import Any

import usb.backend
import usb.core

GET_DESCRIPTOR = 6
DESC_STRING = 3
LANGID_EN_US = 0x0409


@dataclass
class FakeDevice:
    product_id: int
    bus: int
    address: int
    serial: str = "A00366A08691039A"
    bcd_device: int = 267
    permitted: bool = True
    port_numbers: tuple[int, ...] = (1,)
    # Motor state (1414 motor only).
    tilt_half_deg: int = 0
    led: int = 0
    accel: tuple[int, int, int] = (0, -819, 0)
    status: int = 0
    requests: list[tuple[int, int, int]] = field(default_factory=list)


@dataclass
class _Descriptor:
    dev: FakeDevice

    def __getattr__(self, name: str) -> Any:
        d = self.dev
        values = {
            "bLength": 18,
            "bDescriptorType": 1,
            "bcdUSB": 0x0200,
            "bDeviceClass": 0,
            "bDeviceSubClass": 0,
            "bDeviceProtocol": 0,
            "bMaxPacketSize0": 64,
            "idVendor": 0x045E,
            "idProduct": d.product_id,
            "bcdDevice": d.bcd_device,
            "iManufacturer": 1,
            "iProduct": 2,
            "iSerialNumber": 3,
            "bNumConfigurations": 1,
            "address": d.address,
            "bus": d.bus,
            "port_number": d.port_numbers[-1],
            "port_numbers": d.port_numbers,
            "speed": 3,
        }
        if name in values:
            return values[name]
        raise AttributeError(name)


class FakeKinectBackend(usb.backend.IBackend):  # type: ignore[misc]
    def __init__(self, devices: list[FakeDevice]) -> None:
        self.devices = devices

    def enumerate_devices(self) -> list[FakeDevice]:
        return list(self.devices)

    def get_device_descriptor(self, dev: FakeDevice) -> _Descriptor:
        return _Descriptor(dev)

    def open_device(self, dev: FakeDevice) -> FakeDevice:
        if not dev.permitted:
            raise usb.core.USBError("Access denied (insufficient permissions)", -3, errno.EACCES)
        return dev

    def close_device(self, dev_handle: FakeDevice) -> None:
        return None

    def ctrl_transfer(
        self,
        dev_handle: FakeDevice,
        bmRequestType: int,
        bRequest: int,
        wValue: int,
        wIndex: int,
        data: Any,
        timeout: int,
    ) -> int:
        dev = dev_handle
        dev.requests.append((bmRequestType, bRequest, wValue))
        if bmRequestType == 0x80 and bRequest == GET_DESCRIPTOR and wValue >> 8 == DESC_STRING:
            return _fill(data, _string_descriptor(dev, wValue & 0xFF))
        if dev.product_id != 0x02B0:
            raise usb.core.USBError("Pipe error", -9, errno.EPIPE)
        if bmRequestType == 0x40 and bRequest == 0x31:
            dev.tilt_half_deg = struct.unpack("<h", struct.pack("<H", wValue))[0]
            dev.status = 4
            return 0
        if bmRequestType == 0x40 and bRequest == 0x06:
            dev.led = wValue
            return 0
        if bmRequestType == 0xC0 and bRequest == 0x32:
            state = bytes(2) + struct.pack(">hhh", *dev.accel)
            state += struct.pack("bB", dev.tilt_half_deg, dev.status)
            return _fill(data, state)
        raise usb.core.USBError("Pipe error", -9, errno.EPIPE)


def _string_descriptor(dev: FakeDevice, index: int) -> bytes:
    if index == 0:
        return bytes([4, DESC_STRING]) + struct.pack("<H", LANGID_EN_US)
    text = {1: "Microsoft", 2: "Xbox NUI Motor", 3: dev.serial}[index]
    body = text.encode("utf-16-le")
    return bytes([2 + len(body), DESC_STRING]) + body


def _fill(data: Any, payload: bytes) -> int:
    n = min(len(data), len(payload))
    for i in range(n):
        data[i] = payload[i]
    return n
