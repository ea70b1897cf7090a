"""Nothing lost (issue 16): a live pipeline of real processes (``kinectd run`` replaying a
simulated take, two sensors, the fusion worker) recorded by ``kinectd record --frames`` and
by ``kinectd record`` without it. The --frames recording holds depth.<sensor> and
rgb.<sensor>, the other only compact frames. ``kinectd fuse`` of the --frames recording gives
exactly the skeletons of the same captures as pre-1.3 full frames, and the captures'
features alone fuse as their images would.

``kinectd fuse --sets live`` of the plain recording rebuilds the live worker's own sets (from
its skeleton.unified) and gives exactly the skeletons the worker published. Matching the
frames anew (the default) is not compared with the live skeletons: on a loaded machine the
live matcher forms other sets (frames skipped or late), and the fusion's state (bone
lengths, solver) carries each difference into the later sets."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from kinectd.cli import main
from kinectd.config import Config, ring_sensors
from kinectd.config_dump import dump_config
from kinectd.fusion.params import FacingDetector, NormalCloud
from kinectd.offline.fuse import FuseRequest, SetSource, run_fuse
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.codec import decode
from kinectd.protocol.joining import FrameJoiner
from kinectd.protocol.messages import (
    FrameMessage,
    SkeletonMessage,
    encode_frame,
    skeleton_from_envelope,
)
from kinectd.recording.frames import recorded_frames
from kinectd.recording.mcap_file import Compression, RecordingWriter, read_recording, summarize
from kinectd.services.run import replaying

pytestmark = pytest.mark.realtime  # a live pipeline against the wall clock

SENSORS = ["k0", "k1"]


@dataclass(frozen=True)
class Session:
    config: Config
    frames: Path  # kinectd record --frames
    compact: Path  # kinectd record
    log: Path


def _record(config: Path, out: Path, log: Path, *extra: str) -> subprocess.Popen[bytes]:
    command = [sys.executable, "-m", "kinectd", "record", "--config", str(config)]
    return subprocess.Popen(
        [*command, "--out", str(out), "--compression", "lz4", *extra],
        stdout=subprocess.DEVNULL,
        stderr=log.open("ab"),
    )


def _wait_open(process: subprocess.Popen[bytes], path: Path, timeout_s: float = 60.0) -> None:
    """The recorder opens its file once it has subscribed."""
    end = time.monotonic() + timeout_s
    while not path.exists():
        assert process.poll() is None, f"the recorder of {path} exited"
        assert time.monotonic() < end, f"{path} not opened within {timeout_s:g} s"
        time.sleep(0.05)


def _stop(process: subprocess.Popen[bytes]) -> int:
    process.send_signal(signal.SIGTERM)
    return process.wait(timeout=60)


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Session:
    folder = tmp_path_factory.mktemp("frames")
    take = folder / "take.mcap"
    run_simulate(
        SimulateRequest(
            "builtin:walk_circle",
            take,
            seconds=2.0,
            sensors=2,
            seed=4,
            compression=Compression.LZ4,
        ),
        Config(),
    )
    base = replace(Config(), sensors=ring_sensors(2))
    # The geometric facing test: no face detector to load in three processes.
    fusion = replace(
        base.fusion, facing=replace(base.fusion.facing, detector=FacingDetector.GEOMETRIC)
    )
    # One take for both: their replays share its time origin, so their frames pair up.
    cfg = replaying(replace(base, fusion=fusion), folder, dict.fromkeys(SENSORS, take))
    config_path = folder / "pipeline.toml"
    config_path.write_text(dump_config(cfg))
    log = folder / "run.log"
    frames, compact = folder / "frames.mcap", folder / "compact.mcap"
    recorders = [
        _record(config_path, frames, log, "--frames"),
        _record(config_path, compact, log),
    ]
    _wait_open(recorders[0], frames)
    _wait_open(recorders[1], compact)
    with log.open("ab") as log_file:
        run = subprocess.Popen(
            # The takes start 10 s on: on a loaded machine every process (the worker last) can
            # take seconds to start, and the recorders must be connected to it before its
            # first skeleton for the live sets to be rebuilt from the start.
            [
                *(sys.executable, "-m", "kinectd", "run", "--config", str(config_path)),
                *("--once", "--start-delay-s", "10"),
            ],
            stderr=log_file,
        )
    try:
        # The captures play the take once and exit; the fusion worker runs on.
        end = time.monotonic() + 120.0
        while not all(f"capture.{s}: finished" in log.read_text() for s in SENSORS):
            assert run.poll() is None, log.read_text()
            assert time.monotonic() < end, log.read_text()
            time.sleep(0.1)
    finally:
        code = _stop(run)
        codes = [_stop(r) for r in recorders]
    assert code == 0, log.read_text()
    assert codes == [0, 0], log.read_text()
    return Session(cfg, frames, compact, log)


def test_record_frames_records_the_image_topics_and_plain_record_does_not(
    session: Session,
) -> None:
    with_images = {t.topic: t.messages for t in summarize(session.frames).topics}
    without = {t.topic: t.messages for t in summarize(session.compact).topics}
    for sensor in SENSORS:
        recorded = with_images[f"frame.{sensor}"]
        assert recorded >= 20, with_images
        # Every frame's images, but those the capture sent before the recorder's
        # subscription to them had reached it (a few at the start).
        assert with_images.get(f"depth.{sensor}", 0) >= recorded - 5, with_images
        assert with_images.get(f"rgb.{sensor}", 0) >= recorded - 5, with_images
        assert f"depth.{sensor}" not in without
        assert f"rgb.{sensor}" not in without
        assert without[f"frame.{sensor}"] >= 20
    assert without["skeleton.unified"] >= 20
    frames = list(recorded_frames(session.frames))
    assert all(f.features is not None for f in frames)
    # The images found their frames (but the few whose frame the recorder lost).
    images = sum(with_images[f"{kind}.{s}"] for kind in ("depth", "rgb") for s in SENSORS)
    joined = sum((f.depth_mm is not None) + (f.rgb is not None) for f in frames)
    assert joined >= 0.95 * images, (joined, images)
    compact = list(recorded_frames(session.compact))
    assert compact
    assert all(f.depth_mm is None and f.features is not None for f in compact)


def _by_members(path: Path) -> dict[tuple[tuple[str, int], ...], SkeletonMessage]:
    out = {}
    for rec in read_recording(path, topics=["skeleton.unified"]):
        message = skeleton_from_envelope(decode(rec.parts))
        out[tuple(sorted((f.sensor, f.seq) for f in message.fused))] = message
    return out


def _rewrite(
    session: Path,
    out: Path,
    change: Callable[[FrameMessage], FrameMessage],
    *,
    with_images_only: bool = True,
) -> None:
    """``session``'s frames (joined to their images), changed, as frame.<sensor> messages
    at their log times, with its calibration messages: one message per capture. Frames
    without depth (sent before the recorder's subscription to the images reached their
    capture) are left out: the two sides of a comparison then see the same captures."""
    with RecordingWriter(out) as writer:
        joiner = FrameJoiner()
        topics = ["frame.", "depth.", "rgb.", "calibration."]
        for rec in read_recording(session, topics=topics):
            if rec.topic.startswith("calibration."):
                writer.write(rec.parts, rec.log_time_ns)
                continue
            frame = joiner.push(decode(rec.parts))
            if frame is not None and (frame.depth_mm is not None or not with_images_only):
                writer.write(encode_frame(change(frame)), rec.log_time_ns)


def _fused(recording: Path, out: Path, cloud: NormalCloud, session: Session) -> list[np.ndarray]:
    fusion = session.config.fusion
    params = replace(fusion, normals=replace(fusion.normals, cloud=cloud))
    run_fuse(FuseRequest(recording, out, params, baselines=False), None)
    skeletons = sorted(_by_members(out).items())
    assert len(skeletons) >= 20
    return [m.skeleton.positions_m for _, m in skeletons]


def test_a_frames_recording_fuses_as_full_frames_of_an_old_capture_would(
    session: Session, tmp_path: Path
) -> None:
    """Merged normals: the --frames recording (compact frames + depth./rgb.) fuses to
    exactly the skeletons of the same captures written as pre-1.3 full frames."""
    old = tmp_path / "old.mcap"
    _rewrite(session.frames, old, lambda f: replace(f, features=None), with_images_only=False)
    new = _fused(session.frames, tmp_path / "new-fused.mcap", NormalCloud.MERGED, session)
    full = _fused(old, tmp_path / "old-fused.mcap", NormalCloud.MERGED, session)
    assert len(new) == len(full)
    for a, b in zip(new, full, strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_features_a_live_capture_sent_fuse_as_its_images_would(
    session: Session, tmp_path: Path
) -> None:
    """Own-cloud normals: the live captures' compact frames alone (their features, no
    images) fuse to the skeletons that the fusion computes from the same captures' images."""
    compact, old = tmp_path / "compact.mcap", tmp_path / "old.mcap"
    _rewrite(session.frames, compact, FrameMessage.without_images)
    _rewrite(session.frames, old, lambda f: replace(f, features=None))
    edge = _fused(compact, tmp_path / "compact-fused.mcap", NormalCloud.OWN, session)
    full = _fused(old, tmp_path / "old-fused.mcap", NormalCloud.OWN, session)
    assert len(edge) == len(full)
    worst = max(float(np.nanmax(np.abs(a - b))) for a, b in zip(edge, full, strict=True))
    assert worst < 1e-4, worst  # metres: float32 normals on the wire


def test_the_live_workers_sets_fuse_offline_to_exactly_the_skeletons_it_published(
    session: Session, tmp_path: Path
) -> None:
    live = _by_members(session.compact)
    request = FuseRequest(
        session.compact,
        tmp_path / "live-fused.mcap",
        session.config.fusion,
        baselines=False,
        sets=SetSource.LIVE,
    )
    result = run_fuse(request, None)
    stats, comparison = result.live_sets, result.live_comparison
    assert stats is not None
    assert comparison is not None
    # The recorders subscribed before the captures began: the worker's first set is in.
    assert stats.first_seq == 0
    assert stats.incomplete == 0
    assert comparison.compared == stats.sets == len(live) >= 20
    assert comparison.equal == comparison.compared, comparison
    offline = _by_members(request.out)
    assert offline.keys() == live.keys()
    for members, message in live.items():
        np.testing.assert_array_equal(
            offline[members].skeleton.positions_m, message.skeleton.positions_m
        )


def test_fuse_sets_live_says_how_many_skeletons_equal_the_live_ones(
    session: Session, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "pipeline.toml"
    config.write_text(dump_config(session.config))
    out = tmp_path / "cli-fused.mcap"
    args = ["fuse", str(session.compact), "--out", str(out), "--sets", "live", "--no-baselines"]
    assert main([*args, "--config", str(config)]) == 0
    live = len(_by_members(session.compact))
    assert f"{live} of {live} skeletons equal the live ones" in capsys.readouterr().out
