"""Ground-truth tracks for the simulator: a built-in procedural motion or a BVH capture.

A *motion spec* is ``builtin:NAME`` (``walk_circle``, ``turn_in_place``, ``punches``) or the
path of a BVH file. Either becomes a dense truth track, (K,) times and (K, J, 3) world
joints sampled at ``truth_fps`` (120 by default: the sensors expose at their own instants
and the track is interpolated there, so it must be finer than their 30 fps), placed so the
actor's path is centred on the rig's axis and the feet touch the floor, then optionally moved
horizontally by an offset (an actor who does not stand in the middle of the rig).
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Real
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kinectd.sim.bvh import read_bvh, resample, to_kinect_v1
from kinectd.sim.motion import ProceduralMotion, procedural_motion
from kinectd.validation import ParamError

FloatArray = npt.NDArray[np.float64]

BUILTIN_PREFIX = "builtin:"
DEFAULT_TRUTH_FPS = 120.0


@dataclass(frozen=True)
class TruthTrack:
    """(K,) times in seconds from 0 and (K, J, 3) world joints; ``source`` names the motion."""

    times_s: FloatArray
    joints_world_m: FloatArray
    source: str

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1] - self.times_s[0])


def builtin_names() -> list[str]:
    return [m.value for m in ProceduralMotion]


def load_truth(
    spec: str,
    seconds: float | None,
    truth_fps: float = DEFAULT_TRUTH_FPS,
    start_s: float = 0.0,
    offset_m: tuple[float, float] = (0.0, 0.0),
) -> TruthTrack:
    """The truth track of a motion spec, cut to ``seconds`` (None: a built-in runs 8 s, a
    BVH its whole length) from ``start_s`` into a BVH (a long walk leaves the rig: pick the
    part to stage), then moved by ``offset_m`` = (x, z) metres from the rig's axis (after a
    BVH's path is centred; a built-in motion is already centred). Errors name the spec (and
    for BVH the file and line)."""
    if seconds is not None and not (np.isfinite(seconds) and seconds > 0):
        raise ParamError("seconds", "a number > 0", seconds)
    check_offset(offset_m, "offset_m")
    if spec in builtin_names():  # a bare built-in name, as kinectd demo --motion takes it
        spec = BUILTIN_PREFIX + spec
    if spec.startswith(BUILTIN_PREFIX):
        name = spec[len(BUILTIN_PREFIX) :]
        if name not in builtin_names():
            raise ParamError(
                "motion", f"one of {', '.join(BUILTIN_PREFIX + n for n in builtin_names())}", spec
            )
        length_s = 8.0 if seconds is None else seconds
        joints = procedural_motion(name, length_s, truth_fps)
        return _track(_offset(joints, offset_m), truth_fps, spec)
    path = Path(spec)
    if path.suffix.lower() != ".bvh":
        names = ", ".join(builtin_names())
        raise ParamError(
            "motion", f"a built-in motion ({names}, or builtin:NAME) or a .bvh file", spec
        )
    positions, frame_time_s = to_kinect_v1(read_bvh(path))
    joints = resample(positions, frame_time_s, truth_fps)
    if not (np.isfinite(start_s) and 0.0 <= start_s < joints.shape[0] / truth_fps):
        raise ParamError(
            "start_s", f"a time in [0, {joints.shape[0] / truth_fps:.2f}) s of {path}", start_s
        )
    joints = joints[round(start_s * truth_fps) :]
    if seconds is not None:
        joints = joints[: max(2, round(seconds * truth_fps) + 1)]
    return _track(_offset(_centred(joints), offset_m), truth_fps, str(path))


def _track(joints: FloatArray, fps: float, source: str) -> TruthTrack:
    if joints.shape[0] < 2:
        raise ParamError(f"motion {source!r}", "at least two samples", joints.shape[0])
    return TruthTrack(np.arange(joints.shape[0]) / fps, joints, source)


def _centred(joints: FloatArray) -> FloatArray:
    """Shift horizontally so the middle of the hip's path is at the origin (the rig's axis)."""
    hips = joints[:, 0, :]
    middle = 0.5 * (np.nanmin(hips, axis=0) + np.nanmax(hips, axis=0))
    out = joints.copy()
    out[..., 0] -= middle[0]
    out[..., 2] -= middle[2]
    return out


def check_offset(offset_m: object, option: str) -> None:
    """Raise a ParamError naming ``option`` unless ``offset_m`` is two finite numbers (x, z)."""
    values = list(offset_m) if isinstance(offset_m, (tuple, list)) else None
    if (
        values is None
        or len(values) != 2
        or not all(isinstance(v, Real) and not isinstance(v, bool) for v in values)
        or not np.all(np.isfinite(np.asarray(values, dtype=np.float64)))
    ):
        raise ParamError(option, "two finite numbers (x, z) in metres", offset_m)


def _offset(joints: FloatArray, offset_m: tuple[float, float]) -> FloatArray:
    """Move every joint horizontally by ``offset_m`` = (x, z)."""
    out = joints.copy()
    out[..., 0] += offset_m[0]
    out[..., 2] += offset_m[1]
    return out


def turned(track: TruthTrack, heading_deg: float, centre_xz: tuple[float, float]) -> TruthTrack:
    """The track turned by ``heading_deg`` about the vertical through ``centre_xz`` (x, z).

    Positive turns the actor from facing +z toward +x (a right-handed turn about +y): an actor
    placed at an offset, turned about its own path's centre.
    """
    if heading_deg == 0.0:
        return track
    a = np.radians(heading_deg)
    c, s = np.cos(a), np.sin(a)
    out = track.joints_world_m.copy()
    x = out[..., 0] - centre_xz[0]
    z = out[..., 2] - centre_xz[1]
    out[..., 0] = centre_xz[0] + c * x + s * z
    out[..., 2] = centre_xz[1] - s * x + c * z
    return TruthTrack(track.times_s, out, track.source)


def path_radius_m(track: TruthTrack) -> float:
    """How far from the rig's axis the hip centre goes (horizontal), metres."""
    hips = track.joints_world_m[:, 0, :]
    return float(np.nanmax(np.hypot(hips[:, 0], hips[:, 2])))
