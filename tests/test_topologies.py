"""Topologies as data and their mappings onto Kinect v1."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.skeleton import (
    AZURE_KINECT,
    KINECT_V1,
    KINECT_V2,
    NITE,
    TOPOLOGIES,
    AzureConfidence,
    Correspondence,
    JointMapping,
    Topology,
    TrackingState,
    azure_confidence_to_state,
    mapping_to_kinect_v1,
    nite_confidence_to_state,
    to_kinect_v1,
    topology_by_name,
)

NT, INF, TR = TrackingState.NOT_TRACKED, TrackingState.INFERRED, TrackingState.TRACKED

ALL = list(TOPOLOGIES.values())
IDS = [t.name for t in ALL]


def v1(name: str) -> int:
    return KINECT_V1.index(name)


def reachable_from_root(topology: Topology) -> set[int]:
    seen, stack = set(), [topology.root]
    while stack:
        j = stack.pop()
        seen.add(j)
        stack.extend(topology.children(j))
    return seen


# A standing person facing a sensor, in its frame (+x to the sensor's left, which is the
# person's right), metres.
V1_POSE = np.array(
    [
        [0.00, 0.95, 2.50],  # HipCenter
        [0.00, 1.10, 2.52],  # Spine
        [0.00, 1.45, 2.50],  # ShoulderCenter
        [0.00, 1.65, 2.50],  # Head
        [-0.19, 1.40, 2.50],  # ShoulderLeft
        [-0.25, 1.12, 2.48],  # ElbowLeft
        [-0.28, 0.88, 2.42],  # WristLeft
        [-0.29, 0.80, 2.40],  # HandLeft
        [0.19, 1.40, 2.50],  # ShoulderRight
        [0.25, 1.12, 2.48],  # ElbowRight
        [0.28, 0.88, 2.42],  # WristRight
        [0.29, 0.80, 2.40],  # HandRight
        [-0.09, 0.90, 2.50],  # HipLeft
        [-0.10, 0.50, 2.48],  # KneeLeft
        [-0.10, 0.08, 2.52],  # AnkleLeft
        [-0.10, 0.03, 2.40],  # FootLeft
        [0.09, 0.90, 2.50],  # HipRight
        [0.10, 0.50, 2.48],  # KneeRight
        [0.10, 0.08, 2.52],  # AnkleRight
        [0.10, 0.03, 2.40],  # FootRight
    ]
)


# --- topologies --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("topology", "joints"),
    [(KINECT_V1, 20), (KINECT_V2, 25), (NITE, 15), (AZURE_KINECT, 32)],
    ids=IDS,
)
def test_joint_and_bone_counts(topology: Topology, joints: int) -> None:
    assert topology.num_joints == joints
    assert len(topology.bones) == joints - 1
    assert topology.bones_array().shape == (joints - 1, 2)
    assert len(set(topology.joints)) == joints


@pytest.mark.parametrize("topology", ALL, ids=IDS)
def test_every_joint_reachable_from_root(topology: Topology) -> None:
    assert reachable_from_root(topology) == set(range(topology.num_joints))


@pytest.mark.parametrize("topology", ALL, ids=IDS)
def test_order_is_topological_root_first(topology: Topology) -> None:
    order = topology.order
    assert sorted(order) == list(range(topology.num_joints))
    assert order[0] == topology.root
    position = {j: i for i, j in enumerate(order)}
    for parent, child in topology.bones:
        assert position[parent] < position[child]


def test_roots_and_sdk_indices() -> None:
    assert KINECT_V1.joints[KINECT_V1.root] == "HipCenter"
    assert KINECT_V2.joints[KINECT_V2.root] == "SpineBase"
    assert NITE.joints[NITE.root] == "TORSO"
    assert AZURE_KINECT.joints[AZURE_KINECT.root] == "PELVIS"
    assert KINECT_V2.index("SpineShoulder") == 20
    assert KINECT_V2.index("ThumbRight") == 24
    assert NITE.index("TORSO") == 8
    assert AZURE_KINECT.index("HEAD") == 26
    assert AZURE_KINECT.index("EAR_RIGHT") == 31


@pytest.mark.parametrize(
    ("topology", "child", "parent"),
    [
        (KINECT_V2, "SpineShoulder", "SpineMid"),
        (KINECT_V2, "Neck", "SpineShoulder"),
        (KINECT_V2, "ShoulderLeft", "SpineShoulder"),
        (KINECT_V2, "ShoulderRight", "SpineShoulder"),
        (KINECT_V2, "HandTipLeft", "HandLeft"),
        (KINECT_V2, "ThumbLeft", "WristLeft"),
        (KINECT_V2, "ThumbRight", "WristRight"),
        (KINECT_V2, "HipRight", "SpineBase"),
        (NITE, "NECK", "TORSO"),
        (NITE, "LEFT_HIP", "TORSO"),
        (NITE, "RIGHT_HAND", "RIGHT_ELBOW"),
        (AZURE_KINECT, "CLAVICLE_LEFT", "SPINE_CHEST"),
        (AZURE_KINECT, "NECK", "SPINE_CHEST"),
        (AZURE_KINECT, "THUMB_RIGHT", "WRIST_RIGHT"),
        (AZURE_KINECT, "HANDTIP_RIGHT", "HAND_RIGHT"),
        (AZURE_KINECT, "EAR_LEFT", "HEAD"),
        (AZURE_KINECT, "HIP_LEFT", "PELVIS"),
    ],
)
def test_sdk_parents(topology: Topology, child: str, parent: str) -> None:
    assert topology.parents[topology.index(child)] == topology.index(parent)


def test_kinect_v1_order_is_index_order() -> None:
    assert KINECT_V1.order == tuple(range(20))
    assert KINECT_V1.bone_name(KINECT_V1.index("ElbowLeft")) == "Left upper arm"


def test_sdk_order_with_late_parent_is_accepted() -> None:
    # The case the old "parents precede children" rule rejected.
    assert KINECT_V2.parents[KINECT_V2.index("Neck")] > KINECT_V2.index("Neck")


@pytest.mark.parametrize(
    ("parents", "message"),
    [
        ((-1, 2, 1), "cycle"),
        ((-1, -1, 0), "one root"),
        ((1, 2, 0), "one root"),
        ((-1, 0, 3), "parent index 3"),
        ((-1, 1, 0), "parent index 1"),
    ],
)
def test_invalid_trees_rejected(parents: tuple[int, ...], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Topology(name="bad", joints=("a", "b", "c"), parents=parents)


def test_duplicate_names_rejected() -> None:
    with pytest.raises(ValueError, match="unique"):
        Topology(name="bad", joints=("a", "b", "a"), parents=(-1, 0, 0))


def test_registry() -> None:
    assert set(TOPOLOGIES) == {"kinect_v1", "kinect_v2", "nite", "azure_kinect"}
    for name, topology in TOPOLOGIES.items():
        assert topology.name == name
        assert topology_by_name(name) is topology
    with pytest.raises(ValueError, match=r"azure_kinect, kinect_v1, kinect_v2, nite.*'kinect3'"):
        topology_by_name("kinect3")


# --- mappings ----------------------------------------------------------------------------


@pytest.mark.parametrize("topology", ALL, ids=IDS)
def test_mapping_rows_are_convex(topology: Topology) -> None:
    mapping = mapping_to_kinect_v1(topology)
    assert mapping.weights.shape == (20, topology.num_joints)
    np.testing.assert_allclose(mapping.weights.sum(axis=1), 1.0)
    assert np.all(mapping.weights >= 0)
    assert not mapping.weights.flags.writeable
    for v in range(20):
        sources = mapping.sources(v)
        assert len(sources) >= 1
        assert (len(sources) > 1) == (mapping.correspondence[v] is Correspondence.INTERPOLATED)


def test_kinect_v1_mapping_is_identity() -> None:
    mapping = mapping_to_kinect_v1(KINECT_V1)
    np.testing.assert_array_equal(mapping.weights, np.eye(20))
    assert not mapping.synthesised.any()
    states = np.array([TR, INF, NT, TR] * 5, dtype=np.uint8)
    joints, out_states = to_kinect_v1(V1_POSE, states, mapping)
    np.testing.assert_array_equal(joints, V1_POSE)
    np.testing.assert_array_equal(out_states, states)


@pytest.mark.parametrize(
    ("topology", "pairs"),
    [
        (
            KINECT_V2,
            {
                "HipCenter": "SpineBase",
                "Spine": "SpineMid",
                "ShoulderCenter": "SpineShoulder",
                "HandLeft": "HandLeft",
            },
        ),
        (
            AZURE_KINECT,
            {
                "HipCenter": "PELVIS",
                "Spine": "SPINE_NAVEL",
                "ShoulderCenter": "NECK",
                "Head": "HEAD",
                "FootRight": "FOOT_RIGHT",
            },
        ),
        (
            NITE,
            {
                "Spine": "TORSO",
                "ShoulderCenter": "NECK",
                "HandLeft": "LEFT_HAND",
                "AnkleRight": "RIGHT_FOOT",
            },
        ),
    ],
    ids=["kinect_v2", "azure_kinect", "nite"],
)
def test_chosen_correspondences(topology: Topology, pairs: dict[str, str]) -> None:
    mapping = mapping_to_kinect_v1(topology)
    for v1_joint, source_joint in pairs.items():
        assert mapping.sources(v1(v1_joint)) == (topology.index(source_joint),)
        assert mapping.correspondence[v1(v1_joint)] is Correspondence.DIRECT


def test_kinect_v2_and_azure_map_every_v1_joint_directly() -> None:
    assert not mapping_to_kinect_v1(KINECT_V2).synthesised.any()
    assert not mapping_to_kinect_v1(AZURE_KINECT).synthesised.any()


def test_unknown_or_altered_topology_rejected() -> None:
    custom = Topology(name="custom", joints=("a", "b"), parents=(-1, 0))
    with pytest.raises(ValueError, match="custom"):
        mapping_to_kinect_v1(custom)
    fake_nite = Topology(name="nite", joints=NITE.joints[::-1], parents=(-1,) + (0,) * 14)
    with pytest.raises(ValueError, match="differs"):
        mapping_to_kinect_v1(fake_nite)


def test_joint_mapping_validates_rows() -> None:
    weights = np.eye(20)
    weights[0, 1] = 0.5
    with pytest.raises(ValueError, match="sum to 1"):
        JointMapping(KINECT_V1, weights, (Correspondence.DIRECT,) * 20)
    with pytest.raises(ValueError, match="HipCenter is direct"):
        JointMapping(
            KINECT_V1, weights / weights.sum(1, keepdims=True), (Correspondence.DIRECT,) * 20
        )


# --- NiTE -> v1 ----------------------------------------------------------------------------


def nite_from_v1(pose_v1: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """A NiTE skeleton for a v1 pose: NiTE's hand at v1's hand, foot at v1's ankle."""
    take = {
        "HEAD": "Head",
        "NECK": "ShoulderCenter",
        "TORSO": "Spine",
        "LEFT_SHOULDER": "ShoulderLeft",
        "RIGHT_SHOULDER": "ShoulderRight",
        "LEFT_ELBOW": "ElbowLeft",
        "RIGHT_ELBOW": "ElbowRight",
        "LEFT_HAND": "HandLeft",
        "RIGHT_HAND": "HandRight",
        "LEFT_HIP": "HipLeft",
        "RIGHT_HIP": "HipRight",
        "LEFT_KNEE": "KneeLeft",
        "RIGHT_KNEE": "KneeRight",
        "LEFT_FOOT": "AnkleLeft",
        "RIGHT_FOOT": "AnkleRight",
    }
    return np.stack([pose_v1[v1(take[name])] for name in NITE.joints])


def test_nite_positions() -> None:
    nite = nite_from_v1(V1_POSE)
    nite[NITE.index("LEFT_HIP")] = [-0.10, 0.92, 2.46]  # asymmetric hips
    joints, _ = to_kinect_v1(nite, np.full(15, TR, dtype=np.uint8), mapping_to_kinect_v1(NITE))
    hips = nite[[NITE.index("LEFT_HIP"), NITE.index("RIGHT_HIP")]]
    np.testing.assert_allclose(joints[v1("HipCenter")], hips.mean(axis=0))
    np.testing.assert_array_equal(joints[v1("Spine")], nite[NITE.index("TORSO")])
    np.testing.assert_array_equal(joints[v1("ShoulderCenter")], nite[NITE.index("NECK")])
    np.testing.assert_array_equal(joints[v1("WristLeft")], nite[NITE.index("LEFT_HAND")])
    np.testing.assert_array_equal(joints[v1("HandLeft")], nite[NITE.index("LEFT_HAND")])
    np.testing.assert_array_equal(joints[v1("AnkleRight")], nite[NITE.index("RIGHT_FOOT")])
    np.testing.assert_array_equal(joints[v1("FootRight")], nite[NITE.index("RIGHT_FOOT")])
    # Direct joints come back exactly; person's right keeps the larger x.
    for name in ("Head", "ShoulderLeft", "ElbowRight", "HandRight", "KneeLeft", "HipRight"):
        np.testing.assert_array_equal(joints[v1(name)], V1_POSE[v1(name)])
    assert joints[v1("ShoulderRight"), 0] > joints[v1("ShoulderLeft"), 0]


def test_nite_states() -> None:
    mapping = mapping_to_kinect_v1(NITE)
    states = np.full(15, TR, dtype=np.uint8)
    states[NITE.index("RIGHT_HIP")] = INF
    states[NITE.index("LEFT_KNEE")] = NT
    _, out = to_kinect_v1(nite_from_v1(V1_POSE), states, mapping)
    synthesised = {"HipCenter", "WristLeft", "WristRight", "FootLeft", "FootRight"}
    assert {KINECT_V1.joints[v] for v in np.flatnonzero(mapping.synthesised)} == synthesised
    assert out[v1("HipCenter")] == INF  # min(TRACKED, INFERRED), synthesised cap
    assert out[v1("WristLeft")] == INF  # tracked source, synthesised: capped
    assert out[v1("FootRight")] == INF
    assert out[v1("HandLeft")] == TR  # same source as WristLeft, but direct
    assert out[v1("HipRight")] == INF
    assert out[v1("KneeLeft")] == NT
    assert out[v1("Head")] == TR
    assert out.dtype == np.uint8


def test_nite_synthesised_joint_takes_minimum_of_sources() -> None:
    states = np.full(15, TR, dtype=np.uint8)
    states[NITE.index("LEFT_HIP")] = NT
    _, out = to_kinect_v1(nite_from_v1(V1_POSE), states, mapping_to_kinect_v1(NITE))
    assert out[v1("HipCenter")] == NT
    assert out[v1("HipRight")] == TR


def test_nan_source_gives_nan_and_not_tracked_only_where_it_contributes() -> None:
    nite = nite_from_v1(V1_POSE)
    nite[NITE.index("RIGHT_HIP"), 1] = np.nan
    states = np.full(15, TR, dtype=np.uint8)
    joints, out = to_kinect_v1(nite, states, mapping_to_kinect_v1(NITE))
    bad = {v1("HipCenter"), v1("HipRight")}
    for v in range(20):
        if v in bad:
            assert np.isnan(joints[v]).all()
            assert out[v] == NT
        else:
            assert np.isfinite(joints[v]).all()
            assert out[v] != NT


def test_batched_frames() -> None:
    mapping = mapping_to_kinect_v1(NITE)
    nite = np.stack([nite_from_v1(V1_POSE), nite_from_v1(V1_POSE + np.array([0.5, 0.0, 0.0]))])
    states = np.full((2, 15), TR, dtype=np.uint8)
    states[1, NITE.index("HEAD")] = INF
    joints, out = to_kinect_v1(nite[None], states[None], mapping)
    assert joints.shape == (1, 2, 20, 3)
    assert out.shape == (1, 2, 20)
    single, _ = to_kinect_v1(nite[1], states[1], mapping)
    np.testing.assert_allclose(joints[0, 1], single)
    np.testing.assert_allclose(joints[0, 1] - joints[0, 0], np.tile([0.5, 0, 0], (20, 1)))
    assert out[0, 0, v1("Head")] == TR
    assert out[0, 1, v1("Head")] == INF


@pytest.mark.parametrize(
    ("joints_shape", "states_shape", "message"),
    [((15, 2), (15,), "joints_m"), ((14, 3), (14,), "joints_m"), ((15, 3), (2, 15), "states")],
)
def test_shape_errors(
    joints_shape: tuple[int, ...], states_shape: tuple[int, ...], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        to_kinect_v1(
            np.zeros(joints_shape),
            np.zeros(states_shape, dtype=np.uint8),
            mapping_to_kinect_v1(NITE),
        )


def test_state_value_errors() -> None:
    mapping = mapping_to_kinect_v1(NITE)
    with pytest.raises(ValueError, match="states"):
        to_kinect_v1(np.zeros((15, 3)), np.full(15, 3, dtype=np.uint8), mapping)
    with pytest.raises(ValueError, match="states"):
        to_kinect_v1(np.zeros((15, 3)), np.full(15, 1.5), mapping)


# --- Kinect v2 -> v1 -----------------------------------------------------------------------


V1_TO_V2_NAME = {"HipCenter": "SpineBase", "Spine": "SpineMid", "ShoulderCenter": "SpineShoulder"}


def v2_from_v1(pose_v1: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """A Kinect v2 skeleton built from a v1 one, adding the joints v1 lacks."""
    rename = {new: old for old, new in V1_TO_V2_NAME.items()}
    out = np.full((25, 3), np.nan)
    for j, name in enumerate(KINECT_V2.joints):
        source = rename.get(name, name)
        if source in KINECT_V1.joints:
            out[j] = pose_v1[v1(source)]
    head, neck_base = pose_v1[v1("Head")], pose_v1[v1("ShoulderCenter")]
    out[KINECT_V2.index("Neck")] = 0.5 * (head + neck_base)
    for side in ("Left", "Right"):
        wrist, hand = pose_v1[v1(f"Wrist{side}")], pose_v1[v1(f"Hand{side}")]
        out[KINECT_V2.index(f"HandTip{side}")] = hand + 0.8 * (hand - wrist)
        outward = np.array([0.03 if side == "Right" else -0.03, 0.0, 0.0])
        out[KINECT_V2.index(f"Thumb{side}")] = hand + outward
    return out


def test_kinect_v2_from_v1_maps_back_exactly() -> None:
    v2 = v2_from_v1(V1_POSE)
    assert np.isfinite(v2).all()
    states_v1 = np.array([TR, TR, INF, TR, NT] * 4, dtype=np.uint8)
    states_v2 = np.full(25, TR, dtype=np.uint8)
    for v, name in enumerate(KINECT_V1.joints):
        states_v2[KINECT_V2.index(V1_TO_V2_NAME.get(name, name))] = states_v1[v]
    # v2-only joints do not leak into v1, whatever their state or value.
    states_v2[KINECT_V2.index("Neck")] = NT
    v2[KINECT_V2.index("HandTipLeft")] = np.nan
    joints, out = to_kinect_v1(v2, states_v2, mapping_to_kinect_v1(KINECT_V2))
    np.testing.assert_array_equal(joints, V1_POSE)
    np.testing.assert_array_equal(out, states_v1)


# --- Azure Kinect -----------------------------------------------------------------------------


def test_azure_confidence_to_state() -> None:
    levels = np.array([[0, 1], [2, 3]])
    np.testing.assert_array_equal(azure_confidence_to_state(levels), [[NT, INF], [TR, TR]])
    assert azure_confidence_to_state(levels).dtype == np.uint8
    assert azure_confidence_to_state(AzureConfidence.LOW) == INF
    with pytest.raises(ValueError, match="confidence"):
        azure_confidence_to_state([4])
    with pytest.raises(ValueError, match="confidence"):
        azure_confidence_to_state([1.0])


def test_azure_skeleton_maps_by_name() -> None:
    rng = np.random.default_rng(7)
    azure = rng.normal(size=(32, 3))
    confidence = np.full(32, AzureConfidence.MEDIUM)
    confidence[AZURE_KINECT.index("WRIST_LEFT")] = AzureConfidence.LOW
    confidence[AZURE_KINECT.index("SPINE_CHEST")] = AzureConfidence.NONE  # not used by v1
    joints, out = to_kinect_v1(
        azure, azure_confidence_to_state(confidence), mapping_to_kinect_v1(AZURE_KINECT)
    )
    np.testing.assert_array_equal(joints[v1("ShoulderCenter")], azure[AZURE_KINECT.index("NECK")])
    np.testing.assert_array_equal(joints[v1("KneeRight")], azure[AZURE_KINECT.index("KNEE_RIGHT")])
    assert out[v1("WristLeft")] == INF
    assert np.count_nonzero(out == TR) == 19


def test_nite_confidence_to_state() -> None:
    confidence = np.array([0.0, 0.25, 0.5, 0.51, 1.0, np.nan])
    np.testing.assert_array_equal(nite_confidence_to_state(confidence), [NT, INF, INF, TR, TR, NT])
    with pytest.raises(ValueError, match="confidence"):
        nite_confidence_to_state([1.5])
    with pytest.raises(ValueError, match="confidence"):
        nite_confidence_to_state([-0.1])


@pytest.mark.parametrize("topology", ALL, ids=IDS)
def test_mapping_commutes_with_rigid_transforms(topology: Topology) -> None:
    rng = np.random.default_rng(3)
    joints = rng.normal(size=(topology.num_joints, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation = q * np.sign(np.linalg.det(q))
    translation = np.array([0.4, -1.0, 2.0])
    states = np.full(topology.num_joints, TR, dtype=np.uint8)
    mapping = mapping_to_kinect_v1(topology)
    mapped, _ = to_kinect_v1(joints, states, mapping)
    moved, _ = to_kinect_v1(joints @ rotation.T + translation, states, mapping)
    np.testing.assert_allclose(moved, mapped @ rotation.T + translation, atol=1e-12)
