"""ChArUco boards (OpenCV 5's aruco module): the printable board, its detection in an RGB
image and the camera's pose from it.

Like :mod:`kinectd.vision.faces`, this is OpenCV's side of kinectd (the ``vision`` package is
the only code that imports cv2). Poses come out in kinectd's sensor convention (+x the
camera's left, +y up, +z forward: ``u = cx - fx x / z``); OpenCV's camera frame (+x right,
+y down) is converted with F = diag(-1, -1, 1).

Shapes: K detected corners, N board corners.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from kinectd.geometry.camera import Intrinsics

FloatArray = npt.NDArray[np.float64]
_FLIP = np.diag([-1.0, -1.0, 1.0])


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: squares, their size and the markers' (metres), the dictionary.

    The default, 5 x 4 squares of 20 cm (1.0 x 0.8 m, an A0 poster), is decodable by a
    Kinect v1's 640x480 RGB camera from 2.5 m: a marker cell is then ~4.5 px.
    """

    squares_x: int = 5
    squares_y: int = 4
    square_m: float = 0.20
    marker_m: float = 0.15
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3:
            raise ValueError(
                f"board: at least 3 x 3 squares, got {self.squares_x} x {self.squares_y}"
            )
        if not 0 < self.marker_m < self.square_m:
            raise ValueError(
                f"board: 0 < marker_m < square_m, got {self.marker_m}, {self.square_m}"
            )
        if not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"board: unknown ArUco dictionary {self.dictionary!r}")

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m


def _board(spec: BoardSpec) -> cv2.aruco.CharucoBoard:
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    return cv2.aruco.CharucoBoard(
        (spec.squares_x, spec.squares_y), spec.square_m, spec.marker_m, dictionary
    )


def board_image(spec: BoardSpec, px_per_m: float = 2000.0) -> npt.NDArray[np.uint8]:
    """The board as a grey image (H, W) for printing, ``px_per_m`` pixels per metre; its top
    left corner is the board frame's origin, +x along the width, +y down the height."""
    w_m, h_m = spec.size_m
    size = (round(w_m * px_per_m), round(h_m * px_per_m))
    out: npt.NDArray[np.uint8] = np.asarray(_board(spec).generateImage(size), dtype=np.uint8)
    return out


def board_corners_m(spec: BoardSpec) -> FloatArray:
    """(N, 3) the inner chessboard corners in the board frame (metres, z = 0), by corner id."""
    out: FloatArray = np.asarray(_board(spec).getChessboardCorners(), dtype=np.float64)
    return out.reshape(-1, 3)


@dataclass(frozen=True)
class BoardView:
    ids: npt.NDArray[np.intp]  # (K,) corner ids
    corners_px: FloatArray  # (K, 2) their pixel positions (u right, v down)


def detect_board(rgb: npt.NDArray[np.uint8], spec: BoardSpec) -> BoardView | None:
    """The board's inner corners found in an RGB image (H, W, 3), or None (fewer than 4)."""
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(_board(spec)).detectBoard(gray)
    if ids is None or len(ids) < 4:
        return None
    return BoardView(
        np.asarray(ids, dtype=np.intp).ravel(), np.asarray(corners, dtype=np.float64).reshape(-1, 2)
    )


def camera_matrix(k: Intrinsics) -> FloatArray:
    """OpenCV's K of kinectd intrinsics (the same numbers: only the axes' signs differ)."""
    return np.array([[k.fx_px, 0.0, k.cx_px], [0.0, k.fy_px, k.cy_px], [0.0, 0.0, 1.0]])


def board_pose(view: BoardView, spec: BoardSpec, intrinsics: Intrinsics) -> FloatArray | None:
    """``camera_from_board`` (4 x 4, kinectd sensor convention) from one view, or None when
    the corners are too few or collinear for a unique pose."""
    if len(view.ids) < 6:
        return None
    object_points = board_corners_m(spec)[view.ids]
    ok, rvec, tvec = cv2.solvePnP(
        object_points,
        view.corners_px,
        camera_matrix(intrinsics),
        None,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        return None
    r_cv, _ = cv2.Rodrigues(rvec)
    out = np.eye(4)
    out[:3, :3] = _FLIP @ r_cv
    out[:3, 3] = _FLIP @ np.asarray(tvec, dtype=np.float64).ravel()
    return out
