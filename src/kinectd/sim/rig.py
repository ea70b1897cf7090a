"""Sensor rigs: where the simulated Kinects stand.

A sensor at ring angle ``a`` stands at ``(R sin a, height, R cos a)``, i.e. in the direction
an actor with heading ``a`` faces (see :mod:`kinectd.sim.motion`): angle 0 is on +z, in front
of an actor with heading 0.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import (
    KINECT_V1_DEPTH,
    KINECT_V1_RGB,
    invert_rigid,
    look_at,
    transform_points,
)


def ring_rig(
    num_sensors: int = 4,
    radius_m: float = 2.5,
    height_m: float = 1.0,
    target_height_m: float = 0.9,
    first_angle_deg: float = 0.0,
    spacing_deg: float | None = None,
) -> list[SensorCalibration]:
    """C sensors evenly spaced on a horizontal circle, each looking at the circle's axis.

    Sensor i is at ring angle ``first_angle_deg + spacing i`` (``spacing_deg``; None: 360 / C,
    the whole ring; less puts them on an arc, e.g. an Azure Kinect pair 44 deg apart) and
    looks at ``(0, target_height_m, 0)``. Kinect v1 intrinsics; RGB registered to depth
    (identity).
    """
    if num_sensors < 1:
        raise ValueError(f"num_sensors: expected >= 1, got {num_sensors!r}")
    if not (np.isfinite(radius_m) and radius_m > 0.0):
        raise ValueError(f"radius_m: expected a finite number > 0, got {radius_m!r}")
    for name, value in (
        ("height_m", height_m),
        ("target_height_m", target_height_m),
        ("first_angle_deg", first_angle_deg),
    ):
        if not np.isfinite(value):
            raise ValueError(f"{name}: expected a finite number, got {value!r}")
    if spacing_deg is not None and not (np.isfinite(spacing_deg) and 0.0 < spacing_deg <= 360.0):
        raise ValueError(f"spacing_deg: expected None or a number in (0, 360], got {spacing_deg!r}")
    target = np.array([0.0, target_height_m, 0.0])
    rig = []
    for i in range(num_sensors):
        # 360 i / C as it always was: a whole ring keeps its exact angles.
        offset_deg = 360.0 * i / num_sensors if spacing_deg is None else spacing_deg * i
        angle = np.radians(first_angle_deg + offset_deg)
        position = np.array([radius_m * np.sin(angle), height_m, radius_m * np.cos(angle)])
        rig.append(
            SensorCalibration(
                depth=KINECT_V1_DEPTH,
                rgb=KINECT_V1_RGB,
                world_from_sensor=look_at(position, target),
                rgb_from_depth=np.eye(4),
            )
        )
    return rig


def sensor_names(num_sensors: int) -> list[str]:
    """``["k0", "k1", ...]``: C names for a rig."""
    if num_sensors < 0:
        raise ValueError(f"num_sensors: expected >= 0, got {num_sensors!r}")
    return [f"k{i}" for i in range(num_sensors)]


def nearest_depth_m(
    rig: Sequence[SensorCalibration], points_world_m: npt.ArrayLike
) -> tuple[int, float]:
    """The sensor that sees any of the points (..., 3) nearest, and that depth (z along its
    optical axis, what a Kinect measures and limits to 0.8-4.0 m), metres. Points behind a
    sensor count as depth <= 0."""
    points = np.asarray(points_world_m, dtype=np.float64).reshape(-1, 3)
    depths = [
        float(np.min(transform_points(invert_rigid(c.world_from_sensor), points)[:, 2]))
        for c in rig
    ]
    nearest = int(np.argmin(depths))
    return nearest, depths[nearest]
