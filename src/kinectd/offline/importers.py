"""``kinectd import``: skeleton-only recordings made elsewhere -> one kinectd recording.

Formats:

- ``nw-ucla``: the Northwestern-UCLA Multiview Action3D JSON conversion, one file per view
  of a take (``aAA_sSS_eEE_vNN.json``: ``{"file_name", "skeletons": [[[x, y, z] x 20] x T],
  "label"}``, metres, each sensor's Kinect v1 skeleton space). The files carry no
  timestamps, no tracking states, and the views of one take have different frame counts
  (each tracker dropped different frames). Alignment: every view is assumed to span the
  same interval, at 30 fps for the longest one, so view c's frame i is stamped
  ``i * T_max / T_c`` frame periods; every joint is marked tracked. The recording's metadata
  says so (``alignment``).
- ``csv``: a documented plain table any tool can write: a header line
  ``time_s,sensor,joint,x_m,y_m,z_m,state``, then one row per joint and frame (``joint`` a
  Kinect v1 joint name, coordinates in the sensor's skeleton space, ``state`` 0/1/2). Rows
  of one sensor with the same ``time_s`` are one frame; missing joints are not tracked.

The sensors' poses are unknown: frames carry identity extrinsics, and ``kinectd calibrate
skeleton`` finds them. Bad input raises :class:`TakeImportError` naming the file, line and field.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kinectd import __version__
from kinectd.fusion.types import SensorCalibration
from kinectd.protocol.messages import (
    CalibrationMessage,
    FrameMessage,
    encode_calibration,
    encode_frame,
)
from kinectd.recording.mcap_file import RecordingWriter
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]

FRAME_PERIOD_NS = 33_333_333
_NW_UCLA_NAME = re.compile(r"(a\d+_s\d+_e\d+)_(v\d+)\.json")
CSV_COLUMNS = ("time_s", "sensor", "joint", "x_m", "y_m", "z_m", "state")


class TakeImportError(ValueError):
    """An input file is not what its format says (the message names file, line, field)."""


@dataclass(frozen=True)
class SensorTrack:
    times_ns: npt.NDArray[np.int64]  # (T,)
    joints_m: FloatArray  # (T, J, 3) sensor frame
    states: npt.NDArray[np.uint8]  # (T, J)


@dataclass(frozen=True)
class ImportedTake:
    source: str
    alignment: str
    sensors: dict[str, SensorTrack]


def load_nw_ucla(paths: Sequence[Path]) -> ImportedTake:
    """The views of one NW-UCLA take (one file per sensor, named ``..._vNN.json``)."""
    takes: dict[str, list[tuple[str, Path]]] = {}
    for path in paths:
        m = _NW_UCLA_NAME.fullmatch(path.name)
        if m is None:
            raise TakeImportError(f"{path}: expected a name like a04_s01_e00_v01.json")
        takes.setdefault(m.group(1), []).append((m.group(2), path))
    if len(takes) != 1:
        raise TakeImportError(
            f"files of different takes ({', '.join(sorted(takes))}): import one take at a time"
        )
    ((take, views),) = takes.items()
    raw = {view: _nw_ucla_skeletons(path) for view, path in sorted(views)}
    longest = max(len(s) for s in raw.values())
    sensors = {}
    for view, skeletons in raw.items():
        # Every view spans the take: frame i of T_c is at i * T_max / T_c periods.
        times = np.rint(np.arange(len(skeletons)) * (longest / len(skeletons)) * FRAME_PERIOD_NS)
        states = np.full(skeletons.shape[:2], TrackingState.TRACKED, dtype=np.uint8)
        sensors[view] = SensorTrack(times.astype(np.int64), skeletons, states)
    counts = ", ".join(f"{v} {len(s)}" for v, s in raw.items())
    alignment = (
        f"no timestamps: views stretched over the same interval at 30 fps for the longest "
        f"(frames: {counts}); no tracking states: every joint marked tracked"
    )
    return ImportedTake(f"nw-ucla {take}", alignment, sensors)


def _nw_ucla_skeletons(path: Path) -> FloatArray:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise TakeImportError(f"{path}: not readable JSON ({exc})") from exc
    skeletons = data.get("skeletons") if isinstance(data, dict) else None
    try:
        out = np.asarray(skeletons, dtype=np.float64)
    except (TypeError, ValueError):
        out = np.empty(0)
    j = KINECT_V1.num_joints
    if out.ndim != 3 or out.shape[1:] != (j, 3) or len(out) == 0:
        raise TakeImportError(f"{path}: 'skeletons' must be a non-empty list of {j} x 3 joints")
    return out


def load_csv(path: Path) -> ImportedTake:
    """A CSV of ``time_s,sensor,joint,x_m,y_m,z_m,state`` rows (see the module docstring)."""
    frames: dict[str, dict[float, dict[int, tuple[float, float, float, int]]]] = {}
    try:
        with path.open(newline="") as stream:
            reader = csv.reader(stream)
            header = next(reader, None)
            if header is None or tuple(h.strip() for h in header) != CSV_COLUMNS:
                raise TakeImportError(f"{path}:1: expected the header {','.join(CSV_COLUMNS)}")
            for line, row in enumerate(reader, start=2):
                time_s, sensor, joint, xyz, state = _csv_row(path, line, row)
                frames.setdefault(sensor, {}).setdefault(time_s, {})[joint] = (*xyz, state)
    except OSError as exc:
        raise TakeImportError(f"{path}: cannot read ({exc})") from exc
    if not frames:
        raise TakeImportError(f"{path}: no rows")
    sensors = {name: _csv_track(by_time) for name, by_time in sorted(frames.items())}
    return ImportedTake(f"csv {path.name}", "timestamps from the file's time_s", sensors)


def _csv_row(
    path: Path, line: int, row: list[str]
) -> tuple[float, str, int, tuple[float, float, float], int]:
    if len(row) != len(CSV_COLUMNS):
        raise TakeImportError(f"{path}:{line}: expected {len(CSV_COLUMNS)} fields, got {len(row)}")
    try:
        time_s, x, y, z = (float(row[i]) for i in (0, 3, 4, 5))
        state = int(row[6])
    except ValueError as exc:
        raise TakeImportError(
            f"{path}:{line}: time_s, x_m, y_m, z_m numbers, state 0-2 ({exc})"
        ) from exc
    if not all(math.isfinite(v) for v in (time_s, x, y, z)) or state not in (0, 1, 2):
        raise TakeImportError(f"{path}:{line}: finite numbers and a state of 0, 1 or 2 expected")
    joint = row[2].strip()
    if joint not in KINECT_V1.joints:
        raise TakeImportError(f"{path}:{line}: joint {joint!r} is not a Kinect v1 joint name")
    sensor = row[1].strip()
    if not re.fullmatch(r"[A-Za-z0-9_-]+", sensor):
        raise TakeImportError(f"{path}:{line}: sensor {sensor!r}: letters, digits, '_' and '-'")
    return time_s, sensor, KINECT_V1.joints.index(joint), (x, y, z), state


def _csv_track(by_time: dict[float, dict[int, tuple[float, float, float, int]]]) -> SensorTrack:
    times = sorted(by_time)
    j = KINECT_V1.num_joints
    joints = np.full((len(times), j, 3), np.nan)
    states = np.zeros((len(times), j), dtype=np.uint8)
    for t, time_s in enumerate(times):
        for index, (x, y, z, state) in by_time[time_s].items():
            joints[t, index] = (x, y, z)
            states[t, index] = state
    return SensorTrack(np.rint(np.asarray(times) * 1e9).astype(np.int64), joints, states)


def write_take(take: ImportedTake, out: Path) -> int:
    """Write the take as a kinectd recording; the number of frames written."""
    metadata = {
        "generator": f"kinectd {__version__} import",
        "source": take.source,
        "alignment": take.alignment,
        "sensors": ",".join(take.sensors),
    }
    unknown_pose = SensorCalibration()  # identity: kinectd calibrate skeleton finds the poses
    events: list[tuple[int, str, int]] = sorted(
        (int(ts), name, i)
        for name, track in take.sensors.items()
        for i, ts in enumerate(track.times_ns)
    )
    with RecordingWriter(out, metadata=metadata) as writer:
        for name in take.sensors:
            message = CalibrationMessage(
                name, 0, unknown_pose, registration="none", driver="import"
            )
            writer.write(encode_calibration(message), 0)
        for ts, name, i in events:
            track = take.sensors[name]
            frame = FrameMessage(
                sensor=name,
                seq=i,
                frame_index=i,
                device_ts_us=(ts // 1000) % 2**32,
                host_ts_ns=ts,
                wall_ts_ns=ts,
                joints_m=track.joints_m[i].astype(np.float32),
                states=track.states[i],
                calibration=unknown_pose,
                skeleton_valid=bool((track.states[i] > 0).any()),
            )
            writer.write(encode_frame(frame), ts)
    return len(events)
