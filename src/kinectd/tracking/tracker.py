"""A Kinect v1 skeleton from one sensor's RGB + depth frame: landmarks, mapping, lifting.

:class:`SkeletonFromRgbd` is what a capture process calls once per frame, one instance per
sensor. It takes any :class:`LandmarkSource` (BlazePose in practice:
:class:`kinectd.tracking.blazepose.BlazePoseTracker`, the only code that imports mediapipe),
maps the landmarks onto the Kinect joints (kinectd.tracking.landmarks), lifts them with the
depth (kinectd.tracking.lifting) and returns joints and states as a Kinect's skeleton
stream has them, so the fusion treats both alike.

The sensor's frames come with a :class:`SensorCalibration`. Depth on its own grid is
registered to RGB here (kinectd.geometry.registration); depth that is already on the RGB
grid (the calibration's two intrinsics equal and ``rgb_from_depth`` the identity, as in
:meth:`SensorCalibration.registered`) is used as it is. Joints come out in the calibration's
sensor frame (its depth camera's), like a FrameMessage's.

Several people: a source with ``max_people`` > 1 and ``all_landmarks`` (BlazePose's
PoseLandmarker) gives every person it found; each is lifted alike and becomes a body, its id
kept from frame to frame by :class:`BodyIds` (the nearest torso in the image).

Shapes: J = 20 joints, L = 33 landmarks, B bodies, H x W pixels.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.registration import DepthRegistration
from kinectd.protocol.messages import TrackedBody
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1
from kinectd.tracking.landmarks import (
    MAPPING_WEIGHTS,
    Landmarks,
    inside_image,
    joint_pixels,
    joint_visibility,
    visibility_to_state,
)
from kinectd.tracking.lifting import WINDOW_RADIUS_PX, half_thickness_m, lift_joints

FloatArray = npt.NDArray[np.float64]
StateArray = npt.NDArray[np.uint8]

_TRUNK = tuple(KINECT_V1.index(j) for j in ("HipCenter", "Spine", "ShoulderCenter"))
_TORSO_LANDMARKS = (11, 12, 23, 24)  # BlazePose's shoulders and hips
MAX_JUMP_PX = 100.0
"""How far (px) a torso may move between two tracked frames and keep its body id."""


class LandmarkSource(Protocol):
    """Anything that finds BlazePose's 33 landmarks in an (H, W, 3) uint8 RGB image."""

    def landmarks(self, rgb: npt.NDArray[np.uint8]) -> Landmarks | None: ...


class MultiLandmarkSource(LandmarkSource, Protocol):
    """A source finding up to ``max_people`` people (BlazePose with ``max_people`` > 1)."""

    max_people: int

    def all_landmarks(self, rgb: npt.NDArray[np.uint8]) -> list[Landmarks]: ...


def torso_px(found: Landmarks) -> FloatArray:
    """(2,) the mean pixel of a person's shoulders and hips (the steadiest landmarks)."""
    return np.asarray(found.uv_px[list(_TORSO_LANDMARKS)].mean(axis=0), dtype=np.float64)


class BodyIds:
    """Body ids kept stable across frames: each frame's torsos are matched to the previous
    frame's (Hungarian, on image distance, no farther than ``max_jump_px``); a torso left
    unmatched is a new person and gets the next unused id (ids are never reused, so a
    reader never mistakes a newcomer for someone who left)."""

    def __init__(self, *, max_jump_px: float = MAX_JUMP_PX) -> None:
        self._max_jump_px = max_jump_px
        self._last: dict[int, FloatArray] = {}
        self._next = 0

    def assign(self, torsos_px: FloatArray) -> list[int]:
        """The ids of (B, 2) torso pixels, in their order."""
        torsos = np.asarray(torsos_px, dtype=np.float64).reshape(-1, 2)
        ids: list[int | None] = [None] * len(torsos)
        previous = list(self._last.items())
        if previous and len(torsos):
            centres = np.stack([c for _, c in previous])
            cost = np.linalg.norm(torsos[:, None, :] - centres[None, :, :], axis=2)
            # A NaN torso (landmarks off the image) matches nobody.
            cost = np.where(np.isfinite(cost), cost, np.inf)
            # Imported here: scipy.optimize costs a capture process ~0.35 s at start, and
            # only a tracker of several people gets here.
            from scipy.optimize import linear_sum_assignment  # noqa: PLC0415

            rows, cols = linear_sum_assignment(np.minimum(cost, 1e9))
            for r, c in zip(rows, cols, strict=True):
                if cost[r, c] <= self._max_jump_px:
                    ids[r] = previous[c][0]
        out = []
        for known in ids:
            if known is None:
                known, self._next = self._next, self._next + 1  # noqa: PLW2901 (a new person)
            out.append(known)
        self._last = {b: torsos[i] for i, b in enumerate(out) if np.isfinite(torsos[i]).all()}
        return out


@dataclass(frozen=True)
class RgbdSkeleton:
    """One frame's skeleton.

    Attributes:
        joints_m: (J, 3) Kinect v1 joints in the sensor (depth camera) frame; NaN where
            NOT_TRACKED.
        states: (J,) uint8 TrackingState.
        skeleton_valid: someone was found and at least one trunk joint (HipCenter, Spine,
            ShoulderCenter) got a position; False otherwise (joints then all NaN).
        uv_px: (J, 2) the joints' pixels in the RGB image (NaN without landmarks).
        landmarks: the landmark source's output, None when it found nobody.
        landmarks_s: seconds spent in the landmark source.
        lifting_s: seconds spent registering depth, mapping and lifting.
        body_id: the id of the body above (0 with one person; :class:`BodyIds` otherwise:
            the lowest id among the valid bodies).
        other_bodies: the further valid bodies (B - 1, ids rising), with ``max_people`` > 1.
    """

    joints_m: FloatArray
    states: StateArray
    skeleton_valid: bool
    uv_px: FloatArray
    landmarks: Landmarks | None
    landmarks_s: float
    lifting_s: float
    body_id: int = 0
    other_bodies: tuple[TrackedBody, ...] = ()


def _is_registered(calibration: SensorCalibration) -> bool:
    return calibration.depth == calibration.rgb and bool(
        np.allclose(calibration.rgb_from_depth, np.eye(4))
    )


class SkeletonFromRgbd:
    """Landmarks -> Kinect v1 joints -> 3D joints, for one sensor.

    Args:
        source: the landmark source (one per sensor; BlazePose tracks between frames).
        calibration: the sensor's calibration, as its frames carry it.
        clock: seconds from a monotonic clock (pass ``time.perf_counter``), for the
            per-frame cost in :class:`RgbdSkeleton`.
        use_landmark_mask: lift inside the source's body mask when it returns one and no
            player index is given.
        use_model_depth: place hidden joints (and joints without depth) at the depth the
            source's metric 3D landmarks give them relative to the others
            (kinectd.tracking.lifting.lift_joints); they are reported INFERRED.
        window_radius_px: the depth window's half size (kinectd.tracking.lifting).
    """

    def __init__(
        self,
        source: LandmarkSource,
        calibration: SensorCalibration,
        clock: Callable[[], float],
        *,
        use_landmark_mask: bool = True,
        use_model_depth: bool = True,
        window_radius_px: int = WINDOW_RADIUS_PX,
    ) -> None:
        self.source = source
        self.calibration = calibration
        self._clock = clock
        self._use_landmark_mask = use_landmark_mask
        self._use_model_depth = use_model_depth
        self._radius_px = window_radius_px
        self._thickness_m = half_thickness_m()
        self._registration = (
            None
            if _is_registered(calibration)
            else DepthRegistration(calibration.depth, calibration.rgb, calibration.rgb_from_depth)
        )
        self._ids = BodyIds()

    def process(
        self,
        rgb: npt.NDArray[np.uint8],
        depth_mm: npt.NDArray[np.uint16],
        player_index: npt.NDArray[np.uint8] | None = None,
    ) -> RgbdSkeleton:
        """The skeleton of one frame.

        Args:
            rgb: (H, W, 3) uint8 on the calibration's RGB grid.
            depth_mm: uint16 mm (0 = no reading) on the calibration's depth grid.
            player_index: optional uint8 body labels on the depth grid (0 = background),
                restricting the depth windows to the body.
        """
        rgb_cam = self.calibration.rgb
        if rgb.shape != (rgb_cam.height_px, rgb_cam.width_px, 3):
            raise ValueError(
                f"rgb: expected shape {(rgb_cam.height_px, rgb_cam.width_px, 3)} (the "
                f"calibration's RGB camera), got {rgb.shape}"
            )
        if getattr(self.source, "max_people", 1) > 1:
            return self._process_many(rgb, depth_mm, player_index)
        start_s = self._clock()
        found = self.source.landmarks(rgb)
        landmarks_done_s = self._clock()
        if found is None:
            return _nobody(found, landmarks_done_s - start_s, self._clock() - landmarks_done_s)
        depth_rgb, mask = self._register(depth_mm, player_index)
        joints, states, uv, valid = self._lift(found, depth_rgb, mask)
        return RgbdSkeleton(
            joints,
            states,
            valid,
            uv,
            found,
            landmarks_done_s - start_s,
            self._clock() - landmarks_done_s,
        )

    def _process_many(
        self,
        rgb: npt.NDArray[np.uint8],
        depth_mm: npt.NDArray[np.uint16],
        player_index: npt.NDArray[np.uint8] | None,
    ) -> RgbdSkeleton:
        """Every person the source finds: one body each, ids from :class:`BodyIds`."""
        source: MultiLandmarkSource = self.source  # type: ignore[assignment]
        start_s = self._clock()
        people = source.all_landmarks(rgb)
        landmarks_done_s = self._clock()
        ids = self._ids.assign(np.array([torso_px(p) for p in people]).reshape(-1, 2))
        if not people:
            return _nobody(None, landmarks_done_s - start_s, self._clock() - landmarks_done_s)
        depth_rgb, mask = self._register(depth_mm, player_index)
        lifted = sorted(
            (body_id, found, self._lift(found, depth_rgb, mask))
            for body_id, found in zip(ids, people, strict=True)
        )
        valid = [item for item in lifted if item[2][3]]
        first_id, first, (joints, states, uv, ok) = (valid or lifted)[0]
        others = tuple(
            TrackedBody(b, j.astype(np.float32), s.astype(np.uint8))
            for b, _, (j, s, _, _) in valid[1:]
        )
        return RgbdSkeleton(
            joints,
            states,
            ok,
            uv,
            first,
            landmarks_done_s - start_s,
            self._clock() - landmarks_done_s,
            body_id=first_id,
            other_bodies=others,
        )

    def _lift(
        self,
        found: Landmarks,
        depth_rgb: npt.NDArray[np.uint16],
        mask: npt.NDArray[np.bool_] | None,
    ) -> tuple[FloatArray, StateArray, FloatArray, bool]:
        """One person's (J, 3) joints, (J,) states, (J, 2) pixels and whether it is valid."""
        rgb_cam = self.calibration.rgb
        if mask is None and self._use_landmark_mask:
            mask = found.body_mask
        uv = joint_pixels(found.uv_px, MAPPING_WEIGHTS)
        states = visibility_to_state(joint_visibility(found.visibility, MAPPING_WEIGHTS))
        states[~inside_image(uv, rgb_cam.width_px, rgb_cam.height_px)] = TrackingState.NOT_TRACKED
        model_z = None if found.world_m is None else MAPPING_WEIGHTS @ found.world_m[:, 2]
        lifted = lift_joints(
            uv,
            depth_rgb,
            rgb_cam,
            self.calibration.rgb_from_depth,
            self._thickness_m,
            mask=mask,
            radius_px=self._radius_px,
            model_z_m=model_z if self._use_model_depth else None,
            anchors=states == TrackingState.TRACKED,
        )
        joints = lifted.joints_m
        # A hidden joint's position is the model's guess: the SDK calls that inferred.
        states[lifted.from_model] = np.minimum(states[lifted.from_model], TrackingState.INFERRED)
        lost = np.isnan(joints).any(axis=1) | (states == TrackingState.NOT_TRACKED)
        joints[lost] = np.nan
        states[lost] = TrackingState.NOT_TRACKED
        valid = bool((~lost[list(_TRUNK)]).any())
        if not valid:
            joints[:] = np.nan
            states[:] = TrackingState.NOT_TRACKED
        return joints, states, uv, valid

    def _register(
        self, depth_mm: npt.NDArray[np.uint16], player_index: npt.NDArray[np.uint8] | None
    ) -> tuple[npt.NDArray[np.uint16], npt.NDArray[np.bool_] | None]:
        """Depth (and the body mask) on the RGB grid."""
        cam = self.calibration.depth
        if depth_mm.shape != (cam.height_px, cam.width_px):
            raise ValueError(
                f"depth_mm: expected shape {(cam.height_px, cam.width_px)} (the "
                f"calibration's depth camera), got {depth_mm.shape}"
            )
        if player_index is not None and player_index.shape != depth_mm.shape:
            raise ValueError(
                f"player_index: expected shape {depth_mm.shape}, got {player_index.shape}"
            )
        if self._registration is None:
            return depth_mm, None if player_index is None else player_index > 0
        if player_index is None:
            return self._registration.apply(depth_mm), None
        depth_rgb, labels = self._registration.apply_with_labels(depth_mm, player_index)
        return depth_rgb, labels > 0


def _nobody(found: Landmarks | None, landmarks_s: float, lifting_s: float) -> RgbdSkeleton:
    num = KINECT_V1.num_joints
    return RgbdSkeleton(
        joints_m=np.full((num, 3), np.nan),
        states=np.zeros(num, dtype=np.uint8),
        skeleton_valid=False,
        uv_px=np.full((num, 2), np.nan),
        landmarks=found,
        landmarks_s=landmarks_s,
        lifting_s=lifting_s,
    )
