"""Loud checks (issue 17): uncalibrated poses and sensors that disagree after fusion are
said by ``kinectd fuse``, ``kinectd evaluate`` (its report's ``warnings``) and the live
worker (``status.fusion`` ``pose_warnings``), naming the file and the sensors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fusion_rig import make_rig, simulated_sets
from kinectd.config import Config
from kinectd.fusion.params import FacingDetector
from kinectd.fusion.rig_checks import (
    DISAGREEMENT_WARN_M,
    disagreement_warning,
    median_disagreement_m,
    pose_warnings,
    set_disagreement_m,
)
from kinectd.offline.evaluate import evaluate
from kinectd.offline.fuse import FuseRequest, run_fuse, sensor_names
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.messages import FrameMessage, encode_frame
from kinectd.recording.frames import recorded_frames
from kinectd.transport import Transport


def _pose(x_m: float, yaw_deg: float = 0.0) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    m = np.eye(4)
    m[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    m[0, 3] = x_m
    return m


def test_identity_poses_everywhere_are_one_warning_naming_the_sensors() -> None:
    (warning,) = pose_warnings({"k0": np.eye(4), "k1": np.eye(4), "k2": np.eye(4)})
    assert "every sensor (k0, k1, k2) has the identity pose" in warning
    assert "kinectd calibrate skeleton" in warning


def test_sensors_sharing_a_pose_are_named_and_distinct_poses_pass() -> None:
    poses = {"k0": _pose(0.0), "k1": _pose(2.0, 90), "k2": _pose(2.0, 90), "k3": _pose(-2, 180)}
    (warning,) = pose_warnings(poses)
    assert warning.startswith("sensors k1, k2 share one pose")
    assert pose_warnings({"k0": _pose(0.0), "k1": _pose(2.0, 90)}) == []
    assert pose_warnings({"k0": np.eye(4)}) == []  # one sensor's pose only places the world


def test_the_disagreement_of_a_set_is_the_median_distance_of_common_joints() -> None:
    rng = np.random.default_rng(0)
    joints = rng.normal(size=(20, 3))
    shifted = joints + np.array([0.5, 0.0, 0.0])
    tracked = np.ones((2, 20), dtype=bool)
    assert set_disagreement_m(np.stack([joints, shifted]), tracked) == pytest.approx(0.5)
    tracked[1] = False
    assert np.isnan(set_disagreement_m(np.stack([joints, shifted]), tracked))
    assert median_disagreement_m([0.1, float("nan"), 0.3, 0.2]) == pytest.approx(0.2)


def test_the_disagreement_warning_starts_above_the_bound() -> None:
    assert disagreement_warning(DISAGREEMENT_WARN_M, measured_over="3 frame sets") is None
    assert disagreement_warning(float("nan"), measured_over="no frame set") is None
    warning = disagreement_warning(1.4, measured_over="12 frame sets")
    assert warning is not None
    assert warning.startswith("the sensors disagree by 1.40 m (the median over 12 frame sets")


@pytest.fixture(scope="module")
def take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rig-checks") / "take.mcap"
    run_simulate(SimulateRequest("builtin:walk_circle", path, seconds=2.0, sensors=3), Config())
    return path


def _fused(take: Path, out: Path, extrinsics: dict[str, np.ndarray] | None) -> tuple[str, ...]:
    fusion = Config().fusion
    params = dataclasses.replace(
        fusion, facing=dataclasses.replace(fusion.facing, detector=FacingDetector.GEOMETRIC)
    )
    request = FuseRequest(take, out, params, baselines=False, extrinsics=extrinsics)
    return run_fuse(request, None).warnings


def test_a_calibrated_take_fuses_without_warnings(take: Path, tmp_path: Path) -> None:
    out = tmp_path / "fused.mcap"
    assert _fused(take, out, None) == ()
    report, _ = evaluate(out)
    assert report["warnings"] == []


def test_fusing_with_identity_poses_warns_naming_the_file(take: Path, tmp_path: Path) -> None:
    identity = {name: np.eye(4) for name in sensor_names(take)}
    (warning, *_) = _fused(take, tmp_path / "identity.mcap", identity)
    assert warning.startswith(f"{take}: every sensor (k0, k1, k2) has the identity pose")


def test_a_sensor_placed_1_5_m_off_is_a_disagreement_in_fuse_and_evaluate(
    take: Path, tmp_path: Path
) -> None:
    poses = {f.sensor: f.calibration.world_from_sensor for f in recorded_frames(take)}
    poses["k1"] = poses["k1"] @ _pose(1.5)  # 1.5 m along the sensor's own x axis
    out = tmp_path / "off.mcap"
    warnings = _fused(take, out, poses)
    assert any(": the sensors disagree by " in w for w in warnings), warnings
    report, _ = evaluate(out)
    assert any("the sensors disagree by " in w for w in report["warnings"]), report["warnings"]
    assert report["sensor_disagreement_m"] > DISAGREEMENT_WARN_M


def _posed(frame: FrameMessage, world_from_sensor: np.ndarray) -> FrameMessage:
    calibration = dataclasses.replace(frame.calibration, world_from_sensor=world_from_sensor)
    return dataclasses.replace(frame, calibration=calibration)


def test_the_live_worker_reports_uncalibrated_poses_in_its_status(
    transport: Transport, tmp_path: Path
) -> None:
    rig = make_rig(transport, tmp_path)
    (tmp_path / "sim").mkdir()
    frame_sets = simulated_sets(tmp_path / "sim", with_depth=False)
    good = [rig.stamp(f, 0, i) for i, f in enumerate(frame_sets[0])]
    rig.send_set([encode_frame(f) for f in good], 0)
    assert rig.service.status()["pose_warnings"] == []
    uncalibrated = [_posed(rig.stamp(f, 1, i), np.eye(4)) for i, f in enumerate(frame_sets[1])]
    rig.send_set([encode_frame(f) for f in uncalibrated], 1)
    (warning,) = rig.service.status()["pose_warnings"]
    assert warning.startswith("every sensor (k0, k1, k2, k3) has the identity pose")
