"""CPU cost of one capture process publishing 640x480 depth + RGB at 30 fps.

Simulates a recording of one sensor (depth, RGB, skeleton), starts ``kinectd capture`` on it
with the replay driver at the recorded pace (a real process, publishing on tcp loopback to a
subscriber in this process), and reads the child's CPU time from /proc each second. Reports
the median per-second CPU use in cores and the delivered frame rate, without and with the
capture process's software depth-to-RGB registration (same run, same recording). With
``--skeleton``, also with the BlazePose tracker as the skeleton source (``skeleton =
"blazepose"``, the tracker extra) on every frame, every 2nd and every 3rd, with the
tracker's own cost as the capture status reports it.

Usage: python bench/capture.py [--seconds S] [--skeleton]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from kinectd.config import Config
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.codec import decode
from kinectd.transport import Subscriber, Transport

CONFIG = """
[[sensors]]
name = "k0"
driver = "replay"
registration = "{registration}"
skeleton = "{skeleton}"
skeleton_every = {every}
position_m = [0.0, 1.0, 2.5]
target_m = [0.0, 0.9, 0.0]
"""


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])  # utime + stime
    return ticks / os.sysconf("SC_CLK_TCK")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--skeleton", action="store_true", help="also the BlazePose tracker")
    args = p.parse_args()
    variants = [("none", "driver", 1), ("software", "driver", 1)]
    if args.skeleton:
        variants += [("none", "blazepose", every) for every in (1, 2, 3)]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rec = folder / "one.mcap"
        run_simulate(
            SimulateRequest("builtin:walk_circle", rec, seconds=args.seconds + 4, sensors=1),
            Config(),
        )
        print(f"{os.cpu_count()} cores")
        for registration, skeleton, every in variants:
            text = CONFIG.format(registration=registration, skeleton=skeleton, every=every)
            (folder / "config.toml").write_text(text)
            samples, fps, tracker = _run_capture(folder, rec, args.seconds)
            label = f"registration {registration}, skeleton {skeleton}" + (
                f" every {every}" if skeleton == "blazepose" else ""
            )
            print(
                f"{label}: capture process median {statistics.median(samples):.3f} cores "
                f"(max {max(samples):.3f}) over {len(samples)} s, {fps:.1f} frames/s received "
                "(640x480 depth + RGB + player mask + skeleton)"
                + (f"; tracker {tracker}" if tracker else "")
            )
    return 0


def _run_capture(folder: Path, rec: Path, seconds: float) -> tuple[list[float], float, str]:
    endpoint = "tcp://127.0.0.1:5599"
    child = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "kinectd",
            "capture",
            "--sensor",
            "k0",
            "--config",
            str(folder / "config.toml"),
            "--recording",
            str(rec),
            "--endpoint",
            endpoint,
            "--once",
        ]
    )
    transport = Transport()
    sub = transport.subscriber([endpoint], topics=["frame.", "status."])
    try:
        samples, frames, elapsed_s, status = _measure(child.pid, sub, seconds)
    finally:
        child.terminate()
        child.wait(timeout=20)
        transport.close()
    tracker = status.get("tracker")
    summary = (
        f"{tracker['frames']} runs, {tracker['cost_ms']['p50']} ms median, "
        f"{tracker['cost_ms']['p90']} ms p90 per run, {tracker['no_person']} without a person"
        if tracker
        else ""
    )
    return samples, frames / elapsed_s, summary


def _measure(
    pid: int, sub: Subscriber, seconds: float
) -> tuple[list[float], int, float, dict[str, Any]]:
    """Per-second CPU (cores), frames received, the time taken, the last status header."""
    while not _is_frame(sub.recv(timeout_s=30.0)):  # the first frame: start-up excluded
        pass
    while sub.recv(timeout_s=0.0) is not None:  # and whatever queued up meanwhile
        pass
    samples, frames, status = [], 0, {}
    last_wall, last_cpu = time.monotonic(), _cpu_s(pid)
    start = last_wall
    end = last_wall + seconds
    while time.monotonic() < end:
        parts = sub.recv(timeout_s=0.1)
        if _is_frame(parts):
            frames += 1
        elif parts is not None:
            status = decode(parts).header
        now = time.monotonic()
        if now - last_wall >= 1.0:
            cpu = _cpu_s(pid)
            samples.append((cpu - last_cpu) / (now - last_wall))
            last_wall, last_cpu = now, cpu
    return samples, frames, time.monotonic() - start, status


def _is_frame(parts: list[bytes] | None) -> bool:
    return parts is not None and parts[0].startswith(b"frame.")


if __name__ == "__main__":
    sys.exit(main())
