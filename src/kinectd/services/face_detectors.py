"""The one place that builds the fusion's face detector from its config.

The pure fusion code only knows the :class:`~kinectd.fusion.types.FaceDetector` protocol;
this module picks the implementation that ``fusion.facing.face_detector`` names, so that
OpenCV and mediapipe stay out of the fusion core. Used by the live fusion worker
(``kinectd fusion``) and ``kinectd fuse``.
"""

from __future__ import annotations

import logging

from kinectd.fusion.params import FaceDetectorKind, FacingDetector, FacingParams
from kinectd.fusion.types import FaceDetector

log = logging.getLogger(__name__)


def build_face_detector(params: FacingParams) -> FaceDetector | None:
    """The configured face detector, or None when the facing detector uses no faces.

    The detector modules are imported here, lazily, so that a "geometric" fusion needs
    neither OpenCV's cascades nor mediapipe loaded.

    Raises:
        kinectd.tracking.blazepose.TrackerUnavailableError: ``blazeface`` was chosen and the
            ``tracker`` extra (mediapipe) is not installed; the message has the install
            command.
    """
    if params.detector is FacingDetector.GEOMETRIC:
        return None
    if params.face_detector is FaceDetectorKind.BLAZEFACE:
        from kinectd.tracking.blazepose import BlazeFaceDetector  # noqa: PLC0415 (optional)

        detector: FaceDetector = BlazeFaceDetector()
    else:
        from kinectd.vision.faces import HaarFaceDetector  # noqa: PLC0415 (cv2 on demand)

        detector = HaarFaceDetector()
    log.debug("face detector: %s", params.face_detector.value)
    return detector
