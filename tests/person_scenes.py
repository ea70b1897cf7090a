"""Synthetic multi-person scenes for the person association and tracker tests.

A standing Kinect v1 pose (one arm raised forward, so left and right differ) is placed at
each person's position and heading, then seen by sensors on a ring: each sensor adds noise,
drops joints at random, reports a person it sees from behind with left and right swapped,
and lists its bodies in a random order. Shapes: J joints, B bodies, P persons, T sets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinectd.persons.association import SensorBodies
from kinectd.skeleton.topology import KINECT_V1, mirror_permutation

FloatArray = npt.NDArray[np.float64]
MIRROR = mirror_permutation(KINECT_V1)
FPS = 30.0
SET_NS = round(1e9 / FPS)

# (lateral to the person's left, height, forward) in metres.
_LOCAL = {
    "HipCenter": (0.0, 0.95, 0.0),
    "Spine": (0.0, 1.15, 0.0),
    "ShoulderCenter": (0.0, 1.45, 0.0),
    "Head": (0.0, 1.65, 0.0),
    "ShoulderLeft": (0.18, 1.42, 0.0),
    "ElbowLeft": (0.22, 1.15, 0.02),
    "WristLeft": (0.24, 0.90, 0.05),
    "HandLeft": (0.25, 0.82, 0.07),
    "ShoulderRight": (-0.18, 1.42, 0.0),
    "ElbowRight": (-0.22, 1.25, 0.18),
    "WristRight": (-0.24, 1.30, 0.40),
    "HandRight": (-0.24, 1.32, 0.48),
    "HipLeft": (0.10, 0.92, 0.0),
    "KneeLeft": (0.11, 0.50, 0.03),
    "AnkleLeft": (0.11, 0.08, 0.0),
    "FootLeft": (0.11, 0.03, 0.10),
    "HipRight": (-0.10, 0.92, 0.0),
    "KneeRight": (-0.11, 0.50, 0.03),
    "AnkleRight": (-0.11, 0.08, 0.0),
    "FootRight": (-0.11, 0.03, 0.10),
}
LOCAL_POSE: FloatArray = np.array([_LOCAL[name] for name in KINECT_V1.joints])


def pose(position_xz: npt.ArrayLike, heading_xz: npt.ArrayLike, scale: float = 1.0) -> FloatArray:
    """(J, 3) the standing pose at a floor position, facing a direction (y is up)."""
    heading = np.asarray(heading_xz, dtype=np.float64)
    forward = np.array([heading[0], 0.0, heading[1]]) / np.linalg.norm(heading)
    left = np.cross([0.0, 1.0, 0.0], forward)
    local = LOCAL_POSE * scale
    floor = np.asarray(position_xz, dtype=np.float64)
    base = np.array([floor[0], 0.0, floor[1]])
    out: FloatArray = base + local[:, :1] * left + local[:, 1:2] * np.array([0.0, 1.0, 0.0])
    out = out + local[:, 2:3] * forward
    return np.asarray(out, dtype=np.float64)


def ring(count: int, radius_m: float = 3.5, phase: float = 0.0) -> FloatArray:
    """(C, 3) sensor positions on a ring around the origin, 1 m above the floor."""
    angle = phase + 2.0 * np.pi * np.arange(count) / count
    return np.stack([radius_m * np.cos(angle), np.ones(count), radius_m * np.sin(angle)], axis=1)


@dataclass(frozen=True)
class Seen:
    """What the sensors reported of a scene, and the truth behind it.

    Attributes:
        sensors: per sensor, its bodies.
        truth: per sensor, (B_s,) the true person of each body.
        mirrored: per sensor, (B_s,) the body was reported left/right swapped.
    """

    sensors: tuple[SensorBodies, ...]
    truth: tuple[npt.NDArray[np.intp], ...]
    mirrored: tuple[npt.NDArray[np.bool_], ...]


def observe(
    persons: FloatArray,
    headings: FloatArray,
    sensor_positions: FloatArray,
    rng: np.random.Generator,
    *,
    noise_m: float = 0.02,
    drop: float = 0.1,
    nearest_only: dict[int, int] | None = None,
    visible: npt.NDArray[np.bool_] | None = None,
) -> Seen:
    """Every sensor's view of P persons.

    Args:
        persons: (P, J, 3) true joints.
        headings: (P, 2) facing directions on the floor (x, z).
        sensor_positions: (C, 3).
        nearest_only: sensor index -> how many of its nearest bodies it reports.
        visible: optional (C, P) which sensor sees which person.
    """
    nearest_only = nearest_only or {}
    out, truth, flips = [], [], []
    for c, where in enumerate(sensor_positions):
        order = np.arange(persons.shape[0])
        if visible is not None:
            order = order[visible[c]]
        dist = np.linalg.norm(persons[order, 0] - where, axis=1)
        order = order[np.argsort(dist)]
        if c in nearest_only:
            order = order[: nearest_only[c]]
        order = rng.permutation(order)
        joints = np.zeros((order.size, KINECT_V1.num_joints, 3))
        tracked = np.zeros((order.size, KINECT_V1.num_joints), dtype=np.bool_)
        flipped = np.zeros(order.size, dtype=np.bool_)
        for b, p in enumerate(order.tolist()):
            to_sensor = where[[0, 2]] - persons[p, 0, [0, 2]]
            flipped[b] = float(np.dot(to_sensor, headings[p])) < 0.0
            body = persons[p][MIRROR] if flipped[b] else persons[p]
            body = body + rng.normal(0.0, noise_m, body.shape)
            ok = rng.random(KINECT_V1.num_joints) >= drop
            joints[b] = np.where(ok[:, None], body, np.nan)
            tracked[b] = ok
        out.append(SensorBodies(f"k{c}", joints, tracked))
        truth.append(order.astype(np.intp))
        flips.append(flipped)
    return Seen(tuple(out), tuple(truth), tuple(flips))


def crossing(
    min_gap_m: float, speed_mps: float = 1.0, duration_s: float = 4.0
) -> tuple[FloatArray, FloatArray]:
    """Two persons walking across each other's path at right angles, closest (``min_gap_m``
    between torsos) half-way: (T, 2, 2) floor positions and (2, 2) headings."""
    t = np.arange(round(duration_s * FPS)) / FPS
    s = speed_mps * (t - duration_s / 2.0)
    # Positions (s, 0) and (0, s - delta) are |delta| / sqrt(2) apart at their closest.
    delta = min_gap_m * np.sqrt(2.0)
    a = np.stack([s, np.zeros_like(s)], axis=1)
    b = np.stack([np.zeros_like(s) + delta / 2.0, s - delta / 2.0], axis=1)
    return np.stack([a, b], axis=1), np.array([[1.0, 0.0], [0.0, 1.0]])


def id_switches(ids: npt.NDArray[np.int64]) -> int:
    """Id changes along each true person's id sequence. ``ids``: (T, P), -1 where the
    person has no id in that set (not yet confirmed, unseen); the gaps are skipped."""
    switches = 0
    for column in ids.T:
        seen = column[column >= 0]
        switches += int(np.count_nonzero(np.diff(seen)))
    return switches
