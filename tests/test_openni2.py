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
from pathlib import Path
from typing import Any

import numpy as np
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


NITE = """
import json, os, sys
sys.path.insert(0, sys.argv[1])
import fakenite
from kinectd.drivers.openni2 import OpenNI2Driver
from kinectd.drivers.base import DriverError
try:
    driver = OpenNI2Driver(b"Dummy", nite_dir="/opt/NiTE2", nite=fakenite)
except DriverError as exc:
    print(json.dumps({"skip": str(exc)}), flush=True); os._exit(0)
frames = [driver.read(timeout_s=2.0) for _ in range(3)]
driver.close()
out = {
    "skeleton": driver.capabilities.skeleton,
    "valid": [f.skeleton_valid for f in frames],
    "joints": frames[-1].joints_m.tolist(),
    "states": frames[-1].states.tolist(),
    "calls": fakenite.calls,
}
print(json.dumps(out), flush=True)
os._exit(0)  # OpenNI2 2.2's exit-time teardown segfaults (see the driver's docstring)
"""


def test_nite_skeletons_through_a_call_order_enforcing_fake_at_the_binding_seam() -> None:
    from kinectd.skeleton.topology import KINECT_V1

    tests_dir = str(Path(__file__).resolve().parent)
    proc = subprocess.run(
        [sys.executable, "-c", NITE, tests_dir],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    report: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    if "skip" in report:
        pytest.skip(f"OpenNI2 not installed here: {report['skip']}")
    assert report["skeleton"] is True
    # Frame 1 reports a new user (tracking starts), frames 2-3 carry its skeleton.
    assert report["valid"] == [False, True, True]
    calls = report["calls"]
    assert calls[:3] == ["initialize", "UserTracker", "read_frame"]
    assert calls[3] == "start_skeleton_tracking(1)"
    assert calls[-2:] == ["UserTracker.close", "unload"]
    joints = np.array(report["joints"])
    j = {name: i for i, name in enumerate(KINECT_V1.joints)}
    # mm -> m, and OpenNI world x (image right) -> Kinect skeleton x (image left).
    np.testing.assert_allclose(joints[j["Head"]], [0.0, 0.6, 2.0], atol=1e-6)
    np.testing.assert_allclose(joints[j["ShoulderLeft"]], [0.18, 0.38, 2.0], atol=1e-6)
    np.testing.assert_allclose(joints[j["KneeRight"]], [-0.11, -0.55, 2.0], atol=1e-6)
    states = report["states"]
    assert states[j["Head"]] == 2
    assert states[j["FootRight"]] == 0  # confidence 0: not tracked
    assert states[j["HipCenter"]] == 1  # synthesised from the hips: capped at INFERRED


NITE_TWO_USERS = """
import json, os, sys
sys.path.insert(0, sys.argv[1])
import fakenite
fakenite.SECOND_USER = True
from kinectd.drivers.openni2 import OpenNI2Driver
from kinectd.drivers.base import DriverError
try:
    driver = OpenNI2Driver(b"Dummy", nite_dir="/opt/NiTE2", nite=fakenite)
except DriverError as exc:
    print(json.dumps({"skip": str(exc)}), flush=True); os._exit(0)
frames = [driver.read(timeout_s=2.0) for _ in range(3)]
driver.close()
out = {
    "body_ids": [[f.body_id] + [b.body_id for b in f.other_bodies] for f in frames],
    "primary_head": frames[-1].joints_m[3].tolist(),
    "other_head": frames[-1].other_bodies[0].joints_m[3].tolist(),
    "calls": fakenite.calls,
}
print(json.dumps(out), flush=True)
os._exit(0)
"""


def test_every_nite_user_is_a_body_with_its_id_through_the_fake_at_the_binding_seam() -> None:
    tests_dir = str(Path(__file__).resolve().parent)
    proc = subprocess.run(
        [sys.executable, "-c", NITE_TWO_USERS, tests_dir],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    report: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    if "skip" in report:
        pytest.skip(f"OpenNI2 not installed here: {report['skip']}")
    # Frame 1: nobody tracked (body 0 placeholder); frame 2: user 1; frame 3: users 1 and 2,
    # the lowest id primary although NiTE listed user 2 first.
    assert report["body_ids"] == [[0], [1], [1, 2]]
    assert "start_skeleton_tracking(2)" in report["calls"]
    np.testing.assert_allclose(report["primary_head"], [0.0, 0.6, 2.0], atol=1e-6)
    # OpenNI world +x (image right) is the Kinect skeleton's -x.
    np.testing.assert_allclose(report["other_head"], [-1.0, 0.6, 2.0], atol=1e-6)


def test_the_fake_nite_rejects_calls_out_of_order() -> None:
    import fakenite

    fakenite._state.update(initialized=False, trackers=0)
    with pytest.raises(fakenite.CallOrderError, match=r"before nite2\.initialize"):
        fakenite.UserTracker(object())
    fakenite.initialize()
    tracker = fakenite.UserTracker(object())
    with pytest.raises(fakenite.CallOrderError, match="never reported"):
        tracker.start_skeleton_tracking(1)
    tracker.read_frame()
    with pytest.raises(fakenite.CallOrderError, match="released"):
        tracker.read_frame()
    with pytest.raises(fakenite.CallOrderError, match="UserTracker is open"):
        fakenite.unload()
    tracker.close()
    fakenite.unload()
