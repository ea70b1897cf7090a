"""Frame-set scenes (kinectd.viewer.scene) logged to rerun: the only module importing rerun.

rerun-sdk is an optional extra (``pip install 'kinectd[viewer]'``, ~540 MB installed), so it
is imported when a logger is made, with :class:`ViewerUnavailableError` naming the extra when
it is missing.

Entities (docs/viewer.md): ``world`` (static, right-handed, +y up);
``world/sensors/<s>/points`` (Points3D, world), ``world/sensors/<s>/skeleton`` (LineStrips3D,
world), ``world/sensors/<s>/frustum`` (Transform3D = world_from_sensor + Pinhole of the depth
camera, coloured when facing); ``world/unified/skeleton`` (LineStrips3D) and
``world/unified/joints`` (Points3D, coloured by source sensor); ``facing/<s>`` (Scalars, 1 =
facing) and ``log/frame_set`` (TextLog). Timelines: ``frame_set`` (the set's seq) and
``recording_time`` (seconds since the first set logged).
"""

from __future__ import annotations

import logging
import urllib.parse
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from kinectd.errors import KinectdError
from kinectd.viewer.scene import FrameSetScene, SensorScene, UnifiedScene

if TYPE_CHECKING:
    import rerun

log = logging.getLogger(__name__)

APPLICATION_ID = "kinectd"
FRAME_SET_TIMELINE = "frame_set"
TIME_TIMELINE = "recording_time"
INSTALL_HINT = "pip install 'kinectd[viewer]'"

POINT_RADIUS_M = 0.006
BONE_RADIUS_M = 0.008
FACING_BONE_RADIUS_M = 0.016
JOINT_RADIUS_M = 0.025
UNIFIED_RGB = (255, 255, 255)
NOT_FACING_RGB = (110, 110, 110)


class ViewerUnavailableError(KinectdError, RuntimeError):
    """rerun-sdk is not installed (the ``viewer`` extra)."""


def require_rerun() -> None:
    """Raise :class:`ViewerUnavailableError` now, before anything is written, if rerun-sdk
    is missing."""
    _rerun()


def _rerun() -> ModuleType:
    try:
        import rerun as rr  # noqa: PLC0415 (an optional extra: imported only when used)
    except ImportError as exc:
        raise ViewerUnavailableError(
            f"the viewer needs rerun-sdk, which is not installed: {INSTALL_HINT}"
        ) from exc
    return rr


def sensor_path(sensor: str, part: str) -> str:
    return f"world/sensors/{sensor}/{part}"


def facing_path(sensor: str) -> str:
    return f"facing/{sensor}"


class SceneLogger:
    """One rerun recording stream; scenes go to whatever sinks it was given (save, serve,
    spawn), in order, each at its own step of the timelines."""

    def __init__(self, recording_id: str | None = None) -> None:
        self._rr = _rerun()
        self._rec: rerun.RecordingStream = self._rr.RecordingStream(
            APPLICATION_ID, recording_id=recording_id
        )
        # The scene's own timelines say when; the wall clock of logging says nothing.
        self._rec.set_log_time_enabled(False)
        self._sensors: list[str] = []  # every sensor seen so far
        self.scenes_logged = 0

    def save(self, path: Path) -> None:
        """Write everything logged from now on into the .rrd file ``path``."""
        self._rec.save(path)
        self._log_static()

    def serve_web(self, web_port: int, grpc_port: int) -> str:
        """Serve the data (gRPC relay) and the web viewer over HTTP on this machine (no
        internet needed: the viewer ships inside rerun-sdk); the viewer's URL."""
        relay_uri: str = self._rec.serve_relay(grpc_port=grpc_port)
        self._rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=relay_uri)
        self._log_static()
        return f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(relay_uri, safe=':/')}"

    def spawn(self) -> None:
        """Start the native viewer (rerun-sdk's ``rerun`` binary) and stream to it."""
        import rerun_cli  # noqa: PLC0415 (part of rerun-sdk, the optional extra)

        binary = Path(rerun_cli.__file__).parent / "rerun"
        self._rr.spawn(
            recording=self._rec, executable_path=str(binary) if binary.exists() else None
        )
        self._log_static()

    def _log_static(self) -> None:
        rr = self._rr
        self._rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)

    def log(self, scene: FrameSetScene) -> None:
        """Log one frame set at its own step of both timelines."""
        rr, rec = self._rr, self._rec
        rec.set_time(FRAME_SET_TIMELINE, sequence=scene.seq)
        rec.set_time(TIME_TIMELINE, duration=scene.time_s)
        present = [s.name for s in scene.sensors]
        self._sensors += [n for n in present if n not in self._sensors]
        for sensor in scene.sensors:
            self._log_sensor(sensor)
        for name in self._sensors:
            if name not in present:
                # A sensor missing from this set: its last cloud and skeleton go away.
                rec.log(sensor_path(name, "points"), rr.Clear(recursive=False))
                rec.log(sensor_path(name, "skeleton"), rr.Clear(recursive=False))
        if scene.unified is not None:
            self._log_unified(scene.unified)
        rec.log("log/frame_set", rr.TextLog(_summary(scene)))
        self.scenes_logged += 1

    def _log_sensor(self, s: SensorScene) -> None:
        rr, rec = self._rr, self._rec
        colour = [int(c) for c in s.colour_rgb]
        rec.log(
            sensor_path(s.name, "points"),
            rr.Points3D(s.points_world_m, colors=s.point_colours_rgb, radii=POINT_RADIUS_M),
        )
        rec.log(
            sensor_path(s.name, "skeleton"),
            rr.LineStrips3D(
                s.bones_world_m,
                colors=colour,
                radii=FACING_BONE_RADIUS_M if s.facing else BONE_RADIUS_M,
            ),
        )
        cal = s.calibration
        k = cal.depth
        pose = cal.world_from_sensor
        rec.log(
            sensor_path(s.name, "frustum"),
            rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]),
            rr.Pinhole(
                image_from_camera=np.array(
                    [[k.fx_px, 0.0, k.cx_px], [0.0, k.fy_px, k.cy_px], [0.0, 0.0, 1.0]]
                ),
                resolution=[k.width_px, k.height_px],
                # Kinect skeleton space: +x left, +y up, +z forward (u = cx - fx x / z).
                camera_xyz=rr.ViewCoordinates.LUF,
                image_plane_distance=s.frustum_depth_m,
                color=colour if s.facing is not False else list(NOT_FACING_RGB),
            ),
        )
        if s.facing is not None:
            rec.log(facing_path(s.name), rr.Scalars(1.0 if s.facing else 0.0))

    def _log_unified(self, u: UnifiedScene) -> None:
        rr, rec = self._rr, self._rec
        rec.log(
            "world/unified/skeleton",
            rr.LineStrips3D(u.bones_world_m, colors=list(UNIFIED_RGB), radii=BONE_RADIUS_M),
        )
        rec.log(
            "world/unified/joints",
            rr.Points3D(u.positions_m, colors=u.joint_colours_rgb, radii=JOINT_RADIUS_M),
        )

    def close(self) -> None:
        """Flush what was logged to the sinks and disconnect them (a saved .rrd is complete
        after this)."""
        self._rec.flush()
        self._rec.disconnect()


class SinkKind(Enum):
    SAVE = "save"  # an .rrd file
    WEB = "web"  # the web viewer, served from this process
    SPAWN = "spawn"  # the native viewer, as its own process


@dataclass(frozen=True)
class Sink:
    """Where the logged scenes go; ``path`` for SAVE, the ports for WEB."""

    kind: SinkKind
    path: Path | None = None
    web_port: int = 9090
    grpc_port: int = 9876


def open_logger(sink: Sink) -> tuple[SceneLogger, str | None]:
    """A logger connected to ``sink``, and the web viewer's URL (WEB only)."""
    logger = SceneLogger()
    if sink.kind is SinkKind.SAVE:
        if sink.path is None:
            raise ValueError("a SAVE sink needs a path")
        logger.save(sink.path)
        return logger, None
    if sink.kind is SinkKind.WEB:
        return logger, logger.serve_web(sink.web_port, sink.grpc_port)
    logger.spawn()
    return logger, None


def _summary(scene: FrameSetScene) -> str:
    names = ", ".join(s.name for s in scene.sensors) or "none"
    if scene.unified is None:
        return f"set {scene.seq}: sensors {names}"
    facing = ", ".join(scene.unified.facing) or "none"
    stale = " (stale)" if scene.unified.stale else ""
    return f"set {scene.seq}: sensors {names}; facing {facing}{stale}"
