"""Health of a real fusion worker over real ZeroMQ sockets (ipc under tmp) and a real unix
datagram socket as systemd's NOTIFY_SOCKET; ``kinectd ctl status`` through the real CLI.

Frames come from a short simulated take, re-stamped on a ManualClock, so the health window
(3 s) fills in manual time while the sockets are real: no sleeps, no wall-time asserts.
"""

from __future__ import annotations

import dataclasses
import json
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from fusion_rig import geometric_params, rig_matcher, simulated_sets
from kinectd.clock import ManualClock
from kinectd.fusion.fuser import Fuser
from kinectd.protocol.messages import FrameMessage, encode_frame
from kinectd.services.fusion import FusionService, FusionServiceParams
from kinectd.systemd import Notifier
from kinectd.transport import Publisher, Transport
from sdnotify import notify_socket

SENSORS = ("k0", "k1", "k2", "k3")
PERIOD_NS = 33_333_333
T0 = 10**12


@pytest.fixture(scope="module")
def takes(tmp_path_factory: pytest.TempPathFactory) -> list[list[FrameMessage]]:
    """1.5 s of 4 simulated sensors as sets of 4 (no images), played forth and back so that a
    longer run never jumps from the take's end to its start."""
    sets = simulated_sets(tmp_path_factory.mktemp("health"), 1.5, with_depth=False)
    return sets + sets[-2:0:-1]


class _FailingAfter(Fuser):
    """A fusion that breaks after ``good`` sets (a worker whose fusion goes wrong mid-run)."""

    good = 45

    def step(self, frames: Any) -> Any:
        if self.good <= 0:
            raise ValueError("broken on purpose")
        self.good -= 1
        return super().step(frames)


@dataclasses.dataclass
class Rig:
    service: FusionService
    clock: ManualClock
    frames_out: Publisher
    control_endpoint: str
    notify: socket.socket
    sent: int = 0
    notified: list[str] = dataclasses.field(default_factory=list)  # NOTIFY_SOCKET datagrams

    def step(self) -> None:
        self.service.step()
        # Read as systemd does: a unix datagram queue holds only ~10 (net.unix.max_dgram_qlen).
        while True:
            try:
                self.notified.append(self.notify.recv(4096).decode())
            except BlockingIOError:
                return

    def serve_until(self, done: Callable[[], bool], timeout_s: float = 10.0) -> None:
        end = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > end:
                raise AssertionError("the fusion worker did not get there in time")
            self.step()

    def frames_taken(self) -> int:
        return sum(s["frames"] for s in self.service.status()["sensors"].values())

    def play(self, takes: list[list[FrameMessage]], seconds: float, every: dict[str, int]) -> None:
        """Sets at 30 Hz for ``seconds`` of manual time; sensor s only every ``every[s]``."""
        start = round((self.clock.monotonic_ns() - T0) / PERIOD_NS) + 1
        for k in range(start, start + round(seconds * 1e9 / PERIOD_NS)):
            base_ns = T0 + k * PERIOD_NS
            for i, f in enumerate(takes[k % len(takes)]):
                if k % every.get(f.sensor, 1) == 0:
                    stamped = dataclasses.replace(f, host_ts_ns=base_ns + i * 1_000_000, seq=k)
                    self.frames_out.send(encode_frame(stamped))
                    self.sent += 1
            # The set's last frame (stamped base + 3 ms) arrives 2 ms after its stamp.
            self.clock.advance((base_ns + 5_000_000 - self.clock.monotonic_ns()) / 1e9)
            self.serve_until(lambda: self.frames_taken() == self.sent)
        # The matcher's last deadlines pass: the last sets go out.
        self.clock.advance(0.1)
        self.step()


@pytest.fixture
def rig(transport: Transport, tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Rig]:
    clock = ManualClock(start_ns=T0)
    frames_out = transport.publisher(f"ipc://{tmp_path}/frames")
    inbox = transport.subscriber([f"ipc://{tmp_path}/frames"], topics=["frame."])
    outbox = transport.xpublisher(f"ipc://{tmp_path}/skeletons", hwm=30)
    control = transport.replier(f"ipc://{tmp_path}/control")
    notify, notify_path = notify_socket(tmp_path)
    notify.setblocking(False)
    params = geometric_params()
    fuser = _FailingAfter(params) if getattr(request, "param", "") == "breaks" else Fuser(params)
    notifier = Notifier(notify_path)
    service = FusionService(
        fuser,
        FusionServiceParams(matcher=rig_matcher(), watchdog_interval_s=0.01),
        inbox,
        outbox,
        clock,
        control=control,
        notifier=notifier,
    )
    rig = Rig(service, clock, frames_out, f"ipc://{tmp_path}/control", notify)
    # Handshake: the inbox's subscription has reached the publisher once a probe arrives
    # (an undecodable frame: dropped and counted, no frame of any sensor).
    end = time.monotonic() + 10.0
    while not service.bad_messages:
        assert time.monotonic() < end, "the inbox never subscribed"
        frames_out.send([b"frame.k0", b"\xc1 handshake"])
        rig.step()
    try:
        yield rig
    finally:
        notifier.close()
        notify.close()


def test_a_worker_at_full_rate_is_healthy(rig: Rig, takes: list[list[FrameMessage]]) -> None:
    rig.play(takes, 4.0, every={})
    status = rig.service.status()
    assert (status["healthy"], status["reasons"]) == (True, [])
    assert status["health"]["skeletons_per_s"] == pytest.approx(30.0, abs=1.0)
    assert status["health"]["complete_share"] == 1.0
    assert status["health"]["jumps"] == 0
    sent = rig.notified
    assert sent[-1] == "WATCHDOG=1" or "WATCHDOG=1" in sent[-5:]
    assert any(d.startswith("STATUS=fusion: 4/4 sensors") and d.endswith("; healthy") for d in sent)


def test_a_slow_sensor_makes_the_worker_unhealthy_naming_it(
    rig: Rig, takes: list[list[FrameMessage]]
) -> None:
    rig.play(takes, 4.0, every={"k3": 4})  # k3 at 7.5 fps, three of four sets without it
    status = rig.service.status()
    assert status["healthy"] is False
    k3 = [r for r in status["reasons"] if r.startswith("k3 at ")]
    assert len(k3) == 1, status["reasons"]
    assert k3[0].endswith(" fps, below half of 30 Hz")
    assert status["sensors"]["k3"]["fps"] == pytest.approx(7.5, abs=0.5)
    # k3 is in at most one set of four: its frames come 133 ms apart, so between them it
    # counts as absent (absent_after_ns, 100 ms) and a set may leave before its frame.
    complete = [r for r in status["reasons"] if r.startswith("complete sets ")]
    assert len(complete) == 1, status["reasons"]
    assert int(complete[0].split()[2].rstrip("%")) <= 25, complete
    assert not any(r.startswith(("k0", "k1", "k2")) for r in status["reasons"])
    # Upstream: the watchdog is still fed while STATUS= says why it is unhealthy.
    assert status["health"]["feeds_watchdog"] is True
    sent = rig.notified
    first_bad = next(i for i, d in enumerate(sent) if "UNHEALTHY: " in d)
    assert "k3 at " in sent[first_bad]
    assert "WATCHDOG=1" in sent[first_bad:]


@pytest.mark.parametrize("rig", ["breaks"], indirect=True)
def test_a_worker_that_stops_fusing_mid_run_stops_feeding_the_watchdog(
    rig: Rig, takes: list[list[FrameMessage]]
) -> None:
    rig.play(takes, 1.5, every={})  # 45 sets fused
    assert rig.service.sets_fused == 45
    rig.play(takes, 3.0, every={})  # frames keep coming, every set fails
    status = rig.service.status()
    assert status["healthy"] is False
    assert any(r.startswith("frames arriving but no skeleton for ") for r in status["reasons"])
    assert status["health"]["feeds_watchdog"] is False
    sent = rig.notified
    assert "WATCHDOG=1" in sent[:-50]  # fed while it fused
    first_worker_fault = next(i for i, d in enumerate(sent) if "no skeleton for" in d)
    assert "WATCHDOG=1" not in sent[first_worker_fault:]


def _ctl(rig: Rig, *words: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "kinectd", "ctl", "--endpoint", rig.control_endpoint, *words],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_ctl_status_prints_a_summary_and_json_on_request(
    rig: Rig, takes: list[list[FrameMessage]]
) -> None:
    rig.play(takes, 4.0, every={"k3": 4})
    stop = threading.Event()
    thread = threading.Thread(target=rig.service.run, args=(stop.is_set,))
    thread.start()
    try:
        summary = _ctl(rig, "status")
        raw = _ctl(rig, "status", "--json")
        other = _ctl(rig, "time")
    finally:
        stop.set()
        thread.join(timeout=10)
    assert summary.returncode == 0, summary.stderr
    lines = summary.stdout.splitlines()
    assert lines[0] == "fusion: UNHEALTHY"
    assert any(line.startswith("  - k3 at ") for line in lines), summary.stdout
    assert any(line.startswith("  - complete sets ") for line in lines)
    row = next(line for line in lines if line.startswith("  k3 "))
    assert re.fullmatch(r"  k3 +\d+\.\d fps, \d+ frames, \d+ dropped, seen .*", row), row
    assert any(line.startswith("sets:          ") and " fused, " in line for line in lines)
    assert any(line.startswith("skeletons:     ") and "/s" in line for line in lines)
    assert any(
        line.startswith("latency:       p50 ") and "(budget 100 ms)" in line for line in lines
    )
    assert "subscriptions: 0" in lines
    assert "recording:     none" in lines
    assert any(line.startswith("bad messages:  1 (") for line in lines)  # the handshake
    assert raw.returncode == 0, raw.stderr
    status = json.loads(raw.stdout)["status"]
    assert status["healthy"] is False
    assert [f"  - {r}" for r in status["reasons"]] == lines[1 : 1 + len(status["reasons"])]
    assert other.returncode == 0, other.stderr
    assert json.loads(other.stdout)["monotonic_ns"] == rig.clock.monotonic_ns()


def test_the_summary_of_a_reply_without_health_keys_still_prints() -> None:
    from kinectd.status_summary import fusion_summary

    text = fusion_summary({"healthy": False, "sets_fused": 3, "complete_sets": 1})
    assert text.splitlines()[0] == "fusion: UNHEALTHY"
    assert "sets:          3 fused, 1 complete (33 %)" in text
    assert "bad messages:  none" in text
