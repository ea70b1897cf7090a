"""A printed calibration board in the simulator's RGB images.

The board is a flat print (a grey image, ``px_per_m`` pixels per metre, its top left corner
the board frame's origin, +x along its width, +y down its height, +z out of its back) placed
in the world. Each RGB pixel's ray is intersected with the board's plane and the print
sampled there (bilinear), so the board is seen in perspective with sub-pixel edges, as a
real camera sees it. Pure numpy.

Shapes: H x W image pixels, Hb x Wb print pixels.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from kinectd.geometry.camera import Intrinsics, invert_rigid

FloatArray = npt.NDArray[np.float64]


def _board_hits(
    camera: Intrinsics, world_from_camera: FloatArray, world_from_board: FloatArray
) -> tuple[npt.NDArray[np.intp], FloatArray, FloatArray]:
    """Pixels (flat indices) whose ray meets the board's printed side, the board-frame
    points (N, 2) they meet and their depth along the camera's axis (N,), metres."""
    cam_from_board = invert_rigid(world_from_camera) @ world_from_board
    r, t = cam_from_board[:3, :3], cam_from_board[:3, 3]
    normal = r[:, 2]
    v, u = np.mgrid[0 : camera.height_px, 0 : camera.width_px]
    rays = camera.backproject(u.ravel(), v.ravel(), np.ones(u.size))  # (N, 3), z = 1
    facing = rays @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (normal @ t) / facing
    # In front of the camera, and the printed side (the board's -z) towards it.
    hit = np.isfinite(s) & (s > 0) & (normal @ t > 0)
    points = rays[hit] * s[hit, None]
    board_xy = ((points - t) @ r)[:, :2]
    return np.flatnonzero(hit), board_xy, s[hit]


def paint_board(
    rgb: npt.NDArray[np.uint8],
    print_gray: npt.NDArray[np.uint8],
    px_per_m: float,
    camera: Intrinsics,
    world_from_camera: FloatArray,
    world_from_board: FloatArray,
) -> npt.NDArray[np.uint8]:
    """``rgb`` (H, W, 3) with the board painted where the camera sees its printed face."""
    index, board_xy, _ = _board_hits(camera, world_from_camera, world_from_board)
    px = board_xy * px_per_m
    h, w = print_gray.shape
    inside = (px[:, 0] >= 0) & (px[:, 0] <= w - 1) & (px[:, 1] >= 0) & (px[:, 1] <= h - 1)
    values = _bilinear(print_gray, px[inside])
    out = rgb.copy().reshape(-1, 3)
    out[index[inside]] = np.clip(np.rint(values), 0, 255).astype(np.uint8)[:, None]
    return out.reshape(rgb.shape)


def board_depth_mm(
    camera: Intrinsics,
    world_from_camera: FloatArray,
    world_from_board: FloatArray,
    size_m: tuple[float, float],
) -> npt.NDArray[np.uint16]:
    """A depth image (H, W) uint16 mm of the board alone (0 where the board is not)."""
    index, board_xy, z_m = _board_hits(camera, world_from_camera, world_from_board)
    w_m, h_m = size_m
    inside = (
        (board_xy[:, 0] >= 0)
        & (board_xy[:, 0] <= w_m)
        & (board_xy[:, 1] >= 0)
        & (board_xy[:, 1] <= h_m)
    )
    out = np.zeros(camera.height_px * camera.width_px, dtype=np.uint16)
    out[index[inside]] = np.clip(np.rint(z_m[inside] * 1000.0), 0, 65535).astype(np.uint16)
    return out.reshape(camera.height_px, camera.width_px)


def _bilinear(image: npt.NDArray[np.uint8], xy: FloatArray) -> FloatArray:
    x0 = np.clip(np.floor(xy[:, 0]).astype(np.intp), 0, image.shape[1] - 2)
    y0 = np.clip(np.floor(xy[:, 1]).astype(np.intp), 0, image.shape[0] - 2)
    fx, fy = xy[:, 0] - x0, xy[:, 1] - y0
    img = image.astype(np.float64)
    top = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    bottom = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    out: FloatArray = top * (1 - fy) + bottom * fy
    return out
