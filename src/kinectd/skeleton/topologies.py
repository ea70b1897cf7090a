"""The sensors' skeleton topologies, as data, and a registry of them by name.

Each topology keeps its SDK's joint order, which is the order of the joint arrays a driver
receives and writes; parents do not always precede their children in it (see
``Topology.order``). ``KINECT_V1``, the topology the fusion works in, lives in
``kinectd.skeleton.topology``; ``kinectd.skeleton.mapping`` maps the others onto it.
docs/topologies.md tabulates every joint with its index and parent.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from kinectd.skeleton.topology import KINECT_V1, Topology


def _from_parent_names(name: str, joints: tuple[str, ...], parent_of: dict[str, str]) -> Topology:
    """Build a topology from its joint order and a child -> parent name table.

    The root is the one joint missing from ``parent_of``. Naming parents instead of writing
    index tuples keeps the tables checkable against the SDK documentation by eye.
    """
    unknown = (set(parent_of) | set(parent_of.values())) - set(joints)
    if unknown:
        raise ValueError(f"topology {name}: parent table names unknown joints {sorted(unknown)}")
    parents = tuple(joints.index(parent_of[j]) if j in parent_of else -1 for j in joints)
    return Topology(name=name, joints=joints, parents=parents)


# Kinect for Windows SDK 2.0, JointType order. Bones are the SDK's (the BodyBasics sample's
# bone list): the spine runs SpineBase -> SpineMid -> SpineShoulder -> Neck -> Head, the
# shoulders hang off SpineShoulder, the thumb off the wrist and the hand tip off the hand.
KINECT_V2 = _from_parent_names(
    "kinect_v2",
    (
        "SpineBase",
        "SpineMid",
        "Neck",
        "Head",
        "ShoulderLeft",
        "ElbowLeft",
        "WristLeft",
        "HandLeft",
        "ShoulderRight",
        "ElbowRight",
        "WristRight",
        "HandRight",
        "HipLeft",
        "KneeLeft",
        "AnkleLeft",
        "FootLeft",
        "HipRight",
        "KneeRight",
        "AnkleRight",
        "FootRight",
        "SpineShoulder",
        "HandTipLeft",
        "ThumbLeft",
        "HandTipRight",
        "ThumbRight",
    ),
    {
        "SpineMid": "SpineBase",
        "SpineShoulder": "SpineMid",
        "Neck": "SpineShoulder",
        "Head": "Neck",
        "ShoulderLeft": "SpineShoulder",
        "ElbowLeft": "ShoulderLeft",
        "WristLeft": "ElbowLeft",
        "HandLeft": "WristLeft",
        "HandTipLeft": "HandLeft",
        "ThumbLeft": "WristLeft",
        "ShoulderRight": "SpineShoulder",
        "ElbowRight": "ShoulderRight",
        "WristRight": "ElbowRight",
        "HandRight": "WristRight",
        "HandTipRight": "HandRight",
        "ThumbRight": "WristRight",
        "HipLeft": "SpineBase",
        "KneeLeft": "HipLeft",
        "AnkleLeft": "KneeLeft",
        "FootLeft": "AnkleLeft",
        "HipRight": "SpineBase",
        "KneeRight": "HipRight",
        "AnkleRight": "KneeRight",
        "FootRight": "AnkleRight",
    },
)

# OpenNI 2 / NiTE 2, nite::JointType order. NiTE publishes no hierarchy (its samples draw a
# graph with the shoulder-torso-hip triangles); this tree is rooted at TORSO with the head
# and both shoulders on NECK, the hips on TORSO, as OpenNI's skeleton orientations chain.
NITE = _from_parent_names(
    "nite",
    (
        "HEAD",
        "NECK",
        "LEFT_SHOULDER",
        "RIGHT_SHOULDER",
        "LEFT_ELBOW",
        "RIGHT_ELBOW",
        "LEFT_HAND",
        "RIGHT_HAND",
        "TORSO",
        "LEFT_HIP",
        "RIGHT_HIP",
        "LEFT_KNEE",
        "RIGHT_KNEE",
        "LEFT_FOOT",
        "RIGHT_FOOT",
    ),
    {
        "NECK": "TORSO",
        "HEAD": "NECK",
        "LEFT_SHOULDER": "NECK",
        "LEFT_ELBOW": "LEFT_SHOULDER",
        "LEFT_HAND": "LEFT_ELBOW",
        "RIGHT_SHOULDER": "NECK",
        "RIGHT_ELBOW": "RIGHT_SHOULDER",
        "RIGHT_HAND": "RIGHT_ELBOW",
        "LEFT_HIP": "TORSO",
        "LEFT_KNEE": "LEFT_HIP",
        "LEFT_FOOT": "LEFT_KNEE",
        "RIGHT_HIP": "TORSO",
        "RIGHT_KNEE": "RIGHT_HIP",
        "RIGHT_FOOT": "RIGHT_KNEE",
    },
)

# Azure Kinect Body Tracking SDK, k4abt_joint_id_t order, with the SDK's documented joint
# hierarchy (its "Joint hierarchy" table). This order happens to list parents first.
AZURE_KINECT = _from_parent_names(
    "azure_kinect",
    (
        "PELVIS",
        "SPINE_NAVEL",
        "SPINE_CHEST",
        "NECK",
        "CLAVICLE_LEFT",
        "SHOULDER_LEFT",
        "ELBOW_LEFT",
        "WRIST_LEFT",
        "HAND_LEFT",
        "HANDTIP_LEFT",
        "THUMB_LEFT",
        "CLAVICLE_RIGHT",
        "SHOULDER_RIGHT",
        "ELBOW_RIGHT",
        "WRIST_RIGHT",
        "HAND_RIGHT",
        "HANDTIP_RIGHT",
        "THUMB_RIGHT",
        "HIP_LEFT",
        "KNEE_LEFT",
        "ANKLE_LEFT",
        "FOOT_LEFT",
        "HIP_RIGHT",
        "KNEE_RIGHT",
        "ANKLE_RIGHT",
        "FOOT_RIGHT",
        "HEAD",
        "NOSE",
        "EYE_LEFT",
        "EAR_LEFT",
        "EYE_RIGHT",
        "EAR_RIGHT",
    ),
    {
        "SPINE_NAVEL": "PELVIS",
        "SPINE_CHEST": "SPINE_NAVEL",
        "NECK": "SPINE_CHEST",
        "CLAVICLE_LEFT": "SPINE_CHEST",
        "SHOULDER_LEFT": "CLAVICLE_LEFT",
        "ELBOW_LEFT": "SHOULDER_LEFT",
        "WRIST_LEFT": "ELBOW_LEFT",
        "HAND_LEFT": "WRIST_LEFT",
        "HANDTIP_LEFT": "HAND_LEFT",
        "THUMB_LEFT": "WRIST_LEFT",
        "CLAVICLE_RIGHT": "SPINE_CHEST",
        "SHOULDER_RIGHT": "CLAVICLE_RIGHT",
        "ELBOW_RIGHT": "SHOULDER_RIGHT",
        "WRIST_RIGHT": "ELBOW_RIGHT",
        "HAND_RIGHT": "WRIST_RIGHT",
        "HANDTIP_RIGHT": "HAND_RIGHT",
        "THUMB_RIGHT": "WRIST_RIGHT",
        "HIP_LEFT": "PELVIS",
        "KNEE_LEFT": "HIP_LEFT",
        "ANKLE_LEFT": "KNEE_LEFT",
        "FOOT_LEFT": "ANKLE_LEFT",
        "HIP_RIGHT": "PELVIS",
        "KNEE_RIGHT": "HIP_RIGHT",
        "ANKLE_RIGHT": "KNEE_RIGHT",
        "FOOT_RIGHT": "ANKLE_RIGHT",
        "HEAD": "NECK",
        "NOSE": "HEAD",
        "EYE_LEFT": "HEAD",
        "EAR_LEFT": "HEAD",
        "EYE_RIGHT": "HEAD",
        "EAR_RIGHT": "HEAD",
    },
)

TOPOLOGIES: Mapping[str, Topology] = MappingProxyType(
    {t.name: t for t in (KINECT_V1, KINECT_V2, NITE, AZURE_KINECT)}
)
"""Every known topology by its ``name`` (the value config files and the wire carry)."""


def topology_by_name(name: str) -> Topology:
    """The topology called ``name``; ValueError naming the valid names otherwise."""
    try:
        return TOPOLOGIES[name]
    except KeyError:
        valid = ", ".join(sorted(TOPOLOGIES))
        raise ValueError(f"topology name: expected one of {valid}, got {name!r}") from None
