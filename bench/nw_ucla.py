"""What the shared NW-UCLA triplets (real Kinect v1 skeletons, three sensors) give.

For every take in ``../shared/data/kinect/nw_ucla``: ``kinectd import nw-ucla`` of its three
views, each sensor's bone-length variation (the std over frames of each of the 19 bones,
averaged over bones, mm: how much a real Kinect v1's bones stretch), and skeleton-based
calibration of the three sensors (``kinectd.calibration.skeleton``) with the minimum
number of supporting frame sets lowered to what such short takes hold, reporting the
residuals or why it refuses.

Usage: python bench/nw_ucla.py [--min-sets 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from kinectd.calibration.skeleton import CalibrationError, SkeletonCalibrationParams, calibrate_rig
from kinectd.offline.calibrate import timeline_arrays
from kinectd.offline.importers import load_nw_ucla, write_take
from kinectd.skeleton.topology import KINECT_V1

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kinect" / "nw_ucla"


def bone_std_mm(joints_m: np.ndarray) -> float:
    """Mean over bones of the std over frames of the bone's length, mm; (T, J, 3) joints."""
    bones = KINECT_V1.bones_array()
    lengths = np.linalg.norm(joints_m[:, bones[:, 1]] - joints_m[:, bones[:, 0]], axis=-1)
    return float(np.nanmean(np.nanstd(lengths, axis=0)) * 1000)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--min-sets", type=int, default=10)
    args = p.parse_args()
    if not DATA.exists():
        print(f"{DATA} not found")
        return 1
    takes = sorted({f.name[:11] for f in DATA.glob("*.json")})
    print("| take | frames (v01/v02/v03) | bone std mm (v01/v02/v03) | calibration |")
    print("|---|---|---|---|")
    params = SkeletonCalibrationParams(min_sets=args.min_sets)
    with tempfile.TemporaryDirectory() as tmp:
        for take in takes:
            imported = load_nw_ucla(sorted(DATA.glob(f"{take}_v0*.json")))
            names = list(imported.sensors)
            frames = "/".join(str(len(t.times_ns)) for t in imported.sensors.values())
            stds = "/".join(f"{bone_std_mm(t.joints_m):.0f}" for t in imported.sensors.values())
            rec = Path(tmp) / f"{take}.mcap"
            write_take(imported, rec)
            try:
                joints, states = timeline_arrays(rec, names)
                poses = calibrate_rig(joints, states, names, np.eye(4), params=params)
                result = ", ".join(
                    f"{n}: {p.residual_m * 1000:.0f} mm / {p.supporting_sets} sets"
                    for n, p in poses.items()
                    if p.fitted_against is not None
                )
            except CalibrationError as exc:
                why = "degenerate motion" if "degenerate" in str(exc) else "too few consistent sets"
                result = f"refused ({str(exc).split(':')[0]}: {why})"
            print(f"| {take} | {frames} | {stds} | {result} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
