"""Sensor clock offsets from the body's motion, for takes recorded elsewhere.

Files from several sensors carry each sensor's own clock (Azure Kinect device stamps, a
tool's time column). Their offset is found from the person they all see: the speed of the
body centre (the mean of the torso joints) and the mean speed of the hands and feet do not
depend on where a sensor stands, so one sensor's speeds are the reference's shifted by the
clock offset, plus noise. Speeds are taken over 3 frames and smoothed (Gaussian, 2 frames)
against the joints' noise. The offset is the lag that maximises their correlation (Pearson,
over the times both cover): a coarse search over +-``max_offset_ns``, then a fine one around
the best lag and a parabola through the fine peak, for sub-frame resolution; the other
sensor's signal is interpolated linearly between its frames at the reference's times plus
the lag. On synthetic motion at 30 fps (tests/test_motion_offsets.py, 20 s, another pose and
capture phase) the error is ~0.1 ms with 2 mm joint noise and under 0.7 ms with 10 mm; an
offset is flagged unreliable (``doubt``) when the correlation is low (no motion), another
lag is nearly as good (periodic motion) or the common motion is short (under 2.5 s).

Convention: ``offset_ns`` is the sensor's stamp minus the reference's for the same instant
(the sensor's clock is that much ahead); subtract it from the sensor's stamps to put them on
the reference's clock.

Pure numpy; Kinect v1 joint order (the importers' output). Shapes: T frames, J = 20 joints.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinectd.skeleton.topology import KINECT_V1, KINECT_V1_TORSO

FloatArray = npt.NDArray[np.float64]

_TORSO = tuple(KINECT_V1.joints.index(j) for j in KINECT_V1_TORSO)
_ENDS = tuple(
    KINECT_V1.joints.index(j) for j in ("HandLeft", "HandRight", "FootLeft", "FootRight", "Head")
)


@dataclass(frozen=True)
class OffsetParams:
    """Search range and resolution of :func:`motion_offset`."""

    max_offset_ns: int = 500_000_000
    coarse_step_ns: int = 5_000_000
    fine_step_ns: int = 250_000
    max_gap_ns: int = 100_000_000  # no speed across a larger gap between frames
    speed_span_frames: int = 3  # speeds from positions this many frames apart (less noise)
    smooth_sigma_frames: float = 2.0  # Gaussian smoothing of the speeds (see _smoothed)
    min_overlap_s: float = 1.0  # both signals must cover this much time at the lag
    min_reliable_overlap_s: float = 2.5  # shorter: a few seconds of motion correlate by chance
    min_correlation: float = 0.6  # below: not reliable
    rival_margin_ns: int = 66_000_000  # a rival peak is a lag at least this far from the best
    min_rival_gap: float = 0.05  # reliable only if the best beats every rival by this much


@dataclass(frozen=True)
class ClockOffset:
    """One sensor's offset to the reference (see the module docstring for the sign)."""

    offset_ns: float
    correlation: float  # at the offset (1 = the same motion signal)
    rival_correlation: float  # the best at lags further than rival_margin_ns away
    overlap_s: float
    doubt: str = ""  # why the offset is not reliable ('' when it is)

    @property
    def reliable(self) -> bool:
        return not self.doubt

    @property
    def offset_ms(self) -> float:
        return self.offset_ns / 1e6


@dataclass(frozen=True)
class MotionSignal:
    """Speeds at the midpoints between frames ``speed_span_frames`` apart: (N,) stamps (ns,
    float) and (N, 2) channels (body centre speed, mean speed of hands, feet and head; m/s;
    NaN unknown). Means over both sides, because a sensor behind the person may swap them."""

    times_ns: FloatArray
    speeds: FloatArray


def motion_signal(
    times_ns: npt.ArrayLike, joints_m: npt.ArrayLike, params: OffsetParams | None = None
) -> MotionSignal:
    """The speed channels of one track: (T,) increasing stamps, (T, 20, 3) joints (NaN where
    not tracked)."""
    p = params or OffsetParams()
    t = np.asarray(times_ns, dtype=np.float64)
    joints = np.asarray(joints_m, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (KINECT_V1.num_joints, 3) or len(t) != len(joints):
        raise ValueError(f"joints_m: expected ({len(t)}, 20, 3), got {joints.shape}")
    k = p.speed_span_frames
    if len(t) <= k:
        return MotionSignal(np.empty(0), np.empty((0, 2)))
    points = np.stack([joints[:, list(_TORSO)].mean(axis=1)] + [joints[:, j] for j in _ENDS], 1)
    step_ok = (np.diff(t) > 0) & (np.diff(t) <= p.max_gap_ns)
    # The span is usable when every frame step inside it is.
    ok = np.convolve(step_ok.astype(np.int64), np.ones(k, dtype=np.int64), "valid") == k
    span = t[k:] - t[:-k]
    moved = np.linalg.norm(points[k:] - points[:-k], axis=-1)  # (N, 6) metres
    speed = moved / np.where(ok, span, np.nan)[:, None] * 1e9
    channels = np.stack([speed[:, 0], speed[:, 1:].mean(axis=1)], axis=1)
    return MotionSignal((t[k:] + t[:-k]) / 2, _smoothed(channels, p.smooth_sigma_frames))


def _smoothed(values: FloatArray, sigma: float) -> FloatArray:
    """(N, C) smoothed by a Gaussian of ``sigma`` samples, NaN-aware (unknown samples get no
    weight; a sample stays NaN when it was). Linear interpolation between samples flattens a
    signal's fast wiggles, more half-way between samples than near them, which would pull
    the lag towards whole frames; a signal without them interpolates almost exactly."""
    if sigma <= 0 or len(values) == 0:
        return values
    half = int(np.ceil(3 * sigma))
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    known = np.isfinite(values)
    out = np.empty_like(values)
    for c in range(values.shape[1]):
        num = np.convolve(np.where(known[:, c], values[:, c], 0.0), kernel, "same")
        den = np.convolve(known[:, c].astype(np.float64), kernel, "same")
        out[:, c] = np.where(known[:, c] & (den > 0), num / np.where(den > 0, den, 1), np.nan)
    return out


def motion_offset(
    reference: MotionSignal, other: MotionSignal, params: OffsetParams | None = None
) -> ClockOffset | None:
    """``other``'s clock offset to ``reference``; None when at no lag in range do the two
    overlap for ``min_overlap_s`` with motion in both."""
    p = params or OffsetParams()
    coarse = np.arange(-p.max_offset_ns, p.max_offset_ns + 1, p.coarse_step_ns, dtype=np.float64)
    coarse_scores = np.array([_score(reference, other, lag, p) for lag in coarse])
    if not np.isfinite(coarse_scores).any():
        return None
    best = float(coarse[np.nanargmax(coarse_scores)])
    fine = best + np.arange(-p.coarse_step_ns, p.coarse_step_ns + 1, p.fine_step_ns)
    fine_scores = np.array([_score(reference, other, lag, p) for lag in fine])
    k = int(np.nanargmax(fine_scores))
    offset = float(fine[k]) + _parabola_peak(fine_scores, k) * p.fine_step_ns
    correlation = _score(reference, other, offset, p)
    if not np.isfinite(correlation):
        correlation = float(fine_scores[k])
    far = np.abs(coarse - offset) >= p.rival_margin_ns
    rival = float(np.nanmax(coarse_scores[far])) if np.isfinite(coarse_scores[far]).any() else -1
    overlap = _overlap_s(reference, other, offset)
    return ClockOffset(offset, correlation, rival, overlap, _doubt(correlation, rival, overlap, p))


def _doubt(correlation: float, rival: float, overlap_s: float, p: OffsetParams) -> str:
    if correlation < p.min_correlation:
        return f"correlation under {p.min_correlation:g} (too little motion?)"
    if correlation - rival < p.min_rival_gap:
        return f"another lag fits nearly as well ({rival:.2f}: periodic motion?)"
    if overlap_s < p.min_reliable_overlap_s:
        return f"only {overlap_s:.1f} s of common motion"
    return ""


def estimate_clock_offsets(
    tracks: Mapping[str, tuple[npt.ArrayLike, npt.ArrayLike]], params: OffsetParams | None = None
) -> dict[str, ClockOffset | None]:
    """Every track's offset to the first one (name -> (stamps ns, (T, 20, 3) joints m)); the
    first maps to an offset of 0."""
    p = params or OffsetParams()
    signals = {name: motion_signal(t, j, p) for name, (t, j) in tracks.items()}
    names = list(signals)
    if not names:
        return {}
    ref = signals[names[0]]
    out: dict[str, ClockOffset | None] = {names[0]: ClockOffset(0.0, 1.0, -1.0, 0.0)}
    for name in names[1:]:
        out[name] = motion_offset(ref, signals[name], p)
    return out


def _shifted(other: MotionSignal, at_ns: FloatArray) -> FloatArray:
    """(N, 2) of ``other``'s channels interpolated at ``at_ns`` (NaN outside its span)."""
    out = np.full((len(at_ns), other.speeds.shape[1]), np.nan)
    inside = (at_ns >= other.times_ns[0]) & (at_ns <= other.times_ns[-1])
    if len(other.times_ns) < 2 or not inside.any():
        return out
    i = np.clip(np.searchsorted(other.times_ns, at_ns[inside], side="right") - 1, 0, None)
    i = np.minimum(i, len(other.times_ns) - 2)
    t0, t1 = other.times_ns[i], other.times_ns[i + 1]
    w = ((at_ns[inside] - t0) / np.where(t1 > t0, t1 - t0, 1.0))[:, None]
    # NaN neighbours stay NaN (no speed across a gap or an untracked frame).
    out[inside] = other.speeds[i] * (1 - w) + other.speeds[i + 1] * w
    return out


def _score(reference: MotionSignal, other: MotionSignal, lag_ns: float, p: OffsetParams) -> float:
    """Mean over channels of the Pearson correlation of reference(t) with other(t + lag)."""
    theirs = _shifted(other, reference.times_ns + lag_ns)
    ours = reference.speeds
    both = np.isfinite(ours).all(axis=1) & np.isfinite(theirs).all(axis=1)
    if both.sum() < 3 or _span_s(reference.times_ns[both]) < p.min_overlap_s:
        return float("nan")
    a, b = ours[both] - ours[both].mean(axis=0), theirs[both] - theirs[both].mean(axis=0)
    norm = np.sqrt((a * a).sum(axis=0) * (b * b).sum(axis=0))
    if (norm <= 0).any():
        return float("nan")  # a channel without motion in one of them
    return float(((a * b).sum(axis=0) / norm).mean())


def _overlap_s(reference: MotionSignal, other: MotionSignal, lag_ns: float) -> float:
    theirs = _shifted(other, reference.times_ns + lag_ns)
    both = np.isfinite(reference.speeds).all(axis=1) & np.isfinite(theirs).all(axis=1)
    return _span_s(reference.times_ns[both])


def _span_s(times_ns: FloatArray) -> float:
    return float(times_ns[-1] - times_ns[0]) / 1e9 if len(times_ns) > 1 else 0.0


def _parabola_peak(scores: FloatArray, k: int) -> float:
    """Sub-step position (-0.5..0.5) of the peak of the parabola through k-1, k, k+1."""
    if k == 0 or k == len(scores) - 1 or not np.isfinite(scores[k - 1 : k + 2]).all():
        return 0.0
    left, mid, right = scores[k - 1], scores[k], scores[k + 1]
    denom = left - 2 * mid + right
    return float(np.clip(0.5 * (left - right) / denom, -0.5, 0.5)) if denom < 0 else 0.0
