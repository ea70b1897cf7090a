"""Ideal bone lengths (kinectd.fusion.bones) and blend mode (kinectd.fusion.blend), by hand."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.fusion.blend import blend_positions
from kinectd.fusion.bones import BoneLengthEstimator
from kinectd.fusion.params import BoneLengthParams
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]
NJ = KINECT_V1.num_joints
J = KINECT_V1.index

# A synthetic skeleton whose bone (parent, j) is scale * BASE_LENGTH[j] long, so that every
# length a frame measures is known in advance.
BASE_LENGTH = {name: 0.1 + 0.02 * i for i, name in enumerate(KINECT_V1.joints)}  # by child joint
DIRECTIONS = [(0, 1, 0), (1, 0, 0), (0, 0, 1), (0, -1, 0), (-1, 0, 0), (0, 0, -1)]


def skeleton(scale: float) -> FloatArray:
    """(J, 3) with bone (parent, j) of length scale * BASE_LENGTH[j]."""
    p = np.zeros((NJ, 3))
    for j in KINECT_V1.order:
        parent = KINECT_V1.parents[j]
        if parent < 0:
            continue
        d = np.array(DIRECTIONS[j % len(DIRECTIONS)], dtype=np.float64)
        p[j] = p[parent] + scale * BASE_LENGTH[KINECT_V1.joints[j]] * d
    return p


def tracked() -> npt.NDArray[np.uint8]:
    return np.full(NJ, TrackingState.TRACKED, dtype=np.uint8)


def bone_index(est: BoneLengthEstimator, child: str) -> int:
    return est.bone_names.index(KINECT_V1.bone_name(J(child)))


def base_lengths(est: BoneLengthEstimator) -> FloatArray:
    """BASE_LENGTH in the estimator's bone order (each bone named by its child joint)."""
    by_name = {KINECT_V1.bone_name(j): BASE_LENGTH[KINECT_V1.joints[j]] for j in range(1, NJ)}
    return np.array([by_name[n] for n in est.bone_names])


def warmup_frames() -> list[tuple[FloatArray, npt.NDArray[np.uint8]]]:
    """Three frame sets of two sensors, (positions (2, J, 3), states (2, J)).

    Frame 1: scales 1.0 and 1.2, sensor 1's ElbowLeft INFERRED.
    Frame 2: scales 1.1 and 0.9.
    Frame 3: scales 1.05 and 3.0 (an outlier), sensor 1's HandRight NaN though TRACKED.
    """
    out = []
    s1 = tracked()
    s1[J("ElbowLeft")] = TrackingState.INFERRED
    out.append((np.stack([skeleton(1.0), skeleton(1.2)]), np.stack([tracked(), s1])))
    out.append((np.stack([skeleton(1.1), skeleton(0.9)]), np.stack([tracked(), tracked()])))
    p3 = np.stack([skeleton(1.05), skeleton(3.0)])
    p3[1, J("HandRight")] = np.nan
    out.append((p3, np.stack([tracked(), tracked()])))
    return out


def test_estimator_median_over_warmup_with_tracked_both_ends_only() -> None:
    est = BoneLengthEstimator(BoneLengthParams(warmup_frames=3, min_samples=2))
    frames = warmup_frames()
    est.observe(*frames[0])
    assert est.warming_up
    lengths = est.ideal_lengths_m()
    base = base_lengths(est)
    # After frame 1: samples {1.0, 1.2} -> median 1.1; ElbowLeft's two bones have only the
    # 1.0 sample (sensor 1's ElbowLeft is inferred) < min_samples -> unknown.
    elbow_bones = [bone_index(est, "ElbowLeft"), bone_index(est, "WristLeft")]
    others = [b for b in range(len(base)) if b not in elbow_bones]
    np.testing.assert_allclose(lengths[others], 1.1 * base[others], rtol=1e-12)
    assert np.isnan(lengths[elbow_bones]).all()

    est.observe(*frames[1])
    est.observe(*frames[2])
    assert not est.warming_up
    lengths = est.ideal_lengths_m()
    # Usual bone: {1.0, 1.2, 1.1, 0.9, 1.05, 3.0} -> (1.05 + 1.1) / 2 = 1.075.
    # ElbowLeft bones (no 1.2): {0.9, 1.0, 1.05, 1.1, 3.0} -> 1.05.
    # HandRight bone (no 3.0: NaN end): {0.9, 1.0, 1.05, 1.1, 1.2} -> 1.05.
    expected = 1.075 * base
    expected[elbow_bones] = 1.05 * base[elbow_bones]
    expected[bone_index(est, "HandRight")] = 1.05 * base[bone_index(est, "HandRight")]
    np.testing.assert_allclose(lengths, expected, rtol=1e-12)


def test_estimator_is_frozen_after_warmup() -> None:
    est = BoneLengthEstimator(BoneLengthParams(warmup_frames=3, min_samples=2))
    for f in warmup_frames():
        est.observe(*f)
    frozen = est.ideal_lengths_m()
    est.observe(np.stack([skeleton(5.0), skeleton(5.0)]), np.stack([tracked(), tracked()]))
    np.testing.assert_array_equal(est.ideal_lengths_m(), frozen)
    # The returned array is a copy: writing into it changes nothing.
    frozen[:] = 0.0
    assert np.all(est.ideal_lengths_m() > 0.0)


def test_estimator_ignores_inferred_and_not_tracked_ends() -> None:
    est = BoneLengthEstimator(BoneLengthParams(warmup_frames=10, min_samples=1))
    states = tracked()
    states[J("KneeLeft")] = TrackingState.NOT_TRACKED
    states[J("Head")] = TrackingState.INFERRED
    est.observe(skeleton(2.0)[None], states[None])
    lengths = est.ideal_lengths_m()
    for child in ("KneeLeft", "AnkleLeft", "Head"):  # bones touching the two joints
        assert np.isnan(lengths[bone_index(est, child)]), child
    b = bone_index(est, "FootLeft")
    assert lengths[b] == pytest.approx(2.0 * BASE_LENGTH["FootLeft"])


def test_estimator_reset_starts_again() -> None:
    est = BoneLengthEstimator(BoneLengthParams(warmup_frames=3, min_samples=2))
    for f in warmup_frames():
        est.observe(*f)
    assert not est.warming_up
    est.reset()
    assert est.warming_up
    assert np.isnan(est.ideal_lengths_m()).all()
    est.observe(np.stack([skeleton(0.5), skeleton(0.7)]), np.stack([tracked(), tracked()]))
    np.testing.assert_allclose(est.ideal_lengths_m(), 0.6 * base_lengths(est), rtol=1e-12)


def test_profile_overrides_the_estimate_and_survives_reset() -> None:
    est = BoneLengthEstimator(
        BoneLengthParams(warmup_frames=3, min_samples=1),
        profile_m={"Left forearm": 0.26, "Spine": 0.31},
    )
    assert not est.warming_up
    est.observe(np.stack([skeleton(1.0)]), np.stack([tracked()]))
    lengths = est.ideal_lengths_m()
    assert lengths[est.bone_names.index("Left forearm")] == 0.26
    assert lengths[est.bone_names.index("Spine")] == 0.31
    assert est.as_profile() == {"Left forearm": 0.26, "Spine": 0.31}
    est.reset()
    assert est.as_profile() == {"Left forearm": 0.26, "Spine": 0.31}


def test_profile_unknown_bone_names_raise_naming_them() -> None:
    with pytest.raises(ValueError, match="Left forarm") as info:
        BoneLengthEstimator(profile_m={"Left forarm": 0.26, "Tail": 0.5, "Spine": 0.3})
    assert "Tail" in str(info.value)
    assert "Spine'" not in str(info.value).split("expected")[0]  # only the unknown ones


@pytest.mark.parametrize("value", [0.0, -0.2, 2.5, math.nan])
def test_profile_implausible_length_raises(value: float) -> None:
    with pytest.raises(ValueError, match="Spine"):
        BoneLengthEstimator(profile_m={"Spine": value})


def test_bone_names_are_the_papers() -> None:
    est = BoneLengthEstimator()
    assert len(est.bone_names) == NJ - 1
    assert est.bone_names[0] == "Pelvis"  # HipCenter -> Spine
    assert "Right lower leg" in est.bone_names


# -- blend ----------------------------------------------------------------------------------


def test_equal_marginals_inliers_give_the_midpoint() -> None:
    pos = np.array([[[0.0, 1.0, 0.0]], [[0.06, 1.0, 0.02]]])  # (C=2, J=1, 3)
    out, w = blend_positions(pos, np.array([0]), np.array([[1.5, 1.5]]), 0.05, 0.1)
    np.testing.assert_allclose(w, [[0.5, 0.5]])
    np.testing.assert_allclose(out, [[0.03, 1.0, 0.01]])


def test_outlier_beyond_the_radius_gets_no_weight() -> None:
    # Candidate 1 is 0.2 m from the chosen one; candidate 2 is 0.08 m away and a bit worse.
    pos = np.array([[[0.0, 0.0, 0.0]], [[0.2, 0.0, 0.0]], [[0.0, 0.08, 0.0]]])
    marg = np.array([[1.0, 1.0, 1.05]])
    out, w = blend_positions(pos, np.array([0]), marg, 0.05, 0.1)
    # Inliers 0 and 2 with weights 1 : exp(-0.05 / 0.05) = 1 : e^-1.
    e = math.exp(-1.0)
    np.testing.assert_allclose(w, [[1.0 / (1.0 + e), 0.0, e / (1.0 + e)]], rtol=1e-12)
    np.testing.assert_allclose(out, [[0.0, 0.08 * e / (1.0 + e), 0.0]], rtol=1e-12)


def test_weights_sum_to_one_and_temperature_spreads_them() -> None:
    pos = np.zeros((3, 2, 3))
    pos[1, :, 0] = 0.01
    pos[2, :, 0] = 0.02
    marg = np.array([[2.0, 2.05, 2.1], [0.3, 0.2, 0.25]])  # joint 1 chose candidate 1
    choice = np.array([0, 1])
    _, w_cold = blend_positions(pos, choice, marg, 0.05, 0.1)
    _, w_hot = blend_positions(pos, choice, marg, 0.5, 0.1)
    np.testing.assert_allclose(w_cold.sum(axis=1), 1.0)
    np.testing.assert_allclose(w_hot.sum(axis=1), 1.0)
    # Softmin by hand: exp(-(M - M_choice) / T).
    cold0 = np.exp(-np.array([0.0, 0.05, 0.1]) / 0.05)
    hot0 = np.exp(-np.array([0.0, 0.05, 0.1]) / 0.5)
    cold1 = np.exp(-np.array([0.1, 0.0, 0.05]) / 0.05)
    np.testing.assert_allclose(w_cold[0], cold0 / cold0.sum(), rtol=1e-12)
    np.testing.assert_allclose(w_hot[0], hot0 / hot0.sum(), rtol=1e-12)
    np.testing.assert_allclose(w_cold[1], cold1 / cold1.sum(), rtol=1e-12)
    # Hotter: the chosen candidate keeps less, the worst gains.
    assert w_hot[0, 0] < w_cold[0, 0]
    assert w_hot[0, 2] > w_cold[0, 2]


def test_unknown_candidates_get_no_weight_and_discarded_count_at_the_worst_cost() -> None:
    pos = np.array(
        [[[0.0, 0.0, 0.0]], [[0.01, 0.0, 0.0]], [[np.nan, np.nan, np.nan]], [[0.02, 0, 0]]]
    )
    marg = np.array([[1.0, np.inf, 1.0, 1.1]])
    out, w = blend_positions(pos, np.array([0]), marg, 0.05, 0.1)
    # The discarded candidate 1 takes the joint's worst finite cost (1.1), like candidate 3.
    e = np.exp(-0.1 / 0.05)
    np.testing.assert_allclose(w, [[1 / (1 + 2 * e), e / (1 + 2 * e), 0.0, e / (1 + 2 * e)]])
    assert np.isfinite(out).all()


def test_prior_scales_the_weights_and_cannot_zero_the_anchor() -> None:
    pos = np.array([[[0.0, 0.0, 0.0]], [[0.02, 0.0, 0.0]]])
    marg = np.array([[1.0, 1.0]])
    _, w = blend_positions(pos, np.array([0]), marg, 1.0, 0.1, prior=np.array([[1.0, 0.25]]))
    np.testing.assert_allclose(w, [[0.8, 0.2]])
    _, w = blend_positions(pos, np.array([0]), marg, 1.0, 0.1, prior=np.array([[0.0, 0.0]]))
    np.testing.assert_allclose(w, [[1.0, 0.0]])


def test_every_marginal_infinite_ranks_the_inliers_equally() -> None:
    pos = np.array([[[0.0, 0.0, 0.0]], [[0.01, 0.0, 0.0]], [[0.5, 0.0, 0.0]]])
    out, w = blend_positions(pos, np.array([1]), np.array([[np.inf, np.inf, np.inf]]), 0.05, 0.1)
    np.testing.assert_allclose(w, [[0.5, 0.5, 0.0]])  # the third is 0.49 m away: an outlier
    np.testing.assert_allclose(out, [[0.005, 0.0, 0.0]])
