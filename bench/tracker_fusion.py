"""What the fusion makes of BlazePose tracker skeletons: ``kinectd track`` then ``kinectd fuse``.

For each motion (default: the built-in walk_circle and turn_in_place, 4 s, seed 0, 4 sensors
on the default ring), in one run:

1. ``kinectd simulate --motion builtin:M --seconds 4 --sensors 4 --seed 0 --out M.mcap``
   (RGB + depth + the simulator's Kinect-emulation skeletons + truth);
2. ``kinectd fuse M.mcap --out M.kinect.fused.mcap``: the reference, the simulator's own
   Kinect skeletons fused;
3. ``kinectd track M.mcap --out M.every1.mcap --every 1`` (and ``--every 2``), then
   ``kinectd fuse`` each: the same frames with BlazePose + depth skeletons instead;
4. ``kinectd evaluate``'s code (kinectd.offline.evaluate) on each fused file.

Per variant, of the unified skeleton against the truth: MPJPE (mean, and median / p90 of
the per-frame-set MPJPE), the mean over sensors of each sensor's own MPJPE, bone-length
variation (std over time, mean over the 19 bones), |mean bone length - ideal| (the paper's
Tables I/II), jitter (mean acceleration; the truth's own alongside), the share of frame sets
with a freshly fused skeleton (not a STALE repeat) and with any skeleton, and the tracker's
time per tracked frame (landmarks + lifting, median and p90 over all sensors' runs). The
commands are run through kinectd.cli.main (track through run_track, the same code, for its
timings).

Usage: python bench/tracker_fusion.py [--motions walk_circle turn_in_place] [--seconds 4]
       [--sensors 4] [--seed 0] [--out DIR] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kinectd.cli import main as kinectd
from kinectd.evaluation.metrics import bone_length_std_m, jitter_m_s2
from kinectd.evaluation.report import SENSOR_PREFIX
from kinectd.fusion.types import SkeletonFlag
from kinectd.offline.evaluate import align, evaluate, frame_time_s, read_fused
from kinectd.offline.track import TrackRequest, run_track

FloatArray = npt.NDArray[np.float64]

REFERENCE = "Kinect emulation (simulator)"


@dataclass(frozen=True)
class Row:
    motion: str
    variant: str
    frame_sets: int
    mpjpe_mean_cm: float
    mpjpe_median_cm: float
    mpjpe_p90_cm: float
    sensor_mpjpe_cm: float  # each sensor alone, mean over the sensors
    bone_std_mm: float
    bone_dev_mm: float
    jitter_m_s2: float
    truth_jitter_m_s2: float
    fresh_share: float  # frame sets with a freshly fused skeleton
    output_share: float  # ... with any skeleton (fresh or a STALE repeat)
    tracker_median_ms: float | None
    tracker_p90_ms: float | None
    tracked_valid_share: float | None  # tracker runs that gave a skeleton


def _per_set_mpjpe_m(positions_m: FloatArray, truth_m: FloatArray) -> FloatArray:
    """(T,) mean error over each set's finite joints (NaN for a set without any)."""
    error = np.linalg.norm(positions_m - truth_m, axis=-1)
    finite = np.isfinite(error)
    sums = np.where(finite, error, 0.0).sum(axis=1)
    counts = finite.sum(axis=1)
    out: FloatArray = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return out


def _row(motion: str, variant: str, fused: Path, tracker: dict[str, float] | None) -> Row:
    report, _ = evaluate(fused)
    recording = read_fused(fused)
    aligned = align(recording)
    series = aligned.methods["unified"]
    if series.truth_m is None:
        raise SystemExit(f"{fused}: no ground truth")
    per_set = _per_set_mpjpe_m(series.positions_m, series.truth_m)
    per_set = per_set[np.isfinite(per_set)]
    unified = report["methods"]["unified"]
    sensors = [
        m["mpjpe_m"]
        for name, m in report["methods"].items()
        if name.startswith(SENSOR_PREFIX) and m.get("mpjpe_m") is not None
    ]
    skeletons = recording.skeletons["unified"].values()
    fresh = sum(
        not s.skeleton.flags & SkeletonFlag.STALE and np.isfinite(s.skeleton.positions_m).any()
        for s in skeletons
    )
    sets = report["frames"]
    dt = frame_time_s(aligned.times_s)
    return Row(
        motion=motion,
        variant=variant,
        frame_sets=sets,
        mpjpe_mean_cm=100 * unified["mpjpe_m"],
        mpjpe_median_cm=100 * float(np.median(per_set)),
        mpjpe_p90_cm=100 * float(np.percentile(per_set, 90)),
        sensor_mpjpe_cm=100 * float(np.mean(sensors)),
        bone_std_mm=1000 * float(np.nanmean(bone_length_std_m(series.positions_m))),
        bone_dev_mm=1000 * unified["bone_length_abs_dev_mean_m"],
        jitter_m_s2=unified["jitter_m_s2"],
        truth_jitter_m_s2=jitter_m_s2(series.truth_m, dt),
        fresh_share=fresh / sets,
        output_share=unified["frames_with_output"] / sets,
        tracker_median_ms=None if tracker is None else tracker["median_ms"],
        tracker_p90_ms=None if tracker is None else tracker["p90_ms"],
        tracked_valid_share=None if tracker is None else tracker["valid_share"],
    )


def _track(recording: Path, out: Path, every: int) -> dict[str, float]:
    """``kinectd track`` (its function, for the timings): pooled cost over the sensors."""
    result = run_track(TrackRequest(recording, out, every=every))
    costs_s = np.concatenate([np.asarray(s.cost_s) for s in result.sensors.values()])
    tracked = sum(s.tracked for s in result.sensors.values())
    valid = sum(s.valid for s in result.sensors.values())
    return {
        "median_ms": 1e3 * float(np.median(costs_s)),
        "p90_ms": 1e3 * float(np.percentile(costs_s, 90)),
        "valid_share": valid / tracked,
        "runs": float(tracked),
    }


def _fuse(recording: Path, out: Path) -> None:
    if kinectd(["fuse", str(recording), "--out", str(out)]) != 0:
        raise SystemExit(f"kinectd fuse {recording} failed")


def run_motion(motion: str, args: argparse.Namespace, folder: Path) -> list[Row]:
    raw = folder / f"{motion}.mcap"
    simulate = [
        "simulate",
        f"--motion=builtin:{motion}",
        f"--seconds={args.seconds:g}",
        f"--sensors={args.sensors}",
        f"--seed={args.seed}",
        f"--out={raw}",
    ]
    if kinectd(simulate) != 0:
        raise SystemExit(f"kinectd {' '.join(simulate)} failed")
    fused = folder / f"{motion}.kinect.fused.mcap"
    _fuse(raw, fused)
    rows = [_row(motion, REFERENCE, fused, None)]
    for every in args.every:
        tracked = folder / f"{motion}.every{every}.mcap"
        timing = _track(raw, tracked, every)
        fused = folder / f"{motion}.every{every}.fused.mcap"
        _fuse(tracked, fused)
        rows.append(_row(motion, f"BlazePose, every {every}", fused, timing))
    return rows


def _cell(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def markdown(rows: list[Row]) -> str:
    head = (
        "| motion | skeletons | unified MPJPE mean / median / p90 (cm) | sensors alone (cm) "
        "| bone std (mm) | bone dev (mm) | jitter (m/s2; truth) | fresh / any skeleton "
        "| tracker ms/frame median / p90 | tracker runs with a skeleton |"
    )
    lines = [head, "|" + " --- |" * 10]
    for r in rows:
        tracker = (
            "-"
            if r.tracker_median_ms is None
            else f"{r.tracker_median_ms:.1f} / {_cell(r.tracker_p90_ms, 1)}"
        )
        valid = "-" if r.tracked_valid_share is None else f"{r.tracked_valid_share:.0%}"
        lines.append(
            f"| {r.motion} | {r.variant} | {r.mpjpe_mean_cm:.2f} / {r.mpjpe_median_cm:.2f} / "
            f"{r.mpjpe_p90_cm:.2f} | {r.sensor_mpjpe_cm:.2f} | {r.bone_std_mm:.1f} | "
            f"{r.bone_dev_mm:.1f} | {r.jitter_m_s2:.1f}; {r.truth_jitter_m_s2:.1f} | "
            f"{r.fresh_share:.0%} / {r.output_share:.0%} | {tracker} | {valid} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motions", nargs="+", default=["walk_circle", "turn_in_place"])
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--sensors", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--every", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--out", type=Path, default=None, help="keep the recordings here")
    parser.add_argument("--json", type=Path, default=None, help="write the rows as JSON")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.out or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        rows = [row for motion in args.motions for row in run_motion(motion, args, folder)]
    print(
        f"\n{args.sensors} sensors, {args.seconds:g} s, seed {args.seed}; "
        f"os.cpu_count() = {os.cpu_count()}\n"
    )
    print(markdown(rows))
    if args.json is not None:
        args.json.write_text(json.dumps([asdict(r) for r in rows], indent=2) + "\n")


if __name__ == "__main__":
    main()
