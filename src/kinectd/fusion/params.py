"""Fusion parameters: frozen dataclasses with defaults, validated on construction.

``config.toml``'s ``[fusion]`` table maps onto :class:`FusionParams` key for key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from kinectd.validation import ParamError, check_range


class FusionMode(Enum):
    """How the unified joint is made from the candidates."""

    SELECT = "select"  # the paper: each joint taken from one sensor (exact DP optimum)
    BLEND = "blend"  # weighted mean of the inlier candidates, weights from DP min-marginals
    SOLVE = "solve"  # a rigid skeleton fitted to the weighted candidates, with a motion prior


class FacingDetector(Enum):
    """How the fusion decides which sensors the actor faces."""

    FACE = "face"  # Viola-Jones faces near the projected head, with hysteresis (the paper)
    GEOMETRIC = "geometric"  # consensus heading from all sensors' torsos, no RGB needed
    BOTH = "both"  # geometric heading, with detected faces as evidence for its sign


class FaceDetectorKind(Enum):
    """Which face detector the FACE and BOTH facing detectors use (docs/tracker.md,
    "Face detectors")."""

    HAAR = "haar"  # OpenCV's Viola-Jones cascades, frontal + profile (the paper)
    BLAZEFACE = "blazeface"  # MediaPipe's BlazeFace (the optional ``tracker`` extra)


class TemporalReference(Enum):
    """What the temporal term compares a candidate with (the paper allows both readings)."""

    UNIFIED = "unified"  # the previous unified joint
    SENSOR = "sensor"  # the same sensor's previous joint


class NormalCloud(Enum):
    """Which points a candidate's normal is fitted to."""

    MERGED = "merged"  # the paper: nearest points of all sensors' merged cloud
    OWN = "own"  # nearest points of the candidate's own sensor's depth image


class OutputFilter(Enum):
    NONE = "none"
    ONE_EURO = "one_euro"


class PersonsMode(Enum):
    """How many performers the fusion follows (``[fusion] persons``)."""

    ONE = "one"  # each sensor's primary body, one unified skeleton without a person id
    MANY = "many"  # every body, assigned to persons (kinectd.persons): one skeleton each


@dataclass(frozen=True)
class Weights:
    """f = alpha * Phi + beta * Psi + gamma * Omega (paper, Eq. 1)."""

    alpha: float = 0.46
    beta: float = 0.33
    gamma: float = 0.21

    def __post_init__(self) -> None:
        for key in ("alpha", "beta", "gamma"):
            check_range(key, getattr(self, key), low=0.0)
        if self.alpha + self.beta + self.gamma <= 0.0:
            raise ParamError(
                "alpha", "weights whose sum is > 0", (self.alpha, self.beta, self.gamma)
            )


@dataclass(frozen=True)
class FacingParams:
    """Which sensors take part (see docs/fusion.md, "Facing sensors")."""

    detector: FacingDetector = FacingDetector.BOTH
    # The face detector behind "face" and "both" (built by kinectd.services.face_detectors).
    face_detector: FaceDetectorKind = FaceDetectorKind.HAAR
    # A sensor is facing when the actor's heading is within this angle of the direction
    # from the actor to the sensor (90 = anything in front of the actor's shoulders).
    max_angle_deg: float = 95.0
    # A sensor that faced in the previous frame stays until the angle exceeds max + this.
    hysteresis_deg: float = 15.0
    # A sensor whose own torso direction is further than this from the consensus heading
    # returned a mirrored (back-facing) skeleton and is excluded whatever the angle says.
    mirror_angle_deg: float = 90.0
    # A sensor that had a face stays facing through this many consecutive missed detections.
    face_miss_frames: int = 6
    # Search each sensor's RGB for a face at most this often and reuse the result in
    # between (0 = every frame set). The face test is smoothed over face_miss_frames anyway;
    # every 100 ms cuts the fusion's largest cost by two thirds.
    face_period_ms: float = 100.0
    # Face width used to derive the search window and the detector's size bounds.
    face_width_m: float = 0.15
    # Detections narrower than min_size_ratio or wider than max_size_ratio times the
    # expected face width at the head's depth are rejected as false positives.
    min_size_ratio: float = 0.7
    max_size_ratio: float = 1.4
    # Half-size of the search region around the projected head, in expected face widths.
    search_radius_faces: float = 1.0
    # The region is upscaled so that the expected face spans at least this many pixels:
    # the cascades miss faces under ~50 px (a head at 2.5 m is ~35 px in Kinect v1 RGB).
    min_face_px: int = 48

    def __post_init__(self) -> None:
        check_range("max_angle_deg", self.max_angle_deg, low=0.0, high=180.0, low_open=True)
        check_range("hysteresis_deg", self.hysteresis_deg, low=0.0, high=90.0)
        check_range("mirror_angle_deg", self.mirror_angle_deg, low=0.0, high=180.0, low_open=True)
        check_range("face_miss_frames", self.face_miss_frames, low=0)
        check_range("face_period_ms", self.face_period_ms, low=0.0, high=1000.0)
        check_range("face_width_m", self.face_width_m, low=0.0, low_open=True, high=1.0)
        check_range("min_size_ratio", self.min_size_ratio, low=0.0, low_open=True)
        if self.max_size_ratio <= self.min_size_ratio:
            raise ParamError(
                "max_size_ratio",
                f"a number > min_size_ratio ({self.min_size_ratio})",
                self.max_size_ratio,
            )
        check_range("search_radius_faces", self.search_radius_faces, low=0.5)
        check_range("min_face_px", self.min_face_px, low=16, high=256)


@dataclass(frozen=True)
class NormalParams:
    """Per-candidate surface normals and the occlusion test (Phi and O)."""

    # Points in the plane fit (the paper's "nearest 20 points of the merged cloud").
    neighbours: int = 20
    # Whose points: the candidate's own sensor's only (computed in the capture process, the
    # features of protocol 1.3) or the merged cloud of all sensors (the paper: the fusion
    # then needs every depth image). Own measured as accurate (docs/fusion.md).
    cloud: NormalCloud = NormalCloud.OWN
    # Side of the square window gathered around the joint's projection in each depth image.
    window_px: int = 7
    # O = 2 when the depth image at the projected joint is nearer than the joint by more
    # than this (a Kinect joint sits a few cm inside the body, behind the surface it sees).
    occlusion_tolerance_m: float = 0.15
    # Gathered points further than this from the joint are not its neighbours (a Kinect
    # joint sits inside the body, a few cm to ~15 cm behind the surface).
    max_distance_m: float = 0.25
    # The nearest points of the merged cloud can come from several sides of a limb; a fit
    # whose surface variation (0 = plane, 1/3 = blob) exceeds this has no meaningful normal
    # and the candidate falls back to a skeleton-geometry normal.
    max_surface_variation: float = 0.02

    def __post_init__(self) -> None:
        check_range("neighbours", self.neighbours, low=3, high=256)
        check_range("max_distance_m", self.max_distance_m, low=0.0, low_open=True)
        check_range("max_surface_variation", self.max_surface_variation, low=0.0, high=1.0)
        check_range("window_px", self.window_px, low=3, high=31)
        if self.window_px % 2 != 1:
            raise ParamError("window_px", "an odd number of pixels", self.window_px)
        if self.window_px**2 < self.neighbours:
            raise ParamError(
                "window_px",
                f"a window with at least neighbours={self.neighbours} pixels",
                self.window_px,
            )
        check_range("occlusion_tolerance_m", self.occlusion_tolerance_m, low=0.0, low_open=True)


@dataclass(frozen=True)
class BoneLengthParams:
    """Ideal bone lengths for Psi: estimated from the first frames, or from a profile file."""

    # Frame sets whose tracked bones (both ends tracked, facing sensors) feed the estimate.
    warmup_frames: int = 90
    # A bone contributes to Psi only once it has this many samples.
    min_samples: int = 5
    # Actor profile (TOML, bone name -> metres); empty: estimate automatically.
    profile: str = ""
    # solve mode: pool left and right bones (one length per pair, symmetric torso).
    symmetric: bool = True
    # solve mode: after the warm-up, move the lengths towards the estimate over everything
    # seen so far at most this fast (0 = frozen after the warm-up).
    refine_rate_mm_s: float = 0.0

    def __post_init__(self) -> None:
        check_range("warmup_frames", self.warmup_frames, low=1)
        check_range("min_samples", self.min_samples, low=1)
        check_range("refine_rate_mm_s", self.refine_rate_mm_s, low=0.0, high=100.0)


@dataclass(frozen=True)
class BlendParams:
    """``blend`` mode: each joint from all inlier candidates."""

    # Softmin temperature over the candidates' min-marginal costs (cost units of f).
    temperature: float = 1.0
    # Candidates further than this from the best candidate are outliers.
    inlier_radius_m: float = 0.5
    # A candidate's weight is multiplied by (R * O)^-state_power (R, O: the paper's tracking
    # state and occlusion factors); 0 ignores them.
    state_power: float = 2.0

    def __post_init__(self) -> None:
        check_range("temperature", self.temperature, low=0.0, low_open=True)
        check_range("inlier_radius_m", self.inlier_radius_m, low=0.0, low_open=True)
        check_range("state_power", self.state_power, low=0.0, high=10.0)


@dataclass(frozen=True)
class OneEuroParams:
    """One Euro filter (Casiez et al., CHI 2012) on the output positions."""

    min_cutoff_hz: float = 1.5
    beta: float = 0.5
    d_cutoff_hz: float = 1.0

    def __post_init__(self) -> None:
        check_range("min_cutoff_hz", self.min_cutoff_hz, low=0.0, low_open=True)
        check_range("beta", self.beta, low=0.0)
        check_range("d_cutoff_hz", self.d_cutoff_hz, low=0.0, low_open=True)


@dataclass(frozen=True)
class SolveParams:
    """``solve`` mode: the skeleton solver (docs/fusion.md, "The skeleton solver").

    Weights are in units of one TRACKED, unoccluded candidate at the DP optimum (weight 1).
    """

    # Cauchy scale of a candidate's distance from the fitted joint: candidates much further
    # than this count for little (a mirrored limb, a tracking failure).
    robust_scale_m: float = 0.08
    # Weight of the constant-velocity prediction of each joint, and its Cauchy scale: far
    # from the prediction (a fast punch) the measurements win.
    prior_weight: float = 1.0
    prior_scale_m: float = 0.05
    # Share of the newest frame-to-frame velocity in the smoothed velocity (1 = no smoothing).
    velocity_smoothing: float = 0.5
    # Gauss-Newton (Levenberg-Marquardt) iterations per frame set, at most.
    max_iterations: int = 8
    # When no sensor is judged facing: every sensor's skeleton, its left/right resolved
    # against the prediction, at this weight.
    no_facing_weight: float = 0.3
    # With no skeleton at all, the prediction is published (PREDICTED) this long, then the
    # last skeleton is held (STALE).
    predict_s: float = 0.3
    # A body whose candidates are further from the prediction than this speed allows is
    # re-acquired (REINITIALISED) instead of being dragged there.
    max_speed_m_s: float = 6.0
    # Resolve left/right swaps of each sensor's arms and legs against the prediction.
    resolve_swaps: bool = True

    def __post_init__(self) -> None:
        check_range("robust_scale_m", self.robust_scale_m, low=0.0, low_open=True)
        check_range("prior_weight", self.prior_weight, low=0.0)
        check_range("prior_scale_m", self.prior_scale_m, low=0.0, low_open=True)
        check_range("velocity_smoothing", self.velocity_smoothing, low=0.0, high=1.0)
        check_range("max_iterations", self.max_iterations, low=1, high=100)
        check_range("no_facing_weight", self.no_facing_weight, low=0.0, high=10.0)
        check_range("predict_s", self.predict_s, low=0.0, high=10.0)
        check_range("max_speed_m_s", self.max_speed_m_s, low=0.0, low_open=True)


@dataclass(frozen=True)
class FusionParams:
    mode: FusionMode = FusionMode.SOLVE
    weights: Weights = field(default_factory=Weights)
    temporal_reference: TemporalReference = TemporalReference.UNIFIED
    facing: FacingParams = field(default_factory=FacingParams)
    normals: NormalParams = field(default_factory=NormalParams)
    bone_lengths: BoneLengthParams = field(default_factory=BoneLengthParams)
    blend: BlendParams = field(default_factory=BlendParams)
    solve: SolveParams = field(default_factory=SolveParams)
    filter: OutputFilter = OutputFilter.NONE
    one_euro: OneEuroParams = field(default_factory=OneEuroParams)
    persons: PersonsMode = PersonsMode.ONE


def needs_depth_images(params: FusionParams) -> bool:
    """Whether the fusion needs the sensors' depth images (the ``depth.<sensor>`` topics)
    beyond the features a ``frame.<sensor>`` carries: only for the paper's merged-cloud
    normals, which mix every sensor's points. With ``cloud = "own"`` the captures' features
    hold everything (docs/fusion.md, "Features at the edge")."""
    return params.normals.cloud is NormalCloud.MERGED
