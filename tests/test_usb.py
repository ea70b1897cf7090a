"""Kinect v1 USB listing, tilt and LED through an emulating pyusb backend (tests/fakeusb.py):
pyusb's own core runs on top of it; no USB bus exists here. Real permissions and firmware
states are hardware tests."""

from __future__ import annotations

import numpy as np
import pytest

from fakeusb import FakeDevice, FakeKinectBackend
from kinectd.drivers.usb import (
    Led,
    Model,
    Motor,
    Role,
    TiltStatus,
    UsbKinectError,
    format_devices,
    list_kinects,
)


def _xbox_1414(bus: int = 1, first: int = 4) -> list[FakeDevice]:
    return [
        FakeDevice(0x02B0, bus, first, serial="MOTOR1"),
        FakeDevice(0x02AD, bus, first + 1, serial="AUDIO1"),
        FakeDevice(0x02AE, bus, first + 2, serial="CAM1"),
    ]


def test_devices_lists_every_kinect_device_with_model_and_serial_fake_backend() -> None:
    devices = [
        *_xbox_1414(),
        FakeDevice(0x02AE, 2, 3, serial="CAM1473", bcd_device=268),
        FakeDevice(0x02BF, 3, 2, serial="K4W"),
        FakeDevice(0x0BDA, 1, 9),  # something else on the bus
    ]
    found = list_kinects(FakeKinectBackend(devices))
    assert [(k.role, k.model) for k in found] == [
        (Role.MOTOR, Model.XBOX_1414),
        (Role.AUDIO, Model.XBOX_1414),
        (Role.CAMERA, Model.XBOX_1414),
        (Role.CAMERA, Model.XBOX_1473),
        (Role.CAMERA, Model.KINECT_FOR_WINDOWS),
    ]
    assert found[2].serial == "CAM1"
    assert found[2].bus == 1
    assert found[2].address == 6
    assert all(k.accessible for k in found)


def test_devices_reports_missing_permission_fake_backend() -> None:
    devices = [FakeDevice(0x02AE, 1, 2, permitted=False)]
    (k,) = list_kinects(FakeKinectBackend(devices))
    assert not k.accessible
    assert k.serial is None
    assert k.problem is not None
    assert "51-kinectd-kinect.rules" in k.problem


def test_tilt_led_and_state_round_trip_fake_backend() -> None:
    devices = _xbox_1414()
    motor = Motor.open(FakeKinectBackend(devices))
    assert motor.set_tilt_deg(12.3) == 12.5  # half-degree steps
    assert devices[0].tilt_half_deg == 25
    assert motor.set_tilt_deg(-90.0) == -31.0  # clamped
    assert devices[0].tilt_half_deg == -62
    motor.set_led(Led.BLINK_GREEN)
    assert devices[0].led == 4
    state = motor.read_state()
    assert state.tilt_deg == -31.0
    assert state.status is TiltStatus.MOVING
    np.testing.assert_allclose(state.accel_g, [0.0, -1.0, 0.0])
    # The requests went out as the motor protocol wants them (vendor, device, OUT / IN).
    assert (0x40, 0x31, 25) in devices[0].requests
    assert (0x40, 0x06, 4) in devices[0].requests
    assert (0xC0, 0x32, 0) in devices[0].requests


def test_tilt_rejects_nan_and_a_missing_motor_says_why_fake_backend() -> None:
    motor = Motor.open(FakeKinectBackend(_xbox_1414()))
    with pytest.raises(ValueError, match="finite"):
        motor.set_tilt_deg(float("nan"))
    k4w = [FakeDevice(0x02C2, 1, 2), FakeDevice(0x02BF, 1, 3)]
    with pytest.raises(UsbKinectError, match="proprietary audio-device firmware"):
        Motor.open(FakeKinectBackend(k4w))
    with pytest.raises(UsbKinectError, match="no Kinect model 1414 motor"):
        Motor.open(FakeKinectBackend([]))


def test_devices_table_names_model_id_port_and_serial_or_problem_fake_backend() -> None:
    devices = [*_xbox_1414(), FakeDevice(0x02BF, 3, 2, permitted=False, port_numbers=(2, 4))]
    table = format_devices(list_kinects(FakeKinectBackend(devices)))
    lines = table.splitlines()
    assert len(lines) == 5
    assert "045e:02b0" in lines[1]
    assert "MOTOR1" in lines[1]
    assert "kinect-for-windows" in lines[4]
    assert "2.4" in lines[4]
    assert "no permission" in lines[4]
    assert format_devices([]) == "no Kinect v1 on the USB bus\n"


@pytest.mark.hardware
def test_a_plugged_in_kinect_is_listed_and_readable() -> None:
    found = list_kinects()
    assert found, "plug a Kinect v1 in to run the hardware tests"
    assert all(k.accessible for k in found), [k.problem for k in found]
