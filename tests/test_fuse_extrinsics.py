"""``kinectd fuse --extrinsics-from-config``: a recording whose frames carry no poses (as an
import writes them) fuses with the config's calibration as well as the original does."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from kinectd.cli import main
from kinectd.config import Config
from kinectd.fusion.types import SensorCalibration
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import FrameMessage, encode_message, message_from_envelope
from kinectd.recording.mcap_file import RecordingWriter, read_metadata, read_recording


def _mpjpe(fused: Path, tmp_path: Path, name: str) -> float:
    report = tmp_path / f"{name}.json"
    assert main(["evaluate", str(fused), "--json", str(report)]) == 0
    return float(json.loads(report.read_text())["methods"]["unified"]["mpjpe_m"])


def test_poseless_frames_fuse_with_the_configs_extrinsics(tmp_path: Path) -> None:
    take = tmp_path / "take.mcap"
    run_simulate(
        SimulateRequest("builtin:walk_circle", take, seconds=3.0, seed=6, with_rgb=False),
        Config(),
    )
    poseless = tmp_path / "poseless.mcap"
    with RecordingWriter(poseless, metadata=read_metadata(take)) as writer:
        for rec in read_recording(take):
            msg = message_from_envelope(decode(rec.parts))
            if isinstance(msg, FrameMessage):
                msg = dataclasses.replace(msg, calibration=SensorCalibration())
            writer.write(encode_message(msg), rec.log_time_ns)
    runs = {}
    for name, source, extra in (
        ("original", take, []),
        ("poseless", poseless, []),
        ("config", poseless, ["--extrinsics-from-config"]),
    ):
        out = tmp_path / f"{name}.fused.mcap"
        assert main(["fuse", str(source), "--out", str(out), "--no-baselines", *extra]) == 0
        runs[name] = _mpjpe(out, tmp_path, name)
    assert runs["config"] == pytest.approx(runs["original"], abs=1e-6)
    assert runs["poseless"] > 3 * runs["original"]  # every sensor at the origin: no fusion


def test_a_sensor_missing_from_the_config_is_named(tmp_path: Path) -> None:
    take = tmp_path / "take.mcap"
    run_simulate(
        SimulateRequest("builtin:punches", take, seconds=0.5, sensors=2, seed=1, with_rgb=False),
        Config(),
    )
    cfg = tmp_path / "one.toml"
    cfg.write_text(
        '[[sensors]]\nname = "k0"\ndriver = "sim"\nposition_m = [0, 1, 2]\ntarget_m = [0, 1, 0]\n'
    )
    code = main(
        [
            "fuse",
            str(take),
            "--out",
            str(tmp_path / "o.mcap"),
            "--extrinsics-from-config",
            "--config",
            str(cfg),
        ]
    )
    assert code == 1
