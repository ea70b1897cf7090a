"""Composite RGB test images for the face detector, built from real photographs.

The faces come from photographs scikit-image ships (no cv2 here: the detector under test is
the only cv2 user):

- ``astronaut()``: Eileen Collins, NASA, public domain. Near-frontal face.
- ``camera()``: the cameraman, CC0 (Lav Varshney). A true profile whose nose points to the
  image's right; mirrored, it points to the left.

A ``SourceFace`` records the face box the cascade reports on the full-resolution photograph
(checked by tests/test_faces.py), so "face width w px" below means "the box the cascade
would draw is w px wide". ``composite`` scales the photograph so the box is that wide and
pastes a margin around it into a faceless 640 x 480 background, with mild sensor noise.
Negatives (``back_of_head``) are drawn from real hair and skin pixels of the astronaut.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import skimage.data
from skimage.draw import ellipse
from skimage.filters import gaussian
from skimage.transform import resize

from kinectd.fusion.types import FaceBox

RGBImage = npt.NDArray[np.uint8]

IMAGE_WIDTH_PX = 640
IMAGE_HEIGHT_PX = 480


@dataclass(frozen=True)
class SourceFace:
    """A photograph (H, W, 3) RGB and the cascade's face box in it (x, y, width, height)."""

    image: RGBImage
    box_px: tuple[int, int, int, int]
    kind: str  # the kind the detector should report for this face


def astronaut_face() -> SourceFace:
    """Eileen Collins; the frontal cascade's box at full resolution (scale 1.1, 3 neighbours)."""
    return SourceFace(skimage.data.astronaut(), (177, 66, 95, 95), "frontal")  # type: ignore[no-untyped-call]


def cameraman_profile() -> SourceFace:
    """The cameraman, nose to the image's right (found by the mirrored profile cascade)."""
    gray = skimage.data.camera()  # type: ignore[no-untyped-call]
    rgb = np.repeat(gray[:, :, None], 3, axis=2)
    return SourceFace(rgb, (179, 101, 98, 98), "profile_right")


def mirrored(face: SourceFace) -> SourceFace:
    """The same photograph flipped left-right (a right profile becomes a left one)."""
    x, y, w, h = face.box_px
    width = face.image.shape[1]
    swap = {"profile_right": "profile_left", "profile_left": "profile_right"}
    return SourceFace(
        np.ascontiguousarray(face.image[:, ::-1]),
        (width - x - w, y, w, h),
        swap.get(face.kind, face.kind),
    )


def background(seed: int = 0) -> RGBImage:
    """A faceless 480 x 640 RGB background: a smooth colour gradient with mild noise."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:IMAGE_HEIGHT_PX, 0:IMAGE_WIDTH_PX].astype(np.float64)
    base = np.stack(
        [
            90 + 60 * u / IMAGE_WIDTH_PX,
            110 + 40 * v / IMAGE_HEIGHT_PX,
            140 - 50 * u / IMAGE_WIDTH_PX,
        ],
        axis=2,
    )
    noisy = base + rng.normal(0.0, 6.0, base.shape)
    out: RGBImage = np.clip(noisy, 0, 255).astype(np.uint8)
    return out


def textured_background() -> RGBImage:
    """A faceless real photograph (the rocket, NASA, public domain) resized to 480 x 640."""
    return _to_uint8(
        resize(skimage.data.rocket(), (IMAGE_HEIGHT_PX, IMAGE_WIDTH_PX, 3), anti_aliasing=True)  # type: ignore[no-untyped-call]
    )


def composite(
    face: SourceFace,
    face_width_px: float,
    center_px: tuple[float, float],
    *,
    base: RGBImage | None = None,
    margin_faces: float = 1.0,
    noise_sigma: float = 3.0,
    blur_sigma_px: float = 0.0,
    seed: int = 0,
) -> tuple[RGBImage, FaceBox]:
    """Paste ``face`` so its box is ``face_width_px`` wide and centred at (u, v).

    Args:
        face: the photograph and its face box.
        face_width_px: wanted width of the face box in the output, pixels.
        center_px: (u, v) of the face box's centre in the output.
        base: (480, 640, 3) background; ``background()`` when None.
        margin_faces: context kept around the face box, in face widths on each side.
        noise_sigma: std of Gaussian noise added to the pasted pixels (grey levels), the
            Kinect v1 RGB camera's noise at indoor light being a few levels.
        blur_sigma_px: Gaussian blur of the pasted pixels (output pixels), for the Kinect v1
            RGB camera's soft Bayer-demosaiced optics (about 1 px).
        seed: noise seed.

    Returns:
        (image, box): the (480, 640, 3) RGB image and the face box's true position in it.
    """
    out = (background() if base is None else base).copy()
    patch, (fx, fy) = _scaled_patch(face, face_width_px, margin_faces)
    if blur_sigma_px > 0.0:
        patch = gaussian(patch, sigma=blur_sigma_px, channel_axis=2)  # type: ignore[no-untyped-call]
    scale = face_width_px / face.box_px[2]
    x0 = round(center_px[0] - fx - face.box_px[2] * scale / 2)
    y0 = round(center_px[1] - fy - face.box_px[3] * scale / 2)
    rng = np.random.default_rng(seed)
    noisy = _to_uint8(patch + rng.normal(0.0, noise_sigma / 255.0, patch.shape))
    _paste(out, noisy, x0, y0)
    box = FaceBox(
        x0 + fx, y0 + fy, round(face.box_px[2] * scale), round(face.box_px[3] * scale), face.kind
    )
    return out, box


def back_of_head(
    head_width_px: float, center_px: tuple[float, float], *, base: RGBImage | None = None
) -> RGBImage:
    """The back of a head: an ellipse of real hair over a neck of real skin, no face.

    Hair and skin are resampled from the astronaut's photograph (the hair above her forehead,
    and her forehead) so colours and texture are a real head's. The hair patch spans the
    ellipse's width and keeps its real vertical scale (her head is ~150 px wide in the
    photograph), tiled vertically by reflection.
    """
    out = (background() if base is None else base).copy()
    astronaut = skimage.data.astronaut()  # type: ignore[no-untyped-call]
    hair = astronaut[30:64, 192:280]
    skin = astronaut[78:90, 220:250]
    u, v = center_px
    half_w, half_h = head_width_px / 2, head_width_px * 0.62
    neck_w, neck_h = round(head_width_px * 0.55), round(head_width_px * 0.6)
    neck = resize(skin, (neck_h, neck_w, 3), anti_aliasing=True)  # type: ignore[no-untyped-call]
    _paste(out, _to_uint8(neck), round(u - neck_w / 2), round(v + half_h * 0.6))
    texture_h = max(round(hair.shape[0] * head_width_px / 150.0), 2)
    texture = resize(hair, (texture_h, round(2 * half_w) + 1, 3), anti_aliasing=True)  # type: ignore[no-untyped-call]
    rows, cols = ellipse(v, u, half_h, half_w, shape=out.shape[:2])  # type: ignore[no-untyped-call]
    ty = _reflect(rows - round(v - half_h), texture.shape[0])
    tx = np.clip(cols - round(u - half_w), 0, texture.shape[1] - 1)
    out[rows, cols] = _to_uint8(texture[ty, tx])
    return out


def _reflect(index: npt.NDArray[np.intp], size: int) -> npt.NDArray[np.intp]:
    """Indices folded into [0, size) by mirror reflection (tiles a texture seamlessly)."""
    period = 2 * size
    folded = np.mod(index, period)
    out: npt.NDArray[np.intp] = np.where(folded < size, folded, period - 1 - folded)
    return out


def _scaled_patch(
    face: SourceFace, face_width_px: float, margin_faces: float
) -> tuple[npt.NDArray[np.float64], tuple[int, int]]:
    """The face box plus margin, rescaled; and the box's top-left corner inside the patch."""
    x, y, w, h = face.box_px
    m = round(w * margin_faces)
    sx0, sy0 = max(x - m, 0), max(y - m, 0)
    sx1 = min(x + w + m, face.image.shape[1])
    sy1 = min(y + h + m, face.image.shape[0])
    scale = face_width_px / w
    crop = face.image[sy0:sy1, sx0:sx1]
    shape = (max(round((sy1 - sy0) * scale), 1), max(round((sx1 - sx0) * scale), 1), 3)
    # resize maps uint8 to float in [0, 1].
    patch = resize(crop, shape, anti_aliasing=scale < 1.0)  # type: ignore[no-untyped-call]
    return patch, (round((x - sx0) * scale), round((y - sy0) * scale))


def _paste(out: RGBImage, patch: RGBImage, x0: int, y0: int) -> None:
    """Copy ``patch`` into ``out`` with its top-left corner at (x0, y0), clipped."""
    h, w = patch.shape[:2]
    dx0, dy0 = max(x0, 0), max(y0, 0)
    dx1, dy1 = min(x0 + w, out.shape[1]), min(y0 + h, out.shape[0])
    if dx1 <= dx0 or dy1 <= dy0:
        return
    out[dy0:dy1, dx0:dx1] = patch[dy0 - y0 : dy1 - y0, dx0 - x0 : dx1 - x0]


def _to_uint8(image: npt.NDArray[np.float64]) -> RGBImage:
    """A [0, 1] float image to uint8."""
    return np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
