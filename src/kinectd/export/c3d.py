"""Fused skeletons as a C3D file (one 3D point per joint) for biomechanics tools.

The file is written by ezc3d (pyomeca's C3D library, the ``export`` extra); this is the only
module importing it. What goes in (docs/export.md, "C3D"):

- ``POINT:LABELS`` the joint names, ``POINT:UNITS`` ``mm`` (positions are scaled from
  metres), floating-point storage (``POINT:SCALE`` -1), kinectd's world axes unchanged
  (+y up), said to viewers by ``POINT:X_SCREEN`` ``+X`` and ``POINT:Y_SCREEN`` ``+Y``;
- frame k of the file is skeleton k (C3D samples uniformly), except that an interval of
  n >= 1.5 median intervals (a lost frame set) leaves round(n) - 1 frames of invalid
  points, so later frames keep their time; ``POINT:RATE`` is one over the slope of the
  least-squares line through the skeletons' (frame, time) (jitter averages out);
- a joint not tracked, or without a finite position, is an invalid point: residual -1, the
  C3D convention; every other point has residual 0 (computed, not measured by cameras).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from kinectd.errors import KinectdError
from kinectd.export.table import SkeletonTrack
from kinectd.skeleton.states import TrackingState

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

DEFAULT_RATE_HZ = 30.0  # a single skeleton has no interval to measure: the Kinect's rate
INSTALL_HINT = "pip install 'kinectd[export]'"


class C3dExportError(KinectdError, ValueError):
    """A C3D file cannot be written (a bad file name, or ezc3d not installed)."""


@dataclass(frozen=True)
class C3dPoints:
    """What a C3D file holds, in its layout.

    Attributes:
        rate_hz: the point rate.
        frames: (T,) the file frame (0-based) of each of the track's skeletons.
        points_mm: (4, J, F) x, y, z in millimetres and 1 (homogeneous), NaN when invalid.
        residuals: (1, J, F) 0 for a valid point, -1 for an invalid one.
        labels: the J point labels.
    """

    rate_hz: float
    frames: npt.NDArray[np.int64]
    points_mm: FloatArray
    residuals: FloatArray
    labels: tuple[str, ...]


def frame_grid(
    times_s: FloatArray, default_rate_hz: float = DEFAULT_RATE_HZ
) -> tuple[float, npt.NDArray[np.int64]]:
    """The point rate and the (T,) file frame of each of T skeletons at ``times_s``.

    Every skeleton gets a frame of its own (jitter never merges two); an interval of n
    median intervals (n >= 1.5) skips round(n) - 1 frames. The rate: one over the slope of
    the least-squares line of time against frame. Raises ValueError when the times do not
    increase.
    """
    if len(times_s) < 2:
        return default_rate_hz, np.zeros(len(times_s), dtype=np.int64)
    intervals_s = np.diff(times_s)
    period_s = float(np.median(intervals_s))
    if not period_s > 0 or np.any(intervals_s < 0):
        raise ValueError(
            f"skeleton times: expected increasing times, got a median interval of {period_s} s"
        )
    steps = np.maximum(1, np.rint(intervals_s / period_s)).astype(np.int64)
    frames = np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)
    # A line through every skeleton averages the frame sets' jitter out (a simulated 20 s
    # walk at 30 Hz: 30.0009 Hz fitted, 30.03 from the median interval, 30.01 end to end).
    df = frames - frames.mean()
    period_fit_s = float(np.dot(df, times_s - times_s.mean()) / np.dot(df, df))
    return 1.0 / period_fit_s, frames


def c3d_points(
    track: SkeletonTrack, labels: Sequence[str], default_rate_hz: float = DEFAULT_RATE_HZ
) -> C3dPoints:
    """The track's joints as C3D points (layout in :class:`C3dPoints`)."""
    _, j, _ = track.positions_m.shape
    if len(labels) != j:
        raise ValueError(f"labels: {len(labels)} names for skeletons of {j} joints")
    rate_hz, frames = frame_grid(track.times_s, default_rate_hz)
    count = int(frames[-1]) + 1 if len(frames) else 0
    points = np.full((4, j, count), np.nan)
    points[3] = 1.0
    residuals = np.full((1, j, count), -1.0)
    valid = np.all(np.isfinite(track.positions_m), axis=-1) & (
        track.states != TrackingState.NOT_TRACKED
    )  # (T, J)
    mm = np.where(valid[..., None], track.positions_m * 1000.0, np.nan)  # (T, J, 3)
    points[:3, :, frames] = mm.transpose(2, 1, 0)
    residuals[0, :, frames] = np.where(valid, 0.0, -1.0)
    return C3dPoints(rate_hz, frames, points, residuals, tuple(labels))


def check_path(path: Path) -> None:
    """Raise C3dExportError unless ``path`` ends in ``.c3d``."""
    if path.suffix != ".c3d":
        # ezc3d appends ".c3d" to any other name: the file would not be where it was asked.
        raise C3dExportError(f"{path}: a C3D file name must end in .c3d")


def require_ezc3d() -> Any:
    """The ezc3d module, or C3dExportError naming the extra that installs it."""
    try:
        import ezc3d  # noqa: PLC0415 (an optional extra, needed only here)
    except ImportError as exc:
        raise C3dExportError(f"C3D export needs ezc3d: {INSTALL_HINT} ({exc})") from exc
    return ezc3d


def write_c3d(points: C3dPoints, path: Path) -> None:
    """Write ``points`` as a C3D file at ``path`` (which must end in ``.c3d``)."""
    check_path(path)
    c3d = require_ezc3d().c3d()
    point = c3d["parameters"]["POINT"]
    point["RATE"]["value"] = [points.rate_hz]
    point["LABELS"]["value"] = list(points.labels)
    point["UNITS"]["value"] = ["mm"]
    c3d["data"]["points"] = points.points_mm
    c3d["data"]["meta_points"]["residuals"] = points.residuals
    c3d.add_parameter("POINT", "X_SCREEN", ["+X"])
    c3d.add_parameter("POINT", "Y_SCREEN", ["+Y"])
    c3d.write(str(path))
    log.debug("%s: %d frames of %d points", path, points.points_mm.shape[2], len(points.labels))
