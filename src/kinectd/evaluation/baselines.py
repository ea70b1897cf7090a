"""Baseline fusions the evaluation compares kinectd's unified skeleton with.

* ``mean_facing``: per joint, the mean over the sensors the actor faces (the fusion's own
  facing decision) of their usable candidates: what fusing the right sensors naively gives.
* ``confidence_weighted``: per joint, the mean over every sensor that reports a skeleton,
  weighted by its tracking state (TRACKED 1, INFERRED 0.5, NOT_TRACKED 0), as earlier
  multi-Kinect systems did (e.g. Yeung et al. 2013 weight by the SDK's confidence). It has
  no notion of a sensor seeing the actor from behind, which is the point of comparing.

Both are pure functions of one frame set. Shapes: C sensors, J joints.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from kinectd.skeleton.states import TrackingState

FloatArray = npt.NDArray[np.float64]

STATE_WEIGHTS = {
    TrackingState.TRACKED: 1.0,
    TrackingState.INFERRED: 0.5,
    TrackingState.NOT_TRACKED: 0.0,
}


def _check(
    joints_world_m: FloatArray, states: npt.NDArray[np.uint8], mask: npt.NDArray[np.bool_]
) -> None:
    if joints_world_m.ndim != 3 or joints_world_m.shape[2] != 3:
        raise ValueError(f"joints_world_m: expected (C, J, 3), got {joints_world_m.shape}")
    if states.shape != joints_world_m.shape[:2]:
        raise ValueError(f"states: expected {joints_world_m.shape[:2]} (C, J), got {states.shape}")
    if mask.shape != joints_world_m.shape[:1]:
        raise ValueError(
            f"sensor mask: expected ({joints_world_m.shape[0]},) (C,), got {mask.shape}"
        )


def state_weights(states: npt.NDArray[np.uint8]) -> FloatArray:
    """(C, J) weights of tracking states (C, J)."""
    table = np.zeros(256)
    for state, weight in STATE_WEIGHTS.items():
        table[int(state)] = weight
    out: FloatArray = table[states]
    return out


def weighted_mean(joints_world_m: FloatArray, weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per-joint weighted mean (J, 3) of candidates (C, J, 3) with weights (C, J), and the
    normalised weights (J, C). Non-finite candidates get weight 0; a joint with no weight
    is NaN."""
    w = np.where(np.all(np.isfinite(joints_world_m), axis=-1), weights, 0.0)
    total = w.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.where(total > 0, w / np.where(total > 0, total, 1.0), 0.0)
    filled = np.where(np.isfinite(joints_world_m), joints_world_m, 0.0)
    mean = np.einsum("cj,cjk->jk", norm, filled)
    mean[total <= 0] = np.nan
    return mean, norm.T


def mean_facing(
    joints_world_m: FloatArray, states: npt.NDArray[np.uint8], facing: npt.NDArray[np.bool_]
) -> tuple[FloatArray, FloatArray]:
    """Mean (J, 3) over facing sensors' tracked or inferred candidates, and weights (J, C).

    Where no facing sensor tracks or infers a joint, every facing sensor's finite guess counts.
    """
    _check(joints_world_m, states, facing)
    usable = (states != TrackingState.NOT_TRACKED) & facing[:, None]
    fallback = ~usable.any(axis=0, keepdims=True) & facing[:, None]
    weights = (usable | fallback).astype(np.float64)
    return weighted_mean(joints_world_m, weights)


def confidence_weighted(
    joints_world_m: FloatArray, states: npt.NDArray[np.uint8], valid: npt.NDArray[np.bool_]
) -> tuple[FloatArray, FloatArray]:
    """State-weighted mean (J, 3) over all sensors with a skeleton, and weights (J, C)."""
    _check(joints_world_m, states, valid)
    weights = state_weights(states) * valid[:, None]
    return weighted_mean(joints_world_m, weights)
