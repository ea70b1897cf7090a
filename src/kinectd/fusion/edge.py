"""Features at the edge: what the fusion needs from one sensor's depth and RGB, computed
where the images are (the capture process), so that ``frame.<sensor>`` carries a few numbers
per joint instead of the images (protocol 1.3, :class:`FrameFeatures`).

Per joint, in the sensor's own frame:

- the outward surface normal fitted to the sensor's own organized cloud: exactly the
  fusion's ``cloud = "own"`` normal (:func:`kinectd.fusion.normals.depth_normals` with the
  one view), computed with an identity pose. A plane fit, the nearest-neighbour distances
  and the orientation towards the observer (the sensor's origin) do not depend on the frame,
  so ``R(world_from_sensor) @ normal`` is the fusion-side result;
- the depth image at the joint's projection (the occlusion test O reads it);

and per frame the tracked user's pixel box (from the player index) and the face search around
the sensor's own head joint, every ``face_period_ms``, repeated with its age in between. The
search always tries the profile cascades when no frontal face is found: whether a profile
counts is the fusion's decision (:meth:`kinectd.fusion.facing.FacingTracker.profile_search`).

Pure: the face detector is injected, the clock is the frame's ``host_ts_ns``.
Shapes: J joints, H x W depth pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinectd.fusion.facing import face_search
from kinectd.fusion.normals import DepthView, depth_normals
from kinectd.fusion.params import FacingDetector, FacingParams, FusionParams, NormalParams
from kinectd.fusion.types import (
    FaceBox,
    FaceDetector,
    FaceResult,
    FrameFeatures,
    SensorCalibration,
    SensorFrame,
)
from kinectd.geometry.depth import depth_at_pixels
from kinectd.skeleton.topology import KINECT_V1, Topology

FloatArray = npt.NDArray[np.float64]

# The fusion treats a coordinate beyond any room as unknown (fuser._MAX_JOINT_M).
_MAX_JOINT_M = 1e3
_IDENTITY = np.eye(4)
_PROFILE_KINDS = ("profile_left", "profile_right")


@dataclass(frozen=True)
class EdgeParams:
    """The fusion's parameters that the edge computation needs."""

    normals: NormalParams
    facing: FacingParams

    @classmethod
    def from_fusion(cls, params: FusionParams) -> EdgeParams:
        return cls(normals=params.normals, facing=params.facing)


class EdgeFeatures:
    """One sensor's feature extraction; holds the face search's period state."""

    def __init__(
        self,
        params: EdgeParams,
        face_detector: FaceDetector | None,
        *,
        topology: Topology = KINECT_V1,
    ) -> None:
        self.params = params
        self._detector = (
            None if params.facing.detector is FacingDetector.GEOMETRIC else face_detector
        )
        self._topology = topology
        self._head = topology.index("Head")
        self._searched_ns: int | None = None
        self._last: tuple[bool, bool | None] = (False, None)

    def reset(self) -> None:
        """Forget the last face search (the next frame with RGB searches again)."""
        self._searched_ns = None

    def compute(
        self,
        *,
        joints_m: npt.NDArray[np.floating],
        states: npt.NDArray[np.uint8],
        skeleton_valid: bool,
        calibration: SensorCalibration,
        host_ts_ns: int,
        depth_mm: npt.NDArray[np.uint16] | None,
        rgb: npt.NDArray[np.uint8] | None,
        player_index: npt.NDArray[np.uint8] | None,
    ) -> FrameFeatures | None:
        """The frame's features; None when there is no depth (nothing to compute: the frame
        goes without features).

        ``joints_m`` (J, 3) sensor frame, NaN unknown; it is read as the wire carries it
        (float32), so that the features match what a fusion of the full frame computes.

        Raises:
            ValueError: an array's shape does not match the topology or the calibration.
        """
        if depth_mm is None:
            return None
        joints = _wire_joints(joints_m, self._topology.num_joints)
        _check_image("depth_mm", depth_mm, calibration.depth.height_px, calibration.depth.width_px)
        if np.shape(states) != (self._topology.num_joints,):
            raise ValueError(
                f"states: expected shape ({self._topology.num_joints},), got {np.shape(states)}"
            )
        valid = skeleton_valid and bool(np.isfinite(_known(joints)).all(axis=1).any())
        return FrameFeatures(
            normals_sensor=self._normals(joints, depth_mm, calibration).astype(np.float32),
            surface_depth_m=surface_depth_m(joints, depth_mm, calibration).astype(np.float32),
            body_box_px=body_box_px(depth_mm, player_index),
            face=self._face(joints, calibration, host_ts_ns, rgb) if valid else None,
        )

    def of_frame(self, frame: SensorFrame) -> FrameFeatures | None:
        """:meth:`compute` for a fusion-side frame (its images, skeleton and capture time; no
        player index): what a capture would have sent with it."""
        return self.compute(
            joints_m=frame.joints_m,
            states=frame.states,
            skeleton_valid=frame.skeleton_valid,
            calibration=frame.calibration,
            host_ts_ns=frame.timestamp_us * 1000,
            depth_mm=frame.depth_mm,
            rgb=frame.rgb,
            player_index=None,
        )

    def _normals(
        self, joints: FloatArray, depth_mm: npt.NDArray[np.uint16], calibration: SensorCalibration
    ) -> FloatArray:
        n = self.params.normals
        view = DepthView(depth_mm, calibration.depth, _IDENTITY, _IDENTITY)
        normals, _, ok = depth_normals(
            _known(joints),
            [view],
            n.neighbours,
            n.window_px,
            n.max_distance_m,
            n.max_surface_variation,
        )
        out: FloatArray = np.where(ok[:, None], normals, np.nan)
        return out

    def _face(
        self,
        joints: FloatArray,
        calibration: SensorCalibration,
        host_ts_ns: int,
        rgb: npt.NDArray[np.uint8] | None,
    ) -> FaceResult | None:
        if self._detector is None or rgb is None:
            return None
        period_ns = round(self.params.facing.face_period_ms * 1e6)
        searched = self._searched_ns
        if searched is not None and 0 <= host_ts_ns - searched < period_ns:
            return FaceResult(*self._last, age_ms=(host_ts_ns - searched) / 1e6)
        search = face_search(joints[self._head], calibration, self.params.facing)
        found = [] if search is None else self._detector.detect(rgb, search)
        self._searched_ns = host_ts_ns
        self._last = _face_kinds(found, searched=search is not None)
        return FaceResult(*self._last, age_ms=0.0)


def surface_depth_m(
    joints_m: FloatArray, depth_mm: npt.NDArray[np.uint16], calibration: SensorCalibration
) -> FloatArray:
    """(J,) the depth image (metres) at each joint's projection: what the occlusion test
    compares the joint's z with (NaN: no reading there)."""
    uv, _ = calibration.depth.project(joints_m)
    return depth_at_pixels(depth_mm, uv)


def body_box_px(
    depth_mm: npt.NDArray[np.uint16], player_index: npt.NDArray[np.uint8] | None
) -> npt.NDArray[np.int32] | None:
    """(4,) ``x0, y0, x1, y1`` (half-open) of the user's pixels: a non-zero player index with
    a depth reading (as kinectd.evaluation.boxes reads the body); None without a player
    index or without any such pixel."""
    if player_index is None:
        return None
    if player_index.shape != depth_mm.shape:
        raise ValueError(
            f"player_index: expected the depth image's shape {depth_mm.shape}, "
            f"got {player_index.shape}"
        )
    user = (player_index > 0) & (depth_mm > 0)
    rows = np.flatnonzero(user.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(user.any(axis=0))
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], dtype=np.int32)


def _face_kinds(found: list[FaceBox], *, searched: bool) -> tuple[bool, bool | None]:
    """(frontal, profile) of one search's boxes. Any box that is not a profile cascade's
    (the frontal cascade, BlazeFace) is a frontal face; profile is None when no search ran
    or a frontal face was found (the detector then stops before its profiles)."""
    frontal = any(box.kind not in _PROFILE_KINDS for box in found)
    if frontal or not searched:
        return frontal, None
    return False, any(box.kind in _PROFILE_KINDS for box in found)


def _wire_joints(joints_m: npt.NDArray[np.floating], num_joints: int) -> FloatArray:
    if np.shape(joints_m) != (num_joints, 3):
        raise ValueError(f"joints_m: expected shape ({num_joints}, 3), got {np.shape(joints_m)}")
    return np.asarray(joints_m, dtype=np.float32).astype(np.float64)


def _known(joints_m: FloatArray) -> FloatArray:
    """The joints the fusion uses for normals: a coordinate beyond any room is unknown."""
    finite = np.asarray((np.abs(joints_m) < _MAX_JOINT_M).all(axis=1), dtype=bool)
    out: FloatArray = np.where(finite[:, None], joints_m, np.nan)
    return out


def _check_image(name: str, image: npt.NDArray[np.generic], height: int, width: int) -> None:
    # Images are indexed through the calibration's intrinsics: another size would be read at
    # the wrong pixels without any error.
    if image.shape != (height, width) or image.dtype != np.uint16:
        raise ValueError(
            f"{name}: expected a ({height}, {width}) uint16 image, got {image.dtype} {image.shape}"
        )
