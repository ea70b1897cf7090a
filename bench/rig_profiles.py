"""The simulator's rig profiles against a real Azure Kinect pair's two published figures.

A real pair (two hardware-synced Azure Kinects ~44 deg apart, Body Tracking SDK, 32 joints
mapped onto Kinect v1's 20) measured, on real data we do not have:

* sensor disagreement after rigid alignment: 2.3 cm, median over the 20 mapped joints;
* per-sensor bone-length std: 6.1-6.8 mm.

This bench measures the same two figures on simulated takes of every profile (the pure
simulator core, ``kinectd.sim.session.simulate_session``, skeletons only) over a randomized
sweep: seeds, the built-in motions (and the shared BVH takes when ``../shared/data/mocap``,
``--data``, has them), 2-4 sensors on an arc 35-55 deg apart per neighbour, radius, height
and the arc's direction. ``--fit`` re-fits the azure profile's two knobs that set the figures.

Definitions (one take):

* **disagreement** of two neighbouring sensors: their frames paired by exposure (nearest
  within half a frame period), both skeletons valid, each joint counted where both report it
  TRACKED; one rigid transform from the second sensor's frame into the first's fitted to all
  those joints (least squares, then refitted twice on the joints within 0.1 m, as a skeleton
  calibration's inliers; the true extrinsics are not used); the median distance over every
  counted (frame, joint) after it. A take's figure is the median over its neighbour pairs.
* **bone-length std** of one sensor: per bone (19), the std over the valid frames in which
  both its joints are TRACKED (bones with fewer than 10 such frames are left out); the mean
  over bones (bench/nw_ucla.py's ``bone_std_mm``). Every sensor of a take gives one figure.

Usage: python bench/rig_profiles.py [--takes 24] [--seconds 6] [--seed 0] [--fit]
           [--json OUT] [--profiles kinect_v1 azure]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kinectd.calibration.skeleton import kabsch
from kinectd.fusion.types import SensorCalibration
from kinectd.sim.kinect import KinectNoise
from kinectd.sim.profiles import RigProfile, RigProfileParams, profile_clocks, profile_params
from kinectd.sim.rig import ring_rig, sensor_names
from kinectd.sim.session import SessionOptions, simulate_session
from kinectd.sim.truth import load_truth
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
BUILTIN = ("builtin:walk_circle", "builtin:turn_in_place", "builtin:punches")
# The shared takes that stay inside a rig (the straight Bandai walks travel ~8 m).
BVH_TAKES = (
    "bandai/dataset-1_punch_normal_001.bvh",
    "bandai/dataset-2_walk-turn-left_normal_001.bvh",
    "cmu/131_01.bvh",
)
# The real pair's figures (measured by a colleague on real data, not available here).
AZURE_DISAGREEMENT_M = 0.023
AZURE_BONE_STD_M = (0.0061, 0.0068)
INLIER_M = 0.1
DISAGREEMENT_PER_BIAS2 = 2.0 * 1.538**2
MIN_BONE_FRAMES = 10
BONES = KINECT_V1.bones_array()


@dataclass(frozen=True)
class Placement:
    """One take's rig and motion."""

    motion: str
    sensors: int
    spacing_deg: float
    radius_m: float
    height_m: float
    first_angle_deg: float

    def rig(self) -> list[SensorCalibration]:
        return ring_rig(
            self.sensors,
            radius_m=self.radius_m,
            height_m=self.height_m,
            first_angle_deg=self.first_angle_deg,
            spacing_deg=self.spacing_deg,
        )


@dataclass(frozen=True)
class SensorTrack:
    """One sensor's take: (T,) exposures s, (T, J, 3) joints in its frame, (T, J) states, (T,)
    skeleton_valid."""

    exposure_s: FloatArray
    joints_m: FloatArray
    states: npt.NDArray[np.uint8]
    valid: npt.NDArray[np.bool_]


@dataclass(frozen=True)
class TakeFigures:
    disagreement_m: float  # median over the take's neighbour pairs (NaN: no pair measured)
    bone_std_m: tuple[float, ...]  # one per sensor (NaN: too few frames)


def draw_placements(count: int, seed: int, motions: Sequence[str]) -> list[Placement]:
    """``count`` random takes: motion in turn, 2-4 sensors on an arc 35-55 deg per step."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        sensors = int(rng.integers(2, 5))
        spacing = float(rng.uniform(35.0, 55.0))
        # The arc faces the actor's start (+z) within +-30 deg (punches face +z).
        centre = float(rng.uniform(-30.0, 30.0))
        out.append(
            Placement(
                motion=motions[k % len(motions)],
                sensors=sensors,
                spacing_deg=spacing,
                radius_m=float(rng.uniform(2.0, 3.0)),
                height_m=float(rng.uniform(0.8, 1.4)),
                first_angle_deg=centre - 0.5 * spacing * (sensors - 1),
            )
        )
    return out


def simulate_take(
    placement: Placement,
    params: RigProfileParams,
    seconds: float,
    seed: int,
) -> list[SensorTrack]:
    """Every sensor's skeletons of one simulated take (``run_simulate``'s draws, no images)."""
    track = load_truth(placement.motion, seconds)
    rig = placement.rig()
    names = sensor_names(placement.sensors)
    rng = np.random.default_rng(seed)
    clocks = profile_clocks(params.clocks, len(names), rng)
    options = SessionOptions(
        with_rgb=False, with_depth=False, noise=params.noise, interference=params.interference
    )
    rows: dict[str, list[tuple[float, FloatArray, npt.NDArray[np.uint8], bool]]] = {
        n: [] for n in names
    }
    for capture in simulate_session(
        track.times_s, track.joints_world_m, rig, names, clocks, rng, options
    ):
        f = capture.frame
        rows[f.sensor].append(
            (
                capture.truth.exposure_ns * 1e-9,
                np.asarray(f.joints_m, dtype=np.float64),
                np.asarray(f.states, dtype=np.uint8),
                bool(f.skeleton_valid),
            )
        )
    return [
        SensorTrack(
            np.array([r[0] for r in rows[n]]),
            np.stack([r[1] for r in rows[n]]),
            np.stack([r[2] for r in rows[n]]),
            np.array([r[3] for r in rows[n]], dtype=np.bool_),
        )
        for n in names
    ]


def pair_frames(
    a: SensorTrack, b: SensorTrack, period_s: float
) -> tuple[npt.NDArray[np.intp], ...]:
    """Indices (ia, ib) of a's and b's frames paired by nearest exposure within half a
    period, both skeletons valid."""
    if a.exposure_s.size == 0 or b.exposure_s.size == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    right = np.clip(np.searchsorted(b.exposure_s, a.exposure_s), 1, b.exposure_s.size - 1)
    left = right - 1
    nearer = np.abs(b.exposure_s[left] - a.exposure_s) <= np.abs(b.exposure_s[right] - a.exposure_s)
    ib = np.where(nearer, left, right) if b.exposure_s.size > 1 else np.zeros_like(right)
    close = np.abs(b.exposure_s[ib] - a.exposure_s) < 0.5 * period_s
    ia = np.flatnonzero(close & a.valid & b.valid[ib])
    return ia, ib[ia]


def aligned_distances_m(source_m: FloatArray, target_m: FloatArray) -> FloatArray:
    """(N,) distances after the rigid fit of source onto target, refitted twice on the
    points within INLIER_M (the first fit uses every point)."""
    use = np.ones(source_m.shape[0], dtype=np.bool_)
    dist = np.zeros(source_m.shape[0])
    for _ in range(3):
        if np.count_nonzero(use) < 3:
            break
        t = kabsch(source_m[use], target_m[use])
        dist = np.linalg.norm(source_m @ t[:3, :3].T + t[:3, 3] - target_m, axis=1)
        use = dist < INLIER_M
    return dist


def pair_disagreement_m(a: SensorTrack, b: SensorTrack, period_s: float) -> float:
    """Median distance between a's and b's jointly TRACKED joints after rigid alignment."""
    ia, ib = pair_frames(a, b, period_s)
    both = (a.states[ia] == TrackingState.TRACKED) & (b.states[ib] == TrackingState.TRACKED)
    if np.count_nonzero(both) < 3:
        return float("nan")
    return float(np.median(aligned_distances_m(b.joints_m[ib][both], a.joints_m[ia][both])))


def bone_std_m(track: SensorTrack) -> float:
    """Mean over bones of each bone length's std over the valid frames with both ends TRACKED."""
    ok = (track.states == TrackingState.TRACKED) & track.valid[:, None]
    stds = []
    for parent, child in BONES:
        use = ok[:, parent] & ok[:, child]
        if np.count_nonzero(use) >= MIN_BONE_FRAMES:
            length = np.linalg.norm(
                track.joints_m[use, child] - track.joints_m[use, parent], axis=1
            )
            stds.append(float(np.std(length)))
    return float(np.mean(stds)) if stds else float("nan")


def take_figures(tracks: Sequence[SensorTrack], period_s: float = 1.0 / 30.0) -> TakeFigures:
    """The two figures of one take (neighbours are consecutive sensors on the arc)."""
    pairs = [pair_disagreement_m(a, b, period_s) for a, b in itertools.pairwise(tracks)]
    finite = [p for p in pairs if math.isfinite(p)]
    return TakeFigures(
        float(np.median(finite)) if finite else float("nan"),
        tuple(bone_std_m(t) for t in tracks),
    )


def sweep(
    params: RigProfileParams, placements: Sequence[Placement], seconds: float, seed: int
) -> list[TakeFigures]:
    return [
        take_figures(simulate_take(p, params, seconds, seed + k)) for k, p in enumerate(placements)
    ]


def summary(figures: Sequence[TakeFigures]) -> dict[str, list[float]]:
    """Finite disagreements (one per take) and bone stds (one per sensor and take), metres."""
    dis = [f.disagreement_m for f in figures if math.isfinite(f.disagreement_m)]
    bones = [b for f in figures for b in f.bone_std_m if math.isfinite(b)]
    return {"disagreement_m": dis, "bone_std_m": bones}


def _cells(values: Sequence[float]) -> str:
    if not values:
        return "- | - | - | 0"
    v = np.asarray(values) * 1000.0
    p10, p50, p90 = np.percentile(v, [10, 50, 90])
    return f"{p50:.1f} | {p10:.1f}-{p90:.1f} | {v.min():.1f}-{v.max():.1f} | {v.size}"


def report(results: dict[str, dict[str, list[float]]]) -> list[str]:
    lines = [
        "| profile | figure | real Azure pair | sim median | sim p10-p90 | sim min-max | n |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    refs = {
        "disagreement_m": f"{AZURE_DISAGREEMENT_M * 1000:.0f} mm",
        "bone_std_m": f"{AZURE_BONE_STD_M[0] * 1000:.1f}-{AZURE_BONE_STD_M[1] * 1000:.1f} mm",
    }
    words = {"disagreement_m": "disagreement, mm", "bone_std_m": "bone-length std, mm"}
    for profile, figures in results.items():
        for key in ("disagreement_m", "bone_std_m"):
            lines.append(f"| {profile} | {words[key]} | {refs[key]} | {_cells(figures[key])} |")
    return lines


def fit_azure(
    placements: Sequence[Placement], seconds: float, seed: int, rounds: int = 2
) -> KinectNoise:
    """Scale the azure jitter to the bone-std reference, then its bias to the disagreement.

    Bone stds grow with the jitter (the bias changes no bone's std): the jitter is scaled by
    reference / measured each round. The squared disagreement is about a + k sigma_bias^2
    (:func:`_next_bias`). Returns the knobs after the last round's update (not measured).
    """
    noise = profile_params(RigProfile.AZURE).noise
    target_bone = 0.5 * sum(AZURE_BONE_STD_M)
    for k in range(rounds):
        params = dataclasses.replace(profile_params(RigProfile.AZURE), noise=noise)
        s = summary(sweep(params, placements, seconds, seed))
        bone, dis = float(np.median(s["bone_std_m"])), float(np.median(s["disagreement_m"]))
        print(
            f"round {k}: sigma_bias_m {noise.sigma_bias_m:.4f}, jitter x1 -> bone std "
            f"{bone * 1000:.2f} mm, disagreement {dis * 1000:.1f} mm",
            file=sys.stderr,
        )
        noise = _scaled_jitter(noise, target_bone / bone)
        noise = dataclasses.replace(noise, sigma_bias_m=_next_bias(noise.sigma_bias_m, dis))
    return noise


def _scaled_jitter(noise: KinectNoise, factor: float) -> KinectNoise:
    keys = (
        "sigma_torso_m",
        "sigma_girdle_m",
        "sigma_limb_m",
        "sigma_knee_m",
        "sigma_knee_flexed_m",
        "sigma_extremity_m",
        "sigma_white_m",
    )
    return dataclasses.replace(noise, **{k: getattr(noise, k) * factor for k in keys})


def _next_bias(sigma_bias_m: float, disagreement_m: float) -> float:
    """The bias whose disagreement would be the reference: the squared median distance grows
    by about DISAGREEMENT_PER_BIAS2 per unit of sigma_bias^2 (both sensors' biases differ by
    sqrt(2) sigma per axis, and the median of a 3-D normal's norm is 1.538 sigma)."""
    excess = (AZURE_DISAGREEMENT_M**2 - disagreement_m**2) / DISAGREEMENT_PER_BIAS2
    return math.sqrt(max(sigma_bias_m**2 + excess, 0.0))


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--takes", type=int, default=24, help="takes per profile (default 24)")
    ap.add_argument("--seconds", type=float, default=6.0, help="seconds per take (default 6)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--profiles",
        nargs="+",
        default=[p.value for p in RigProfile],
        choices=[p.value for p in RigProfile],
    )
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared data directory")
    ap.add_argument("--fit", action="store_true", help="re-fit the azure bias and jitter first")
    ap.add_argument("--json", type=Path, default=None, help="write every take's figures")
    args = ap.parse_args()
    motions = list(BUILTIN)
    mocap = args.data / "mocap"
    motions += [str(mocap / t) for t in BVH_TAKES if (mocap / t).is_file()]
    placements = draw_placements(args.takes, args.seed, motions)
    results: dict[str, dict[str, list[float]]] = {}
    chosen = {name: profile_params(RigProfile(name)) for name in args.profiles}
    if args.fit:
        fitted = fit_azure(placements, args.seconds, args.seed)
        print("fitted azure noise:", fitted, file=sys.stderr)
        chosen["azure (fitted)"] = dataclasses.replace(
            chosen.get("azure", profile_params(RigProfile.AZURE)), noise=fitted
        )
    for name, params in chosen.items():
        results[name] = summary(sweep(params, placements, args.seconds, args.seed))
    motion_words = ", ".join(Path(m).name for m in motions)
    print(
        f"{args.takes} takes of {args.seconds:g} s per profile, seed {args.seed}; motions in "
        f"turn: {motion_words}; 2-4 sensors, 35-55 deg apart, radius 2-3 m, height 0.8-1.4 m.\n"
    )
    print("\n".join(report(results)))
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {"placements": [dataclasses.asdict(p) for p in placements], "results": results},
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
