"""16 sensors on one fusion host: the config, the rig helpers, the simulator and the fusion.

Issue 16, "Scale". Pure and quick: no processes (the live pipeline with 16 sensors is
measured by bench/pipeline.py --sensors 16).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from kinectd.config import (
    Config,
    bound_endpoints,
    capture_endpoint,
    default_capture_port,
    load_config,
    ring_sensors,
)
from kinectd.config_dump import dump_config
from kinectd.endpoints import bind_address
from kinectd.fusion.fuser import Fuser
from kinectd.fusion.types import SensorFrame
from kinectd.services.run import RunOptions, pipeline_children, replaying
from kinectd.sim.rig import ring_rig, sensor_names
from kinectd.sim.scene import simulate_sequence

SIXTEEN = 16


def _rig16() -> Config:
    return dataclasses.replace(Config(), sensors=ring_sensors(SIXTEEN))


def test_a_ring_of_16_sensors_needs_no_endpoints_of_its_own() -> None:
    """k10 used to default to 5570, the skeleton endpoint: a 16-sensor rig did not load."""
    cfg = _rig16()
    ports = [bind_address(e).port for _, e in bound_endpoints(cfg)]
    assert len(set(ports)) == len(ports) == SIXTEEN + 2
    # The first ten keep the ports every existing deployment uses.
    assert [capture_endpoint(cfg.sensors, i) for i in (0, 9)] == [
        "tcp://127.0.0.1:5560",
        "tcp://127.0.0.1:5569",
    ]
    assert capture_endpoint(cfg.sensors, 10) == "tcp://127.0.0.1:5572"
    assert capture_endpoint(cfg.sensors, 15) == "tcp://127.0.0.1:5577"


def test_default_capture_ports_never_meet_the_fusion_workers_defaults() -> None:
    service = {bind_address(e).port for e in (Config().service.skeleton_endpoint,)}
    service.add(bind_address(Config().service.control_endpoint).port)
    ports = [default_capture_port(i) for i in range(64)]
    assert len(set(ports)) == len(ports)
    assert not service & set(ports)
    with pytest.raises(ValueError, match="index"):
        default_capture_port(-1)


def test_a_16_sensor_config_round_trips_through_its_file(tmp_path: Path) -> None:
    cfg = _rig16()
    path = tmp_path / "rig16.toml"
    path.write_text(dump_config(cfg))
    assert load_config(path) == cfg


def test_ring_sensors_and_ring_rig_place_16_sensors_alike() -> None:
    for sensor, calibration in zip(ring_sensors(SIXTEEN), ring_rig(SIXTEEN), strict=True):
        np.testing.assert_allclose(
            sensor.calibration().world_from_sensor, calibration.world_from_sensor, atol=1e-9
        )
    assert [s.name for s in ring_sensors(SIXTEEN)] == sensor_names(SIXTEEN)


def test_run_starts_16_capture_children_and_one_fusion_worker(tmp_path: Path) -> None:
    names = sensor_names(SIXTEEN)
    cfg = replaying(_rig16(), tmp_path, {n: tmp_path / f"{n}.mcap" for n in names})
    children = pipeline_children(cfg, RunOptions(config_path=tmp_path / "c.toml"), 1)
    assert [c.name for c in children] == [f"capture.{n}" for n in names] + ["fusion"]
    endpoints = {capture_endpoint(cfg.sensors, i) for i in range(SIXTEEN)}
    assert len(endpoints) == SIXTEEN


@pytest.fixture(scope="module")
def take16() -> list[tuple[np.ndarray, list[SensorFrame]]]:
    rng = np.random.default_rng(3)
    sets = simulate_sequence("walk_circle", 0.1, ring_rig(SIXTEEN), rng, with_rgb=False)
    return [(truth, list(frames)) for truth, frames in sets]


@pytest.mark.parametrize("depth", [False, True])
def test_the_fusion_fuses_16_simulated_sensors(
    take16: list[tuple[np.ndarray, list[SensorFrame]]], depth: bool
) -> None:
    """Every sensor of a 16-ring is in each fused set, the facing half of the ring feeds it,
    and the skeleton is near the truth (depth: the current path; none: edge features)."""
    fuser = Fuser()
    errors = []
    for truth, frames in take16:
        fused = frames if depth else [dataclasses.replace(f, depth_mm=None) for f in frames]
        s = fuser.step(fused)
        assert s.sensors == tuple(sensor_names(SIXTEEN))
        assert s.weights.shape == (20, SIXTEEN)
        assert 4 <= len(s.facing) <= 12
        errors.append(float(np.nanmean(np.linalg.norm(s.positions_m - truth, axis=1))))
    assert np.isfinite(errors).all()
    assert np.median(errors) < 0.10


def test_check_config_accepts_a_16_sensor_rig_file(tmp_path: Path) -> None:
    """The command an operator runs first, on a 16-ring with every endpoint defaulted."""
    import subprocess
    import sys

    path = tmp_path / "rig16.toml"
    path.write_text(dump_config(_rig16()))
    done = subprocess.run(
        [sys.executable, "-m", "kinectd", "check-config", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "16 sensors" in done.stdout + done.stderr
