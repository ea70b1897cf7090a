"""Per-joint offsets in the skeleton calibration's final fit (kinectd.calibration.skeleton):
a tracker that places each joint with its own constant error (per sensor) no longer tilts
the pose, and noise without such errors keeps the plain fit."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.calibration.skeleton import (
    SkeletonCalibrationParams,
    fit_pair,
    fit_with_joint_offsets,
    kabsch,
    rotation_deg,
)
from kinectd.geometry.camera import invert_rigid

sys.path.insert(0, str(Path(__file__).parent))
import calibration_takes

PLAIN = SkeletonCalibrationParams(min_offset_share=float("inf"))


def _pair_take(
    motion: str, seed: int, bias_m: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint8], npt.NDArray[np.float64]]:
    """Two sensors' views (2 mm of noise, mirrored from behind) plus a constant offset per
    sensor and joint of ``bias_m`` per axis, and sensor 1's true pose in sensor 0's frame."""
    rng = np.random.default_rng(seed)
    rig = calibration_takes.ring(2, rng)
    take = calibration_takes.views(calibration_takes.motion(motion, 8.0, rng), rig, 0.002, rng)
    joints = take.joints + rng.normal(scale=bias_m, size=(2, 20, 3))[None]
    return joints, take.states, invert_rigid(rig[0]) @ rig[1]


@pytest.mark.parametrize("motion", ["walk", "squat"])
def test_constant_per_joint_errors_no_longer_tilt_the_pose(motion: str) -> None:
    with_offsets, plain = [], []
    for seed in range(6):
        joints, states, want = _pair_take(motion, seed, bias_m=0.01)
        fit = fit_pair(joints, states, 1, 0, SkeletonCalibrationParams())
        before = fit_pair(joints, states, 1, 0, PLAIN)
        assert fit is not None
        assert before is not None
        assert fit.offset_of_point is not None  # 1 cm offsets against 2 mm of noise
        with_offsets.append(float(rotation_deg(fit.target_from_source, want)))
        plain.append(float(rotation_deg(before.target_from_source, want)))
    # Measured: walk 0.01-0.02 deg against 0.04-0.58, squat 0.22-0.59 against 0.43-1.23.
    assert all(a < b for a, b in zip(with_offsets, plain, strict=True)), (with_offsets, plain)
    assert np.median(with_offsets) < 0.6 * np.median(plain), (with_offsets, plain)


def test_noise_without_constant_errors_keeps_the_plain_fit() -> None:
    joints, states, want = _pair_take("walk", 3, bias_m=0.0)
    fit = fit_pair(joints, states, 1, 0, SkeletonCalibrationParams())
    plain = fit_pair(joints, states, 1, 0, PLAIN)
    assert fit is not None
    assert plain is not None
    assert fit.offset_of_point is None
    np.testing.assert_array_equal(fit.target_from_source, plain.target_from_source)
    assert rotation_deg(fit.target_from_source, want) < 0.05


def test_offsets_shrink_to_nothing_where_the_data_cannot_tell_them_from_noise() -> None:
    rng = np.random.default_rng(4)
    source = rng.normal(scale=0.5, size=(600, 3))
    target = source + rng.normal(scale=0.01, size=source.shape)  # identity pose, white noise
    group = np.tile(np.arange(20), 30)
    block = np.arange(600) // 20
    m, offsets = fit_with_joint_offsets(source, target, group, block)
    # The offsets' spread over the joints is what the noise alone gives: shrunk to ~0.
    assert np.abs(offsets).max() < 0.002
    assert rotation_deg(m, kabsch(source, target)) < 0.02
