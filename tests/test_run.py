"""``kinectd run``: the supervisor with real capture processes. One sensor plays a fakenect
dump whose frame file is missing, so Debian's fakenect kills its process with exit(1) each
time; the supervisor must restart it with backoff while the other sensor keeps publishing."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handshake import received
from kinectd.drivers.base import DriverError
from kinectd.drivers.freenect import fakenect_library
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import frame_from_envelope
from kinectd.transport import Transport

# A live pipeline against the wall clock: not beside other tests (./dev test).
pytestmark = pytest.mark.realtime

try:
    fakenect_library()
    HAVE_FAKENECT = True
except DriverError:
    HAVE_FAKENECT = False

needs_fakenect = pytest.mark.skipif(not HAVE_FAKENECT, reason="Debian's libfreenect0.5 missing")


def _setup(tmp_path: Path) -> tuple[Path, Path, str]:
    dump = tmp_path / "dump"
    dump.mkdir()
    (dump / "INDEX.txt").write_text("d-0.000000-1.pgm\nr-0.001000-1.ppm\n")  # files missing
    endpoint = f"ipc://{tmp_path}/k0.ipc"
    cfg = tmp_path / "config.toml"
    cfg.write_text(
        f'[[sensors]]\nname = "k0"\ndriver = "sim"\nendpoint = "{endpoint}"\n'
        "position_m = [0.0, 1.0, 2.5]\ntarget_m = [0.0, 0.9, 0.0]\n"
        f'[[sensors]]\nname = "kin"\ndriver = "freenect"\nendpoint = "ipc://{tmp_path}/kin.ipc"\n'
        "position_m = [2.5, 1.0, 0.0]\ntarget_m = [0.0, 0.9, 0.0]\n"
    )
    return cfg, dump, endpoint


def _start(cfg: Path, dump: Path, log_path: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "kinectd",
            "run",
            "--no-fusion",
            "--config",
            str(cfg),
            "--fakenect",
            f"kin={dump}",
        ],
        stderr=log_path.open("wb"),
    )


def _child_pids(log_text: str) -> set[int]:
    return {int(p) for p in re.findall(r"started \(pid (\d+)", log_text)}


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "\nState:\tZ" in state  # a zombie waiting for init: the process itself has ended


def _wait_gone(pids: set[int], timeout_s: float) -> set[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        alive = {p for p in pids if not _gone(p)}
        if not alive:
            return set()
        time.sleep(0.1)
    return alive


@needs_fakenect
def test_run_restarts_a_capture_that_fakenect_kills_while_the_other_publishes(
    tmp_path: Path,
) -> None:
    cfg, dump, endpoint = _setup(tmp_path)
    log_path = tmp_path / "run.log"
    transport = Transport()
    sub = transport.subscriber([endpoint], topics=["frame.k0"])
    proc = _start(cfg, dump, log_path)
    try:
        seqs: list[int] = []
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            parts = sub.recv(timeout_s=1.0)
            if parts is not None:
                seqs.append(frame_from_envelope(decode(parts)).seq)
            if len(seqs) >= 60 and log_path.read_text().count("capture.kin: exit code 1") >= 2:
                break
        assert proc.poll() is None  # the supervisor is still up
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    finally:
        transport.close()
        if proc.poll() is None:
            proc.kill()
    text = log_path.read_text()
    assert len(seqs) >= 60, text
    # k0 never restarted: one process, its sequence numbers unbroken.
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert text.count("capture.k0: started") == 1
    assert text.count("capture.kin: exit code 1") >= 2, text
    assert "exit code 1" in text
    assert not _wait_gone(_child_pids(text), timeout_s=30.0)  # no orphans


@needs_fakenect
def test_children_end_when_the_supervisor_is_killed(tmp_path: Path) -> None:
    cfg, dump, endpoint = _setup(tmp_path)
    log_path = tmp_path / "run.log"
    transport = Transport()
    sub = transport.subscriber([endpoint], topics=["frame.k0"])
    proc = _start(cfg, dump, log_path)
    try:
        # k0 publishes only after die_with_parent: its first frame says it is armed.
        assert received(sub, 1, timeout_s=60.0)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        transport.close()
        if proc.poll() is None:
            proc.kill()
    pids = _child_pids(log_path.read_text())
    assert pids
    assert not _wait_gone(pids, timeout_s=30.0)


def test_run_starts_a_capture_child_per_sensor_and_the_fusion_worker() -> None:
    from kinectd.config import Config
    from kinectd.services.run import RunOptions, pipeline_children

    options = RunOptions(
        Path("/etc/kinectd/config.toml"),
        fast=True,
        fakenect_dumps={"k2": Path("/d")},
        epoch_ns=123,
    )
    children = pipeline_children(Config(), options, parent_pid=4242)
    names = [c.name for c in children]
    assert names == ["capture.k0", "capture.k1", "capture.k2", "capture.k3", "fusion"]
    assert children[-1].argv[3:] == (
        "fusion",
        "--parent-pid",
        "4242",
        "--config",
        "/etc/kinectd/config.toml",
    )
    no_fusion = pipeline_children(Config(), RunOptions(fusion=False), parent_pid=1)
    assert [c.name for c in no_fusion][-1] == "capture.k3"
    argv = children[2].argv
    assert argv[:6] == (sys.executable, "-m", "kinectd", "capture", "--sensor", "k2")
    assert argv[6:] == (
        "--parent-pid",
        "4242",
        "--config",
        "/etc/kinectd/config.toml",
        "--fast",
        "--epoch-ns",
        "123",
        "--fakenect",
        "/d",
    )
    assert "--fakenect" not in children[0].argv
    from kinectd.validation import ParamError

    expected = r"^--fakenect: expected SENSOR=DUMP for a sensor of the config \(k0, k1, k2, k3\)"
    with pytest.raises(ParamError, match=expected + ", got 'k9'$"):
        pipeline_children(Config(), RunOptions(fakenect_dumps={"k9": Path("/d")}), 1)


def test_freenect_sensors_without_a_serial_take_libfreenects_devices_in_order() -> None:
    from kinectd.config import SensorConfig, SensorDriver
    from kinectd.services.drivers import _unpinned_rank

    def sensor(name: str, driver: SensorDriver, serial: str = "") -> SensorConfig:
        return SensorConfig(
            name=name, driver=driver, serial=serial, position_m=(0, 1, 2), target_m=(0, 1, 0)
        )

    rig = [
        sensor("a", SensorDriver.SIM),
        sensor("b", SensorDriver.FREENECT),
        sensor("c", SensorDriver.FREENECT, serial="A00362A11234567A"),
        sensor("d", SensorDriver.FREENECT),
    ]
    assert [_unpinned_rank(rig, i) for i in (1, 3)] == [0, 1]
