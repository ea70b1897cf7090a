"""What a stalled subscriber costs a capture process: RSS with a SUB socket that never reads.

Starts a real ``kinectd capture`` of a simulated sensor (640 x 480 depth + RGB, 30 fps) on a
loopback TCP endpoint, and two subscribers: one that reads the status (to count the frames
published) and one subscribed to ``frame.`` that never reads (RCVHWM 1, SO_RCVBUF 64 KiB:
its own queue and kernel buffer hold next to nothing, so the frames pile up in the capture
process, up to its send high-water mark). The capture's RSS is read from /proc when it has
published ``--baseline`` frames and again at ``--frames``; then the stalled subscriber reads
what was queued for it (the frames before the first seq gap).

Each run is repeated with the capture's PUB high-water mark patched (``--hwm``, default 4:
today's CAPTURE_HWM, and 100: the value before it), and once without a stalled subscriber.

Usage: python bench/stalled_subscriber.py [--hwm 4 100] [--frames 300] [--baseline 30]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from kinectd.protocol.codec import decode
from kinectd.transport import Subscriber, Transport

CAPTURE = """
import sys
import kinectd.services.capture as capture
capture.CAPTURE_HWM = int(sys.argv[1])
from kinectd.cli import main
sys.exit(main(sys.argv[2:]))
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rss_mb(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) of ``pid`` in MB."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        fields[key] = value
    return int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024


def queued_before_gap(seqs: list[int]) -> int:
    for i in range(1, len(seqs)):
        if seqs[i] != seqs[i - 1] + 1:
            return i
    return len(seqs)


def run(hwm: int, stalled: bool, frames: int, baseline: int) -> dict[str, float]:
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    transport = Transport()
    try:
        status = transport.subscriber([endpoint], topics=["status.capture"])
        stall = (
            transport.subscriber([endpoint], topics=["frame."], hwm=1, kernel_buffer_bytes=65536)
            if stalled
            else None
        )
        with tempfile.TemporaryDirectory() as folder:
            cfg = Path(folder) / "config.toml"
            cfg.write_text(
                f'[[sensors]]\nname = "k0"\ndriver = "sim"\nendpoint = "{endpoint}"\n'
                "position_m = [0.0, 1.0, 2.5]\ntarget_m = [0.0, 0.9, 0.0]\n"
            )
            argv = [sys.executable, "-c", CAPTURE, str(hwm), "capture", "--sensor", "k0"]
            proc = subprocess.Popen([*argv, "--config", str(cfg)], stderr=subprocess.DEVNULL)
            try:
                out = measure(proc.pid, status, frames, baseline)
                if stall is not None:
                    seqs: list[int] = []
                    while (parts := stall.recv(timeout_s=0.5)) is not None and len(seqs) < 400:
                        seqs.append(int(decode(parts).header["seq"]))
                    out["queued_frames"] = queued_before_gap(seqs)
            finally:
                proc.terminate()
                proc.wait(timeout=20)
    finally:
        transport.close()
    return out


def measure(pid: int, status: Subscriber, frames: int, baseline: int) -> dict[str, float]:
    out: dict[str, float] = {}
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        parts = status.recv(timeout_s=1.0)
        if parts is None:
            continue
        published = int(decode(parts).header["frames"])
        if "baseline_rss_mb" not in out and published >= baseline:
            out["baseline_rss_mb"] = rss_mb(pid)[0]
        if published >= frames:
            out["rss_mb"], out["peak_rss_mb"] = rss_mb(pid)
            out["frames"] = published
            return out
    raise RuntimeError("the capture did not publish enough frames in 120 s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hwm", type=int, nargs="+", default=[4, 100])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--baseline", type=int, default=30)
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores; RSS of the capture process (MB)")
    print("hwm | stalled | RSS at baseline | RSS at end | peak | growth | frames queued")
    for hwm in args.hwm:
        for stalled in (False, True) if hwm == args.hwm[0] else (True,):
            r = run(hwm, stalled, args.frames, args.baseline)
            growth = r["rss_mb"] - r["baseline_rss_mb"]
            queued = r.get("queued_frames", "-")
            print(
                f"{hwm} | {'yes' if stalled else 'no'} | {r['baseline_rss_mb']:.1f} | "
                f"{r['rss_mb']:.1f} | {r['peak_rss_mb']:.1f} | {growth:+.1f} | {queued}"
            )


if __name__ == "__main__":
    main()
