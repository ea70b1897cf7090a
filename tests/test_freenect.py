"""The freenect driver through Debian's fakenect: real libfreenect API, real ctypes, dumps the
test writes in fakenect's format. Fakenect exits or aborts on bad input, so the driver runs
in a child process, as a capture supervisor would run it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kinectd.drivers.base import DriverError
from kinectd.drivers.freenect import RAW_NO_READING, fakenect_library, raw11_to_mm

try:
    FAKENECT = fakenect_library()
except DriverError:
    FAKENECT = ""

needs_fakenect = pytest.mark.skipif(not FAKENECT, reason="Debian's libfreenect0.5 not installed")

CHILD = """
import json, os, sys
import numpy as np
from pathlib import Path
os.environ["FAKENECT_PATH"] = sys.argv[1]  # the child's top layer, as the capture process
from kinectd.drivers.freenect import FreenectDriver, fakenect_library
driver = FreenectDriver(library=fakenect_library())
out, stamps = [], []
for _ in range(200):
    frame = driver.read(timeout_s=1.0)
    if frame is not None:
        out.append((driver.raw_depth, frame.rgb, frame.depth_mm))
        stamps.append(frame.device_ts_us)
    elif driver.finished:
        break
driver.close()
np.savez(sys.argv[2], raw=np.stack([o[0] for o in out]), rgb=np.stack([o[1] for o in out]),
         mm=np.stack([o[2] for o in out]))
sys.stderr.write(json.dumps({"stamps": stamps, "finished": driver.finished}) + "\\n")
"""


def write_dump(folder: Path, raws: np.ndarray, rgbs: np.ndarray, stamps: list[int]) -> None:
    """A fakenect dump: INDEX.txt, d-<time>-<ts>.pgm (LE uint16) and r-<time>-<ts>.ppm."""
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for i, (raw, rgb, ts) in enumerate(zip(raws, rgbs, stamps, strict=True)):
        t = 0.01 * i
        d, r = f"d-{t:f}-{ts}.pgm", f"r-{t + 0.001:f}-{ts}.ppm"
        (folder / d).write_bytes(b"P5 640 480 65535\n" + raw.astype("<u2").tobytes())
        (folder / r).write_bytes(b"P6 640 480 255\n" + rgb.tobytes())
        names += [d, r]
    (folder / "INDEX.txt").write_text("\n".join(names) + "\n")


def test_raw11_to_mm_follows_libfreenects_fit() -> None:
    raw = np.array([[0, 500, 800, 1000, RAW_NO_READING]], dtype=np.uint16)
    mm = raw11_to_mm(raw)
    assert mm[0, -1] == 0
    assert mm[0, 2] == round(1000 / (800 * -0.0030711016 + 3.3309495161))
    assert np.all(np.diff(mm[0, :4].astype(int)) > 0)  # larger raw, farther


@needs_fakenect
def test_fakenect_frames_and_timestamps_come_back_bit_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 4
    raws = rng.integers(0, 2048, (n, 480, 640)).astype(np.uint16)
    rgbs = rng.integers(0, 256, (n, 480, 640, 3)).astype(np.uint8)
    stamps = [(4_294_967_000 + i * 1_000_000) % 2**32 for i in range(n)]  # wraps after #0
    write_dump(tmp_path / "dump", raws, rgbs, stamps)
    out = tmp_path / "out.npz"
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(tmp_path / "dump"), str(out)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stderr.strip().splitlines()[-1])
    got = np.load(out)
    assert report["stamps"] == stamps
    assert report["finished"]  # end of recording ended the stream cleanly
    np.testing.assert_array_equal(got["raw"], raws)
    np.testing.assert_array_equal(got["rgb"], rgbs)
    np.testing.assert_array_equal(got["mm"], raw11_to_mm(raws))


@needs_fakenect
def test_a_fakenect_abort_stays_in_the_child_process(tmp_path: Path) -> None:
    # No dump folder: fakenect exits the process; the parent (the supervisor) carries on.
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(tmp_path / "missing"), str(tmp_path / "o.npz")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode != 0


TILT_CHILD = """
import json, os, sys
os.environ["FAKENECT_PATH"] = sys.argv[1]
from kinectd.drivers.freenect import FreenectDriver, fakenect_library
driver = FreenectDriver(library=fakenect_library())
while driver.read(timeout_s=1.0) is None and not driver.finished:
    pass
state = driver.tilt_state()
driver.set_tilt_deg(10.0)
driver.set_led(1)
driver.close()
print(json.dumps({"accel": state.accel_m_s2, "tilt": state.tilt_deg, "status": state.status}))
"""


@needs_fakenect
def test_fakenect_tilt_state_comes_through_the_struct_binding(tmp_path: Path) -> None:
    import struct

    folder = tmp_path / "dump"
    rng = np.random.default_rng(1)
    write_dump(
        folder,
        rng.integers(0, 2048, (1, 480, 640)).astype(np.uint16),
        rng.integers(0, 256, (1, 480, 640, 3)).astype(np.uint8),
        [1234],
    )
    # An accelerometer/tilt record first: accel counts (100, -819, 20), tilt 10 half degrees.
    (folder / "a-0.000000-1234.dump").write_bytes(struct.pack("<hhhbxi", 100, -819, 20, 10, 0))
    index = (folder / "INDEX.txt").read_text()
    (folder / "INDEX.txt").write_text("a-0.000000-1234.dump\n" + index)
    proc = subprocess.run(
        [sys.executable, "-c", TILT_CHILD, str(folder)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    g = 9.80665
    assert report["accel"] == pytest.approx([100 / 819 * g, -g, 20 / 819 * g])
    assert report["tilt"] == 5.0
    assert report["status"] == 0


def test_registered_depth_mode_struct_binding_against_real_libfreenect() -> None:
    # freenect_find_depth_mode is a table look-up: it needs no device, so the ctypes layout of
    # freenect_frame_mode is checked against the real library here; streaming it needs a Kinect.
    from kinectd.drivers.freenect import DEPTH_REGISTERED, registered_depth_mode

    try:
        mode = registered_depth_mode()
    except DriverError as exc:
        pytest.skip(f"libfreenect not installed: {exc}")
    assert mode.is_valid == 1
    assert (mode.width, mode.height, mode.bytes) == (640, 480, 640 * 480 * 2)
    assert mode.format == DEPTH_REGISTERED
    assert mode.data_bits_per_pixel == 16
    assert mode.framerate == 30


@pytest.mark.hardware
def test_registered_depth_streams_from_a_real_kinect() -> None:
    from kinectd.drivers.freenect import FreenectDriver

    driver = FreenectDriver(registered=True)
    try:
        frame = None
        for _ in range(100):
            frame = driver.read(timeout_s=1.0)
            if frame is not None:
                break
    finally:
        driver.close()
    assert frame is not None
    assert frame.depth_mm is not None
    valid = frame.depth_mm[frame.depth_mm > 0]
    assert valid.size > 1000
    assert 400 < np.median(valid) < 10_000


def _fakenect_config(tmp_path: Path, registration: str) -> Path:
    cfg = tmp_path / "config.toml"
    cfg.write_text(
        "[[sensors]]\n"
        'name = "kin"\n'
        'driver = "freenect"\n'
        f'registration = "{registration}"\n'
        "position_m = [0.0, 1.0, 2.5]\n"
        "target_m = [0.0, 0.9, 0.0]\n"
    )
    return cfg


@needs_fakenect
def test_capture_process_plays_a_fakenect_dump_registered_in_software(tmp_path: Path) -> None:
    from kinectd.config import load_config
    from kinectd.geometry.registration import DepthRegistration
    from kinectd.protocol.codec import decode
    from kinectd.protocol.joining import FrameJoiner
    from kinectd.protocol.messages import (
        CalibrationMessage,
        FrameMessage,
        message_from_envelope,
    )
    from kinectd.transport import Transport

    rng = np.random.default_rng(3)
    n = 6
    raws = np.full((n, 480, 640), 700, np.uint16) + rng.integers(0, 50, (n, 480, 640)).astype(
        np.uint16
    )
    raws[:, :, :100] = RAW_NO_READING
    rgbs = rng.integers(0, 256, (n, 480, 640, 3)).astype(np.uint8)
    stamps = [1000 + 33_000 * i for i in range(n)]
    dump = tmp_path / "dump"
    write_dump(dump, raws, rgbs, stamps)
    # fakenect paces by the dump's times: frame 0 plays at once and may reach the subscriber
    # before its subscription does (ZeroMQ's slow joiner); the others follow 1 s later, 0.3 s
    # apart, and must all arrive.
    index = (dump / "INDEX.txt").read_text().splitlines()
    renamed = []
    for name in index:
        kind, t, ts = name[:-4].split("-")
        delay_s = 0.0 if ts == str(stamps[0]) else 1.0
        new = f"{kind}-{float(t) * 30 + delay_s:f}-{ts}{name[-4:]}"
        (dump / name).rename(dump / new)
        renamed.append(new)
    (dump / "INDEX.txt").write_text("\n".join(renamed) + "\n")
    cfg = _fakenect_config(tmp_path, "software")
    endpoint = f"ipc://{tmp_path}/kin.ipc"
    transport = Transport()
    # Since protocol 1.3 the images travel on their own topics, sent before their frame. They
    # are subscribed first: the capture learns subscriptions in order, so no frame it sends
    # after seeing the frames' subscription lacks its images (CI once saw frame 0 without).
    topics = ["depth.kin", "rgb.kin", "calibration.kin", "frame.kin"]
    sub = transport.subscriber([endpoint], topics=topics)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "kinectd",
            "capture",
            "--sensor",
            "kin",
            "--config",
            str(cfg),
            "--endpoint",
            endpoint,
            "--fakenect",
            str(dump),
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        frames: list[FrameMessage] = []
        calibrations: list[CalibrationMessage] = []
        joiner = FrameJoiner()
        # The first message may take long on a loaded machine (python, numpy and OpenCV
        # start); the dump's frames then follow each other 0.3 s apart.
        timeout_s = 120.0
        while len(frames) < n and (parts := sub.recv(timeout_s=timeout_s)) is not None:
            timeout_s = 5.0
            env = decode(parts)
            if env.topic.startswith("calibration."):
                message = message_from_envelope(env)
                assert isinstance(message, CalibrationMessage)
                calibrations.append(message)
            elif (frame := joiner.push(env)) is not None:
                frames.append(frame)
        _, stderr = proc.communicate(timeout=30)
    finally:
        transport.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr  # the end of the dump ends the capture cleanly
    got_stamps = [f.device_ts_us for f in frames]
    assert got_stamps in (stamps, stamps[1:]), stderr
    cal = load_config(cfg).sensors[0].calibration()
    reg = DepthRegistration(cal.depth, cal.rgb, cal.rgb_from_depth)
    by_stamp = {ts: i for i, ts in enumerate(stamps)}
    for frame in frames:
        i = by_stamp[frame.device_ts_us]
        np.testing.assert_array_equal(frame.depth_mm, reg.apply(raw11_to_mm(raws[i])))
        np.testing.assert_array_equal(frame.rgb, rgbs[i])
        np.testing.assert_array_equal(frame.calibration.rgb_from_depth, np.eye(4))
        np.testing.assert_allclose(
            frame.calibration.world_from_sensor,
            cal.world_from_sensor @ np.linalg.inv(cal.rgb_from_depth),
            atol=1e-9,
        )
    assert "gives no skeleton" in stderr
    assert calibrations  # the frames' geometry, also on its own channel
    assert {(c.driver, c.registration) for c in calibrations} == {("freenect", "software")}
    np.testing.assert_array_equal(
        calibrations[0].calibration.world_from_sensor, frames[0].calibration.world_from_sensor
    )
    assert calibrations[0].calibration.depth == cal.rgb


def test_fakenect_refuses_device_registration_with_a_clear_message(tmp_path: Path) -> None:
    cfg = _fakenect_config(tmp_path, "device")
    (tmp_path / "dump").mkdir()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "kinectd",
            "capture",
            "--sensor",
            "kin",
            "--config",
            str(cfg),
            "--fakenect",
            str(tmp_path / "dump"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    assert 'registration = "software"' in proc.stderr
