"""The evaluation report: every method's metrics over one fused sequence, as a JSON-ready dict.

Contract (``kinectd evaluate --json``; more keys may be added, none removed)::

    {"frames": T,
     "methods": {NAME: {"mpjpe_m", "mpjpe_p95_m", "per_joint_mpjpe_m": {joint: m},
                        "lr_swap_rate", "bone_length_abs_dev_m": {bone: m},
                        "jitter_m_s2", "bbox_error"}}}

NAME is ``unified`` (the configured mode), ``select``, ``blend``, ``mean_facing``,
``confidence_weighted``, ``sensor:<name>`` for each sensor alone and ``best_single`` (the
sensor with the lowest MPJPE: an oracle). The ground-truth metrics (``mpjpe_m``,
``mpjpe_p95_m``, ``per_joint_mpjpe_m``, ``lr_swap_rate``) are present only when the sequence
has ground truth; ``bone_length_abs_dev_m`` (the paper's Tables I/II: |mean length - ideal|
per bone, ideal = the fusion's ideal lengths) and ``bbox_error`` (Eq. 5 / Table III, a
fraction, mean over frame sets) always are. NaN becomes null in JSON.

Pure: arrays in, dict out. Shapes: T frame sets, J joints, B bones.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from kinectd.evaluation.metrics import (
    bone_length_abs_dev_m,
    error_percentile_m,
    jitter_m_s2,
    lr_swap_rate,
    mpjpe_m,
    per_joint_error_m,
)
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]

SENSOR_PREFIX = "sensor:"
BEST_SINGLE = "best_single"


@dataclass(frozen=True)
class MethodSeries:
    """One method over the sequence: positions (T, J, 3) world (NaN rows where it gave
    nothing), the truth it is judged against (T, J, 3) or None, and per-set bbox (T,)."""

    positions_m: FloatArray
    truth_m: FloatArray | None
    bbox_error: FloatArray


def _json_float(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def _bone_names() -> list[str]:
    return [KINECT_V1.bone_name(child) for _, child in KINECT_V1.bones]


def method_metrics(
    series: MethodSeries, ideal_m: FloatArray, frame_time_s: float
) -> dict[str, Any]:
    """The contract's metrics of one method."""
    dev = bone_length_abs_dev_m(series.positions_m, ideal_m)
    finite_bbox = series.bbox_error[np.isfinite(series.bbox_error)]
    out: dict[str, Any] = {
        "bone_length_abs_dev_m": {
            b: _json_float(float(d)) for b, d in zip(_bone_names(), dev, strict=True)
        },
        "bone_length_abs_dev_mean_m": _json_float(float(np.nanmean(dev)))
        if np.isfinite(dev).any()
        else None,
        "jitter_m_s2": _json_float(jitter_m_s2(series.positions_m, frame_time_s)),
        "bbox_error": _json_float(float(finite_bbox.mean())) if finite_bbox.size else None,
        "frames_with_output": int(
            np.all(np.isfinite(series.positions_m), axis=-1).any(axis=1).sum()
        ),
    }
    if series.truth_m is not None:
        per_joint = per_joint_error_m(series.positions_m, series.truth_m)
        out.update(
            {
                "mpjpe_m": _json_float(mpjpe_m(series.positions_m, series.truth_m)),
                "mpjpe_p95_m": _json_float(
                    error_percentile_m(series.positions_m, series.truth_m, 95.0)
                ),
                "per_joint_mpjpe_m": {
                    j: _json_float(float(e))
                    for j, e in zip(KINECT_V1.joints, per_joint, strict=True)
                },
                "lr_swap_rate": _json_float(lr_swap_rate(series.positions_m, series.truth_m)),
            }
        )
    return out


def best_single(methods: Mapping[str, dict[str, Any]]) -> str | None:
    """The ``sensor:<name>`` with the lowest MPJPE, or None without ground truth."""
    scored = [
        (m["mpjpe_m"], name)
        for name, m in methods.items()
        if name.startswith(SENSOR_PREFIX) and m.get("mpjpe_m") is not None
    ]
    return min(scored)[1] if scored else None


def build_report(
    methods: Mapping[str, MethodSeries], ideal_m: FloatArray, frame_time_s: float
) -> dict[str, Any]:
    """The report of all methods; adds ``best_single`` (a copy of the best sensor's metrics
    with ``"sensor"`` naming it)."""
    frames = {s.positions_m.shape[0] for s in methods.values()}
    if len(frames) > 1:
        raise ValueError(f"methods: every series must have the same T, got {sorted(frames)}")
    metrics = {name: method_metrics(s, ideal_m, frame_time_s) for name, s in methods.items()}
    best = best_single(metrics)
    if best is not None:
        metrics[BEST_SINGLE] = {**metrics[best], "sensor": best[len(SENSOR_PREFIX) :]}
    return {
        "frames": frames.pop() if frames else 0,
        "frame_time_s": frame_time_s,
        "ideal_bone_lengths_m": {
            b: _json_float(float(x)) for b, x in zip(_bone_names(), ideal_m, strict=True)
        },
        "methods": metrics,
    }
