"""``kinectd calibrate skeleton | board``: a recording -> the sensors' poses, as a config.

``board``: a ChArUco board held in front of the sensors (:mod:`kinectd.calibration.board`);
every ``every``-th frame set is a placement, detected in each sensor's RGB.

``skeleton``: someone walking around.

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

from kinectd.calibration.board import BoardCalibration, BoardObservation, calibrate_board
from kinectd.calibration.skeleton import (
    CalibrationError,
    SensorPose,
    SkeletonCalibrationParams,
    calibrate_rig,
)
from kinectd.calibration.timing import Track, common_timeline
from kinectd.config import Config, Matrix4, SensorConfig, SensorDriver
from kinectd.config_dump import dump_config
from kinectd.geometry.camera import Intrinsics, invert_rigid
from kinectd.geometry.depth import depth_at_pixels
from kinectd.geometry.registration import DepthRegistration
from kinectd.offline.fuse import matched_sets, sensor_names
from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.messages import FrameMessage, frame_from_envelope
from kinectd.recording.mcap_file import read_recording
from kinectd.vision.charuco import BoardSpec, board_corners_m, board_pose, detect_board

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class CalibrateRequest:
    recordings: tuple[Path, ...]  # takes of one rig (sensors not moved): pooled
    out: Path  # the config file to write
    max_residual_mm: float = 100.0
    fps: float = 30.0
    params: SkeletonCalibrationParams = dataclasses.field(default_factory=SkeletonCalibrationParams)


@dataclass(frozen=True)
class CalibrateResult:
    poses: dict[str, SensorPose]
    frame_sets: int
    # None: the config's sensors; else why the recording's sensors were used instead.
    rig_note: str | None = None

    def warnings(self, max_residual_mm: float) -> list[str]:
        return [
            f"{name}: residual {p.residual_m * 1000:.0f} mm > {max_residual_mm:.0f} mm"
            for name, p in self.poses.items()
            if p.residual_m * 1000 > max_residual_mm
        ]


def timeline_arrays(
    recording: Path, sensors: list[str]
) -> tuple[FloatArray, npt.NDArray[np.uint8]]:
    """(T, C, J, 3) joints and (T, C, J) states, every sensor resampled at the first sensor's
    frame times (:mod:`kinectd.calibration.timing`): frame sets pair frames up to half a
    period apart, which a walking person turns into a rotation error of about a degree."""
    frames: dict[str, list[FrameMessage]] = {s: [] for s in sensors}
    for rec in read_recording(recording, topics=["frame."]):
        try:
            frame = frame_from_envelope(decode(rec.parts))
        except ProtocolError:
            continue  # counted by the reader's stats elsewhere; a bad frame is not a pose
        if frame.sensor in frames:
            frames[frame.sensor].append(frame)
    empty = [s for s, f in frames.items() if len(f) < 2]
    if empty:
        raise CalibrationError(
            f"{recording}: no frames of {', '.join(empty)}: is it a recording of this rig?"
        )
    tracks = [
        Track(
            np.array([f.host_ts_ns for f in frames[s]], dtype=np.int64),
            np.array([f.joints_m for f in frames[s]], dtype=np.float64),
            np.array([f.states for f in frames[s]], dtype=np.uint8),
        )
        for s in sensors
    ]
    return common_timeline(tracks)


def run_calibrate(request: CalibrateRequest, cfg: Config | None) -> CalibrateResult:
    """Calibrate from ``request.recordings`` (their frame sets pooled) and write
    ``request.out`` (CalibrationError: not written). ``cfg`` None: the default config, or
    the recording's own sensors where it names none of them (see :func:`rig_for`)."""
    cfg, rig_note = (cfg, None) if cfg is not None else rig_for(request.recordings[0], Config())
    names = [s.name for s in cfg.sensors]
    parts = [timeline_arrays(recording, names) for recording in request.recordings]
    joints = np.concatenate([j for j, _ in parts])
    states = np.concatenate([s for _, s in parts])
    reference = cfg.sensors[0].calibration().world_from_sensor
    poses = calibrate_rig(joints, states, names, reference, params=request.params)
    sensors = tuple(
        dataclasses.replace(
            s,
            position_m=None,
            target_m=None,
            world_from_sensor=config_rows(poses[s.name].world_from_sensor),
        )
        for s in cfg.sensors
    )
    request.out.write_text(dump_config(dataclasses.replace(cfg, sensors=sensors)))
    return CalibrateResult(poses, len(joints), rig_note)


def rig_for(recording: Path, cfg: Config) -> tuple[Config, str | None]:
    """``cfg``, or, when it names none of the recording's sensors (an imported take with
    no config given), ``cfg`` with one replay sensor per recorded one, the first at the
    world origin; with a note saying so."""
    recorded = sensor_names(recording)
    if any(s.name in recorded for s in cfg.sensors):
        return cfg, None
    identity = config_rows(np.eye(4))
    sensors = tuple(
        SensorConfig(name, SensorDriver.REPLAY, world_from_sensor=identity) for name in recorded
    )
    if not sensors:
        raise CalibrationError(f"{recording}: no sensors' frames in it")
    note = (
        f"the config names none of the recording's sensors: calibrating "
        f"{', '.join(recorded)} as replay sensors, {recorded[0]} at the world origin"
    )
    return dataclasses.replace(cfg, sensors=sensors), note


def config_rows(m: FloatArray) -> Matrix4:
    """A 4 x 4 pose as the config's ``world_from_sensor`` rows, re-orthonormalised to the
    precision the config's rigidity check asks for."""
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


@dataclass(frozen=True)
class BoardRequest:
    recording: Path
    out: Path
    spec: BoardSpec = dataclasses.field(default_factory=BoardSpec)
    max_residual_mm: float = 5.0
    every: int = 15  # use every n-th frame set (the board is held still for a while)
    fps: float = 30.0


@dataclass(frozen=True)
class BoardResult:
    calibration: BoardCalibration
    placements: int
    names: list[str]

    def warnings(self, max_residual_mm: float, max_depth_mm: float = 30.0) -> list[str]:
        cal = self.calibration
        out = [
            f"{name}: residual {mm:.1f} mm > {max_residual_mm:.1f} mm"
            for name, mm in zip(self.names, cal.rms_mm, strict=True)
            if mm > max_residual_mm
        ]
        # A sensor whose depth disagrees with its RGB has a wrong rgb_from_depth or intrinsics.
        out += [
            f"{name}: its depth puts the board {mm:.0f} mm from where its RGB does (> "
            f"{max_depth_mm:.0f} mm): check its rgb_from_depth and intrinsics"
            for name, mm in zip(self.names, cal.depth_check_mm, strict=True)
            if mm > max_depth_mm
        ]
        return out


def board_observations(
    recording: Path, names: list[str], request: BoardRequest
) -> tuple[list[BoardObservation], list[Intrinsics], int]:
    """Board detections in every ``every``-th frame set's RGB images; each set is a placement."""
    observations: list[BoardObservation] = []
    intrinsics: dict[str, Intrinsics] = {}
    placements = 0
    for k, matched in enumerate(matched_sets(recording, names, request.fps)):
        if k % request.every:
            continue
        found = False
        for frame in matched.frames:
            intrinsics.setdefault(frame.sensor, frame.calibration.rgb)
            if frame.rgb is None:
                continue
            view = detect_board(frame.rgb, request.spec)
            pose = None if view is None else board_pose(view, request.spec, frame.calibration.rgb)
            if view is not None and pose is not None:
                c = names.index(frame.sensor)
                lifted = _lift(frame, view.corners_px)
                observations.append(BoardObservation(c, k, view.ids, view.corners_px, pose, lifted))
                found = True
        placements += int(found)
    missing = [n for n in names if n not in intrinsics]
    if missing:
        raise CalibrationError(f"{recording}: no frames of {', '.join(missing)}")
    return observations, [intrinsics[n] for n in names], placements


def _lift(frame: FrameMessage, corners_px: FloatArray) -> FloatArray | None:
    """(K, 3) the corners in the RGB camera's frame at the depth registered to RGB, or None
    without depth (NaN rows where no depth lands near a corner)."""
    if frame.depth_mm is None:
        return None
    cal = frame.calibration
    registered = DepthRegistration(cal.depth, cal.rgb, cal.rgb_from_depth).apply(frame.depth_mm)
    z_m = depth_at_pixels(registered, corners_px, half_px=2)
    out: FloatArray = cal.rgb.backproject(corners_px[:, 0], corners_px[:, 1], z_m)
    return out


def run_calibrate_board(request: BoardRequest, cfg: Config) -> BoardResult:
    """Calibrate from the board in ``request.recording``'s RGB; write ``request.out``."""
    names = [s.name for s in cfg.sensors]
    observations, intrinsics, placements = board_observations(request.recording, names, request)
    calibrations = [s.calibration() for s in cfg.sensors]
    reference = calibrations[0].world_from_sensor @ invert_rigid(calibrations[0].rgb_from_depth)
    result = calibrate_board(
        observations, intrinsics, board_corners_m(request.spec), reference, names
    )
    sensors = tuple(
        dataclasses.replace(
            s,
            position_m=None,
            target_m=None,
            # The board gives the RGB camera's pose; the sensor frame is the depth camera's.
            world_from_sensor=config_rows(world_from_rgb @ cal.rgb_from_depth),
        )
        for s, cal, world_from_rgb in zip(
            cfg.sensors, calibrations, result.world_from_camera, strict=True
        )
    )
    request.out.write_text(dump_config(dataclasses.replace(cfg, sensors=sensors)))
    return BoardResult(result, placements, names)
