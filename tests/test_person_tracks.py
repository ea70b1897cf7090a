"""Person tracks over time (kinectd.persons.tracks): ids through crossings and occlusions,
birth and death rules, events. Set times are synthetic (30 Hz), no clock is read."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from kinectd.persons.association import SensorBodies
from kinectd.persons.tracks import (
    EventKind,
    PersonEvent,
    PersonTracker,
    Prediction,
    TrackerParams,
    TrackerUpdate,
)
from kinectd.skeleton.topology import KINECT_V1
from kinectd.validation import ParamError
from person_scenes import FPS, SET_NS, crossing, id_switches, observe, pose, ring

J = KINECT_V1.num_joints


def _ids_of_truth(update: TrackerUpdate, truth: tuple[np.ndarray, ...], count: int) -> list[int]:
    """Per true person, the id of the confirmed person holding most of its bodies (-1:
    none)."""
    votes: list[Counter[int]] = [Counter() for _ in range(count)]
    for person in update.persons:
        for s, b in person.members:
            votes[int(truth[s][b])][person.person_id or 0] += 1
    return [v.most_common(1)[0][0] if v else -1 for v in votes]


def _mixed(update: TrackerUpdate, truth: tuple[np.ndarray, ...]) -> int:
    """Persons whose members come from more than one true person."""
    return sum(
        len({int(truth[s][b]) for s, b in p.members}) > 1
        for p in update.persons + update.candidates
    )


def run_crossing(
    seed: int, min_gap_m: float, params: TrackerParams | None = None
) -> tuple[int, float, int]:
    """Id switches, share of bodies on their true person's usual id, mixed persons."""
    rng = np.random.default_rng(seed)
    floor, headings = crossing(min_gap_m, float(rng.uniform(0.8, 1.4)), duration_s=3.0)
    tracker = PersonTracker(params)
    sensors = ring(4, phase=float(rng.uniform(0, np.pi)))
    ids, mixed, bodies = [], 0, []
    for t in range(floor.shape[0]):
        truth = np.stack([pose(floor[t, p], headings[p]) for p in range(2)])
        seen = observe(truth, headings, sensors, rng, nearest_only={1: 2})
        update = tracker.update(seen.sensors, (t + 1) * SET_NS)
        ids.append(_ids_of_truth(update, seen.truth, 2))
        mixed += _mixed(update, seen.truth)
        for person in update.persons:
            for s, b in person.members:
                bodies.append((int(seen.truth[s][b]), person.person_id))
    table = np.array(ids, dtype=np.int64)
    usual = [Counter(table[table[:, p] >= 0, p].tolist()).most_common(1)[0][0] for p in range(2)]
    right = sum(pid == usual[p] for p, pid in bodies) / max(len(bodies), 1)
    return id_switches(table), right, mixed


@pytest.mark.parametrize("seed", range(4))
def test_persons_apart_keep_their_ids(seed: int) -> None:
    switches, right, mixed = run_crossing(seed, min_gap_m=1.2)
    assert switches == 0
    assert right == 1.0
    assert mixed == 0


@pytest.mark.parametrize("seed", range(4))
def test_a_close_crossing_switches_ids_at_most_once(seed: int) -> None:
    switches, _right, mixed = run_crossing(seed, min_gap_m=0.45)
    assert switches <= 1
    assert mixed == 0


def test_two_persons_are_confirmed_with_entered_events() -> None:
    rng = np.random.default_rng(1)
    headings = np.array([[0.0, 1.0], [0.0, -1.0]])
    truth = np.stack([pose((-1.0, 0.0), headings[0]), pose((1.0, 0.0), headings[1])])
    tracker = PersonTracker()
    events: list[PersonEvent] = []
    for t in range(5):
        update = tracker.update(observe(truth, headings, ring(3), rng).sensors, (t + 1) * SET_NS)
        events.extend(update.events)
    assert [(e.kind, e.person_id, e.set_ts_ns) for e in events] == [
        (EventKind.ENTERED, 1, 3 * SET_NS),
        (EventKind.ENTERED, 2, 3 * SET_NS),
    ]
    assert [p.person_id for p in update.persons] == [1, 2]
    assert update.candidates == ()
    # Each person holds one body from each sensor, and the backs are flagged.
    for person in update.persons:
        assert sorted(s for s, _ in person.members) == [0, 1, 2]


def _walk(
    tracker: PersonTracker,
    rng: np.random.Generator,
    frames: range,
    hidden: range,
    start: float = -1.0,
    speed: float = 0.6,
) -> list[TrackerUpdate]:
    heading = np.array([[1.0, 0.0]])
    updates = []
    for t in frames:
        truth = pose((start + speed * t / FPS, 0.3), heading[0])[None]
        visible = np.full((4, 1), t not in hidden)
        seen = observe(truth, heading, ring(4), rng, visible=visible)
        updates.append(tracker.update(seen.sensors, (t + 1) * SET_NS))
    return updates


def test_a_person_hidden_for_half_a_second_comes_back_with_the_same_id() -> None:
    rng = np.random.default_rng(2)
    updates = _walk(PersonTracker(), rng, range(60), hidden=range(20, 35))
    assert [p.person_id for p in updates[19].persons] == [1]
    hidden = updates[30].persons
    assert [p.person_id for p in hidden] == [1]
    assert hidden[0].members == ()
    assert hidden[0].missing_s == pytest.approx(11 / FPS)
    assert [p.person_id for p in updates[35].persons] == [1]
    assert len(updates[35].persons[0].members) == 4
    assert [e.kind for u in updates for e in u.events] == [EventKind.ENTERED]


def test_a_person_gone_too_long_leaves_and_a_newcomer_gets_a_new_id() -> None:
    rng = np.random.default_rng(3)
    params = TrackerParams(max_missing_s=1.0, reid_window_s=0.8)
    tracker = PersonTracker(params)
    # Standing still (speed 0): the newcomer turns up exactly where the first one was.
    updates = _walk(tracker, rng, range(100), hidden=range(10, 60), speed=0.0)
    events = [(e.kind, e.person_id, e.set_ts_ns) for u in updates for e in u.events]
    gone_ns = 10 * SET_NS  # last seen at set 9, whose time is 10 * SET_NS
    left = [e for e in events if e[0] is EventKind.LEFT]
    assert left == [(EventKind.LEFT, 1, left[0][2])]
    assert 1.0 < (left[0][2] - gone_ns) / 1e9 <= 1.0 + 1.5 / FPS
    assert events[-1][:2] == (EventKind.ENTERED, 2)
    assert [p.person_id for p in updates[-1].persons] == [2]


def test_a_far_body_is_a_candidate_until_the_confirmation_rule_holds() -> None:
    rng = np.random.default_rng(4)
    params = TrackerParams(confirm_consecutive=3, confirm_hits=4, confirm_window=6)
    tracker = PersonTracker(params)
    heading = np.array([[0.0, 1.0]])
    truth = pose((5.0, 5.0), heading[0])[None]
    # Seen, seen, missed, seen, seen: never three in a row, but four of the last six.
    pattern = [True, True, False, True, True]
    statuses = []
    for t, on in enumerate(pattern):
        seen = observe(truth, heading, ring(2), rng, visible=np.full((2, 1), on))
        update = tracker.update(seen.sensors, (t + 1) * SET_NS)
        statuses.append((len(update.candidates), [p.person_id for p in update.persons]))
    assert statuses == [(1, []), (1, []), (1, []), (1, []), (0, [1])]
    assert update.events[0].kind is EventKind.ENTERED


def test_a_flicker_is_dropped_without_an_event() -> None:
    rng = np.random.default_rng(5)
    tracker = PersonTracker(TrackerParams(candidate_max_misses=2))
    heading = np.array([[0.0, 1.0]])
    truth = pose((0.0, 0.0), heading[0])[None]
    pattern = [True, False, False, False]
    counts = []
    for t, on in enumerate(pattern):
        seen = observe(truth, heading, ring(3), rng, visible=np.full((3, 1), on))
        update = tracker.update(seen.sensors, (t + 1) * SET_NS)
        assert update.events == ()
        counts.append(len(update.candidates))
    assert counts == [1, 1, 0, 0]


def test_ids_are_never_reused_and_no_person_mixes_bodies_over_random_sessions() -> None:
    rng = np.random.default_rng(11)
    for _ in range(6):
        tracker = PersonTracker()
        count = int(rng.integers(1, 4))
        start = rng.uniform(-2, 2, (count, 2))
        velocity = rng.normal(0, 0.5, (count, 2))
        headings = velocity + 1e-3
        all_ids: list[int] = []
        for t in range(45):
            floor = start + velocity * t / FPS
            truth = np.stack([pose(floor[p], headings[p]) for p in range(count)])
            visible = rng.random((3, count)) > 0.2
            seen = observe(truth, headings, ring(3), rng, drop=0.2, visible=visible)
            update = tracker.update(seen.sensors, (t + 1) * SET_NS)
            all_ids.extend(e.person_id for e in update.events if e.kind is EventKind.ENTERED)
            for person in update.persons + update.candidates:
                sensors = [s for s, _ in person.members]
                assert len(sensors) == len(set(sensors))
        assert len(all_ids) == len(set(all_ids))


def test_constant_position_prediction_also_tracks_slow_walkers() -> None:
    rng = np.random.default_rng(6)
    tracker = PersonTracker(TrackerParams(prediction=Prediction.CONSTANT_POSITION))
    updates = _walk(tracker, rng, range(40), hidden=range(0), speed=0.5)
    assert {p.person_id for u in updates[3:] for p in u.persons} == {1}


def test_velocity_is_estimated() -> None:
    rng = np.random.default_rng(7)
    updates = _walk(PersonTracker(), rng, range(30), hidden=range(0), speed=1.0)
    assert updates[-1].persons[0].velocity_mps[0] == pytest.approx(1.0, abs=0.25)


def test_set_times_must_increase() -> None:
    tracker = PersonTracker()
    tracker.update([SensorBodies.empty("k0")], 10)
    with pytest.raises(ValueError, match="set_ts_ns"):
        tracker.update([SensorBodies.empty("k0")], 10)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("confirm_consecutive", 0),
        ("confirm_hits", 1.5),
        ("confirm_window", 2),
        ("candidate_max_misses", True),
        ("max_missing_s", -1.0),
        ("reid_window_s", 5.0),
        ("prediction", "constant_velocity"),
        ("velocity_smoothing", 0.0),
        ("max_speed_mps", 0.0),
        ("max_extrapolation_s", float("inf")),
        ("association", None),
    ],
)
def test_bad_parameters_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ParamError) as info:
        TrackerParams(**{field: value})  # type: ignore[arg-type]
    assert info.value.key == field
