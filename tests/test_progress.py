"""Progress of the offline commands: the work reports units that add up to its total, and
the command line draws a bar on a terminal only."""

from __future__ import annotations

import fcntl
import os
import pty
import select
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import numpy as np
import pytest

from kinectd.cli import main
from kinectd.config import Config
from kinectd.fusion.params import FusionParams
from kinectd.offline.fuse import FuseRequest, run_fuse
from kinectd.offline.importers import ImportedTake, SensorTrack, write_take
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.progress import Ticker, terminal_progress
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1


class Recorder:
    """A Progress that keeps what it was told."""

    def __init__(self) -> None:
        self.starts: list[tuple[int | None, str]] = []
        self.advances: list[int] = []

    def start(self, total: int | None, unit: str) -> None:
        self.starts.append((total, unit))

    def advance(self, units: int) -> None:
        self.advances.append(units)


@pytest.fixture(scope="module")
def short_take(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recorder, int]:
    """A 0.5 s take of two sensors, simulated with a Recorder: (path, recorder, captures)."""
    out = tmp_path_factory.mktemp("progress") / "punches.mcap"
    recorder = Recorder()
    result = run_simulate(
        SimulateRequest("builtin:punches", out, seconds=0.5, sensors=2, seed=2, with_rgb=False),
        Config(),
        progress=recorder,
    )
    return out, recorder, result.captures


def test_ticker_advances_add_up_to_the_total_and_never_go_back() -> None:
    recorder = Recorder()
    ticker = Ticker(recorder, 10, "ms")
    for done in (2, 1, 5, 40):
        ticker.at(done)
    ticker.finish()
    assert recorder.starts == [(10, "ms")]
    assert recorder.advances == [2, 3, 5]
    Ticker(None, 3, "frames").add()  # nobody watching: a no-op


def test_simulate_reports_simulated_milliseconds_adding_up_to_the_take(
    short_take: tuple[Path, Recorder, int],
) -> None:
    _, recorder, captures = short_take
    ((total, unit),) = recorder.starts
    assert unit == "ms"
    assert total is not None
    assert 450 <= total <= 500
    assert sum(recorder.advances) == total
    assert all(a > 0 for a in recorder.advances)
    assert len(recorder.advances) > 10
    assert captures > 20


def test_fuse_counts_every_frame_set(
    short_take: tuple[Path, Recorder, int], tmp_path: Path
) -> None:
    recorder = Recorder()
    result = run_fuse(
        FuseRequest(short_take[0], tmp_path / "f.mcap", FusionParams(), baselines=False),
        None,
        progress=recorder,
    )
    assert recorder.starts == [(None, "frame sets")]  # not known before reading the file
    assert sum(recorder.advances) == result.frame_sets > 10


def test_import_counts_every_frame_against_its_total(tmp_path: Path) -> None:
    j = KINECT_V1.num_joints
    track = SensorTrack(
        (np.arange(7) * 33_333_333).astype(np.int64),
        np.zeros((7, j, 3)),
        np.full((7, j), TrackingState.TRACKED, dtype=np.uint8),
    )
    recorder = Recorder()
    written = write_take(
        ImportedTake("test", "none", {"a": track, "b": track}), tmp_path / "t.mcap", recorder
    )
    assert recorder.starts == [(14, "frames")]
    assert sum(recorder.advances) == written == 14


def test_no_bar_without_a_terminal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with terminal_progress("x") as progress:
        assert progress is None  # pytest's stderr is no terminal
    out = tmp_path / "t.mcap"
    args = ["simulate", "--motion", "builtin:punches", "--seconds", "0.3", "--sensors", "2"]
    assert main([*args, "--no-rgb", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "\r" not in captured.err
    assert "ms/s" not in captured.err
    assert "%|" not in captured.err
    assert captured.out.startswith(f"{out}: ")


def _run_on_a_terminal(argv: list[str], timeout_s: float = 60.0) -> tuple[int, str, str]:
    """Run ``python -m kinectd ARGV`` with stderr on a pseudo-terminal: (code, stdout, tty)."""
    master, slave = pty.openpty()
    # A new pseudo-terminal is 0 columns wide; a terminal window is not.
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinectd", *argv],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=slave,
    )
    os.close(slave)
    seen = bytearray()
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    chunk = os.read(master, 4096)
                except OSError:  # EIO: the child closed the terminal
                    break
                if not chunk:
                    break
                seen += chunk
            elif proc.poll() is not None:
                break
        code = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
    assert proc.stdout is not None
    return code, proc.stdout.read().decode(), seen.decode(errors="replace")


def test_a_terminal_gets_a_bar_that_reaches_the_end(tmp_path: Path) -> None:
    out = tmp_path / "t.mcap"
    code, stdout, tty = _run_on_a_terminal(
        ["simulate", "--motion", "builtin:punches", "--seconds", "0.3", "--sensors", "2",
         "--no-rgb", "--out", str(out)]
    )  # fmt: skip
    assert code == 0, tty
    assert "simulate" in tty, tty
    assert "100%" in tty, tty
    assert " ms" in tty, tty
    assert "\r" in tty  # redrawn in place
    assert stdout.startswith(f"{out}: ")  # the result still goes to stdout, without the bar
    assert "%" not in stdout
