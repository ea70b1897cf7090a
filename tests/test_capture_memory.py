"""A stalled subscriber on a capture endpoint pins at most a few frames in the capture
process: the capture's PUB socket (capture_publisher, as ``kinectd capture`` makes it) queues
CAPTURE_HWM messages for it and drops the rest. Real TCP on loopback, full-size images (on
depth.<sensor> / rgb.<sensor> since protocol 1.3, which this subscriber takes in too).

bench/stalled_subscriber.py measures the RSS of a real ``kinectd capture`` process this way.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from kinectd.clock import ManualClock
from kinectd.drivers.base import Capabilities, DriverFrame
from kinectd.protocol.codec import decode
from kinectd.services.capture import CAPTURE_HWM, CaptureService, capture_publisher
from kinectd.sim.rig import ring_rig
from kinectd.transport import Transport

CAL = ring_rig(1)[0]
FRAMES = 150  # x 1.5 MB: 225 MB if nothing were dropped
FRAME_BYTES = 640 * 480 * 2 + 640 * 480 * 3


class _Burst:
    """A driver that delivers ``count`` full 640 x 480 depth + RGB frames at once."""

    def __init__(self, count: int) -> None:
        self._left = count
        self._depth = np.full((480, 640), 1500, np.uint16)
        self._rgb = np.zeros((480, 640, 3), np.uint8)
        self._index = 0

    @property
    def capabilities(self) -> Capabilities:
        return Capabilities(depth=True, rgb=True, skeleton=False)

    @property
    def finished(self) -> bool:
        return self._left == 0

    def read(self, timeout_s: float) -> DriverFrame | None:
        if self._left == 0:
            return None
        self._left -= 1
        self._index += 1
        return DriverFrame(self._index * 33_333, self._index, self._depth, self._rgb)

    def close(self) -> None:
        pass


def _rss_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS in /proc/self/status")


def test_a_stalled_subscriber_pins_at_most_capture_hwm_frames(tmp_path: Path) -> None:
    transport = Transport()
    try:
        publisher = capture_publisher(transport, "tcp://127.0.0.1:*")
        endpoint = publisher.endpoint
        # Never reads while the capture runs: its own queue (1) and kernel buffer (64 KiB)
        # hold next to nothing, so the frames pile up on the capture's side.
        stalled = transport.subscriber(
            [endpoint],
            topics=["frame.", "depth.", "rgb.", "probe."],
            hwm=1,
            kernel_buffer_bytes=65536,
        )
        deadline = time.monotonic() + 10.0
        while stalled.recv(timeout_s=0.05) is None:  # subscribed once a probe arrives
            assert time.monotonic() < deadline, "the subscription never reached the capture"
            publisher.send([b"probe.x", b"{}"])
        while stalled.recv(timeout_s=0.2) is not None:  # the probes queued meanwhile
            pass
        service = CaptureService("k0", CAL, lambda: _Burst(FRAMES), publisher, ManualClock())
        rss_before = _rss_bytes()
        service.run(should_stop=lambda: False)  # returns when the burst is out
        pinned = _rss_bytes() - rss_before
        assert service.stats.frames == FRAMES
        queued = []
        while (parts := stalled.recv(timeout_s=1.0)) is not None:
            envelope = decode(parts)
            if envelope.topic.startswith("depth."):  # the 0.6 MB messages that pin memory
                queued.append(int(envelope.header["seq"]))
    finally:
        transport.close()
    # Queued for it: the capture's queue (CAPTURE_HWM), its own (1) and the few in ZeroMQ's
    # I/O threads (one each side: 7 in all here); every later frame was dropped for it.
    # ZeroMQ's usual HWM of 100 kept 99 of them.
    assert 0 < len(queued) <= CAPTURE_HWM + 5, queued
    # In order, and mostly the oldest: which few of the later ones ZeroMQ's I/O thread still
    # slips into a freed place is its own timing (a loaded machine saw 0, 1, 2, 4, 5, ...).
    assert queued == sorted(set(queued)), queued
    # 150 frames went out: ~10 MB stayed pinned here (7 frames), 151 MB with an HWM of 100.
    # Generous: 20 frames.
    assert pinned < 20 * FRAME_BYTES, pinned / 1e6
