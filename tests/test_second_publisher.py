"""A spoofed publisher: frames of one sensor from two publishers are detected (their seq
streams interleave), warned about once and counted in status.fusion; a socket bound without
CURVE where other hosts can reach it is warned about at start-up."""

from __future__ import annotations

import dataclasses
import functools
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fusion_rig import Rig, make_rig, set_time_ns, simulated_sets
from kinectd.protocol.messages import FrameMessage, encode_frame
from kinectd.protocol.sources import MAX_SEQ_GAP, SourceTracker
from kinectd.transport import Transport

MS = 1_000_000


@pytest.fixture(scope="module")
def frame_sets(tmp_path_factory: pytest.TempPathFactory) -> list[list[FrameMessage]]:
    return simulated_sets(tmp_path_factory.mktemp("spoof"))


def test_one_publisher_its_gaps_and_its_restarts_are_one_source() -> None:
    tracker = SourceTracker()
    t = 0
    flagged = []
    for seq in [*range(100, 110), 110 + MAX_SEQ_GAP, 111 + MAX_SEQ_GAP]:  # lost frames
        t += 33 * MS
        flagged.append(tracker.observe("k0", seq, t))
    t += 2000 * MS  # the process died and was restarted: seq from 0 again
    for seq in range(0, 500):
        t += 33 * MS
        flagged.append(tracker.observe("k0", seq, t))
    assert not any(flagged)
    assert tracker.switches("k0") == 0


def test_interleaved_or_repeated_seq_streams_are_two_publishers() -> None:
    tracker = SourceTracker()
    t = 0
    genuine, spoofed = iter(range(1000, 1100)), iter(range(5, 105))
    flagged = []
    for i in range(40):
        t += 16 * MS
        flagged.append(tracker.observe("k0", next(genuine if i % 2 else spoofed), t))
        flagged.append(tracker.observe("k1", 200 + i, t))  # k1 is fine meanwhile
    assert flagged[0] is False  # the first frame of each is just a start
    assert tracker.switches("k0") >= 35
    assert tracker.switches("k1") == 0
    twin = SourceTracker()  # a second publisher in step with the first: the same seqs
    assert [twin.observe("k0", seq, i * MS) for i, seq in enumerate([7, 7, 8, 8])] == [
        False,
        True,
        False,
        True,
    ]


def _k0_frames_above(rig: Rig, count: int) -> bool:
    return int(rig.service.status()["sensors"]["k0"]["frames"]) > count


def _fused_above(rig: Rig, count: int) -> bool:
    return rig.service.sets_fused > count


def test_a_second_publisher_of_k0_is_warned_about_once_and_counted(
    frame_sets: list[list[FrameMessage]],
    transport: Transport,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Real seam: the worker subscribes to two endpoints (as it does to every capture's);
    the genuine captures publish on one, a spoofer publishes frame.k0 on the other."""
    caplog.set_level(logging.WARNING, logger="kinectd.services.fusion")
    rig = make_rig(transport, tmp_path, publishers=2)
    genuine, spoofer = rig.publishers
    n = 12
    for k in range(n):
        frames = [rig.stamp(f, k, i) for i, f in enumerate(frame_sets[k % len(frame_sets)])]
        before = rig.service.sets_fused
        if k >= 4:  # the spoofer joins: its own process, its own seq counter
            fake = dataclasses.replace(frames[0], seq=k - 4, host_ts_ns=frames[0].host_ts_ns + MS)
            spoofer.send(encode_frame(fake))
            # Its frame arrives first, so that the two streams interleave for certain.
            seen = k + (k - 4)  # k0 frames so far: the genuine k, the spoofer's k - 4
            rig.serve_until(functools.partial(_k0_frames_above, rig, seen))
        for f in frames:
            genuine.send(encode_frame(dataclasses.replace(f, seq=500 + k)))
        # Past the set's wait, and on the frames' time line (sets are 100 ms apart: a clock
        # left behind would see later frames as stamped in the future and drop them).
        rig.clock.advance((set_time_ns(k) + 60 * MS - rig.clock.monotonic_ns()) / 1e9)
        rig.serve_until(functools.partial(_fused_above, rig, before))
    assert rig.service.sets_fused == n  # the spoofer costs no set
    status = rig.service.status()
    assert status["sensors"]["k0"]["frames"] == n + (n - 4)
    counted = status["second_publishers"]
    assert counted["k0"] >= n - 4 - 1  # every switch between the streams after the first
    assert {name: counted[name] for name in ("k1", "k2", "k3")} == {"k1": 0, "k2": 0, "k3": 0}
    warnings = [r.getMessage() for r in caplog.records if "two publishers" in r.getMessage()]
    assert len(warnings) == 1  # once, not per frame
    assert warnings[0].startswith("frame.k0 comes from two publishers at once")


def test_before_the_spoofer_nothing_is_counted(
    frame_sets: list[list[FrameMessage]], transport: Transport, tmp_path: Path
) -> None:
    rig = make_rig(transport, tmp_path)
    for k in range(5):
        frames = [rig.stamp(f, k, i) for i, f in enumerate(frame_sets[k])]
        rig.send_set([encode_frame(dataclasses.replace(f, seq=k)) for f in frames], k)
    assert rig.service.status()["second_publishers"] == {"k0": 0, "k1": 0, "k2": 0, "k3": 0}


BIND = """
import logging, sys
logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(message)s")
from kinectd.transport import Transport
t = Transport()
for endpoint in sys.argv[1:]:
    t.publisher(endpoint)
t.close()
"""


def _bind_in_own_network(*endpoints: str) -> str:
    """Bind ``endpoints`` in a new network namespace (only its own loopback: nothing is
    exposed to the real network); the warnings logged."""
    unshare = shutil.which("unshare")
    if unshare is None:
        pytest.skip("needs unshare (util-linux) for a private network namespace")
    probe = subprocess.run([unshare, "-rn", "true"], capture_output=True, check=False)
    if probe.returncode != 0:
        pytest.skip(f"cannot create a network namespace here: {probe.stderr.decode().strip()}")
    done = subprocess.run(
        [unshare, "-rn", sys.executable, "-c", BIND, *endpoints],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return done.stderr


def test_binding_where_other_hosts_reach_without_curve_is_warned_about() -> None:
    log = _bind_in_own_network("tcp://*:5560", "tcp://0.0.0.0:5561", "tcp://127.0.0.1:5562")
    lines = log.strip().splitlines()
    assert len(lines) == 2, log
    assert lines[0].startswith("tcp://*:5560: bound without CURVE on an interface other hosts")
    assert lines[1].startswith("tcp://0.0.0.0:5561: bound without CURVE")
    assert "[security] curve = true" in lines[0]


def test_loopback_and_ipc_binds_are_not_warned_about(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="kinectd.transport")
    t = Transport()
    try:
        t.publisher("tcp://127.0.0.1:*")
        t.xpublisher(f"ipc://{tmp_path}/s", hwm=10)
        t.replier("tcp://127.0.0.1:*")
    finally:
        t.close()
    assert "without CURVE" not in caplog.text
