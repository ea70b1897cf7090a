"""BlazePose's 33 landmarks mapped onto Kinect v1's 20 joints, in the RGB image (pure).

A Kinect joint's pixel is an affine combination of landmark pixels: a (J, L) weight matrix
whose rows sum to 1 (``uv_joints = W @ uv_landmarks``), with J = 20 Kinect v1 joints
(``KINECT_V1`` order) and L = 33 BlazePose landmarks (mediapipe's ``PoseLandmark`` order).
Left and right are the person's own on both sides.

The trunk joints are placed along the line from the hips' midpoint (H) to the shoulders'
midpoint (S), at the fractions a Kinect v1 places them (the simulator's body, built after
the SDK's skeleton, has the same proportions): HipCenter 0.12 of the way from H to S (the
SDK's hip centre sits ~6 cm above the hip joints), Spine 0.33. ShoulderCenter is S itself
(the SDK's sits ~3 cm higher, at the neck's base; extrapolating past S would make it depend
on the hips' visibility, which an upper-body view lacks). docs/tracker.md has the table.

A joint's visibility is the weakest of its landmarks' (min over the nonzero weights); the
tracking state follows from it with :data:`TRACKED_MIN_VISIBILITY` and
:data:`INFERRED_MIN_VISIBILITY`. The legacy ``solutions.pose`` API fills ``visibility`` but
leaves ``presence`` at 0, so presence is not used.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]
StateArray = npt.NDArray[np.uint8]

# mediapipe.solutions.pose.PoseLandmark, in index order (names lower-cased).
BLAZEPOSE_LANDMARKS: tuple[str, ...] = (
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
)
NUM_LANDMARKS = len(BLAZEPOSE_LANDMARKS)

TRACKED_MIN_VISIBILITY = 0.65
"""A joint whose weakest landmark has at least this visibility is TRACKED."""
INFERRED_MIN_VISIBILITY = 0.3
"""... at least this (and below TRACKED_MIN_VISIBILITY): INFERRED; below it NOT_TRACKED."""

# Fractions along hip midpoint -> shoulder midpoint (see the module docstring).
HIP_CENTER_FRACTION = 0.12
SPINE_FRACTION = 0.33

_HIPS = ("left_hip", "right_hip")
_SHOULDERS = ("left_shoulder", "right_shoulder")


def _trunk(fraction: float) -> dict[str, float]:
    """Weights of the point ``fraction`` of the way from the hips' to the shoulders' midpoint."""
    return {n: 0.5 * (1.0 - fraction) for n in _HIPS} | {n: 0.5 * fraction for n in _SHOULDERS}


def _side(side: str) -> dict[str, dict[str, float]]:
    """The limb rows of one side (``"Left"`` or ``"Right"``)."""
    s = side.lower() + "_"
    third = 1.0 / 3.0
    return {
        "Shoulder" + side: {s + "shoulder": 1.0},
        "Elbow" + side: {s + "elbow": 1.0},
        "Wrist" + side: {s + "wrist": 1.0},
        # BlazePose's index and pinky points are the first knuckles, its thumb the second:
        # their mean lies in the palm, where the SDK's hand joint is.
        "Hand" + side: {s + "index": third, s + "pinky": third, s + "thumb": third},
        "Hip" + side: {s + "hip": 1.0},
        "Knee" + side: {s + "knee": 1.0},
        "Ankle" + side: {s + "ankle": 1.0},
        # The SDK's foot joint is on the instep, between the heel and the toes' base,
        # nearer the toes; BlazePose's foot_index is the toes' tip.
        "Foot" + side: {s + "foot_index": 0.6, s + "heel": 0.4},
    }


MAPPING_TABLE: Mapping[str, Mapping[str, float]] = {
    "HipCenter": _trunk(HIP_CENTER_FRACTION),
    "Spine": _trunk(SPINE_FRACTION),
    "ShoulderCenter": {n: 0.5 for n in _SHOULDERS},
    # The ears' midpoint is the middle of the head, as the SDK's Head joint is.
    "Head": {"left_ear": 0.5, "right_ear": 0.5},
    **_side("Left"),
    **_side("Right"),
}
"""Per Kinect v1 joint, its BlazePose landmarks and their weights (each row sums to 1)."""


def mapping_weights(table: Mapping[str, Mapping[str, float]] = MAPPING_TABLE) -> FloatArray:
    """The (J, L) weight matrix of a mapping table (rows in ``KINECT_V1`` order).

    Raises:
        ValueError: a Kinect joint has no row, a landmark name is unknown or a row's weights
            do not sum to 1.
    """
    missing = [j for j in KINECT_V1.joints if j not in table]
    if missing:
        raise ValueError(f"mapping table: no rows for Kinect joints {missing}")
    weights = np.zeros((KINECT_V1.num_joints, NUM_LANDMARKS))
    for j, joint in enumerate(KINECT_V1.joints):
        for name, weight in table[joint].items():
            if name not in BLAZEPOSE_LANDMARKS:
                raise ValueError(f"mapping table, row {joint}: unknown landmark {name!r}")
            weights[j, BLAZEPOSE_LANDMARKS.index(name)] = weight
    sums = weights.sum(axis=1)
    bad = np.flatnonzero(np.abs(sums - 1.0) > 1e-9)
    if bad.size:
        names = [KINECT_V1.joints[j] for j in bad]
        raise ValueError(f"mapping table: rows {names} do not sum to 1 (sums {sums[bad]})")
    weights.setflags(write=False)
    return weights


MAPPING_WEIGHTS: FloatArray = mapping_weights()


def joint_pixels(
    landmarks_uv_px: npt.ArrayLike, weights: FloatArray = MAPPING_WEIGHTS
) -> FloatArray:
    """(J, 2) Kinect joint pixels from (L, 2) landmark pixels (NaN spreads to its joints)."""
    uv = np.asarray(landmarks_uv_px, dtype=np.float64)
    if uv.shape != (weights.shape[1], 2):
        raise ValueError(f"landmarks_uv_px: expected shape ({weights.shape[1]}, 2), got {uv.shape}")
    contributes = np.asarray(weights != 0)
    nan = np.asarray(np.isnan(uv).any(axis=1))
    out: FloatArray = weights @ np.where(nan[:, None], 0.0, uv)
    out[(contributes & nan[None, :]).any(axis=1)] = np.nan
    return out


def joint_visibility(
    visibility: npt.ArrayLike, weights: FloatArray = MAPPING_WEIGHTS
) -> FloatArray:
    """(J,) per joint the weakest visibility among its landmarks, from (L,) visibilities."""
    vis = np.asarray(visibility, dtype=np.float64)
    if vis.shape != (weights.shape[1],):
        raise ValueError(f"visibility: expected shape ({weights.shape[1]},), got {vis.shape}")
    vis = np.where(np.isnan(vis), 0.0, vis)
    masked = np.where(weights != 0, vis[None, :], np.inf)
    out: FloatArray = masked.min(axis=1)
    return out


def visibility_to_state(
    visibility: npt.ArrayLike,
    tracked_min: float = TRACKED_MIN_VISIBILITY,
    inferred_min: float = INFERRED_MIN_VISIBILITY,
) -> StateArray:
    """(...,) uint8 TrackingState from visibilities (...,): TRACKED at >= ``tracked_min``,
    INFERRED at >= ``inferred_min``, else (and NaN) NOT_TRACKED."""
    if not 0.0 <= inferred_min <= tracked_min <= 1.0:
        raise ValueError(
            f"thresholds: expected 0 <= inferred_min <= tracked_min <= 1, got "
            f"{inferred_min} and {tracked_min}"
        )
    vis = np.asarray(visibility, dtype=np.float64)
    out = np.full(vis.shape, TrackingState.NOT_TRACKED, dtype=np.uint8)
    out[vis >= inferred_min] = TrackingState.INFERRED
    out[vis >= tracked_min] = TrackingState.TRACKED
    return out


def inside_image(uv_px: npt.ArrayLike, width_px: int, height_px: int) -> npt.NDArray[np.bool_]:
    """(N,) whether pixels (N, 2) lie on the image (pixel centres at integers)."""
    uv = np.asarray(uv_px, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        u_ok = (uv[:, 0] >= -0.5) & (uv[:, 0] < width_px - 0.5)
        v_ok = (uv[:, 1] >= -0.5) & (uv[:, 1] < height_px - 0.5)
    out: npt.NDArray[np.bool_] = u_ok & v_ok
    return out


@dataclass(frozen=True)
class Landmarks:
    """One image's BlazePose landmarks (L = 33, :data:`BLAZEPOSE_LANDMARKS` order).

    Attributes:
        uv_px: (L, 2) pixel coordinates (u right, v down; pixel centres at integers). They
            may lie off the image: BlazePose extrapolates cut-off limbs.
        visibility: (L,) the model's likelihood that the landmark is visible, 0..1.
        z_rel: (L,) the model's depth relative to the hips' midpoint, in the units of
            normalised x (image widths), smaller = nearer the camera; coarse.
        world_m: optional (L, 3) the model's metric 3D landmarks, origin between the hips,
            axes along the image's (x right, y down, z away from the camera); its relative
            depths (a few cm off) tell which joints the body hides from the camera.
        body_mask: optional (H, W) bool segmentation of the person, when the tracker was
            asked for it.
    """

    uv_px: FloatArray
    visibility: FloatArray
    z_rel: FloatArray
    world_m: FloatArray | None = None
    body_mask: npt.NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        shapes = {
            "uv_px": (self.uv_px.shape, (NUM_LANDMARKS, 2)),
            "visibility": (self.visibility.shape, (NUM_LANDMARKS,)),
            "z_rel": (self.z_rel.shape, (NUM_LANDMARKS,)),
        }
        if self.world_m is not None:
            shapes["world_m"] = (self.world_m.shape, (NUM_LANDMARKS, 3))
        for name, (got, expected) in shapes.items():
            if got != expected:
                raise ValueError(f"Landmarks.{name}: expected shape {expected}, got {got}")
