"""CPU cost of one capture process publishing 640x480 depth + RGB at 30 fps.

Simulates a recording of one sensor (depth, RGB, skeleton), starts ``kinectd capture`` on it
with the replay driver at the recorded pace (a real process, publishing on tcp loopback to a
subscriber in this process), and reads the child's CPU time from /proc each second. Reports
the median per-second CPU use in cores and the delivered frame rate, without and with the
capture process's software depth-to-RGB registration (same run, same recording).

Usage: python bench/capture.py [--seconds S]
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

from kinectd.config import Config
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.transport import Subscriber, Transport

CONFIG = """
[[sensors]]
name = "k0"
driver = "replay"
registration = "{registration}"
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
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rec = folder / "one.mcap"
        run_simulate(
            SimulateRequest("builtin:walk_circle", rec, seconds=args.seconds + 4, sensors=1),
            Config(),
        )
        print(f"{os.cpu_count()} cores")
        for registration in ("none", "software"):
            (folder / "config.toml").write_text(CONFIG.format(registration=registration))
            samples, fps = _run_capture(folder, rec, args.seconds)
            print(
                f"registration {registration}: capture process median "
                f"{statistics.median(samples):.3f} cores (max {max(samples):.3f}) over "
                f"{len(samples)} s, {fps:.1f} frames/s received "
                "(640x480 depth + RGB + player mask + skeleton)"
            )
    return 0


def _run_capture(folder: Path, rec: Path, seconds: float) -> tuple[list[float], float]:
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
    sub = transport.subscriber([endpoint], topics=["frame."])
    try:
        samples, frames, elapsed_s = _measure(child.pid, sub, seconds)
    finally:
        child.terminate()
        child.wait(timeout=20)
        transport.close()
    return samples, frames / elapsed_s


def _measure(pid: int, sub: Subscriber, seconds: float) -> tuple[list[float], int, float]:
    while sub.recv(timeout_s=5.0) is None:  # wait for the first frame: start-up excluded
        pass
    while sub.recv(timeout_s=0.0) is not None:  # and whatever queued up meanwhile
        pass
    samples, frames = [], 0
    last_wall, last_cpu = time.monotonic(), _cpu_s(pid)
    start = last_wall
    end = last_wall + seconds
    while time.monotonic() < end:
        if sub.recv(timeout_s=0.1) is not None:
            frames += 1
        now = time.monotonic()
        if now - last_wall >= 1.0:
            cpu = _cpu_s(pid)
            samples.append((cpu - last_cpu) / (now - last_wall))
            last_wall, last_cpu = now, cpu
    return samples, frames, time.monotonic() - start


if __name__ == "__main__":
    sys.exit(main())
