"""What goes into one fusion step and what comes out.

Shapes use fixed letters: C sensors (cameras), J joints, H x W image pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntFlag
from typing import Protocol

import numpy as np
import numpy.typing as npt

from kinectd.geometry.camera import KINECT_V1_DEPTH, KINECT_V1_RGB, Intrinsics, invert_rigid

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SensorCalibration:
    """Where a sensor is and how its cameras project.

    Attributes:
        depth: intrinsics of the depth camera (the skeleton's frame is the depth camera's).
        rgb: intrinsics of the RGB camera.
        world_from_sensor: 4 x 4 extrinsics, sensor (depth camera) frame -> world.
        rgb_from_depth: 4 x 4 transform from the depth camera frame to the RGB camera frame
            (identity when RGB is registered to depth, as the Kinect SDK delivers it).
    """

    depth: Intrinsics = KINECT_V1_DEPTH
    rgb: Intrinsics = KINECT_V1_RGB
    world_from_sensor: FloatArray = field(default_factory=lambda: np.eye(4))
    rgb_from_depth: FloatArray = field(default_factory=lambda: np.eye(4))

    @property
    def position_m(self) -> FloatArray:
        """The sensor's optical centre in the world frame (3,)."""
        out: FloatArray = self.world_from_sensor[:3, 3]
        return out

    def registered(self) -> SensorCalibration:
        """The calibration of frames registered to RGB: the sensor frame becomes the RGB
        camera's (depth on the RGB grid, pose ``world_from_sensor @ depth_from_rgb``)."""
        return SensorCalibration(
            depth=self.rgb,
            rgb=self.rgb,
            world_from_sensor=self.world_from_sensor @ invert_rigid(self.rgb_from_depth),
            rgb_from_depth=np.eye(4),
        )


@dataclass(frozen=True)
class FaceResult:
    """A face search a capture process ran on its own RGB around its own head joint.

    Attributes:
        frontal: the frontal cascade found a face in the search region.
        profile: a profile cascade found one (None: not run, because the frontal one hit
            first or the detector has no profile cascade).
        age_ms: how long before this frame's exposure the search ran (0: on this frame's
            RGB). A capture searches every ``face_period_ms`` and repeats its last result
            in the frames between.
    """

    frontal: bool
    profile: bool | None
    age_ms: float


@dataclass(frozen=True)
class FrameFeatures:
    """What the fusion needs from a sensor's depth and RGB, computed where the images are:
    in the capture process (protocol 1.3, ``frame.<sensor>``'s ``feat_*`` buffers).

    Attributes:
        normals_sensor: (J, 3) float32 outward unit surface normals at the joints, in the
            sensor frame, from the sensor's own organized cloud (the ``cloud = "own"``
            normals); NaN where there is no normal (too few depth points, not planar).
        surface_depth_m: (J,) float32 depth (z, metres) of the sensor's own depth image at
            each joint's projection, for the occlusion test O; NaN where there is none.
        body_box_px: optional (4,) int32 ``x0, y0, x1, y1`` (half-open) of the tracked
            user's pixels in the depth image (player index, else None).
        face: the face search on this sensor's RGB (None: no RGB or no search).
    """

    normals_sensor: npt.NDArray[np.float32]
    surface_depth_m: npt.NDArray[np.float32]
    body_box_px: npt.NDArray[np.int32] | None = None
    face: FaceResult | None = None


@dataclass(frozen=True)
class SensorFrame:
    """One sensor's contribution to a frame set.

    Attributes:
        sensor: the sensor's configured name.
        joints_m: (J, 3) Kinect v1 joints in the sensor frame, metres; NaN where unknown.
        states: (J,) uint8 TrackingState values.
        calibration: the sensor's intrinsics and extrinsics.
        timestamp_us: capture time on the fusion host's clock, microseconds.
        depth_mm: optional (H, W) uint16 depth image in millimetres, 0 = no reading.
        rgb: optional (H, W, 3) uint8 RGB image.
        skeleton_valid: False when the sensor tracked nobody in this frame (its joints are
            then ignored, but its depth still serves the normals and occlusion tests).
        features: what the capture process computed from its own depth and RGB (None: a
            frame of an older capture process or an imported take; the fusion then uses the
            images if it has them).
    """

    sensor: str
    joints_m: FloatArray
    states: npt.NDArray[np.uint8]
    calibration: SensorCalibration
    timestamp_us: int
    depth_mm: npt.NDArray[np.uint16] | None = None
    rgb: npt.NDArray[np.uint8] | None = None
    skeleton_valid: bool = True
    features: FrameFeatures | None = None


@dataclass(frozen=True)
class FaceSearch:
    """Where and at what sizes to look for a face in one RGB image.

    The region is given in RGB pixels (x0, y0, x1, y1), half-open, clipped to the image.
    ``upscale`` is the factor by which the region is enlarged before the cascades run; the
    size bounds are in original-image pixels. ``profiles`` False limits the search to frontal
    faces (the facing tracker asks for that where a profile view is not expected).
    """

    x0_px: int
    y0_px: int
    x1_px: int
    y1_px: int
    min_face_px: int
    max_face_px: int
    upscale: float
    profiles: bool = True


@dataclass(frozen=True)
class FaceBox:
    """A detected face in original RGB pixels, which detector (cascade) found it, and the
    detector's score where it gives one (BlazeFace: 0..1; the Haar cascades: None)."""

    x_px: int
    y_px: int
    width_px: int
    height_px: int
    kind: str  # Haar: "frontal", "profile_left" or "profile_right"; or "blazeface"
    score: float | None = None


def check_rgb_image(rgb: object) -> None:
    """Raise ValueError unless ``rgb`` is an (H, W, 3) uint8 RGB array (what a
    :class:`FaceDetector` and the skeleton trackers take)."""
    if (
        not isinstance(rgb, np.ndarray)
        or rgb.dtype != np.uint8
        or rgb.ndim != 3
        or rgb.shape[2] != 3
    ):
        got = (
            f"{rgb.dtype} array of shape {rgb.shape}"
            if isinstance(rgb, np.ndarray)
            else type(rgb).__name__
        )
        raise ValueError(f"rgb: expected an (H, W, 3) uint8 RGB array, got {got}")


class FaceDetector(Protocol):
    """Finds faces inside a search region of an RGB image (implemented in kinectd.vision)."""

    def detect(self, rgb: npt.NDArray[np.uint8], search: FaceSearch) -> list[FaceBox]: ...


class JointFlag(IntFlag):
    """Per-joint flags of a unified skeleton (a bit mask on the wire)."""

    NONE = 0
    ALL_DISCARDED = 1  # every candidate failed the orientation test: least bad one taken
    NORMAL_FROM_SKELETON = 2  # no depth around the joint: normal from skeleton geometry
    OCCLUDED = 4  # the chosen candidate failed the occlusion test (O = 2)
    NO_CANDIDATE = 8  # no sensor had a finite position: previous position held
    BLENDED = 16  # estimated from several candidates (blend mode)
    FILTERED = 32  # passed through the output filter
    SOLVED = 64  # a joint of the solved rigid skeleton (solve mode)


class SkeletonFlag(IntFlag):
    NONE = 0
    STALE = 1  # no usable sensor: this is the previous skeleton repeated
    GEOMETRIC_FALLBACK = 2  # no face anywhere: facing sensors from geometry alone
    HEADING_AMBIGUOUS = 4  # the heading's sign had no evidence beyond the sensor votes
    BONE_LENGTHS_WARMING_UP = 8  # ideal bone lengths still being estimated
    # The skeleton solver (fusion.mode = "solve", docs/fusion.md "The skeleton solver"):
    PREDICTED = 16  # no sensor tracked the body: the solver's prediction (bounded in time)
    NO_FACING = 32  # no sensor judged facing: solved from every sensor, mirror-resolved
    REINITIALISED = 64  # a new track: first skeleton, re-acquisition, a jump no body makes
    SOLVER_FAILED = 128  # the fit did not converge (or went non-finite): previous one kept


HELD_FLAGS = SkeletonFlag.STALE | SkeletonFlag.PREDICTED | SkeletonFlag.SOLVER_FAILED
"""A skeleton with any of these is not a fit to this frame set's measurements (held)."""


@dataclass(frozen=True)
class Terms:
    """The paper's three error terms of the chosen configuration, and f (Eq. 1).

    ``phi``, ``psi`` and ``omega`` are unweighted sums over joints (each already scaled by
    R and O, Eqs. 2-4); ``f = alpha * phi + beta * psi + gamma * omega``.
    """

    phi: float
    psi: float
    omega: float
    f: float


@dataclass(frozen=True)
class UnifiedSkeleton:
    """The fused skeleton of one frame set (Kinect v1 topology, world frame).

    Attributes:
        timestamp_us: the frame set's capture time (mean of the fused frames' timestamps).
        positions_m: (J, 3) world positions.
        orientations_xyzw: (J, 4) world joint orientations as unit quaternions (x, y, z, w);
            convention in kinectd.geometry.rotations.
        states: (J,) uint8 TrackingState of the chosen candidate (best inlier in blend mode).
        source: (J,) int16 index into ``sensors`` of the chosen candidate, -1 if none.
        weights: (J, C) each sensor's weight in each joint (one-hot in select mode).
        joint_flags: (J,) uint8 JointFlag bits.
        flags: SkeletonFlag bits.
        sensors: the C sensor names, in the order of ``weights``' columns.
        facing: names of the sensors that took part.
        heading_world: (3,) unit horizontal vector the actor faces, or NaN when unknown.
        terms: Phi, Psi, Omega and f of the chosen configuration.
        normal_sources: how many candidates had depth normals vs skeleton-geometry normals.
        faces_detected: names of the sensors whose RGB showed a face in this frame set.
    """

    timestamp_us: int
    positions_m: FloatArray
    orientations_xyzw: FloatArray
    states: npt.NDArray[np.uint8]
    source: npt.NDArray[np.int16]
    weights: FloatArray
    joint_flags: npt.NDArray[np.uint8]
    flags: SkeletonFlag
    sensors: tuple[str, ...]
    facing: tuple[str, ...]
    heading_world: FloatArray
    terms: Terms
    normal_sources: dict[str, int] = field(default_factory=dict)
    faces_detected: tuple[str, ...] = ()

    @property
    def stale(self) -> bool:
        return bool(self.flags & SkeletonFlag.STALE)

    @property
    def held(self) -> bool:
        """Not a fit to this frame set's measurements (``HELD_FLAGS``)."""
        return bool(self.flags & HELD_FLAGS)
