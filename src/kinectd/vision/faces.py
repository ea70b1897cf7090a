"""Viola-Jones face detection near the projected head (the paper's facing test).

OpenCV's Haar cascades run only inside the fusion core's :class:`FaceSearch` region, with the
scale pyramid bounded by the search's face-size bounds. The cost grows with the number of
windows, so the region's size, the bounds and the upscale set the price: measured on one
core of a 2.6 GHz Xeon, ~10 ms per cascade for a region 3 faces wide upscaled so the face
spans 64 px, ~1 ms for a region 2 faces wide at native resolution with scale_factor 1.2.

The frontal cascade runs first; OpenCV's profile cascade finds faces turned one way only,
so it also runs on the mirrored region. Profile directions are named by where the nose
points in the image (see :class:`FaceKind`). Measured on the CC0 cameraman photograph
(``skimage.data.camera()``, nose to the image's right): the unmirrored
``haarcascade_profileface.xml`` finds noses pointing to the image's LEFT (25 raw hits on the
mirrored photograph against 5 on the original). It fires weakly on the other direction
too, so opposite-direction boxes on one face are arbitrated by their raw-hit counts.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import cv2
import cv2.data
import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import FaceBox, FaceSearch, check_rgb_image

log = logging.getLogger(__name__)

GrayImage = npt.NDArray[np.uint8]

FRONTAL_CASCADE = "haarcascade_frontalface_default.xml"
PROFILE_CASCADE = "haarcascade_profileface.xml"
# Opposite-direction profile boxes overlapping this much are taken to be the same face.
OVERLAP_IOU = 0.25


class FaceKind(StrEnum):
    """Which cascade found a face; the values are :attr:`FaceBox.kind`'s strings.

    In a sensor frame u = cx - fx * x / z, so the image's left is the sensor's +x side.
    """

    FRONTAL = "frontal"
    # Nose towards the image's left (-u, the sensor's +x): the actor has turned to their
    # right, the sensor sees their left cheek. Found by the unmirrored profile cascade.
    PROFILE_LEFT = "profile_left"
    # Nose towards the image's right (+u, the sensor's -x). Found on the mirrored region.
    PROFILE_RIGHT = "profile_right"


ALL_KINDS: tuple[FaceKind, ...] = (FaceKind.FRONTAL, FaceKind.PROFILE_LEFT, FaceKind.PROFILE_RIGHT)


class HaarFaceDetector:
    """:class:`kinectd.fusion.types.FaceDetector` with OpenCV's Haar cascades.

    Not thread-safe (OpenCV's cascades keep scratch buffers): one detector per thread.
    """

    def __init__(
        self,
        *,
        scale_factor: float = 1.1,
        min_neighbors: int = 3,
        kinds: Sequence[FaceKind | str] = ALL_KINDS,
        stop_at_first: bool = True,
        equalize: bool = False,
        cascade_dir: str | Path | None = None,
    ) -> None:
        """Load the cascades (once).

        Args:
            scale_factor: step of the cascade's scale pyramid (> 1). 1.2 halves the cost of
                1.1 but misses more profiles: fewer scales give fewer overlapping hits.
            min_neighbors: overlapping raw hits a face needs to be reported. 3 measured no
                worse than 2 on frontal faces with fewer false positives.
            kinds: the cascades to run, as FaceKind or its string values (always frontal
                first, then the profiles).
            stop_at_first: skip the profile cascades once the frontal one found a face
                (the profiles add nothing to the facing decision then; saves their time).
            equalize: equalise the region's grey-level histogram first. Off by default:
                measured, it cost the profile cascade half its detections at 30-40 px and
                the frontal one 10 points on small faces, and made cluttered regions
                slower (more windows pass the early stages).
            cascade_dir: folder holding the cascade XML files; ``cv2.data.haarcascades``
                when None.

        Raises:
            ValueError: an argument is out of range, or a cascade file fails to load.
        """
        if not (math.isfinite(scale_factor) and scale_factor > 1.0):
            raise ValueError(f"scale_factor: expected a finite number > 1, got {scale_factor!r}")
        if (
            isinstance(min_neighbors, bool)
            or not isinstance(min_neighbors, int)
            or min_neighbors < 0
        ):
            raise ValueError(f"min_neighbors: expected an int >= 0, got {min_neighbors!r}")
        try:
            self._kinds = tuple(FaceKind(k) for k in kinds)
        except ValueError:
            raise ValueError(f"kinds: expected FaceKind values, got {kinds!r}") from None
        if not self._kinds or len(set(self._kinds)) != len(self._kinds):
            raise ValueError(f"kinds: expected distinct FaceKind values, got {kinds!r}")
        self._scale_factor = scale_factor
        self._min_neighbors = min_neighbors
        self._stop_at_first = stop_at_first
        self._equalize = equalize
        folder = Path(cv2.data.haarcascades if cascade_dir is None else cascade_dir)
        self._frontal = (
            _load_cascade(folder / FRONTAL_CASCADE) if FaceKind.FRONTAL in self._kinds else None
        )
        self._profile = (
            _load_cascade(folder / PROFILE_CASCADE)
            if set(self._kinds) - {FaceKind.FRONTAL}
            else None
        )

    @property
    def kinds(self) -> tuple[FaceKind, ...]:
        return self._kinds

    def detect(self, rgb: npt.NDArray[np.uint8], search: FaceSearch) -> list[FaceBox]:
        """Faces inside ``search``'s region of an (H, W, 3) uint8 RGB image.

        The frontal cascade runs first; the profiles run (both directions together) unless
        ``search.profiles`` is False, or ``stop_at_first`` and a frontal face was found.
        Where both profile directions report the same face, only the direction with more
        overlapping raw hits is kept:
        the profile cascade also fires, more weakly, on faces turned the other way.

        Returns:
            Boxes in original image pixels whose width lies within the search's size bounds,
            frontal ones first; [] for an empty region.

        Raises:
            ValueError: ``rgb`` is not an (H, W, 3) uint8 array, or ``search`` has impossible
                size bounds or upscale.
        """
        check_rgb_image(rgb)
        _check_search(search)
        region = _Region.of(rgb, search)
        if region is None:
            return []
        gray = self._prepare(rgb, region)
        found = self._faces(FaceKind.FRONTAL, gray, region, search)
        if (found and self._stop_at_first) or not search.profiles:
            return [face for face, _ in found]
        left = self._faces(FaceKind.PROFILE_LEFT, gray, region, search)
        right = (
            self._faces(FaceKind.PROFILE_RIGHT, np.ascontiguousarray(gray[:, ::-1]), region, search)
            if FaceKind.PROFILE_RIGHT in self._kinds
            else []
        )
        return [face for face, _ in found + _arbitrate(left, right)]

    def _faces(
        self, kind: FaceKind, image: GrayImage, region: _Region, search: FaceSearch
    ) -> list[tuple[FaceBox, int]]:
        """One cascade's faces within the size bounds, with their raw-hit counts."""
        if kind not in self._kinds:
            return []
        out = []
        for box, hits in self._run(kind, image, search, region.scale_x):
            if search.min_face_px <= box[2] / region.scale_x <= search.max_face_px:
                face = region.to_original(box, kind, mirrored=kind is FaceKind.PROFILE_RIGHT)
                out.append((face, hits))
        return out

    def _prepare(self, rgb: npt.NDArray[np.uint8], region: _Region) -> GrayImage:
        """The region in grey levels, equalised if asked, resized by the upscale factor."""
        crop = rgb[region.y0_px : region.y1_px, region.x0_px : region.x1_px]
        gray: GrayImage = np.asarray(cv2.cvtColor(crop, cv2.COLOR_RGB2GRAY), dtype=np.uint8)
        if self._equalize:
            gray = np.asarray(cv2.equalizeHist(gray), dtype=np.uint8)
        size = (region.width_up_px, region.height_up_px)
        if size != (gray.shape[1], gray.shape[0]):
            gray = np.asarray(
                cv2.resize(gray, size, interpolation=cv2.INTER_LINEAR), dtype=np.uint8
            )
        return gray

    def _run(
        self, kind: FaceKind, image: GrayImage, search: FaceSearch, scale: float
    ) -> list[tuple[tuple[int, int, int, int], int]]:
        """Raw boxes (x, y, w, h) of one cascade in the upscaled region's pixels, with the
        number of raw hits merged into each."""
        cascade = self._frontal if kind is FaceKind.FRONTAL else self._profile
        if cascade is None:
            return []
        window_w, window_h = cascade.getOriginalWindowSize()
        min_px = max(math.floor(search.min_face_px * scale), 1)
        max_px = math.ceil(search.max_face_px * scale)
        # The smallest box a cascade can report is its training window.
        if max_px < window_w or min(image.shape) < max(window_w, window_h):
            return []
        boxes, hits = cascade.detectMultiScale2(
            image,
            scaleFactor=self._scale_factor,
            minNeighbors=self._min_neighbors,
            minSize=(min_px, min_px),
            maxSize=(max_px, max_px),
        )
        rows = np.asarray(boxes, dtype=np.int64).reshape(-1, 4)
        counts = np.asarray(hits, dtype=np.int64).reshape(-1)
        return [
            ((int(b[0]), int(b[1]), int(b[2]), int(b[3])), int(n))
            for b, n in zip(rows, counts, strict=True)
        ]


def _arbitrate(
    left: list[tuple[FaceBox, int]], right: list[tuple[FaceBox, int]]
) -> list[tuple[FaceBox, int]]:
    """Both profile directions' faces, dropping each that overlaps a stronger opposite one.

    Measured on the cameraman at 30-90 px (240 searches): the true direction won every time,
    with 1.2-5x the raw hits of the wrong one, which fired in ~80% of the searches.
    """

    def beaten(face: FaceBox, hits: int, others: list[tuple[FaceBox, int]]) -> bool:
        return any(n > hits and _iou(face, o) >= OVERLAP_IOU for o, n in others)

    return [(f, n) for f, n in left if not beaten(f, n, right)] + [
        (f, n) for f, n in right if not beaten(f, n, left)
    ]


def _iou(a: FaceBox, b: FaceBox) -> float:
    """Intersection over union of two boxes."""
    w = min(a.x_px + a.width_px, b.x_px + b.width_px) - max(a.x_px, b.x_px)
    h = min(a.y_px + a.height_px, b.y_px + b.height_px) - max(a.y_px, b.y_px)
    inter = max(w, 0) * max(h, 0)
    union = a.width_px * a.height_px + b.width_px * b.height_px - inter
    return inter / union if union > 0 else 0.0


@dataclass(frozen=True)
class _Region:
    """The search region clipped to the image, and its size once upscaled."""

    x0_px: int
    y0_px: int
    x1_px: int
    y1_px: int
    width_up_px: int
    height_up_px: int

    @classmethod
    def of(cls, rgb: npt.NDArray[np.uint8], search: FaceSearch) -> _Region | None:
        """The clipped region, or None when it (or its upscaled image) is empty."""
        x0, y0 = max(search.x0_px, 0), max(search.y0_px, 0)
        x1, y1 = min(search.x1_px, rgb.shape[1]), min(search.y1_px, rgb.shape[0])
        if x1 <= x0 or y1 <= y0:
            return None
        width_up = round((x1 - x0) * search.upscale)
        height_up = round((y1 - y0) * search.upscale)
        if width_up < 1 or height_up < 1:
            return None
        return cls(x0, y0, x1, y1, width_up, height_up)

    @property
    def scale_x(self) -> float:
        return self.width_up_px / (self.x1_px - self.x0_px)

    @property
    def scale_y(self) -> float:
        return self.height_up_px / (self.y1_px - self.y0_px)

    def to_original(
        self, box: tuple[int, int, int, int], kind: FaceKind, *, mirrored: bool
    ) -> FaceBox:
        """A box (x, y, w, h) in the upscaled (optionally mirrored) region -> image pixels."""
        bx, by, bw, bh = box
        if mirrored:
            bx = self.width_up_px - bx - bw
        return FaceBox(
            x_px=self.x0_px + round(bx / self.scale_x),
            y_px=self.y0_px + round(by / self.scale_y),
            width_px=round(bw / self.scale_x),
            height_px=round(bh / self.scale_y),
            kind=kind,
        )


def set_opencv_threads(count: int) -> int:
    """Set OpenCV's worker-thread count for the whole process; returns the previous count.

    Process-wide, so the daemon decides it once at start-up (the detector never does).
    Measured on 2 cores: 2 OpenCV threads sped one detect() up by anything from 1.0x to 1.8x
    from run to run, with long p90 tails; 1 OpenCV thread and the sensors' detections spread
    over a 2-thread pool (OpenCV releases the GIL) gave a steady 1.9x. Prefer 1.
    """
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"count: expected an int >= 1, got {count!r}")
    previous = int(cv2.getNumThreads())
    cv2.setNumThreads(count)
    return previous


def _load_cascade(path: Path) -> cv2.CascadeClassifier:
    cascade = cv2.CascadeClassifier(str(path))
    if cascade.empty():
        raise ValueError(f"cascade_dir: could not load the Haar cascade {path}")
    log.debug("loaded Haar cascade %s", path)
    return cascade


def _check_search(search: FaceSearch) -> None:
    if search.min_face_px < 1:
        raise ValueError(f"search.min_face_px: expected >= 1, got {search.min_face_px!r}")
    if search.max_face_px < search.min_face_px:
        raise ValueError(
            f"search.max_face_px: expected >= min_face_px ({search.min_face_px}),"
            f" got {search.max_face_px!r}"
        )
    if not (math.isfinite(search.upscale) and search.upscale > 0.0):
        raise ValueError(f"search.upscale: expected a finite number > 0, got {search.upscale!r}")
