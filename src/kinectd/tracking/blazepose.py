"""MediaPipe BlazePose (the legacy ``solutions.pose`` API): 33 landmarks per RGB image.

The only module importing mediapipe, and only when a tracker is built: it is an optional
extra (``pip install 'kinectd[tracker]'``, pinned to mediapipe 0.10.14, the newest release
that both ships the pose models in its wheel and installs beside numpy 2; see
docs/tracker.md). mediapipe depends on the GUI ``opencv-contrib-python``, which overwrites
the headless build kinectd uses: the install instructions replace it again.

Only the "full" landmark model (``model_complexity=1``) ships in the wheel; mediapipe would
download the lite and heavy ones at run time, which a sensor host cannot rely on.

mediapipe's C++ side logs a few lines to stderr when a graph starts (absl, before its log is
initialised: not silenceable from Python); protobuf's deprecation warning on each
``process`` is filtered here.
"""

from __future__ import annotations

import logging
import warnings
from types import ModuleType, TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from kinectd.tracking.landmarks import NUM_LANDMARKS, Landmarks

log = logging.getLogger(__name__)

MEDIAPIPE_VERSION = "0.10.14"
INSTALL_HINT = (
    "pip install 'kinectd[tracker]' (mediapipe==0.10.14), then put the headless OpenCV back "
    "(mediapipe pulls in the GUI build): pip uninstall -y opencv-contrib-python && "
    "pip install --force-reinstall --no-deps opencv-contrib-python-headless==<the installed "
    "version>; ./dev setup does both (docs/tracker.md)"
)
SUPPORTED_MODEL_COMPLEXITY = 1
SEGMENTATION_THRESHOLD = 0.5
"""Pixels whose segmentation probability reaches this are the person's."""


class TrackerUnavailableError(RuntimeError):
    """The skeleton tracker's optional dependency (mediapipe) is not installed."""


def _pose_module() -> ModuleType:
    try:
        from mediapipe.python.solutions import pose  # noqa: PLC0415 (optional extra)
    except ImportError as exc:
        raise TrackerUnavailableError(
            f"the BlazePose skeleton tracker needs mediapipe, which is not installed "
            f"({exc}); install it with: {INSTALL_HINT}"
        ) from exc
    module: ModuleType = pose
    return module


class BlazePoseTracker:
    """BlazePose on one camera's RGB stream (one instance per sensor: in video mode it
    tracks the person from frame to frame and only re-runs its detector when it loses them).

    Args:
        model_complexity: must be 1 (the full model, the one the wheel ships).
        min_detection_confidence: the person detector's threshold, 0..1.
        min_tracking_confidence: below this landmark confidence the detector runs again.
        static_image_mode: True for unrelated photographs (detector on every image).
        segmentation: also return the person's mask (:attr:`Landmarks.body_mask`).

    Raises:
        TrackerUnavailableError: mediapipe is not installed (the message says how to install it).
        ValueError: an unsupported model complexity or a confidence outside 0..1.
    """

    def __init__(
        self,
        model_complexity: int = SUPPORTED_MODEL_COMPLEXITY,
        min_detection_confidence: float = 0.5,
        min_tracking_confidence: float = 0.5,
        *,
        static_image_mode: bool = False,
        segmentation: bool = False,
    ) -> None:
        if model_complexity != SUPPORTED_MODEL_COMPLEXITY:
            raise ValueError(
                f"model_complexity: expected {SUPPORTED_MODEL_COMPLEXITY} (the only pose "
                f"model mediapipe {MEDIAPIPE_VERSION}'s wheel ships), got {model_complexity!r}"
            )
        for name, value in (
            ("min_detection_confidence", min_detection_confidence),
            ("min_tracking_confidence", min_tracking_confidence),
        ):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name}: expected a number in [0, 1], got {value!r}")
        pose = _pose_module()
        self._segmentation = segmentation
        self._pose: Any = pose.Pose(
            static_image_mode=static_image_mode,
            model_complexity=model_complexity,
            enable_segmentation=segmentation,
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=min_tracking_confidence,
        )
        log.debug("BlazePose ready (static_image_mode=%s)", static_image_mode)

    def landmarks(self, rgb: npt.NDArray[np.uint8]) -> Landmarks | None:
        """The landmarks of the most prominent person in an (H, W, 3) uint8 RGB image, or
        None when there is nobody."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(
                f"rgb: expected an (H, W, 3) uint8 image, got shape {rgb.shape} {rgb.dtype}"
            )
        with warnings.catch_warnings():
            # protobuf 4's "SymbolDatabase.GetPrototype() is deprecated", from mediapipe.
            warnings.filterwarnings("ignore", message=".*GetPrototype", category=UserWarning)
            result = self._pose.process(np.ascontiguousarray(rgb))
        if result.pose_landmarks is None:
            return None
        return _to_landmarks(result, rgb.shape[1], rgb.shape[0], self._segmentation)

    def close(self) -> None:
        self._pose.close()

    def __enter__(self) -> BlazePoseTracker:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _to_landmarks(result: Any, width_px: int, height_px: int, segmentation: bool) -> Landmarks:
    points = result.pose_landmarks.landmark
    if len(points) != NUM_LANDMARKS:
        raise RuntimeError(f"BlazePose returned {len(points)} landmarks, expected {NUM_LANDMARKS}")
    raw = np.array([(p.x, p.y, p.z, p.visibility) for p in points], dtype=np.float64)
    # mediapipe normalises by the image size with 0 at the image's edge; kinectd's pixel
    # centres are at integers.
    uv = raw[:, :2] * np.array([width_px, height_px]) - 0.5
    world = None
    if result.pose_world_landmarks is not None:
        world = np.array(
            [(p.x, p.y, p.z) for p in result.pose_world_landmarks.landmark], dtype=np.float64
        )
    mask = None
    if segmentation and result.segmentation_mask is not None:
        mask = np.asarray(result.segmentation_mask) >= SEGMENTATION_THRESHOLD
    return Landmarks(uv, raw[:, 3], raw[:, 2], world_m=world, body_mask=mask)
