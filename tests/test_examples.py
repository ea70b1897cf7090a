"""examples/ run: the kinectd-free recording reader follows docs/recording.md to the byte."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from kinectd.config import Config
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.codec import decode
from kinectd.recording.mcap_file import read_recording

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_reader_without_kinectd_decodes_every_frame(tmp_path: Path) -> None:
    rec = tmp_path / "r.mcap"
    run_simulate(
        SimulateRequest("builtin:walk_circle", rec, seconds=0.5, sensors=2, with_rgb=False),
        Config(),
    )
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / "read_recording_without_kinectd.py"), str(rec)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    expected = []
    for r in read_recording(rec, topics=["frame."]):
        env = decode(r.parts)
        depth = env.arrays["depth_mm"]
        near = int(depth[depth > 0].min()) if (depth > 0).any() else 0
        expected.append(
            f"{r.topic} seq={env.header['seq']} device_ts_us={env.header['device_ts_us']} "
            f"joints=(20, 3) nearest_mm={near}"
        )
    assert lines == expected
