"""Skeleton-based calibration accuracy on simulated walks with known extrinsics.

For each take (built-in circle walk, four sensors on the 2.5 m ring, the simulator's Kinect
tracker, no RGB): ``kinectd calibrate skeleton`` with the default bounds, then every
sensor's rotation error (degrees) and position error (cm) against the simulated rig; with
``--icp``, also after ``kinectd calibrate icp`` from that result (needs kinectd[icp]). The
issue's targets for the skeleton method: 2 degrees and 3 cm.

Usage: python bench/calibration.py [--seeds 2 3 4] [--seconds 6 8] [--icp]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from kinectd.calibration.skeleton import CalibrationError
from kinectd.config import Config, load_config
from kinectd.offline.calibrate import CalibrateRequest, run_calibrate
from kinectd.offline.refine import RefineRequest, run_refine
from kinectd.offline.simulate import SimulateRequest, run_simulate


def errors(truth: Config, got: Config) -> list[tuple[float, float]]:
    """Per sensor: (rotation error deg, position error cm)."""
    out = []
    for a, b in zip(truth.sensors, got.sensors, strict=True):
        ta, tb = a.calibration().world_from_sensor, b.calibration().world_from_sensor
        r = ta[:3, :3].T @ tb[:3, :3]
        angle = float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))
        out.append((angle, float(np.linalg.norm(ta[:3, 3] - tb[:3, 3]) * 100)))
    return out


def print_row(take: str, got: Config) -> None:
    errs = errors(Config(), got)[1:]
    rot = " / ".join(f"{a:.2f}°" for a, _ in errs)
    pos = " / ".join(f"{d:.1f} cm" for _, d in errs)
    print(f"| {take} | {rot} | {pos} |")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[2, 3, 4])
    p.add_argument("--seconds", type=float, nargs="+", default=[6.0, 8.0])
    p.add_argument("--icp", action="store_true", help="also refine by ICP")
    args = p.parse_args()
    print(f"machine: {os.cpu_count()} cores")
    print("| take | sensors k1 / k2 / k3: rotation error | position error |")
    print("|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for seconds in args.seconds:
            for seed in args.seeds:
                rec = Path(tmp) / f"walk_{seconds:g}_{seed}.mcap"
                request = SimulateRequest(
                    "builtin:walk_circle", rec, seconds=seconds, seed=seed, with_rgb=False
                )
                run_simulate(request, Config())
                out = Path(tmp) / "rig.toml"
                try:
                    run_calibrate(CalibrateRequest((rec,), out), None)
                except CalibrationError as exc:
                    print(f"| {seconds:g} s, seed {seed} | refused: {exc} | |")
                    continue
                print_row(f"{seconds:g} s, seed {seed}", load_config(out))
                if args.icp:
                    refined = Path(tmp) / "refined.toml"
                    run_refine(RefineRequest(rec, refined), load_config(out))
                    print_row(f"{seconds:g} s, seed {seed}, + icp", load_config(refined))
    return 0


if __name__ == "__main__":
    sys.exit(main())
