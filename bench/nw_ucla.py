"""What the shared NW-UCLA triplets (real Kinect v1 skeletons, three sensors) give.

Skeleton-only fusion end to end, on real Kinect output recorded elsewhere:

1. ``kinectd import nw-ucla`` of each take's three views, placed on one timeline by the
   body's motion (the files have no timestamps; ``--align stretch`` is measured too);
2. ``kinectd calibrate skeleton`` on all takes pooled (the three sensors did not move
   between takes), with the loop-closure check: the pose of v03 in v01 fitted directly
   against the one chained through v02;
3. ``kinectd fuse --extrinsics-from-config`` of every take with the geometric facing
   decision (no RGB, no depth);
4. per take: each sensor's and the unified skeleton's bone-length variation (std over
   frames of each of the 19 bones, mean over bones) and the paper's ground-truth-free
   metrics (mean |bone length - ideal|, jitter).

Usage: python bench/nw_ucla.py [--inlier-mm 100] [--min-sets 20] [--max-rotation-spread-deg 5]
       [--max-translation-spread-cm 25]

(The bootstrap bounds are loosened here: the default ones refuse these triplets, whose poses
are uncertain by 3-4 degrees and 15-17 cm; docs/calibration.md.)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kinectd.calibration.skeleton import (
    CalibrationError,
    SkeletonCalibrationParams,
    fit_pair,
)
from kinectd.config import Config, load_config
from kinectd.fusion.params import FacingDetector
from kinectd.geometry.camera import invert_rigid
from kinectd.offline.calibrate import CalibrateRequest, run_calibrate, timeline_arrays
from kinectd.offline.evaluate import evaluate
from kinectd.offline.fuse import FuseRequest, run_fuse
from kinectd.offline.importers import NwUclaAlignment, load_nw_ucla, write_take
from kinectd.skeleton.topology import KINECT_V1

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kinect" / "nw_ucla"
VIEWS = ["v01", "v02", "v03"]


def bone_std_mm(joints_m: np.ndarray) -> float:
    """Mean over bones of the std over frames of the bone's length, mm; (T, J, 3) joints."""
    bones = KINECT_V1.bones_array()
    lengths = np.linalg.norm(joints_m[:, bones[:, 1]] - joints_m[:, bones[:, 0]], axis=-1)
    return float(np.nanmean(np.nanstd(lengths, axis=0)) * 1000)


def import_takes(folder: Path, alignment: NwUclaAlignment) -> dict[str, tuple[Path, str]]:
    """take -> (recording, the importer's alignment note)."""
    out = {}
    for take in sorted({f.name[:11] for f in DATA.glob("*.json")}):
        imported = load_nw_ucla(sorted(DATA.glob(f"{take}_v0*.json")), alignment)
        path = folder / f"{take}.{alignment.value}.mcap"
        write_take(imported, path)
        out[take] = (path, imported.alignment)
    return out


def loop_closure(recordings: Sequence[Path], params: SkeletonCalibrationParams) -> str:
    """v03 in v01 fitted directly vs chained through v02: rotation (deg) and translation."""
    parts = [timeline_arrays(r, VIEWS) for r in recordings]
    joints = np.concatenate([j for j, _ in parts])
    states = np.concatenate([s for _, s in parts])
    fits = [
        fit_pair(joints, states, s, t, dataclasses.replace(params, min_sets=5))
        for s, t in ((1, 0), (2, 1), (2, 0))
    ]
    if any(f is None for f in fits):
        return "a pair has no consistent fit"
    a, b, c = (f.target_from_source for f in fits if f is not None)
    d = invert_rigid(c) @ a @ b
    angle = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
    return f"{angle:.1f}° / {np.linalg.norm(d[:3, 3]) * 1000:.0f} mm"


def calibrate(
    recordings: Sequence[Path], out: Path, params: SkeletonCalibrationParams
) -> Config | str:
    try:
        result = run_calibrate(CalibrateRequest(tuple(recordings), out, params=params), None)
    except CalibrationError as exc:
        return f"refused: {exc}"
    for name, pose in result.poses.items():
        if pose.fitted_against is not None:
            print(
                f"  {name} against {pose.fitted_against}: residual {pose.residual_m * 1000:.0f} "
                f"mm over {pose.supporting_sets} frame sets"
            )
    return load_config(out)


def fuse_take(recording: Path, cfg: Config, out: Path) -> dict[str, float]:
    facing = dataclasses.replace(cfg.fusion.facing, detector=FacingDetector.GEOMETRIC)
    params = dataclasses.replace(cfg.fusion, facing=facing)
    extrinsics = {s.name: s.calibration().world_from_sensor for s in cfg.sensors}
    run_fuse(FuseRequest(recording, out, params, baselines=True, extrinsics=extrinsics), None)
    report, aligned = evaluate(out)
    row = {f"std:{m}": bone_std_mm(s.positions_m) for m, s in aligned.methods.items()}
    for method, metrics in report["methods"].items():
        devs = [v for v in metrics["bone_length_abs_dev_m"].values() if v is not None]
        row[f"dev:{method}"] = float(np.mean(devs)) * 1000 if devs else np.nan
    row["frame_sets"] = float(len(aligned.seqs))
    row["disagreement"] = _mm(report.get("sensor_disagreement_m"))
    for method in ("unified", "blend"):
        row[f"to_sensors:{method}"] = _mm(report["methods"][method].get("unified_to_sensors_m"))
        row[f"held:{method}"] = 100.0 * (report["methods"][method].get("held_fraction") or 0.0)
    return row


def _mm(value: object) -> float:
    return float(value) * 1000 if isinstance(value, float) else float("nan")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--inlier-mm", type=float, default=100.0)
    p.add_argument("--min-sets", type=int, default=20)
    p.add_argument("--max-rotation-spread-deg", type=float, default=5.0)
    p.add_argument("--max-translation-spread-cm", type=float, default=25.0)
    args = p.parse_args()
    if not DATA.exists():
        print(f"{DATA} not found")
        return 1
    params = SkeletonCalibrationParams(
        inlier_m=args.inlier_mm / 1000,
        min_sets=args.min_sets,
        max_rotation_spread_deg=args.max_rotation_spread_deg,
        max_translation_spread_m=args.max_translation_spread_cm / 100,
    )
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for alignment in (NwUclaAlignment.STRETCH, NwUclaAlignment.MOTION):
            takes = import_takes(folder, alignment)
            print(f"\n## alignment: {alignment.value}")
            if alignment is NwUclaAlignment.MOTION:
                for take, (_, note) in takes.items():
                    print(f"  {take}: {note.split(': ', 1)[1]}")
            # A take whose views the motion does not align would pool wrong pairs.
            recordings = [path for path, note in takes.values() if "ambiguous" not in note]
            print(f"  calibrating on {len(recordings)} of {len(takes)} takes (not ambiguous)")
            loop = loop_closure(recordings, params)
            print(f"  loop closure (v03 in v01, direct vs via v02): {loop}")
            cfg = calibrate(recordings, folder / f"{alignment.value}.toml", params)
            if isinstance(cfg, str):
                print(f"  calibration {cfg}")
                continue
            print_fusion(takes, cfg, folder)
    return 0


def print_fusion(takes: dict[str, tuple[Path, str]], cfg: Config, folder: Path) -> None:
    print(
        "\n| take | frame sets | bone-length std, mm: v01 / v02 / v03 / blend / unified | "
        "mean abs bone dev, mm: best sensor / unified | sensor disagreement mm | "
        "to the sensors, mm: blend / unified | held %: blend / unified |"
    )
    print("|---|---|---|---|---|---|---|")
    for take, (path, note) in takes.items():
        row = fuse_take(path, cfg, folder / f"{take}.fused.mcap")
        stds = " / ".join(f"{row[f'std:sensor:{v}']:.0f}" for v in VIEWS)
        best = min(row[f"dev:sensor:{v}"] for v in VIEWS)
        doubt = " (ambiguous alignment)" if "ambiguous" in note else ""
        print(
            f"| {take}{doubt} | {row['frame_sets']:.0f} | {stds} / {row['std:blend']:.0f} / "
            f"**{row['std:unified']:.1f}** | {best:.1f} / {row['dev:unified']:.1f} | "
            f"{row['disagreement']:.0f} | {row['to_sensors:blend']:.0f} / "
            f"{row['to_sensors:unified']:.0f} | {row['held:blend']:.0f} / "
            f"{row['held:unified']:.0f} |"
        )


if __name__ == "__main__":
    sys.exit(main())
