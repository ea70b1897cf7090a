"""Skeleton-based extrinsic calibration (pure core): Kabsch, RANSAC over frame sets with
mirrored back views, chaining, and the too-little-motion and too-few-frames refusals. Synthetic
skeletons with known poses; the simulator-based accuracy check is in the note of issue 6."""

from __future__ import annotations

import numpy as np
import pytest

from kinectd.calibration.skeleton import (
    CalibrationError,
    SkeletonCalibrationParams,
    calibrate_rig,
    fit_pair,
    kabsch,
)
from kinectd.geometry.camera import invert_rigid, look_at, transform_points
from kinectd.sim.truth import load_truth
from kinectd.skeleton.topology import mirror_permutation

RIG = [
    look_at((np.cos(a) * 2.5, 1.0, np.sin(a) * 2.5), (0.0, 0.9, 0.0))
    for a in (np.pi / 2, 0.0, -np.pi / 2, np.pi)
]


def _rotation_deg(a: np.ndarray, b: np.ndarray) -> float:
    r = a[:3, :3].T @ b[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


def _views(
    world: np.ndarray, noise_m: float, mirror_back: bool, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(T, C, J, 3) each sensor's view of the truth, (T, C, J) states: all tracked. A sensor
    the actor turns his back on reports the skeleton with left and right swapped."""
    rng = np.random.default_rng(seed)
    t, j = world.shape[:2]
    joints = np.empty((t, len(RIG), j, 3))
    perm = mirror_permutation()
    for c, pose in enumerate(RIG):
        local = transform_points(invert_rigid(pose), world)
        local += rng.normal(scale=noise_m, size=local.shape)
        if mirror_back:
            # The actor's front is where his left-to-right axis, turned, points.
            right = world[:, 8] - world[:, 4]  # ShoulderRight - ShoulderLeft
            forward = np.cross(right, [0.0, 1.0, 0.0])
            to_sensor = pose[:3, 3] - world[:, 0]
            back = np.einsum("ti,ti->t", forward, to_sensor) < 0
            local[back] = local[back][:, perm]
        joints[:, c] = local
    return joints, np.full((t, len(RIG), j), 2, dtype=np.uint8)


@pytest.fixture(scope="module")
def walk() -> np.ndarray:
    track = load_truth("builtin:walk_circle", 8.0)
    return track.joints_world_m[::4]  # 30 Hz


def test_kabsch_recovers_a_rigid_transform_exactly() -> None:
    rng = np.random.default_rng(1)
    points = rng.normal(size=(30, 3))
    truth = look_at((1.0, 2.0, 3.0), (0.0, 0.5, 0.0))
    np.testing.assert_allclose(kabsch(points, transform_points(truth, points)), truth, atol=1e-12)


def test_fit_pair_finds_the_pose_through_mirrored_back_views(walk: np.ndarray) -> None:
    joints, states = _views(walk, noise_m=0.01, mirror_back=True)
    fit = fit_pair(joints, states, 1, 0, SkeletonCalibrationParams())
    assert fit is not None
    truth = invert_rigid(RIG[0]) @ RIG[1]
    assert _rotation_deg(fit.target_from_source, truth) < 0.5
    assert np.linalg.norm(fit.target_from_source[:3, 3] - truth[:3, 3]) < 0.02
    assert fit.residual_m < 0.03


def test_a_rig_is_chained_around_the_ring(walk: np.ndarray) -> None:
    joints, states = _views(walk, noise_m=0.01, mirror_back=True, seed=2)
    poses = calibrate_rig(joints, states, ["k0", "k1", "k2", "k3"], RIG[0])
    for name, truth in zip(["k0", "k1", "k2", "k3"], RIG, strict=True):
        assert _rotation_deg(poses[name].world_from_sensor, truth) < 0.5
        assert np.linalg.norm(poses[name].world_from_sensor[:3, 3] - truth[:3, 3]) < 0.03
    assert poses["k0"].fitted_against is None


def test_someone_standing_still_is_a_degenerate_motion(walk: np.ndarray) -> None:
    still = np.repeat(walk[:1], 120, axis=0)
    joints, states = _views(still, noise_m=0.005, mirror_back=False)
    with pytest.raises(CalibrationError, match="too little motion"):
        calibrate_rig(joints, states, ["k0", "k1", "k2", "k3"], RIG[0])


def test_too_few_frame_sets_name_the_sensors(walk: np.ndarray) -> None:
    joints, states = _views(walk[:10], noise_m=0.01, mirror_back=False)
    with pytest.raises(CalibrationError) as raised:
        calibrate_rig(joints, states, ["k0", "k1", "k2", "k3"], RIG[0])
    for name in ("k1", "k2", "k3"):
        assert f"the take has 10 frames of {name} seen with k0, at least 30 are needed" in str(
            raised.value
        )


def test_resample_interpolates_between_neighbours_and_refuses_gaps() -> None:
    from kinectd.calibration.timing import Track, resample

    times = np.array([0, 33_000_000, 66_000_000, 200_000_000], dtype=np.int64)
    joints = np.zeros((4, 20, 3))
    joints[:, :, 0] = np.array([0.0, 1.0, 2.0, 3.0])[:, None]
    states = np.full((4, 20), 2, dtype=np.uint8)
    states[2, 5] = 1
    track = Track(times, joints, states)
    at = np.array([16_500_000, 49_500_000, 100_000_000, -1, 300_000_000], dtype=np.int64)
    out, st = resample(track, at)
    assert out[0, 0, 0] == pytest.approx(0.5)
    assert out[1, 0, 0] == pytest.approx(1.5)
    assert st[1, 5] == 1  # the lower state of the two neighbours
    assert np.isnan(out[2]).all()  # 66 -> 200 ms: a gap, not interpolated
    assert (st[2:] == 0).all()
    assert np.isnan(out[3:]).all()  # before the first and after the last frame
