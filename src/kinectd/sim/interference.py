"""Depth dropout where another Kinect's projector pattern lands on the surface a sensor sees.

A Kinect v1 measures depth by triangulating its own projected IR dot pattern; where a second
Kinect's pattern overlaps it on a surface, the matcher finds foreign dots and the reading is
lost, in blotches rather than single pixels (Maimone & Fuchs 2011, Butler et al. 2012). A
surface point is lit by another sensor when that sensor sees the same point: it projects
inside the other's image, in its range, and the other's (noise-free) depth image shows a
surface at the point's depth there (not something in front of it).

The test runs on a coarse grid of patches (one sample per ``patch_px`` square) and a lit
patch loses all its readings with ``drop_prob``. Pure numpy; randomness from the generator.

Shapes: H x W pixels, N patches.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import invert_rigid, transform_points
from kinectd.validation import check_range

DepthImage = npt.NDArray[np.uint16]


@dataclass(frozen=True)
class Interference:
    """Knobs of the cross-talk model (set to taste: no multi-Kinect raw depth was available).

    Attributes:
        drop_prob: chance that a patch lit by another projector loses its readings.
        patch_px: side of a patch in pixels (the size of the blotches).
        surface_gap_m: the other sensor's depth must lie within this of the point's depth
            for the point to count as lit by it.
    """

    drop_prob: float = 0.2
    patch_px: int = 6
    surface_gap_m: float = 0.05

    def __post_init__(self) -> None:
        check_range("drop_prob", self.drop_prob, low=0.0, high=1.0)
        check_range("patch_px", self.patch_px, low=1, high=64)
        check_range("surface_gap_m", self.surface_gap_m, low=0.0, low_open=True)


NO_INTERFERENCE = Interference(drop_prob=0.0)


def _patch_points(
    depth_mm: DepthImage, calibration: SensorCalibration, patch_px: int
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.float64]]:
    """Patch centre pixels (rows, cols, each (N,)) with a reading, and their world points (N, 3)."""
    h, w = depth_mm.shape
    rows = np.arange(patch_px // 2, h, patch_px)
    cols = np.arange(patch_px // 2, w, patch_px)
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    z_m = depth_mm[rr, cc].astype(np.float64) / 1000.0
    keep = z_m > 0.0
    rr, cc, z_m = rr[keep], cc[keep], z_m[keep]
    sensor = calibration.depth.backproject(cc.astype(np.float64), rr.astype(np.float64), z_m)
    return rr, cc, transform_points(calibration.world_from_sensor, sensor)


def lit_by(
    points_world_m: npt.NDArray[np.float64],
    depth_mm: DepthImage,
    calibration: SensorCalibration,
    surface_gap_m: float,
) -> npt.NDArray[np.bool_]:
    """(N,) which world points (N, 3) the sensor with this noise-free depth image sees."""
    local = transform_points(invert_rigid(calibration.world_from_sensor), points_world_m)
    uv, z_m = calibration.depth.project(local)
    h, w = depth_mm.shape
    with np.errstate(invalid="ignore"):
        inside = (z_m > 0.0) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1)
        inside &= (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    lit = np.zeros(points_world_m.shape[0], dtype=np.bool_)
    if not inside.any():
        return lit
    u = np.rint(uv[inside, 0]).astype(np.intp)
    v = np.rint(uv[inside, 1]).astype(np.intp)
    seen_m = depth_mm[v, u].astype(np.float64) / 1000.0
    lit[inside] = (seen_m > 0.0) & (np.abs(seen_m - z_m[inside]) <= surface_gap_m)
    return lit


def interference_mask(
    depth_mm: DepthImage,
    calibration: SensorCalibration,
    others: Sequence[tuple[DepthImage, SensorCalibration]],
    rng: np.random.Generator,
    params: Interference = Interference(),
) -> npt.NDArray[np.bool_]:
    """(H, W) bool: the pixels of ``depth_mm`` whose readings another projector destroys.

    ``depth_mm`` and the others' images are noise-free renders (what each projector lights);
    the caller zeroes the masked pixels of the sensor's noisy image. Draws one uniform per
    patch with a reading whatever the outcome, so the random stream does not depend on which
    patches are lit.
    """
    mask = np.zeros(depth_mm.shape, dtype=np.bool_)
    if params.drop_prob == 0.0 or not others:
        return mask
    p = params.patch_px
    rr, cc, points = _patch_points(depth_mm, calibration, p)
    draws = rng.random(rr.shape[0])
    lit = np.zeros(rr.shape[0], dtype=np.bool_)
    for other_depth, other_cal in others:
        lit |= lit_by(points, other_depth, other_cal, params.surface_gap_m)
    for r, c in zip(
        rr[lit & (draws < params.drop_prob)].tolist(),
        cc[lit & (draws < params.drop_prob)].tolist(),
        strict=True,
    ):
        mask[r - p // 2 : r - p // 2 + p, c - p // 2 : c - p // 2 + p] = True
    return mask
