"""Depth, body-part label and RGB images of the capsule body, by exact ray casting.

Every pixel's ray is intersected exactly with every capsule whose projected bounding box
contains the pixel, with the floor (y = 0) and optionally a cylindrical room wall; the nearest
hit wins. Depth is Kinect-style: z along the optical axis, millimetres, 0 = no reading.
Rendering is deterministic; :func:`add_depth_noise` adds the sensor's noise as a separate step.

Shapes: K capsules, H x W pixels.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from skimage import data as skimage_data  # lazy module: the photo loads on first use

from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import Intrinsics, invert_rigid, transform_points
from kinectd.sim.body import BodyPart, Capsules
from kinectd.sim.motion import heading_of

FloatArray = npt.NDArray[np.float64]
DepthImage = npt.NDArray[np.uint16]
LabelImage = npt.NDArray[np.int16]
RgbImage = npt.NDArray[np.uint8]

LABEL_BACKGROUND = -1  # label of pixels that show no body part (floor, wall or nothing)
KINECT_V1_MIN_DEPTH_M = 0.8
KINECT_V1_MAX_DEPTH_M = 4.0

# The face crop of skimage.data.astronaut() (rows, cols, half-open). OpenCV's frontal Haar
# cascade finds the face at x 177, y 66, 95 x 95 px in the full photo, i.e. centred in this
# 152 x 152 crop and spanning FACE_BOX_FRACTION of its width (checked once, offline; cv2 is
# not imported here).
FACE_PHOTO_ROWS = (37, 189)
FACE_PHOTO_COLS = (148, 300)
FACE_BOX_FRACTION = 95.0 / 152.0

_SKIN = (224.0, 172.0, 140.0)
_SHIRT = (40.0, 90.0, 160.0)
_TROUSERS = (55.0, 55.0, 70.0)
_SHOES = (30.0, 30.0, 30.0)
_HAIR = (50.0, 34.0, 22.0)
_PART_COLOURS = {
    BodyPart.TORSO: _SHIRT,
    BodyPart.SHOULDERS: _SHIRT,
    BodyPart.UPPER_ARM_LEFT: _SHIRT,
    BodyPart.UPPER_ARM_RIGHT: _SHIRT,
    BodyPart.PELVIS: _TROUSERS,
    BodyPart.THIGH_LEFT: _TROUSERS,
    BodyPart.THIGH_RIGHT: _TROUSERS,
    BodyPart.SHIN_LEFT: _TROUSERS,
    BodyPart.SHIN_RIGHT: _TROUSERS,
    BodyPart.FOOT_LEFT: _SHOES,
    BodyPart.FOOT_RIGHT: _SHOES,
}
_BACKGROUND_RGB = (205.0, 208.0, 212.0)
_FLOOR_RGB = (150.0, 140.0, 128.0)
_WALL_RGB = (182.0, 186.0, 190.0)

_SURFACE_NONE, _SURFACE_FLOOR, _SURFACE_WALL, _SURFACE_BODY = 0, 1, 2, 3


@dataclass(frozen=True)
class Environment:
    """What surrounds the actor besides the body.

    Attributes:
        floor: render the floor plane y = 0.
        wall_radius_m: radius of a vertical cylindrical wall around the world origin (the
            "back wall" of every sensor of a ring rig), or None for an open room.
    """

    floor: bool = True
    wall_radius_m: float | None = None

    def __post_init__(self) -> None:
        if self.wall_radius_m is not None and not (
            np.isfinite(self.wall_radius_m) and self.wall_radius_m > 0.0
        ):
            raise ValueError(
                f"wall_radius_m: expected None or a number > 0, got {self.wall_radius_m!r}"
            )


@dataclass(frozen=True)
class DepthNoise:
    """Kinect v1 depth noise (defaults after Khoshelham & Elberink 2012).

    Attributes:
        sigma_inverse_depth_per_m: Gaussian noise on 1/z (1/m); since dz = z^2 d(1/z) the depth
            error is sigma_z = this * z^2: 1.4 mm at 1 m, 12.8 mm at 3 m.
        disparity_step_per_m: 1/z is quantised in steps of this (the disparity's 1/8 px):
            depth steps of 2.9 mm at 1 m, 26 mm at 3 m.
        edge_jump_mm: a depth discontinuity larger than this is a silhouette edge.
        edge_drop_prob: chance that the far-side pixel next to an edge loses its reading.
        edge_second_drop_prob: chance that the far-side pixel after that one does too.
        near_edge_drop_prob: chance that the near-side (foreground) edge pixel does; this
            includes readings next to a pixel without one (e.g. the body against a
            background beyond range).
    """

    sigma_inverse_depth_per_m: float = 1.425e-3
    disparity_step_per_m: float = 2.85e-3
    edge_jump_mm: float = 50.0
    edge_drop_prob: float = 0.7
    edge_second_drop_prob: float = 0.3
    near_edge_drop_prob: float = 0.1

    def __post_init__(self) -> None:
        for key in ("sigma_inverse_depth_per_m", "disparity_step_per_m", "edge_jump_mm"):
            if not getattr(self, key) >= 0.0:
                raise ValueError(f"{key}: expected a number >= 0, got {getattr(self, key)!r}")
        for key in ("edge_drop_prob", "edge_second_drop_prob", "near_edge_drop_prob"):
            if not 0.0 <= getattr(self, key) <= 1.0:
                raise ValueError(
                    f"{key}: expected a probability in [0, 1], got {getattr(self, key)!r}"
                )


@dataclass(frozen=True)
class RayHits:
    """Nearest surface per pixel of one camera.

    Attributes:
        z_m: (H, W) depth along the optical axis, inf where the ray hits nothing.
        label: (H, W) int16 BodyPart of the hit, LABEL_BACKGROUND for anything else.
        surface: (H, W) int8 kind of surface hit (none, floor, wall, body).
        shade: (H, W) float32 cosine between the body's normal and the ray (0 off the body).
    """

    z_m: FloatArray
    label: LabelImage
    surface: npt.NDArray[np.int8]
    shade: npt.NDArray[np.float32]


def _ray_components(intrinsics: Intrinsics) -> tuple[FloatArray, FloatArray]:
    """Per-column x and per-row y of the ray directions (x, y, 1) through pixel centres."""
    u = np.arange(intrinsics.width_px, dtype=np.float64)
    v = np.arange(intrinsics.height_px, dtype=np.float64)
    return (intrinsics.cx_px - u) / intrinsics.fx_px, (intrinsics.cy_px - v) / intrinsics.fy_px


def _environment_depth(
    env: Environment, world_from_camera: FloatArray, dx: FloatArray, dy: FloatArray
) -> tuple[FloatArray, npt.NDArray[np.int8]]:
    """(H, W) depth of the floor / wall and which of them is hit (inf / none elsewhere)."""
    r, o = world_from_camera[:3, :3], world_from_camera[:3, 3]
    shape = (dy.size, dx.size)
    z = np.full(shape, np.inf)
    surface = np.zeros(shape, dtype=np.int8)
    rows, cols = dy[:, None], dx[None, :]
    if env.floor:
        # Ray t * d (camera) reaches world height o_y + t * (R d)_y; t equals z since d_z = 1.
        dir_y = r[1, 0] * cols + r[1, 1] * rows + r[1, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[1] / dir_y
        hit = np.isfinite(t) & (t > 0.0)
        z[hit] = t[hit]
        surface[hit] = _SURFACE_FLOOR
    if env.wall_radius_m is not None:
        dir_x = r[0, 0] * cols + r[0, 1] * rows + r[0, 2]
        dir_z = r[2, 0] * cols + r[2, 1] * rows + r[2, 2]
        qa = dir_x**2 + dir_z**2
        qb = 2.0 * (o[0] * dir_x + o[2] * dir_z)
        qc = o[0] ** 2 + o[2] ** 2 - env.wall_radius_m**2
        disc = qb**2 - 4.0 * qa * qc
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.sqrt(np.maximum(disc, 0.0))
            t1 = (-qb - root) / (2.0 * qa)
            t2 = (-qb + root) / (2.0 * qa)
        t = np.where(t1 > 0.0, t1, np.where(t2 > 0.0, t2, np.inf))
        t = np.where((disc >= 0.0) & (qa > 1e-12), t, np.inf)
        hit = t < z
        z[hit] = t[hit]
        surface[hit] = _SURFACE_WALL
    return z, surface


def _capsule_box(
    a: FloatArray, b: FloatArray, radius_m: float, intrinsics: Intrinsics
) -> tuple[int, int, int, int] | None:
    """Pixel box (u0, v0, u1, v1), half-open, containing the capsule's image; None if empty.

    A sphere of radius r at p projects within fx r (1 + |p_x / p_z|) / (p_z - r) pixels of
    p's image (per axis); along the axis both factors are largest at an endpoint.
    """
    w, h = intrinsics.width_px, intrinsics.height_px
    z_min = min(a[2], b[2]) - radius_m
    if max(a[2], b[2]) + radius_m <= 0.0:
        return None
    if z_min < 0.05:
        return 0, 0, w, h
    ends = np.stack([a, b])
    u = intrinsics.cx_px - intrinsics.fx_px * ends[:, 0] / ends[:, 2]
    v = intrinsics.cy_px - intrinsics.fy_px * ends[:, 1] / ends[:, 2]
    du = intrinsics.fx_px * radius_m * (1.0 + np.max(np.abs(ends[:, 0] / ends[:, 2]))) / z_min
    dv = intrinsics.fy_px * radius_m * (1.0 + np.max(np.abs(ends[:, 1] / ends[:, 2]))) / z_min
    u0 = max(0, int(np.floor(u.min() - du)) - 1)
    v0 = max(0, int(np.floor(v.min() - dv)) - 1)
    u1 = min(w, int(np.ceil(u.max() + du)) + 2)
    v1 = min(h, int(np.ceil(v.max() + dv)) + 2)
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, v0, u1, v1


def _sphere_t(
    c: FloatArray, r2: float, cols: FloatArray, rows: FloatArray, rdrd: FloatArray
) -> FloatArray:
    """Entry distance t (= z) of rays t * (x, y, 1) into a sphere, inf on a miss."""
    cd = c[0] * cols + c[1] * rows + c[2]
    disc = cd**2 - rdrd * (float(c @ c) - r2)
    with np.errstate(invalid="ignore"):
        t = (cd - np.sqrt(disc)) / rdrd
    out: FloatArray = np.where((disc >= 0.0) & (t > 0.0), t, np.inf)
    return out


def _capsule_t(
    a: FloatArray, b: FloatArray, radius_m: float, cols: FloatArray, rows: FloatArray
) -> FloatArray:
    """Nearest entry t (= z) of rays t * (x, y, 1) into a capsule: min of body and two caps."""
    rdrd = cols**2 + rows**2 + 1.0
    r2 = radius_m**2
    t = np.minimum(_sphere_t(a, r2, cols, rows, rdrd), _sphere_t(b, r2, cols, rows, rdrd))
    ba = b - a
    baba = float(ba @ ba)
    if baba < 1e-12:
        return t
    # Ray origin is the camera (0): oa = -a. Quadratic of the infinite cylinder, scaled by baba.
    bard = ba[0] * cols + ba[1] * rows + ba[2]
    rdoa = -(a[0] * cols + a[1] * rows + a[2])
    baoa = -float(ba @ a)
    qa = baba * rdrd - bard**2
    qb = baba * rdoa - baoa * bard
    qc = baba * float(a @ a) - baoa**2 - r2 * baba
    h = qb**2 - qa * qc
    with np.errstate(invalid="ignore", divide="ignore"):
        t_body = (-qb - np.sqrt(h)) / qa
    y = baoa + t_body * bard  # position along the axis, times |ba|
    body = (h >= 0.0) & (qa > 1e-12 * baba) & (t_body > 0.0) & (y > 0.0) & (y < baba)
    out: FloatArray = np.where(body, np.minimum(t_body, t), t)
    return out


def _capsule_shade(
    a: FloatArray,
    b: FloatArray,
    radius_m: float,
    t: FloatArray,
    *,
    cols: FloatArray,
    rows: FloatArray,
) -> FloatArray:
    """Cosine between the outward normal and the reversed ray at hits t (N,) along (N,) rays."""
    p = np.stack([t * cols, t * rows, t], axis=-1)
    ba = b - a
    baba = float(ba @ ba)
    s = np.clip((p - a) @ ba / baba, 0.0, 1.0) if baba > 1e-12 else np.zeros(t.shape)
    normal = (p - (a + s[:, None] * ba)) / radius_m
    view = -p / np.linalg.norm(p, axis=-1, keepdims=True)
    out: FloatArray = np.clip(np.sum(normal * view, axis=-1), 0.0, 1.0)
    return out


def raycast(
    capsules_camera: Capsules,
    intrinsics: Intrinsics,
    world_from_camera: npt.ArrayLike,
    environment: Environment = Environment(),
    *,
    shading: bool = False,
) -> RayHits:
    """Nearest hit per pixel of capsules given in the camera frame, and of the environment."""
    pose = np.asarray(world_from_camera, dtype=np.float64)
    dx, dy = _ray_components(intrinsics)
    z, surface = _environment_depth(environment, pose, dx, dy)
    label = np.full(z.shape, LABEL_BACKGROUND, dtype=np.int16)
    shade = np.zeros(z.shape, dtype=np.float32)
    for k in range(capsules_camera.count):
        a, b = capsules_camera.a[k], capsules_camera.b[k]
        r = float(capsules_camera.radius_m[k])
        box = _capsule_box(a, b, r, intrinsics)
        if box is None:
            continue
        u0, v0, u1, v1 = box
        cols, rows = dx[None, u0:u1], dy[v0:v1, None]
        t = _capsule_t(a, b, r, cols, rows)
        z_box = z[v0:v1, u0:u1]
        nearer = t < z_box
        if not nearer.any():
            continue
        z_box[nearer] = t[nearer]
        label[v0:v1, u0:u1][nearer] = k
        surface[v0:v1, u0:u1][nearer] = _SURFACE_BODY
        if shading:
            shape = nearer.shape
            shade[v0:v1, u0:u1][nearer] = _capsule_shade(
                a,
                b,
                r,
                t[nearer],
                cols=np.broadcast_to(cols, shape)[nearer],
                rows=np.broadcast_to(rows, shape)[nearer],
            )
    return RayHits(z, label, surface, shade)


def render_depth_labels(
    capsules_world: Capsules,
    calibration: SensorCalibration,
    environment: Environment = Environment(),
    min_depth_m: float = KINECT_V1_MIN_DEPTH_M,
    max_depth_m: float = KINECT_V1_MAX_DEPTH_M,
) -> tuple[DepthImage, LabelImage]:
    """Noise-free depth (H, W) uint16 mm and body-part labels (H, W) int16 of one sensor.

    Depth outside [min_depth_m, max_depth_m] reads 0, as a Kinect's does; the label image
    still names the part each ray hits, in range or not (-1 = no body part).
    """
    sensor_from_world = invert_rigid(calibration.world_from_sensor)
    hits = raycast(
        capsules_world.transformed(sensor_from_world),
        calibration.depth,
        calibration.world_from_sensor,
        environment,
    )
    in_range = (hits.z_m >= min_depth_m) & (hits.z_m <= max_depth_m)
    depth = np.where(in_range, np.rint(hits.z_m * 1000.0), 0.0).astype(np.uint16)
    return depth, hits.label


def render_depth(
    capsules_world: Capsules,
    calibration: SensorCalibration,
    environment: Environment = Environment(),
    min_depth_m: float = KINECT_V1_MIN_DEPTH_M,
    max_depth_m: float = KINECT_V1_MAX_DEPTH_M,
) -> DepthImage:
    """Noise-free depth (H, W) uint16 mm of one sensor; see :func:`render_depth_labels`."""
    return render_depth_labels(capsules_world, calibration, environment, min_depth_m, max_depth_m)[
        0
    ]


def _shifted(mask: npt.NDArray[np.bool_], axis: int, step: int) -> npt.NDArray[np.bool_]:
    """``mask`` moved by ``step`` pixels along ``axis``, False shifted in."""
    out = np.zeros_like(mask)
    src = [slice(None)] * 2
    dst = [slice(None)] * 2
    src[axis] = slice(None, -step) if step > 0 else slice(-step, None)
    dst[axis] = slice(step, None) if step > 0 else slice(None, step)
    out[tuple(dst)] = mask[tuple(src)]
    return out


def _edge_masks(
    depth_mm: npt.NDArray[np.uint16], jump_mm: float
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Silhouette edges: far-side pixels next to a jump between two readings, the far-side
    ring after them, and near-side pixels next to a jump or next to a pixel without reading."""
    d = depth_mm.astype(np.int32)
    valid = d > 0
    far = np.zeros(d.shape, dtype=bool)
    near = np.zeros(d.shape, dtype=bool)
    for axis in (0, 1):
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        step = d[tuple(hi)] - d[tuple(lo)]
        both = valid[tuple(lo)] & valid[tuple(hi)]
        up = both & (step > jump_mm)  # the next pixel along the axis is the far one
        down = both & (step < -jump_mm)
        far[tuple(hi)] |= up
        far[tuple(lo)] |= down
        near[tuple(lo)] |= up | (valid[tuple(lo)] & ~valid[tuple(hi)])
        near[tuple(hi)] |= down | (valid[tuple(hi)] & ~valid[tuple(lo)])
    ring = np.zeros(d.shape, dtype=bool)
    for axis in (0, 1):
        ring |= _shifted(far, axis, 1) | _shifted(far, axis, -1)
    ring &= valid & ~far & ~near
    return far, ring, near


def add_depth_noise(
    depth_mm: npt.NDArray[np.uint16], rng: np.random.Generator, params: DepthNoise = DepthNoise()
) -> DepthImage:
    """Kinect-like noise on a noise-free depth image (H, W) uint16 mm; 0 stays 0.

    Gaussian noise on inverse depth (so sigma_z grows with z^2), inverse depth quantised like
    the disparity, and readings lost next to silhouette edges (on both sides of the body; a
    real Kinect's IR shadow falls on one side only).
    """
    d = np.asarray(depth_mm)
    if d.ndim != 2 or d.dtype != np.uint16:
        raise ValueError(f"depth_mm: expected an (H, W) uint16 image, got {d.dtype} {d.shape}")
    valid = d > 0
    inv_z = 1000.0 / d[valid]  # 1/m, only where there is a reading
    inv_z += rng.normal(0.0, params.sigma_inverse_depth_per_m, inv_z.shape)
    if params.disparity_step_per_m > 0.0:
        inv_z = np.rint(inv_z / params.disparity_step_per_m) * params.disparity_step_per_m
    noisy = np.zeros(d.shape)
    with np.errstate(divide="ignore"):
        noisy[valid] = np.where(inv_z > 0.0, np.rint(1000.0 / inv_z), 0.0)
    far, ring, near = _edge_masks(d, params.edge_jump_mm)
    for mask, prob in (
        (far, params.edge_drop_prob),
        (ring, params.edge_second_drop_prob),
        (near, params.near_edge_drop_prob),
    ):
        idx = np.flatnonzero(mask)
        noisy.flat[idx[rng.random(idx.size) < prob]] = 0.0
    out: DepthImage = np.clip(noisy, 0.0, np.iinfo(np.uint16).max).astype(np.uint16)
    return out


@functools.lru_cache(maxsize=1)
def _face_photo_cached() -> RgbImage:
    # The photo ships with scikit-image (NASA, public domain).
    photo = np.asarray(skimage_data.astronaut(), dtype=np.uint8)  # type: ignore[no-untyped-call]
    rows, cols = slice(*FACE_PHOTO_ROWS), slice(*FACE_PHOTO_COLS)
    crop = photo[rows, cols, :3].copy()
    crop.flags.writeable = False
    return crop


def face_photo() -> RgbImage:
    """The face crop (152, 152, 3) uint8 of scikit-image's astronaut photo (read-only).

    A real face photograph (NASA, public domain), so that real face detectors fire on the
    simulated RGB. Its face (as a frontal cascade sees it) spans FACE_BOX_FRACTION of its
    width, centred.
    """
    return _face_photo_cached()


def _sample_bilinear(image: RgbImage, x: FloatArray, y: FloatArray) -> FloatArray:
    """Colours (N, 3) at continuous pixel coordinates (x right, y down), edges clamped."""
    h, w = image.shape[:2]
    x = np.clip(x, 0.0, w - 1.0)
    y = np.clip(y, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.intp), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.intp), h - 2)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    img = image.astype(np.float64)
    top = img[y0, x0] * (1.0 - fx) + img[y0, x0 + 1] * fx
    bottom = img[y0 + 1, x0] * (1.0 - fx) + img[y0 + 1, x0 + 1] * fx
    out: FloatArray = top * (1.0 - fy) + bottom * fy
    return out


@dataclass(frozen=True)
class FaceDrawing:
    """How the head is painted in RGB (see docs/simulator.md).

    Attributes:
        face_width_m: real width of the face (what a frontal cascade boxes); the photo is
            scaled so that its face spans this, i.e. the whole crop spans
            face_width_m / FACE_BOX_FRACTION.
        face_offset_m: the face's centre lies this far in front of the head's centre.
        frontal_deg: below this angle between the body forward and the head-to-camera
            direction the photo is drawn unchanged.
        profile_deg: from frontal_deg to this angle it is drawn narrowed by cos(angle) (a
            crude stand-in for a profile view: a real profile photo would be needed for a
            profile cascade); beyond it only hair is drawn.
    """

    face_width_m: float = 0.15
    face_offset_m: float = 0.08
    frontal_deg: float = 35.0
    profile_deg: float = 90.0


def _compose(hits: RayHits) -> npt.NDArray[np.float32]:
    """(H, W, 3) float RGB of the shaded body on the plain floor / wall / background."""
    environment = [_BACKGROUND_RGB, _FLOOR_RGB, _WALL_RGB]  # indexed by _SURFACE_*
    palette = np.array(environment + [_PART_COLOURS.get(part, _SKIN) for part in BodyPart])
    body = hits.label >= 0
    index = np.where(body, hits.label.astype(np.intp) + len(environment), hits.surface)
    light = np.where(body, np.float32(0.35) + np.float32(0.65) * hits.shade, np.float32(1.0))
    # take along axis 0 is several times faster than fancy-indexing the palette.
    out: npt.NDArray[np.float32] = palette.astype(np.float32).take(index, axis=0)
    out *= light[..., None]
    return out


def _paint(
    image: npt.NDArray[np.float32],
    head: npt.NDArray[np.bool_],
    centre_px: FloatArray,
    size_px: tuple[float, float],
    *,
    colours: RgbImage | tuple[float, float, float],
    shade: npt.NDArray[np.float32],
) -> None:
    """Paint head pixels inside a box (photo) or ellipse (flat colour) centred at centre_px."""
    w_px, h_px = size_px
    if not (np.all(np.isfinite(centre_px)) and w_px > 0.5 and h_px > 0.5):
        return
    height, width = head.shape
    u0 = max(0, int(np.floor(centre_px[0] - w_px / 2.0)))
    u1 = min(width, int(np.ceil(centre_px[0] + w_px / 2.0)) + 1)
    v0 = max(0, int(np.floor(centre_px[1] - h_px / 2.0)))
    v1 = min(height, int(np.ceil(centre_px[1] + h_px / 2.0)) + 1)
    if u0 >= u1 or v0 >= v1:
        return
    vv, uu = np.mgrid[v0:v1, u0:u1]
    fu = (uu - (centre_px[0] - w_px / 2.0)) / w_px  # 0..1 across the box
    fv = (vv - (centre_px[1] - h_px / 2.0)) / h_px
    if isinstance(colours, tuple):
        inside = (fu - 0.5) ** 2 + (fv - 0.5) ** 2 <= 0.25
    else:
        inside = (fu >= 0.0) & (fu < 1.0) & (fv >= 0.0) & (fv < 1.0)
    mask = inside & head[v0:v1, u0:u1]
    if not mask.any():
        return
    if isinstance(colours, tuple):
        light = 0.35 + 0.65 * shade[v0:v1, u0:u1][mask].astype(np.float64)
        image[v0:v1, u0:u1][mask] = np.array(colours) * light[:, None]
    else:
        hs, ws = colours.shape[:2]
        image[v0:v1, u0:u1][mask] = _sample_bilinear(
            colours, fu[mask] * ws - 0.5, fv[mask] * hs - 0.5
        )


def render_rgb(
    capsules_world: Capsules,
    calibration: SensorCalibration,
    joints_world_m: npt.ArrayLike,
    face_image: RgbImage | None,
    *,
    environment: Environment = Environment(),
    drawing: FaceDrawing = FaceDrawing(),
) -> RgbImage:
    """RGB image (H, W, 3) uint8 of one sensor's colour camera.

    Flat-shaded body parts; ``face_image`` (e.g. :func:`face_photo`) is pasted over the head
    pixels when the actor faces the camera, hair is drawn when it does not (angles measured
    horizontally, see :class:`FaceDrawing`); None paints no face.
    """
    joints = np.asarray(joints_world_m, dtype=np.float64)
    world_from_rgb = calibration.world_from_sensor @ invert_rigid(calibration.rgb_from_depth)
    rgb_from_world = invert_rigid(world_from_rgb)
    capsules_rgb = capsules_world.transformed(rgb_from_world)
    hits = raycast(capsules_rgb, calibration.rgb, world_from_rgb, environment, shading=True)
    image = _compose(hits)
    if np.any(hits.label == int(BodyPart.HEAD)):
        head = _HeadView(capsules_world, joints, calibration.rgb, world_from_rgb)
        _draw_head(image, hits, head, face_image, drawing)
    out: RgbImage = np.clip(np.rint(image), 0.0, 255.0).astype(np.uint8)
    return out


def render_rgb_actors(
    capsules_world: Sequence[Capsules],
    calibration: SensorCalibration,
    joints_world_m: Sequence[npt.ArrayLike],
    face_image: RgbImage | None,
    *,
    environment: Environment = Environment(),
    drawing: FaceDrawing = FaceDrawing(),
) -> RgbImage:
    """RGB image (H, W, 3) uint8 of several actors (A capsule sets, A (J, 3) poses).

    One z-buffered ray cast of every actor's capsules (the nearer surface wins, so actors
    hide each other), shaded as :func:`render_rgb`; each actor's face or hair is painted on
    the head pixels that actor owns. One actor gives :func:`render_rgb`'s image.
    """
    if len(capsules_world) != len(joints_world_m) or not capsules_world:
        raise ValueError(
            f"capsules_world, joints_world_m: expected one per actor (A >= 1), got "
            f"{len(capsules_world)} and {len(joints_world_m)}"
        )
    parts = capsules_world[0].count
    world_from_rgb = calibration.world_from_sensor @ invert_rigid(calibration.rgb_from_depth)
    rgb_from_world = invert_rigid(world_from_rgb)
    scene = concat_capsules(capsules_world).transformed(rgb_from_world)
    hits = raycast(scene, calibration.rgb, world_from_rgb, environment, shading=True)
    body = hits.label >= 0
    owner = np.where(body, hits.label // parts, -1)
    part = np.where(body, hits.label % parts, LABEL_BACKGROUND).astype(np.int16)
    image = _compose(RayHits(hits.z_m, part, hits.surface, hits.shade))
    for actor, (capsules, joints) in enumerate(zip(capsules_world, joints_world_m, strict=True)):
        own = np.where(owner == actor, part, LABEL_BACKGROUND).astype(np.int16)
        if not np.any(own == int(BodyPart.HEAD)):
            continue
        head = _HeadView(
            capsules, np.asarray(joints, dtype=np.float64), calibration.rgb, world_from_rgb
        )
        _draw_head(
            image, RayHits(hits.z_m, own, hits.surface, hits.shade), head, face_image, drawing
        )
    out: RgbImage = np.clip(np.rint(image), 0.0, 255.0).astype(np.uint8)
    return out


def concat_capsules(capsules: Sequence[Capsules]) -> Capsules:
    """One capsule set of several (A sets of P each): capsule a * P + k is set a's k-th."""
    return Capsules(
        np.concatenate([c.a for c in capsules]),
        np.concatenate([c.b for c in capsules]),
        np.concatenate([c.radius_m for c in capsules]),
    )


@dataclass(frozen=True)
class _HeadView:
    """The actor's head as one RGB camera sees it."""

    capsules_world: Capsules
    joints_world_m: FloatArray
    intrinsics: Intrinsics
    world_from_rgb: FloatArray

    @property
    def centre_m(self) -> FloatArray:
        k = int(BodyPart.HEAD)
        out: FloatArray = 0.5 * (self.capsules_world.a[k] + self.capsules_world.b[k])
        return out

    @property
    def radius_m(self) -> float:
        return float(self.capsules_world.radius_m[int(BodyPart.HEAD)])

    def angle_deg(self, forward: FloatArray) -> float:
        """Horizontal angle between the body forward and the head-to-camera direction."""
        to_camera = self.world_from_rgb[:3, 3] - self.centre_m
        to_camera[1] = 0.0
        norm = max(float(np.linalg.norm(to_camera)), 1e-9)
        cos = float(np.clip(np.dot(forward, to_camera) / norm, -1.0, 1.0))
        return float(np.degrees(np.arccos(cos)))

    def project(self, point_m: FloatArray) -> tuple[FloatArray, float]:
        """Pixel (2,) and depth (m) of a world point."""
        uv, z = self.intrinsics.project(
            transform_points(invert_rigid(self.world_from_rgb), point_m)
        )
        return uv, float(z)


def _draw_head(
    image: npt.NDArray[np.float32],
    hits: RayHits,
    view: _HeadView,
    face_image: RgbImage | None,
    drawing: FaceDrawing,
) -> None:
    """Hair when the face is turned away, the face photo when it is turned toward the camera."""
    head = hits.label == int(BodyPart.HEAD)
    forward = heading_of(view.joints_world_m)
    if not np.all(np.isfinite(forward)):
        return
    angle = view.angle_deg(forward)
    fx, fy = view.intrinsics.fx_px, view.intrinsics.fy_px
    if angle >= drawing.frontal_deg:
        uv, z = view.project(view.centre_m - 0.4 * view.radius_m * forward)
        if z > 0.0:
            size = (2.2 * view.radius_m * fx / z, 2.8 * view.radius_m * fy / z)
            _paint(image, head, uv, size, colours=_HAIR, shade=hits.shade)
    if face_image is None or angle >= drawing.profile_deg:
        return
    uv, z = view.project(view.centre_m + drawing.face_offset_m * forward)
    if z <= 0.0:
        return
    crop_w_m = drawing.face_width_m / FACE_BOX_FRACTION
    crop_h_m = crop_w_m * face_image.shape[0] / face_image.shape[1]
    squeeze = np.cos(np.radians(angle)) if angle >= drawing.frontal_deg else 1.0
    size = (crop_w_m * fx / z * squeeze, crop_h_m * fy / z)
    _paint(image, head, uv, size, colours=face_image, shade=hits.shade)
