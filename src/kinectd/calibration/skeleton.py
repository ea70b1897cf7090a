"""Extrinsic calibration from skeletons: no board, a person walking around the space.

Each synchronised frame set gives, for a pair of sensors, the same joints seen in two
sensor frames: 3D-3D correspondences. A Kinect behind the actor reports a mirrored skeleton
(left and right swapped) that claims to face it, so a frame set where one sensor of a pair
sees the front and the other the back pairs each left joint with a right one. The fit
therefore runs RANSAC over frame sets, not joints: a hypothesis is the Kabsch fit of one
set's tracked joints, its support the sets whose joints it maps within ``inlier_m`` (median
over joints). Sets with a mirrored view disagree with the consistent majority and drop out;
the pose is then re-fitted on every joint of every supporting set.

Sensor ``reference`` keeps its pose; every other sensor is fitted against it, or (when they
never see the actor's front at the same time) against an already calibrated sensor they
share most support with, so sensors chain around the ring.

Pure: arrays in, poses out. Shapes: T frame sets, C sensors, J joints, N points.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinectd.errors import KinectdError
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1, mirror_permutation

FloatArray = npt.NDArray[np.float64]


class CalibrationError(KinectdError, ValueError):
    """Calibration is impossible with this input (the message says why and what to do)."""


@dataclass(frozen=True)
class SkeletonCalibrationParams:
    inlier_m: float = 0.06  # a set supports a pose when its median joint distance is below
    min_joints: int = 8  # tracked in both sensors, for a set to count
    min_sets: int = 30  # supporting sets needed for a pose
    iterations: int = 100
    # The supporting joints must span at least this in their thinnest direction: a person
    # standing still is a near-planar cloud that leaves a rotation undetermined.
    min_thickness_m: float = 0.25
    seed: int = 0


@dataclass(frozen=True)
class PairFit:
    """``target_from_source`` (4 x 4) and how well it fits."""

    target_from_source: FloatArray
    residual_m: float  # RMS joint distance over the supporting sets
    supporting_sets: int
    candidate_sets: int


def kabsch(source_m: FloatArray, target_m: FloatArray) -> FloatArray:
    """The rigid transform (4 x 4) minimising |R s + t - p|^2 over points (N, 3), N >= 3."""
    mu_s, mu_t = source_m.mean(axis=0), target_m.mean(axis=0)
    h = (source_m - mu_s).T @ (target_m - mu_t)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = mu_t - r @ mu_s
    return out


def _apply(m: FloatArray, points: FloatArray) -> FloatArray:
    out: FloatArray = points @ m[:3, :3].T + m[:3, 3]
    return out


def _tracked(joints: FloatArray, states: npt.NDArray[np.uint8]) -> npt.NDArray[np.bool_]:
    """(T, C, J) tracked and finite."""
    out: npt.NDArray[np.bool_] = (states == TrackingState.TRACKED) & np.isfinite(joints).all(
        axis=-1
    )
    return out


@dataclass(frozen=True)
class _Pair:
    """The frame sets of a sensor pair, as correspondences."""

    source: FloatArray  # (T, J, 3)
    target: FloatArray  # (T, J, 3)
    tracked_source: npt.NDArray[np.bool_]  # (T, J)
    tracked_target: npt.NDArray[np.bool_]  # (T, J)
    usable: npt.NDArray[np.intp]  # sets with every midline joint tracked in both


def _pair(joints: FloatArray, states: npt.NDArray[np.uint8], s: int, t: int) -> _Pair:
    tracked = _tracked(joints, states)
    midline = tracked[:, s][:, MIDLINE].all(axis=1) & tracked[:, t][:, MIDLINE].all(axis=1)
    return _Pair(joints[:, s], joints[:, t], tracked[:, s], tracked[:, t], np.flatnonzero(midline))


def fit_pair(
    joints: FloatArray,
    states: npt.NDArray[np.uint8],
    source: int,
    target: int,
    params: SkeletonCalibrationParams,
) -> PairFit | None:
    """RANSAC-Kabsch pose of sensor ``source`` in sensor ``target``'s frame.

    Hypotheses come from the midline joints (hip centre, spine, shoulder centre, head) of a
    few random sets: mirroring leaves them where they are. The support is then scored on
    every joint tracked in both sensors, each set under the labelling (as reported, or with
    the source's left and right swapped) that fits it better, so that back views count too.

    Args:
        joints: (T, C, J, 3) each sensor's joints in its own frame (NaN where absent).
        states: (T, C, J) tracking states.
    Returns None when fewer than ``params.min_sets`` sets support any hypothesis.
    """
    pair = _pair(joints, states, source, target)
    if len(pair.usable) < params.min_sets:
        return None
    rng = np.random.default_rng(params.seed)
    best: tuple[int, FloatArray] | None = None
    for _ in range(params.iterations):
        sample = rng.choice(pair.usable, size=HYPOTHESIS_SETS, replace=False)
        m = kabsch(
            pair.source[sample][:, MIDLINE].reshape(-1, 3),
            pair.target[sample][:, MIDLINE].reshape(-1, 3),
        )
        support = _support(m, pair, params)
        if best is None or len(support[0]) > best[0]:
            best = (len(support[0]), m)
    if best is None or best[0] < params.min_sets:
        return None
    m = best[1]
    for _ in range(REFINEMENTS):
        src, dst = _support(m, pair, params)[1:]
        if len(src) < params.min_joints:
            return None
        m = kabsch(src, dst)
    sets, src, dst = _support(m, pair, params)
    if len(sets) < params.min_sets:
        return None
    residual = float(np.sqrt(np.mean(np.sum((_apply(m, src) - dst) ** 2, axis=-1))))
    return PairFit(m, residual, len(sets), len(pair.usable))


MIDLINE = np.array([0, 1, 2, 3], dtype=np.intp)  # HipCenter, Spine, ShoulderCenter, Head
HYPOTHESIS_SETS = 3
REFINEMENTS = 3
_MIRROR = mirror_permutation(KINECT_V1)


def _support(
    m: FloatArray, pair: _Pair, params: SkeletonCalibrationParams
) -> tuple[list[int], FloatArray, FloatArray]:
    """The sets ``m`` fits (median joint error < inlier_m under the better labelling) and
    their correspondences (N, 3) source / target."""
    sets: list[int] = []
    src_parts: list[FloatArray] = []
    dst_parts: list[FloatArray] = []
    for t in pair.usable:
        best: tuple[float, FloatArray, FloatArray] | None = None
        for perm in (None, _MIRROR):
            source = pair.source[t] if perm is None else pair.source[t][perm]
            tracked_s = pair.tracked_source[t] if perm is None else pair.tracked_source[t][perm]
            both = tracked_s & pair.tracked_target[t]
            if both.sum() < params.min_joints:
                continue
            s_pts, t_pts = source[both], pair.target[t][both]
            err = float(np.median(np.linalg.norm(_apply(m, s_pts) - t_pts, axis=-1)))
            if best is None or err < best[0]:
                best = (err, s_pts, t_pts)
        if best is not None and best[0] < params.inlier_m:
            sets.append(int(t))
            src_parts.append(best[1])
            dst_parts.append(best[2])
    if not sets:
        return [], np.empty((0, 3)), np.empty((0, 3))
    return sets, np.concatenate(src_parts), np.concatenate(dst_parts)


def thickness_m(points_m: FloatArray) -> float:
    """The points' spread (std, metres) along their thinnest principal direction."""
    centred = points_m - points_m.mean(axis=0)
    return float(np.linalg.svd(centred, compute_uv=False)[-1] / np.sqrt(len(points_m)))


@dataclass(frozen=True)
class SensorPose:
    world_from_sensor: FloatArray  # (4, 4)
    fitted_against: str | None  # None: the reference, kept as configured
    residual_m: float
    supporting_sets: int


def calibrate_rig(
    joints: FloatArray,
    states: npt.NDArray[np.uint8],
    names: Sequence[str],
    world_from_reference: FloatArray,
    reference: int = 0,
    params: SkeletonCalibrationParams = SkeletonCalibrationParams(),
) -> dict[str, SensorPose]:
    """Every sensor's pose, chained from ``reference`` (its pose kept).

    Args:
        joints: (T, C, J, 3) joints in each sensor's frame; states: (T, C, J).
    Raises CalibrationError naming the sensors that could not be placed, or a degenerate
    motion.
    """
    poses = {names[reference]: SensorPose(world_from_reference, None, 0.0, 0)}
    while len(poses) < len(names):
        placed = _place_one(joints, states, names, poses, params)
        if placed is None:
            missing = [n for n in names if n not in poses]
            raise CalibrationError(
                f"sensors {', '.join(missing)}: fewer than {params.min_sets} frame sets in which "
                f"they and a calibrated sensor both track at least {params.min_joints} joints "
                "consistently; walk so that every sensor and a neighbour see your front together"
            )
        name, pose = placed
        poses[name] = pose
    return {n: poses[n] for n in names}


def _place_one(
    joints: FloatArray,
    states: npt.NDArray[np.uint8],
    names: Sequence[str],
    poses: dict[str, SensorPose],
    params: SkeletonCalibrationParams,
) -> tuple[str, SensorPose] | None:
    """The uncalibrated sensor with the best-supported fit to a calibrated one."""
    best: tuple[int, str, str, PairFit] | None = None
    for s, name in enumerate(names):
        if name in poses:
            continue
        for c, known in enumerate(names):
            if known not in poses:
                continue
            fit = fit_pair(joints, states, s, c, params)
            if fit is not None and (best is None or fit.supporting_sets > best[0]):
                best = (fit.supporting_sets, name, known, fit)
    if best is None:
        return None
    _, name, known, fit = best
    _check_motion(joints, states, names, name, known, fit, params)
    world = poses[known].world_from_sensor @ fit.target_from_source
    return name, SensorPose(world, known, fit.residual_m, fit.supporting_sets)


def _check_motion(
    joints: FloatArray,
    states: npt.NDArray[np.uint8],
    names: Sequence[str],
    name: str,
    known: str,
    fit: PairFit,
    params: SkeletonCalibrationParams,
) -> None:
    c = list(names).index(known)
    tracked = (states[:, c] == TrackingState.TRACKED) & np.isfinite(joints[:, c]).all(axis=-1)
    points = joints[:, c][tracked]
    spread = thickness_m(points)
    if spread < params.min_thickness_m:
        raise CalibrationError(
            f"{name} against {known}: the tracked joints span only {spread:.2f} m (std) in "
            f"their thinnest direction, under {params.min_thickness_m} m: a degenerate motion "
            "(someone standing still); walk around the whole space"
        )
