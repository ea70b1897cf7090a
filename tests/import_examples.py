"""The example files of tests/data/ for ``kinectd import wide-csv`` and ``kinectd import k4abt``.

Generated from kinectd's own simulator, never copied from a dataset: the simulator's
``punches`` motion with a squat added (the body above the ankles dips by up to 16 cm, the
knees go forward), seen by two Azure Kinects, ``master`` in front of the person and ``sub``
70 degrees to their left, 2.6-3 m away. The 32 Azure joints are made from the 20 Kinect v1
joints (the 20 that map directly are copied; the clavicles, spine chest, hand tips, thumbs
and face points are placed between or beside them), written in each device's K4A camera
frame (x right, y down, z forward, mm). Stamps are device microseconds: master's clock reads
``MASTER_START_US`` at the first frame, sub captures ``SUB_DELAY_US`` later (as a synced
subordinate) and its clock is ``SUB_CLOCK_AHEAD_US`` ahead of master's.

Confidences: sub's left wrist and hand are LOW (1) in frames 20-39, master's right foot NONE
(0) in frames 60-69, everything else MEDIUM (2). master.csv also has a bystander
(``body_idx`` 1, standing still) in frames 30-44; k4abt_master.json has them as body_id 7.
k4abt_sub.json carries ``confidence_level`` (a fork's extension), k4abt_master.json not.

``python tests/import_examples.py`` rewrites the files; tests/test_import_wide.py checks the
committed files are what this writes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kinectd.sim.motion import heading_of, procedural_motion
from kinectd.skeleton.topologies import AZURE_KINECT
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]

DATA = Path(__file__).resolve().parent / "data"
CSV_FRAMES = 90  # 3 s at 30 fps
JSON_FRAMES = 45
PERIOD_US = 33_333
MASTER_START_US = 1_234_567
SUB_DELAY_US = 160
SUB_CLOCK_AHEAD_US = 40_000
SENSORS = ("master", "sub")
LOW_FRAMES = range(20, 40)  # sub: WRIST_LEFT, HAND_LEFT confidence LOW
NONE_FRAMES = range(60, 70)  # master: FOOT_RIGHT confidence NONE
BYSTANDER_FRAMES = range(30, 45)  # master: a second body

_V1 = {name: i for i, name in enumerate(KINECT_V1.joints)}
AZURE_FROM_V1 = {
    "PELVIS": "HipCenter",
    "SPINE_NAVEL": "Spine",
    "NECK": "ShoulderCenter",
    "HEAD": "Head",
} | {
    f"{part.upper()}_{side.upper()}": f"{part}{side}"
    for side in ("Left", "Right")
    for part in ("Shoulder", "Elbow", "Wrist", "Hand", "Hip", "Knee", "Ankle", "Foot")
}


def squat_motion(frames: int, phase_s: float = 0.0) -> FloatArray:
    """(frames, 20, 3) world joints (m, +y up) at 30 fps from ``phase_s``."""
    fps = 30.0
    base = procedural_motion("punches", (frames + 60) / fps, fps)
    t = np.arange(frames) / fps + phase_s
    # The simulator's frames are at whole periods; a phase moves along them linearly.
    index = t * fps + 30
    lo = np.floor(index).astype(int)
    w = (index - lo)[:, None, None]
    joints = base[lo] * (1 - w) + base[lo + 1] * w
    dip = 0.08 * (1 - np.cos(2 * np.pi * t / 1.7)) + 0.02 * np.sin(2 * np.pi * t / 0.7)
    out = joints.copy()
    feet = [_V1[j] for j in ("AnkleLeft", "AnkleRight", "FootLeft", "FootRight")]
    knees = [_V1["KneeLeft"], _V1["KneeRight"]]
    upper = [j for j in range(20) if j not in feet + knees]
    out[:, upper, 1] -= dip[:, None]
    out[:, knees, 1] -= dip[:, None] / 2
    forward = heading_of(joints)
    out[:, knees] += forward[:, None] * dip[:, None, None] * 0.6
    return np.asarray(out, dtype=np.float64)


def azure_joints(v1: FloatArray) -> FloatArray:
    """(T, 32, 3) Azure Kinect joints from (T, 20, 3) Kinect v1 joints (same frame)."""
    out = np.zeros((len(v1), AZURE_KINECT.num_joints, 3))
    for azure, name in AZURE_FROM_V1.items():
        out[:, AZURE_KINECT.index(azure)] = v1[:, _V1[name]]
    j = {n: v1[:, i] for n, i in _V1.items()}
    forward = heading_of(v1)
    left = j["ShoulderLeft"] - j["ShoulderRight"]
    left /= np.linalg.norm(left, axis=-1, keepdims=True)
    up = np.cross(forward, left)

    def put(name: str, value: FloatArray) -> None:
        out[:, AZURE_KINECT.index(name)] = value

    put("SPINE_CHEST", j["Spine"] + 0.6 * (j["ShoulderCenter"] - j["Spine"]))
    for side, sign in (("LEFT", 1.0), ("RIGHT", -1.0)):
        s = side.title()
        put(
            f"CLAVICLE_{side}",
            j["ShoulderCenter"] + 0.35 * (j[f"Shoulder{s}"] - j["ShoulderCenter"]),
        )
        put(f"HANDTIP_{side}", j[f"Hand{s}"] + 0.8 * (j[f"Hand{s}"] - j[f"Wrist{s}"]))
        put(f"THUMB_{side}", 0.5 * (j[f"Wrist{s}"] + j[f"Hand{s}"]) + 0.03 * forward)
        put(f"EYE_{side}", j["Head"] + 0.07 * forward + 0.03 * sign * left + 0.03 * up)
        put(f"EAR_{side}", j["Head"] + 0.075 * sign * left)
    put("NOSE", j["Head"] + 0.09 * forward)
    return out


def sensor_from_world(sensor: str) -> tuple[FloatArray, FloatArray]:
    """(R, position): kinectd sensor frame (x left, y up, z forward) p_s = R (p_w - position)."""
    angle = {"master": 0.0, "sub": np.deg2rad(70.0)}[sensor]
    distance = {"master": 3.0, "sub": 2.6}[sensor]
    position = np.array([distance * np.sin(angle), 0.8, distance * np.cos(angle)])
    forward = -position * np.array([1.0, 0.0, 1.0])
    forward /= np.linalg.norm(forward)
    up = np.array([0.0, 1.0, 0.0])
    left = np.cross(up, forward)
    return np.stack([left, up, forward]), position


def in_sensor(world: FloatArray, sensor: str) -> FloatArray:
    """World joints in the kinectd sensor frame of ``sensor``."""
    r, position = sensor_from_world(sensor)
    return np.asarray((world - position) @ r.T, dtype=np.float64)


def k4a_mm(kinect_m: FloatArray) -> FloatArray:
    """kinectd sensor frame (m) -> K4A camera frame (x right, y down; mm)."""
    return np.asarray(kinect_m * np.array([-1.0, -1.0, 1.0]) * 1000.0, dtype=np.float64)


def sensor_capture(sensor: str, frames: int) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """The device stamps (us) and (T, 32, 3) Azure joints (kinectd frame, m) of ``sensor``."""
    delay_us = SUB_DELAY_US if sensor == "sub" else 0
    world = squat_motion(frames, delay_us / 1e6)
    clock_us = MASTER_START_US + (SUB_CLOCK_AHEAD_US if sensor == "sub" else 0)
    stamps = clock_us + delay_us + np.arange(frames) * PERIOD_US
    return stamps.astype(np.int64), azure_joints(in_sensor(world, sensor))


def bystander(frames: int, sensor: str) -> FloatArray:
    """(T, 32, 3) a second person standing still 1.2 m to the first one's right."""
    still = np.repeat(procedural_motion("turn_in_place", 1 / 30)[:1], frames, axis=0)
    return azure_joints(in_sensor(still + np.array([-1.2, 0.0, 0.3]), sensor))


def confidences(sensor: str, frames: int) -> npt.NDArray[np.int64]:
    levels = np.full((frames, AZURE_KINECT.num_joints), 2, dtype=np.int64)
    if sensor == "sub":
        for name in ("WRIST_LEFT", "HAND_LEFT"):
            levels[[f for f in LOW_FRAMES if f < frames], AZURE_KINECT.index(name)] = 1
    else:
        levels[[f for f in NONE_FRAMES if f < frames], AZURE_KINECT.index("FOOT_RIGHT")] = 0
    return levels


def wide_csv_text(sensor: str) -> str:
    """The Azure Kinect Body Tracking export layout: ';', a (c) (x) (y) (z) group per joint."""
    stamps, joints = sensor_capture(sensor, CSV_FRAMES)
    levels = confidences(sensor, CSV_FRAMES)
    header = ["timestamp", "body_idx"]
    for name in AZURE_KINECT.joints:
        header += [f"{name} (c)", f"{name} (x)", f"{name} (y)", f"{name} (z)"]
    lines = [";".join(header)]
    other = bystander(CSV_FRAMES, sensor)

    def row(stamp: int, body: int, mm: FloatArray, conf: npt.NDArray[np.int64]) -> str:
        cells = [str(stamp), str(body)]
        for (x, y, z), c in zip(mm, conf, strict=True):
            cells += [str(c), f"{x:.1f}", f"{y:.1f}", f"{z:.1f}"]
        return ";".join(cells)

    for f in range(CSV_FRAMES):
        lines.append(row(int(stamps[f]), 0, k4a_mm(joints[f]), levels[f]))
        if sensor == "master" and f in BYSTANDER_FRAMES:
            lines.append(row(int(stamps[f]), 1, k4a_mm(other[f]), np.full(32, 2)))
    return "\n".join(lines) + "\n"


def k4abt_text(sensor: str) -> str:
    """The offline processor's JSON (one frame per line instead of its 4-space indent)."""
    stamps, joints = sensor_capture(sensor, JSON_FRAMES)
    levels = confidences(sensor, JSON_FRAMES)
    other = bystander(JSON_FRAMES, sensor)
    identity = [[1, 0, 0, 0]] * AZURE_KINECT.num_joints

    def body(body_id: int, mm: FloatArray, conf: npt.NDArray[np.int64] | None) -> dict[str, object]:
        out: dict[str, object] = {
            "body_id": body_id,
            "joint_orientations": identity,
            "joint_positions": [[round(float(v), 1) for v in p] for p in mm],
        }
        if conf is not None:
            out["confidence_level"] = [int(c) for c in conf]
        return out

    frames = []
    for f in range(JSON_FRAMES):
        bodies = [body(1, k4a_mm(joints[f]), levels[f] if sensor == "sub" else None)]
        if sensor == "master" and f in BYSTANDER_FRAMES:
            bodies.append(body(7, k4a_mm(other[f]), None))
        frames.append(
            {
                "bodies": bodies,
                "frame_id": f,
                "num_bodies": len(bodies),
                "timestamp_usec": int(stamps[f]),
            }
        )
    head = {
        "k4abt_sdk_version": "1.1.2",
        "source_file": f"{sensor}.mkv",
        "start_offset_usec": int(stamps[0]),
        "joint_names": list(AZURE_KINECT.joints),
        "bone_list": [
            [AZURE_KINECT.joints[p], AZURE_KINECT.joints[c]]
            for c, p in enumerate(AZURE_KINECT.parents)
            if p >= 0
        ],
    }
    text = json.dumps(head, separators=(",", ":"))[:-1]
    body_lines = ",\n".join(json.dumps(f, separators=(",", ":")) for f in frames)
    return f'{text},"frames":[\n{body_lines}\n]}}\n'


def example_files() -> dict[str, str]:
    """File name in tests/data -> its text."""
    files = {}
    for sensor in SENSORS:
        files[f"azure_{sensor}.csv"] = wide_csv_text(sensor)
        files[f"k4abt_{sensor}.json"] = k4abt_text(sensor)
    return files


if __name__ == "__main__":
    DATA.mkdir(exist_ok=True)
    for name, text in example_files().items():
        (DATA / name).write_text(text)
        sys.stdout.write(f"{DATA / name}: {len(text)} bytes\n")
