"""Depth-to-RGB registration: against OpenCV's ``registerDepth`` as the reference, hand-made
geometry, the z-buffer, labels, and the calibration of registered frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import (
    KINECT_V1_DEPTH,
    KINECT_V1_RGB,
    Intrinsics,
    invert_rigid,
    is_rigid,
    kinect_v1_rgb_from_depth,
    look_at,
    transform_points,
)
from kinectd.geometry.registration import DepthRegistration, register_depth_to_rgb

FLIP = np.diag([-1.0, -1.0, 1.0])  # kinectd's sensor frame <-> OpenCV's camera frame


def _scene(seed: int = 0) -> np.ndarray:
    """Background at ~3 m, a box at ~1.2 m, 5 % holes: (480, 640) uint16 mm."""
    rng = np.random.default_rng(seed)
    depth = np.full((480, 640), 3000, np.uint16)
    depth[150:330, 250:400] = 1200
    depth += rng.integers(0, 50, depth.shape).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.05] = 0
    return depth


def _k(i: Intrinsics) -> np.ndarray:
    return np.array([[i.fx_px, 0, i.cx_px], [0, i.fy_px, i.cy_px], [0, 0, 1.0]])


def test_registration_agrees_with_opencvs_register_depth() -> None:
    depth = _scene()
    m = kinect_v1_rgb_from_depth()
    ours = register_depth_to_rgb(depth, KINECT_V1_DEPTH, KINECT_V1_RGB, m)
    rt_cv = np.eye(4)
    rt_cv[:3, :3] = FLIP @ m[:3, :3] @ FLIP
    rt_cv[:3, 3] = FLIP @ m[:3, 3]
    no_distortion = np.zeros(5)
    ref = cv2.registerDepth(
        _k(KINECT_V1_DEPTH),
        _k(KINECT_V1_RGB),
        no_distortion,
        rt_cv.astype(np.float32),
        depth,
        (640, 480),
    )
    assert ref.shape == ours.shape
    assert ref.dtype == ours.dtype
    both = (ref > 0) & (ours > 0)
    assert both.sum() > 0.6 * ours.size
    # Pixels a point lands on can differ where float rounding sits on a pixel boundary.
    assert np.mean(ref[both] == ours[both]) > 0.999
    assert np.count_nonzero((ref > 0) ^ (ours > 0)) < 0.0005 * ours.size


def test_identity_registration_returns_the_depth_image() -> None:
    depth = _scene(1)
    out = register_depth_to_rgb(depth, KINECT_V1_DEPTH, KINECT_V1_DEPTH, np.eye(4))
    np.testing.assert_array_equal(out, depth)


def test_a_sideways_baseline_shifts_a_plane_by_f_b_over_z() -> None:
    cam = Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
    depth = np.zeros((480, 640), np.uint16)
    depth[200:280, 300:340] = 1000  # a patch at 1 m
    m = np.eye(4)
    m[0, 3] = 0.02  # u = cx - fx x / z: x + 0.02 m at z = 1 m moves u by -fx * 0.02 = -10 px
    out = register_depth_to_rgb(depth, cam, cam, m)
    v, u = np.nonzero(out)
    assert (u.min(), u.max(), v.min(), v.max()) == (290, 329, 200, 279)
    assert np.all(out[v, u] == 1000)


def test_the_nearest_surface_wins_each_rgb_pixel() -> None:
    cam = Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
    depth = np.full((480, 640), 2000, np.uint16)
    depth[:, 320:] = 1000  # a near wall on the right half
    m = np.eye(4)
    m[0, 3] = -0.048  # near pixels (1 m) shift by +24 px, far ones (2 m) by +12 px
    out = register_depth_to_rgb(depth, cam, cam, m)
    # The near wall hides the far points that land on its pixels, and a shadow where
    # nothing lands opens at its edge, as in a real registered Kinect image.
    row = out[240]
    assert np.all(row[344:] == 1000)
    assert np.all(row[12:332] == 2000)
    assert np.all(row[332:344] == 0)


def test_labels_follow_the_winning_depth_pixels() -> None:
    depth = _scene(2)
    labels = np.zeros(depth.shape, np.uint8)
    labels[150:330, 250:400] = 1  # the box is player 1
    reg = DepthRegistration(KINECT_V1_DEPTH, KINECT_V1_RGB, kinect_v1_rgb_from_depth())
    out, players = reg.apply_with_labels(depth, labels)
    np.testing.assert_array_equal(out, reg.apply(depth))
    near = (out > 0) & (out < 2000)
    assert near.sum() > 10_000
    assert np.all(players[near] == 1)
    assert np.all(players[out >= 2000] == 0)


def test_registration_rejects_a_wrong_image_size() -> None:
    reg = DepthRegistration(KINECT_V1_DEPTH, KINECT_V1_RGB, np.eye(4))
    with pytest.raises(ValueError, match=r"expected shape \(480, 640\)"):
        reg.apply(np.zeros((240, 320), np.uint16))


def test_kinect_v1_rgb_camera_sits_two_cm_to_the_sensors_right() -> None:
    m = kinect_v1_rgb_from_depth()
    assert is_rigid(m, tol=1e-5)
    rgb_centre = invert_rigid(m)[:3, 3]  # in the depth camera's frame, +x = sensor's left
    assert rgb_centre[0] == pytest.approx(-0.020, abs=0.002)
    assert abs(rgb_centre[1]) < 0.003
    assert abs(rgb_centre[2]) < 0.015


def test_registered_calibration_puts_a_world_point_in_the_same_place() -> None:
    cal = SensorCalibration(
        world_from_sensor=look_at((1.0, 1.0, 2.5), (0.0, 0.9, 0.0)),
        rgb_from_depth=kinect_v1_rgb_from_depth(),
    )
    reg = cal.registered()
    p_depth = np.array([[0.1, -0.2, 2.0], [-0.3, 0.4, 1.5]])
    p_rgb = transform_points(cal.rgb_from_depth, p_depth)
    np.testing.assert_allclose(
        transform_points(reg.world_from_sensor, p_rgb),
        transform_points(cal.world_from_sensor, p_depth),
        atol=1e-12,
    )
    assert reg.depth == cal.rgb
    assert reg.rgb == cal.rgb
    np.testing.assert_array_equal(reg.rgb_from_depth, np.eye(4))
