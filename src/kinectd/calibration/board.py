"""Extrinsic calibration from a ChArUco board seen in the sensors' RGB images.

Observations: sensor c sees board placement p, giving the detected corners (pixels) and,
by PnP, ``camera_from_board``. The poses are first chained through the placements from the
reference sensor (its configured pose kept): a placement seen by a placed sensor is placed,
a sensor that sees a placed placement is placed, and so on. Sensors that never see the
board together with another sensor still chain through placements seen at other times.
Then all poses (every sensor but the reference, every placement) are refined jointly by
minimising the corners' reprojection error over every observation (scipy's
``least_squares``, Huber loss).

Pure numpy + scipy. Poses in kinectd's sensor convention; the camera is the RGB camera (its
``world_from_rgb``); ``SensorCalibration.rgb_from_depth`` turns it into the sensor's pose.
Shapes: K corners of one observation, N board corners.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from kinectd.calibration.skeleton import CalibrationError
from kinectd.geometry.camera import Intrinsics, invert_rigid, transform_points

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class BoardObservation:
    camera: int  # index of the sensor
    placement: int  # which board placement
    ids: npt.NDArray[np.intp]  # (K,) corner ids
    corners_px: FloatArray  # (K, 2)
    camera_from_board: FloatArray  # (4, 4) from PnP
    # (K, 3) the corners lifted to 3D by the depth registered to RGB (camera frame, NaN
    # where no depth), when the frame had depth: a check of depth and registration.
    lifted_m: FloatArray | None = None


@dataclass(frozen=True)
class BoardCalibration:
    world_from_camera: list[FloatArray]  # per sensor, (4, 4)
    world_from_board: dict[int, FloatArray]  # per placement
    rms_px: list[float]  # per sensor, reprojection error after refinement
    rms_mm: list[float]  # the same at the board's distance, in millimetres
    observations: list[int]  # per sensor
    # Per sensor, the median distance (mm) between the corners where the calibration puts
    # them and where the sensor's own depth puts them; NaN without depth.
    depth_check_mm: list[float]


def calibrate_board(
    observations: Sequence[BoardObservation],
    intrinsics: Sequence[Intrinsics],
    corners_m: FloatArray,
    world_from_reference: FloatArray,
    names: Sequence[str],
    reference: int = 0,
) -> BoardCalibration:
    """Every camera's pose from board observations (CalibrationError naming the sensors
    that see no board, or none that chains to the reference)."""
    seen = {o.camera for o in observations}
    blind = [names[c] for c in range(len(names)) if c not in seen]
    if blind:
        raise CalibrationError(f"board not found by {', '.join(blind)}: show it to every sensor")
    cameras, boards = _chain(observations, len(names), world_from_reference, reference)
    unplaced = [names[c] for c in range(len(names)) if cameras[c] is None]
    if unplaced:
        raise CalibrationError(
            f"{', '.join(unplaced)}: never saw the board while a calibrated sensor saw it "
            "too; show it to them together with a neighbour"
        )
    placed = [m for m in cameras if m is not None]
    refined_cams, refined_boards = _refine(
        observations, intrinsics, corners_m, placed, boards, reference
    )
    rms_px, rms_mm, counts = _residuals(
        observations, intrinsics, corners_m, refined_cams, refined_boards
    )
    depth = _depth_check_mm(observations, corners_m, refined_cams, refined_boards)
    return BoardCalibration(refined_cams, refined_boards, rms_px, rms_mm, counts, depth)


def _depth_check_mm(
    observations: Sequence[BoardObservation],
    corners_m: FloatArray,
    cameras: Sequence[FloatArray],
    boards: dict[int, FloatArray],
) -> list[float]:
    distances: list[list[float]] = [[] for _ in cameras]
    for o in observations:
        if o.lifted_m is None:
            continue
        camera_from_board = invert_rigid(cameras[o.camera]) @ boards[o.placement]
        predicted = transform_points(camera_from_board, corners_m[o.ids])
        d = np.linalg.norm(predicted - o.lifted_m, axis=-1)
        distances[o.camera] += (d[np.isfinite(d)] * 1000).tolist()
    return [float(np.median(d)) if d else float("nan") for d in distances]


def _chain(
    observations: Sequence[BoardObservation],
    cameras_count: int,
    world_from_reference: FloatArray,
    reference: int,
) -> tuple[list[FloatArray | None], dict[int, FloatArray]]:
    cameras: list[FloatArray | None] = [None] * cameras_count
    cameras[reference] = world_from_reference
    boards: dict[int, FloatArray] = {}
    progress = True
    while progress:
        progress = False
        for o in observations:
            cam = cameras[o.camera]
            if cam is not None and o.placement not in boards:
                boards[o.placement] = cam @ o.camera_from_board
                progress = True
            elif cam is None and o.placement in boards:
                cameras[o.camera] = boards[o.placement] @ invert_rigid(o.camera_from_board)
                progress = True
    return cameras, boards


def _to_vec(m: FloatArray) -> FloatArray:
    return np.concatenate([Rotation.from_matrix(m[:3, :3]).as_rotvec(), m[:3, 3]])


def _to_mat(v: FloatArray) -> FloatArray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(v[:3]).as_matrix()
    out[:3, 3] = v[3:6]
    return out


def _refine(
    observations: Sequence[BoardObservation],
    intrinsics: Sequence[Intrinsics],
    corners_m: FloatArray,
    cameras: list[FloatArray],
    boards: dict[int, FloatArray],
    reference: int,
) -> tuple[list[FloatArray], dict[int, FloatArray]]:
    free = [c for c in range(len(cameras)) if c != reference]
    placements = sorted(boards)
    x0 = np.concatenate(
        [_to_vec(cameras[c]) for c in free] + [_to_vec(boards[p]) for p in placements]
    )

    def unpack(x: FloatArray) -> tuple[list[FloatArray], dict[int, FloatArray]]:
        cams = list(cameras)
        for i, c in enumerate(free):
            cams[c] = _to_mat(x[6 * i : 6 * i + 6])
        base = 6 * len(free)
        bds = {p: _to_mat(x[base + 6 * i : base + 6 * i + 6]) for i, p in enumerate(placements)}
        return cams, bds

    def residuals(x: FloatArray) -> FloatArray:
        cams, bds = unpack(x)
        return np.concatenate(
            [_reprojection(o, intrinsics, corners_m, cams, bds).ravel() for o in observations]
        )

    result = least_squares(residuals, x0, loss="huber", f_scale=1.0, x_scale="jac")
    return unpack(result.x)


def _reprojection(
    o: BoardObservation,
    intrinsics: Sequence[Intrinsics],
    corners_m: FloatArray,
    cameras: Sequence[FloatArray],
    boards: dict[int, FloatArray],
) -> FloatArray:
    """(K, 2) projected minus detected corners of one observation."""
    camera_from_board = invert_rigid(cameras[o.camera]) @ boards[o.placement]
    uv, _ = intrinsics[o.camera].project(transform_points(camera_from_board, corners_m[o.ids]))
    out: FloatArray = uv - o.corners_px
    return out


def _residuals(
    observations: Sequence[BoardObservation],
    intrinsics: Sequence[Intrinsics],
    corners_m: FloatArray,
    cameras: Sequence[FloatArray],
    boards: dict[int, FloatArray],
) -> tuple[list[float], list[float], list[int]]:
    px: list[list[float]] = [[] for _ in cameras]
    mm: list[list[float]] = [[] for _ in cameras]
    for o in observations:
        err = np.linalg.norm(_reprojection(o, intrinsics, corners_m, cameras, boards), axis=-1)
        depth_m = float(np.median((invert_rigid(cameras[o.camera]) @ boards[o.placement])[2, 3]))
        px[o.camera] += err.tolist()
        mm[o.camera] += (err * depth_m / intrinsics[o.camera].fx_px * 1000).tolist()
    rms = [float(np.sqrt(np.mean(np.square(v)))) if v else float("nan") for v in px]
    rms_mm = [float(np.sqrt(np.mean(np.square(v)))) if v else float("nan") for v in mm]
    return rms, rms_mm, [sum(1 for o in observations if o.camera == c) for c in range(len(cameras))]
