"""The capture process with ``skeleton = "blazepose" | "none"``: the tracker in the loop.

A real ``kinectd capture`` process on the sim driver (RGB + depth) runs BlazePose on every
2nd frame and publishes on a real ZeroMQ socket; its skeletons are compared with the
simulator's truth. Without mediapipe the process stops at start-up with the install command.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from handshake import received_until_end, wait_subscribed
from kinectd.clock import ManualClock
from kinectd.config import Config, SkeletonSource, load_config
from kinectd.drivers.base import Driver, DriverError, Pacing
from kinectd.drivers.replay import ReplayDriver
from kinectd.geometry.camera import invert_rigid, transform_points
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.codec import PROTOCOL_MINOR, decode
from kinectd.protocol.messages import FrameMessage, encode_frame, frame_from_envelope
from kinectd.services.capture import CaptureParams, CaptureService
from kinectd.sim.clocks import random_clock
from kinectd.sim.interference import NO_INTERFERENCE
from kinectd.sim.session import SessionOptions, simulate_session
from kinectd.sim.truth import load_truth
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1
from kinectd.transport import DEFAULT_HWM, Transport
from nomediapipe import kinectd_without_mediapipe

SENSOR = """
[[sensors]]
name = "k0"
driver = "{driver}"
position_m = [0.0, 1.0, 2.5]
target_m = [0.0, 0.9, 0.0]
skeleton = "{skeleton}"
skeleton_every = {every}
"""
FRAMES = 40  # ~1.3 s at 30 fps
HEAD, HIP_CENTER = KINECT_V1.index("Head"), KINECT_V1.index("HipCenter")
TRUNK = [KINECT_V1.index(j) for j in ("HipCenter", "Spine", "ShoulderCenter")]


def _config(tmp_path: Path, skeleton: str, every: int = 1, driver: str = "sim") -> Path:
    path = tmp_path / "config.toml"
    path.write_text(SENSOR.format(driver=driver, skeleton=skeleton, every=every))
    return path


@dataclass
class Received:
    frames: list[FrameMessage]
    statuses: list[dict[str, Any]]
    returncode: int
    stderr: str


def _capture(config: Path, endpoint: str) -> Received:
    """Run ``kinectd capture`` until FRAMES frames and a status that saw the tracker work."""
    cmd = [sys.executable, "-m", "kinectd", "capture", "--sensor", "k0", "--config", str(config)]
    proc = subprocess.Popen([*cmd, "--endpoint", endpoint], stderr=subprocess.PIPE, text=True)
    transport = Transport()
    frames: list[FrameMessage] = []
    statuses: list[dict[str, Any]] = []
    try:
        sub = transport.subscriber([endpoint], topics=["frame.", "status."])
        deadline = time.monotonic() + 90.0  # python, numpy, mediapipe's graph: a few s
        while time.monotonic() < deadline and not _enough(frames, statuses):
            parts = sub.recv(timeout_s=1.0)
            if parts is None:
                continue
            if parts[0].startswith(b"status."):
                statuses.append(decode(parts).header)
            elif len(frames) < FRAMES:
                frames.append(frame_from_envelope(decode(parts)))
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=30)
    finally:
        transport.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return Received(frames, statuses, proc.returncode, stderr)


def _enough(frames: list[FrameMessage], statuses: list[dict[str, Any]]) -> bool:
    worked = any(s["tracker"] and s["tracker"]["frames"] >= 2 for s in statuses)
    return len(frames) >= FRAMES and worked


def _truth_in_sensor_frame(frame: FrameMessage, count: int) -> dict[int, np.ndarray]:
    """frame_index -> (J, 3) true joints in the sensor frame, for the sim driver's first
    lap: the same simulation kinectd.drivers.sim.SimDriver runs (its defaults: the motion
    builtin:walk_circle over 8 s, seed 0, sensor index 0, lap 0, RGB, no interference)."""
    track = load_truth("builtin:walk_circle", 8.0)
    rng = np.random.default_rng([0, 0, 0])
    captures = simulate_session(
        track.times_s,
        track.joints_world_m,
        [frame.calibration],
        ["k0"],
        [random_clock(rng)],
        rng,
        SessionOptions(with_rgb=True, interference=NO_INTERFERENCE),
    )
    sensor_from_world = invert_rigid(frame.calibration.world_from_sensor)
    out = {}
    for capture in captures:
        if capture.frame.frame_index > count:
            break
        out[capture.frame.frame_index] = transform_points(
            sensor_from_world, capture.truth.joints_world_m
        )
    return out


@pytest.fixture(scope="module")
def tracked(tmp_path_factory: pytest.TempPathFactory) -> Received:
    folder = tmp_path_factory.mktemp("tracked")
    return _capture(_config(folder, "blazepose", every=2), f"ipc://{folder}/k0.ipc")


def test_tracker_skeletons_on_every_second_frame_and_none_between(tracked: Received) -> None:
    assert tracked.returncode == 0, tracked.stderr
    frames = tracked.frames
    assert len(frames) == FRAMES, tracked.stderr
    assert [f.seq for f in frames] == list(range(frames[0].seq, frames[0].seq + FRAMES))
    for f in frames:
        if f.seq % 2 == 0:
            assert f.skeleton_source == "blazepose"
        else:  # no stale skeleton between two tracked frames
            assert (f.skeleton_source, f.skeleton_valid) == ("none", False)
            assert np.isnan(f.joints_m).all()
            assert not f.states.any()
    tracked_frames = [f for f in frames if f.seq % 2 == 0]
    valid = [f for f in tracked_frames if f.skeleton_valid]
    assert len(valid) >= 0.9 * len(tracked_frames)


def test_tracker_skeletons_match_the_simulators_truth(tracked: Received) -> None:
    valid = [f for f in tracked.frames if f.skeleton_source == "blazepose" and f.skeleton_valid]
    truth = _truth_in_sensor_frame(valid[0], max(f.frame_index for f in valid))
    errors_m, head_errors_m, trunk_errors_m = [], [], []
    for f in valid:
        joints = f.joints_m.astype(np.float64)
        error = np.linalg.norm(joints - truth[f.frame_index], axis=1)
        errors_m.extend(error[f.states == TrackingState.TRACKED])
        head_errors_m.append(error[HEAD])
        trunk_errors_m.extend(error[TRUNK])
        world = transform_points(f.calibration.world_from_sensor, joints)
        assert world[HEAD, 1] > world[HIP_CENTER, 1] + 0.3  # the head above the hips
        z = joints[np.isfinite(joints[:, 2]), 2]
        assert ((z > 0.8) & (z < 4.0)).all()  # the Kinect's depth range
    # Measured 5.3, 2.6 and 4.2 cm (the limits of tests/test_tracker.py; a back view's
    # swapped limbs inflate the first; docs/tracker.md has the full table).
    assert np.median(errors_m) < 0.08
    assert np.median(head_errors_m) < 0.05
    assert np.median(trunk_errors_m) < 0.08


def test_status_reports_the_tracker_cost(tracked: Received) -> None:
    last = tracked.statuses[-1]
    assert (last["skeleton"], last["skeleton_every"], last["skeleton_source"]) == (
        "blazepose",
        2,
        True,
    )
    tracker = last["tracker"]
    assert tracker["frames"] >= 2
    assert tracker["window"] == tracker["frames"]  # fewer runs than the window holds
    assert 0 <= tracker["no_person"] <= tracker["frames"]
    cost = tracker["cost_ms"]
    assert 1.0 < cost["p50"] <= cost["p90"] < 500.0
    assert {"no_skeleton", "no_images"} <= set(tracker)


def test_without_mediapipe_the_capture_process_stops_at_start_up(tmp_path: Path) -> None:
    endpoint = tmp_path / "k0.ipc"
    config = _config(tmp_path, "blazepose", every=3)
    args = ["capture", "--sensor", "k0", "--config", str(config), "--endpoint", f"ipc://{endpoint}"]
    proc = kinectd_without_mediapipe(args)
    assert proc.returncode == 2, proc.stderr
    assert "sensor 'k0': skeleton = \"blazepose\"" in proc.stderr
    assert "pip install 'kinectd[tracker]'" in proc.stderr
    assert not endpoint.exists()  # stopped before binding


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rec") / "r.mcap"
    run_simulate(
        SimulateRequest("builtin:punches", out, seconds=0.5, sensors=1, seed=3, with_rgb=False),
        Config(),
    )
    return out


def _run_in_process(
    recording: Path, transport: Transport, tmp_path: Path, skeleton: SkeletonSource
) -> tuple[list[FrameMessage], list[dict[str, Any]]]:
    endpoint = f"ipc://{tmp_path}/k0.ipc"
    pub = transport.xpublisher(endpoint, hwm=DEFAULT_HWM)
    sub = transport.subscriber([endpoint], topics=["frame.", "status."])
    wait_subscribed(pub, ["frame.", "status."])
    cfg = load_config(_config(tmp_path, skeleton.value, driver="replay"))
    service = CaptureService(
        "k0",
        cfg.sensors[0].calibration(),
        lambda: ReplayDriver(recording, "k0", pacing=Pacing.FAST),
        pub,
        ManualClock(),
        CaptureParams(skeleton=cfg.sensors[0].skeleton),
    )
    service.run(should_stop=lambda: False)
    frames, statuses = [], []
    for parts in received_until_end(pub, sub):
        if parts[0].startswith(b"status."):
            statuses.append(decode(parts).header)
        else:
            frames.append(frame_from_envelope(decode(parts)))
    return frames, statuses


def test_skeleton_none_publishes_no_skeleton_even_from_a_driver_with_one(
    recording: Path, transport: Transport, tmp_path: Path
) -> None:
    frames, statuses = _run_in_process(recording, transport, tmp_path, SkeletonSource.NONE)
    assert frames
    assert all(f.skeleton_source == "none" and not f.skeleton_valid for f in frames)
    assert all(np.isnan(f.joints_m).all() and not f.states.any() for f in frames)
    assert statuses
    assert all(s["skeleton_source"] is False and s["tracker"] is None for s in statuses)
    assert statuses[-1]["skeleton"] == "none"


def test_skeleton_driver_passes_the_drivers_skeleton_through(
    recording: Path, transport: Transport, tmp_path: Path
) -> None:
    frames, statuses = _run_in_process(recording, transport, tmp_path, SkeletonSource.DRIVER)
    recorded = ReplayDriver(recording, "k0", pacing=Pacing.FAST)
    for f in frames:
        source = recorded.read(1.0)
        assert source is not None
        assert source.joints_m is not None
        np.testing.assert_array_equal(f.joints_m, source.joints_m)
        assert f.skeleton_source == "driver"
    assert any(f.skeleton_valid for f in frames)
    assert statuses[-1]["skeleton_source"] is True
    assert (statuses[-1]["skeleton"], statuses[-1]["tracker"]) == ("driver", None)


def test_a_tracker_goes_with_skeleton_blazepose_only(transport: Transport, tmp_path: Path) -> None:
    cal = Config().sensors[0].calibration()
    pub = transport.publisher(f"ipc://{tmp_path}/k0.ipc")
    params = CaptureParams(skeleton=SkeletonSource.BLAZEPOSE)
    with pytest.raises(ValueError, match="blazepose"):
        CaptureService("k0", cal, _absent, pub, ManualClock(), params)  # no tracker given


def _absent() -> Driver:
    raise DriverError("no Kinect #0 on the bus")


def test_frames_from_older_writers_read_as_driver_skeletons() -> None:
    cal = Config().sensors[0].calibration()
    j = KINECT_V1.num_joints
    frame = FrameMessage(
        "k0", 0, 0, 0, 0, 0, np.zeros((j, 3), np.float32), np.zeros(j, np.uint8), cal
    )
    parts = encode_frame(frame)
    header = msgpack.unpackb(parts[1])
    assert header["v"] == [1, PROTOCOL_MINOR]
    assert PROTOCOL_MINOR >= 2
    assert header["skeleton_source"] == "driver"
    del header["skeleton_source"]
    header["v"] = [1, 1]
    old = frame_from_envelope(decode([parts[0], msgpack.packb(header), *parts[2:]]))
    assert old.skeleton_source == "driver"


def test_kinectd_run_refuses_to_start_without_mediapipe(tmp_path: Path) -> None:
    # Without the extra, `kinectd run` says so once per user of it and starts no child,
    # rather than capture processes failing and being restarted with backoff.
    config = _config(tmp_path, "blazepose", every=2)
    with config.open("a") as f:
        f.write('\n[fusion.facing]\nface_detector = "blazeface"\n')
    proc = kinectd_without_mediapipe(["run", "--config", str(config)])
    assert proc.returncode == 2, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "ERROR" in line]
    assert len(errors) == 2, proc.stderr
    assert "sensor 'k0': skeleton = \"blazepose\"" in errors[0]
    assert 'fusion.facing.face_detector = "blazeface"' in errors[1]
    assert all("pip install 'kinectd[tracker]'" in e for e in errors)
    assert ": started (pid" not in proc.stderr  # the supervisor never ran


def test_missing_extras_is_empty_with_mediapipe_installed(tmp_path: Path) -> None:
    from kinectd.services.run import missing_extras

    cfg = load_config(_config(tmp_path, "blazepose"))
    assert missing_extras(cfg) == []
    assert missing_extras(Config()) == []
