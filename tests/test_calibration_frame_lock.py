"""Frame-locked timelines for hardware-synced sensors (kinectd.calibration.timing): each
sensor's latency difference is found from its stamps' phase on the reference's frame grid,
and an imported pair's clocks are first put together by the motion offset in its metadata.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.calibration.timing import (
    TimeAlignment,
    Track,
    frame_grid_ns,
    frame_locked_offsets_ns,
)
from kinectd.cli import main
from kinectd.config import load_config
from kinectd.offline.calibrate import clock_offsets_ns
from kinectd.recording.mcap_file import read_metadata

sys.path.insert(0, str(Path(__file__).parent))
from import_examples import sensor_from_world

DATA = Path(__file__).parent / "data"
PERIOD_NS = 1e9 / 30


def _host_stamps(
    exposures_ns: npt.NDArray[np.float64], latency_ns: float, rng: np.random.Generator
) -> npt.NDArray[np.int64]:
    """Arrival stamps: exposure + latency + 1-3 ms of jitter, with 5 % of frames dropped."""
    kept = rng.random(len(exposures_ns)) > 0.05
    jitter = rng.uniform(1e6, 3e6, size=len(exposures_ns))
    return np.asarray((exposures_ns + latency_ns + jitter)[kept], dtype=np.int64)


def _track(times_ns: npt.NDArray[np.int64]) -> Track:
    return Track(times_ns, np.zeros((len(times_ns), 20, 3)), np.full((len(times_ns), 20), 2))


@pytest.mark.parametrize("seed", range(5))
def test_the_latency_difference_of_synced_sensors_is_found_through_jitter_and_drops(
    seed: int,
) -> None:
    rng = np.random.default_rng(seed)
    exposures = 5e9 + np.arange(900) * PERIOD_NS  # 30 s: a rough period would slip frames
    latencies = rng.uniform(15e6, 30e6, size=3)
    sync_delay_ns = 160_000.0  # a subordinate exposes just after the master
    tracks = [
        _track(_host_stamps(exposures + (c > 0) * sync_delay_ns, latencies[c], rng))
        for c in range(3)
    ]
    offsets = frame_locked_offsets_ns(tracks)
    want = [0.0] + [latencies[c] + sync_delay_ns - latencies[0] for c in (1, 2)]
    assert offsets[0] == 0
    assert np.abs(np.array(offsets) - want).max() < 0.3e6, (offsets, want)


def test_the_frame_grid_numbers_frames_across_drops() -> None:
    stamps = (1e9 + np.array([0, 1, 2, 4, 5, 9, 10]) * PERIOD_NS).astype(np.int64)
    grid = frame_grid_ns(stamps)
    assert grid is not None
    origin_ns, period_ns = grid
    assert origin_ns == pytest.approx(1e9, abs=2)
    assert period_ns == pytest.approx(PERIOD_NS, abs=1.0)  # stamps are whole ns
    assert frame_grid_ns(stamps[:1]) is None


def test_a_coarse_offset_beyond_half_a_period_is_applied_before_the_lock() -> None:
    exposures = np.arange(300) * PERIOD_NS
    reference = _track(exposures.astype(np.int64))
    ahead = _track((exposures + 40.16e6).astype(np.int64))  # another clock, 40.16 ms ahead
    # Alone, the lock takes 40.16 ms for 40.16 - 33.33 = 6.8 ms: the grids look alike.
    assert frame_locked_offsets_ns([reference, ahead])[1] == pytest.approx(6.83e6, abs=0.02e6)
    locked = frame_locked_offsets_ns([reference, ahead], offsets_ns=[0, 38_000_000])
    assert locked[1] == pytest.approx(40.16e6, abs=0.02e6)


def test_clock_offsets_come_from_the_imports_metadata_relative_to_the_reference() -> None:
    metadata = {"clock_offset_ms.a": "0.00", "clock_offset_ms.b": "40.00"}
    metadata["clock_offset_ms.c"] = "unknown"
    assert clock_offsets_ns(metadata, ["b", "a", "c", "d"], 0) == [
        0,
        -40_000_000,
        -40_000_000,
        -40_000_000,
    ]


def _pose_error(config: Path) -> tuple[float, float]:
    """Rotation (deg) and position (m) error of sub relative to master against the example
    pair's rig (tests/import_examples.py)."""

    def world_from(name: str) -> npt.NDArray[np.float64]:
        r, position = sensor_from_world(name)
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = r.T, position
        return out

    poses = {s.name: s.calibration().world_from_sensor for s in load_config(config).sensors}
    want = np.linalg.inv(world_from("master")) @ world_from("sub")
    got = np.linalg.inv(poses["master"]) @ poses["sub"]
    r = want[:3, :3].T @ got[:3, :3]
    angle = float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))
    return angle, float(np.linalg.norm(want[:3, 3] - got[:3, 3]))


def test_an_imported_hardware_synced_pair_is_calibrated_frame_locked(tmp_path: Path) -> None:
    # The example pair is noise-free; the sub's clock is 40 ms ahead and it exposes 0.16 ms
    # after the master. By its stamps, the frames paired are 6.8 ms apart during a squat.
    for sensor in ("master", "sub"):
        shutil.copyfile(DATA / f"azure_{sensor}.csv", tmp_path / f"{sensor}.csv")
    pair = tmp_path / "pair.mcap"
    command = [
        "import",
        "wide-csv",
        str(tmp_path / "master.csv"),
        str(tmp_path / "sub.csv"),
        *("--sensor", "master", "--sensor", "sub", "--topology", "azure", "--units", "mm"),
        *("--axes", "k4a", "--sep", ";", "--time-unit", "us", "--out", str(pair)),
        "--hardware-sync",
    ]
    assert main(command) == 0
    assert read_metadata(pair)["sync"] == "hardware"
    errors = {}
    for sync in ("auto", TimeAlignment.STAMPS.value):
        out = tmp_path / f"{sync}.toml"
        calibrate = ["calibrate", "skeleton", str(pair), "--out", str(out), "--sync", sync]
        assert main(calibrate) == 0
        errors[sync] = _pose_error(out)
    locked_deg, locked_m = errors["auto"]
    stamps_deg, stamps_m = errors["stamps"]
    assert locked_deg < 0.05, errors
    assert locked_m < 0.002, errors
    assert stamps_deg > 5 * locked_deg, errors
    assert stamps_m > 5 * locked_m, errors


def test_hardware_sync_is_for_the_formats_whose_files_are_one_sensor_each(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    csv = tmp_path / "take.csv"
    csv.write_text("time_s,sensor,joint,x_m,y_m,z_m,state\n")
    out = tmp_path / "take.mcap"
    assert main(["import", "csv", str(csv), "--out", str(out), "--hardware-sync"]) == 2
    assert "--hardware-sync is for wide-csv and k4abt" in caplog.text
    assert not out.exists()
