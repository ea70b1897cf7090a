"""BlazeFaceDetector (MediaPipe's BlazeFace) as the fusion's face detector.

Real photographs shipped by installed packages (skimage's astronaut, matplotlib's Grace
Hopper; skimage's coffee and rocket as face-free photos), the face's box taken from OpenCV's
own Haar cascade (not from kinectd's code); the crop maths; the choice in config and through
build_face_detector; `kinectd fuse` without mediapipe; the fuser on the simulator's faces.
Measurements against the Haar path are in bench/faces.py, not here.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import cv2.data
import matplotlib.cbook
import matplotlib.image
import numpy as np
import pytest
from skimage import data as skimage_data
from skimage.transform import resize

from kinectd.config import Config, ConfigError, load_config
from kinectd.fusion.fuser import Fuser
from kinectd.fusion.params import (
    FaceDetectorKind,
    FacingDetector,
    FacingParams,
    FusionParams,
)
from kinectd.fusion.types import FaceBox, FaceSearch
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.services.face_detectors import build_face_detector
from kinectd.tracking.blazepose import (
    FACE_KIND_BLAZEFACE,
    BlazeFaceDetector,
    BlazeFaceModel,
    _crop_box,
    _inside,
)
from kinectd.vision.faces import HaarFaceDetector
from nomediapipe import kinectd_without_mediapipe
from scenes import faces_by_facing_angle

RGB = np.ndarray
# The fusion's search (FacingParams' defaults when this was written, pinned so that retuning
# the fusion does not move these tests): a square of RADIUS_FACES expected face widths
# around the face's centre, size bounds MIN_RATIO..MAX_RATIO times the expected width.
RADIUS_FACES = 1.0
MIN_RATIO = 0.7
MAX_RATIO = 1.4


@pytest.fixture(scope="module")
def blaze() -> Iterator[BlazeFaceDetector]:
    with BlazeFaceDetector() as detector:
        yield detector


def _grace_hopper() -> RGB:
    path = matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)
    return np.asarray(matplotlib.image.imread(path), dtype=np.uint8)


def _photo(name: str) -> RGB:
    if name == "grace_hopper":
        return _grace_hopper()
    image = np.asarray(getattr(skimage_data, name)(), dtype=np.uint8)
    return image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)


def _haar_box(rgb: RGB) -> FaceBox:
    """OpenCV's frontal cascade on the whole photograph: its one face."""
    cascade = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    faces = cascade.detectMultiScale(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), 1.1, 5)
    assert len(faces) == 1
    x, y, w, h = (int(c) for c in faces[0])
    return FaceBox(x, y, w, h, "frontal")


def _shrunk(rgb: RGB, box: FaceBox, face_px: int) -> tuple[RGB, FaceBox]:
    """The photograph shrunk so the face spans face_px (a Kinect v1 at 2.5 m: ~32 px)."""
    s = face_px / box.width_px
    h, w = rgb.shape[:2]
    small = resize(rgb, (round(h * s), round(w * s), 3), anti_aliasing=True)  # type: ignore[no-untyped-call]
    image = np.clip(np.rint(small * 255.0), 0, 255).astype(np.uint8)
    scaled = FaceBox(round(box.x_px * s), round(box.y_px * s), face_px, face_px, box.kind)
    return image, scaled


def _search(
    cx: float, cy: float, face_px: float, rgb: RGB, radius_faces: float = RADIUS_FACES
) -> FaceSearch:
    """The fusion's search for a face of face_px centred at (cx, cy), clipped to the image."""
    r = radius_faces * face_px
    return FaceSearch(
        x0_px=max(0, math.floor(cx - r)),
        y0_px=max(0, math.floor(cy - r)),
        x1_px=min(rgb.shape[1], math.ceil(cx + r)),
        y1_px=min(rgb.shape[0], math.ceil(cy + r)),
        min_face_px=max(1, math.floor(MIN_RATIO * face_px)),
        max_face_px=math.ceil(MAX_RATIO * face_px),
        upscale=1.0,
    )


def _centre(box: FaceBox) -> tuple[float, float]:
    return box.x_px + box.width_px / 2.0, box.y_px + box.height_px / 2.0


def _iou(a: FaceBox, b: FaceBox) -> float:
    w = min(a.x_px + a.width_px, b.x_px + b.width_px) - max(a.x_px, b.x_px)
    h = min(a.y_px + a.height_px, b.y_px + b.height_px) - max(a.y_px, b.y_px)
    inter = max(w, 0) * max(h, 0)
    return inter / (a.width_px * a.height_px + b.width_px * b.height_px - inter)


# -- real photographs ------------------------------------------------------------------------


@pytest.mark.parametrize("photo", ["astronaut", "grace_hopper"])
@pytest.mark.parametrize("face_px", [None, 48, 32])
def test_finds_the_face_where_the_haar_cascade_does(
    blaze: BlazeFaceDetector, photo: str, face_px: int | None
) -> None:
    rgb = _photo(photo)
    truth = _haar_box(rgb)
    if face_px is not None:
        rgb, truth = _shrunk(rgb, truth, face_px)
    # The search centred a quarter face off the face, as around a noisy head joint.
    cx, cy = _centre(truth)
    search = _search(cx + 0.25 * truth.width_px, cy - 0.25 * truth.width_px, truth.width_px, rgb)
    found = blaze.detect(rgb, search)
    assert len(found) == 1
    box = found[0]
    assert _iou(box, truth) > 0.5  # the two detectors' boxes differ in extent, not place
    assert box.kind == FACE_KIND_BLAZEFACE
    assert box.score is not None
    assert 0.5 <= box.score <= 1.0


@pytest.mark.parametrize("photo", ["coffee", "rocket"])
@pytest.mark.parametrize("face_px", [35, 60, 100])
def test_no_face_on_face_free_photographs(
    blaze: BlazeFaceDetector, photo: str, face_px: int
) -> None:
    """Searches of the fusion's shape on a grid over the whole photograph."""
    rgb = _photo(photo)
    h, w = rgb.shape[:2]
    searches = 0
    for cy in range(face_px, h - face_px + 1, face_px):
        for cx in range(face_px, w - face_px + 1, face_px):
            assert blaze.detect(rgb, _search(cx, cy, face_px, rgb)) == [], (cx, cy)
            searches += 1
    assert searches >= 10


def test_scores_are_sorted_best_first(blaze: BlazeFaceDetector) -> None:
    # Two real faces side by side in one search, the left one blurred (a lower score).
    astronaut = _photo("astronaut")
    truth = _haar_box(astronaut)
    face = astronaut[truth.y_px - 40 : truth.y_px + 135, truth.x_px - 40 : truth.x_px + 135]
    blurred = cv2.GaussianBlur(face, (0, 0), 3.0)
    rgb = np.ascontiguousarray(np.hstack([blurred, face]))
    search = FaceSearch(0, 0, rgb.shape[1], rgb.shape[0], 60, 140, 1.0)
    found = blaze.detect(rgb, search)
    assert len(found) == 2
    scores = [b.score if b.score is not None else math.nan for b in found]
    assert scores[0] > scores[1] >= 0.5
    assert found[0].x_px >= face.shape[1] > found[1].x_px  # the sharp face first


# -- the search region's bounds --------------------------------------------------------------


def test_a_face_outside_the_region_is_not_kept(blaze: BlazeFaceDetector) -> None:
    rgb = _photo("astronaut")
    truth = _haar_box(rgb)
    cx, cy = _centre(truth)
    w = truth.width_px
    # The region ends half a face left of the face's centre: the crop (the default context,
    # 2.5) still holds the face, but its centre is outside the region.
    search = FaceSearch(
        math.floor(cx - 2.0 * w),
        math.floor(cy - w),
        math.floor(cx - 0.5 * w),
        math.ceil(cy + w),
        math.floor(MIN_RATIO * w),
        math.ceil(MAX_RATIO * w),
        1.0,
    )
    crop = _crop_box(search, 2.5, rgb.shape[1], rgb.shape[0])
    assert crop is not None
    assert crop[0] <= truth.x_px
    assert truth.x_px + truth.width_px <= crop[2]
    assert blaze.detect(rgb, search) == []
    wide = FaceSearch(
        search.x0_px,
        search.y0_px,
        math.ceil(cx + w),
        search.y1_px,
        search.min_face_px,
        search.max_face_px,
        1.0,
    )
    assert len(blaze.detect(rgb, wide)) == 1


def test_a_face_outside_the_size_bounds_is_not_kept(blaze: BlazeFaceDetector) -> None:
    rgb = _photo("astronaut")
    truth = _haar_box(rgb)
    cx, cy = _centre(truth)
    search = _search(cx, cy, truth.width_px, rgb)
    (box,) = blaze.detect(rgb, search)
    too_big = FaceSearch(
        search.x0_px, search.y0_px, search.x1_px, search.y1_px, box.width_px + 1, 10_000, 1.0
    )
    too_small = FaceSearch(
        search.x0_px, search.y0_px, search.x1_px, search.y1_px, 1, box.width_px - 1, 1.0
    )
    exact = FaceSearch(
        search.x0_px, search.y0_px, search.x1_px, search.y1_px, box.width_px, box.width_px, 1.0
    )
    assert blaze.detect(rgb, too_big) == []
    assert blaze.detect(rgb, too_small) == []
    assert blaze.detect(rgb, exact) == [box]


def test_inside_is_centre_in_region_and_width_in_bounds() -> None:
    search = FaceSearch(100, 50, 200, 150, 20, 40, 1.0)
    assert _inside(FaceBox(90, 40, 20, 20, "blazeface"), search)  # centre (100, 50): inside
    assert not _inside(FaceBox(190, 40, 20, 20, "blazeface"), search)  # centre x 200: half-open
    assert not _inside(FaceBox(90, 140, 20, 20, "blazeface"), search)  # centre y 150
    assert _inside(FaceBox(130, 80, 40, 40, "blazeface"), search)
    assert not _inside(FaceBox(130, 80, 41, 41, "blazeface"), search)
    assert not _inside(FaceBox(130, 80, 19, 19, "blazeface"), search)


# -- the crop ---------------------------------------------------------------------------------


def test_crop_is_the_region_scaled_about_its_centre() -> None:
    search = FaceSearch(100, 50, 200, 130, 20, 40, 1.0)
    assert _crop_box(search, 1.0, 640, 480) == (100, 50, 200, 130)
    assert _crop_box(search, 1.5, 640, 480) == (75, 30, 225, 150)
    assert _crop_box(search, 2.5, 640, 480) == (25, 0, 275, 190)  # y clipped at 0


def test_crop_is_clipped_to_the_image() -> None:
    corner = FaceSearch(0, 0, 60, 60, 20, 40, 1.0)
    assert _crop_box(corner, 2.0, 640, 480) == (0, 0, 90, 90)
    far = FaceSearch(600, 440, 640, 480, 20, 40, 1.0)
    assert _crop_box(far, 3.0, 640, 480) == (560, 400, 640, 480)


@pytest.mark.parametrize(
    "search",
    [
        FaceSearch(100, 50, 100, 150, 20, 40, 1.0),  # zero width
        FaceSearch(100, 150, 200, 50, 20, 40, 1.0),  # upside down
        FaceSearch(700, 50, 800, 150, 20, 40, 1.0),  # right of a 640 px image
        FaceSearch(636, 50, 640, 150, 1, 40, 1.0),  # a sliver at the edge
    ],
)
def test_degenerate_region_gives_no_crop_and_no_faces(
    blaze: BlazeFaceDetector, search: FaceSearch
) -> None:
    assert _crop_box(search, 1.5, 640, 480) is None
    rgb = np.zeros((480, 640, 3), dtype=np.uint8)
    assert blaze.detect(rgb, search) == []


# -- bad inputs -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"model": "long_range"}, "model"),
        ({"min_score": 1.5}, "min_score"),
        ({"min_score": -0.1}, "min_score"),
        ({"context": 0.9}, "context"),
        ({"context": math.nan}, "context"),
        ({"context": math.inf}, "context"),
    ],
)
def test_bad_settings_are_named(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ValueError, match=f"^{name}: expected "):
        BlazeFaceDetector(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "rgb",
    [
        np.zeros((48, 64), dtype=np.uint8),
        np.zeros((48, 64, 4), dtype=np.uint8),
        np.zeros((48, 64, 3), dtype=np.float32),
        [[[0, 0, 0]]],
    ],
)
def test_bad_image_is_named(blaze: BlazeFaceDetector, rgb: object) -> None:
    search = FaceSearch(0, 0, 64, 48, 10, 40, 1.0)
    with pytest.raises(ValueError, match=r"^rgb: expected an \(H, W, 3\) uint8 RGB array"):
        blaze.detect(rgb, search)  # type: ignore[arg-type]


@pytest.mark.parametrize(("low", "high"), [(0, 40), (41, 40)])
def test_impossible_size_bounds_are_named(blaze: BlazeFaceDetector, low: int, high: int) -> None:
    rgb = np.zeros((48, 64, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match=r"^search: expected 1 <= min_face_px <= max_face_px"):
        blaze.detect(rgb, FaceSearch(0, 0, 64, 48, low, high, 1.0))


# -- choosing it ------------------------------------------------------------------------------


def test_build_face_detector_follows_the_config() -> None:
    for kind in FaceDetectorKind:
        assert build_face_detector(FacingParams(FacingDetector.GEOMETRIC, kind)) is None
    haar = build_face_detector(FacingParams(FacingDetector.FACE, FaceDetectorKind.HAAR))
    assert isinstance(haar, HaarFaceDetector)
    blaze = build_face_detector(FacingParams(FacingDetector.BOTH, FaceDetectorKind.BLAZEFACE))
    assert isinstance(blaze, BlazeFaceDetector)
    assert blaze.model is BlazeFaceModel.FULL_RANGE  # bench/faces.py's best
    blaze.close()


def test_haar_stays_the_default() -> None:
    assert Config().fusion.facing.face_detector is FaceDetectorKind.HAAR


def test_config_chooses_blazeface(tmp_path: Path) -> None:
    path = tmp_path / "config.toml"
    path.write_text('[fusion.facing]\nface_detector = "blazeface"\n', encoding="utf-8")
    assert load_config(path).fusion.facing.face_detector is FaceDetectorKind.BLAZEFACE


def test_config_rejects_an_unknown_face_detector(tmp_path: Path) -> None:
    path = tmp_path / "config.toml"
    path.write_text('[fusion.facing]\nface_detector = "dlib"\n', encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    err = info.value
    assert err.key == "fusion.facing.face_detector"
    assert err.expected == "one of 'haar', 'blazeface'"
    assert str(err).endswith(
        "fusion.facing.face_detector: expected one of 'haar', 'blazeface', got 'dlib'"
    )


def test_fuse_without_mediapipe_says_how_to_install_it(tmp_path: Path) -> None:
    rec = tmp_path / "r.mcap"
    run_simulate(
        SimulateRequest(
            "builtin:turn_in_place", rec, seconds=0.2, sensors=1, seed=1, with_rgb=False
        ),
        Config(),
    )
    config = tmp_path / "config.toml"
    config.write_text('[fusion.facing]\nface_detector = "blazeface"\n', encoding="utf-8")
    out = tmp_path / "fused.mcap"
    args = ["fuse", str(rec), "--out", str(out), "--config", str(config)]
    proc = kinectd_without_mediapipe(args)
    assert proc.returncode == 1, proc.stderr
    assert 'fusion.facing.face_detector = "blazeface"' in proc.stderr
    assert "pip install 'kinectd[tracker]'" in proc.stderr
    assert not out.exists()


# -- in the fusion ----------------------------------------------------------------------------


def test_fuser_with_blazeface_sees_faces_only_for_sensors_the_actor_faces(
    blaze: BlazeFaceDetector,
) -> None:
    params = FusionParams(facing=FacingParams(detector=FacingDetector.FACE))
    tally = faces_by_facing_angle(Fuser(params, face_detector=blaze), 1.5)
    assert tally.front_total > 20
    assert tally.back_total > 20
    assert tally.front_hits / tally.front_total >= 0.8
    assert tally.back_hits == 0
