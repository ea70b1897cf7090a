"""A port held by another program: the capture or fusion process exits with one line naming
the endpoint and EXIT_CANNOT_BIND, and ``kinectd run``'s supervisor gives up on it after a
bounded number of attempts while its siblings run on. Real sockets hold the ports."""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from kinectd.clock import SystemClock
from kinectd.config import load_config
from kinectd.services.run import RunOptions, pipeline_children
from kinectd.services.supervisor import (
    EXIT_CANNOT_BIND,
    ChildSpec,
    ChildState,
    Supervisor,
    SupervisorParams,
)
from kinectd.transport import Transport


@pytest.fixture
def held_port() -> Iterator[int]:
    """A loopback TCP port another program (this test) is listening on."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    sock.listen()
    try:
        yield sock.getsockname()[1]
    finally:
        sock.close()


def _config(tmp_path: Path, k1_endpoint: str, service: str = "") -> Path:
    path = tmp_path / "config.toml"
    path.write_text(
        f'[[sensors]]\nname = "k0"\ndriver = "sim"\nendpoint = "ipc://{tmp_path}/k0"\n'
        "position_m = [0.0, 1.0, 2.5]\ntarget_m = [0.0, 0.9, 0.0]\n"
        f'[[sensors]]\nname = "k1"\ndriver = "sim"\nendpoint = "{k1_endpoint}"\n'
        "position_m = [2.5, 1.0, 0.0]\ntarget_m = [0.0, 0.9, 0.0]\n"
        f'[service]\ncontrol_endpoint = "ipc://{tmp_path}/control"\n{service}'
    )
    return path


def _kinectd(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "kinectd", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_a_capture_whose_port_is_taken_exits_with_one_line_naming_it(
    tmp_path: Path, held_port: int
) -> None:
    endpoint = f"tcp://127.0.0.1:{held_port}"
    cfg = _config(tmp_path, endpoint)
    done = _kinectd("capture", "--sensor", "k1", "--config", str(cfg))
    assert done.returncode == EXIT_CANNOT_BIND, done.stderr
    assert "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert f"capture k1: cannot bind {endpoint}: Address already in use" in lines[0]


def test_a_fusion_worker_whose_port_is_taken_exits_with_one_line_naming_it(
    tmp_path: Path, held_port: int
) -> None:
    endpoint = f"tcp://127.0.0.1:{held_port}"
    cfg = _config(tmp_path, f"ipc://{tmp_path}/k1", service=f'skeleton_endpoint = "{endpoint}"\n')
    done = _kinectd("fusion", "--config", str(cfg))
    assert done.returncode == EXIT_CANNOT_BIND, done.stderr
    assert "Traceback" not in done.stderr
    assert f"fusion: cannot bind {endpoint}: Address already in use" in done.stderr


FAST = SupervisorParams(
    backoff_initial_s=0.05, backoff_max_s=0.2, stop_timeout_s=5.0, poll_interval_s=0.02
)


def test_supervisor_gives_up_after_bind_attempts_and_keeps_the_sibling(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger="kinectd.services.supervisor")
    specs = [
        ChildSpec("capture.k1", (sys.executable, "-c", f"raise SystemExit({EXIT_CANNOT_BIND})")),
        ChildSpec("capture.k0", (sys.executable, "-c", "import time; time.sleep(60)")),
    ]
    params = SupervisorParams(**{**FAST.__dict__, "bind_attempts": 3})
    sup = Supervisor(specs, SystemClock(), params)
    deadline = time.monotonic() + 30.0
    sup.run(lambda: sup.failed() == ["capture.k1"] or time.monotonic() > deadline)
    k1, k0 = sup.status()
    assert k1.state is ChildState.FAILED
    assert k1.starts == 3  # bounded: never started again
    assert k1.last_exit == f"cannot bind its endpoint (exit code {EXIT_CANNOT_BIND})"
    assert k0.starts == 1  # the sibling ran on, untouched
    assert "capture.k1: cannot bind its endpoint" in caplog.text
    assert "giving up on it" in caplog.text


def test_supervisor_returns_when_every_child_finished_or_failed() -> None:
    specs = [
        ChildSpec("bad", (sys.executable, "-c", f"raise SystemExit({EXIT_CANNOT_BIND})")),
        ChildSpec("done", (sys.executable, "-c", "pass")),
    ]
    params = SupervisorParams(**{**FAST.__dict__, "bind_attempts": 2})
    sup = Supervisor(specs, SystemClock(), params)
    deadline = time.monotonic() + 30.0
    sup.run(lambda: time.monotonic() > deadline)  # returns by itself, long before
    assert time.monotonic() < deadline
    assert [s.state for s in sup.status()] == [ChildState.FAILED, ChildState.STOPPED]
    assert sup.failed() == ["bad"]


@pytest.mark.realtime  # a live sim capture beside it
def test_run_gives_up_on_a_capture_that_cannot_bind_while_its_sibling_publishes(
    tmp_path: Path, held_port: int, caplog: pytest.LogCaptureFixture
) -> None:
    """The real children of ``kinectd run`` (pipeline_children): k1's port is held."""
    caplog.set_level(logging.INFO, logger="kinectd.services.supervisor")
    cfg_path = _config(tmp_path, f"tcp://127.0.0.1:{held_port}")
    cfg = load_config(cfg_path)
    children = pipeline_children(cfg, RunOptions(cfg_path, fusion=False), os.getpid())
    params = SupervisorParams(**{**FAST.__dict__, "bind_attempts": 2})
    sup = Supervisor(children, SystemClock(), params)
    transport = Transport()
    frames_k0 = 0
    try:
        sub = transport.subscriber([f"ipc://{tmp_path}/k0"], topics=["frame.k0"])

        def done() -> bool:
            nonlocal frames_k0
            while sub.recv(timeout_s=0.0) is not None:
                frames_k0 += 1
            return (frames_k0 >= 3 and bool(sup.failed())) or time.monotonic() > deadline

        deadline = time.monotonic() + 60.0
        sup.run(done)
    finally:
        transport.close()
    k0, k1 = sup.status()
    assert k1.state is ChildState.FAILED, caplog.text
    assert k1.starts == 2
    assert frames_k0 >= 3  # the sibling published all along
    assert k0.starts == 1
    assert "capture.k1: cannot bind its endpoint" in caplog.text
