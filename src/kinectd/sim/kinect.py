"""A Kinect SDK v1 skeleton tracker, as a function of the true pose, the sensor's view and time.

What it reproduces (defaults in :class:`KinectNoise`, fitted to real NW-UCLA Kinect v1
skeletons where the data can tell; docs/realism.md, docs/simulator.md):

* tracked joints: the truth in the sensor frame plus a per-joint bias drawn once per sensor,
  a whole-skeleton offset, an offset shared by the pelvis block (HipCenter, Spine, hips), a
  vertical part of each hip, and an independent part per joint (steady pelvis and head,
  medium girdle and elbows, small hands and feet, large knees, the larger the more they are
  flexed). Every random part but the bias is temporally correlated: AR(1) with a correlation
  time, advanced by the true time between observations, so dropped frames work; an optional
  white part (``sigma_white_m``, off for Kinect v1) is drawn afresh every frame. Optionally
  (``surface_offset_m``) placed as the real tracker places them, a learned offset behind the
  body surface the sensor sees instead of on the capsule axis;
* occluded joints (the depth image at the joint's pixel shows a surface clearly in front of
  the joint's own body surface): INFERRED, with a larger error that is pulled part of the way
  toward the occluding surface, as the SDK's per-pixel body-part classifier does; the pull
  sets in (and lets go) with a short lag, not in one frame;
* joints outside the depth image or range: NOT_TRACKED, reported at a guess (the truth
  clamped into the viewing frustum, plus noise), as the SDK reports some position;
* the actor facing away (body forward more than 90 deg from the direction to the sensor):
  the SDK assumes every user faces it, so it returns the left/right-MIRRORED pose: each Left
  joint at its Right counterpart's position and vice versa, still TRACKED;
* near profile (70-110 deg): poorer tracking (more jitter, limbs more often INFERRED);
* fast motion: while a limb joint moves faster than ``fast_speed_m_s``, the limb's tracking
  fails at a rate per second: for a short burst the limb is INFERRED and its reported joints
  lag behind the truth, or (a fraction of the bursts) the whole skeleton is lost.

:class:`SimulatedTracker` is the stateful tracker of one sensor; :func:`kinect_skeleton` is
the stateless one-frame form (a fresh tracker per call). Shapes: J = 20 joints, L = 4 limbs,
H x W depth pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import invert_rigid, transform_points
from kinectd.sim.body import joint_parts, joint_radii_m
from kinectd.sim.motion import facing_angle_deg
from kinectd.sim.render import KINECT_V1_MAX_DEPTH_M, KINECT_V1_MIN_DEPTH_M
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1, mirror_permutation

FloatArray = npt.NDArray[np.float64]
StateArray = npt.NDArray[np.uint8]

_NUM_JOINTS = KINECT_V1.num_joints
# Which independent-jitter knob each joint uses (docs/realism.md: real bone-length stds put
# the pelvis joints and the head far steadier than the shoulder/hip girdle).
_NOISE_GROUP = {
    "HipCenter": "torso",
    "Spine": "torso",
    "Head": "torso",
    "ShoulderCenter": "girdle",
    "ShoulderLeft": "girdle",
    "ShoulderRight": "girdle",
    "HipLeft": "girdle",
    "HipRight": "girdle",
    "ElbowLeft": "limb",
    "ElbowRight": "limb",
    "KneeLeft": "knee",
    "KneeRight": "knee",
    "WristLeft": "extremity",
    "HandLeft": "extremity",
    "WristRight": "extremity",
    "HandRight": "extremity",
    "AnkleLeft": "extremity",
    "FootLeft": "extremity",
    "AnkleRight": "extremity",
    "FootRight": "extremity",
}
# Joints that the profile band never infers (the body's core stays visible from the side).
_TORSO = frozenset({"HipCenter", "Spine", "ShoulderCenter", "Head", "HipLeft", "HipRight"})
# The limbs whose tracking fails together on fast motion (reported slots, L = 4).
LIMBS: tuple[tuple[str, ...], ...] = (
    ("ElbowLeft", "WristLeft", "HandLeft"),
    ("ElbowRight", "WristRight", "HandRight"),
    ("KneeLeft", "AnkleLeft", "FootLeft"),
    ("KneeRight", "AnkleRight", "FootRight"),
)
_LIMB_INDEX = tuple(np.array([KINECT_V1.index(n) for n in limb]) for limb in LIMBS)
_KNEES = np.array([KINECT_V1.index("KneeLeft"), KINECT_V1.index("KneeRight")])
# The joints that move as one block (docs/realism.md: the real pelvis and hip bones hardly
# change length while the Spine-ShoulderCenter bone and the thighs change a lot).
_PELVIS = np.array([KINECT_V1.index(n) for n in ("HipCenter", "Spine", "HipLeft", "HipRight")])
_HIPS = np.array([KINECT_V1.index("HipLeft"), KINECT_V1.index("HipRight")])
_WORLD_UP = np.array([0.0, 1.0, 0.0])
_LEG_TRIPLES = (
    (KINECT_V1.index("HipLeft"), KINECT_V1.index("KneeLeft"), KINECT_V1.index("AnkleLeft")),
    (KINECT_V1.index("HipRight"), KINECT_V1.index("KneeRight"), KINECT_V1.index("AnkleRight")),
)


@dataclass(frozen=True)
class KinectNoise:
    """Knobs of the simulated Kinect skeleton tracker (per-axis sigmas in metres).

    "Fitted" knobs come from real NW-UCLA Kinect v1 skeletons (bench/realism.py,
    docs/realism.md); the others are guesses the data cannot tell.

    Attributes:
        sigma_torso_m: independent jitter of TRACKED HipCenter, Spine and Head (fitted).
        sigma_girdle_m: of ShoulderCenter, the shoulders and the hips (fitted).
        sigma_limb_m: of the elbows (fitted).
        sigma_knee_m: of a straight knee (fitted).
        sigma_knee_flexed_m: of a knee flexed 90 deg, linear in the flexion angle in between
            and beyond (fitted; the real data hardly reach 90 deg).
        sigma_extremity_m: of wrists, hands, ankles and feet (fitted).
        sigma_shared_m: a whole-skeleton offset shared by every joint (guess: it changes no
            bone length).
        sigma_pelvis_m: an offset shared by HipCenter, Spine and the hips, on top (fitted:
            changes the Spine-ShoulderCenter bone and the thighs, not the pelvis or hips).
        sigma_hip_vertical_m: extra jitter of each hip along the world vertical (fitted:
            lengthens and shortens the thigh, hardly the horizontal hip bone).
        sigma_bias_m: a constant per-joint offset drawn once per tracker, i.e. per sensor
            (fitted, loosely: the spread between sensors of mean bone lengths).
        sigma_white_m: white (independent every frame) jitter of every reported joint, on
            top of the correlated parts; 0 (the Kinect v1 default) draws nothing, so a
            tracker without it makes exactly the random draws it always made.
        correlation_time_s: time constant of the AR(1) (Ornstein-Uhlenbeck) processes behind
            every random part but the bias; 0 = white, independent frames (fitted: the
            real bone-length variogram).
        placement_lag_s: time constant with which a joint's noise-free placement (the truth,
            the occluder-pulled point, the frustum guess) follows a change of state; 0 = it
            jumps at once (guess, short enough to keep the real temporal correlation).
        sigma_inferred_m: per-axis error of INFERRED joints, in place of their independent
            part (guess).
        sigma_not_tracked_m: per-axis error of the guess reported for NOT_TRACKED joints.
        occlusion_margin_m: a joint is occluded when its pixel's depth is nearer than the
            joint's own surface (joint depth minus its body radius) by more than this.
        occluder_pull: fraction of the way an occluded joint is pulled toward the occluding
            surface point at its pixel.
        mirror_angle_deg: beyond this angle between the body forward and the horizontal
            direction from the body to the sensor the skeleton comes back mirrored.
        profile_band_deg: (low, high) angles counted as a profile view.
        profile_sigma_scale: independent-jitter multiplier in the profile band.
        profile_inferred_prob: chance that a limb joint is INFERRED in the profile band.
        min_depth_m, max_depth_m: the depth range in which joints can be tracked.
        min_visible_joints: the tracker reports a skeleton only when at least this many
            joints project inside the image and range (see :func:`tracks_body`).
        predict_outside_image: False (Kinect v1): a joint outside the depth image is
            NOT_TRACKED at a frustum guess. True (Azure Kinect): only a joint out of the depth
            range is NOT_TRACKED (the SDK's confidence NONE); one outside the image but in
            range is INFERRED (confidence LOW) at the truth plus ``sigma_inferred_m``, as the
            Body Tracking SDK's network completes a body cut by the image border.
        surface_offset_m: None (default) reports tracked joints at the true joint centres
            (on the capsule axes). A number (metres, >= 0; the SDK's learned offset is about
            0.039, Shotton et al. 2011) places each TRACKED joint, before its jitter, as the
            real tracker does: on the ray from the sensor through the true joint, at the
            body surface that the noise-free depth image shows at the joint's pixel (when
            that pixel shows one of the joint's own parts, in range; else at the truth),
            pushed this far further along the ray, but never deeper (z) than the true
            joint's depth plus its body radius (:func:`kinectd.sim.body.joint_radii_m`).
            Thick parts are thus reported nearer the sensor than their axis. INFERRED and
            NOT_TRACKED joints are unaffected.
        fast_speed_m_s: a limb whose fastest joint (true speed between two observations)
            exceeds this may fail (guess).
        burst_rate_per_s: failures per second of such fast motion, per limb (guess, modest).
        burst_duration_s: (min, max) of a failure's uniform duration (guess).
        burst_lag_s: during a limb failure the reported limb follows what it would report
            otherwise with this time constant (0 = no lag, only the INFERRED state).
        skeleton_loss_prob: fraction of the failures that lose the whole skeleton for their
            duration: ``skeleton_valid`` False, every joint NOT_TRACKED (guess, modest).
        max_bodies: how many skeletons the sensor's tracker follows at once (Kinect v1 SDK:
            2 fully tracked users; Azure Body Tracking: 6 here). With more people in view the
            nearest win (only used by scenes with several actors).
        lost_occluded_fraction: a body with more than this fraction of its J joints hidden
            behind ANOTHER actor is lost by the sensor (guess; several actors only).
    """

    sigma_torso_m: float = 0.003
    sigma_girdle_m: float = 0.016
    sigma_limb_m: float = 0.025
    sigma_knee_m: float = 0.041
    sigma_knee_flexed_m: float = 0.11
    sigma_extremity_m: float = 0.0125
    sigma_shared_m: float = 0.008
    sigma_pelvis_m: float = 0.0175
    sigma_hip_vertical_m: float = 0.008
    sigma_bias_m: float = 0.004
    sigma_white_m: float = 0.0
    correlation_time_s: float = 0.33
    placement_lag_s: float = 0.1
    sigma_inferred_m: float = 0.04
    sigma_not_tracked_m: float = 0.06
    occlusion_margin_m: float = 0.1
    occluder_pull: float = 0.5
    mirror_angle_deg: float = 90.0
    profile_band_deg: tuple[float, float] = (70.0, 110.0)
    profile_sigma_scale: float = 2.0
    profile_inferred_prob: float = 0.25
    min_depth_m: float = KINECT_V1_MIN_DEPTH_M
    max_depth_m: float = KINECT_V1_MAX_DEPTH_M
    min_visible_joints: int = 10
    predict_outside_image: bool = False
    surface_offset_m: float | None = None
    fast_speed_m_s: float = 2.5
    burst_rate_per_s: float = 0.5
    burst_duration_s: tuple[float, float] = (0.1, 0.3)
    burst_lag_s: float = 0.1
    skeleton_loss_prob: float = 0.1
    max_bodies: int = 2
    lost_occluded_fraction: float = 0.6

    def __post_init__(self) -> None:
        non_negative = (
            "sigma_torso_m",
            "sigma_girdle_m",
            "sigma_limb_m",
            "sigma_knee_m",
            "sigma_knee_flexed_m",
            "sigma_extremity_m",
            "sigma_shared_m",
            "sigma_pelvis_m",
            "sigma_hip_vertical_m",
            "sigma_bias_m",
            "sigma_white_m",
            "correlation_time_s",
            "placement_lag_s",
            "sigma_inferred_m",
            "sigma_not_tracked_m",
            "occlusion_margin_m",
            "profile_sigma_scale",
            "burst_rate_per_s",
            "burst_lag_s",
        )
        for key in non_negative:
            value = getattr(self, key)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"{key}: expected a number >= 0, got {value!r}")
        if (
            not isinstance(self.max_bodies, int)
            or isinstance(self.max_bodies, bool)
            or self.max_bodies < 1
        ):
            raise ValueError(f"max_bodies: expected a whole number >= 1, got {self.max_bodies!r}")
        for key in (
            "occluder_pull",
            "profile_inferred_prob",
            "skeleton_loss_prob",
            "lost_occluded_fraction",
        ):
            if not 0.0 <= getattr(self, key) <= 1.0:
                raise ValueError(f"{key}: expected a number in [0, 1], got {getattr(self, key)!r}")
        if self.surface_offset_m is not None and not (
            np.isfinite(self.surface_offset_m) and self.surface_offset_m >= 0.0
        ):
            raise ValueError(
                f"surface_offset_m: expected None or a number >= 0, got {self.surface_offset_m!r}"
            )
        low, high = self.profile_band_deg
        if not 0.0 <= low <= high <= 180.0:
            raise ValueError(
                f"profile_band_deg: expected 0 <= low <= high <= 180, got {self.profile_band_deg!r}"
            )
        if not 0.0 < self.min_depth_m < self.max_depth_m:
            raise ValueError(
                "min_depth_m, max_depth_m: expected 0 < min < max, "
                f"got {self.min_depth_m!r}, {self.max_depth_m!r}"
            )
        if not self.fast_speed_m_s > 0.0:
            raise ValueError(f"fast_speed_m_s: expected a number > 0, got {self.fast_speed_m_s!r}")
        shortest, longest = self.burst_duration_s
        if not 0.0 < shortest <= longest < math.inf:
            raise ValueError(
                f"burst_duration_s: expected 0 < min <= max, got {self.burst_duration_s!r}"
            )

    def without_jitter(self) -> KinectNoise:
        """The same tracker with every random error off (all ``sigma_*`` knobs 0 and no
        random INFERRED limbs in profile): positions are the deterministic model plus
        whatever failure bursts ``burst_rate_per_s`` still starts."""
        zeroed: dict[str, Any] = {f.name: 0.0 for f in fields(self) if f.name.startswith("sigma_")}
        return replace(self, profile_inferred_prob=0.0, **zeroed)

    def joint_sigmas_m(self) -> FloatArray:
        """(J,) per-axis independent jitter of each tracked joint, knees straight."""
        by_group = {
            "torso": self.sigma_torso_m,
            "girdle": self.sigma_girdle_m,
            "limb": self.sigma_limb_m,
            "knee": self.sigma_knee_m,
            "extremity": self.sigma_extremity_m,
        }
        return np.array([by_group[_NOISE_GROUP[name]] for name in KINECT_V1.joints])

    def knee_sigma_m(self, flexion_rad: npt.ArrayLike) -> FloatArray:
        """Independent per-axis jitter of knees flexed by these angles (rad, 0 = straight)."""
        slope = (self.sigma_knee_flexed_m - self.sigma_knee_m) / (0.5 * math.pi)
        out: FloatArray = np.maximum(
            self.sigma_knee_m + slope * np.asarray(flexion_rad, dtype=np.float64), 0.0
        )
        return out


def knee_flexion_rad(joints_m: npt.ArrayLike) -> FloatArray:
    """(2,) flexion of the left and right knee (rad): the angle between thigh and shin, 0 straight.

    ``joints_m`` is one (J, 3) skeleton in any frame; an angle is 0 where a bone has no length.
    """
    p = np.asarray(joints_m, dtype=np.float64)
    out = np.zeros(2)
    for side, (hip, knee, ankle) in enumerate(_LEG_TRIPLES):
        thigh, shin = p[knee] - p[hip], p[ankle] - p[knee]
        norms = float(np.linalg.norm(thigh) * np.linalg.norm(shin))
        if norms > 0.0:
            out[side] = math.acos(float(np.clip(np.dot(thigh, shin) / norms, -1.0, 1.0)))
    return out


def _in_view(
    uv: FloatArray, z: FloatArray, width: int, height: int, params: KinectNoise
) -> npt.NDArray[np.bool_]:
    inside = (
        (uv[:, 0] >= 0.0)
        & (uv[:, 0] <= width - 1.0)
        & (uv[:, 1] >= 0.0)
        & (uv[:, 1] <= height - 1.0)
    )
    return (
        np.isfinite(uv).all(axis=1) & inside & (z >= params.min_depth_m) & (z <= params.max_depth_m)
    )


def _occlusion(
    truth_m: FloatArray,
    pixels: npt.NDArray[np.intp],
    visible: npt.NDArray[np.bool_],
    depth_mm: npt.NDArray[np.uint16],
    labels: npt.NDArray[np.int16],
    *,
    params: KinectNoise,
) -> tuple[npt.NDArray[np.bool_], FloatArray]:
    """Per joint (J,): occluded?, and the depth (m) of the surface at its pixel (0 = none)."""
    u, v = pixels[:, 0], pixels[:, 1]
    seen_mm = np.where(visible, depth_mm[v, u], 0).astype(np.float64)
    seen_label = np.where(visible, labels[v, u], -1)
    own = np.array([int(seen_label[j]) in parts for j, parts in enumerate(joint_parts())])
    own_surface_m = truth_m[:, 2] - joint_radii_m()
    seen_m = seen_mm / 1000.0
    occluded = visible & (seen_mm > 0) & ~own & (seen_m < own_surface_m - params.occlusion_margin_m)
    return occluded, seen_m


def occluded_joints(
    joints_world_m: npt.ArrayLike,
    calibration: SensorCalibration,
    depth_mm: npt.NDArray[np.uint16],
    labels: npt.NDArray[np.int16],
    params: KinectNoise = KinectNoise(),
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.intp]]:
    """Which joints (J,) the tracker's occlusion test calls occluded, and their pixels (J, 2).

    The same test :class:`SimulatedTracker` applies (the noise-free ``depth_mm`` (H, W) shows
    a surface clearly in front of the joint's own surface, and ``labels`` (H, W) there names
    none of the joint's own parts), without any randomness; pixels are (u, v), (0, 0) for
    joints out of view (never occluded).
    """
    joints_world = _check_inputs(joints_world_m, calibration, depth_mm, labels)
    intr = calibration.depth
    truth = transform_points(invert_rigid(calibration.world_from_sensor), joints_world)
    uv, z = intr.project(truth)
    visible = _in_view(uv, z, intr.width_px, intr.height_px, params)
    pixels = np.zeros((truth.shape[0], 2), dtype=np.intp)
    pixels[visible] = np.rint(uv[visible]).astype(np.intp)
    occluded, _ = _occlusion(truth, pixels, visible, depth_mm, labels, params=params)
    return occluded, pixels


def _surface_placement(
    truth_m: FloatArray,
    pixels: npt.NDArray[np.intp],
    visible: npt.NDArray[np.bool_],
    seen_m: FloatArray,
    labels: npt.NDArray[np.int16],
    offset_m: float,
) -> FloatArray:
    """(J, 3) joints (sensor frame, m) placed offset_m behind their own seen surface.

    The surface is read from the noise-free depth at the joint's (rounded) pixel, taken on
    the exact ray through the true joint: within one pixel this is the surface the tracker's
    per-pixel classifier votes from. Joints whose pixel shows no own part, or no reading,
    keep the truth.
    """
    u, v = pixels[:, 0], pixels[:, 1]
    seen_label = np.where(visible, labels[v, u], -1)
    own = np.array([int(seen_label[j]) in parts for j, parts in enumerate(joint_parts())])
    use = visible & own & (seen_m > 0.0)
    out = truth_m.copy()
    if not use.any():
        return out
    t = truth_m[use]
    z_true = t[:, 2]
    # Depth is z, so an offset s along the unit ray deepens z by s * (z / range).
    dz = offset_m * z_true / np.linalg.norm(t, axis=1)
    z = np.minimum(seen_m[use] + dz, z_true + joint_radii_m()[use])
    out[use] = t * (z / z_true)[:, None]
    return out


def _frustum_guess(
    points_m: FloatArray, calibration: SensorCalibration, params: KinectNoise
) -> FloatArray:
    """Points (N, 3) pulled into the depth camera's frustum: depth and pixel clamped."""
    intr = calibration.depth
    z = np.clip(points_m[:, 2], params.min_depth_m, params.max_depth_m)
    uv, _ = intr.project(np.column_stack([points_m[:, :2], np.maximum(points_m[:, 2], 1e-3)]))
    u = np.clip(uv[:, 0], 0.0, intr.width_px - 1.0)
    v = np.clip(uv[:, 1], 0.0, intr.height_px - 1.0)
    out: FloatArray = intr.backproject(u, v, z)
    return out


@dataclass(frozen=True)
class _View:
    """What the sensor makes of the true pose before any noise, per TRUE joint (J,).

    ``truth_m`` (J, 3) is the truth in the sensor frame; ``base_m`` (J, 3) the noise-free
    report: the (placed) truth for TRACKED joints, the truth for profile-INFERRED ones, the
    occluder-pulled point for occluded ones, the frustum guess for NOT_TRACKED ones.
    """

    truth_m: FloatArray
    base_m: FloatArray
    states: StateArray
    profile: bool
    mirrored: bool


def _view(
    joints_world: FloatArray,
    calibration: SensorCalibration,
    depth_mm: npt.NDArray[np.uint16],
    labels: npt.NDArray[np.int16],
    params: KinectNoise,
    coins: FloatArray,
) -> _View:
    """Visibility, occlusion, profile and mirroring of one frame; ``coins`` (J,) in [0, 1)."""
    intr = calibration.depth
    truth = transform_points(invert_rigid(calibration.world_from_sensor), joints_world)
    uv, z = intr.project(truth)
    visible = _in_view(uv, z, intr.width_px, intr.height_px, params)
    pixels = np.zeros((truth.shape[0], 2), dtype=np.intp)
    pixels[visible] = np.rint(uv[visible]).astype(np.intp)
    occluded, seen_m = _occlusion(truth, pixels, visible, depth_mm, labels, params=params)
    angle = facing_angle_deg(joints_world, calibration.position_m)
    profile = params.profile_band_deg[0] <= angle <= params.profile_band_deg[1]
    base = (
        truth
        if params.surface_offset_m is None
        else _surface_placement(truth, pixels, visible, seen_m, labels, params.surface_offset_m)
    ).copy()
    states = np.full(truth.shape[0], TrackingState.TRACKED, dtype=np.uint8)

    limb = np.array([name not in _TORSO for name in KINECT_V1.joints])
    weak = visible & ~occluded & limb & profile & (coins < params.profile_inferred_prob)
    base[weak] = truth[weak]
    states[weak] = TrackingState.INFERRED
    if occluded.any():
        occluder = intr.backproject(pixels[occluded, 0], pixels[occluded, 1], seen_m[occluded])
        base[occluded] = truth[occluded] + params.occluder_pull * (occluder - truth[occluded])
        states[occluded] = TrackingState.INFERRED
    hidden = ~visible
    if params.predict_outside_image:
        # In range but outside the image: the body model completes the joint (low confidence).
        predicted = hidden & (z >= params.min_depth_m) & (z <= params.max_depth_m)
        base[predicted] = truth[predicted]
        states[predicted] = TrackingState.INFERRED
        hidden &= ~predicted
    if hidden.any():
        base[hidden] = _frustum_guess(truth[hidden], calibration, params)
        states[hidden] = TrackingState.NOT_TRACKED
    return _View(truth, base, states, profile, bool(angle > params.mirror_angle_deg))


def _check_inputs(
    joints_world_m: npt.ArrayLike,
    calibration: SensorCalibration,
    depth_mm: npt.NDArray[np.uint16],
    labels: npt.NDArray[np.int16],
) -> FloatArray:
    joints_world = np.asarray(joints_world_m, dtype=np.float64)
    if joints_world.shape != (_NUM_JOINTS, 3):
        raise ValueError(
            f"joints_world_m: expected shape ({_NUM_JOINTS}, 3), got {joints_world.shape}"
        )
    intr = calibration.depth
    if depth_mm.shape != (intr.height_px, intr.width_px) or labels.shape != depth_mm.shape:
        raise ValueError(
            f"depth_mm, labels: expected ({intr.height_px}, {intr.width_px}) images, "
            f"got {depth_mm.shape} and {labels.shape}"
        )
    return joints_world


def _ar_coefficient(dt_s: float | None, correlation_time_s: float) -> float:
    """AR(1) coefficient over dt_s: exp(-dt / tau); 0 (a fresh draw) on the first frame."""
    if dt_s is None:
        return 0.0
    if dt_s == 0.0:
        return 1.0  # the same instant observed again: the same noise
    if correlation_time_s == 0.0:
        return 0.0
    return math.exp(-dt_s / correlation_time_s)


class SimulatedTracker:
    """One sensor's stateful Kinect skeleton tracker (see the module docstring).

    It keeps, between :meth:`observe` calls: the per-joint bias (drawn here, once); the
    unit-variance AR(1) states of the whole-skeleton and pelvis offsets (2, 3), of the hips'
    vertical parts (2,) and of each reported joint's own error (J, 3; scaled by the joint's
    state: tracked, INFERRED or NOT_TRACKED sigma); each reported joint's lagged noise-free
    placement relative to its truth (J, 3); the previous observation's time, true pose and
    report (for speeds and the lag of failing limbs); and the failure bursts in progress.
    Every random number comes from ``rng``, a fixed number per call, so a seed fixes the
    output.

    Attributes:
        params: the tracker's knobs.
        bursts_started: limb failures started so far (statistics for benchmarks).
        losses_started: whole-skeleton losses started so far.
    """

    def __init__(self, params: KinectNoise, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._bias_m = rng.normal(size=(_NUM_JOINTS, 3)) * params.sigma_bias_m
        self._shared = np.zeros((2, 3))  # whole skeleton, pelvis block
        self._jitter = np.zeros((_NUM_JOINTS, 3))
        self._hip_vertical = np.zeros(2)
        self._offset_m: FloatArray | None = None
        self._time_s: float | None = None
        self._truth_world_m: FloatArray | None = None
        self._report_m: FloatArray | None = None
        self._burst_until_s = np.full(len(LIMBS), -math.inf)
        self._loss_until_s = -math.inf
        self.bursts_started = 0
        self.losses_started = 0

    def observe(
        self,
        joints_world_m: npt.ArrayLike,
        calibration: SensorCalibration,
        depth_mm: npt.NDArray[np.uint16],
        labels: npt.NDArray[np.int16],
        time_s: float,
    ) -> tuple[FloatArray, StateArray, bool]:
        """The skeleton at true time ``time_s`` (s, never decreasing between calls).

        ``joints_world_m`` is the true pose (J, 3) in the world (m); ``depth_mm`` and
        ``labels`` are the sensor's noise-free depth and body-part label images (H, W,
        :func:`kinectd.sim.render.render_depth_labels`); they decide occlusion.

        Returns:
            joints (J, 3) in the sensor frame (m), states (J,) uint8 ``TrackingState`` and
            skeleton_valid: False during a skeleton loss or when too few joints are in view.
        """
        joints_world = _check_inputs(joints_world_m, calibration, depth_mm, labels)
        now_s = float(time_s)
        dt_s = self._elapsed_s(now_s)
        p = self.params
        innovations = self._rng.normal(size=(_NUM_JOINTS + 3, 3))
        coins = self._rng.random(_NUM_JOINTS)
        burst_draws = self._rng.random((len(LIMBS), 3))
        self._advance(_ar_coefficient(dt_s, p.correlation_time_s), innovations)

        view = _view(joints_world, calibration, depth_mm, labels, p, coins)
        sigma = p.joint_sigmas_m()
        sigma[_KNEES] = p.knee_sigma_m(knee_flexion_rad(joints_world))
        if view.profile:
            sigma = sigma * p.profile_sigma_scale
        # Noise belongs to the reported slots; mirroring moves each true joint's placement,
        # state and sigma into the slot that reports it.
        perm = mirror_permutation() if view.mirrored else np.arange(_NUM_JOINTS)
        states = view.states[perm]
        truth = view.truth_m[perm]
        offset = self._placement_offset_m(view.base_m[perm] - truth, dt_s)
        up = invert_rigid(calibration.world_from_sensor)[:3, :3] @ _WORLD_UP
        report = truth + offset + self._noise(states, sigma[perm], up)
        if p.sigma_white_m > 0.0:
            report += p.sigma_white_m * self._rng.normal(size=(_NUM_JOINTS, 3))

        speeds_m_s = self._speeds_m_s(joints_world, dt_s)[perm]
        self._start_bursts(speeds_m_s, dt_s, now_s, burst_draws)
        report, states = self._apply_bursts(report, states, dt_s, now_s)
        lost = now_s < self._loss_until_s
        if lost:
            states[:] = TrackingState.NOT_TRACKED
        self._time_s, self._truth_world_m, self._report_m = now_s, joints_world, report
        return report.copy(), states, (not lost) and tracks_body(states, p)

    def _elapsed_s(self, time_s: float) -> float | None:
        if not math.isfinite(time_s):
            raise ValueError(f"time_s: expected a finite time, got {time_s!r}")
        if self._time_s is None:
            return None
        if not time_s >= self._time_s:
            raise ValueError(
                f"time_s: expected >= the previous observation's {self._time_s!r}, got {time_s!r}"
            )
        return time_s - self._time_s

    def _advance(self, phi: float, innovations: FloatArray) -> None:
        """One AR(1) step of the unit-variance states: x = phi x + sqrt(1 - phi^2) e."""
        fresh = math.sqrt(max(0.0, 1.0 - phi * phi))
        self._shared = phi * self._shared + fresh * innovations[:2]
        self._jitter = phi * self._jitter + fresh * innovations[2 : 2 + _NUM_JOINTS]
        self._hip_vertical = phi * self._hip_vertical + fresh * innovations[-1, :2]

    def _placement_offset_m(self, target_m: FloatArray, dt_s: float | None) -> FloatArray:
        """(J, 3) lagged placement relative to the truth: follows ``target_m`` (the view's
        placement minus the truth) with time constant ``placement_lag_s``, so a joint that
        turns INFERRED glides toward its occluder instead of jumping (and back)."""
        lag_s = self.params.placement_lag_s
        if self._offset_m is None or dt_s is None or lag_s == 0.0:
            self._offset_m = target_m
        else:
            follow = 1.0 - math.exp(-dt_s / lag_s)
            self._offset_m = self._offset_m + follow * (target_m - self._offset_m)
        return self._offset_m

    def _noise(self, states: StateArray, sigma_m: FloatArray, up: FloatArray) -> FloatArray:
        """(J, 3) noise of the reported slots: bias + shared (+ pelvis, + hips along ``up``,
        the world vertical in the sensor frame) + the own part, whose sigma follows the state
        (one process per joint: a state change rescales it, no jump)."""
        p = self.params
        common = self._bias_m + p.sigma_shared_m * self._shared[0]
        common[_PELVIS] += p.sigma_pelvis_m * self._shared[1]
        common[_HIPS] += p.sigma_hip_vertical_m * self._hip_vertical[:, None] * up
        own = np.where(
            states == TrackingState.TRACKED,
            sigma_m,
            np.where(states == TrackingState.INFERRED, p.sigma_inferred_m, p.sigma_not_tracked_m),
        )
        out: FloatArray = common + self._jitter * own[:, None]
        return out

    def _speeds_m_s(self, joints_world: FloatArray, dt_s: float | None) -> FloatArray:
        """(J,) true speed of each joint since the previous observation (0 when unknown)."""
        if dt_s is None or dt_s <= 0.0 or self._truth_world_m is None:
            return np.zeros(_NUM_JOINTS)
        out: FloatArray = np.linalg.norm(joints_world - self._truth_world_m, axis=1) / dt_s
        return out

    def _start_bursts(
        self, speeds_m_s: FloatArray, dt_s: float | None, time_s: float, draws: FloatArray
    ) -> None:
        """Start failures of fast limbs; ``draws`` (L, 3): hazard, duration, loss coins.

        Only a limb tracked normally at the previous observation can fail, so two bursts are
        always separated by at least one good frame and each lasts at most its duration.
        """
        p = self.params
        if dt_s is None or dt_s <= 0.0 or self._time_s is None:
            return
        if self._loss_until_s > self._time_s:
            return
        hazard = 1.0 - math.exp(-p.burst_rate_per_s * dt_s)
        shortest, longest = p.burst_duration_s
        for limb, joints in enumerate(_LIMB_INDEX):
            if self._burst_until_s[limb] > self._time_s:
                continue
            if speeds_m_s[joints].max() <= p.fast_speed_m_s or draws[limb, 0] >= hazard:
                continue
            until = time_s + shortest + (longest - shortest) * draws[limb, 1]
            if draws[limb, 2] < p.skeleton_loss_prob:
                self._loss_until_s = until
                self.losses_started += 1
                return
            self._burst_until_s[limb] = until
            self.bursts_started += 1

    def _apply_bursts(
        self, report: FloatArray, states: StateArray, dt_s: float | None, time_s: float
    ) -> tuple[FloatArray, StateArray]:
        """Failing limbs: INFERRED (NOT_TRACKED stays), lagging behind the would-be report."""
        if self._report_m is None or dt_s is None:
            return report, states
        lag_s = self.params.burst_lag_s
        follow = 1.0 if lag_s == 0.0 else 1.0 - math.exp(-dt_s / lag_s)
        for limb, joints in enumerate(_LIMB_INDEX):
            if time_s >= self._burst_until_s[limb]:
                continue
            previous = self._report_m[joints]
            report[joints] = previous + follow * (report[joints] - previous)
            tracked = states[joints] == TrackingState.TRACKED
            states[joints[tracked]] = TrackingState.INFERRED
        return report, states


def kinect_skeleton(
    joints_world_m: npt.ArrayLike,
    calibration: SensorCalibration,
    depth_mm: npt.NDArray[np.uint16],
    labels: npt.NDArray[np.int16],
    rng: np.random.Generator,
    *,
    params: KinectNoise = KinectNoise(),
) -> tuple[FloatArray, StateArray]:
    """One sensor's skeleton from a fresh tracker: joints (J, 3) in its frame (m), states (J,).

    Stateless: every call draws a new bias and starts the correlated noise from its
    stationary distribution, so consecutive calls are independent (no failure bursts, which
    need motion between observations). Use :class:`SimulatedTracker` for sequences.
    """
    joints, states, _ = SimulatedTracker(params, rng).observe(
        joints_world_m, calibration, depth_mm, labels, 0.0
    )
    return joints, states


def tracks_body(states: npt.NDArray[np.uint8], params: KinectNoise = KinectNoise()) -> bool:
    """Whether the tracker would report this skeleton at all: enough joints in view."""
    return int(np.count_nonzero(states != TrackingState.NOT_TRACKED)) >= params.min_visible_joints
