"""Mapping every sensor's skeleton onto Kinect v1, so any sensor can be fused as a v1.

A ``JointMapping`` is a (20, J) weight matrix W whose rows are convex combinations of the
source joints: ``positions_v1 = W @ positions_src``. A v1 joint is either a *direct*
correspondence (one source joint at the same anatomical point) or *synthesised*: copied
from a source joint at a nearby but different point (``DUPLICATED``), or interpolated from
several (``INTERPOLATED``). Synthesised joints are reported at most INFERRED, so the fusion
trusts them no more than a joint the Kinect SDK itself had to guess.

Everything here works in metres in the kinectd sensor frame. Azure Kinect and NiTE report
millimetres in their own camera axes; their drivers convert to metres and to the sensor
frame (and make left/right the person's own side) before calling ``to_kinect_v1``.
docs/topologies.md gives the tables and the reasoning for each synthesised joint.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum, IntEnum
from functools import cache

import numpy as np
import numpy.typing as npt

from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topologies import AZURE_KINECT, KINECT_V2, NITE
from kinectd.skeleton.topology import KINECT_V1, Topology

FloatArray = npt.NDArray[np.float64]
StateArray = npt.NDArray[np.uint8]

_ROW_SUM_TOLERANCE = 1e-9


class Correspondence(Enum):
    """How a Kinect v1 joint is obtained from a source topology."""

    DIRECT = "direct"
    """Copied from one source joint at the same anatomical point."""
    DUPLICATED = "duplicated"
    """Copied from one source joint that sits at a nearby, different point."""
    INTERPOLATED = "interpolated"
    """A weighted mean of several source joints."""

    @property
    def synthesised(self) -> bool:
        return self is not Correspondence.DIRECT


@dataclass(frozen=True, eq=False)
class JointMapping:
    """A linear map from a source topology's joints onto Kinect v1's 20 joints.

    Attributes:
        source: the source topology (J joints).
        weights: (20, J) non-negative weights; each row sums to 1, and
            ``positions_v1 = weights @ positions_src``. Stored read-only.
        correspondence: 20 ``Correspondence`` values, one per v1 joint. A DIRECT or
            DUPLICATED row has a single weight of 1; an INTERPOLATED row has several.
    """

    source: Topology
    weights: FloatArray
    correspondence: tuple[Correspondence, ...]

    def __post_init__(self) -> None:
        weights = np.array(self.weights, dtype=np.float64)
        expected = (KINECT_V1.num_joints, self.source.num_joints)
        if weights.shape != expected:
            raise ValueError(f"weights: expected shape {expected}, got {weights.shape}")
        if not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError("weights: expected finite, non-negative values")
        sums = weights.sum(axis=1)
        if np.any(np.abs(sums - 1.0) > _ROW_SUM_TOLERANCE):
            raise ValueError(f"weights: expected every row to sum to 1, got sums {sums}")
        if len(self.correspondence) != KINECT_V1.num_joints:
            raise ValueError(
                f"correspondence: expected {KINECT_V1.num_joints} entries, "
                f"got {len(self.correspondence)}"
            )
        counts = np.count_nonzero(weights, axis=1)
        for v, (kind, count) in enumerate(zip(self.correspondence, counts, strict=True)):
            if (kind is Correspondence.INTERPOLATED) != (count > 1):
                raise ValueError(
                    f"correspondence: {KINECT_V1.joints[v]} is {kind.value} but its row has "
                    f"{count} nonzero weights"
                )
        weights.setflags(write=False)
        # Frozen: the validated, read-only copy replaces whatever array was passed in.
        object.__setattr__(self, "weights", weights)

    @property
    def synthesised(self) -> npt.NDArray[np.bool_]:
        """(20,) True where the v1 joint is synthesised (duplicated or interpolated)."""
        return np.array([c.synthesised for c in self.correspondence], dtype=bool)

    def sources(self, v1_joint: int) -> tuple[int, ...]:
        """Indices of the source joints that contribute to v1 joint ``v1_joint``."""
        return tuple(int(j) for j in np.flatnonzero(self.weights[v1_joint]))


_Row = tuple[Correspondence, dict[str, float]]

_D = Correspondence.DIRECT
_DUP = Correspondence.DUPLICATED
_INT = Correspondence.INTERPOLATED


def _same_names(names: Mapping[str, str]) -> dict[str, _Row]:
    """Rows for v1 joints that are each one source joint at the same point."""
    return {v1: (_D, {src: 1.0}) for v1, src in names.items()}


# Kinect v2 renamed the spine joints; its ShoulderCenter equivalent, SpineShoulder, sits at
# the base of the neck between the shoulders like v1's. Everything else keeps its name.
_KINECT_V2_TABLE: dict[str, _Row] = _same_names(
    {"HipCenter": "SpineBase", "Spine": "SpineMid", "ShoulderCenter": "SpineShoulder"}
    | {j: j for j in KINECT_V1.joints[3:]}  # Head and the limbs
)

# NiTE has no wrists, no separate ankles and feet, and no hip centre. Its HAND ends the
# forearm near the wrist and its FOOT ends the shin, so each is copied into both v1 joints
# (direct for Hand and Ankle, duplicated for Wrist and Foot, which NiTE does not observe);
# the hip centre is the hip midpoint. NECK is NiTE's point between the shoulders, TORSO its
# mid-spine joint.
_NITE_TABLE: dict[str, _Row] = {
    "HipCenter": (_INT, {"LEFT_HIP": 0.5, "RIGHT_HIP": 0.5}),
    "Spine": (_D, {"TORSO": 1.0}),
    "ShoulderCenter": (_D, {"NECK": 1.0}),
    "Head": (_D, {"HEAD": 1.0}),
    "WristLeft": (_DUP, {"LEFT_HAND": 1.0}),
    "WristRight": (_DUP, {"RIGHT_HAND": 1.0}),
    "FootLeft": (_DUP, {"LEFT_FOOT": 1.0}),
    "FootRight": (_DUP, {"RIGHT_FOOT": 1.0}),
} | _same_names(
    {
        "ShoulderLeft": "LEFT_SHOULDER",
        "ElbowLeft": "LEFT_ELBOW",
        "HandLeft": "LEFT_HAND",
        "ShoulderRight": "RIGHT_SHOULDER",
        "ElbowRight": "RIGHT_ELBOW",
        "HandRight": "RIGHT_HAND",
        "HipLeft": "LEFT_HIP",
        "KneeLeft": "LEFT_KNEE",
        "AnkleLeft": "LEFT_FOOT",
        "HipRight": "RIGHT_HIP",
        "KneeRight": "RIGHT_KNEE",
        "AnkleRight": "RIGHT_FOOT",
    }
)

# Azure Kinect covers every v1 joint. v1's ShoulderCenter sits between the shoulders at the
# base of the neck: that is Azure's NECK; SPINE_CHEST is lower, on the chest where the
# clavicles start. SPINE_NAVEL plays v1's Spine (the lumbar joint above the pelvis).
_AZURE_TABLE: dict[str, _Row] = _same_names(
    {
        "HipCenter": "PELVIS",
        "Spine": "SPINE_NAVEL",
        "ShoulderCenter": "NECK",
        "Head": "HEAD",
        "ShoulderLeft": "SHOULDER_LEFT",
        "ElbowLeft": "ELBOW_LEFT",
        "WristLeft": "WRIST_LEFT",
        "HandLeft": "HAND_LEFT",
        "ShoulderRight": "SHOULDER_RIGHT",
        "ElbowRight": "ELBOW_RIGHT",
        "WristRight": "WRIST_RIGHT",
        "HandRight": "HAND_RIGHT",
        "HipLeft": "HIP_LEFT",
        "KneeLeft": "KNEE_LEFT",
        "AnkleLeft": "ANKLE_LEFT",
        "FootLeft": "FOOT_LEFT",
        "HipRight": "HIP_RIGHT",
        "KneeRight": "KNEE_RIGHT",
        "AnkleRight": "ANKLE_RIGHT",
        "FootRight": "FOOT_RIGHT",
    }
)

_TABLES: dict[str, tuple[Topology, dict[str, _Row]]] = {
    KINECT_V2.name: (KINECT_V2, _KINECT_V2_TABLE),
    NITE.name: (NITE, _NITE_TABLE),
    AZURE_KINECT.name: (AZURE_KINECT, _AZURE_TABLE),
}


def _build(source: Topology, table: Mapping[str, _Row]) -> JointMapping:
    missing = set(KINECT_V1.joints) - set(table)
    if missing:
        raise ValueError(f"mapping table for {source.name}: no rows for {sorted(missing)}")
    weights = np.zeros((KINECT_V1.num_joints, source.num_joints))
    kinds = []
    for v, v1_joint in enumerate(KINECT_V1.joints):
        kind, contributions = table[v1_joint]
        for src, weight in contributions.items():
            weights[v, source.index(src)] = weight
        kinds.append(kind)
    return JointMapping(source=source, weights=weights, correspondence=tuple(kinds))


@cache
def _mapping_for(name: str) -> JointMapping:
    if name == KINECT_V1.name:
        identity = np.eye(KINECT_V1.num_joints)
        return JointMapping(KINECT_V1, identity, (_D,) * KINECT_V1.num_joints)
    source, table = _TABLES[name]
    return _build(source, table)


def mapping_to_kinect_v1(topology: Topology) -> JointMapping:
    """The mapping of ``topology`` onto Kinect v1 (the identity for Kinect v1 itself).

    Raises:
        ValueError: ``topology`` is not one of the known topologies (by name and content).
    """
    known = (KINECT_V1.name, *_TABLES)
    if topology.name not in known:
        raise ValueError(f"topology: expected one of {', '.join(known)}, got {topology.name!r}")
    mapping = _mapping_for(topology.name)
    if mapping.source != topology:
        raise ValueError(
            f"topology: {topology.name!r} differs from the built-in topology of that name"
        )
    return mapping


def to_kinect_v1(
    joints_m: npt.ArrayLike, states: npt.ArrayLike, mapping: JointMapping
) -> tuple[FloatArray, StateArray]:
    """Map source-topology joints and tracking states onto Kinect v1.

    Args:
        joints_m: (..., J, 3) source joints, metres, in the sensor frame (NiTE and Azure
            drivers convert from millimetres first); NaN where unknown.
        states: (..., J) TrackingState values of the source joints.
        mapping: from ``mapping_to_kinect_v1(source topology)``.

    Returns:
        (joints_m, states): (..., 20, 3) float64 v1 joints and (..., 20) uint8 states. A
        v1 joint's state is the minimum over the source joints with nonzero weight, capped
        at INFERRED when the joint is synthesised. If any contributing source joint has a
        NaN coordinate the v1 joint is NaN and NOT_TRACKED. Positions of NOT_TRACKED
        joints pass through unchanged otherwise.
    """
    joints = np.asarray(joints_m, dtype=np.float64)
    state_in = np.asarray(states)
    num = mapping.source.num_joints
    if joints.ndim < 2 or joints.shape[-2:] != (num, 3):
        raise ValueError(f"joints_m: expected shape (..., {num}, 3), got {joints.shape}")
    if state_in.shape != joints.shape[:-1]:
        raise ValueError(f"states: expected shape {joints.shape[:-1]}, got {state_in.shape}")
    if not np.issubdtype(state_in.dtype, np.integer) or (
        state_in.size and (state_in.min() < 0 or state_in.max() > TrackingState.TRACKED)
    ):
        raise ValueError(
            f"states: expected integer TrackingState values 0, 1 or 2, got dtype "
            f"{state_in.dtype} with values {np.unique(state_in)[:8]}"
        )

    contributes = mapping.weights != 0  # (20, J)
    source_nan = np.asarray(np.isnan(joints).any(axis=-1))  # (..., J)
    # Zero the NaNs before the product: 0 * NaN would spread them into every v1 joint.
    out_joints = mapping.weights @ np.where(source_nan[..., None], 0.0, joints)
    out_nan = (source_nan.astype(np.float64) @ contributes.T.astype(np.float64)) > 0

    # 255 stands for "no contribution" and never wins: every row has a contributor.
    masked = np.where(contributes, state_in.astype(np.uint8)[..., None, :], np.uint8(255))
    cap = np.where(mapping.synthesised, TrackingState.INFERRED, TrackingState.TRACKED)
    out_states: StateArray = np.asarray(
        np.minimum(masked.min(axis=-1), cap.astype(np.uint8)), dtype=np.uint8
    )

    out_joints[out_nan] = np.nan
    out_states[out_nan] = TrackingState.NOT_TRACKED
    return out_joints, out_states


class AzureConfidence(IntEnum):
    """k4abt_joint_confidence_level_t."""

    NONE = 0
    """The joint is out of range (too far from the depth camera)."""
    LOW = 1
    """The joint is not observed (likely occluded) and predicted."""
    MEDIUM = 2
    """Medium confidence; the highest level the current SDK reports."""
    HIGH = 3
    """Reserved by the SDK for future use."""


_AZURE_STATES = np.array(
    [
        TrackingState.NOT_TRACKED,
        TrackingState.INFERRED,
        TrackingState.TRACKED,
        TrackingState.TRACKED,
    ],
    dtype=np.uint8,
)


def azure_confidence_to_state(confidence: npt.ArrayLike) -> StateArray:
    """Map k4abt confidence levels onto TrackingState, elementwise.

    NONE -> NOT_TRACKED, LOW (occluded, predicted) -> INFERRED, MEDIUM and HIGH -> TRACKED.

    Args:
        confidence: (...,) integer ``AzureConfidence`` values 0..3.

    Returns:
        (...,) uint8 TrackingState values.
    """
    levels = np.asarray(confidence)
    if not np.issubdtype(levels.dtype, np.integer) or (
        levels.size and (levels.min() < AzureConfidence.NONE or levels.max() > AzureConfidence.HIGH)
    ):
        raise ValueError(
            f"confidence: expected integer levels 0..3, got dtype {levels.dtype} "
            f"with values {np.unique(levels)[:8]}"
        )
    return np.asarray(_AZURE_STATES[levels], dtype=np.uint8)


NITE_TRACKED_ABOVE = 0.5
"""NiTE position confidences above this count as TRACKED.

NiTE reports in practice 0 (no estimate), 0.5 (estimated from a partial view, e.g. an
occluded joint) and 1 (seen). Its UserViewer sample draws limbs at 1 in colour, at 0.5 in
grey and hides those below 0.5, so 0.5 is a usable guess: INFERRED.
"""


def nite_confidence_to_state(confidence: npt.ArrayLike) -> StateArray:
    """Map NiTE joint position confidences onto TrackingState, elementwise.

    0 (or NaN) -> NOT_TRACKED, in (0, 0.5] -> INFERRED, above 0.5 -> TRACKED.

    Args:
        confidence: (...,) floats in [0, 1] from ``nite::SkeletonJoint::getPositionConfidence``.

    Returns:
        (...,) uint8 TrackingState values.
    """
    values = np.asarray(confidence, dtype=np.float64)
    finite = values[~np.isnan(values)]
    if finite.size and (finite.min() < 0.0 or finite.max() > 1.0):
        raise ValueError(
            f"confidence: expected values in [0, 1] or NaN, got values from "
            f"{finite.min():g} to {finite.max():g}"
        )
    out = np.full(values.shape, TrackingState.NOT_TRACKED, dtype=np.uint8)
    out[values > 0.0] = TrackingState.INFERRED
    out[values > NITE_TRACKED_ABOVE] = TrackingState.TRACKED
    return out
