"""ICP refinement of the extrinsics (kinectd.calibration.icp, ``kinectd calibrate icp``).

On a simulated 4 s walk around the 4-sensor ring, the true poses (bar the reference) are
perturbed by 1.5 degrees and 3 cm, written as a calibrated config and refined through the
command line. Measured (docs/calibration.md, "ICP refinement"): rotation errors 1.5 -> 0.45,
0.73 and 0.31 degrees; sensor positions 30 -> 5, 29 and 19 mm (k1, k2, k3)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("open3d", reason="ICP refinement needs the icp extra (open3d)")

from kinectd.calibration.icp import IcpError, IcpParams, pose_difference, refine_poses
from kinectd.cli import main
from kinectd.config import Config, load_config
from kinectd.config_dump import dump_config
from kinectd.offline.calibrate import config_rows
from kinectd.offline.simulate import SimulateRequest, run_simulate

NAMES = ["k0", "k1", "k2", "k3"]


def _rotation(axis: np.ndarray, angle_deg: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.radians(angle_deg)
    rotation: np.ndarray = np.eye(3) + np.sin(a) * skew + (1 - np.cos(a)) * skew @ skew
    return rotation


def _perturbed(truth: list[np.ndarray], angle_deg: float, shift_m: float) -> list[np.ndarray]:
    """The true poses, all but the first turned about a random axis through the sensor and
    moved in a random direction."""
    rng = np.random.default_rng(0)
    out = [truth[0].copy()]
    for pose in truth[1:]:
        delta = np.eye(4)
        delta[:3, :3] = _rotation(rng.normal(size=3), angle_deg)
        direction = rng.normal(size=3)
        delta[:3, 3] = direction / np.linalg.norm(direction) * shift_m
        out.append(pose @ delta)
    return out


def _write_config(poses: list[np.ndarray], path: Path) -> Path:
    cfg = Config()
    sensors = tuple(
        dataclasses.replace(s, position_m=None, target_m=None, world_from_sensor=config_rows(p))
        for s, p in zip(cfg.sensors, poses, strict=True)
    )
    path.write_text(dump_config(dataclasses.replace(cfg, sensors=sensors)))
    return path


@pytest.fixture(scope="module")
def walk(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rec = tmp_path_factory.mktemp("icp") / "walk.mcap"
    run_simulate(
        SimulateRequest("builtin:walk_circle", rec, seconds=4.0, seed=2, with_rgb=False),
        Config(),
    )
    return rec


def test_icp_brings_perturbed_poses_back_towards_the_truth(
    walk: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = [s.calibration().world_from_sensor for s in Config().sensors]
    start = _perturbed(truth, angle_deg=1.5, shift_m=0.03)
    cfg = _write_config(start, tmp_path / "calibrated.toml")
    out = tmp_path / "refined.toml"
    args = ["calibrate", "icp", str(walk), "--config", str(cfg), "--out", str(out)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "k0: reference, kept" in printed
    assert "written from 12 frame sets; ok" in printed
    refined = [s.calibration().world_from_sensor for s in load_config(out).sensors]
    np.testing.assert_allclose(refined[0], truth[0], atol=1e-8)
    errors = [pose_difference(r, t) for r, t in zip(refined, truth, strict=True)]
    # Measured 0.45 / 0.73 / 0.31 deg from 1.5 deg.
    assert all(angle_deg < 0.9 for angle_deg, _ in errors[1:]), errors
    # Measured 5 and 19 mm from 30 mm for the reference's neighbours. The sensor opposite the
    # reference shares no surface with it: its position stays about where it was (29 mm).
    assert errors[1][1] < 15.0, errors
    assert errors[3][1] < 25.0, errors
    assert errors[2][1] < 40.0, errors


def _blob(rng: np.random.Generator) -> np.ndarray:
    """(N, 3) a lumpy body-sized shape: points on a few spheres of different sizes."""
    centres = np.array([[0.0, 1.0, 0.0], [0.15, 1.4, 0.05], [-0.2, 0.6, 0.0], [0.1, 0.3, -0.1]])
    radii = np.array([0.18, 0.1, 0.12, 0.08])
    parts = []
    for centre, r in zip(centres, radii, strict=True):
        d = rng.normal(size=(4000, 3))
        parts.append(centre + r * d / np.linalg.norm(d, axis=1, keepdims=True))
    return np.concatenate(parts)


def test_a_refinement_that_cannot_lower_the_rmse_is_rejected_and_the_pose_kept() -> None:
    # Both sensors see exactly the same points at exactly the right poses: the inlier RMSE
    # is already 0, nothing can lower it, so whatever ICP proposes is refused.
    world = _blob(np.random.default_rng(3))
    poses = np.stack([np.eye(4), np.eye(4)])
    poses[1][:3, 3] = [0.0, 0.0, 0.5]
    local = [world, world - poses[1][:3, 3]]
    params = IcpParams(voxel_m=0.02, min_points=50)
    result = refine_poses([[local[0]], [local[1]]], poses, params)
    assert result[0].reason == "reference, kept"
    assert not result[1].accepted
    assert result[1].reason.startswith("rejected:")
    assert "input pose kept" in result[1].reason
    np.testing.assert_array_equal(result[1].world_from_sensor, poses[1])
    assert result[1].rmse_before_mm == pytest.approx(0.0, abs=1e-9)


def test_open3d_missing_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "open3d", None)  # makes `import open3d` raise
    cloud = [[np.zeros((10, 3))], [np.zeros((10, 3))]]
    with pytest.raises(IcpError, match=r"pip install 'kinectd\[icp\]'"):
        refine_poses(cloud, np.stack([np.eye(4), np.eye(4)]))


def test_a_recording_without_depth_writes_nothing(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    rec = tmp_path / "skeletons.mcap"
    request = SimulateRequest(
        "builtin:walk_circle", rec, seconds=0.5, seed=1, with_rgb=False, with_depth=False
    )
    run_simulate(request, Config())
    truth = [s.calibration().world_from_sensor for s in Config().sensors]
    cfg = _write_config(truth, tmp_path / "calibrated.toml")
    out = tmp_path / "refined.toml"
    code = main(["calibrate", "icp", str(rec), "--config", str(cfg), "--out", str(out)])
    assert code == 1
    assert not out.exists()
    assert "no refined config written" in caplog.text
    assert f"{rec}: k0's frames carry no depth" in caplog.text


@pytest.mark.slow
def test_skeleton_calibration_then_icp_meets_the_skeleton_targets(tmp_path: Path) -> None:
    # Issue 6's targets for the skeleton method are 2 deg / 3 cm; the skeleton fit alone
    # leaves 0.4-0.9 deg / 1.4-3.2 cm on this take (bench/calibration.py), ICP 0.2-0.4 deg /
    # 0.7-2.0 cm.
    rec = tmp_path / "walk.mcap"
    run_simulate(
        SimulateRequest("builtin:walk_circle", rec, seconds=8.0, seed=3, with_rgb=False),
        Config(),
    )
    skeleton, refined = tmp_path / "skeleton.toml", tmp_path / "refined.toml"
    assert main(["calibrate", "skeleton", str(rec), "--out", str(skeleton)]) == 0
    args = ["calibrate", "icp", str(rec), "--config", str(skeleton), "--out", str(refined)]
    assert main(args) == 0
    truth = [s.calibration().world_from_sensor for s in Config().sensors]
    got = [s.calibration().world_from_sensor for s in load_config(refined).sensors]
    errors = [pose_difference(g, t) for g, t in zip(got, truth, strict=True)]
    assert all(angle_deg < 2.0 and shift_mm < 30.0 for angle_deg, shift_mm in errors), errors
