"""Skeleton-based calibration accuracy on simulated walks with known extrinsics.

For each take (built-in circle walk, four sensors on the 2.5 m ring, the simulator's Kinect
tracker, no RGB): ``kinectd calibrate skeleton`` with the default bounds, then every
sensor's rotation error (degrees) and position error (cm) against the simulated rig; with
``--icp``, also after ``kinectd calibrate icp`` from that result (needs kinectd[icp]). The
issue's targets for the skeleton method: 2 degrees and 3 cm.

``--sweep``: randomized synthetic takes (tests/calibration_takes.py: numpy joint tracks of
walk, squat, kick, punch and standing still, a random ring of 3-6 sensors, 0.5-2 cm noise
per axis plus a correlated part, mirrored back views, 2-8 s) through ``calibrate_rig``
with the default bounds: per motion, how many are accepted, why the others are refused,
the median and worst error of the accepted poses, and how often the true error is within
the reported uncertainty (bootstrap 95th percentile) and within 3x it.

``--profiles``: simulated takes of both rig profiles (``kinect_v1``, ``azure``; walk, turn,
punches; a random ring of 2-4 sensors, 2-3.5 m, at a random angle; a random seed) through
``kinectd calibrate skeleton`` three ways in the same run: the stamps and the plain fit
(before), the take's own timeline (frame-locked for the hardware-synced Azure profile) and
the plain fit, and the default (timeline and per-joint offsets). Errors are of each
sensor's pose relative to the reference's, against the simulated rig: median, 90th
percentile and worst, and how often within the reported uncertainty.

Usage: python bench/calibration.py [--seeds 2 3 4] [--seconds 6 8] [--icp]
       python bench/calibration.py --sweep --bounds [--runs 8] [--nw-ucla]
       python bench/calibration.py --profiles [--runs 6] [--seconds 6]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from kinectd.calibration.skeleton import (
    CalibrationError,
    RigCalibrationError,
    SensorPose,
    SkeletonCalibrationParams,
    assess_pair,
    bootstrap_weights,
    calibrate_rig,
)
from kinectd.calibration.timing import TimeAlignment
from kinectd.config import Config, load_config
from kinectd.geometry.camera import invert_rigid
from kinectd.offline.calibrate import CalibrateRequest, run_calibrate
from kinectd.offline.importers import load_nw_ucla, write_take
from kinectd.offline.refine import RefineRequest, run_refine
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.recording.frames import recorded_frames
from kinectd.sim.profiles import RigProfile

FloatArray = npt.NDArray[np.float64]


def errors(truth: Config, got: Config) -> list[tuple[float, float]]:
    """Per sensor: (rotation error deg, position error cm)."""
    out = []
    for a, b in zip(truth.sensors, got.sensors, strict=True):
        ta, tb = a.calibration().world_from_sensor, b.calibration().world_from_sensor
        r = ta[:3, :3].T @ tb[:3, :3]
        angle = float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))
        out.append((angle, float(np.linalg.norm(ta[:3, 3] - tb[:3, 3]) * 100)))
    return out


def print_row(take: str, got: Config, poses: dict[str, SensorPose] | None = None) -> None:
    errs = errors(Config(), got)[1:]
    rot = " / ".join(f"{a:.2f}°" for a, _ in errs)
    pos = " / ".join(f"{d:.1f} cm" for _, d in errs)
    spread = "-"
    if poses is not None:
        spread = " / ".join(
            f"{p.rotation_spread_deg:.2f}° {p.translation_spread_m * 100:.1f} cm"
            for p in list(poses.values())[1:]
        )
    print(f"| {take} | {rot} | {pos} | {spread} |")


SECONDS = (1.0, 2.0, 4.0, 8.0)
NOISE_M = (0.005, 0.01, 0.02, 0.03)


def _takes_module() -> Any:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    # The takes' generator lives with the tests that use it; importable once on the path.
    import calibration_takes  # noqa: PLC0415

    return calibration_takes


def _random_take(takes: Any, rng: np.random.Generator, motion: str) -> tuple[Any, float, float]:
    """A take and its (noise per axis m, seconds)."""
    sensors = int(rng.integers(3, 7))
    noise = float(rng.choice(NOISE_M))
    seconds = float(rng.choice(SECONDS))
    take = takes.make_take(motion, seconds, sensors, noise, int(rng.integers(1 << 30)))
    return take, noise, seconds


def sweep(runs: int) -> None:
    """Randomized synthetic takes per motion through calibrate_rig with the default bounds:
    acceptance, why refused, errors of the accepted poses, and the spread's calibration."""
    takes = _takes_module()
    rng = np.random.default_rng(0)
    print(
        "| motion | takes | accepted | refused (condition: count) | rotation error median / "
        "worst | position error median / worst | error <= spread / <= 3x spread |"
    )
    print("|---|---:|---:|---|---|---|---|")
    outcomes: dict[tuple[float, float], list[int]] = {}  # (noise, s) -> [accepted, takes]
    moving_refused: list[str] = []
    for motion in takes.MOTIONS:
        accepted, refused = 0, Counter[str]()
        rot: list[float] = []
        pos: list[float] = []
        within = within3 = 0
        for _ in range(runs):
            take, noise, seconds = _random_take(takes, rng, motion)
            cell = outcomes.setdefault((noise, seconds), [0, 0])
            cell[1] += 1
            try:
                poses = calibrate_rig(take.joints, take.states, take.names, take.rig[0])
            except RigCalibrationError as exc:
                first = exc.refusals[0].refused if exc.refusals else None
                refused[first.value if first else "?"] += 1
                if motion != "still":
                    moving_refused.append(
                        f"{motion}, {noise * 100:g} cm, {seconds:g} s: "
                        f"{first.value if first else '?'}"
                    )
                continue
            accepted += 1
            cell[0] += int(motion != "still")
            for name, truth in zip(take.names[1:], take.rig[1:], strict=True):
                pose = poses[name]
                r, d = takes.pose_errors(truth, pose.world_from_sensor)
                rot.append(r)
                pos.append(d * 100)
                within += r <= pose.rotation_spread_deg and d <= pose.translation_spread_m
                within3 += r <= 3 * pose.rotation_spread_deg and d <= 3 * pose.translation_spread_m
        why = ", ".join(f"{k}: {v}" for k, v in refused.items()) or "-"
        stats = "- | - | -"
        if rot:
            stats = (
                f"{np.median(rot):.2f}° / {max(rot):.2f}° | {np.median(pos):.1f} / "
                f"{max(pos):.1f} cm | {within}/{len(rot)} / {within3}/{len(rot)}"
            )
        print(f"| {motion} | {runs} | {accepted} | {why} | {stats} |")
    print("\nmoving takes accepted / all takes (standing still counts as a take, never accepted)")
    print("| noise per axis | " + " | ".join(f"{t:g} s" for t in SECONDS) + " |")
    print("|---|" + "---:|" * len(SECONDS))
    for noise in NOISE_M:
        cells = [outcomes.get((noise, t), [0, 0]) for t in SECONDS]
        print(f"| {noise * 100:g} cm | " + " | ".join(f"{a}/{n}" for a, n in cells) + " |")
    print("\nmoving takes refused:\n" + "\n".join(moving_refused))


PROFILE_MOTIONS = ("walk_circle", "turn_in_place", "punches")
PROFILE_WAYS = {
    "stamps, plain fit": (TimeAlignment.STAMPS, float("inf")),
    "take's timeline, plain fit": (None, float("inf")),
    "default": (None, SkeletonCalibrationParams().min_offset_share),
}


def _relative_errors(
    recording: Path, poses: dict[str, SensorPose]
) -> list[tuple[float, float, SensorPose]]:
    """Per non-reference sensor: (rotation error deg, position error m, its pose), of its
    pose relative to the reference's, against the recording's simulated rig."""
    truth: dict[str, FloatArray] = {}
    for frame in recorded_frames(recording):
        truth.setdefault(frame.sensor, frame.calibration.world_from_sensor)
    names = list(poses)
    ref = names[0]
    out = []
    for name in names[1:]:
        want = invert_rigid(truth[ref]) @ truth[name]
        got = invert_rigid(poses[ref].world_from_sensor) @ poses[name].world_from_sensor
        r = want[:3, :3].T @ got[:3, :3]
        angle = float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))
        out.append((angle, float(np.linalg.norm(want[:3, 3] - got[:3, 3])), poses[name]))
    return out


def profile_sweep(runs: int, seconds: float) -> None:
    """Both rig profiles, three ways each (module docstring)."""
    rng = np.random.default_rng(7)
    print(f"{seconds:g} s takes, {runs} per motion and profile")
    print(
        "| profile | way | pairs | rotation error median / p90 / worst | position error "
        "median / p90 / worst | error <= spread | takes refused |"
    )
    print("|---|---|---:|---|---|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for profile in RigProfile:
            rows: dict[str, list[tuple[float, float, SensorPose]]] = {w: [] for w in PROFILE_WAYS}
            refused = Counter[str]()
            for motion in PROFILE_MOTIONS:
                for run in range(runs):
                    rec = Path(tmp) / f"{profile.value}_{motion}_{run}.mcap"
                    request = SimulateRequest(
                        f"builtin:{motion}",
                        rec,
                        seconds=seconds,
                        sensors=int(rng.integers(2, 5)),
                        seed=int(rng.integers(1 << 30)),
                        with_rgb=False,
                        with_depth=False,
                        rig_radius_m=float(rng.uniform(2.0, 3.5)),
                        rig_rotation_deg=float(rng.uniform(0.0, 360.0)),
                        rig_profile=profile,
                    )
                    run_simulate(request, Config())
                    for way, (alignment, share) in PROFILE_WAYS.items():
                        params = SkeletonCalibrationParams(min_offset_share=share)
                        calib = CalibrateRequest(
                            (rec,), Path(tmp) / "rig.toml", params=params, alignment=alignment
                        )
                        try:
                            result = run_calibrate(calib, None)
                        except CalibrationError:
                            refused[way] += 1
                            continue
                        rows[way] += _relative_errors(rec, result.poses)
            for way, got in rows.items():
                print(f"| {profile.value} | {way} | {_error_cells(got)} | {refused[way]} |")


def _error_cells(rows: list[tuple[float, float, SensorPose]]) -> str:
    if not rows:
        return "0 | - | - | -"
    rot = np.array([r for r, _, _ in rows])
    pos = np.array([d for _, d, _ in rows]) * 100
    within = sum(r <= p.rotation_spread_deg and d <= p.translation_spread_m for r, d, p in rows)
    return (
        f"{len(rows)} | {np.median(rot):.2f} / {np.percentile(rot, 90):.2f} / {rot.max():.2f}°"
        f" | {np.median(pos):.1f} / {np.percentile(pos, 90):.1f} / {pos.max():.1f} cm"
        f" | {within}/{len(rows)}"
    )


def bounds(runs: int) -> None:
    """The bootstrap bounds' choice: sensor pairs (neighbours on the ring) of randomized
    moving takes, assessed with the bootstrap bounds off; for candidate bounds, the share
    of pairs accepted and the true error of the accepted ones."""
    takes = _takes_module()
    rng = np.random.default_rng(1)
    params = SkeletonCalibrationParams(max_rotation_spread_deg=1e9, max_translation_spread_m=1e9)
    rows: list[tuple[float, float, float, float]] = []  # spread deg, m; error deg, m
    for _ in range(runs):
        for motion in ("walk", "squat", "kick", "punch"):
            take, _, _ = _random_take(takes, rng, motion)
            weights = bootstrap_weights(len(take.joints), params.bootstrap, params.block_sets, 0)
            for s in range(1, len(take.names)):
                a = assess_pair(take.joints, take.states, take.names, s, s - 1, params, weights)
                if a.refused is not None or a.fit is None:
                    continue
                truth = invert_rigid(take.rig[s - 1]) @ take.rig[s]
                r, d = takes.pose_errors(truth, a.fit.target_from_source)
                rows.append((a.rotation_spread_deg, a.translation_spread_m, r, d))
    data = np.array(rows)
    print(f"{len(data)} pairs that pass frames, inliers and motion")
    print(
        "| rotation / translation bound | pairs accepted | rotation error median / 95 % / "
        "worst | translation error median / 95 % / worst |"
    )
    print("|---|---:|---|---|")
    for rot_deg, trans_cm in (
        (0.5, 1.0),
        (1.0, 2.0),
        (1.5, 3.0),
        (2.0, 4.0),
        (2.0, 10.0),  # the defaults
        (3.0, 6.0),
        (1e9, 1e9),
    ):
        ok = (data[:, 0] <= rot_deg) & (data[:, 1] <= trans_cm / 100)
        label = "none" if rot_deg > 1e8 else f"{rot_deg:g}° / {trans_cm:g} cm"
        if not ok.any():
            print(f"| {label} | 0 | - | - |")
            continue
        r, d = data[ok, 2], data[ok, 3] * 100
        print(
            f"| {label} | {ok.sum()}/{len(data)} | {np.median(r):.2f} / "
            f"{np.percentile(r, 95):.2f} / {r.max():.2f}° | {np.median(d):.1f} / "
            f"{np.percentile(d, 95):.1f} / {d.max():.1f} cm |"
        )


NW_UCLA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kinect" / "nw_ucla"


def nw_ucla(folder: Path) -> None:
    """Each shared NW-UCLA take calibrated alone, then all of them pooled (the sensors did
    not move between takes), with the default bounds: accepted, or the reason."""
    if not folder.exists():
        print(f"{folder} not found")
        return
    with tempfile.TemporaryDirectory() as tmp:
        recs = []
        for take in sorted({f.name[:11] for f in folder.glob("*.json")}):
            imported = load_nw_ucla(sorted(folder.glob(f"{take}_v0*.json")))
            rec = Path(tmp) / f"{take}.mcap"
            write_take(imported, rec)
            recs.append(rec)
        default = SkeletonCalibrationParams()
        loose = dataclasses.replace(default, inlier_m=0.1)
        runs = [([r], default) for r in recs] + [(recs, default), (recs, loose)]
        for group, params in runs:
            label = " + ".join(r.stem for r in group)
            if params is loose:
                label += " (--inlier-mm 100)"
            request = CalibrateRequest(tuple(group), Path(tmp) / "nw.toml", params=params)
            try:
                result = run_calibrate(request, None)
            except CalibrationError as exc:
                # Each sensor's line, up to its advice.
                reasons = [line.split(": record")[0] for line in str(exc).splitlines()[1:]]
                print(f"| {label} | refused | {'<br>'.join(reasons)} |")
                continue
            poses = ", ".join(
                f"{n} against {p.fitted_against}: {p.supporting_sets} sets, residual "
                f"{p.residual_m * 1000:.0f} mm, {p.rotation_spread_deg:.1f}° / "
                f"{p.translation_spread_m * 100:.1f} cm"
                for n, p in result.poses.items()
                if p.fitted_against is not None
            )
            print(f"| {label} | calibrated ({result.frame_sets} sets) | {poses} |")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[2, 3, 4])
    p.add_argument("--seconds", type=float, nargs="+", default=[6.0, 8.0])
    p.add_argument("--icp", action="store_true", help="also refine by ICP")
    p.add_argument("--sweep", action="store_true", help="randomized synthetic takes")
    p.add_argument("--bounds", action="store_true", help="the bootstrap bounds' choice")
    p.add_argument("--profiles", action="store_true", help="both rig profiles, before and after")
    p.add_argument(
        "--nw-ucla",
        type=Path,
        nargs="?",
        const=NW_UCLA,
        default=None,
        help=f"the shared NW-UCLA takes (default folder {NW_UCLA})",
    )
    p.add_argument(
        "--runs", type=int, default=8, help="takes per motion (--sweep, --bounds, --profiles)"
    )
    args = p.parse_args()
    if args.profiles:
        print(f"machine: {os.cpu_count()} cores")
        for seconds in args.seconds:
            profile_sweep(args.runs, seconds)
        return 0
    if args.sweep or args.bounds or args.nw_ucla is not None:
        print(f"machine: {os.cpu_count()} cores")
        if args.sweep:
            sweep(args.runs)
        if args.bounds:
            bounds(args.runs)
        if args.nw_ucla is not None:
            nw_ucla(args.nw_ucla)
        return 0
    print(f"machine: {os.cpu_count()} cores")
    print(
        "| take | sensors k1 / k2 / k3: rotation error | position error | reported "
        "uncertainty (bootstrap 95th percentile) |"
    )
    print("|---|---|---|---|")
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
                    result = run_calibrate(CalibrateRequest((rec,), out), None)
                except CalibrationError as exc:
                    reasons = [line.split(": record")[0] for line in str(exc).splitlines()[1:]]
                    print(f"| {seconds:g} s, seed {seed} | refused: {'<br>'.join(reasons)} | | |")
                    continue
                print_row(f"{seconds:g} s, seed {seed}", load_config(out), result.poses)
                if args.icp:
                    refined = Path(tmp) / "refined.toml"
                    run_refine(RefineRequest(rec, refined), load_config(out))
                    print_row(f"{seconds:g} s, seed {seed}, + icp", load_config(refined))
    return 0


if __name__ == "__main__":
    sys.exit(main())
