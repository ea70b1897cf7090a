"""The fusion step's cost against the number of sensors: C Kinect v1 sensors on a ring.

For each rig size C (default 1, 2, 4, 8, 12, 16) simulates frame sets of a ring of C sensors
(``kinectd.sim.rig.ring_rig``, radius 2.5 m) over several motions and seeds, and times
``Fuser.step`` (default parameters, solve mode; facing from geometry: face detection runs on
its own period and is not part of this curve) on one core for two kinds of frame set:

- ``skeleton``: skeletons only, no depth or RGB: what the fusion receives once the capture
  processes compute the depth features themselves (normals then come from skeleton
  geometry, occlusion is not tested);
- ``depth``: skeletons with 640x480 depth (the current path: normals from the merged cloud,
  occlusion against each sensor's own depth);
- ``depth_own``: the same with ``normals.cloud = "own"`` (each candidate's own sensor's
  depth only, what a capture process can compute at the edge).

And ``matcher``: the frame-set matcher's cost per set (``FrameSetMatcher.push`` of C
free-running sensors' frames with jitter, 600 sets), the other per-set work of the worker.

Times are the process's CPU time (``time.process_time``), not wall time: on this shared
machine other jobs take the core for whole milliseconds, which CPU time leaves out. Each
frame set is stepped by every fuser in turn (a slower moment falls on all alike). Reported
per C and kind: the median, 95th percentile and worst step in ms over every frame set of
every motion and seed, and the median per sensor.

Usage: python bench/fusion_scaling.py [--sensors 1 2 4 8 12 16] [--frames 60]
       [--seeds 1 2] [--motions walk_circle turn_in_place] [--json OUT]
       [--profile C]   (cProfile of the C-sensor steps, both kinds: the top functions)
       [--pairs C]     (accuracy of the body shape's bounded sensor pairs against all
                        pairs, solve mode, a C-ring with facing widened to 150 degrees so
                        that more than 9 sensors face: the only case where they differ)
"""

from __future__ import annotations

import os

# One core, one thread: set before numpy loads its thread pools.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import cProfile  # noqa: E402
import dataclasses  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import pstats  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from kinectd.fusion import shape as shape_module  # noqa: E402
from kinectd.fusion.fuser import Fuser  # noqa: E402
from kinectd.fusion.params import FacingDetector, FusionParams, NormalCloud  # noqa: E402
from kinectd.fusion.types import SensorFrame  # noqa: E402
from kinectd.sim.rig import ring_rig  # noqa: E402
from kinectd.sim.scene import simulate_sequence  # noqa: E402
from kinectd.skeleton.topology import KINECT_V1  # noqa: E402
from kinectd.sync.matcher import FrameSetMatcher, MatcherParams  # noqa: E402

KINDS = ("skeleton", "depth", "depth_own")
Take = list[list[SensorFrame]]  # frame sets of one motion and seed


def geometric_params() -> FusionParams:
    """The defaults with facing from geometry (no face detector)."""
    base = FusionParams()
    return dataclasses.replace(
        base, facing=dataclasses.replace(base.facing, detector=FacingDetector.GEOMETRIC)
    )


def simulate_take(sensors: int, motion: str, seed: int, frames: int) -> Take:
    """``frames`` frame sets of a ring of ``sensors`` (depth, no RGB)."""
    rng = np.random.default_rng(seed)
    sets = simulate_sequence(motion, frames / 30.0, ring_rig(sensors), rng, with_rgb=False)
    return [list(f) for _, f in sets][:frames]


def skeleton_only(take: Take) -> Take:
    """The same frame sets without depth: what a capture with edge features sends."""
    return [[dataclasses.replace(f, depth_mm=None, rgb=None) for f in fs] for fs in take]


def time_steps(takes: list[Take], params: FusionParams) -> dict[str, np.ndarray]:
    """Step times (ms) of each kind over every take: a fresh fuser per take and kind."""
    out: dict[str, list[float]] = {k: [] for k in KINDS}
    for take in takes:
        per_kind = {"skeleton": skeleton_only(take), "depth": take, "depth_own": take}
        own = dataclasses.replace(
            params, normals=dataclasses.replace(params.normals, cloud=NormalCloud.OWN)
        )
        fusers = {k: Fuser(own if k == "depth_own" else params) for k in KINDS}
        for i in range(len(take)):
            for kind in KINDS:
                t0 = time.process_time()
                fusers[kind].step(per_kind[kind][i])
                out[kind].append(time.process_time() - t0)
    return {k: np.array(v) * 1e3 for k, v in out.items()}


def matcher_steps(sensors: int, sets: int = 600, seed: int = 1) -> np.ndarray:
    """Time (ms) of pushing each frame set's frames into a matcher: C sensors at 30 fps with
    random phases and +-1 ms jitter, each frame arriving 3 ms after its stamp."""
    period_ns = 33_333_333
    names = tuple(f"k{i}" for i in range(sensors))
    rng = np.random.default_rng(seed)
    phases = rng.integers(0, period_ns // 3, sensors)
    frames = sorted(
        (k * period_ns + int(phases[i]) + int(rng.integers(-1_000_000, 1_000_000)), names[i])
        for k in range(sets)
        for i in range(sensors)
    )
    matcher: FrameSetMatcher[None] = FrameSetMatcher(MatcherParams(sensors=names))
    out = []
    for start in range(0, len(frames), sensors):
        t0 = time.process_time()
        for ts, name in frames[start : start + sensors]:
            matcher.push(name, ts, None, ts + 3_000_000)
        out.append(time.process_time() - t0)
    ms: np.ndarray = np.array(out) * 1e3
    return ms


def summary(sensors: int, ms: np.ndarray) -> dict[str, float]:
    median = float(np.median(ms))
    return {
        "sensors": sensors,
        "steps": len(ms),
        "median_ms": median,
        "p95_ms": float(np.percentile(ms, 95)),
        "worst_ms": float(np.max(ms)),
        "per_sensor_ms": median / sensors,
    }


def pairs_accuracy(
    sensors: int, motions: list[str], seeds: list[int], seconds: float
) -> dict[str, dict[str, float]]:
    """Joint and bone-length errors of solve mode with the bounded pairs
    (:func:`kinectd.fusion.shape.sensor_pairs`) and with all pairs (the former estimator),
    over the same takes: median, 95th percentile and worst of the per-frame mean joint error
    (after the shape's warm-up), and of the final bone lengths' error against the truth's."""
    base = geometric_params()
    wide = dataclasses.replace(base, facing=dataclasses.replace(base.facing, max_angle_deg=150.0))
    estimators = {"bounded pairs": shape_module.sensor_pairs, "all pairs": _all_pairs}
    joint: dict[str, list[float]] = {k: [] for k in estimators}
    bone: dict[str, list[float]] = {k: [] for k in estimators}
    facing: list[int] = []
    for motion in motions:
        for seed in seeds:
            rng = np.random.default_rng(seed)
            rig = ring_rig(sensors)
            sets = list(simulate_sequence(motion, seconds, rig, rng, with_rgb=False))
            sets = [(t, [dataclasses.replace(f, depth_mm=None) for f in fs]) for t, fs in sets]
            truth_len = _true_lengths(sets[0][0])
            for name, pairs in estimators.items():
                shape_module.sensor_pairs = pairs
                fuser = Fuser(wide)
                for i, (truth, frames) in enumerate(sets):
                    s = fuser.step(frames)
                    facing.append(len(s.facing))
                    if i >= wide.bone_lengths.warmup_frames:
                        err = np.linalg.norm(s.positions_m - truth, axis=1)
                        joint[name].append(float(np.nanmean(err)))
                lengths = fuser.bone_lengths.ideal_lengths_m()
                bone[name] += list(np.abs(lengths - truth_len) * 1e3)
    shape_module.sensor_pairs = estimators["bounded pairs"]
    out = {}
    for name in estimators:
        j, b = np.array(joint[name]) * 100.0, np.array(bone[name])
        out[name] = {
            "joint_median_cm": float(np.median(j)),
            "joint_p95_cm": float(np.percentile(j, 95)),
            "joint_worst_cm": float(np.max(j)),
            "bone_median_mm": float(np.median(b)),
            "bone_worst_mm": float(np.max(b)),
            "facing_median": float(np.median(facing)),
        }
    return out


def _all_pairs(count: int) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.triu_indices(count, 1)
    return a, b


def _true_lengths(truth: np.ndarray) -> np.ndarray:
    """The truth's bone lengths in ``Topology.bones`` order (the body is rigid)."""
    pairs = KINECT_V1.bones_array()
    lengths: np.ndarray = np.linalg.norm(truth[pairs[:, 1]] - truth[pairs[:, 0]], axis=1)
    return lengths


def profile(takes: list[Take], params: FusionParams, top: int = 25) -> str:
    """cProfile of stepping every take (both kinds), sorted by own time."""
    prof = cProfile.Profile()
    prof.enable()
    time_steps(takes, params)
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    return buf.getvalue()


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sensors", type=int, nargs="+", default=[1, 2, 4, 8, 12, 16])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--motions", nargs="+", default=["walk_circle", "turn_in_place"])
    ap.add_argument("--json", type=Path, metavar="OUT")
    ap.add_argument("--profile", type=int, metavar="C", help="profile the C-sensor steps")
    ap.add_argument("--pairs", type=int, metavar="C", help="bounded vs all pairs, C sensors")
    ap.add_argument("--seconds", type=float, default=5.0, help="--pairs: seconds per take")
    args = ap.parse_args()
    params = geometric_params()
    load = os.getloadavg()[0]
    sweep = f"motions {args.motions} x seeds {args.seeds}"
    if args.pairs is not None:
        print(f"{os.cpu_count()} cores (load {load:.2f}); {args.seconds:g} s takes x {sweep}")
        acc = pairs_accuracy(args.pairs, args.motions, args.seeds, args.seconds)
        for name, r in acc.items():
            print(
                f"{name:<14} joint error median {r['joint_median_cm']:.2f} cm, p95 "
                f"{r['joint_p95_cm']:.2f}, worst {r['joint_worst_cm']:.2f}; bone length error "
                f"median {r['bone_median_mm']:.1f} mm, worst {r['bone_worst_mm']:.1f}; "
                f"facing sensors median {r['facing_median']:.0f}"
            )
        if args.json is not None:
            args.json.write_text(json.dumps(acc, indent=2) + "\n")
        return 0
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    print(
        f"Fuser.step, 1 of {os.cpu_count()} cores (load {load:.2f}); {args.frames} frame "
        f"sets x {sweep} per rig"
    )
    if args.profile is not None:
        takes = [
            simulate_take(args.profile, m, s, args.frames) for m in args.motions for s in args.seeds
        ]
        print(profile(takes, params))
        return 0
    rows: dict[str, list[dict[str, float]]] = {k: [] for k in (*KINDS, "matcher")}
    print(f"{'kind':<9} {'C':>3} {'median ms':>10} {'p95 ms':>8} {'worst ms':>9} {'ms/sensor':>10}")
    for c in args.sensors:
        takes = [simulate_take(c, m, s, args.frames) for m in args.motions for s in args.seeds]
        timed = time_steps(takes, params)
        timed["matcher"] = matcher_steps(c)
        for kind, ms in timed.items():
            r = summary(c, ms)
            rows[kind].append(r)
            print(
                f"{kind:<9} {c:>3} {r['median_ms']:>10.2f} {r['p95_ms']:>8.2f} "
                f"{r['worst_ms']:>9.2f} {r['per_sensor_ms']:>10.3f}",
                flush=True,
            )
    if args.json is not None:
        report = {
            "cores": os.cpu_count(),
            "cores_used": 1,
            "load_1min": load,
            "frames": args.frames,
            "motions": args.motions,
            "seeds": args.seeds,
            "kinds": rows,
        }
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
