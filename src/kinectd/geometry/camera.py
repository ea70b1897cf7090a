"""Pinhole cameras and rigid transforms in kinectd's sensor convention.

Sensor frame: Kinect skeleton space. Right-handed, metres, origin at the depth camera,
+z along the optical axis into the scene, +y up, +x to the sensor's left. Joints, depth
back-projections and normals in a sensor frame all use it.

Image: pixel (u, v) with u to the right and v down, as stored in row-major arrays
``image[v, u]``. Hence ``u = cx - fx * x / z`` and ``v = cy - fy * y / z``.

World frame: right-handed, metres, +y up; defined by the extrinsics ``world_from_sensor``
(4 x 4 homogeneous matrices mapping sensor coordinates to world coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one camera (pixels), with the image size."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int
    height_px: int

    def project(self, points_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Project sensor-frame points (..., 3) to pixels.

        Returns:
            (uv, z_m): uv (..., 2) float pixel coordinates and z_m (...,) depth. Points with
            z <= 0 get NaN pixel coordinates.
        """
        p = np.asarray(points_m, dtype=np.float64)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = np.where(z > 0.0, 1.0 / z, np.nan)
        u = self.cx_px - self.fx_px * p[..., 0] * inv_z
        v = self.cy_px - self.fy_px * p[..., 1] * inv_z
        return np.stack([u, v], axis=-1), z

    def backproject(
        self, u_px: npt.ArrayLike, v_px: npt.ArrayLike, z_m: npt.ArrayLike
    ) -> FloatArray:
        """Sensor-frame points (..., 3) of pixels (u, v) at depth z (metres along +z)."""
        u = np.asarray(u_px, dtype=np.float64)
        v = np.asarray(v_px, dtype=np.float64)
        z = np.asarray(z_m, dtype=np.float64)
        x = (self.cx_px - u) * z / self.fx_px
        y = (self.cy_px - v) * z / self.fy_px
        return np.stack(np.broadcast_arrays(x, y, z), axis=-1)

    def scaled(self, factor: float) -> Intrinsics:
        """The same camera at another resolution (e.g. 0.5 for 320x240)."""
        return Intrinsics(
            self.fx_px * factor,
            self.fy_px * factor,
            (self.cx_px + 0.5) * factor - 0.5,
            (self.cy_px + 0.5) * factor - 0.5,
            round(self.width_px * factor),
            round(self.height_px * factor),
        )


# Kinect v1 depth (IR) and RGB cameras at 640x480, from N. Burrus' widely used calibration.
KINECT_V1_DEPTH = Intrinsics(594.21, 591.04, 339.31, 242.74, 640, 480)
KINECT_V1_RGB = Intrinsics(529.22, 525.56, 328.94, 267.48, 640, 480)


def transform_points(matrix: npt.ArrayLike, points: npt.ArrayLike) -> FloatArray:
    """Apply a 4 x 4 rigid transform to points (..., 3)."""
    m = np.asarray(matrix, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    out: FloatArray = p @ m[:3, :3].T + m[:3, 3]
    return out


def rotate_vectors(matrix: npt.ArrayLike, vectors: npt.ArrayLike) -> FloatArray:
    """Apply only the rotation of a 4 x 4 transform to direction vectors (..., 3)."""
    m = np.asarray(matrix, dtype=np.float64)
    out: FloatArray = np.asarray(vectors, dtype=np.float64) @ m[:3, :3].T
    return out


def invert_rigid(matrix: npt.ArrayLike) -> FloatArray:
    """Inverse of a 4 x 4 rigid transform."""
    m = np.asarray(matrix, dtype=np.float64)
    inv = np.eye(4)
    inv[:3, :3] = m[:3, :3].T
    inv[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return inv


def look_at(
    position_m: npt.ArrayLike, target_m: npt.ArrayLike, up: npt.ArrayLike = (0.0, 1.0, 0.0)
) -> FloatArray:
    """``world_from_sensor`` of a sensor at ``position_m`` looking at ``target_m``.

    The sensor's +y is as close to ``up`` as the viewing direction allows.
    """
    pos = np.asarray(position_m, dtype=np.float64)
    z = np.asarray(target_m, dtype=np.float64) - pos
    norm = np.linalg.norm(z)
    if norm == 0.0:
        raise ValueError("look_at: position and target coincide")
    z = z / norm
    up_v = np.asarray(up, dtype=np.float64)
    x = np.cross(up_v, z)  # +x is the sensor's left: up x forward
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, pos
    return m


def is_rigid(matrix: npt.ArrayLike, tol: float = 1e-6) -> bool:
    """True if ``matrix`` is a 4 x 4 proper rigid transform (rotation + translation)."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        return False
    r = m[:3, :3]
    return bool(
        np.allclose(r.T @ r, np.eye(3), atol=tol)
        and abs(np.linalg.det(r) - 1.0) < tol
        and np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=tol)
    )


def _kinect_v1_rgb_from_depth() -> FloatArray:
    """Depth (IR) camera -> RGB camera of a Kinect v1, in the sensor convention (4 x 4).

    N. Burrus' stereo calibration (the intrinsics above) gives R and T in OpenCV's camera
    frame (+x right, +y down); OpenKinect's code applies them as P_rgb = R^T (P_ir - T), which
    puts the RGB camera 2.0 cm to the sensor's right of the IR camera, as on the device. The
    sensor convention flips x and y: F = diag(-1, -1, 1), so rgb_from_depth = F R^T F and
    translation -F R^T T.
    """
    r_cv = np.array(
        [
            [9.9984628826577793e-01, 1.2635359098409581e-03, -1.7487233004436643e-02],
            [-1.4779096108364480e-03, 9.9992385683542895e-01, -1.2251380107679535e-02],
            [1.7470421412464927e-02, 1.2275341476520762e-02, 9.9977202419716948e-01],
        ]
    )
    t_cv_m = np.array([1.9985242312092553e-02, -7.4423738761617583e-04, -1.0916736334336222e-02])
    flip = np.diag([-1.0, -1.0, 1.0])
    m = np.eye(4)
    m[:3, :3] = flip @ r_cv.T @ flip
    m[:3, 3] = -flip @ r_cv.T @ t_cv_m
    return m


def kinect_v1_rgb_from_depth() -> FloatArray:
    """A fresh copy of the Kinect v1's typical depth -> RGB extrinsics (4 x 4)."""
    return _kinect_v1_rgb_from_depth()
