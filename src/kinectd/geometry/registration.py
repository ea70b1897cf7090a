"""Depth-to-RGB registration: a depth image re-sampled on the RGB camera's pixel grid.

Every valid depth pixel is back-projected, moved into the RGB camera's frame by
``rgb_from_depth`` and projected with the RGB intrinsics; each RGB pixel keeps the nearest
surface that lands on it (a z-buffer, so a foreground edge hides the background behind it).
The result holds, per RGB pixel, the depth along the RGB camera's axis in millimetres
(0 = nothing landed there), which is what libfreenect's ``FREENECT_DEPTH_REGISTERED`` mode
and OpenCV's ``registerDepth`` produce; the tests check agreement with the latter.

A registered frame's sensor frame is the RGB camera's:
:meth:`~kinectd.fusion.types.SensorCalibration.registered` gives the calibration that goes
with it (depth intrinsics = RGB intrinsics, the RGB camera's pose).

Shapes: H x W depth pixels, Hr x Wr RGB pixels, N points.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from kinectd.geometry.camera import Intrinsics

FloatArray = npt.NDArray[np.float64]
DepthImage = npt.NDArray[np.uint16]

_NO_HIT = np.iinfo(np.uint16).max


class _Hits(NamedTuple):
    """The N depth points that landed on the RGB image."""

    out: DepthImage  # (Hr * Wr,) the z-buffer, mm, 0 = no hit
    pixel: npt.NDArray[np.intp]  # (N,) RGB pixel each landed on
    source: npt.NDArray[np.intp]  # (N,) its depth pixel
    z_mm: DepthImage  # (N,) its depth along the RGB axis


class DepthRegistration:
    """The depth -> RGB re-sampling of one sensor, with its per-pixel rays precomputed.

    Args:
        depth: intrinsics of the depth camera (the input's pixel grid).
        rgb: intrinsics of the RGB camera (the output's pixel grid).
        rgb_from_depth: 4 x 4 rigid transform, depth camera frame -> RGB camera frame.
    """

    def __init__(self, depth: Intrinsics, rgb: Intrinsics, rgb_from_depth: npt.ArrayLike) -> None:
        self.depth = depth
        self.rgb = rgb
        m = np.asarray(rgb_from_depth, dtype=np.float64)
        if m.shape != (4, 4):
            raise ValueError(f"rgb_from_depth: expected a 4 x 4 matrix, got shape {m.shape}")
        v, u = np.mgrid[0 : depth.height_px, 0 : depth.width_px]
        rays = depth.backproject(u, v, np.ones(u.shape))  # (H, W, 3), z = 1
        # A point at depth z is z * ray; in the RGB frame it is z * (R ray) + t.
        rotated = rays.reshape(-1, 3) @ m[:3, :3].T
        # One contiguous float32 array per axis: row gathers of (N, 3) cost twice as much.
        self._ray_x, self._ray_y, self._ray_z = (
            np.ascontiguousarray(rotated[:, k], dtype=np.float32) for k in range(3)
        )
        self._t_m = [np.float32(c) for c in m[:3, 3]]

    def apply(self, depth_mm: DepthImage) -> DepthImage:
        """Register a depth image (H, W) uint16 mm -> (Hr, Wr) uint16 mm on the RGB grid."""
        out = self._zbuffer(depth_mm).out
        return out.reshape(self.rgb.height_px, self.rgb.width_px)

    def apply_with_labels(
        self, depth_mm: DepthImage, labels: npt.NDArray[np.uint8]
    ) -> tuple[DepthImage, npt.NDArray[np.uint8]]:
        """Register depth (H, W) and a per-pixel label image (H, W) (e.g. the player index)
        together: each RGB pixel takes the label of the depth pixel that won its z-buffer."""
        if labels.shape != depth_mm.shape:
            raise ValueError(f"labels: expected shape {depth_mm.shape}, got {labels.shape}")
        hits = self._zbuffer(depth_mm)
        won = hits.out[hits.pixel] == hits.z_mm
        out_labels = np.zeros(hits.out.shape, dtype=np.uint8)
        out_labels[hits.pixel[won]] = labels.reshape(-1)[hits.source[won]]
        shape = (self.rgb.height_px, self.rgb.width_px)
        return hits.out.reshape(shape), out_labels.reshape(shape)

    def _zbuffer(self, depth_mm: DepthImage) -> _Hits:
        shape = (self.depth.height_px, self.depth.width_px)
        if depth_mm.shape != shape:
            raise ValueError(f"depth image: expected shape {shape}, got {depth_mm.shape}")
        flat = depth_mm.reshape(-1)
        source = np.flatnonzero(flat)
        z_m = flat[source].astype(np.float32) * np.float32(0.001)
        tx, ty, tz = self._t_m
        qz = self._ray_z[source] * z_m + tz  # the point in the RGB frame
        ahead = qz > 0
        source, z_m, qz = source[ahead], z_m[ahead], qz[ahead]
        inv_z = np.float32(1.0) / qz
        rgb = self.rgb
        qx = self._ray_x[source] * z_m + tx
        qy = self._ray_y[source] * z_m + ty
        u = np.rint(np.float32(rgb.cx_px) - np.float32(rgb.fx_px) * qx * inv_z)
        v = np.rint(np.float32(rgb.cy_px) - np.float32(rgb.fy_px) * qy * inv_z)
        z_mm = np.rint(qz * np.float32(1000.0))
        inside = (u >= 0) & (u < rgb.width_px) & (v >= 0) & (v < rgb.height_px) & (z_mm < _NO_HIT)
        index = v[inside].astype(np.intp) * rgb.width_px + u[inside].astype(np.intp)
        landed_mm = z_mm[inside].astype(np.uint16)
        out = np.full(rgb.height_px * rgb.width_px, _NO_HIT, dtype=np.uint16)
        np.minimum.at(out, index, landed_mm)
        out[out == _NO_HIT] = 0
        return _Hits(out, index, source[inside], landed_mm)


def register_depth_to_rgb(
    depth_mm: DepthImage,
    depth: Intrinsics,
    rgb: Intrinsics,
    rgb_from_depth: npt.ArrayLike,
) -> DepthImage:
    """One-off :meth:`DepthRegistration.apply` (build a DepthRegistration for a stream)."""
    return DepthRegistration(depth, rgb, rgb_from_depth).apply(depth_mm)
