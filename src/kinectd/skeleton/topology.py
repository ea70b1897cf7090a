"""Kinematic trees as data.

A topology is an ordered list of joint names and, per joint, the index of its parent in the
kinematic tree (-1 at the root). Bones are the (parent, child) pairs. Every topology that
kinectd reads is mapped onto Kinect v1 (`KINECT_V1`), the topology the fusion works in.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class Topology:
    """A named kinematic tree.

    The joint order is the sensor SDK's (it is the order of the joint arrays on the wire and
    in files), so a parent need not precede its children: Kinect v2's SpineShoulder (20) is
    the parent of Neck (2). Code that must visit parents before children (forward
    kinematics, accumulating bone transforms) iterates ``order`` instead of ``range(J)``.

    Attributes:
        name: identifier used in config and on the wire (``kinect_v1``, ``kinect_v2``, ...).
        joints: J unique joint names, in the order of the joint arrays.
        parents: J parent indices, -1 for the root. Exactly one root; every other entry is
            in 0..J-1, and following parents from any joint reaches the root (no cycles).
        bone_names: one human-readable name per non-root joint j, naming the bone
            (parents[j], j); keyed by the child joint's name.
    """

    name: str
    joints: tuple[str, ...]
    parents: tuple[int, ...]
    bone_names: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.joints) != len(self.parents):
            raise ValueError(
                f"topology {self.name}: {len(self.joints)} joints but {len(self.parents)} parents"
            )
        if len(set(self.joints)) != len(self.joints):
            raise ValueError(f"topology {self.name}: joint names are not unique")
        num = len(self.joints)
        for j, p in enumerate(self.parents):
            if p == j or not -1 <= p < num:
                raise ValueError(
                    f"topology {self.name}: joint {self.joints[j]} has parent index {p}; "
                    f"expected -1 or another joint's index in 0..{num - 1}"
                )
        roots = [j for j, p in enumerate(self.parents) if p == -1]
        if len(roots) != 1:
            raise ValueError(f"topology {self.name}: expected one root, found {len(roots)}")
        if len(self.order) != num:
            # With one parent per joint, a joint the root does not reach lies on a cycle.
            stray = sorted(set(self.joints) - {self.joints[j] for j in self.order})
            raise ValueError(
                f"topology {self.name}: joints {stray} are not reachable from the root "
                f"{self.joints[roots[0]]}; their parents form a cycle"
            )
        unknown = set(self.bone_names) - set(self.joints)
        if unknown:
            raise ValueError(f"topology {self.name}: bone names for unknown joints {unknown}")

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    @property
    def root(self) -> int:
        return self.parents.index(-1)

    @cached_property
    def order(self) -> tuple[int, ...]:
        """The J joint indices in a topological order, root first.

        Every parent comes before its children. Among the joints whose parent has been
        visited the smallest index comes next, so the order is deterministic and a topology
        whose parents already precede their children (``KINECT_V1``) gets ``range(J)``.
        """
        children: list[list[int]] = [[] for _ in self.parents]
        for j, p in enumerate(self.parents):
            if p >= 0:
                children[p].append(j)
        ready = [self.root]
        visited: list[int] = []
        while ready:
            j = heapq.heappop(ready)
            visited.append(j)
            for c in children[j]:
                heapq.heappush(ready, c)
        return tuple(visited)

    @property
    def bones(self) -> tuple[tuple[int, int], ...]:
        """The B = J - 1 bones as (parent, child) joint indices, in child index order
        (not necessarily parents first; see ``order``)."""
        return tuple((p, j) for j, p in enumerate(self.parents) if p >= 0)

    def bones_array(self) -> npt.NDArray[np.intp]:
        """Bones as a (B, 2) integer array of (parent, child)."""
        return np.array(self.bones, dtype=np.intp).reshape(-1, 2)

    def bone_name(self, child: int) -> str:
        """Name of the bone ending at joint ``child``."""
        joint = self.joints[child]
        return self.bone_names.get(joint, f"{self.joints[self.parents[child]]}-{joint}")

    def index(self, joint: str) -> int:
        try:
            return self.joints.index(joint)
        except ValueError:
            raise KeyError(f"topology {self.name} has no joint {joint!r}") from None

    def children(self, joint: int) -> tuple[int, ...]:
        return tuple(j for j, p in enumerate(self.parents) if p == joint)


# Kinect SDK v1 order (NUI_SKELETON_POSITION_INDEX). The bone names are the paper's
# (Tables I and II), keyed by the bone's child joint.
KINECT_V1 = Topology(
    name="kinect_v1",
    joints=(
        "HipCenter",
        "Spine",
        "ShoulderCenter",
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
    ),
    parents=(
        -1,
        0,
        1,
        2,
        2,
        4,
        5,
        6,
        2,
        8,
        9,
        10,
        0,
        12,
        13,
        14,
        0,
        16,
        17,
        18,
    ),
    bone_names={
        "Spine": "Pelvis",
        "ShoulderCenter": "Spine",
        "Head": "Head",
        "ShoulderLeft": "Left shoulder",
        "ElbowLeft": "Left upper arm",
        "WristLeft": "Left forearm",
        "HandLeft": "Left hand",
        "ShoulderRight": "Right shoulder",
        "ElbowRight": "Right upper arm",
        "WristRight": "Right forearm",
        "HandRight": "Right hand",
        "HipLeft": "Left hip",
        "KneeLeft": "Left upper leg",
        "AnkleLeft": "Left lower leg",
        "FootLeft": "Left foot",
        "HipRight": "Right hip",
        "KneeRight": "Right upper leg",
        "AnkleRight": "Right lower leg",
        "FootRight": "Right foot",
    },
)


KINECT_V1_TORSO: tuple[str, ...] = (
    "HipCenter",
    "Spine",
    "ShoulderCenter",
    "ShoulderLeft",
    "ShoulderRight",
    "HipLeft",
    "HipRight",
)
"""The Kinect v1 joints of the torso: steady, and the same in a view mirrored left to right
as a set (a person's position: motion offsets, person association, multi-person metrics)."""


def mirror_permutation(topology: Topology = KINECT_V1) -> npt.NDArray[np.intp]:
    """(J,) the joint index each joint takes under a left/right relabelling.

    Every joint whose name contains ``Left`` maps to the joint named with ``Right`` instead
    (and back); a joint without a counterpart (the spine, the head) maps to itself. For
    Kinect v1 the swapped joints are exactly the limb joints: shoulders, elbows, wrists,
    hands, hips, knees, ankles and feet.
    """
    perm = np.arange(topology.num_joints, dtype=np.intp)
    for j, name in enumerate(topology.joints):
        if "Left" in name:
            other = name.replace("Left", "Right")
        elif "Right" in name:
            other = name.replace("Right", "Left")
        else:
            continue
        if other in topology.joints:
            perm[j] = topology.joints.index(other)
    return perm
