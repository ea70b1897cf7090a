"""Features at the edge: the fusion step with features vs with images, the capture's cost of
computing them, and the size of a compact ``frame.<sensor>``.

Simulated frame sets of 4 Kinect v1 sensors (640x480 depth + RGB, walk_circle, seed 7), the
default fusion (solve, both facing tests, Haar faces every ``face_period_ms``), fused:

- ``images, own`` / ``images, merged``: full frames, the fusion computes the normals (own or
  merged cloud), the occlusion test and the face search;
- ``features``: compact frames (no images), features computed beforehand per sensor by
  :class:`kinectd.fusion.edge.EdgeFeatures` (with the Haar detector, as a capture would).

The fusers step each frame set in turn, so that a slower moment of the (shared) machine
falls on all of them alike. Also timed: ``EdgeFeatures.compute`` per frame (the capture's
added cost), and the encoded sizes of a full and a compact frame.

Usage: python bench/edge.py [--frames N] [--repeats R] [--json OUT]
Figures are medians and 95th percentiles in milliseconds.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from kinectd.fusion.edge import EdgeFeatures, EdgeParams  # noqa: E402
from kinectd.fusion.fuser import Fuser  # noqa: E402
from kinectd.fusion.params import FusionParams, NormalCloud  # noqa: E402
from kinectd.fusion.types import SensorFrame  # noqa: E402
from kinectd.protocol.messages import FrameMessage, encode_frame  # noqa: E402
from kinectd.sim.rig import ring_rig  # noqa: E402
from kinectd.sim.scene import simulate_sequence  # noqa: E402
from kinectd.vision.faces import HaarFaceDetector  # noqa: E402

FrameSets = list[list[SensorFrame]]


def _params(cloud: NormalCloud) -> FusionParams:
    base = FusionParams()
    return dataclasses.replace(base, normals=dataclasses.replace(base.normals, cloud=cloud))


def _full_sets(frames: int) -> FrameSets:
    rng = np.random.default_rng(7)
    out = []
    for _, sensor_frames in simulate_sequence("walk_circle", frames / 30.0, ring_rig(4), rng):
        out.append(
            [
                dataclasses.replace(f, joints_m=f.joints_m.astype(np.float32).astype(np.float64))
                for f in sensor_frames
            ]
        )
    return out[:frames]


def _compact_sets(sets: FrameSets, params: FusionParams) -> tuple[FrameSets, np.ndarray]:
    """The sets with features instead of images, and the compute times (ms) per frame."""
    edges = {
        f.sensor: EdgeFeatures(EdgeParams.from_fusion(params), HaarFaceDetector()) for f in sets[0]
    }
    out, times = [], []
    for frames in sets:
        row = []
        for f in frames:
            t0 = time.perf_counter()
            features = edges[f.sensor].of_frame(f)
            times.append(time.perf_counter() - t0)
            row.append(dataclasses.replace(f, depth_mm=None, rgb=None, features=features))
        out.append(row)
    return out, np.array(times) * 1e3


def _message(f: SensorFrame, *, player: bool) -> FrameMessage:
    depth = f.depth_mm
    return FrameMessage(
        sensor=f.sensor,
        seq=1,
        frame_index=1,
        device_ts_us=f.timestamp_us,
        host_ts_ns=f.timestamp_us * 1000,
        wall_ts_ns=f.timestamp_us * 1000,
        joints_m=f.joints_m.astype(np.float32),
        states=f.states,
        calibration=f.calibration,
        depth_mm=depth,
        rgb=f.rgb,
        player_index=None if depth is None or not player else np.ones_like(depth, dtype=np.uint8),
        features=f.features,
    )


def _bytes(parts: list[bytes]) -> int:
    return sum(len(p) for p in parts)


def _stats(ms: np.ndarray) -> dict[str, float]:
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95))}


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    full = _full_sets(args.frames)
    own = _params(NormalCloud.OWN)
    compact, edge_ms = _compact_sets(full, own)
    haar = HaarFaceDetector()
    runs = {
        "images, own": (Fuser(own, face_detector=haar), full),
        "images, merged": (Fuser(_params(NormalCloud.MERGED), face_detector=haar), full),
        "features": (Fuser(own), compact),
    }
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(args.repeats):
        for fuser, _sets in runs.values():
            fuser.reset()
        for k in range(len(full)):
            for name, (fuser, sets) in runs.items():
                t0 = time.perf_counter()
                fuser.step(sets[k])
                times[name].append(time.perf_counter() - t0)
    results = {name: _stats(np.array(t) * 1e3) for name, t in times.items()}
    compact_bytes = [_bytes(encode_frame(_message(f, player=False))) for fs in compact for f in fs]
    sizes = {
        "full_frame_bytes": _bytes(encode_frame(_message(full[0][0], player=True))),
        "compact_frame_bytes_median": float(np.median(compact_bytes)),
        "compact_frame_bytes_max": int(max(compact_bytes)),
    }
    load = os.getloadavg()[0]
    print(
        f"fusion step, 4 sensors, {args.frames} frame sets x {args.repeats}, "
        f"{os.cpu_count()} cores, load {load:.1f}"
    )
    for name, r in results.items():
        print(f"{name:<16} median {r['median_ms']:6.2f} ms  p95 {r['p95_ms']:6.2f} ms")
    e = _stats(edge_ms)
    print(
        f"EdgeFeatures.compute per frame: median {e['median_ms']:.2f} ms, p95 {e['p95_ms']:.2f} ms"
    )
    print(f"frame sizes: {sizes}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            report = {
                "cores": os.cpu_count(),
                "load": load,
                "fusion_step": results,
                "edge_compute": e,
                "sizes": sizes,
            }
            json.dump(report, fh, indent=2)


if __name__ == "__main__":
    main()
