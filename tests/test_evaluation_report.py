"""Baselines and the evaluation report (kinectd.evaluation.baselines / report / boxes)."""

from __future__ import annotations

import numpy as np
import pytest

from kinectd.evaluation.baselines import confidence_weighted, mean_facing, state_weights
from kinectd.evaluation.boxes import body_cloud_world_m, default_half_widths_m
from kinectd.evaluation.report import BEST_SINGLE, MethodSeries, build_report
from kinectd.fusion.types import SensorCalibration
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1

TRACKED, INFERRED, NOT_TRACKED = (
    TrackingState.TRACKED,
    TrackingState.INFERRED,
    TrackingState.NOT_TRACKED,
)


def _two_sensors() -> tuple[np.ndarray, np.ndarray]:
    joints = np.zeros((2, 20, 3))
    joints[0, :, 0] = 1.0
    joints[1, :, 0] = 3.0
    states = np.full((2, 20), TRACKED, dtype=np.uint8)
    return joints, states


def test_confidence_weighted_weights_states() -> None:
    joints, states = _two_sensors()
    states[1, 0] = INFERRED  # joint 0: weights 1 and 0.5 -> (1 * 1 + 0.5 * 3) / 1.5
    states[1, 1] = NOT_TRACKED  # joint 1: only sensor 0
    pos, w = confidence_weighted(joints, states, np.array([True, True]))
    assert pos[0, 0] == pytest.approx(2.5 / 1.5)
    assert pos[1, 0] == pytest.approx(1.0)
    assert pos[2, 0] == pytest.approx(2.0)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert w.shape == (20, 2)


def test_confidence_weighted_ignores_sensors_without_skeleton_and_nan() -> None:
    joints, states = _two_sensors()
    joints[0, 3] = np.nan
    pos, _ = confidence_weighted(joints, states, np.array([False, True]))
    np.testing.assert_allclose(pos[:, 0], 3.0)
    pos, _ = confidence_weighted(joints, states, np.array([True, False]))
    assert np.isnan(pos[3]).all()


def test_mean_facing_uses_facing_sensors_and_falls_back_to_guesses() -> None:
    joints, states = _two_sensors()
    pos, _ = mean_facing(joints, states, np.array([True, False]))
    np.testing.assert_allclose(pos[:, 0], 1.0)
    states[:, 5] = NOT_TRACKED  # nobody tracks joint 5: every facing sensor's guess counts
    pos, _ = mean_facing(joints, states, np.array([True, True]))
    assert pos[5, 0] == pytest.approx(2.0)
    states[0, 6] = NOT_TRACKED  # one facing sensor tracks joint 6: only its candidate
    pos, _ = mean_facing(joints, states, np.array([True, True]))
    assert pos[6, 0] == pytest.approx(3.0)


def test_baselines_reject_bad_shapes() -> None:
    joints, states = _two_sensors()
    with pytest.raises(ValueError, match="states"):
        mean_facing(joints, states[:, :10], np.array([True, True]))
    with pytest.raises(ValueError, match="sensor mask"):
        confidence_weighted(joints, states, np.array([True]))


def test_state_weights_table() -> None:
    w = state_weights(np.array([[0, 1, 2]], dtype=np.uint8))
    np.testing.assert_allclose(w, [[0.0, 0.5, 1.0]])


def _series(offset_m: float, t: int = 30) -> MethodSeries:
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(t, 20, 3))
    return MethodSeries(truth + offset_m, truth, np.full(t, 0.1))


def test_report_picks_best_single_and_follows_the_contract() -> None:
    methods = {
        "unified": _series(0.01),
        "sensor:a": _series(0.05),
        "sensor:b": _series(0.03),
    }
    ideal = np.ones(len(KINECT_V1.bones))
    report = build_report(methods, ideal, 1 / 30)
    assert report["frames"] == 30
    best = report["methods"][BEST_SINGLE]
    assert best["sensor"] == "b"
    assert best["mpjpe_m"] == pytest.approx(0.03 * np.sqrt(3))
    unified = report["methods"]["unified"]
    assert unified["mpjpe_m"] == pytest.approx(0.01 * np.sqrt(3))
    assert set(unified["per_joint_mpjpe_m"]) == set(KINECT_V1.joints)
    assert len(unified["bone_length_abs_dev_m"]) == 19
    assert unified["bbox_error"] == pytest.approx(0.1)
    assert unified["lr_swap_rate"] == 0.0


def test_report_without_truth_keeps_the_paper_metrics_only() -> None:
    s = _series(0.0)
    report = build_report(
        {"unified": MethodSeries(s.positions_m, None, s.bbox_error)}, np.ones(19), 1 / 30
    )
    m = report["methods"]["unified"]
    assert "mpjpe_m" not in m
    assert BEST_SINGLE not in report["methods"]
    assert m["jitter_m_s2"] is not None


def test_report_rejects_series_of_different_lengths() -> None:
    with pytest.raises(ValueError, match="same T"):
        build_report({"a": _series(0.0, 10), "b": _series(0.0, 11)}, np.ones(19), 1 / 30)


def test_default_half_widths_cover_every_bone() -> None:
    w = default_half_widths_m()
    assert w.shape == (19,)
    assert (w > 0.05).all()


def test_body_cloud_takes_only_user_pixels() -> None:
    depth = np.full((480, 640), 2000, dtype=np.uint16)
    player = np.zeros((480, 640), dtype=np.uint8)
    player[200:240, 300:340] = 1
    cloud = body_cloud_world_m([(depth, player, SensorCalibration())], stride_px=8)
    assert cloud.shape == (25, 3)  # 5 x 5 sampled pixels inside the 40 x 40 user patch
    np.testing.assert_allclose(cloud[:, 2], 2.0)
