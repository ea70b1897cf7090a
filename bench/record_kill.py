"""What a kill -9 of ``kinectd record`` loses, and what fsync costs.

A real ``kinectd record`` subscribes to a bus this script publishes on (an ipc socket) at
30 Hz per stream: ``skeleton`` kind, one ``skeleton.unified`` per tick (a skeleton-only
recording); ``full`` kind, one ``frame.<sensor>`` with 640x480 depth and RGB per sensor
plus the skeleton per tick. Once the recorder's first chunk is on disk (it is subscribed
and writing), publishing goes on for ``--record-s`` seconds, then the recorder gets SIGKILL
right after a publish. The file is read back (it has no summary: a truncated recording):

- lost_s: host stamp of the newest message published before the kill minus that of the
  newest message readable in the file (what the kill cost, in seconds of the bus);
- gaps: messages missing between the first and the newest recorded ones (should be 0).

``--fsync`` also measures an fsync after every chunk of a skeleton-only and a full stream
written straight with RecordingWriter (the cost a periodic fsync would add).

Usage: python bench/record_kill.py [--runs 5] [--record-s 3] [--sensors 2] [--fsync]
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from kinectd.fusion.types import SensorCalibration, SkeletonFlag, Terms, UnifiedSkeleton
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import (
    FrameMessage,
    FusedFrame,
    SkeletonMessage,
    encode_frame,
    encode_skeleton,
)
from kinectd.recording.mcap_file import RecordingWriter, read_recording
from kinectd.transport import Transport

RATE_HZ = 30.0
JOINTS = 20
HWM = 1000
FIRST_CHUNK_TIMEOUT_S = 60.0


class Kind(Enum):
    SKELETON = "skeleton"
    FULL = "full"


@dataclass(frozen=True)
class Trial:
    kind: Kind
    published: int
    recorded: int
    lost_s: float
    gaps: int
    file_bytes: int


def skeleton_parts(seq: int, stamp_ns: int) -> list[bytes]:
    rng = np.random.default_rng(seq)
    quats = rng.normal(size=(JOINTS, 4))
    skeleton = UnifiedSkeleton(
        timestamp_us=stamp_ns // 1000,
        positions_m=rng.normal(size=(JOINTS, 3)),
        orientations_xyzw=quats / np.linalg.norm(quats, axis=1, keepdims=True),
        states=np.full(JOINTS, 2, dtype=np.uint8),
        source=np.zeros(JOINTS, dtype=np.int16),
        weights=np.ones((JOINTS, 1)),
        joint_flags=np.zeros(JOINTS, dtype=np.uint8),
        flags=SkeletonFlag(0),
        sensors=("k0",),
        facing=("k0",),
        heading_world=np.array([0.0, 0.0, 1.0]),
        terms=Terms(phi=1.0, psi=0.0, omega=0.0, f=1.0),
    )
    message = SkeletonMessage(
        method="unified",
        seq=seq,
        host_ts_ns=stamp_ns,
        latency_ns=0,
        fused=(FusedFrame("k0", seq, stamp_ns),),
        skeleton=skeleton,
    )
    return encode_skeleton(message)


class Images:
    """A few depth + RGB pairs per sensor, smooth with noise (compressible like real ones)."""

    def __init__(self, sensors: int, variants: int = 4) -> None:
        rng = np.random.default_rng(7)
        yy, xx = np.mgrid[0:480, 0:640]
        self._pairs = [
            [
                (
                    (1500 + 3 * xx + 2 * yy + rng.integers(0, 40, size=xx.shape)).astype(np.uint16),
                    rng.integers(0, 256, size=(480, 640, 3), dtype=np.uint8) // 8 * 8,
                )
                for _ in range(variants)
            ]
            for _ in range(sensors)
        ]

    def frame_parts(self, sensor: int, seq: int, stamp_ns: int) -> list[bytes]:
        depth, rgb = self._pairs[sensor][seq % len(self._pairs[sensor])]
        message = FrameMessage(
            sensor=f"k{sensor}",
            seq=seq,
            frame_index=seq,
            device_ts_us=(stamp_ns // 1000) % 2**32,
            host_ts_ns=stamp_ns,
            wall_ts_ns=time.time_ns(),
            joints_m=np.zeros((JOINTS, 3), dtype=np.float32),
            states=np.full(JOINTS, 2, dtype=np.uint8),
            calibration=SensorCalibration(),
            depth_mm=depth,
            rgb=rgb,
        )
        return encode_frame(message)


def _has_a_chunk(path: Path) -> bool:
    try:
        return next(iter(read_recording(path)), None) is not None
    except (OSError, ValueError):
        return False  # not created yet, or not even its header yet


def _tick_parts(kind: Kind, images: Images | None, sensors: int, seq: int) -> Iterator[list[bytes]]:
    stamp = time.monotonic_ns()
    if kind is Kind.FULL and images is not None:
        for s in range(sensors):
            yield images.frame_parts(s, seq, stamp)
    yield skeleton_parts(seq, stamp)


def kill_trial(
    kind: Kind,
    folder: Path,
    record_s: float = 3.0,
    sensors: int = 2,
    compression: str = "zstd",
) -> Trial:
    """One recorder killed after ``record_s`` of recording ``kind`` (module docstring)."""
    endpoint = f"ipc://{folder}/bus-{kind.value}"
    out = folder / f"killed-{kind.value}.mcap"
    images = Images(sensors) if kind is Kind.FULL else None
    transport = Transport()
    recorder: subprocess.Popen[bytes] | None = None
    try:
        publisher = transport.publisher(endpoint, hwm=HWM)
        recorder = subprocess.Popen(
            [
                *(sys.executable, "-m", "kinectd", "record", "--endpoint", endpoint),
                *("--out", str(out), "--compression", compression),
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
        )
        published: dict[tuple[str, int], int] = {}
        seq, newest_ns = 0, 0
        next_tick = time.monotonic()
        writing_since: float | None = None
        deadline = time.monotonic() + FIRST_CHUNK_TIMEOUT_S
        while True:
            for parts in _tick_parts(kind, images, sensors, seq):
                publisher.send(parts)
                newest_ns = decode(parts).header["host_ts_ns"]
                published[(parts[0].decode(), seq)] = newest_ns
            seq += 1
            now = time.monotonic()
            if writing_since is None and seq % 10 == 0 and _has_a_chunk(out):
                writing_since = now  # handshake: subscribed, and chunks reach the disk
            if writing_since is not None and now - writing_since >= record_s:
                break
            if now > deadline + record_s:
                break  # a recorder that never writes a chunk: the kill shows what it lost
            if recorder.poll() is not None:
                raise RuntimeError(f"kinectd record exited with {recorder.returncode}")
            next_tick += 1.0 / RATE_HZ
            time.sleep(max(0.0, next_tick - time.monotonic()))
        recorder.send_signal(signal.SIGKILL)
        recorder.wait()
    finally:
        if recorder is not None and recorder.poll() is None:
            recorder.kill()
            recorder.wait()
        transport.close()
    return _trial(kind, out, published, newest_ns)


def _trial(kind: Kind, out: Path, published: dict[tuple[str, int], int], newest_ns: int) -> Trial:
    try:
        got = [(m.topic, decode(m.parts).header) for m in read_recording(out)]
    except ValueError:
        got = []  # not even the header reached the disk
    recorded_ns = max((h["host_ts_ns"] for _, h in got), default=min(published.values()))
    by_topic: dict[str, list[int]] = {}
    for topic, header in got:
        by_topic.setdefault(topic, []).append(int(header["seq"]))
    gaps = sum(seqs[-1] - seqs[0] + 1 - len(set(seqs)) for seqs in by_topic.values())
    return Trial(
        kind=kind,
        published=len(published),
        recorded=len(got),
        lost_s=(newest_ns - recorded_ns) / 1e9,
        gaps=gaps,
        file_bytes=out.stat().st_size if out.exists() else 0,
    )


# ---------------------------------------------------------------- fsync cost


def fsync_cost_ms(kind: Kind, folder: Path, seconds: float, sensors: int) -> list[float]:
    """Milliseconds of one fsync after each 0.5 s chunk of ``kind`` written at 30 Hz
    (written as fast as it goes, stamped as if at 30 Hz)."""
    images = Images(sensors) if kind is Kind.FULL else None
    path = folder / f"fsync-{kind.value}.mcap"
    costs: list[float] = []
    period_ns = round(1e9 / RATE_HZ)
    with RecordingWriter(path, max_chunk_span_ns=500_000_000) as writer:
        for seq in range(round(seconds * RATE_HZ)):
            stamp = seq * period_ns
            parts_list = [skeleton_parts(seq, stamp)]
            if images is not None:
                parts_list += [images.frame_parts(s, seq, stamp) for s in range(sensors)]
            for parts in parts_list:
                writer.write(parts, stamp)
            if seq % round(RATE_HZ / 2) == 0:
                writer.flush()
                t0 = time.perf_counter()
                writer.sync()
                costs.append((time.perf_counter() - t0) * 1e3)
    return costs


def _summary(values: list[float]) -> str:
    return f"median {statistics.median(values):.3f}, worst {max(values):.3f} (n={len(values)})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--record-s", type=float, default=3.0)
    parser.add_argument("--sensors", type=int, default=2, help="depth+RGB streams (full kind)")
    parser.add_argument("--fsync", action="store_true", help="also measure fsync per chunk")
    parser.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    args = parser.parse_args()
    logging.getLogger("kinectd.recording").setLevel(logging.ERROR)  # truncated: expected
    print(
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; {args.runs} runs per "
        f"kind, {args.record_s} s recorded, {args.compression}"
    )
    with tempfile.TemporaryDirectory(prefix="record-kill-", dir=Path.cwd()) as tmp:
        folder = Path(tmp)
        for kind in Kind:
            trials = [
                kill_trial(kind, folder, args.record_s, args.sensors, args.compression)
                for _ in range(args.runs)
            ]
            for t in trials:
                print(
                    f"  {kind.value:8} published {t.published:5} recorded {t.recorded:5} "
                    f"lost {t.lost_s:.3f} s gaps {t.gaps} file {t.file_bytes / 1e6:.1f} MB"
                )
            print(f"{kind.value}: lost s: {_summary([t.lost_s for t in trials])}")
        if args.fsync:
            for kind in Kind:
                costs = fsync_cost_ms(kind, folder, 10.0, args.sensors)
                print(f"fsync per 0.5 s chunk, {kind.value}: ms {_summary(costs)}")


if __name__ == "__main__":
    main()
