"""The openni2 driver on OpenNI2's Dummy device (Debian's libopenni2: a real OpenNI2 stack with
a synthetic 320x240 depth + RGB device; no hardware).

Each check runs in a child process, as the capture process runs one device: OpenNI2 2.2
crashes when a process opens a second device after closing one, and at interpreter exit after
any device was open (the child leaves with os._exit; the driver's docstring says so)."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from typing import Any

import pytest

pytest.importorskip("openni")

DUMMY = """
import itertools, json
from kinectd.drivers.openni2 import OpenNI2Driver
from kinectd.drivers.base import DriverError
try:
    driver = OpenNI2Driver(b"Dummy")
except DriverError as exc:
    print(json.dumps({"skip": str(exc)})); raise SystemExit(0)
frames = [driver.read(timeout_s=2.0) for _ in range(6)]
last = frames[-1]
print(json.dumps({
    "ok": all(f is not None for f in frames),
    "depth": [list(last.depth_mm.shape), str(last.depth_mm.dtype)],
    "rgb": list(last.rgb.shape) if last.rgb is not None else None,
    "index": [f.frame_index for f in frames],
    "stamps": [f.device_ts_us for f in frames],
    "skeleton": driver.capabilities.skeleton,
}), flush=True)
driver.close()
import os
os._exit(0)  # OpenNI2 2.2's own exit-time teardown segfaults (see the driver's docstring)
"""

MISSING = """
from kinectd.drivers.openni2 import OpenNI2Driver
from kinectd.drivers.base import DriverError
try:
    OpenNI2Driver(b"no-such-device")
except DriverError as exc:
    print("DriverError:", exc)
"""


def _child(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )


def test_dummy_device_streams_depth_in_mm_and_rgb() -> None:
    proc = _child(DUMMY)
    assert proc.returncode == 0, proc.stderr
    report: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    if "skip" in report:
        pytest.skip(f"OpenNI2 not installed here: {report['skip']}")
    assert report["ok"]
    assert report["depth"] == [[240, 320], "uint16"]
    assert report["rgb"] == [240, 320, 3]
    index, stamps = report["index"], report["stamps"]
    assert all(b > a for a, b in itertools.pairwise(index))
    # The Dummy device runs at 30 fps and stamps in microseconds: 33 ms per frame index.
    pairs = list(zip(index, stamps, strict=True))
    for (i0, t0), (i1, t1) in itertools.pairwise(pairs):
        assert t1 - t0 == pytest.approx(33_000 * (i1 - i0), rel=0.1)
    assert report["skeleton"] is False  # no NiTE2 here


def test_unknown_device_uri_is_a_driver_error() -> None:
    proc = _child(MISSING)
    assert proc.returncode == 0, proc.stderr
    if "not installed" in proc.stdout or "libOpenNI2" in proc.stdout:
        pytest.skip("OpenNI2 not installed here")
    assert "DriverError:" in proc.stdout
    assert "no-such-device" in proc.stdout
