"""The live pipeline's cost and latency: ``kinectd run`` with N replaying sensors at 30 fps.

For each rig size N (default 4 and 8): simulates a take of N Kinect v1 sensors on a ring
(640x480 depth + RGB + player mask + skeleton; one lz4 file per sensor), starts
``kinectd run`` (the supervisor, N capture processes replaying the take in a loop at its
recorded pace, the fusion worker) over ipc sockets, and subscribes to ``skeleton.unified``
here. After a warm-up it measures, over ``--seconds``:

- the total CPU of all the pipeline's processes (utime + stime from /proc), in cores;
- latency: this subscriber's receive time minus the host stamp of the newest capture the
  skeleton fused (same host, same monotonic clock): capture -> sync -> fusion -> subscriber;
- skeletons per second, and the share of sets holding every sensor (from ``status``);
- the bytes per second into the fusion worker's inbox (``status`` ``inbox.bytes``);
- the medians of each skeleton's stages (its stage stamps, ``kinectd.services.stages``:
  capture, transport, matcher wait, fuse, publish, their sum end to end) and of the hop from
  its publication to this subscriber (delivery).

Usage: python bench/pipeline.py [--sensors 4 8] [--seconds 20] [--take-seconds 6] [--json OUT]
Prints medians / percentiles with the machine's core count.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kinectd.client import Controller, Subscriber
from kinectd.config import Config, ring_sensors
from kinectd.config_dump import dump_config
from kinectd.fusion.params import NormalCloud
from kinectd.offline.simulate import SimulateRequest, run_simulate, split_paths
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import SkeletonMessage, frame_from_envelope
from kinectd.recording.mcap_file import Compression, read_recording
from kinectd.services.health import percentiles_ms
from kinectd.services.run import replaying
from kinectd.services.stages import END_TO_END, STAGES, stage_durations_ns, summary_ms
from kinectd.sim.rig import sensor_names
from kinectd.transport import Transport

WARM_UP_S = 4.0
# 16 capture processes and the worker start slowly on two busy cores, and a worker flooded
# with full frames answers its control socket late: bounded waits, not fixed sleeps.
FIRST_SKELETON_S = 120.0
STATUS_TIMEOUT_S = 30.0


def _tree(pid: int) -> list[int]:
    out = [pid]
    for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split():
        out += _tree(int(child))
    return out


def _cpu_s(pids: list[int]) -> float:
    total = 0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except FileNotFoundError:
            continue
        total += int(fields[11]) + int(fields[12])
    return total / os.sysconf("SC_CLK_TCK")


def _stage_medians_ms(rows: list[dict[str, int]], delivery_ns: list[int]) -> dict[str, Any]:
    """The median of each stage, of their sum (end to end) and of the delivery, in ms."""
    medians = {name: v["p50"] for name, v in summary_ms(rows).items()}
    return {**medians, "delivery": percentiles_ms(delivery_ns)["p50"], "skeletons": len(rows)}


@dataclass
class _Window:
    """What the subscriber saw of one rig in the measured window."""

    sensors: int
    latencies_ms: list[float] = field(default_factory=list)
    complete_ms: list[float] = field(default_factory=list)  # sets every sensor completed
    stage_rows: list[dict[str, int]] = field(default_factory=list)  # stamped skeletons' stages
    delivery_ns: list[int] = field(default_factory=list)  # its publication -> receipt here
    frames_published: int = 0  # frame.<sensor> messages the captures sent in the window

    def add(self, m: SkeletonMessage | None) -> None:
        if m is None:
            return
        received_ns = time.monotonic_ns()
        newest_ns = max(f.host_ts_ns for f in m.fused)
        self.latencies_ms.append((received_ns - newest_ns) / 1e6)
        durations = None if m.stages is None else stage_durations_ns(m.stages)
        if m.stages is not None and durations is not None:
            self.stage_rows.append(durations)
            self.delivery_ns.append(received_ns - m.stages.published_ns)
        if len(m.fused) == self.sensors:
            self.complete_ms.append(self.latencies_ms[-1])


def _take_complete_share(files: list[Path]) -> float:
    """The share of the take's frame slots in which every sensor has a frame: the ceiling of
    complete sets (the simulated sensors drop ~1.5 % of frames, as a Kinect does). A
    simulated sensor's frame index counts periods from the take's start (its phase is under
    one period), so index k of every sensor is one slot."""
    indexes = [
        {frame_from_envelope(decode(r.parts)).frame_index for r in read_recording(f, ["frame."])}
        for f in files
    ]
    slots = set().union(*indexes)
    return sum(all(k in i for i in indexes) for k in slots) / max(len(slots), 1)


def _counter_deltas(before: dict[str, Any], after: dict[str, Any]) -> dict[str, int]:
    """The matcher's counters (``status.fusion`` ``sync``) over the window."""
    return {
        k: v - before[k]
        for k, v in after.items()
        if isinstance(v, int) and not isinstance(v, bool) and k in before
    }


def _captures(pids: list[int]) -> list[int]:
    """The capture processes among ``pids``."""
    out = []
    for pid in pids:
        try:
            if b"capture" in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0"):
                out.append(pid)
        except OSError:
            continue
    return out


def _simulated_take(
    n: int, folder: Path, take_s: float, compression: Compression
) -> dict[str, Path]:
    """A walk_circle take of ``n`` sensors on a ring, one file per sensor."""
    take = folder / f"take{n}.mcap"
    request = SimulateRequest(
        "builtin:walk_circle",
        take,
        seconds=take_s,
        sensors=n,
        seed=1,
        compression=compression,
        split_sensors=True,
    )
    run_simulate(request, Config())
    return split_paths(take, sensor_names(n))


def _rig_config(n: int, cloud: NormalCloud | None, sync_wait_ms: float | None) -> Config:
    """The default config with ``n`` sensors on a ring (and the bench's options)."""
    base = dataclasses.replace(Config(), sensors=ring_sensors(n))
    if cloud is not None:  # --cloud: the fusion's normals (merged: it subscribes to depth)
        normals = dataclasses.replace(base.fusion.normals, cloud=cloud)
        base = dataclasses.replace(base, fusion=dataclasses.replace(base.fusion, normals=normals))
    if sync_wait_ms is not None:
        service = dataclasses.replace(base.service, sync_wait_ms=sync_wait_ms)
        base = dataclasses.replace(base, service=service)
    return base


def _measure(
    n: int,
    folder: Path,
    take_s: float,
    seconds: float,
    cloud: NormalCloud | None = None,
    compression: Compression = Compression.NONE,
    sync_wait_ms: float | None = None,
) -> dict[str, Any]:
    takes = _simulated_take(n, folder, take_s, compression)
    take_complete = _take_complete_share(list(takes.values()))
    cfg = replaying(_rig_config(n, cloud, sync_wait_ms), folder, takes)
    config_path = folder / f"rig{n}.toml"
    config_path.write_text(dump_config(cfg))
    run = subprocess.Popen(
        [sys.executable, "-m", "kinectd", "run", "--config", str(config_path)],
        stderr=(folder / f"run{n}.log").open("wb"),
    )
    transport = Transport()
    try:
        sub = Subscriber(cfg.service.skeleton_endpoint, transport=transport)
        # The frames the captures publish (compact, ~1.5 KB): what the matcher could have had.
        published = transport.subscriber([s.endpoint for s in cfg.sensors], topics=["frame."])
        first_deadline = time.monotonic() + FIRST_SKELETON_S
        while sub.receive(timeout_s=0.1) is None:
            if time.monotonic() > first_deadline or run.poll() is not None:
                raise RuntimeError(f"{n} sensors: no skeleton within {FIRST_SKELETON_S:g} s")
        end_warm = time.monotonic() + WARM_UP_S
        while time.monotonic() < end_warm:
            sub.receive(timeout_s=0.1)
        pids = _tree(run.pid)
        control = Controller(cfg.service.control_endpoint, transport=transport)
        # A loaded machine can take longer than the warm-up to start the fusion worker.
        status0 = control.command("status", timeout_s=60.0)["status"]
        while sub.receive(timeout_s=0.0) is not None:
            pass  # what queued meanwhile is not this window's
        while published.recv(timeout_s=0.0) is not None:
            pass
        captures = _captures(pids)
        cpu0, t0 = _cpu_s(pids), time.monotonic()
        capture_cpu0 = _cpu_s(captures)
        window = _Window(n)
        while time.monotonic() < t0 + seconds:
            window.add(sub.receive(timeout_s=0.1))
            while published.recv(timeout_s=0.0) is not None:
                window.frames_published += 1
        elapsed = time.monotonic() - t0
        cores = (_cpu_s(pids) - cpu0) / elapsed
        capture_cores = (_cpu_s(captures) - capture_cpu0) / elapsed / max(len(captures), 1)
        status = control.command("status", STATUS_TIMEOUT_S)
    finally:
        transport.close()
        run.send_signal(signal.SIGTERM)
        run.wait(timeout=30)
    s = status["status"]
    lat, lat_complete = np.array(window.latencies_ms), np.array(window.complete_ms)
    return {
        "sensors": n,
        "cores": cores,
        "capture_cores": capture_cores,  # per capture process
        "skeletons_per_s": len(lat) / elapsed,
        "latency_p50_ms": _percentile(lat, 50),
        "latency_p99_ms": _percentile(lat, 99),
        # Between the two status replies, which bracket the window (each a few ms outside it):
        # the counters since the worker started would count the sets of the start-up, when
        # not every capture process publishes yet.
        "complete_share": (s["complete_sets"] - status0["complete_sets"])
        / max(s["sets_fused"] - status0["sets_fused"], 1),
        "fusion_in_bytes_per_s": (s["inbox"]["bytes"] - status0["inbox"]["bytes"]) / elapsed,
        "sync": _counter_deltas(status0["sync"], s["sync"]),
        "frames_published": window.frames_published,
        "take_complete_share": take_complete,
        "published_p50_ms": s["latency_ms"]["p50"],
        "fuse_p50_ms": s["fuse_ms"]["p50"],
        "arrival_ms": float(np.median([v["clock_offset_ms"] for v in s["sensors"].values()])),
        # NaN when no set in the window was complete (an overloaded machine).
        "complete_latency_p50_ms": _percentile(lat_complete, 50),
        "complete_latency_p99_ms": _percentile(lat_complete, 99),
        "stages_ms": _stage_medians_ms(window.stage_rows, window.delivery_ns),
    }


def _percentile(values: np.ndarray, q: float) -> float:
    """NaN when there is nothing to rank (an overloaded rig may fuse no complete set)."""
    return float(np.percentile(values, q)) if len(values) else float("nan")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sensors", type=int, nargs="+", default=[4, 8])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--take-seconds", type=float, default=6.0)
    p.add_argument("--json", type=Path, metavar="OUT", help="also write the results as JSON")
    p.add_argument(
        "--sync-wait-ms",
        type=float,
        help="[service] sync_wait_ms for the fusion worker (default: the config's)",
    )
    p.add_argument(
        "--cloud",
        choices=[c.value for c in NormalCloud],
        default=None,
        help="the fusion's normals.cloud (default: the config's; merged: the fusion "
        "subscribes to depth.<sensor>)",
    )
    p.add_argument(
        "--take-compression",
        choices=[c.value for c in Compression],
        default=Compression.NONE.value,
        help="chunk compression of the replayed takes (default none: a replaying capture "
        "stands in for a sensor, and a live driver decompresses nothing; lz4 was the "
        "default until issue 16 and costs each capture ~30 %% of its CPU)",
    )
    args = p.parse_args()
    print(f"{os.cpu_count()} cores; {args.seconds:g} s measured per rig after a warm-up")
    rigs = []
    with tempfile.TemporaryDirectory(prefix="kinectd-bench-") as tmp:
        for n in args.sensors:
            cloud = None if args.cloud is None else NormalCloud(args.cloud)
            compression = Compression(args.take_compression)
            r = _measure(
                n, Path(tmp), args.take_seconds, args.seconds, cloud, compression, args.sync_wait_ms
            )
            rigs.append(r)
            print(
                f"{n} sensors: total CPU {r['cores']:.2f} cores, "
                f"{r['skeletons_per_s']:.1f} skeletons/s, latency p50 {r['latency_p50_ms']:.1f} ms "
                f"p99 {r['latency_p99_ms']:.1f} ms (complete sets: p50 "
                f"{r['complete_latency_p50_ms']:.1f} p99 {r['complete_latency_p99_ms']:.1f} ms; "
                f"at publication p50 {r['published_p50_ms']:.1f} ms, of which fusing "
                f"{r['fuse_p50_ms']:.1f} ms; frames arrive {r['arrival_ms']:.1f} ms after their "
                "capture stamp), "
                f"complete sets {100 * r['complete_share']:.0f} %, "
                f"into the fusion worker {r['fusion_in_bytes_per_s'] / 1e6:.2f} MB/s, "
                f"{r['capture_cores']:.2f} cores per capture process"
            )
            print(_stages_line(r["stages_ms"]))
            matched = r["sync"].get("frames_matched", 0)
            print(
                f"  the matcher grouped {matched} of the {r['frames_published']} frames the "
                f"captures published ({100 * matched / max(r['frames_published'], 1):.1f} %); "
                f"the take has every sensor in {100 * r['take_complete_share']:.0f} % of its "
                f"slots (the ceiling of complete sets); the matcher's counters: {r['sync']}"
            )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(json_report(rigs), indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def _stages_line(medians: dict[str, Any]) -> str:
    """The stage medians of one rig (medians do not add up: their sum is not end to end)."""
    if not medians["skeletons"]:
        return "  stages: no skeleton carried stage stamps"

    def ms(name: str) -> str:
        value = medians[name]
        return "-" if value is None else f"{value:.2f}"

    parts = ", ".join(f"{name.replace('_', ' ')} {ms(name)}" for name in STAGES)
    return (
        f"  stage medians (ms, {medians['skeletons']} skeletons): {parts}; end to end "
        f"{ms(END_TO_END)}; then delivery to this subscriber {ms('delivery')}"
    )


def json_report(rigs: list[dict[str, Any]]) -> dict[str, Any]:
    """``--json``: ``{"cores": N, "rigs": [...]}``, one object per rig with ``sensors``,
    ``cpu_cores`` (all the pipeline's processes), ``skeletons_per_s``, ``latency_p50_ms``,
    ``latency_p99_ms`` (capture stamp to this subscriber), ``complete_sets`` (the share of
    fused sets holding every sensor, 0..1) and ``fusion_in_bytes_per_s`` (what the fusion
    worker's inbox received). Scripts outside the project read these keys: keep them.
    ``stages_ms``: the median of each stage, ``end_to_end`` and ``delivery`` in ms, and how
    many ``skeletons`` had stage stamps. ``sync``: the matcher's counters over the window
    (``status.fusion`` ``sync``: frames matched, dropped by reason, sets skipped);
    ``frames_published``: the frames the captures sent in the window (this bench counts
    them); ``take_complete_sets``: the share of the take's slots holding every sensor, the
    ceiling of ``complete_sets``."""
    return {
        "cores": os.cpu_count(),
        "rigs": [
            {
                "sensors": int(r["sensors"]),
                "cpu_cores": round(r["cores"], 3),
                "skeletons_per_s": round(r["skeletons_per_s"], 2),
                "latency_p50_ms": round(r["latency_p50_ms"], 2),
                "latency_p99_ms": round(r["latency_p99_ms"], 2),
                "complete_sets": round(r["complete_share"], 4),
                "fusion_in_bytes_per_s": round(r["fusion_in_bytes_per_s"]),
                "stages_ms": r["stages_ms"],
                "sync": r["sync"],
                "frames_published": r["frames_published"],
                "take_complete_sets": round(r["take_complete_share"], 4),
            }
            for r in rigs
        ],
    }


if __name__ == "__main__":
    sys.exit(main())
