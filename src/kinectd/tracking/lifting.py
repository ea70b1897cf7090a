"""Lifting 2D joints in the RGB image to 3D with the depth registered to RGB (pure).

Per joint, the depth of the body surface under its pixel comes from a small window of the
registered depth image (:data:`WINDOW_RADIUS_PX`; 7 x 7 pixels):

1. pixels without a reading (0), outside the optional body mask, or on a depth edge are
   dropped. An edge pixel differs from one of its 4 neighbours (with a reading) by more
   than the separation below: both sides of a silhouette, and the "flying" pixels a Kinect
   leaves between a body and the background, which no surface owns;
2. the remaining depths are sorted and split where two consecutive ones are further apart
   than the separation; the nearest group of at least :data:`MIN_SURFACE_PIXELS` pixels is
   the body (a background seen past the silhouette is farther, a lone noisy pixel in front
   is too small a group);
3. its median is the surface depth.

The separation is :data:`SEPARATION_MIN_MM`, or :data:`SEPARATION_STEPS` depth-quantisation
steps where those are coarser (a Kinect v1 quantises 1/z: steps of 2.85e-3 z^2 m, 11 mm at
2 m, 46 mm at 4 m), so one surface's noisy readings never split and a body 5 cm in front
of a wall at 2 m still does.

The surface point is then pushed along its viewing ray by the joint's half-thickness
(:data:`HALF_THICKNESS_M`) so the joint sits inside the body, as a Kinect's joints do, and
moved from the RGB camera's frame into the depth camera's (kinectd's sensor frame; see
kinectd.geometry.camera for the axes).

Registered depth holds, per RGB pixel, the depth along the RGB camera's axis in mm (what
kinectd.geometry.registration and libfreenect's registered mode produce).

Shapes: J joints, H x W RGB pixels, n = 2 * radius + 1 window pixels a side.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinectd.geometry.camera import Intrinsics, invert_rigid, transform_points
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]
DepthImage = npt.NDArray[np.uint16]
BoolArray = npt.NDArray[np.bool_]

WINDOW_RADIUS_PX = 3
"""The window is (2 r + 1)^2 pixels: 7 x 7, ~2.5 cm a side at 2 m on a 640 x 480 image."""
MIN_SURFACE_PIXELS = 3
SEPARATION_MIN_MM = 25.0
SEPARATION_STEPS = 2.0
OCCLUSION_MARGIN_M = 0.10
"""A joint measured this much nearer than the pose model puts it is hidden (see lift_joints)."""
MIN_ANCHORS = 3
DEPTH_STEP_PER_M = 2.85e-3
"""Kinect v1 depth quantisation: a step of this * z^2 (z and step in metres)."""

HALF_THICKNESS_M: Mapping[str, float] = {
    "HipCenter": 0.10,
    "Spine": 0.10,
    "ShoulderCenter": 0.08,
    "Head": 0.08,
    **{
        joint + side: radius_m
        for side in ("Left", "Right")
        for joint, radius_m in (
            ("Shoulder", 0.05),
            ("Elbow", 0.04),
            ("Wrist", 0.03),
            ("Hand", 0.03),
            ("Hip", 0.07),
            ("Knee", 0.05),
            ("Ankle", 0.04),
            ("Foot", 0.03),
        )
    },
}
"""How far under the visible surface each Kinect v1 joint sits, metres (an average adult:
half the trunk's depth, the head's, a limb's radius at the joint)."""


def half_thickness_m(table: Mapping[str, float] = HALF_THICKNESS_M) -> FloatArray:
    """(J,) half-thicknesses in ``KINECT_V1`` joint order."""
    missing = [j for j in KINECT_V1.joints if j not in table]
    if missing:
        raise ValueError(f"half-thickness table: no entries for Kinect joints {missing}")
    return np.array([table[j] for j in KINECT_V1.joints], dtype=np.float64)


def separation_mm(depth_mm: npt.ArrayLike) -> FloatArray:
    """(...,) the depth difference that separates two surfaces at depths (...,) mm."""
    z_m = np.asarray(depth_mm, dtype=np.float64) * 1e-3
    out: FloatArray = np.maximum(
        SEPARATION_MIN_MM, SEPARATION_STEPS * DEPTH_STEP_PER_M * z_m**2 * 1e3
    )
    return out


def windows(
    image: npt.NDArray[np.generic], uv_px: FloatArray, radius_px: int, pad: int = 0
) -> npt.NDArray[np.generic]:
    """(J, n + 2 pad, n + 2 pad) pixels around the rounded pixels (J, 2) (u, v) of an (H, W)
    image; pixels off the image read 0. ``uv_px`` must be finite."""
    half = radius_px + pad
    padded = np.pad(image, half)
    offsets = np.arange(2 * half + 1)
    col = np.rint(uv_px[:, 0]).astype(np.intp)
    row = np.rint(uv_px[:, 1]).astype(np.intp)
    # Padded index of original pixel p is p + half: the window starts at p - half + half.
    rows = np.clip(row, -half, image.shape[0] - 1 + half)[:, None] + offsets
    cols = np.clip(col, -half, image.shape[1] - 1 + half)[:, None] + offsets
    out: npt.NDArray[np.generic] = padded[rows[:, :, None], cols[:, None, :]]
    return out


def surface_pixels(
    depth_mm: DepthImage,
    uv_px: FloatArray,
    radius_px: int = WINDOW_RADIUS_PX,
    mask: BoolArray | None = None,
) -> tuple[FloatArray, BoolArray]:
    """Window depths (J, n, n) mm and which of them may belong to a surface (J, n, n):
    a reading, inside ``mask`` (H, W) if given, not on a depth edge."""
    patch = windows(depth_mm, uv_px, radius_px, pad=1).astype(np.float64)
    centre = patch[:, 1:-1, 1:-1]
    neighbours = (patch[:, :-2, 1:-1], patch[:, 2:, 1:-1], patch[:, 1:-1, :-2], patch[:, 1:-1, 2:])
    jump = np.zeros(centre.shape)
    for n in neighbours:
        jump = np.maximum(jump, np.where(n > 0, np.abs(centre - n), 0.0))
    ok = (centre > 0) & (jump <= separation_mm(centre))
    if mask is not None:
        ok &= windows(mask, uv_px, radius_px).astype(bool)
    return centre, ok


def nearest_surface_mm(depths_mm: npt.ArrayLike, min_pixels: int = MIN_SURFACE_PIXELS) -> float:
    """The median of the nearest group of at least ``min_pixels`` depths (N,) mm, groups
    split where consecutive sorted depths differ by more than :func:`separation_mm`; NaN
    when no group is big enough."""
    z = np.sort(np.asarray(depths_mm, dtype=np.float64).ravel())
    if z.size < min_pixels:
        return float("nan")
    splits = np.flatnonzero(np.diff(z) > separation_mm(z[:-1])) + 1
    for group in np.split(z, splits):
        if group.size >= min_pixels:
            return float(np.median(group))
    return float("nan")


def surface_depth_mm(
    depth_mm: DepthImage,
    uv_px: npt.ArrayLike,
    radius_px: int = WINDOW_RADIUS_PX,
    mask: BoolArray | None = None,
) -> FloatArray:
    """(J,) surface depth (mm, along the RGB axis) under pixels (J, 2) of registered depth
    (H, W) uint16; NaN for a NaN pixel, one off the image or a window without a surface."""
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    height, width = depth_mm.shape
    with np.errstate(invalid="ignore"):
        on_image = (
            np.isfinite(uv).all(axis=1)
            & (uv[:, 0] > -0.5)
            & (uv[:, 0] < width - 0.5)
            & (uv[:, 1] > -0.5)
            & (uv[:, 1] < height - 0.5)
        )
    out = np.full(uv.shape[0], np.nan)
    if not on_image.any():
        return out
    centre, ok = surface_pixels(depth_mm, uv[on_image], radius_px, mask)
    out[on_image] = [nearest_surface_mm(c[k]) for c, k in zip(centre, ok, strict=True)]
    return out


@dataclass(frozen=True)
class Lifted:
    """Lifted joints: ``joints_m`` (J, 3) in the depth camera's frame (NaN where no depth),
    ``from_model`` (J,) True where the depth is the model's (hidden or without depth)."""

    joints_m: FloatArray
    from_model: BoolArray


def model_depths_m(
    measured_z_m: FloatArray, model_z_m: FloatArray, anchors: BoolArray
) -> FloatArray:
    """(J,) the model's relative joint depths (J,) placed at the measured ones (J,): shifted
    by the median offset over the anchor joints (J,) bool with both; NaN with fewer than
    :data:`MIN_ANCHORS` of them."""
    ok = anchors & np.isfinite(measured_z_m) & np.isfinite(model_z_m)
    if np.count_nonzero(ok) < MIN_ANCHORS:
        return np.full(model_z_m.shape, np.nan)
    out: FloatArray = model_z_m + np.median(measured_z_m[ok] - model_z_m[ok])
    return out


def lift_joints(
    uv_px: npt.ArrayLike,
    depth_mm: DepthImage,
    rgb: Intrinsics,
    rgb_from_depth: npt.ArrayLike,
    half_thickness: npt.ArrayLike,
    *,
    mask: BoolArray | None = None,
    radius_px: int = WINDOW_RADIUS_PX,
    model_z_m: npt.ArrayLike | None = None,
    anchors: npt.ArrayLike | None = None,
) -> Lifted:
    """3D joints (J, 3) in the depth camera's frame from their RGB pixels (J, 2).

    Args:
        uv_px: (J, 2) joint pixels (u, v) in the RGB image; NaN where unknown.
        depth_mm: (H, W) uint16 depth registered to the RGB image, mm, 0 = no reading.
        rgb: the RGB camera's intrinsics (H x W).
        rgb_from_depth: 4 x 4 transform, depth camera frame -> RGB camera frame.
        half_thickness: (J,) metres added along each viewing ray past the surface.
        mask: optional (H, W) bool body mask on the RGB grid (e.g. the player index).
        radius_px: the window's half size.
        model_z_m: optional (J,) the pose model's relative joint depths (metres, any
            origin). A joint whose measured depth is more than :data:`OCCLUSION_MARGIN_M`
            nearer than the model puts it (see :func:`model_depths_m`) is hidden behind
            another body part: it takes the model's depth, as does a joint without depth.
        anchors: (J,) bool, the joints trusted to place the model's depths (the tracked
            ones); required with ``model_z_m``.

    Returns:
        The joints (J, 3) and which of them took the model's depth.
    """
    if depth_mm.shape != (rgb.height_px, rgb.width_px):
        raise ValueError(
            f"depth_mm: expected the RGB grid's shape {(rgb.height_px, rgb.width_px)}, "
            f"got {depth_mm.shape}"
        )
    if mask is not None and mask.shape != depth_mm.shape:
        raise ValueError(f"mask: expected shape {depth_mm.shape}, got {mask.shape}")
    uv = np.asarray(uv_px, dtype=np.float64)
    thickness = np.asarray(half_thickness, dtype=np.float64)
    if thickness.shape != uv.shape[:1]:
        raise ValueError(f"half_thickness: expected shape {uv.shape[:1]}, got {thickness.shape}")
    z_m = surface_depth_mm(depth_mm, uv, radius_px, mask) * 1e-3
    surface = rgb.backproject(uv[:, 0], uv[:, 1], z_m)  # (J, 3), RGB camera frame
    ray = surface / np.linalg.norm(surface, axis=1, keepdims=True)
    inside = surface + thickness[:, None] * ray
    from_model = np.zeros(uv.shape[0], dtype=bool)
    if model_z_m is not None:
        if anchors is None:
            raise ValueError("anchors: required with model_z_m")
        model = np.asarray(model_z_m, dtype=np.float64)
        trusted = np.asarray(anchors, dtype=bool)
        if model.shape != uv.shape[:1] or trusted.shape != uv.shape[:1]:
            raise ValueError(
                f"model_z_m, anchors: expected shape {uv.shape[:1]}, got {model.shape} "
                f"and {trusted.shape}"
            )
        expected = model_depths_m(inside[:, 2], model, trusted)
        with np.errstate(invalid="ignore"):
            hidden = inside[:, 2] < expected - OCCLUSION_MARGIN_M
        from_model = np.isfinite(expected) & np.isfinite(uv).all(axis=1)
        from_model &= hidden | ~np.isfinite(inside[:, 2])
        inside[from_model] = rgb.backproject(
            uv[from_model, 0], uv[from_model, 1], expected[from_model]
        )
    return Lifted(transform_points(invert_rigid(rgb_from_depth), inside), from_model)
