"""The stateful simulated Kinect tracker (kinectd.sim.kinect.SimulatedTracker).

Statistical tests use fixed seeds and enough samples that their tolerances hold with a wide
margin (each says how many samples and what spread to expect).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import invert_rigid, transform_points
from kinectd.sim import (
    KinectNoise,
    ProceduralMotion,
    body_capsules,
    kinect_skeleton,
    mirror_permutation,
    procedural_motion,
    render_depth_labels,
    ring_rig,
    simulate_frame,
    simulate_sequence,
)
from kinectd.sim.kinect import LIMBS, SimulatedTracker, knee_flexion_rad
from kinectd.skeleton import KINECT_V1, TrackingState
from scenes import standing_skeleton

FloatArray = npt.NDArray[np.float64]
J = {name: i for i, name in enumerate(KINECT_V1.joints)}
FPS = 30.0
RIG = ring_rig()
# Every random part off and no failures: each test switches on what it measures.
QUIET = dataclasses.replace(KinectNoise().without_jitter(), burst_rate_per_s=0.0)
# The same independent jitter on every joint (knees straight or not), nothing else.
JITTER = dataclasses.replace(
    QUIET,
    sigma_torso_m=0.01,
    sigma_girdle_m=0.01,
    sigma_limb_m=0.01,
    sigma_knee_m=0.01,
    sigma_knee_flexed_m=0.01,
    sigma_extremity_m=0.01,
)


def _guard_pose() -> FloatArray:
    """PUNCHES at t = 0: boxing guard facing sensor k0 of ring_rig (back to k2)."""
    pose: FloatArray = procedural_motion(ProceduralMotion.PUNCHES, 0.1)[0]
    return pose


def _images(
    pose: FloatArray, cal: SensorCalibration
) -> tuple[npt.NDArray[np.uint16], npt.NDArray[np.int16]]:
    return render_depth_labels(body_capsules(pose), cal)


def _to_sensor(cal: SensorCalibration, points: FloatArray) -> FloatArray:
    return transform_points(invert_rigid(cal.world_from_sensor), points)


def _static_errors(
    params: KinectNoise, frames: int, seed: int, pose: FloatArray | None = None, step: int = 1
) -> FloatArray:
    """(T, J, 3) report minus truth of one tracker watching a still pose from k0, observed
    every ``step``-th frame of a 30 fps clock."""
    pose = _guard_pose() if pose is None else pose
    cal = RIG[0]
    depth, labels = _images(pose, cal)
    tracker = SimulatedTracker(params, np.random.default_rng(seed))
    truth = _to_sensor(cal, pose)
    return np.stack(
        [
            tracker.observe(pose, cal, depth, labels, i * step / FPS)[0] - truth
            for i in range(frames)
        ]
    )


def _lag1(series: FloatArray) -> float:
    """Lag-1 autocorrelation pooled over every column of a (T, ...) series."""
    x = series.reshape(series.shape[0], -1)
    x = x - x.mean(axis=0)
    return float(np.sum(x[1:] * x[:-1]) / np.sum(x * x))


# --- bias ---------------------------------------------------------------------------------


def test_bias_is_constant_per_tracker_and_differs_between_trackers() -> None:
    params = dataclasses.replace(QUIET, sigma_bias_m=0.004)
    a = _static_errors(params, 30, seed=1)
    b = _static_errors(params, 30, seed=2)
    np.testing.assert_allclose(a, np.broadcast_to(a[0], a.shape), atol=1e-12)
    np.testing.assert_allclose(b, np.broadcast_to(b[0], b.shape), atol=1e-12)
    assert np.abs(a[0]).max() > 0.001
    assert np.abs(a[0] - b[0]).max() > 0.001
    # Its size is the knob: 300 trackers x 60 numbers, std within ~1 % of 4 mm.
    pose = _guard_pose()
    depth, labels = _images(pose, RIG[0])
    truth = _to_sensor(RIG[0], pose)
    rng = np.random.default_rng(3)
    biases = np.stack(
        [
            SimulatedTracker(params, rng).observe(pose, RIG[0], depth, labels, 0.0)[0] - truth
            for _ in range(300)
        ]
    )
    assert biases.std() == pytest.approx(0.004, rel=0.05)


# --- temporal correlation -----------------------------------------------------------------


@pytest.mark.parametrize("tau_s", [0.0, 0.1, 0.33])
def test_jitter_is_ar1_with_the_configured_correlation_time(tau_s: float) -> None:
    params = dataclasses.replace(JITTER, correlation_time_s=tau_s)
    errors = _static_errors(params, 3000, seed=3)  # 60 series of 3000 frames
    expected = math.exp(-1.0 / FPS / tau_s) if tau_s > 0.0 else 0.0
    # The pooled estimate's standard error is ~0.003 (less for small rho).
    assert _lag1(errors) == pytest.approx(expected, abs=0.03)
    assert errors.std() == pytest.approx(0.01, rel=0.1)


def test_the_correlation_follows_true_time_across_dropped_frames() -> None:
    # Observed at 15 fps (every other 30 fps frame): one step is 2/30 s.
    params = dataclasses.replace(JITTER, correlation_time_s=0.2)
    errors = _static_errors(params, 3000, seed=4, step=2)
    assert _lag1(errors) == pytest.approx(math.exp(-2.0 / FPS / 0.2), abs=0.03)


def test_time_must_not_run_backwards() -> None:
    pose = _guard_pose()
    depth, labels = _images(pose, RIG[0])
    tracker = SimulatedTracker(KinectNoise(), np.random.default_rng(0))
    tracker.observe(pose, RIG[0], depth, labels, 1.0)
    same = tracker.observe(pose, RIG[0], depth, labels, 1.0)  # the same instant is fine
    assert np.isfinite(same[0]).all()
    with pytest.raises(ValueError, match="time_s"):
        tracker.observe(pose, RIG[0], depth, labels, 0.9)
    with pytest.raises(ValueError, match="time_s"):
        tracker.observe(pose, RIG[0], depth, labels, float("nan"))


# --- correlated (shared) noise ------------------------------------------------------------


def _pelvis_length_std(errors: FloatArray, pose: FloatArray) -> float:
    truth = _to_sensor(RIG[0], pose)
    spine, hip = J["Spine"], J["HipCenter"]
    lengths = np.linalg.norm(truth[spine] + errors[:, spine] - truth[hip] - errors[:, hip], axis=1)
    return float(lengths.std())


def test_correlated_torso_noise_steadies_the_pelvis_bone() -> None:
    pose = _guard_pose()
    correlated = dataclasses.replace(
        QUIET, sigma_torso_m=0.003, sigma_shared_m=0.008, sigma_pelvis_m=0.014
    )
    # The same per-joint size, but all of it independent per joint.
    total = math.sqrt(0.003**2 + 0.008**2 + 0.014**2)
    independent = dataclasses.replace(QUIET, sigma_torso_m=total)
    a = _static_errors(dataclasses.replace(correlated, correlation_time_s=0.0), 2000, seed=5)
    b = _static_errors(dataclasses.replace(independent, correlation_time_s=0.0), 2000, seed=5)
    for errors in (a, b):  # each joint's own error is the same size in both ...
        assert errors[:, J["Spine"]].std() == pytest.approx(total, rel=0.1)
    # ... but only the independent model changes the pelvis bone's length much:
    # sqrt(2) 3 mm = 4.2 mm vs sqrt(2) 16.4 mm = 23 mm along the bone.
    std_a, std_b = _pelvis_length_std(a, pose), _pelvis_length_std(b, pose)
    assert std_a == pytest.approx(math.sqrt(2.0) * 0.003, rel=0.15)
    assert std_a < 0.3 * std_b


# --- knees --------------------------------------------------------------------------------


def test_knee_sigma_is_larger_when_the_knee_is_flexed() -> None:
    params = KinectNoise()
    assert params.knee_sigma_m(0.0) == pytest.approx(params.sigma_knee_m)
    assert params.knee_sigma_m(math.pi / 2.0) == pytest.approx(params.sigma_knee_flexed_m)
    assert params.sigma_knee_flexed_m > params.sigma_knee_m
    # Measured: white jitter on the knees only, a straight and a bent-knee stance.
    knees_only = dataclasses.replace(
        QUIET, sigma_knee_m=0.02, sigma_knee_flexed_m=0.08, correlation_time_s=0.0
    )
    straight = standing_skeleton(0.0, knee_bend_m=0.0)
    bent = standing_skeleton(0.0, knee_bend_m=0.2)
    flexion = knee_flexion_rad(bent)
    assert knee_flexion_rad(straight).max() < 0.05  # ~ 1.4 deg: hip and ankle 1 cm apart
    assert flexion.min() > 0.5  # ~ 55 deg
    knee = J["KneeLeft"]
    stds = [
        _static_errors(knees_only, 1000, seed=6, pose=pose)[:, knee].std()
        for pose in (straight, bent)
    ]
    assert stds[0] == pytest.approx(float(knees_only.knee_sigma_m(0.0244)), rel=0.1)
    assert stds[1] == pytest.approx(float(knees_only.knee_sigma_m(flexion[0])), rel=0.1)
    assert stds[1] > 2.0 * stds[0]


# --- fast-motion failures -----------------------------------------------------------------

BURSTY = dataclasses.replace(
    KinectNoise(), burst_rate_per_s=8.0, burst_duration_s=(0.1, 0.2), skeleton_loss_prob=0.0
)


Watched = tuple[FloatArray, FloatArray, npt.NDArray[np.uint8], npt.NDArray[np.bool_], int, int]
Footage = tuple[FloatArray, list[tuple[npt.NDArray[np.uint16], npt.NDArray[np.int16]]]]


def _footage(motion: ProceduralMotion, seconds: float, sensor: int) -> Footage:
    """Truth (T, J, 3) world at 30 fps and one sensor's noise-free images per frame."""
    truth = procedural_motion(motion, seconds, FPS)
    return truth, [_images(pose, RIG[sensor]) for pose in truth]


def _watch(footage: Footage, params: KinectNoise, seed: int, sensor: int = 0) -> Watched:
    """Truth (T, J, 3) world, reports (T, J, 3), states (T, J), valid (T,) of one sensor's
    tracker watching the footage; bursts and losses started."""
    cal = RIG[sensor]
    tracker = SimulatedTracker(params, np.random.default_rng(seed))
    truth, images = footage
    reports, states, valid = [], [], []
    for i, (pose, (depth, labels)) in enumerate(zip(truth, images, strict=True)):
        r, s, v = tracker.observe(pose, cal, depth, labels, i / FPS)
        reports.append(r)
        states.append(s)
        valid.append(v)
    return (
        truth,
        np.stack(reports),
        np.stack(states),
        np.array(valid),
        tracker.bursts_started,
        tracker.losses_started,
    )


def _runs(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """(start, stop) of every run of True."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


@pytest.fixture(scope="module")
def punches() -> Footage:
    return _footage(ProceduralMotion.PUNCHES, 8.0, 0)


@pytest.fixture(scope="module")
def punches_bursty(punches: Footage) -> Watched:
    return _watch(punches, BURSTY, seed=7)


@pytest.fixture(scope="module")
def punches_calm(punches: Footage) -> Watched:
    # The same random stream (a fixed number of draws per frame): only the bursts differ.
    return _watch(punches, dataclasses.replace(BURSTY, burst_rate_per_s=0.0), seed=7)


def test_fast_motion_produces_bounded_limb_failure_bursts(
    punches_bursty: Watched, punches_calm: Watched
) -> None:
    truth, reports, states, valid, bursts, losses = punches_bursty
    _, calm_reports, calm_states, calm_valid, calm_bursts, _ = punches_calm
    assert calm_bursts == 0
    assert bursts >= 5
    assert losses == 0
    assert valid.all()
    assert calm_valid.all()
    speed = np.zeros(truth.shape[:2])
    speed[1:] = np.linalg.norm(np.diff(truth, axis=0), axis=-1) * FPS
    longest = math.ceil(BURSTY.burst_duration_s[1] * FPS)
    starts = 0
    for limb in LIMBS:
        joints = [J[name] for name in limb]
        # Frames that only the bursts turned INFERRED (the calm tracker tracks them).
        failed = (states[:, joints[-1]] == TrackingState.INFERRED) & (
            calm_states[:, joints[-1]] == TrackingState.TRACKED
        )
        for start, stop in _runs(failed):
            starts += 1
            assert stop - start <= longest
            # Each burst starts on fast motion of the limb ...
            assert speed[start, joints].max() > BURSTY.fast_speed_m_s
            # ... its joints all fail together, and lag: farther from the truth than calm.
            assert np.all(states[start:stop][:, joints] != TrackingState.TRACKED)
            lag = np.linalg.norm(reports[start:stop, joints] - calm_reports[start:stop, joints])
            assert lag > 0.01
        # Legs hardly move in the punches: never fast, never failing.
        if limb[0].startswith("Knee"):
            assert not failed.any()
    assert starts == bursts


def test_fast_motion_can_lose_the_whole_skeleton_briefly(punches: Footage) -> None:
    losing = dataclasses.replace(BURSTY, skeleton_loss_prob=1.0)
    _, _, states, valid, bursts, losses = _watch(punches, losing, seed=7)
    assert bursts == 0
    assert losses >= 3
    runs = _runs(~valid)
    assert len(runs) == losses
    assert all(stop - start <= math.ceil(0.2 * FPS) for start, stop in runs)
    assert np.all(states[~valid] == TrackingState.NOT_TRACKED)
    assert np.all((states[valid] != TrackingState.NOT_TRACKED).sum(axis=1) >= 10)


def test_a_static_pose_never_fails() -> None:
    # The bursty knobs (8 failures per fast second, half of them losses), a still boxer.
    pose = _guard_pose()
    depth, labels = _images(pose, RIG[0])
    tracker = SimulatedTracker(
        dataclasses.replace(BURSTY, skeleton_loss_prob=0.5), np.random.default_rng(8)
    )
    outs = [tracker.observe(pose, RIG[0], depth, labels, i / FPS) for i in range(300)]
    assert tracker.bursts_started == 0
    assert tracker.losses_started == 0
    assert all(valid for _, _, valid in outs)
    assert all(np.all(s == TrackingState.TRACKED) for _, s, _ in outs)  # k0 sees everything


# --- determinism --------------------------------------------------------------------------


def test_same_seed_gives_identical_output() -> None:
    walk = _footage(ProceduralMotion.WALK_CIRCLE, 2.0, 1)
    a = _watch(walk, KinectNoise(), seed=9, sensor=1)
    b = _watch(walk, KinectNoise(), seed=9, sensor=1)
    c = _watch(walk, KinectNoise(), seed=10, sensor=1)
    for x, y in zip(a[1:4], b[1:4], strict=True):
        np.testing.assert_array_equal(x, y)
    assert a[4:] == b[4:]
    assert not np.allclose(a[1], c[1])


# --- mirroring, occlusion and view limits -------------------------------------------------


def test_a_sensor_behind_the_actor_gets_a_mirrored_pose_still_tracked() -> None:
    pose = _guard_pose()
    cal = RIG[2]  # behind the boxer
    depth, labels = _images(pose, cal)
    tracker = SimulatedTracker(KinectNoise(), np.random.default_rng(11))
    perm = mirror_permutation()
    for i in range(30):
        joints, states, valid = tracker.observe(pose, cal, depth, labels, i / FPS)
        world = transform_points(cal.world_from_sensor, joints)
        assert valid
        for name in ("ShoulderLeft", "ShoulderRight", "HipLeft", "HipRight", "Head"):
            j = J[name]
            assert states[j] == TrackingState.TRACKED
            assert np.linalg.norm(world[j] - pose[perm[j]]) < 0.1
        # The left shoulder slot carries the true right shoulder, 0.35 m from its own.
        assert np.linalg.norm(world[J["ShoulderLeft"]] - pose[J["ShoulderLeft"]]) > 0.2


def test_the_stateless_wrapper_is_a_fresh_tracker_per_call() -> None:
    pose = _guard_pose()
    for cal in RIG:
        depth, labels = _images(pose, cal)
        wrapped = kinect_skeleton(pose, cal, depth, labels, np.random.default_rng(12))
        fresh = SimulatedTracker(KinectNoise(), np.random.default_rng(12)).observe(
            pose, cal, depth, labels, 0.0
        )
        np.testing.assert_array_equal(wrapped[0], fresh[0])
        np.testing.assert_array_equal(wrapped[1], fresh[1])
    # Occlusion and view limits as before: k1 sees the right fist behind the chest INFERRED
    # and pulled toward the occluder; the tracked joints are the truth (noise off).
    cal = RIG[1]
    depth, labels = _images(pose, cal)
    joints, states = kinect_skeleton(
        pose, cal, depth, labels, np.random.default_rng(0), params=QUIET
    )
    truth = _to_sensor(cal, pose)
    hand = J["HandRight"]
    assert states[hand] == TrackingState.INFERRED
    assert joints[hand, 2] < truth[hand, 2] - 0.05
    tracked = states == TrackingState.TRACKED
    np.testing.assert_allclose(joints[tracked], truth[tracked], atol=1e-12)
    # Consecutive calls are independent (a new bias every call).
    bias = dataclasses.replace(QUIET, sigma_bias_m=0.004)
    rng = np.random.default_rng(13)
    first = kinect_skeleton(pose, cal, depth, labels, rng, params=bias)[0]
    second = kinect_skeleton(pose, cal, depth, labels, rng, params=bias)[0]
    assert np.abs(first - second).max() > 0.001


def test_an_occluded_joint_glides_toward_its_occluder() -> None:
    pose = _guard_pose()
    cal = RIG[1]
    depth, labels = _images(pose, cal)
    empty_depth = np.zeros_like(depth)  # no reading anywhere: nothing occludes
    empty_labels = np.full_like(labels, -1)
    lag = dataclasses.replace(QUIET, placement_lag_s=0.1)
    tracker = SimulatedTracker(lag, np.random.default_rng(14))
    truth = _to_sensor(cal, pose)
    hand = J["HandRight"]
    first, s0, _ = tracker.observe(pose, cal, empty_depth, empty_labels, 0.0)
    assert s0[hand] == TrackingState.TRACKED
    np.testing.assert_allclose(first[hand], truth[hand], atol=1e-12)
    pulled, s1 = kinect_skeleton(pose, cal, depth, labels, np.random.default_rng(0), params=QUIET)
    assert s1[hand] == TrackingState.INFERRED
    glide, s2, _ = tracker.observe(pose, cal, depth, labels, 1.0 / FPS)
    assert s2[hand] == TrackingState.INFERRED  # the state switches at once ...
    follow = 1.0 - math.exp(-1.0 / FPS / 0.1)  # ... the position moves 28 % of the way
    np.testing.assert_allclose(glide[hand], truth[hand] + follow * (pulled[hand] - truth[hand]))


# --- scenes carry the trackers ------------------------------------------------------------


def test_simulate_frame_carries_trackers_across_frames() -> None:
    pose = _guard_pose()
    names = ["k0", "k1", "k2", "k3"]
    bias = dataclasses.replace(QUIET, sigma_bias_m=0.004)
    rng = np.random.default_rng(15)
    trackers = [SimulatedTracker(bias, rng) for _ in RIG]
    kept = [
        simulate_frame(pose, RIG, names, rng, i * 33_333, with_rgb=False, trackers=trackers)
        for i in range(3)
    ]
    for c in range(len(RIG)):
        np.testing.assert_allclose(kept[0][c].joints_m, kept[2][c].joints_m, atol=1e-12)
    fresh = [
        simulate_frame(pose, RIG, names, rng, i * 33_333, with_rgb=False, noise=bias)
        for i in range(2)
    ]
    assert np.abs(fresh[0][0].joints_m - fresh[1][0].joints_m).max() > 0.001
    with pytest.raises(ValueError, match="trackers"):
        simulate_frame(pose, RIG, names, rng, 0, trackers=trackers[:2])


def test_simulate_sequence_noise_is_correlated_over_time() -> None:
    params = dataclasses.replace(JITTER, correlation_time_s=0.33)
    seq = list(
        simulate_sequence(
            ProceduralMotion.PUNCHES,
            4.0,
            RIG[:1],
            np.random.default_rng(16),
            with_rgb=False,
            with_depth=False,
            noise=params,
        )
    )
    cal = RIG[0]
    head = J["Head"]  # tracked from the front all along
    errors = np.stack(
        [frames[0].joints_m[head] - _to_sensor(cal, truth)[head] for truth, frames in seq]
    )
    # 120 frames x 3 axes of an AR(1) with rho = exp(-1 / (30 x 0.33)) = 0.90.
    assert _lag1(errors) > 0.75


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("correlation_time_s", -0.1),
        ("sigma_pelvis_m", float("nan")),
        ("placement_lag_s", -1.0),
        ("skeleton_loss_prob", 1.5),
        ("fast_speed_m_s", 0.0),
        ("burst_duration_s", (0.3, 0.1)),
        ("burst_duration_s", (0.0, 0.1)),
    ],
)
def test_bad_tracker_knobs_are_rejected(key: str, value: object) -> None:
    with pytest.raises(ValueError, match=key):
        KinectNoise(**{key: value})  # type: ignore[arg-type]
