"""``kinectd calibrate skeleton``: a recording of someone walking around -> the sensors' poses.

The recording's frames are matched into frame sets (as ``kinectd fuse`` does), the skeletons
of the sets every sensor took part in go to :func:`~kinectd.calibration.skeleton.calibrate_rig`
(the first configured sensor keeps its pose), and the result is written as a new config
file: the input config with every sensor's ``world_from_sensor`` replaced. Residuals per
sensor in mm and a verdict against ``max_residual_mm`` are returned; nothing is written when
calibration is impossible.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kinectd.calibration.skeleton import (
    CalibrationError,
    SensorPose,
    SkeletonCalibrationParams,
    calibrate_rig,
)
from kinectd.config import Config, Matrix4
from kinectd.config_dump import dump_config
from kinectd.offline.fuse import matched_sets

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class CalibrateRequest:
    recording: Path
    out: Path  # the config file to write
    max_residual_mm: float = 60.0
    fps: float = 30.0
    params: SkeletonCalibrationParams = dataclasses.field(default_factory=SkeletonCalibrationParams)


@dataclass(frozen=True)
class CalibrateResult:
    poses: dict[str, SensorPose]
    frame_sets: int

    def warnings(self, max_residual_mm: float) -> list[str]:
        return [
            f"{name}: residual {p.residual_m * 1000:.0f} mm > {max_residual_mm:.0f} mm"
            for name, p in self.poses.items()
            if p.residual_m * 1000 > max_residual_mm
        ]


def skeleton_arrays(
    recording: Path, sensors: list[str], fps: float
) -> tuple[FloatArray, npt.NDArray[np.uint8]]:
    """(T, C, J, 3) joints in each sensor's frame and (T, C, J) states of the complete sets."""
    joints, states = [], []
    for matched in matched_sets(recording, sensors, fps):
        if len(matched.frames) != len(sensors):
            continue
        by_name = {f.sensor: f for f in matched.frames}
        joints.append([by_name[s].joints_m for s in sensors])
        states.append([by_name[s].states for s in sensors])
    if not joints:
        raise CalibrationError(
            f"{recording}: no frame set with every sensor ({', '.join(sensors)}): is it a "
            "recording of this rig?"
        )
    return np.asarray(joints, dtype=np.float64), np.asarray(states, dtype=np.uint8)


def run_calibrate(request: CalibrateRequest, cfg: Config) -> CalibrateResult:
    """Calibrate from ``request.recording`` and write ``request.out`` (CalibrationError: not
    written)."""
    names = [s.name for s in cfg.sensors]
    joints, states = skeleton_arrays(request.recording, names, request.fps)
    reference = cfg.sensors[0].calibration().world_from_sensor
    poses = calibrate_rig(joints, states, names, reference, params=request.params)
    sensors = tuple(
        dataclasses.replace(
            s,
            position_m=None,
            target_m=None,
            world_from_sensor=_rows(poses[s.name].world_from_sensor),
        )
        for s in cfg.sensors
    )
    request.out.write_text(dump_config(dataclasses.replace(cfg, sensors=sensors)))
    return CalibrateResult(poses, len(joints))


def _rows(m: FloatArray) -> Matrix4:
    # Re-orthonormalised to the precision the config's rigidity check asks for.
    u, _, vt = np.linalg.svd(m[:3, :3])
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = u @ vt, m[:3, 3]
    r = [[round(float(x), 9) for x in row] for row in out]
    return (
        (r[0][0], r[0][1], r[0][2], r[0][3]),
        (r[1][0], r[1][1], r[1][2], r[1][3]),
        (r[2][0], r[2][1], r[2][2], r[2][3]),
        (r[3][0], r[3][1], r[3][2], r[3][3]),
    )
