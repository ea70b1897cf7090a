"""Sanity checks on what a well-formed frame claims: its poses and its joints.

Decoding (kinectd.protocol.messages) rejects what is malformed: a missing field, a buffer of
the wrong shape, a non-finite matrix, a joint count that is not the claimed topology's. What
is left here is well-formed but impossible: a ``world_from_sensor`` that scales, shears or
mirrors the skeleton, a sensor kilometres from the rig, a joint farther than any depth camera
sees. The fusion worker drops such frames and counts them by the reason these functions give
(short, fixed strings: they are the keys of ``status.fusion``'s ``bad_messages``).

Pure: numpy only.
"""

from __future__ import annotations

import functools
import math
from typing import Final

import numpy as np
import numpy.typing as npt

# The depth a frame carries is uint16 millimetres: nothing a Kinect measures lies beyond
# 65.535 m (its useful range is 0.5-4.5 m), and a joint lifted from depth lies on a pixel's
# ray at that depth. 100 m leaves room for any real tracker's overshoot; 1e3 m, 1e30 m or inf
# are a broken (or hostile) publisher.
MAX_JOINT_M: Final = 100.0
# A sensor of one rig is metres from the world origin; 1 km covers any studio or hall.
MAX_SENSOR_DISTANCE_M: Final = 1000.0
# The config accepts matrices rigid to 1e-5 (kinectd.config.RIGID_TOL); a registered frame's
# pose is a product of two such matrices. Scale 2, a shear or a mirror are off by ~1.
WIRE_RIGID_TOL: Final = 1e-4


def pose_problem(matrix: npt.NDArray[np.float64], name: str = "world_from_sensor") -> str | None:
    """Why the 4 x 4 ``matrix`` is no rigid pose of a sensor in the rig (None if it is one).

    Runs for every frame the fusion worker receives, whose sensors' poses rarely change: the
    verdicts of the last few hundred matrices are remembered (this was ~0.2 ms a frame with
    numpy's ``allclose``). The tests are ``allclose``'s: ``|a - b| <= WIRE_RIGID_TOL + 1e-5 |b|``.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        return f"{name} not a finite 4x4 matrix"
    problem = _pose_problem(m.tobytes())
    return None if problem is None else f"{name} {problem}"


@functools.lru_cache(maxsize=256)
def _pose_problem(matrix_bytes: bytes) -> str | None:
    rows: list[list[float]] = np.frombuffer(matrix_bytes, dtype=np.float64).reshape(4, 4).tolist()
    r = [row[:3] for row in rows[:3]]
    gram = [sum(r[k][i] * r[k][j] for k in range(3)) for i in range(3) for j in range(3)]
    checks = (
        (all(math.isfinite(x) for row in rows for x in row), "not a finite 4x4 matrix"),
        (all(map(_close, rows[3], (0.0, 0.0, 0.0, 1.0))), "last row not [0, 0, 0, 1]"),
        (all(map(_close, gram, np.eye(3).ravel().tolist())), "not a rotation (scaled or sheared)"),
        (_det3(r) >= 0.0, "mirrored (det -1)"),
        (
            math.hypot(rows[0][3], rows[1][3], rows[2][3]) <= MAX_SENSOR_DISTANCE_M,
            f"farther than {MAX_SENSOR_DISTANCE_M:g} m from the origin",
        ),
    )
    return next((why for ok, why in checks if not ok), None)


def _close(value: float, want: float) -> bool:
    return abs(value - want) <= WIRE_RIGID_TOL + 1e-5 * abs(want)


def _det3(r: list[list[float]]) -> float:
    return (
        r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
        - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0])
    )


def joints_problem(joints_m: npt.NDArray[np.floating]) -> str | None:
    """Why the (J, 3) sensor-frame joints are impossible (None if they are not). NaN is a
    joint the sensor did not see, not a problem; inf and huge values are."""
    j = np.asarray(joints_m, dtype=np.float64)
    known = j[~np.isnan(j)]
    if known.size and float(np.max(np.abs(known))) > MAX_JOINT_M:
        return f"joint farther than {MAX_JOINT_M:g} m from its sensor"
    return None
