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
    """Why the 4 x 4 ``matrix`` is no rigid pose of a sensor in the rig (None if it is one)."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        return f"{name} not a finite 4x4 matrix"
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=WIRE_RIGID_TOL):
        return f"{name} last row not [0, 0, 0, 1]"
    r = m[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=WIRE_RIGID_TOL):
        return f"{name} not a rotation (scaled or sheared)"
    if np.linalg.det(r) < 0.0:
        return f"{name} mirrored (det -1)"
    if float(np.linalg.norm(m[:3, 3])) > MAX_SENSOR_DISTANCE_M:
        return f"{name} farther than {MAX_SENSOR_DISTANCE_M:g} m from the origin"
    return None


def joints_problem(joints_m: npt.NDArray[np.floating]) -> str | None:
    """Why the (J, 3) sensor-frame joints are impossible (None if they are not). NaN is a
    joint the sensor did not see, not a problem; inf and huge values are."""
    j = np.asarray(joints_m, dtype=np.float64)
    known = j[~np.isnan(j)]
    if known.size and float(np.max(np.abs(known))) > MAX_JOINT_M:
        return f"joint farther than {MAX_JOINT_M:g} m from its sensor"
    return None
