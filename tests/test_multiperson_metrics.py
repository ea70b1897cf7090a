"""Multi-person metrics (kinectd.evaluation.multiperson) against hand-counted scenes.

Every skeleton is one rigid Kinect v1 template translated along x, so the torso-centroid
distance between two skeletons is exactly the distance between their offsets and every
expected count below can be read off the scene's description.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.evaluation.metrics import bone_length_std_m, mpjpe_m
from kinectd.evaluation.multiperson import (
    UNMATCHED,
    assign_tracks,
    assigned_track_array,
    clear_mot,
    evaluate_multiperson,
    pair_distances_m,
)
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]
NJ = KINECT_V1.num_joints
T = 20

# Distinct joints (no two coincide), roughly person-sized; only translations of it are used.
_rng = np.random.default_rng(7)
TEMPLATE: FloatArray = _rng.uniform(-0.3, 0.3, size=(NJ, 3)) + np.array([0.0, 1.0, 0.0])


def walk(x0: float, frames: int = T, drift_m: float = 0.01) -> FloatArray:
    """(frames, J, 3): the template at x = x0 + drift_m * t, walking slowly along z too."""
    t = np.arange(frames, dtype=np.float64)
    offset = np.stack([x0 + drift_m * t, np.zeros(frames), 0.02 * t], axis=1)
    out: FloatArray = TEMPLATE[None] + offset[:, None, :]
    return out


def absent(frames: int = T) -> FloatArray:
    return np.full((frames, NJ, 3), np.nan)


def two_actors() -> FloatArray:
    """(2, T, J, 3): two actors 2 m apart (far beyond the 0.5 m gate)."""
    return np.stack([walk(0.0), walk(2.0)])


def test_perfect_tracking() -> None:
    truth = two_actors()
    m = clear_mot(truth, {"a": truth[0], "b": truth[1]})
    assert (m.mota, m.motp_m) == (1.0, 0.0)
    assert (m.misses, m.false_positives, m.id_switches, m.fragmentations) == (0, 0, 0, 0)
    assert (m.num_objects, m.num_predictions, m.matches, m.frames) == (2 * T, 2 * T, 2 * T, T)
    assert m.track_ids == ("a", "b")
    assert (m.matched_track[0] == 0).all()
    assert (m.matched_track[1] == 1).all()


def test_track_swap_halfway_is_one_switch_per_actor() -> None:
    truth = two_actors()
    half = T // 2
    a = np.concatenate([truth[0, :half], truth[1, half:]])
    b = np.concatenate([truth[1, :half], truth[0, half:]])
    m = clear_mot(truth, {"a": a, "b": b})
    assert m.id_switches == 2
    assert m.id_switches_per_actor == (1, 1)
    assert (m.misses, m.false_positives, m.fragmentations) == (0, 0, 0)
    # 40 truth objects, 2 errors.
    assert m.mota == pytest.approx(1.0 - 2.0 / 40.0)
    assert m.motp_m == pytest.approx(0.0, abs=1e-12)


def test_previous_match_is_kept_while_within_gate() -> None:
    # Actors 0.4 m apart. From frame 5, track a sits 0.3 m from its actor (0.1 m from the
    # other one) and b likewise: Hungarian alone would swap them (total 0.2 m against 0.6 m),
    # the CLEAR-MOT rule keeps last frame's matches because they are still within 0.5 m.
    truth = np.stack([walk(0.0, drift_m=0.0), walk(0.4, drift_m=0.0)])
    a = truth[0].copy()
    a[5:, :, 0] += 0.3
    b = truth[1].copy()
    b[5:, :, 0] -= 0.3
    m = clear_mot(truth, {"a": a, "b": b})
    assert m.id_switches == 0
    assert (m.matched_track[0] == 0).all()
    assert (m.matched_track[1] == 1).all()
    # 10 pairs at 0 m (frames 0-4), 30 pairs at 0.3 m (frames 5-19).
    assert m.motp_m == pytest.approx((10 * 0.0 + 30 * 0.3) / 40)
    assert m.mota == 1.0


def test_missed_stretch_counts_misses_and_one_fragmentation() -> None:
    truth = walk(0.0)[None]
    track = walk(0.0)
    track[5:10] = np.nan
    m = clear_mot(truth, {7: track})
    assert (m.misses, m.false_positives, m.id_switches) == (5, 0, 0)
    assert m.fragmentations == 1
    assert m.misses_per_actor == (5,)
    assert m.mota == pytest.approx(1.0 - 5.0 / 20.0)
    assert (m.matched_track[0, 5:10] == UNMATCHED).all()


def test_phantom_track_is_false_positives() -> None:
    truth = walk(0.0)[None]
    phantom = absent()
    phantom[:10] = walk(5.0)[:10]
    m = clear_mot(truth, {"real": walk(0.0), "ghost": phantom})
    assert (m.misses, m.false_positives, m.id_switches) == (0, 10, 0)
    assert m.num_predictions == 30
    assert m.mota == pytest.approx(1.0 - 10.0 / 20.0)


def test_absent_truth_frames_are_not_misses() -> None:
    # Actor 0 enters at frame 5 and leaves after frame 14; actor 1 leaves for frames 8-11
    # and comes back. Tracks exist exactly when their actor does.
    truth = two_actors()
    truth[0, :5] = np.nan
    truth[0, 15:] = np.nan
    truth[1, 8:12] = np.nan
    m = clear_mot(truth, {"a": truth[0], "b": truth[1]})
    assert m.num_objects == 10 + 16
    assert (m.misses, m.false_positives, m.id_switches, m.fragmentations) == (0, 0, 0, 0)
    assert m.mota == 1.0


def test_late_first_match_is_a_miss_but_no_fragmentation() -> None:
    truth = absent()[None]
    truth[0, 5:15] = walk(0.0)[5:15]
    track = absent()
    track[7:15] = truth[0, 7:15]
    m = clear_mot(truth, {"a": track})
    assert (m.misses, m.fragmentations) == (2, 0)
    assert m.mota == pytest.approx(1.0 - 2.0 / 10.0)


def test_gate_turns_a_far_prediction_into_a_miss_and_a_false_positive() -> None:
    truth = walk(0.0)[None]
    far = walk(1.0)
    m = clear_mot(truth, {"a": far})
    assert (m.matches, m.misses, m.false_positives) == (0, T, T)
    assert m.mota == pytest.approx(1.0 - 2.0 * T / T)
    assert math.isnan(m.motp_m)
    # The gate is a parameter: at 1.5 m the same prediction is matched, 1 m off.
    wide = clear_mot(truth, {"a": far}, gate_m=1.5)
    assert (wide.matches, wide.misses, wide.false_positives) == (T, 0, 0)
    assert wide.motp_m == pytest.approx(1.0)


def test_mpjpe_gate_is_stricter_than_torso_centroid() -> None:
    # Torso exact, the 8 hand/foot/wrist/ankle joints 1.5 m off: torso-centroid distance 0,
    # frame MPJPE 8 * 1.5 / 20 = 0.6 m > 0.5 m.
    truth = walk(0.0)[None]
    track = walk(0.0)
    ends = [
        KINECT_V1.index(f"{n}{side}")
        for n in ("Wrist", "Hand", "Ankle", "Foot")
        for side in ("Left", "Right")
    ]
    track[:, ends, 0] += 1.5
    _, dist = pair_distances_m(truth, {"a": track}, distance="mpjpe")
    assert dist[0, 0] == pytest.approx(np.full(T, 8 * 1.5 / NJ))
    assert clear_mot(truth, {"a": track}).matches == T
    strict = clear_mot(truth, {"a": track}, distance="mpjpe")
    assert (strict.matches, strict.misses, strict.false_positives) == (0, T, T)


def test_torso_centroid_uses_joints_finite_in_both() -> None:
    # The track lacks its left hip: the truth's centroid must drop it too, or the distance
    # would be the hip's pull on the centroid instead of 0.
    truth = walk(0.0)[None]
    track = walk(0.0)
    track[:, KINECT_V1.index("HipLeft")] = np.nan
    _, dist = pair_distances_m(truth, {"a": track})
    assert dist[0, 0] == pytest.approx(np.zeros(T), abs=1e-12)


def test_best_assignment_gives_each_actor_its_own_track() -> None:
    truth = two_actors()
    on_1 = truth[1] + np.array([0.05, 0.0, 0.0])  # every joint 5 cm off: MPJPE 0.05 m
    on_0 = truth[0] + _rng.normal(0.0, 0.02, size=truth[0].shape)
    ghost = absent()
    ghost[:4] = walk(6.0)[:4]
    tracks = {"x": on_1, "y": on_0, "z": ghost}
    result = evaluate_multiperson(
        truth, tracks, extra_metrics={"bone_length_std_m": lambda p, t: bone_length_std_m(p)}
    )
    assert result.assignment == ("y", "x")
    p0, p1 = result.people
    assert (p0.actor, p0.track_id, p1.actor, p1.track_id) == (0, "y", 1, "x")
    assert (p0.frames_covered, p0.covered_fraction) == (T, 1.0)
    assert p0.mpjpe_m == mpjpe_m(on_0, truth[0])
    assert p1.mpjpe_m == pytest.approx(0.05)
    np.testing.assert_array_equal(p0.extra["bone_length_std_m"], bone_length_std_m(on_0))
    assert result.clear_mot.false_positives == 4
    assert result.id_switches == 0
    assert result.mota == pytest.approx(1.0 - 4.0 / 40.0)
    stacked = assigned_track_array(truth, tracks, result.assignment)
    np.testing.assert_array_equal(stacked[0], on_0)
    np.testing.assert_array_equal(stacked[1], on_1)


def test_assignment_after_a_swap_scores_the_identity_loss() -> None:
    # Swap at frame 12 of 20: a covers actor 0 for 12 frames, b for 8, so actor 0 gets a;
    # a is 2 m off actor 0 for the last 8 frames: MPJPE (12 * 0 + 8 * 2) / 20 = 0.8 m.
    truth = two_actors()
    a = np.concatenate([truth[0, :12], truth[1, 12:]])
    b = np.concatenate([truth[1, :12], truth[0, 12:]])
    result = evaluate_multiperson(truth, {"a": a, "b": b})
    assert result.assignment == ("a", "b")
    assert result.people[0].covered_fraction == pytest.approx(0.6)
    assert result.people[0].mpjpe_m == pytest.approx(0.8)
    assert result.id_switches == 2


def test_assignment_maximises_total_coverage_not_each_actor_greedily() -> None:
    # a covers actor 0 for 10 frames and actor 1 for 8; b covers actor 0 for 9 and never
    # actor 1. Greedy (actor 0 -> a) covers 10 frames, the one-to-one optimum 9 + 8 = 17.
    truth = np.stack([walk(0.0), walk(3.0)])
    a = absent()
    a[:10] = truth[0, :10]
    a[10:18] = truth[1, 10:18]
    b = absent()
    b[10:19] = truth[0, 10:19]
    assert assign_tracks(truth, {"a": a, "b": b}) == ("b", "a")


def test_equal_coverage_goes_to_the_closer_track() -> None:
    # Both tracks cover the actor in every frame; the 0.2 m one comes first in the mapping,
    # so only the mean-distance tie-break can pick the exact one.
    truth = walk(0.0)[None]
    off = walk(0.2)
    result = evaluate_multiperson(truth, {"off": off, "exact": walk(0.0)})
    assert result.assignment == ("exact",)
    assert result.people[0].mpjpe_m == pytest.approx(0.0, abs=1e-12)


def test_actor_without_any_track_gets_none() -> None:
    truth = two_actors()
    result = evaluate_multiperson(
        truth, {"a": truth[0]}, extra_metrics={"n": lambda p, t: int(np.isfinite(p).sum())}
    )
    assert result.assignment == ("a", None)
    nobody = result.people[1]
    assert (nobody.track_id, nobody.frames_covered, nobody.covered_fraction) == (None, 0, 0.0)
    assert math.isnan(nobody.mpjpe_m)
    assert nobody.extra == {"n": None}
    assert np.isnan(assigned_track_array(truth, {"a": truth[0]}, result.assignment)[1]).all()


def test_no_truth_objects_gives_nan_mota() -> None:
    m = clear_mot(absent()[None], {"a": walk(0.0)})
    assert m.num_objects == 0
    assert m.false_positives == T
    assert math.isnan(m.mota)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"truth": np.zeros((T, NJ, 3))}, r"truth: expected shape \(P, T, J, 3\)"),
        ({"truth": np.zeros((1, T, NJ, 2))}, r"truth: expected shape \(P, T, J, 3\)"),
        ({"truth": np.zeros((1, T, 5, 3))}, r"truth: expected shape \(P, T, 20, 3\)"),
        ({"tracks": {"a": np.zeros((T - 1, NJ, 3))}}, r"tracks\['a'\]: expected shape \(20, 20"),
        ({"tracks": {"a": np.zeros((T, NJ))}}, r"tracks\['a'\]: expected shape"),
        ({"tracks": [np.zeros((T, NJ, 3))]}, r"tracks: expected a mapping"),
        ({"gate_m": -0.5}, r"gate_m: expected a finite number > 0"),
        ({"gate_m": math.nan}, r"gate_m"),
        ({"distance": "iou"}, r"distance: expected 'torso_centroid' or 'mpjpe'"),
        ({"torso_joints": ("Pelvis",)}, r"torso_joints: expected joint names"),
        ({"extra_metrics": {"x": 3}}, r"extra_metrics: expected a mapping"),
    ],
)
def test_bad_arguments_raise_naming_the_argument(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"truth": walk(0.0)[None], "tracks": {"a": walk(0.0)}}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        evaluate_multiperson(**args)  # type: ignore[arg-type]


def test_assigned_track_array_checks_the_assignment() -> None:
    truth = two_actors()
    with pytest.raises(ValueError, match=r"assignment: expected 2 entries"):
        assigned_track_array(truth, {"a": truth[0]}, ("a",))
    with pytest.raises(ValueError, match=r"assignment: track id 'q'"):
        assigned_track_array(truth, {"a": truth[0]}, ("a", "q"))
