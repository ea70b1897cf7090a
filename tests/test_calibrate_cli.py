"""``kinectd calibrate skeleton`` on a simulated walk: a config is written that loads, the
reference sensor keeps its pose, the others land near the simulated rig; a config of
another rig still calibrates the recorded sensors and names the mismatch (refusals that
write nothing: tests/test_calibration_conditioning.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinectd.cli import main
from kinectd.config import Config, load_config
from kinectd.offline.simulate import SimulateRequest, run_simulate


@pytest.fixture(scope="module")
def walk(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rec = tmp_path_factory.mktemp("calib") / "walk.mcap"
    run_simulate(
        SimulateRequest("builtin:walk_circle", rec, seconds=6.0, seed=2, with_rgb=False),
        Config(),
    )
    return rec


def test_calibrate_skeleton_writes_a_config_near_the_simulated_rig(
    walk: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "calibrated.toml"
    assert main(["calibrate", "skeleton", str(walk), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "k0: against (reference, kept)" in printed
    calibrated = load_config(out)
    for was, now in zip(Config().sensors, calibrated.sensors, strict=True):
        truth = was.calibration().world_from_sensor
        got = now.calibration().world_from_sensor
        r = got[:3, :3].T @ truth[:3, :3]
        angle_deg = np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
        # Issue 6's targets: 2 deg (met: 0.4-1.2 deg over seeds 2-4) and 3 cm (not met:
        # 1-6 cm, docs/calibration.md). The translation bound catches a regression.
        assert angle_deg < 2.0
        assert np.linalg.norm(got[:3, 3] - truth[:3, 3]) < 0.08
    np.testing.assert_allclose(
        calibrated.sensors[0].calibration().world_from_sensor,
        Config().sensors[0].calibration().world_from_sensor,
        atol=1e-8,
    )


def test_a_config_of_another_rig_calibrates_the_recorded_sensors_and_names_the_mismatch(
    walk: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    cfg = tmp_path / "other.toml"
    cfg.write_text(
        '[[sensors]]\nname = "wall"\ndriver = "sim"\nposition_m = [0, 1, 2]\ntarget_m = [0, 1, 0]\n'
    )
    out = tmp_path / "calibrated.toml"
    code = main(["calibrate", "skeleton", str(walk), "--out", str(out), "--config", str(cfg)])
    assert code == 0
    assert "config sensors wall are not in the recording" in caplog.text
    assert "recorded sensors k0, k1, k2, k3 are not in the config" in caplog.text
    written = load_config(out)
    assert [s.name for s in written.sensors] == ["wall", "k0", "k1", "k2", "k3"]
    # The recorded sensors keep their geometry relative to each other (k0 is the origin).
    np.testing.assert_allclose(written.sensors[1].calibration().world_from_sensor, np.eye(4))
