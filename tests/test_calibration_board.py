"""ChArUco board calibration on the simulator: the board (OpenCV's own print) is painted into
each simulated sensor's 640x480 RGB image in perspective, really detected by OpenCV 5's
CharucoDetector, each view's pose solved by PnP, chained from the reference sensor and
refined jointly. Eight placements, each seen by two neighbouring sensors of the ring: no
sensor pair opposite each other ever sees the board at the same time."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from kinectd.calibration.board import BoardObservation, calibrate_board
from kinectd.calibration.skeleton import CalibrationError
from kinectd.cli import main
from kinectd.config import Config, load_config
from kinectd.geometry.camera import invert_rigid
from kinectd.protocol.messages import FrameMessage, encode_frame
from kinectd.recording.mcap_file import RecordingWriter
from kinectd.sim.board import board_depth_mm, paint_board
from kinectd.sim.rig import ring_rig
from kinectd.vision.charuco import (
    BoardSpec,
    board_corners_m,
    board_image,
    board_pose,
    detect_board,
)

SPEC = BoardSpec()
PX_PER_M = 2000.0
RIG = ring_rig(4)
NAMES = ["k0", "k1", "k2", "k3"]


def _board_facing(point_m: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """world_from_board of the board centred at ``centre``, its print towards ``point_m``."""
    z = centre - point_m
    z[1] = 0.0
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = -x, -y, z  # +x along the width, +y down, +z its back
    w, h = SPEC.size_m
    m[:3, 3] = centre - m[:3, 0] * w / 2 - m[:3, 1] * h / 2
    return m


def _observations(placements: list[np.ndarray], seen_by: list[list[int]]) -> list[BoardObservation]:
    image = board_image(SPEC, PX_PER_M)
    out = []
    for p, (board, cameras) in enumerate(zip(placements, seen_by, strict=True)):
        for c in cameras:
            cal = RIG[c]
            world_from_rgb = cal.world_from_sensor @ invert_rigid(cal.rgb_from_depth)
            grey = np.full((480, 640, 3), 110, np.uint8)
            rgb = paint_board(grey, image, PX_PER_M, cal.rgb, world_from_rgb, board)
            view = detect_board(rgb, SPEC)
            assert view is not None, f"placement {p} not detected by {NAMES[c]}"
            pose = board_pose(view, SPEC, cal.rgb)
            assert pose is not None
            out.append(BoardObservation(c, p, view.ids, view.corners_px, pose))
    return out


def _ring_placements() -> tuple[list[np.ndarray], list[list[int]]]:
    """Two placements per neighbouring pair (as an operator would hold it: 0.9 and 1.3 m high,
    turned 10 degrees either way), 0.3 m from the centre towards the pair."""
    placements, seen_by = [], []
    for a in range(4):
        b = (a + 1) % 4
        mid = (RIG[a].position_m + RIG[b].position_m) / 2
        out = mid - np.array([0.0, mid[1], 0.0])
        out /= np.linalg.norm(out)
        for height_m, turn_deg in ((0.9, -10.0), (1.3, 10.0)):
            turn = np.radians(turn_deg)
            rot = np.array(
                [[np.cos(turn), 0, np.sin(turn)], [0, 1, 0], [-np.sin(turn), 0, np.cos(turn)]]
            )
            centre = np.array([0.0, height_m, 0.0]) + 0.3 * out
            placements.append(_board_facing(centre + rot @ (mid - centre), centre))
            seen_by.append([a, b])
    return placements, seen_by


def test_board_calibration_recovers_the_ring_within_half_a_degree_and_a_centimetre() -> None:
    placements, seen_by = _ring_placements()
    observations = _observations(placements, seen_by)
    result = calibrate_board(
        observations,
        [cal.rgb for cal in RIG],
        board_corners_m(SPEC),
        RIG[0].world_from_sensor,
        NAMES,
    )
    for c, cal in enumerate(RIG):
        got, truth = result.world_from_camera[c], cal.world_from_sensor
        r = got[:3, :3].T @ truth[:3, :3]
        angle_deg = np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
        assert angle_deg < 0.5, (NAMES[c], angle_deg)
        assert np.linalg.norm(got[:3, 3] - truth[:3, 3]) < 0.01, NAMES[c]
        assert result.rms_px[c] < 1.0
    assert result.observations == [4, 4, 4, 4]


def test_a_sensor_that_never_sees_the_board_is_named() -> None:
    placements, seen_by = _ring_placements()
    observations = _observations(placements[:1], seen_by[:1])  # only k0 and k1
    with pytest.raises(CalibrationError, match="board not found by k2, k3"):
        calibrate_board(
            observations,
            [c.rgb for c in RIG],
            board_corners_m(SPEC),
            RIG[0].world_from_sensor,
            NAMES,
        )


def test_an_image_without_a_board_gives_no_view() -> None:
    assert detect_board(np.full((480, 640, 3), 110, np.uint8), SPEC) is None


def _board_recording(rec: Path, depth_scale: float = 1.0) -> int:
    """The eight placements as a kinectd recording: every sensor's RGB each time (the board
    painted where it is seen) and its depth of the board (scaled by ``depth_scale``, 1 = a
    true depth). Returns the frames each placement is held for."""
    placements, seen_by = _ring_placements()
    image = board_image(SPEC, PX_PER_M)
    hold = 3  # frames (at 30 fps) the board is held still in each placement
    with RecordingWriter(rec, metadata={"sensors": ",".join(NAMES)}) as writer:
        for k, (board, cameras) in enumerate(zip(placements, seen_by, strict=True)):
            images, depths = [], []
            for c, cal in enumerate(RIG):
                rgb = np.full((480, 640, 3), 110, np.uint8)
                depth = np.zeros((480, 640), np.uint16)
                if c in cameras:
                    world_from_rgb = cal.world_from_sensor @ invert_rigid(cal.rgb_from_depth)
                    rgb = paint_board(rgb, image, PX_PER_M, cal.rgb, world_from_rgb, board)
                    depth = board_depth_mm(cal.depth, cal.world_from_sensor, board, SPEC.size_m)
                    depth = np.rint(depth * depth_scale).astype(np.uint16)
                images.append(rgb)
                depths.append(depth)
            for i in range(hold):
                n = k * hold + i
                for c, cal in enumerate(RIG):
                    stamp_ns = 10**9 + n * 33_333_333 + c * 1_000_000
                    frame = FrameMessage(
                        sensor=NAMES[c],
                        seq=n,
                        frame_index=n,
                        device_ts_us=stamp_ns // 1000,
                        host_ts_ns=stamp_ns,
                        wall_ts_ns=stamp_ns,
                        joints_m=np.full((20, 3), np.nan, np.float32),
                        states=np.zeros(20, np.uint8),
                        calibration=cal,
                        skeleton_valid=False,
                        rgb=images[c],
                        depth_mm=depths[c],
                    )
                    writer.write(encode_frame(frame), stamp_ns)
    return hold


def test_cli_calibrates_from_a_recording_of_the_board(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``kinectd calibrate board`` on a recording of the placements writes a config near the
    rig, and each sensor's depth, registered to RGB, agrees with where RGB puts the corners."""
    rec = tmp_path / "board.mcap"
    hold = _board_recording(rec)
    out = tmp_path / "calibrated.toml"
    assert main(["calibrate", "board", str(rec), "--out", str(out), "--every", str(hold)]) == 0
    printed = capsys.readouterr().out
    offsets_mm = [float(x) for x in re.findall(r"corners (\d+) mm off", printed)]
    assert len(offsets_mm) == 4
    assert max(offsets_mm) <= 10  # depth quantisation and the registration's pixel rounding
    assert "check the warnings" not in printed
    calibrated = load_config(out)
    for was, now in zip(Config().sensors, calibrated.sensors, strict=True):
        truth, got = was.calibration().world_from_sensor, now.calibration().world_from_sensor
        r = got[:3, :3].T @ truth[:3, :3]
        assert np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))) < 0.5
        assert np.linalg.norm(got[:3, 3] - truth[:3, 3]) < 0.01


def test_a_depth_that_disagrees_with_rgb_is_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    rec = tmp_path / "board.mcap"
    hold = _board_recording(rec, depth_scale=1.04)  # 4 % too far: ~10 cm at 2.5 m
    out = tmp_path / "calibrated.toml"
    assert main(["calibrate", "board", str(rec), "--out", str(out), "--every", str(hold)]) == 0
    assert "its depth puts the board" in caplog.text
    assert "check its rgb_from_depth" in caplog.text


def test_the_printed_board_is_detected(tmp_path: Path) -> None:
    from PIL import Image

    png = tmp_path / "board.png"
    assert main(["calibrate", "board", "--print", str(png), "--px-per-m", "500"]) == 0
    grey = np.asarray(Image.open(png))
    rgb = np.pad(
        np.repeat(grey[:, :, None], 3, axis=2), ((40, 40), (40, 40), (0, 0)), constant_values=255
    )
    view = detect_board(rgb, SPEC)
    assert view is not None
    assert len(view.ids) == (SPEC.squares_x - 1) * (SPEC.squares_y - 1)
