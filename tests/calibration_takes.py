"""Synthetic calibration takes: joint tracks of a few motions, seen by a random rig with
Kinect-like noise, as arrays or as a recording (through the importer's writer).

Motions (world: metres, +y up, the actor near the origin, 30 Hz): ``walk`` (the built-in
circle walk), ``squat``, ``kick``, ``punch`` and ``still`` (one pose held), built from a
standing template with numpy. Noise per sensor: white (``noise_m``) plus a component
correlated over ~0.5 s (half of it), as a tracker's errors are; a sensor behind the actor
reports the skeleton mirrored (left and right swapped), as a Kinect does.

Used by tests/test_calibration_conditioning.py and bench/calibration.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kinectd.geometry.camera import invert_rigid, look_at, transform_points
from kinectd.offline.importers import ImportedTake, SensorTrack, write_take
from kinectd.sim.truth import load_truth
from kinectd.skeleton.topology import mirror_permutation

FloatArray = npt.NDArray[np.float64]
FPS = 30.0
MOTIONS = ("walk", "squat", "kick", "punch", "still")

# Standing template (x right, y up, z forward), KINECT_V1 order.
_TEMPLATE = np.array(
    [
        [0.0, 0.95, 0.0],  # HipCenter
        [0.0, 1.05, 0.0],  # Spine
        [0.0, 1.40, 0.0],  # ShoulderCenter
        [0.0, 1.60, 0.02],  # Head
        [-0.18, 1.37, 0.0],  # ShoulderLeft
        [-0.22, 1.10, 0.0],  # ElbowLeft
        [-0.24, 0.86, 0.03],  # WristLeft
        [-0.24, 0.78, 0.04],  # HandLeft
        [0.18, 1.37, 0.0],  # ShoulderRight
        [0.22, 1.10, 0.0],  # ElbowRight
        [0.24, 0.86, 0.03],  # WristRight
        [0.24, 0.78, 0.04],  # HandRight
        [-0.09, 0.89, 0.0],  # HipLeft
        [-0.10, 0.48, 0.02],  # KneeLeft
        [-0.10, 0.08, 0.0],  # AnkleLeft
        [-0.10, 0.04, 0.12],  # FootLeft
        [0.09, 0.89, 0.0],  # HipRight
        [0.10, 0.48, 0.02],  # KneeRight
        [0.10, 0.08, 0.0],  # AnkleRight
        [0.10, 0.04, 0.12],  # FootRight
    ]
)
_UPPER = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 16]


def _phase(frames: int, period_s: float, rng: np.random.Generator) -> FloatArray:
    t = np.arange(frames) / FPS
    out: FloatArray = 0.5 - 0.5 * np.cos(2 * np.pi * t / period_s + rng.uniform(0, 0.5))
    return out


def motion(name: str, seconds: float, rng: np.random.Generator) -> FloatArray:
    """(T, 20, 3) world joints of ``name``, facing a random heading, near the origin."""
    frames = round(seconds * FPS)
    if name == "walk":
        track = load_truth("builtin:walk_circle", seconds)
        step = max(1, round(1.0 / (FPS * float(np.median(np.diff(track.times_s))))))
        return track.joints_world_m[::step][:frames].copy()
    local = np.repeat(_TEMPLATE[None], frames, axis=0)
    if name == "squat":
        s = _phase(frames, 2.5, rng)[:, None]
        local[:, _UPPER, 1] -= 0.40 * s
        local[:, _UPPER, 2] -= 0.15 * s
        local[:, [13, 17], 1] -= 0.12 * s
        local[:, [13, 17], 2] += 0.28 * s
        local[:, [5, 6, 7, 9, 10, 11], 2] += 0.45 * s  # arms forward for balance
        local[:, [5, 6, 7, 9, 10, 11], 1] += 0.25 * s
    elif name == "kick":
        s = _phase(frames, 1.6, rng)
        angle = 1.4 * s  # the right leg swings forward about the hip
        hip = local[:, 16]
        for j in (17, 18, 19):
            rel = local[:, j] - hip
            y = rel[:, 1] * np.cos(angle) - rel[:, 2] * np.sin(angle)
            z = rel[:, 1] * np.sin(angle) + rel[:, 2] * np.cos(angle)
            local[:, j, 1], local[:, j, 2] = hip[:, 1] + y, hip[:, 2] + z
        local[:, [4, 5, 6, 7], 2] += 0.2 * s[:, None]
    elif name == "punch":
        left = _phase(frames, 1.0, rng)[:, None]
        right = _phase(frames, 1.0, rng)[::-1][:, None]
        for side, arm in ((left, [5, 6, 7]), (right, [9, 10, 11])):
            reach = np.array([0.25, 0.5, 0.58])[None, :]
            local[:, arm, 2] += side * reach
            local[:, arm, 1] += side * (1.37 - local[:, arm, 1]) * 0.9
    elif name != "still":
        raise ValueError(name)
    heading = rng.uniform(0, 2 * np.pi)
    c, s_ = np.cos(heading), np.sin(heading)
    turn = np.array([[c, 0, s_], [0, 1, 0], [-s_, 0, c]])
    out: FloatArray = local @ turn.T + np.array([rng.uniform(-0.3, 0.3), 0, rng.uniform(-0.3, 0.3)])
    return out


def ring(sensors: int, rng: np.random.Generator) -> list[FloatArray]:
    """World-from-sensor poses on a ring of 2.5-3.5 m, 0.8-1.6 m high, looking at the
    centre, with jittered angles."""
    poses = []
    for k in range(sensors):
        a = 2 * np.pi * k / sensors + rng.uniform(-0.2, 0.2)
        r = rng.uniform(2.5, 3.5)
        eye = (np.cos(a) * r, rng.uniform(0.8, 1.6), np.sin(a) * r)
        poses.append(look_at(eye, (0.0, 0.9, 0.0)))
    return poses


def _correlated(shape: tuple[int, ...], sigma: float, rng: np.random.Generator) -> FloatArray:
    """Noise of std ``sigma`` correlated over ~15 frames (AR(1))."""
    a = np.exp(-1.0 / 15.0)
    out = np.empty(shape)
    out[0] = rng.normal(scale=sigma, size=shape[1:])
    for t in range(1, shape[0]):
        out[t] = a * out[t - 1] + rng.normal(scale=sigma * np.sqrt(1 - a * a), size=shape[1:])
    return out


@dataclass(frozen=True)
class Take:
    joints: FloatArray  # (T, C, J, 3) sensor frames
    states: npt.NDArray[np.uint8]  # (T, C, J)
    rig: list[FloatArray]  # world_from_sensor per sensor
    names: list[str]


def views(
    world: FloatArray, rig: list[FloatArray], noise_m: float, rng: np.random.Generator
) -> Take:
    """Each sensor's noisy, mirrored-when-behind view of ``world`` (T, J, 3)."""
    t, j = world.shape[:2]
    joints = np.empty((t, len(rig), j, 3))
    perm = mirror_permutation()
    right = world[:, 8] - world[:, 4]
    forward = np.cross(right, [0.0, 1.0, 0.0])
    for c, pose in enumerate(rig):
        local = transform_points(invert_rigid(pose), world)
        local += rng.normal(scale=noise_m, size=local.shape)
        local += _correlated(local.shape, noise_m / 2, rng)
        back = np.einsum("ti,ti->t", forward, pose[:3, 3] - world[:, 0]) < 0
        local[back] = local[back][:, perm]
        joints[:, c] = local
    names = [f"k{c}" for c in range(len(rig))]
    return Take(joints, np.full((t, len(rig), j), 2, dtype=np.uint8), rig, names)


def make_take(name: str, seconds: float, sensors: int, noise_m: float, seed: int) -> Take:
    rng = np.random.default_rng(seed)
    rig = ring(sensors, rng)
    return views(motion(name, seconds, rng), rig, noise_m, rng)


def write(take: Take, out: Path, start_ns: int = 0) -> Path:
    """The take as a recording (frames at 30 Hz, every sensor at the same instants)."""
    times = start_ns + (np.arange(len(take.joints)) * (1e9 / FPS)).astype(np.int64)
    tracks = {
        n: SensorTrack(times, take.joints[:, c], take.states[:, c])
        for c, n in enumerate(take.names)
    }
    write_take(ImportedTake("synthetic", "synthetic", tracks), out)
    return out


def pose_errors(truth: FloatArray, got: FloatArray) -> tuple[float, float]:
    """Rotation (degrees) and translation (metres) between two poses."""
    r = truth[:3, :3].T @ got[:3, :3]
    angle = float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))
    return angle, float(np.linalg.norm(truth[:3, 3] - got[:3, 3]))
