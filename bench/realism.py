"""Realism of the simulated Kinect skeletons: real Kinect v1 (NW-UCLA) vs kinectd.sim.

Measures, for real NW-UCLA skeletons and for simulated sensor skeletons (built-in procedural
motions, 4-sensor ``ring_rig``, one stateful ``SimulatedTracker`` per sensor and model), what a
fit of :class:`kinectd.sim.kinect.KinectNoise` needs:

1. bone-length variation: std over time of each of the 19 bone lengths per sequence, median
   over sequences, and the coefficient of variation (std / mean);
2. temporal correlation: the variogram of bone lengths, 0.5 E[(L(t + lag) - L(t))^2], at
   lags of 1-8 real frames (the real frame spacing estimated from the walking cadence; the
   sim interpolated to the same time lags), and its ratio lag 1 / lag 8, which for AR(1)
   noise with coefficient rho per real frame is (1 - rho) / (1 - rho^8);
3. knee instability: thigh and shin length deviations from the sequence median by knee
   flexion (measured on the reported skeleton, as the real one must be);
4. per-sensor bias: the spread between sensors of each bone's mean length (real: the three
   views of one take; sim: the sensors of one motion);
5. frame-to-frame steps, the 5-frame high-pass residual, the bone-length outlier rate, and
   the per-group white-noise sigmas that would explain the bone stds;
6. the simulator's own failure statistics (INFERRED joints, bursts, skeleton losses).

Simulated sensors are split by the actor's facing angle (``facing_angle_deg``): "facing"
(< 60 deg, like NW-UCLA's mostly frontal subjects) and "side" (60-100 deg). A simulated
"sequence" is a run of consecutive frames of one sensor in one band with a valid skeleton.
Every frame is rendered once and observed by the trackers of two models: "before" (the white
noise model this project had, approximated, see BEFORE) and "after" (the ``KinectNoise``
defaults).

The real data are never copied: they are read from ``../shared/data`` beside the repository
(or ``--data``); without them the script says so and exits cleanly.

Usage: python bench/realism.py [--data DIR] [--seconds S] [--seed N]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
from scipy.optimize import nnls

from kinectd.sim.body import body_capsules
from kinectd.sim.kinect import KinectNoise, SimulatedTracker, knee_flexion_rad
from kinectd.sim.motion import ProceduralMotion, facing_angle_deg, procedural_motion
from kinectd.sim.render import render_depth_labels
from kinectd.sim.rig import ring_rig
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SIM_FPS = 30.0
FACING_MAX_DEG = 60.0
SIDE_BAND_DEG = (60.0, 100.0)
MIN_FRAMES = 10  # shortest sequence used (the shortest NW-UCLA view has 11 frames)
REAL_LAGS = (1, 2, 3, 4, 6, 8)  # variogram lags in real frames
SIM_MAX_LAG = 24  # sim variogram lags 1..24 frames (0.8 s), interpolated to the real lags
OUTLIER_FRACTION = 0.3
WINDOW = 5  # centred moving average for the high-pass residual
# Per-axis white noise sigma -> 3-D RMS of the 5-frame high-pass residual: the residual of
# x_t is (1 - 1/5) n_t - (1/5) * (4 neighbours), variance (16 + 4) / 25 sigma^2 per axis.
RESIDUAL_PER_SIGMA = float(np.sqrt(3.0 * (1.0 - 1.0 / WINDOW)))
# Normal adult walking cadence (steps/s; 100-120 steps/min): converts the real walks' step
# period in frames into the real frame rate.
CADENCE_STEPS_PER_S = 1.8
FLEX_BINS_DEG = (0.0, 15.0, 30.0, 45.0, 60.0, 90.0)
BONES = KINECT_V1.bones_array()
GROUPS = ("torso", "girdle", "limb", "knee", "extremity")
LEGS = (
    (KINECT_V1.index("HipLeft"), KINECT_V1.index("KneeLeft"), KINECT_V1.index("AnkleLeft")),
    (KINECT_V1.index("HipRight"), KINECT_V1.index("KneeRight"), KINECT_V1.index("AnkleRight")),
)
# The model this project had before the stateful tracker: white, independent jitter of 12 mm
# (torso, ShoulderCenter, hips), 15 mm (shoulders, elbows, knees), 22 mm (wrists, hands,
# ankles, feet), no bias, no shared part, no failures. The shoulders are approximated at
# 12 mm (they now share the girdle knob with ShoulderCenter and the hips).
BEFORE = KinectNoise(
    sigma_torso_m=0.012,
    sigma_girdle_m=0.012,
    sigma_limb_m=0.015,
    sigma_knee_m=0.015,
    sigma_knee_flexed_m=0.015,
    sigma_extremity_m=0.022,
    sigma_shared_m=0.0,
    sigma_bias_m=0.0,
    correlation_time_s=0.0,
    burst_rate_per_s=0.0,
)
MODELS: dict[str, KinectNoise] = {"before": BEFORE, "after": KinectNoise()}


def joint_groups() -> npt.NDArray[np.intp]:
    """(J,) noise group of each joint (index into GROUPS), from KinectNoise itself."""
    probe = KinectNoise(
        sigma_torso_m=0.0,
        sigma_girdle_m=1.0,
        sigma_limb_m=2.0,
        sigma_knee_m=3.0,
        sigma_extremity_m=4.0,
    )
    out: npt.NDArray[np.intp] = np.rint(probe.joint_sigmas_m()).astype(np.intp)
    return out


def bone_lengths(seq: FloatArray) -> FloatArray:
    """(T, B) bone lengths (m) of a (T, J, 3) sequence."""
    out: FloatArray = np.linalg.norm(seq[:, BONES[:, 1]] - seq[:, BONES[:, 0]], axis=-1)
    return out


def squared_differences(lengths: FloatArray, max_lag: int) -> FloatArray:
    """(max_lag, 2, B): per lag 1..max_lag, the sum of squared length differences over the
    sequence's pairs, and their count (0 where the sequence is too short)."""
    out = np.zeros((max_lag, 2, lengths.shape[1]))
    for lag in range(1, min(max_lag, lengths.shape[0] - 1) + 1):
        d = lengths[lag:] - lengths[:-lag]
        out[lag - 1] = [np.sum(d * d, axis=0), np.full(lengths.shape[1], d.shape[0])]
    return out


def leg_deviations(seq: FloatArray) -> FloatArray:
    """(2T, 3) per frame and leg: knee flexion (deg), thigh and shin deviation (m).

    Flexion comes from the same (reported) skeleton; deviations are from the sequence median.
    """
    rows = []
    for hip, knee, ankle in LEGS:
        thigh = np.linalg.norm(seq[:, knee] - seq[:, hip], axis=-1)
        shin = np.linalg.norm(seq[:, ankle] - seq[:, knee], axis=-1)
        side = 0 if hip == LEGS[0][0] else 1
        flex = np.degrees([knee_flexion_rad(p)[side] for p in seq])
        rows.append(np.column_stack([flex, thigh - np.median(thigh), shin - np.median(shin)]))
    return np.concatenate(rows)


@dataclass
class Stats:
    """Everything measured on one set of sequences (each (T, J, 3), one sensor's frame)."""

    label: str
    bone_std: list[FloatArray] = field(default_factory=list)  # per sequence (B,)
    bone_cv: list[FloatArray] = field(default_factory=list)  # per sequence (B,)
    outliers: list[npt.NDArray[np.bool_]] = field(default_factory=list)  # per sequence (T, B)
    steps: list[FloatArray] = field(default_factory=list)  # per sequence (T - 1, J)
    residuals: list[FloatArray] = field(default_factory=list)  # per sequence (T - 4, J)
    sq_diffs: list[FloatArray] = field(default_factory=list)  # per sequence (lags, 2, B)
    legs: list[FloatArray] = field(default_factory=list)  # per sequence (2T, 3)
    frames: int = 0

    def add(self, seq: FloatArray, max_lag: int) -> None:
        lengths = bone_lengths(seq)
        std = lengths.std(axis=0)
        self.bone_std.append(std)
        self.bone_cv.append(std / lengths.mean(axis=0))
        median = np.median(lengths, axis=0)
        self.outliers.append(np.abs(lengths - median) > OUTLIER_FRACTION * median)
        self.steps.append(np.linalg.norm(np.diff(seq, axis=0), axis=-1))
        self.residuals.append(np.linalg.norm(seq - _moving_average(seq), axis=-1)[2:-2])
        self.sq_diffs.append(squared_differences(lengths, max_lag))
        self.legs.append(leg_deviations(seq))
        self.frames += seq.shape[0]

    @property
    def count(self) -> int:
        return len(self.bone_std)

    def median_bone_std(self) -> FloatArray:
        out: FloatArray = np.median(np.stack(self.bone_std), axis=0)
        return out

    def median_bone_cv(self) -> FloatArray:
        out: FloatArray = np.median(np.stack(self.bone_cv), axis=0)
        return out

    def outlier_rate(self) -> FloatArray:
        """(B,) fraction of frames with the bone > 30 % off its sequence median."""
        out: FloatArray = np.concatenate(self.outliers).mean(axis=0)
        return out

    def outlier_frame_rate(self) -> float:
        """Fraction of frames with at least one outlier bone."""
        return float(np.concatenate(self.outliers).any(axis=1).mean())

    def median_step(self) -> FloatArray:
        out: FloatArray = np.median(np.concatenate(self.steps), axis=0)
        return out

    def residual_rms(self) -> FloatArray:
        out: FloatArray = np.sqrt(np.mean(np.concatenate(self.residuals) ** 2, axis=0))
        return out

    def variogram(self, lags: npt.ArrayLike) -> FloatArray:
        """(len(lags), B) bone-length variogram (m^2) pooled over sequences, at these lags in
        frames (fractional lags interpolated linearly between integer ones)."""
        total = np.sum(self.sq_diffs, axis=0)  # (max_lag, 2, B)
        gamma = 0.5 * total[:, 0] / np.maximum(total[:, 1], 1.0)
        frames = np.arange(1, gamma.shape[0] + 1)
        at = np.asarray(lags, dtype=np.float64)
        out: FloatArray = np.stack(
            [np.interp(at, frames, gamma[:, b]) for b in range(gamma.shape[1])], axis=1
        )
        return out

    def leg_rms_by_flexion(self) -> tuple[FloatArray, FloatArray, npt.NDArray[np.intp]]:
        """Per FLEX_BINS_DEG bin: thigh and shin deviation RMS (m), and the sample count."""
        rows = np.concatenate(self.legs)
        bins = np.digitize(rows[:, 0], FLEX_BINS_DEG[1:-1])
        thigh, shin, count = [], [], []
        for b in range(len(FLEX_BINS_DEG) - 1):
            sel = rows[bins == b]
            count.append(sel.shape[0])
            thigh.append(np.sqrt(np.mean(sel[:, 1] ** 2)) if sel.size else np.nan)
            shin.append(np.sqrt(np.mean(sel[:, 2] ** 2)) if sel.size else np.nan)
        return np.array(thigh), np.array(shin), np.array(count, dtype=np.intp)


def _moving_average(seq: FloatArray) -> FloatArray:
    """Centred WINDOW-frame moving average along time (edges are wrong; callers drop them)."""
    kernel = np.ones(WINDOW) / WINDOW
    out: FloatArray = np.apply_along_axis(np.convolve, 0, seq, kernel, mode="same")
    return out


def between_sensor_spread(groups: Iterable[list[FloatArray]]) -> FloatArray:
    """(B,) median over groups of the std (ddof 1) between sensors of mean bone lengths.

    Each group is the sensors (>= 2) of one take or motion, each its (T, J, 3) frames.
    """
    spreads = []
    for sensors in groups:
        means = [bone_lengths(s).mean(axis=0) for s in sensors if s.shape[0] >= MIN_FRAMES]
        if len(means) >= 2:
            spreads.append(np.std(np.stack(means), axis=0, ddof=1))
    if not spreads:
        return np.full(BONES.shape[0], np.nan)
    out: FloatArray = np.median(np.stack(spreads), axis=0)
    return out


@dataclass
class Real:
    """The NW-UCLA views, as Stats (all / walk / sit-stand), takes and the frame rate."""

    stats: dict[str, Stats]
    takes: dict[str, list[FloatArray]]
    fps: float
    step_frames: float


def walking_step_frames(walks: Iterable[FloatArray]) -> float:
    """Median over walks of the step period (frames): the first autocorrelation peak, past its
    first zero crossing, of the distance between the ankles (one oscillation per step)."""
    left, right = KINECT_V1.index("AnkleLeft"), KINECT_V1.index("AnkleRight")
    periods = []
    for seq in walks:
        x = np.linalg.norm(seq[:, left] - seq[:, right], axis=-1)
        x = x - x.mean()
        if x.shape[0] < 2 * MIN_FRAMES:
            continue
        ac = np.array([np.sum(x[k:] * x[: x.shape[0] - k]) for k in range(x.shape[0] // 2)])
        negative = np.flatnonzero(ac < 0.0)
        if not negative.size:
            continue
        lag = int(negative[0] + np.argmax(ac[negative[0] :]))
        if 0 < lag < ac.shape[0] - 1:  # parabolic refinement of the peak
            a, b, c = ac[lag - 1 : lag + 2]
            periods.append(lag + 0.5 * (a - c) / (a - 2.0 * b + c))
    return float(np.median(periods)) if periods else float("nan")


def load_real(directory: Path) -> Real:
    """NW-UCLA views grouped as all / walk (a04) / sit-stand (a05, a06), and by take."""
    groups = {"all": Stats("real"), "walk": Stats("real a04"), "sit_stand": Stats("real a05-06")}
    takes: dict[str, list[FloatArray]] = defaultdict(list)
    walks = []
    for path in sorted(directory.glob("*.json")):
        seq = np.asarray(json.loads(path.read_text())["skeletons"], dtype=np.float64)
        if seq.ndim != 3 or seq.shape[1:] != (KINECT_V1.num_joints, 3):
            continue
        if seq.shape[0] < MIN_FRAMES:
            continue
        groups["all"].add(seq, max(REAL_LAGS))
        walk = path.name.startswith("a04")
        groups["walk" if walk else "sit_stand"].add(seq, max(REAL_LAGS))
        takes[path.stem.rsplit("_", 1)[0]].append(seq)
        if walk:
            walks.append(seq)
    step_frames = walking_step_frames(walks)
    return Real(groups, dict(takes), CADENCE_STEPS_PER_S * step_frames, step_frames)


@dataclass
class Sim:
    """One model's simulated statistics: Stats per band, per-motion sensor sets, failures."""

    stats: dict[str, Stats]
    sensor_sets: list[list[FloatArray]]
    inferred: float = 0.0  # fraction of facing-band joint observations INFERRED
    not_tracked: float = 0.0
    invalid: float = 0.0  # fraction of in-range frames without a valid skeleton
    bursts_per_min: float = 0.0  # limb failure bursts started per sensor-minute
    losses_per_min: float = 0.0  # whole-skeleton losses started per sensor-minute


def _runs(mask: npt.NDArray[np.bool_]) -> Iterable[tuple[int, int]]:
    """(start, stop) of every run of True of at least MIN_FRAMES frames."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        if stop - start >= MIN_FRAMES:
            yield int(start), int(stop)


def _observe_motion(
    motion: ProceduralMotion,
    seconds: float,
    models: Mapping[str, KinectNoise],
    rngs: Mapping[str, np.random.Generator],
) -> tuple[
    FloatArray, FloatArray, dict[str, tuple[FloatArray, FloatArray, FloatArray, FloatArray]]
]:
    """Truth (T, J, 3), facing angles (T, C) and per model (reports (T, C, J, 3), states
    (T, C, J), valid (T, C), [bursts, losses] started): each frame rendered once, seen by
    every model's trackers."""
    rig = ring_rig()
    truth = procedural_motion(motion, seconds, SIM_FPS)
    trackers = {m: [SimulatedTracker(p, rngs[m]) for _ in rig] for m, p in models.items()}
    out: dict[str, tuple[list[FloatArray], list[FloatArray], list[list[bool]]]] = {
        m: ([], [], []) for m in models
    }
    for i, pose in enumerate(truth):
        capsules = body_capsules(pose)
        seen = [render_depth_labels(capsules, cal) for cal in rig]
        for m in models:
            views = [
                t.observe(pose, cal, depth, labels, i / SIM_FPS)
                for t, cal, (depth, labels) in zip(trackers[m], rig, seen, strict=True)
            ]
            out[m][0].append(np.stack([v[0] for v in views]))
            out[m][1].append(np.stack([v[1] for v in views]))
            out[m][2].append([v[2] for v in views])
    angles = np.array([[facing_angle_deg(p, c.position_m) for c in rig] for p in truth])
    arrays = {
        m: (
            np.stack(rep),
            np.stack(st).astype(np.float64),
            np.array(va, dtype=np.float64),
            np.array(
                [
                    sum(t.bursts_started for t in trackers[m]),
                    sum(t.losses_started for t in trackers[m]),
                ],
                dtype=np.float64,
            ),
        )
        for m, (rep, st, va) in out.items()
    }
    return truth, angles, arrays


def simulate(
    seconds: float, seed: int, models: Mapping[str, KinectNoise] = MODELS
) -> dict[str, Sim]:
    """Per model: sensor statistics of the procedural motions by facing band, and the truth's
    ("truth" entry, Stats only, measured on the same runs as the first model's)."""
    rngs = {m: np.random.default_rng(seed) for m in models}
    bands = ("facing", "side")
    sims = {m: Sim({b: Stats(f"sim {m} {b}") for b in bands}, []) for m in models}
    truth_sim = Sim({b: Stats(f"sim truth {b}") for b in bands}, [])
    counts: dict[str, FloatArray] = {m: np.zeros(7) for m in models}
    first = next(iter(models))
    for motion in ProceduralMotion:
        truth, angles, arrays = _observe_motion(motion, seconds, models, rngs)
        masks = {
            "facing": angles < FACING_MAX_DEG,
            "side": (angles >= SIDE_BAND_DEG[0]) & (angles <= SIDE_BAND_DEG[1]),
        }
        for m, (reports, states, valid, failures) in arrays.items():
            sensors = []
            for c in range(reports.shape[1]):
                for band, mask in masks.items():
                    for start, stop in _runs(mask[:, c] & (valid[:, c] > 0.5)):
                        sims[m].stats[band].add(reports[start:stop, c], SIM_MAX_LAG)
                        if m == first:
                            # Norms of steps and residuals are rigid-invariant: the world
                            # truth serves.
                            truth_sim.stats[band].add(truth[start:stop], SIM_MAX_LAG)
                keep = masks["facing"][:, c] & (valid[:, c] > 0.5)
                sensors.append(reports[keep, c])
            sims[m].sensor_sets.append(sensors)
            counts[m] += _failure_counts(states, valid, masks["facing"])
            counts[m][5:] += failures
    sensor_minutes = len(ProceduralMotion) * len(ring_rig()) * seconds / 60.0
    for m, sim in sims.items():
        facing_joints, inferred, not_tracked, frames, invalid, bursts, losses = counts[m]
        sim.inferred = inferred / facing_joints
        sim.not_tracked = not_tracked / facing_joints
        sim.invalid = invalid / frames
        sim.bursts_per_min = bursts / sensor_minutes
        sim.losses_per_min = losses / sensor_minutes
    return {**sims, "truth": truth_sim}


def _failure_counts(
    states: FloatArray, valid: FloatArray, facing: npt.NDArray[np.bool_]
) -> FloatArray:
    """Facing-band joint observations, INFERRED, NOT_TRACKED; frames, invalid frames; 0, 0
    (slots for the bursts and losses)."""
    in_band = states[facing]  # (N, J) of facing-band frames
    ok = valid[facing] > 0.5
    good = in_band[ok]
    return np.array(
        [
            good.size,
            np.count_nonzero(good == TrackingState.INFERRED),
            np.count_nonzero(good == TrackingState.NOT_TRACKED),
            ok.size,
            np.count_nonzero(~ok),
            0.0,
            0.0,
        ]
    )


def fit_group_sigmas(bone_std: FloatArray) -> FloatArray:
    """Per-axis sigma per GROUPS explaining bone-length stds as independent white noise.

    For independent isotropic joint noise, var(length) ~ sigma_parent^2 + sigma_child^2;
    solved for the group variances by non-negative least squares.
    """
    groups = joint_groups()
    A = np.zeros((BONES.shape[0], len(GROUPS)))
    for b, (p, c) in enumerate(BONES):
        A[b, groups[p]] += 1.0
        A[b, groups[c]] += 1.0
    variances, _ = nnls(A, bone_std**2)
    out: FloatArray = np.sqrt(variances)
    return out


def _mm(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{1000.0 * x:.1f}"


def _pct(x: float) -> str:
    return f"{100.0 * x:.2f}"


def _f2(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x:.2f}"


def _bone_names() -> list[str]:
    return [KINECT_V1.bone_name(int(child)) for _, child in BONES]


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|---" + "|---:" * (len(header) - 1) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


def _per_bone(columns: list[FloatArray], *, pct: bool = False) -> list[list[str]]:
    """Rows of bone name + one formatted cell per column, then the median row."""
    cell = _pct if pct else _mm
    rows = [[n] + [cell(float(c[b])) for c in columns] for b, n in enumerate(_bone_names())]
    rows.append(["**median**"] + [cell(float(np.nanmedian(c))) for c in columns])
    return rows


def bone_misfit(real: Stats, sim: Stats) -> float:
    """RMS over bones of log(sim / real) median bone-length std (0 = the same pattern)."""
    return float(np.sqrt(np.mean(np.log(sim.median_bone_std() / real.median_bone_std()) ** 2)))


def report_bones(real: Real, sims: Mapping[str, Sim]) -> list[str]:
    r = real.stats["all"]
    b, a = sims["before"].stats, sims["after"].stats
    cols = [r, b["facing"], a["facing"], a["side"]]
    lines = ["### Bone lengths: std over time (mm) and CV (%), median over sequences", ""]
    lines += _table(
        ["bone", "real", "sim before", "sim after", "sim after side"],
        _per_bone([s.median_bone_std() for s in cols]),
    )
    lines += [
        "",
        "Misfit, RMS over bones of log(sim std / real std): "
        f"before {bone_misfit(r, b['facing']):.3f}, after {bone_misfit(r, a['facing']):.3f} "
        "(0.1 = typically 10 % off).",
    ]
    lines += ["", "CV = std / mean (%):", ""]
    lines += _table(
        ["bone", "real", "sim before", "sim after", "sim after side"],
        _per_bone([s.median_bone_cv() for s in cols], pct=True),
    )
    return lines


def ar1_rho_from_ratio(ratio: float, last_lag: int) -> float:
    """The AR(1) coefficient per lag whose variogram ratio gamma(1) / gamma(last_lag) is
    ``ratio``: solves (1 - rho) / (1 - rho^last_lag) = ratio by bisection (NaN: no solution).
    """
    if not 1.0 / last_lag < ratio < 1.0:
        return float("nan")
    low, high = 0.0, 1.0 - 1e-12
    for _ in range(100):
        mid = 0.5 * (low + high)
        if (1.0 - mid) / (1.0 - mid**last_lag) > ratio:
            low = mid
        else:
            high = mid
    return 0.5 * (low + high)


def report_temporal(real: Real, sims: Mapping[str, Sim]) -> list[str]:
    sim_per_real = SIM_FPS / real.fps  # sim frames per real frame
    lags = np.array(REAL_LAGS, dtype=np.float64)
    sets = {
        "real": real.stats["all"].variogram(lags),
        "sim before": sims["before"].stats["facing"].variogram(lags * sim_per_real),
        "sim after": sims["after"].stats["facing"].variogram(lags * sim_per_real),
    }
    last = len(REAL_LAGS) - 1
    ratios = [g[0] / g[last] for g in sets.values()]
    rows = [[n] + [_f2(float(r[b])) for r in ratios] for b, n in enumerate(_bone_names())]
    rows.append(["**median**"] + [_f2(float(np.median(r))) for r in ratios])
    curve = [
        [name] + [_mm(float(np.sqrt(np.median(g[k])))) for k in range(len(REAL_LAGS))]
        for name, g in sets.items()
    ]
    header = ["", *[f"lag {k} ({1000.0 * k / real.fps:.0f} ms)" for k in REAL_LAGS]]
    rho = ar1_rho_from_ratio(float(np.median(ratios[0])), REAL_LAGS[-1])
    taus = [-1.0 / (CADENCE_STEPS_PER_S * f * real.step_frames) / np.log(rho) for f in (0.9, 1.1)]
    return [
        "### Temporal correlation: bone-length variogram",
        "",
        f"Real walks repeat a step every {real.step_frames:.2f} frames; at "
        f"{CADENCE_STEPS_PER_S} steps/s that is {real.fps:.1f} fps. Variogram gamma(lag) = "
        "0.5 E[(L(t + lag) - L(t))^2], pooled over sequences; the sim (facing band, 30 fps) "
        "at the same time lags. Ratio gamma(1) / gamma(8) per bone (white noise: 1; AR(1) "
        f"with coefficient rho per real frame: (1 - rho) / (1 - rho^8)):",
        "",
        *_table(["bone", *sets], rows),
        "",
        "sqrt(gamma) (mm), median over bones, at lags of real frames:",
        "",
        *_table(header, curve),
        "",
        f"The real median ratio is that of AR(1) noise with rho = {rho:.3f} per real frame, "
        f"i.e. a correlation time of {-1.0 / real.fps / np.log(rho):.3f} s "
        f"({min(taus):.2f}-{max(taus):.2f} s for a cadence 10 % lower or higher).",
    ]


def report_knees(real: Real, sims: Mapping[str, Sim]) -> list[str]:
    sets = [
        ("real", real.stats["all"]),
        ("sim before", sims["before"].stats["facing"]),
        ("sim after", sims["after"].stats["facing"]),
    ]
    header = ["knee flexion (deg)"]
    for name, _ in sets:
        header += [f"{name} thigh", f"{name} shin", f"{name} n"]
    tables = [s.leg_rms_by_flexion() for _, s in sets]
    rows = []
    for k in range(len(FLEX_BINS_DEG) - 1):
        row = [f"{FLEX_BINS_DEG[k]:.0f}-{FLEX_BINS_DEG[k + 1]:.0f}"]
        for thigh, shin, count in tables:
            row += [_mm(float(thigh[k])), _mm(float(shin[k])), str(int(count[k]))]
        rows.append(row)
    return [
        "### Knees: thigh / shin length deviation RMS (mm) by knee flexion",
        "",
        "Deviation from the sequence median; flexion measured on the reported skeleton "
        f"(last bin: {FLEX_BINS_DEG[-2]:.0f} deg and more); n = leg-frames.",
        "",
        *_table(header, rows),
    ]


def report_spread(real: Real, sims: Mapping[str, Sim]) -> list[str]:
    cols = [
        between_sensor_spread(real.takes.values()),
        between_sensor_spread(sims["before"].sensor_sets),
        between_sensor_spread(sims["after"].sensor_sets),
    ]
    return [
        "### Per-sensor bias: std between sensors of a bone's mean length (mm)",
        "",
        f"Real: the 3 views of each of the {len(real.takes)} takes; sim: the facing-band "
        "frames of each sensor (>= 10) per motion. Median over takes / motions.",
        "",
        *_table(["bone", "real", "sim before", "sim after"], _per_bone(cols)),
    ]


def report_joints(real: Real, sims: Mapping[str, Sim]) -> list[str]:
    r = real.stats["all"]
    b, a, t = sims["before"].stats, sims["after"].stats, sims["truth"].stats
    steps = [x.median_step() for x in (r, a["facing"], t["facing"])]
    resid = [x.residual_rms() for x in (r, b["facing"], a["facing"], a["side"], t["facing"])]
    rows = []
    for j, name in enumerate(KINECT_V1.joints):
        rows.append([name] + [_mm(float(x[j])) for x in steps + resid])
    rows.append(["**median**"] + [_mm(float(np.median(x))) for x in steps + resid])
    return [
        "### Joints: step median |p_t - p_t-1| and 5-frame high-pass residual RMS (mm)",
        "",
        "Real frames are ~13 fps and its steps and residuals are mostly true motion (see the "
        "text); sim at 30 fps; the sim truth's own residual is the true motion leaking "
        "through the high-pass.",
        "",
        *_table(
            [
                "joint",
                "real step",
                "sim after step",
                "sim truth step",
                "real resid",
                "sim before resid",
                "sim after resid",
                "sim after side resid",
                "sim truth resid",
            ],
            rows,
        ),
    ]


def report_outliers(real: Real, sims: Mapping[str, Sim]) -> list[str]:
    sets = [real.stats["all"], sims["before"].stats["facing"], sims["after"].stats["facing"]]
    sets.append(sims["after"].stats["side"])
    rows = _per_bone([s.outlier_rate() for s in sets], pct=True)[:-1]
    rows.append(["**any bone (% of frames)**"] + [_pct(s.outlier_frame_rate()) for s in sets])
    return [
        f"### Bone-length outliers: % of frames > {OUTLIER_FRACTION:.0%} off the sequence median",
        "",
        *_table(["bone", "real", "sim before", "sim after", "sim after side"], rows),
    ]


def report_sigmas(real: Real, sims: Mapping[str, Sim]) -> list[str]:
    after = KinectNoise()
    default = [
        after.sigma_torso_m,
        after.sigma_girdle_m,
        after.sigma_limb_m,
        after.sigma_knee_m,
        after.sigma_extremity_m,
    ]
    fits = [
        fit_group_sigmas(x.median_bone_std())
        for x in (real.stats["all"], sims["before"].stats["facing"], sims["after"].stats["facing"])
    ]
    rows = [[g, _mm(default[k])] + [_mm(float(f[k])) for f in fits] for k, g in enumerate(GROUPS)]
    return [
        "### Implied independent per-axis sigma per KinectNoise group (mm)",
        "",
        "From the bone stds (var L = sigma_parent^2 + sigma_child^2, NNLS); the sim columns "
        "check the estimator against the known knobs (knee: straight).",
        "",
        *_table(["group", "after knob", "real", "sim before", "sim after"], rows),
    ]


def report_failures(sims: Mapping[str, Sim]) -> list[str]:
    rows = []
    for m in ("before", "after"):
        s = sims[m]
        rows.append(
            [
                m,
                _pct(s.inferred),
                _pct(s.not_tracked),
                _pct(s.invalid),
                f"{s.bursts_per_min:.1f}",
                f"{s.losses_per_min:.1f}",
            ]
        )
    return [
        "### Simulated failures",
        "",
        "States and skeleton validity in the facing band; bursts and losses started per "
        "sensor-minute over all frames of the three motions.",
        "",
        *_table(
            [
                "model",
                "INFERRED % of joints",
                "NOT_TRACKED %",
                "frames without skeleton %",
                "limb bursts / sensor-min",
                "skeleton losses / sensor-min",
            ],
            rows,
        ),
    ]


def report(real: Real, sims: Mapping[str, Sim]) -> list[str]:
    r, a = real.stats["all"], sims["after"].stats
    lines = [
        f"Real: {r.count} NW-UCLA views, {r.frames} frames "
        f"(walk {real.stats['walk'].count}, sit/stand {real.stats['sit_stand'].count}). "
        f"Sim after, facing (< {FACING_MAX_DEG:.0f} deg): {a['facing'].count} runs, "
        f"{a['facing'].frames} frames; side ({SIDE_BAND_DEG[0]:.0f}-{SIDE_BAND_DEG[1]:.0f} "
        f"deg): {a['side'].count} runs, {a['side'].frames} frames.",
        "",
    ]
    sections = (
        report_bones,
        report_temporal,
        report_knees,
        report_spread,
        report_outliers,
        report_joints,
        report_sigmas,
    )
    for section in sections:
        lines += [*section(real, sims), ""]
    return lines + report_failures(sims)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared data directory")
    ap.add_argument("--seconds", type=float, default=8.0, help="seconds per procedural motion")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    directory = args.data / "kinect" / "nw_ucla"
    if not directory.is_dir() or not any(directory.glob("*.json")):
        print(f"No NW-UCLA data at {directory}: nothing to compare (see --data).")
        sys.exit(0)
    real = load_real(directory)
    if real.stats["all"].count == 0:
        print(f"No usable NW-UCLA sequence (>= {MIN_FRAMES} frames) in {directory}.")
        sys.exit(0)
    sims = simulate(args.seconds, args.seed)
    if sims["after"].stats["facing"].count == 0 or sims["after"].stats["side"].count == 0:
        print("The simulation produced no facing or side run; try more --seconds.")
        sys.exit(1)
    print("\n".join(report(real, sims)))


if __name__ == "__main__":
    main()
