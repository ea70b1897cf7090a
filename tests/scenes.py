"""Hand-built scenes for the facing and fuser tests: a standing actor, rigs, sensor views.

The actor is built in the world (metres, +y up, floor at y = 0) from offsets along its body
axes (forward, up, right), with heading ``h`` meaning forward ``(sin h, 0, cos h)`` as in
kinectd.sim.motion. A sensor's skeleton is the actor expressed in that sensor's frame
(``invert_rigid(world_from_sensor)``); a sensor behind the actor gets the left/right-MIRRORED
skeleton (Left and Right joint labels swapped, states still TRACKED), as a Kinect returns it.

Shapes: C sensors, J = 20 joints.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinectd.fusion.facing import SensorView
from kinectd.fusion.fuser import Fuser
from kinectd.fusion.types import SensorCalibration, SensorFrame
from kinectd.geometry.camera import KINECT_V1_DEPTH, KINECT_V1_RGB, invert_rigid, look_at
from kinectd.geometry.camera import transform_points as transform
from kinectd.sim.motion import facing_angle_deg
from kinectd.sim.rig import ring_rig
from kinectd.sim.scene import simulate_sequence
from kinectd.skeleton import KINECT_V1, TrackingState

FloatArray = npt.NDArray[np.float64]
StateArray = npt.NDArray[np.uint8]

J = KINECT_V1.index
NUM_JOINTS = KINECT_V1.num_joints
PERIOD_US = 33_333

# (forward, up, right) offsets of a relaxed standing adult, metres; straight legs.
_BODY: dict[str, tuple[float, float, float]] = {
    "HipCenter": (0.0, 0.95, 0.0),
    "Spine": (0.0, 1.05, 0.0),
    "ShoulderCenter": (0.0, 1.40, 0.0),
    "Head": (0.0, 1.60, 0.0),
    "ShoulderLeft": (0.0, 1.37, -0.18),
    "ElbowLeft": (0.03, 1.10, -0.22),
    "WristLeft": (0.08, 0.86, -0.24),
    "HandLeft": (0.10, 0.78, -0.25),
    "ShoulderRight": (0.0, 1.37, 0.18),
    "ElbowRight": (0.03, 1.10, 0.22),
    "WristRight": (0.08, 0.86, 0.24),
    "HandRight": (0.10, 0.78, 0.25),
    "HipLeft": (0.0, 0.89, -0.09),
    "KneeLeft": (0.0, 0.48, -0.10),
    "AnkleLeft": (0.0, 0.08, -0.10),
    "FootLeft": (0.12, 0.03, -0.10),
    "HipRight": (0.0, 0.89, 0.09),
    "KneeRight": (0.0, 0.48, 0.10),
    "AnkleRight": (0.0, 0.08, 0.10),
    "FootRight": (0.12, 0.03, 0.10),
}


def body_axes(heading_deg: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """World (forward, up, right) unit vectors of an actor with this heading."""
    h = math.radians(heading_deg)
    forward = np.array([math.sin(h), 0.0, math.cos(h)])
    right = np.array([-math.cos(h), 0.0, math.sin(h)])  # forward x up
    return forward, np.array([0.0, 1.0, 0.0]), right


def standing_skeleton(
    heading_deg: float = 0.0,
    centre_m: Sequence[float] = (0.0, 0.0),
    knee_bend_m: float = 0.0,
) -> FloatArray:
    """(J, 3) world joints of a standing actor at floor point ``centre_m`` = (x, z).

    ``knee_bend_m`` moves both knees forward (a bent-knee stance; 0 = straight legs).
    """
    forward, up, right = body_axes(heading_deg)
    origin = np.array([centre_m[0], 0.0, centre_m[1]])
    out = np.empty((NUM_JOINTS, 3))
    for name, (f, u, r) in _BODY.items():
        bend = knee_bend_m if name.startswith("Knee") else 0.0
        out[J(name)] = origin + (f + bend) * forward + u * up + r * right
    return out


def mirror_permutation() -> npt.NDArray[np.intp]:
    """(J,) index of each joint's left/right counterpart (itself on the centre line)."""
    names = KINECT_V1.joints
    swap = {"Left": "Right", "Right": "Left"}
    out = []
    for n in names:
        side = "Left" if n.endswith("Left") else "Right" if n.endswith("Right") else ""
        out.append(names.index(n[: len(n) - len(side)] + swap[side]) if side else names.index(n))
    return np.array(out, dtype=np.intp)


MIRROR = mirror_permutation()


def rig_at(
    angles_deg: Sequence[float], radius_m: float = 2.5, height_m: float = 1.0
) -> list[SensorCalibration]:
    """Sensors on a ring at these ring angles (as kinectd.sim.ring_rig), looking at the axis."""
    rig = []
    for a in angles_deg:
        r = math.radians(a)
        position = np.array([radius_m * math.sin(r), height_m, radius_m * math.cos(r)])
        rig.append(
            SensorCalibration(
                KINECT_V1_DEPTH, KINECT_V1_RGB, look_at(position, (0.0, 0.9, 0.0)), np.eye(4)
            )
        )
    return rig


def names_of(rig: Sequence[SensorCalibration]) -> list[str]:
    return [f"k{i}" for i in range(len(rig))]


def angle_to_sensor_deg(world_m: FloatArray, calibration: SensorCalibration) -> float:
    """Angle between the actor's horizontal forward and the horizontal direction to a sensor."""
    right = world_m[J("ShoulderRight")] - world_m[J("ShoulderLeft")]
    forward = np.cross([0.0, 1.0, 0.0], right)
    forward[1] = 0.0
    to = calibration.position_m - 0.5 * (world_m[J("HipCenter")] + world_m[J("ShoulderCenter")])
    to[1] = 0.0
    cos = float(forward @ to) / float(np.linalg.norm(forward) * np.linalg.norm(to))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def behind(world_m: FloatArray, rig: Sequence[SensorCalibration]) -> set[int]:
    """Sensors further than 90 deg from the actor's forward: they see it from behind."""
    return {i for i, c in enumerate(rig) if angle_to_sensor_deg(world_m, c) > 90.0 + 1e-6}


def sensor_skeleton(
    world_m: FloatArray, calibration: SensorCalibration, mirrored: bool
) -> FloatArray:
    """(J, 3) the actor in a sensor's frame; labels swapped when ``mirrored``."""
    local = transform(invert_rigid(calibration.world_from_sensor), world_m)
    return local[MIRROR] if mirrored else local


def tracked() -> StateArray:
    return np.full(NUM_JOINTS, TrackingState.TRACKED, dtype=np.uint8)


def sensor_views(
    world_m: FloatArray,
    rig: Sequence[SensorCalibration],
    mirrored: Collection[int] | None = None,
) -> list[SensorView]:
    """FacingTracker input: each sensor's (maybe mirrored) skeleton lifted back to the world.

    ``mirrored`` defaults to :func:`behind`.
    """
    flip = behind(world_m, rig) if mirrored is None else set(mirrored)
    views = []
    for i, (name, cal) in enumerate(zip(names_of(rig), rig, strict=True)):
        local = sensor_skeleton(world_m, cal, i in flip)
        views.append(
            SensorView(name, transform(cal.world_from_sensor, local), tracked(), cal.position_m)
        )
    return views


def sensor_frames(
    world_m: FloatArray,
    rig: Sequence[SensorCalibration],
    timestamp_us: int,
    *,
    mirrored: Collection[int] | None = None,
    offsets_m: Mapping[int, FloatArray] | None = None,
    depth_mm: Mapping[int, npt.NDArray[np.uint16]] | None = None,
) -> list[SensorFrame]:
    """Fuser input: one SensorFrame per sensor, all TRACKED, no images unless given.

    ``offsets_m`` adds a per-sensor (J, 3) sensor-frame error to the skeleton, so that tests
    can tell the candidates apart.
    """
    flip = behind(world_m, rig) if mirrored is None else set(mirrored)
    frames = []
    for i, (name, cal) in enumerate(zip(names_of(rig), rig, strict=True)):
        local = sensor_skeleton(world_m, cal, i in flip)
        if offsets_m is not None and i in offsets_m:
            local = local + offsets_m[i]
        depth = None if depth_mm is None else depth_mm.get(i)
        frames.append(SensorFrame(name, local, tracked(), cal, timestamp_us, depth_mm=depth))
    return frames


def candidates_world(frames: Sequence[SensorFrame]) -> FloatArray:
    """(C, J, 3) every frame's skeleton in the world (NaN where a joint is not finite)."""
    out = []
    for f in frames:
        finite = np.isfinite(f.joints_m).all(axis=1, keepdims=True)
        world = transform(f.calibration.world_from_sensor, np.where(finite, f.joints_m, 0.0))
        out.append(np.where(finite, world, np.nan))
    return np.stack(out)


@dataclass(frozen=True)
class FaceTally:
    """Sensors whose faces the fusion detected: in front (< 30 deg) and behind (> 120 deg)."""

    front_hits: int
    front_total: int
    back_hits: int
    back_total: int


def faces_by_facing_angle(fuser: Fuser, seconds: float) -> FaceTally:
    """Run ``fuser`` on a simulated ``turn_in_place`` take (4-sensor ring, seed 4) and count,
    per sensor frame, whether the fusion detected a face, by the truth's facing angle."""
    rig = ring_rig(4)
    rng = np.random.default_rng(4)
    front_hits = front_total = back_hits = back_total = 0
    for truth, frames in simulate_sequence("turn_in_place", seconds, rig, rng):
        s = fuser.step(frames)
        for f in frames:
            angle = float(facing_angle_deg(truth, f.calibration.position_m))
            if angle < 30.0:
                front_total += 1
                front_hits += f.sensor in s.faces_detected
            elif angle > 120.0:
                back_total += 1
                back_hits += f.sensor in s.faces_detected
    return FaceTally(front_hits, front_total, back_hits, back_total)
