"""Putting views without timestamps on one timeline, by their motion.

Some recordings made elsewhere (NW-UCLA's multiview JSON) carry no timestamps, and each
view's tracker dropped different frames or tracked the person over a different part of the
take, so neither frame indices nor stretching every view over the same interval pair
frames of the same instant. But the views show one body moving: a source view's frame i is
placed at the reference's fractional frame index ``offset + i * rate``, and the pair
(rate, offset) chosen is the one under which a single rigid transform best maps the source's
midline joints onto the reference's (hip centre, spine, shoulder centre, head: a mirrored
back view leaves them in place). A person walking around traces a curve no wrong time map
fits rigidly.

Limits: a rate per view (frames dropped evenly, as a tracker at a lower rate does), not
frame-by-frame drop patterns; a person standing still gives no motion to align on.

Pure numpy. Shapes: T frames (Tr reference, Ts source), J joints.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from kinectd.calibration.skeleton import MIDLINE, CalibrationError, kabsch

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class AlignmentParams:
    rates: int = 12  # candidate rates, evenly from 1 to the views' frame-count ratio
    min_overlap: float = 0.6  # of the source's frames, inside the reference's span
    min_overlap_frames: int = 10
    clip_m: float = 0.3  # residuals clipped here: a bad frame cannot dominate the score
    trims: int = 3  # refits without the frames' worst joints
    # Another time map is a rival when the source's middle frame lands this far from where
    # the best one puts it.
    distinct_frames: float = 5.0
    ambiguity_ratio: float = 1.25  # a rival within this factor of the best residual


@dataclass(frozen=True)
class TimeMap:
    """Source frame i is at the reference's fractional frame index offset + i * rate."""

    rate: float
    offset_frames: float
    residual_m: float  # robust RMS midline distance after the best rigid fit
    overlap_frames: int
    # The best residual of a time map that places the source elsewhere (inf: none). Close
    # to ``residual_m``, the motion does not fix the alignment: a person walking a regular
    # circle looks the same, rotated, at every offset.
    rival_residual_m: float = np.inf

    def reference_index(self, source_frames: int) -> FloatArray:
        """(Ts,) fractional reference frame index of every source frame."""
        index: FloatArray = self.offset_frames + np.arange(source_frames) * self.rate
        return index

    def ambiguous(self, params: AlignmentParams) -> bool:
        return self.rival_residual_m < params.ambiguity_ratio * self.residual_m


def align_by_motion(
    reference_m: FloatArray, source_m: FloatArray, params: AlignmentParams = AlignmentParams()
) -> TimeMap:
    """The time map under which ``source_m`` (Ts, J, 3) moves rigidly with ``reference_m``
    (Tr, J, 3); each in its own sensor frame, NaN where a joint is absent. A coarse grid
    (one-frame offsets) is searched, then refined around its best point; the best rival
    of the coarse grid is reported with it."""
    ref = reference_m[:, MIDLINE]
    src = source_m[:, MIDLINE]
    ratio = len(ref) / len(src)
    rates = np.linspace(min(1.0, ratio), max(1.0, ratio), params.rates)
    offsets = np.arange(-0.5 * len(src) * rates.max(), len(ref), 1.0)
    coarse = _grid(ref, src, rates, offsets, params)
    if not coarse:
        raise CalibrationError(
            f"views of {len(ref)} and {len(src)} frames never overlap by "
            f"{params.min_overlap_frames} frames with every midline joint present"
        )
    best = min(coarse, key=lambda m: m.residual_m)
    rate_step = (rates[1] - rates[0]) if len(rates) > 1 else 0.0
    fine_rates = np.clip(best.rate + np.linspace(-rate_step, rate_step, 9), rates[0], rates[-1])
    fine_offsets = best.offset_frames + np.linspace(-1.0, 1.0, 21)
    fine = min(
        [best, *_grid(ref, src, np.unique(fine_rates), fine_offsets, params)],
        key=lambda m: m.residual_m,
    )
    middle = (len(src) - 1) / 2
    where = fine.offset_frames + middle * fine.rate
    rivals = [
        m.residual_m
        for m in coarse
        if abs(m.offset_frames + middle * m.rate - where) > params.distinct_frames
    ]
    return replace(fine, rival_residual_m=min(rivals, default=np.inf))


def _grid(
    ref: FloatArray,
    src: FloatArray,
    rates: FloatArray,
    offsets: FloatArray,
    params: AlignmentParams,
) -> list[TimeMap]:
    out = []
    for rate in rates:
        for offset in offsets:
            candidate = _score(ref, src, float(rate), float(offset), params)
            if candidate is not None:
                out.append(candidate)
    return out


def _score(
    ref: FloatArray, src: FloatArray, rate: float, offset: float, params: AlignmentParams
) -> TimeMap | None:
    index = offset + np.arange(len(src)) * rate
    inside = (index >= 0) & (index <= len(ref) - 1)
    needed = max(params.min_overlap_frames, int(np.ceil(params.min_overlap * len(src))))
    if inside.sum() < needed:
        return None
    target = _interpolate(ref, index[inside])
    source = src[inside]
    present = np.isfinite(target).all(axis=(1, 2)) & np.isfinite(source).all(axis=(1, 2))
    if present.sum() < needed:
        return None
    residual = _rigid_residual(
        source[present].reshape(-1, 3), target[present].reshape(-1, 3), params
    )
    return TimeMap(rate, offset, residual, int(present.sum()))


def _interpolate(track: FloatArray, index: FloatArray) -> FloatArray:
    """(N, J, 3) ``track`` (T, J, 3) at fractional frame indices (N,) inside [0, T - 1]."""
    i0 = np.minimum(np.floor(index).astype(np.intp), len(track) - 2)
    w = (index - i0)[:, None, None]
    out: FloatArray = track[i0] * (1 - w) + track[i0 + 1] * w
    return out


def _rigid_residual(source: FloatArray, target: FloatArray, params: AlignmentParams) -> float:
    m = kabsch(source, target)
    for _ in range(params.trims):
        r = np.linalg.norm(source @ m[:3, :3].T + m[:3, 3] - target, axis=1)
        keep = r < max(2.5 * float(np.median(r)), 0.03)
        if keep.sum() < 3:
            break
        m = kabsch(source[keep], target[keep])
    r = np.linalg.norm(source @ m[:3, :3].T + m[:3, 3] - target, axis=1)
    return float(np.sqrt(np.mean(np.minimum(r, params.clip_m) ** 2)))
