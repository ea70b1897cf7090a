"""A live ``kinectd run`` pipeline under test, and what the reliability benches read from it.

Shared by bench/soak.py, bench/overload.py and bench/faults.py:

- :func:`rig_config`: a config.toml of N sensors on the default ring with every socket on a
  free loopback TCP port (other pipelines on this machine keep the default ports), either
  replaying a simulated take (:attr:`RigDriver.REPLAY`, as ``kinectd demo`` does; the take is
  simulated once and kept under bench-out/takes/) or simulating live in each capture process
  (:attr:`RigDriver.SIM`: rendering 640x480 depth + RGB costs more than a frame period, so
  four of them on two cores publish a few frames per second, not 30);
- :class:`Pipeline`: ``python -m kinectd run --config ...`` as a subprocess in its own
  process group (dying with the bench), stopped with SIGTERM and then, whatever happened,
  SIGKILL of the whole group, checked empty afterwards (no process left behind);
- :func:`process_tree` / :func:`rss_mb`: the pipeline's processes by role (supervisor,
  capture.k0, ..., fusion) from /proc and their resident memory;
- :class:`BusProbe`: one ZeroMQ SUB socket on the fusion worker's XPUB endpoint, subscribed
  to ``skeleton.unified`` and ``status.fusion``, each message stamped on arrival with this
  host's monotonic clock (the pipeline stamps captures on the same clock).
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

from kinectd.config import Config, SensorDriver, ring_sensors
from kinectd.config_dump import dump_config
from kinectd.offline.simulate import SimulateRequest, run_simulate, split_paths
from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.messages import UNIFIED_TOPIC, SkeletonMessage, skeleton_from_envelope
from kinectd.recording.mcap_file import Compression
from kinectd.services.supervisor import die_with_parent
from kinectd.transport import Transport

STATUS_TOPIC = "status.fusion"
# Our own SUB queue: deep enough that this process never loses a message the fusion worker
# sent (the worker's per-subscriber HWM, [service] subscriber_hwm, is what a slow reader hits).
PROBE_HWM = 100_000
STOP_TIMEOUT_S = 20.0  # SIGTERM -> the supervisor's own stop (5 s) and its children's exit


def free_tcp_port() -> int:
    """A loopback port nobody listens on now (the OS's pick; released at once)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class RigDriver(enum.Enum):
    """Where the benches' sensors' frames come from."""

    REPLAY = "replay"  # a simulated take, replayed in a loop at its recorded pace
    SIM = "sim"  # the simulator, live in each capture process


TAKE_MOTION = "walk_circle"  # builtin:NAME
TAKE_SEED = 1


def simulated_take(
    folder: Path,
    sensors: int,
    seconds: float,
    *,
    with_rgb: bool = True,
    with_depth: bool = True,
) -> dict[str, Path]:
    """One lz4 file per sensor of a simulated take (made once per size, length and image
    content in ``folder``; ~1.5 min for 4 sensors x 10 s on a busy 2-core machine)."""
    images = ("-rgb" if with_rgb else "") + ("-depth" if with_depth else "")
    take_dir = folder / f"{TAKE_MOTION}-{sensors}x{seconds:g}s-seed{TAKE_SEED}{images}"
    take = take_dir / "take.mcap"
    paths = split_paths(take, [s.name for s in ring_sensors(sensors)])
    done = take_dir / "complete"
    if not done.exists():
        take_dir.mkdir(parents=True, exist_ok=True)
        request = SimulateRequest(
            f"builtin:{TAKE_MOTION}",
            take,
            seconds=seconds,
            sensors=sensors,
            seed=TAKE_SEED,
            with_rgb=with_rgb,
            with_depth=with_depth,
            compression=Compression.LZ4,
            split_sensors=True,
        )
        run_simulate(request, Config())
        done.write_text("")
    return paths


def rig_config(
    folder: Path, sensors: int, driver: RigDriver, takes: Path, take_s: float
) -> tuple[Path, Config]:
    """config.toml in ``folder`` for ``sensors`` sensors on the default ring, every capture
    endpoint, the skeleton and the control endpoint on its own free loopback port."""
    rig = tuple(
        dataclasses.replace(s, endpoint=f"tcp://127.0.0.1:{free_tcp_port()}")
        for s in ring_sensors(sensors)
    )
    if driver is RigDriver.REPLAY:
        recordings = simulated_take(takes, sensors, take_s)
        rig = tuple(
            dataclasses.replace(
                s, driver=SensorDriver.REPLAY, recording=str(recordings[s.name].resolve())
            )
            for s in rig
        )
    base = Config()
    service = dataclasses.replace(
        base.service,
        skeleton_endpoint=f"tcp://127.0.0.1:{free_tcp_port()}",
        control_endpoint=f"tcp://127.0.0.1:{free_tcp_port()}",
    )
    cfg = dataclasses.replace(base, sensors=rig, service=service)
    path = folder / "config.toml"
    path.write_text(dump_config(cfg))
    return path, cfg


class BenchInterruptedError(Exception):
    """SIGTERM or SIGHUP reached the bench: unwind (and stop the pipeline) as for Ctrl-C."""


def _raise_interrupted(signum: int, _frame: FrameType | None) -> None:
    raise BenchInterruptedError(signal.Signals(signum).name)


def raise_on_termination() -> None:
    """SIGTERM / SIGHUP unwind the bench through its ``finally`` blocks (Ctrl-C already does,
    as KeyboardInterrupt), so the pipeline is stopped whichever way the bench is ended."""
    signal.signal(signal.SIGTERM, _raise_interrupted)
    signal.signal(signal.SIGHUP, _raise_interrupted)


def stop_group(process: subprocess.Popen[bytes], timeout_s: float = STOP_TIMEOUT_S) -> None:
    """SIGTERM to ``process`` (a process group's leader), a wait of at most ``timeout_s``,
    then SIGKILL of its whole group (children left by a leader that died or hung go too)."""
    if process.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            process.send_signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            process.wait(timeout=timeout_s)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        process.wait(timeout=5.0)


class Pipeline:
    """``kinectd run --config CONFIG`` (or another ``command``, e.g. ``("fusion",)``) in its
    own session and process group."""

    def __init__(
        self, config_path: Path, log_path: Path, command: Sequence[str] = ("run",)
    ) -> None:
        self.config_path = config_path
        self.log_path = log_path
        self.command = tuple(command)
        self._process: subprocess.Popen[bytes] | None = None
        self.leftovers: list[int] = []  # pids of the group still alive after stop()

    @property
    def pid(self) -> int:
        if self._process is None:
            raise RuntimeError("the pipeline is not started")
        return self._process.pid

    def start(self) -> None:
        bench_pid = os.getpid()
        with self.log_path.open("wb") as log:
            self._process = subprocess.Popen(
                [sys.executable, "-m", "kinectd", *self.command, "--config", str(self.config_path)],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # pgid = its pid: the whole pipeline is one group
                # Out of our session, a Ctrl-C or a SIGKILL of the bench would not reach it.
                # Safe here: started before this process makes its zmq context (no threads).
                preexec_fn=lambda: die_with_parent(bench_pid),  # noqa: PLW1509
            )

    def exited(self) -> int | None:
        """The supervisor's exit code, or None while it runs."""
        return None if self._process is None else self._process.poll()

    def stop(self) -> None:
        """SIGTERM (the supervisor stops its children), then SIGKILL of the whole group;
        ``leftovers`` lists any process of the group still there afterwards."""
        process = self._process
        if process is None:
            return
        pgid = process.pid
        stop_group(process)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            self.leftovers = group_members(pgid)
            if not self.leftovers:
                break
            time.sleep(0.1)
        self._process = None

    def __enter__(self) -> Pipeline:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def group_members(pgid: int) -> list[int]:
    """Live (not zombie) processes in process group ``pgid``."""
    members = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        state, group = fields[0], int(fields[2])
        if group == pgid and state != "Z":
            members.append(int(entry.name))
    return members


def _children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except FileNotFoundError:
        return out
    for task in tasks:
        with contextlib.suppress(FileNotFoundError):
            out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _role(pid: int) -> str | None:
    """ "capture.k0", "fusion", "record" from a kinectd command line (None if not one)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except FileNotFoundError:
        return None
    if "kinectd" not in argv:
        return None
    command = argv[argv.index("kinectd") + 1] if argv.index("kinectd") + 1 < len(argv) else ""
    if command == "capture" and "--sensor" in argv:
        return f"capture.{argv[argv.index('--sensor') + 1]}"
    return command or None


def process_tree(supervisor_pid: int) -> dict[str, int]:
    """The pipeline's processes, role -> pid: "supervisor" and each descendant's role."""
    tree = {"supervisor": supervisor_pid}
    todo = _children(supervisor_pid)
    while todo:
        pid = todo.pop()
        role = _role(pid) or f"pid{pid}"
        tree[role] = pid
        todo += _children(pid)
    return tree


def rss_mb(pid: int) -> float | None:
    """VmRSS of ``pid`` in MB (10^6 bytes), None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    for line in text.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024 / 1e6
    return None


@dataclass(frozen=True)
class Received:
    """One message off the bus: a skeleton or a status header, with its arrival time."""

    received_ns: int  # this host's monotonic clock
    skeleton: SkeletonMessage | None = None
    status: dict[str, Any] | None = None

    def end_to_end_ms(self) -> float:
        """Arrival here minus the host stamp of the newest capture the skeleton fused."""
        if self.skeleton is None or not self.skeleton.fused:
            return math.nan
        newest_ns = max(f.host_ts_ns for f in self.skeleton.fused)
        return (self.received_ns - newest_ns) / 1e6


class BusProbe:
    """``skeleton.unified`` and ``status.fusion`` from a fusion worker's skeleton endpoint."""

    def __init__(self, endpoint: str) -> None:
        self._transport = Transport()
        self._socket = self._transport.subscriber(
            [endpoint], topics=[UNIFIED_TOPIC, STATUS_TOPIC], hwm=PROBE_HWM
        )
        self.bad_messages = 0

    def receive(self, timeout_s: float) -> Received | None:
        parts = self._socket.recv(timeout_s)
        if parts is None:
            return None
        received_ns = time.monotonic_ns()
        try:
            envelope = decode(parts)
            if envelope.topic == STATUS_TOPIC:
                return Received(received_ns, status=envelope.header)
            return Received(received_ns, skeleton=skeleton_from_envelope(envelope))
        except ProtocolError:
            self.bad_messages += 1
            return None

    def close(self) -> None:
        self._transport.close()

    def __enter__(self) -> BusProbe:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


@dataclass
class SeqCounter:
    """Gaps in a publisher's ``seq``: skipped numbers, and restarts (seq going back)."""

    last: int | None = None
    gaps: int = 0  # places where seq jumped by more than one
    missing: int = 0  # seq numbers skipped in total
    restarts: int = 0

    def add(self, seq: int) -> None:
        if self.last is not None:
            if seq <= self.last:
                self.restarts += 1
            elif seq > self.last + 1:
                self.gaps += 1
                self.missing += seq - self.last - 1
        self.last = seq


def percentiles_ms(values: list[float]) -> dict[str, float | None]:
    """p50 / p95 / p99 (nearest rank) of finite values; None each when there are none."""
    finite = sorted(v for v in values if math.isfinite(v))
    if not finite:
        return {"p50": None, "p95": None, "p99": None}

    def rank(q: float) -> float:
        return round(finite[min(len(finite) - 1, math.ceil(q * len(finite)) - 1)], 2)

    return {"p50": rank(0.50), "p95": rank(0.95), "p99": rank(0.99)}


def wait_for_skeletons(probe: BusProbe, pipeline: Pipeline, timeout_s: float) -> Received:
    """The first skeleton, within ``timeout_s`` (RuntimeError naming the log otherwise)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        code = pipeline.exited()
        if code is not None:
            raise RuntimeError(
                f"kinectd {pipeline.command[0]} exited with code {code}; see {pipeline.log_path}"
            )
        got = probe.receive(timeout_s=0.2)
        if got is not None and got.skeleton is not None:
            return got
    raise RuntimeError(f"no skeleton within {timeout_s:g} s; see {pipeline.log_path}")


@contextlib.contextmanager
def warmed_up_rig(
    folder: Path,
    log_path: Path,
    *,
    sensors: int,
    driver: RigDriver,
    takes: Path,
    take_s: float,
    warm_up_s: float,
    startup_timeout_s: float = 90.0,
) -> Iterator[tuple[Config, Pipeline, BusProbe]]:
    """The rig's pipeline running, its skeletons flowing for ``warm_up_s`` already, and a
    probe on its bus; both are closed (the pipeline's group emptied) on leaving."""
    config_path, cfg = rig_config(folder, sensors, driver, takes, take_s)
    with (
        Pipeline(config_path, log_path) as pipeline,
        BusProbe(cfg.service.skeleton_endpoint) as probe,
    ):
        wait_for_skeletons(probe, pipeline, startup_timeout_s)
        warm_end = time.monotonic() + warm_up_s
        while time.monotonic() < warm_end:
            probe.receive(timeout_s=0.1)
        yield cfg, pipeline, probe
