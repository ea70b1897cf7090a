"""What the 3-D viewer draws for one frame set, as plain arrays (no viewer library here).

A frame set's scene holds, per sensor, its depth image back-projected to a subsampled world
point cloud (the user's pixels in the sensor's colour, the rest of the scene darker), its
own skeleton as world bone segments, its pose and depth intrinsics (the frustum) and
whether the fusion counted it as facing the actor; and the unified skeleton, its joints
coloured by the sensor each was taken from. :mod:`kinectd.viewer.rerun_log` logs it.

Conventions: kinectd.geometry.camera (sensor frame = Kinect skeleton space, +x the sensor's
left; ``u = cx - fx * x / z``). Shapes: N points, J joints, B bones, C sensors.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import SensorCalibration, UnifiedSkeleton
from kinectd.geometry.camera import Intrinsics, transform_points
from kinectd.geometry.depth import MM_PER_M
from kinectd.protocol.messages import FrameMessage
from kinectd.skeleton.topology import KINECT_V1
from kinectd.validation import ParamError

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
Rgb = npt.NDArray[np.uint8]

# One colour per sensor, in sensor order (Okabe-Ito, readable by the colour-blind).
SENSOR_COLOURS_RGB: tuple[tuple[int, int, int], ...] = (
    (230, 159, 0),
    (86, 180, 233),
    (0, 158, 115),
    (240, 228, 66),
    (0, 114, 178),
    (213, 94, 0),
    (204, 121, 167),
)
NO_SOURCE_RGB = (128, 128, 128)
# Scene (non-user) pixels are drawn at this fraction of the sensor's colour.
SCENE_DIMMING = 0.35


@dataclass(frozen=True)
class SceneParams:
    """How much to draw: every ``step_px``-th pixel each way, at most ``max_points`` per
    sensor (evenly thinned beyond), frusta ``frustum_depth_m`` deep."""

    step_px: int = 4
    max_points: int = 20_000
    frustum_depth_m: float = 0.5

    def __post_init__(self) -> None:
        if self.step_px < 1:
            raise ParamError("step_px", "an integer >= 1", self.step_px)
        if self.max_points < 0:
            raise ParamError("max_points", "an integer >= 0", self.max_points)
        if not self.frustum_depth_m > 0:
            raise ParamError("frustum_depth_m", "a number > 0", self.frustum_depth_m)


@dataclass(frozen=True)
class SensorScene:
    """One sensor in one frame set.

    Attributes:
        name: the sensor's name.
        colour_rgb: (3,) uint8, its colour.
        points_world_m: (N, 3) float32 world points of its depth image (N = 0 without depth).
        point_colours_rgb: (N, 3) uint8, the user's points in ``colour_rgb``, the rest dimmed.
        body_points: how many of the N points are the user's (they come first).
        bones_world_m: (B', 2, 3) float32 world segments of its skeleton's bones whose two
            joints are known (B' = 0 when it tracked nobody).
        calibration: its depth intrinsics and ``world_from_sensor`` (the frustum).
        frustum_depth_m: how deep to draw the frustum.
        facing: True / False as the fusion judged it, None when unknown (no fused skeleton).
    """

    name: str
    colour_rgb: Rgb
    points_world_m: Float32Array
    point_colours_rgb: Rgb
    body_points: int
    bones_world_m: Float32Array
    calibration: SensorCalibration
    frustum_depth_m: float
    facing: bool | None


@dataclass(frozen=True)
class UnifiedScene:
    """The unified skeleton: ``positions_m`` (J, 3) float32 world joints, ``joint_colours_rgb``
    (J, 3) uint8 (the source sensor's colour, grey for none), ``bones_world_m`` (B', 2, 3)
    float32 segments between known joints, ``facing`` the facing sensors' names."""

    positions_m: Float32Array
    joint_colours_rgb: Rgb
    bones_world_m: Float32Array
    facing: tuple[str, ...]
    stale: bool


@dataclass(frozen=True)
class FrameSetScene:
    """Everything drawn at one step of the timeline: frame set ``seq`` at ``time_s``
    (seconds since the first set shown), its C sensors and the unified skeleton (None for a
    recording without fused skeletons)."""

    seq: int
    time_s: float
    sensors: tuple[SensorScene, ...]
    unified: UnifiedScene | None


def sensor_colour(index: int) -> Rgb:
    """The colour (3,) uint8 of the sensor at ``index`` in the recording's sensor order."""
    return np.array(SENSOR_COLOURS_RGB[index % len(SENSOR_COLOURS_RGB)], dtype=np.uint8)


def depth_points_sensor_m(
    depth_mm: npt.NDArray[np.uint16], intrinsics: Intrinsics, step_px: int
) -> tuple[FloatArray, npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Sensor-frame points of every ``step_px``-th pixel each way that has a reading.

    Returns:
        (points (N, 3) metres, rows (N,) v, cols (N,) u) of the kept pixels, row-major.
    """
    sub = depth_mm[::step_px, ::step_px]
    rows, cols = np.nonzero(sub > 0)
    z_m = sub[rows, cols].astype(np.float64) / MM_PER_M
    v, u = rows * step_px, cols * step_px
    return intrinsics.backproject(u.astype(np.float64), v.astype(np.float64), z_m), v, u


def thin_indices(count: int, max_count: int) -> npt.NDArray[np.intp]:
    """At most ``max_count`` indices into ``count`` items, evenly spread, in order."""
    if count <= max_count:
        return np.arange(count, dtype=np.intp)
    return np.linspace(0, count - 1, max_count).round().astype(np.intp)


def sensor_cloud(
    depth_mm: npt.NDArray[np.uint16],
    player_index: npt.NDArray[np.uint8] | None,
    calibration: SensorCalibration,
    colour_rgb: Rgb,
    params: SceneParams,
) -> tuple[Float32Array, Rgb, int]:
    """A sensor's subsampled world cloud: (points (N, 3) float32, colours (N, 3) uint8,
    body_points), the user's points first (all points count as scene without a player index)."""
    local, v, u = depth_points_sensor_m(depth_mm, calibration.depth, params.step_px)
    body = player_index[v, u] > 0 if player_index is not None else np.zeros(len(v), dtype=bool)
    order = np.concatenate([np.flatnonzero(body), np.flatnonzero(~body)])
    keep = order[thin_indices(len(order), params.max_points)]
    world = transform_points(calibration.world_from_sensor, local[keep]).astype(np.float32)
    is_body = body[keep]
    dim = (colour_rgb.astype(np.float64) * SCENE_DIMMING).astype(np.uint8)
    colours = np.where(is_body[:, None], colour_rgb[None, :], dim[None, :]).astype(np.uint8)
    return world, colours, int(is_body.sum())


def bone_segments_m(
    joints_m: npt.ArrayLike, bones: npt.NDArray[np.intp] | None = None
) -> Float32Array:
    """(B', 2, 3) float32 segments of the bones (B, 2) (default ``KINECT_V1.bones``) whose
    joints in ``joints_m`` (J, 3) are both finite."""
    pairs = KINECT_V1.bones_array() if bones is None else bones
    j = np.asarray(joints_m, dtype=np.float64)
    segments = np.stack([j[pairs[:, 0]], j[pairs[:, 1]]], axis=1)
    known = np.isfinite(segments).all(axis=(1, 2))
    return segments[known].astype(np.float32)


def frustum_corners_world_m(
    intrinsics: Intrinsics, world_from_sensor: FloatArray, depth_m: float
) -> FloatArray:
    """(5, 3) world points of a depth camera's frustum: its centre, then the image corners
    (0, 0), (W, 0), (W, H), (0, H) at ``depth_m`` along its optical axis."""
    w, h = float(intrinsics.width_px), float(intrinsics.height_px)
    corners = intrinsics.backproject(
        np.array([0.0, w, w, 0.0]), np.array([0.0, 0.0, h, h]), np.full(4, depth_m)
    )
    local = np.vstack([np.zeros((1, 3)), corners])
    return transform_points(world_from_sensor, local)


def facing_flags(sensors: Sequence[str], facing: Sequence[str]) -> npt.NDArray[np.bool_]:
    """(C,) True for each of ``sensors`` named in ``facing``."""
    chosen = set(facing)
    return np.array([s in chosen for s in sensors], dtype=bool)


def sensor_scene(
    frame: FrameMessage, colour_rgb: Rgb, facing: bool | None, params: SceneParams
) -> SensorScene:
    """One sensor's part of a scene from its capture (images optional)."""
    cal = frame.calibration
    if frame.depth_mm is not None:
        points, colours, body = sensor_cloud(
            frame.depth_mm, frame.player_index, cal, colour_rgb, params
        )
    else:
        points, colours, body = np.empty((0, 3), np.float32), np.empty((0, 3), np.uint8), 0
    if frame.skeleton_valid:
        world_joints = transform_points(cal.world_from_sensor, frame.joints_m.astype(np.float64))
        bones = bone_segments_m(world_joints)
    else:
        bones = np.empty((0, 2, 3), np.float32)
    return SensorScene(
        frame.sensor, colour_rgb, points, colours, body, bones, cal, params.frustum_depth_m, facing
    )


def unified_scene(skeleton: UnifiedSkeleton, sensor_order: Sequence[str]) -> UnifiedScene:
    """The unified skeleton's part of a scene; joint colours follow ``sensor_order`` (the
    recording's sensors, which fixes each sensor's colour)."""
    colours = np.tile(np.array(NO_SOURCE_RGB, dtype=np.uint8), (len(skeleton.source), 1))
    for j, s in enumerate(skeleton.source):
        if 0 <= s < len(skeleton.sensors) and skeleton.sensors[s] in sensor_order:
            colours[j] = sensor_colour(list(sensor_order).index(skeleton.sensors[s]))
    return UnifiedScene(
        positions_m=skeleton.positions_m.astype(np.float32),
        joint_colours_rgb=colours,
        bones_world_m=bone_segments_m(skeleton.positions_m),
        facing=tuple(skeleton.facing),
        stale=skeleton.stale,
    )


def frame_set_scene(
    seq: int,
    time_s: float,
    frames: Sequence[FrameMessage],
    skeleton: UnifiedSkeleton | None,
    sensor_order: Sequence[str],
    params: SceneParams,
) -> FrameSetScene:
    """The scene of one frame set: its captures (any order) and its unified skeleton.

    ``sensor_order`` is every sensor of the recording: a sensor's colour is its index
    there (a capture of a sensor not in it takes the next colour).
    """
    order = list(sensor_order) + [f.sensor for f in frames if f.sensor not in sensor_order]
    facing = set(skeleton.facing) if skeleton is not None else None
    sensors = tuple(
        sensor_scene(
            f,
            sensor_colour(order.index(f.sensor)),
            None if facing is None else f.sensor in facing,
            params,
        )
        for f in sorted(frames, key=lambda f: order.index(f.sensor))
    )
    unified = unified_scene(skeleton, order) if skeleton is not None else None
    return FrameSetScene(seq, time_s, sensors, unified)
