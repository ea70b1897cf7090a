"""Per-set association of sensor bodies to persons (kinectd.persons.association), on
synthetic scenes from person_scenes."""

from __future__ import annotations

import numpy as np
import pytest

from kinectd.persons.association import (
    UNUSABLE,
    AssociationParams,
    LimbTerm,
    SensorBodies,
    associate,
    merge_members,
    torso_centroids,
)
from kinectd.skeleton.topology import KINECT_V1
from kinectd.validation import ParamError
from person_scenes import MIRROR, Seen, observe, pose, ring

J = KINECT_V1.num_joints


def _check_one_body_per_sensor(seen: Seen, person: tuple[np.ndarray, ...]) -> None:
    for persons in person:
        placed = persons[persons >= 0]
        assert placed.size == np.unique(placed).size


def _accuracy(seen: Seen, person: tuple[np.ndarray, ...]) -> float:
    right = sum(int(np.sum(p == t)) for p, t in zip(person, seen.truth, strict=True))
    return right / sum(t.size for t in seen.truth)


@pytest.mark.parametrize("gap_m", [1.0, 1.5, 2.0, 3.0])
def test_two_persons_apart_are_assigned_to_the_right_track(gap_m: float) -> None:
    rng = np.random.default_rng(int(gap_m * 10))
    headings = np.array([[0.0, 1.0], [1.0, 0.3]])
    truth = np.stack([pose((-gap_m / 2, 0.2), headings[0]), pose((gap_m / 2, -0.1), headings[1])])
    seen = observe(truth, headings, ring(4), rng, nearest_only={2: 2})
    # The tracks' predictions are last set's poses, a few centimetres off.
    ref = truth + rng.normal(0.0, 0.03, truth.shape)
    result = associate(seen.sensors, ref, AssociationParams())
    assert result.num_new == 0
    for s in range(4):
        np.testing.assert_array_equal(result.person[s], seen.truth[s])
        np.testing.assert_array_equal(result.mirrored[s], seen.mirrored[s])
    _check_one_body_per_sensor(seen, result.person)
    for p in range(2):
        sensors = [s for s, _ in result.members(p)]
        assert len(sensors) == len(set(sensors))


def test_a_back_view_is_assigned_and_flagged_mirrored() -> None:
    rng = np.random.default_rng(3)
    headings = np.array([[0.0, 1.0], [0.0, 1.0]])
    truth = np.stack([pose((-0.4, 0.0), headings[0]), pose((0.4, 0.0), headings[1])])
    # Two sensors in front (+z), one behind (-z): persons 0.8 m apart, so the limb term is on.
    sensors = np.array([[-1.0, 1.0, 3.0], [1.0, 1.0, 3.0], [0.0, 1.0, -3.0]])
    seen = observe(truth, headings, sensors, rng, drop=0.0)
    assert seen.mirrored[2].all()
    assert not seen.mirrored[0].any()
    result = associate(seen.sensors, truth, AssociationParams())
    for s in range(3):
        np.testing.assert_array_equal(result.person[s], seen.truth[s])
        np.testing.assert_array_equal(result.mirrored[s], seen.mirrored[s])
    # Merged in the person's labelling, the back view's left hand lands on the left hand.
    joints, ok = merge_members(result, seen.sensors, 0)
    assert ok.all()
    assert np.abs(joints - truth[0]).max() < 0.1


def test_a_new_person_from_a_back_view_takes_the_majority_labelling() -> None:
    rng = np.random.default_rng(4)
    heading = np.array([[0.0, 1.0]])
    truth = pose((0.0, 0.0), heading[0])[None]
    # The first sensor is behind the person, the other two in front.
    sensors = np.array([[0.0, 1.0, -3.0], [-1.0, 1.0, 3.0], [1.0, 1.0, 3.0]])
    seen = observe(truth, heading, sensors, rng, drop=0.0)
    result = associate(seen.sensors, np.zeros((0, J, 3)), AssociationParams())
    assert result.num_new == 1
    assert [bool(m[0]) for m in result.mirrored] == [True, False, False]


def test_bodies_beyond_the_gate_start_new_persons() -> None:
    rng = np.random.default_rng(5)
    headings = np.array([[0.0, 1.0], [0.0, 1.0]])
    truth = np.stack([pose((0.0, 0.0), headings[0]), pose((2.5, 0.0), headings[1])])
    seen = observe(truth, headings, ring(3), rng)
    # Only the first person is tracked: the second must not be forced onto it.
    result = associate(seen.sensors, truth[:1], AssociationParams())
    assert result.num_tracks == 1
    assert result.num_new == 1
    for s in range(3):
        np.testing.assert_array_equal(result.person[s], seen.truth[s])
    assert len(result.members(1)) == 3


def test_a_body_with_too_few_torso_joints_is_unusable() -> None:
    joints = pose((0.0, 0.0), (0.0, 1.0))[None]
    tracked = np.zeros((1, J), dtype=np.bool_)
    tracked[0, KINECT_V1.index("HandLeft")] = True
    result = associate([SensorBodies("k0", joints, tracked)], joints, AssociationParams())
    assert result.person[0].tolist() == [UNUSABLE]
    assert result.num_new == 0


def test_torso_centroid_uses_only_tracked_torso_joints() -> None:
    joints = pose((1.0, 2.0), (0.0, 1.0))[None]
    tracked = np.ones((1, J), dtype=np.bool_)
    tracked[0, KINECT_V1.index("Head")] = False
    centroid = torso_centroids(joints, tracked)
    assert centroid[0, 0] == pytest.approx(1.0)
    assert centroid[0, 2] == pytest.approx(2.0)
    assert torso_centroids(joints, np.zeros((1, J), dtype=np.bool_)).shape == (1, 3)


def test_missed_persons_are_matched_only_with_what_the_others_left() -> None:
    rng = np.random.default_rng(6)
    heading = np.array([[0.0, 1.0]])
    truth = pose((0.0, 0.0), heading[0])[None]
    seen = observe(truth, heading, ring(3), rng)
    # Two predictions of which the missed one is nearer: the seen one keeps the body.
    ref = np.stack([truth[0] + [0.3, 0.0, 0.0], truth[0] + [0.05, 0.0, 0.0]])
    result = associate(seen.sensors, ref, AssociationParams(), missed=np.array([False, True]))
    assert all(p.tolist() == [0] for p in result.person)
    # Past the ordinary gate, within the re-identification gate, a missed person is found.
    far = np.stack([truth[0] + [0.8, 0.0, 0.0]])
    found = associate(seen.sensors, far, AssociationParams(), missed=np.array([True]))
    assert all(p.tolist() == [0] for p in found.person)
    unseen = associate(seen.sensors, far, AssociationParams())
    assert all(p.tolist() == [1] for p in unseen.person)


def test_never_two_bodies_of_one_sensor_in_one_person() -> None:
    rng = np.random.default_rng(20240518)
    params = [
        AssociationParams(),
        AssociationParams(limb_term=LimbTerm.ALWAYS, gate_m=1.5, reid_gate_m=2.0),
    ]
    for trial in range(300):
        count = int(rng.integers(1, 5))
        floor = rng.uniform(-1.5, 1.5, (count, 2))
        headings = rng.normal(size=(count, 2))
        truth = np.stack(
            [pose(floor[p], headings[p], rng.uniform(0.85, 1.1)) for p in range(count)]
        )
        seen = observe(
            truth, headings, ring(int(rng.integers(2, 5))), rng, drop=float(rng.uniform(0, 0.5))
        )
        # Predictions: the truth moved at random, some tracks missing, some missed.
        num_ref = int(rng.integers(0, count + 2))
        ref = np.array([truth[p % count] + rng.normal(0, 0.3, 3) for p in range(num_ref)])
        ref = ref.reshape(num_ref, J, 3)
        missed = rng.random(num_ref) < 0.3
        result = associate(seen.sensors, ref, params[trial % 2], missed=missed)
        _check_one_body_per_sensor(seen, result.person)
        for p in range(result.num_persons):
            sensors = [s for s, _ in result.members(p)]
            assert len(sensors) == len(set(sensors))


def test_accuracy_over_random_two_and_three_person_scenes() -> None:
    rng = np.random.default_rng(7)
    accuracies = []
    for _ in range(60):
        count = int(rng.integers(2, 4))
        # Persons at least 0.6 m apart (shoulder to shoulder), at most a few metres.
        floor = [rng.uniform(-1.5, 1.5, 2)]
        while len(floor) < count:
            cand = rng.uniform(-1.5, 1.5, 2)
            if min(np.linalg.norm(cand - f) for f in floor) > 0.6:
                floor.append(cand)
        headings = rng.normal(size=(count, 2))
        truth = np.stack([pose(floor[p], headings[p]) for p in range(count)])
        seen = observe(truth, headings, ring(4), rng, nearest_only={3: 2})
        ref = truth + rng.normal(0.0, 0.02, 3)
        result = associate(seen.sensors, ref, AssociationParams())
        accuracies.append(_accuracy(seen, result.person))
        for s, flags in enumerate(result.mirrored):
            np.testing.assert_array_equal(flags, seen.mirrored[s])
    assert min(accuracies) == 1.0


def test_mirror_detection_can_be_switched_off() -> None:
    from kinectd.persons.association import MirrorHandling

    joints = pose((0.0, 0.0), (0.0, 1.0))
    body = joints[MIRROR][None]
    bodies = SensorBodies("k0", body, np.ones((1, J), dtype=np.bool_))
    on = associate([bodies], joints[None], AssociationParams())
    off = associate([bodies], joints[None], AssociationParams(mirror=MirrorHandling.OFF))
    assert on.mirrored[0].tolist() == [True]
    assert off.mirrored[0].tolist() == [False]
    assert on.person[0].tolist() == off.person[0].tolist() == [0]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("gate_m", 0.0),
        ("gate_m", float("nan")),
        ("reid_gate_m", 0.2),
        ("near_m", -1.0),
        ("limb_weight", -0.1),
        ("mirror_margin_m", -0.01),
        ("min_torso_joints", 0),
        ("min_torso_joints", 8),
        ("min_torso_joints", 2.5),
        ("min_limb_joints", 21),
        ("limb_term", "near"),
        ("mirror", True),
    ],
)
def test_bad_parameters_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ParamError) as info:
        AssociationParams(**{field: value})  # type: ignore[arg-type]
    assert info.value.key == field


def test_bodies_of_the_wrong_shape_are_refused() -> None:
    with pytest.raises(ValueError, match="joints_m"):
        SensorBodies("k0", np.zeros((1, 15, 3)), np.zeros((1, 15), dtype=np.bool_))
    assert SensorBodies.empty("k0").num_bodies == 0
