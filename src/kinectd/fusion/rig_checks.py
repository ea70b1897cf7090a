"""Loud checks of a rig's poses: what fusing with uncalibrated or badly calibrated sensors
looks like, said before anyone trusts the skeleton.

- Uncalibrated: every sensor at the identity pose (an imported take, a config never
  calibrated), or several sensors sharing one pose (copied blocks of a config): their
  skeletons are fused as if the sensors stood at one spot.
- Disagreeing: after fusion, the calibrated sensors' tracked joints lie far apart (the
  median over frame sets of each set's median distance between two sensors' positions of
  the same joint): the poses, or the sensors' clocks, are wrong. Real rigs measured here
  disagree by 2-15 cm when calibrated (docs/calibration.md: NW-UCLA 52-148 mm, Azure pairs
  23 mm); time-misaligned NW-UCLA takes reach 0.48-0.55 m, and a bad pose 1-2 m.

Pure: poses and joints in, messages out. Shapes: C sensors, J joints.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from kinectd.evaluation.metrics import sensor_disagreement_m

FloatArray = npt.NDArray[np.float64]

# Above every calibrated rig measured (at most 15 cm), below a wrong pose or clock.
DISAGREEMENT_WARN_M = 0.25
# Two poses this close (metres of translation, and the rotation matrices' entries) are the
# same pose: sensors are never mounted within a millimetre of each other.
_SAME_POSE_TOLERANCE = 1e-3


def pose_warnings(poses: Mapping[str, FloatArray]) -> list[str]:
    """Warnings about ``poses`` (sensor -> world_from_sensor, 4 x 4) that look uncalibrated.

    Empty for a single sensor (its pose only places the world frame) and for distinct
    poses. The texts name the sensors and say what to do.
    """
    names = list(poses)
    if len(names) < 2:
        return []
    identity = [n for n in names if np.allclose(poses[n], np.eye(4), atol=_SAME_POSE_TOLERANCE)]
    if len(identity) == len(names):
        return [
            f"every sensor ({', '.join(names)}) has the identity pose: the rig looks "
            f"uncalibrated, so its skeletons are fused as if the sensors stood at one spot "
            f"(run kinectd calibrate skeleton, then use its config: --extrinsics-from-config "
            f"--config OUT.toml)"
        ]
    return [
        f"sensors {', '.join(group)} share one pose: the rig looks partly uncalibrated "
        f"(a config block copied, or a sensor never calibrated)"
        for group in _same_pose_groups(poses)
    ]


def _same_pose_groups(poses: Mapping[str, FloatArray]) -> list[list[str]]:
    groups: list[list[str]] = []
    for name, pose in poses.items():
        for group in groups:
            if np.allclose(poses[group[0]], pose, atol=_SAME_POSE_TOLERANCE):
                group.append(name)
                break
        else:
            groups.append([name])
    return [g for g in groups if len(g) > 1]


def set_disagreement_m(joints_m: npt.ArrayLike, tracked: npt.ArrayLike) -> float:
    """One frame set's median distance between two sensors' positions of the same joint.

    Args:
        joints_m: (C, J, 3) each sensor's joints in the world frame.
        tracked: (C, J) the joints that count (non-finite ones never do).

    Returns:
        Metres; NaN when no two sensors track a common joint.
    """
    # kinectd evaluate's metric over one frame set.
    return sensor_disagreement_m(np.asarray(joints_m)[None], np.asarray(tracked)[None])


def median_disagreement_m(per_set_m: Sequence[float]) -> float:
    """The median of the sets' disagreements (:func:`set_disagreement_m`), NaN sets left
    out; NaN when no set measured one."""
    measured = [v for v in per_set_m if np.isfinite(v)]
    return float(np.median(measured)) if measured else float("nan")


def disagreement_warning(
    disagreement_m: float, *, measured_over: str, bound_m: float = DISAGREEMENT_WARN_M
) -> str | None:
    """A warning when ``disagreement_m`` (what ``measured_over`` says it is a median of)
    exceeds ``bound_m``; None otherwise, or when it is NaN (nothing measured)."""
    if not np.isfinite(disagreement_m) or disagreement_m <= bound_m:
        return None
    return (
        f"the sensors disagree by {disagreement_m:.2f} m (the median over {measured_over} of "
        f"the distance between two sensors' positions of one joint; calibrated rigs: "
        f"0.02-0.15 m, warned above {bound_m:.2f} m): their poses or their clocks are wrong "
        f"(recalibrate: kinectd calibrate skeleton)"
    )
