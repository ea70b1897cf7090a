"""Several hosts for real: kinectd across Linux network namespaces joined by shaped veth links.

Builds a star (root only): one "fusion" network namespace and ``--hosts`` "capture" namespaces,
each capture namespace joined to the fusion one by its own veth pair (198.18.<i>.2/30 on the
capture side, 198.18.<i>.1/30 on the fusion side: the benchmarking range 198.18.0.0/15, only
inside the namespaces made here), both ends shaped by ``tc qdisc ... tbf rate <--rate>`` (a
gigabit Ethernet link by default; this kernel has no netem, so no added delay or loss).

In each capture namespace one ``kinectd capture`` replays its sensor of a simulated take
(binding ``tcp://198.18.<i>.2:5560``); in the fusion namespace ``kinectd fusion`` connects to
them all and binds ``skeleton.unified`` on ``tcp://*:5570``; every socket is CURVE
(``[security] curve = true``, keys made here as ``kinectd keys`` makes them). A subscriber in
the fusion namespace (this script's ``_probe`` mode, started with ``ip netns exec``) measures,
over ``--seconds`` after a warm-up:

- latency: its receive time minus the host stamp of the newest capture a skeleton fused
  (namespaces share one kernel, so the capture's monotonic clock is the probe's);
- loss: per sensor, the capture ``seq`` numbers missing from the fused sets (lost on the
  link, dropped by the matcher or left out of a set), the sets missing a sensor, and the
  fusion's own counters (``status.fusion``: frames per sensor, ``sync`` drops);

and this process samples, from /proc, every link's byte counters (``/proc/<pid>/net/dev`` of a
process inside each namespace), the tbf drops and TCP retransmissions, and the CPU of every
kinectd process.

Clean-up: the namespaces (and with them their veths and qdiscs) are deleted on every exit
this process sees (its end, an error, Ctrl-C, SIGTERM, SIGHUP: try/finally, and atexit as a
second net); namespaces of an earlier run killed by SIGKILL (named ``kdmh<pid>-...`` with a pid
no longer alive) are deleted at start. Every wait is bounded in time and every loop in count.

Usage (root): python bench/multihost.py [--hosts 4] [--seconds 20] [--rate 1gbit]
    [--frames full|depth|skeleton] [--sync-clock wall|monotonic|arrival] [--plain] [--json OUT]
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import dataclasses
import enum
import ipaddress
import itertools
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from kinectd.client import Controller
from kinectd.config import Config, SensorDriver, SyncClock, load_config, ring_sensors
from kinectd.config_dump import dump_config
from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.messages import SkeletonMessage, skeleton_from_envelope
from kinectd.services.supervisor import die_with_parent
from kinectd.transport import CurveKeys, Subscriber, Transport, authorize_key, generate_keys
from pipeline_probe import simulated_take, stop_group  # bench/: this script's directory

PREFIX = "kdmh"  # every namespace made here is kdmh<pid>-f or kdmh<pid>-c<i>
BENCH_NET = ipaddress.ip_network("198.18.0.0/15")
MAX_HOSTS = 64  # 198.18.<i>.0/30 per link
CAPTURE_PORT = 5560
SKELETON_PORT = 5570
CONTROL_PORT = 5571
FUSION_IF = "to-c{i}"  # in the fusion namespace, the link to capture host i
CAPTURE_IF = "to-f"  # in a capture namespace, its link to the fusion host
# tbf: ~1 ms of line rate as bucket (a switch port's burst), packets may queue 50 ms.
TBF_BURST = "128kb"
TBF_LATENCY = "50ms"
COMMAND_TIMEOUT_S = 10.0  # any one ip / tc command
STOP_TIMEOUT_S = 10.0
SAMPLE_PERIOD_S = 0.5
TAKE_SECONDS = 6.0
FRAME_RATE_HZ = 30.0
CLEAN_UP_SIGNALS = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
UNIFIED_TOPIC = "skeleton.unified"


class FrameContent(enum.Enum):
    """What the simulated take's frames hold (the size on the wire)."""

    FULL = "full"  # 640x480 depth + RGB + player mask + skeleton (~1.8 MB raw)
    DEPTH = "depth"  # depth + player mask + skeleton, no RGB
    SKELETON = "skeleton"  # the skeleton alone (no images: what compact frames approach)


class NetnsUnavailableError(RuntimeError):
    """Network namespaces cannot be made here (not root, no ``ip``, ``ip netns add`` fails)."""


# ----------------------------------------------------------------------------- namespaces


class NetnsCommandError(RuntimeError):
    """An ``ip`` or ``tc`` command failed (names it and what it said, e.g. a bad --rate)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        args, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S, check=False
    )
    if check and done.returncode != 0:
        raise NetnsCommandError(f"{' '.join(args)}: {done.stderr.strip()}")
    return done


def netns_problem() -> str | None:
    """Why namespaces cannot be made here (None when they can): tried for real."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            return f"{tool!r} (iproute2) is not installed"
    probe = f"{PREFIX}{os.getpid()}-probe"
    made = _ip("ip", "netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    _ip("ip", "netns", "del", probe, check=False)
    return None


def our_namespaces() -> list[str]:
    """Every namespace named with this bench's prefix (any run's)."""
    listed = _ip("ip", "-j", "netns", "list", check=False)
    if listed.returncode != 0 or not listed.stdout.strip():
        return []
    return [n["name"] for n in json.loads(listed.stdout) if n["name"].startswith(PREFIX)]


def _owner_pid(name: str) -> int | None:
    digits = name[len(PREFIX) :].split("-", 1)[0]
    return int(digits) if digits.isdigit() else None


def remove_leftovers() -> list[str]:
    """Delete namespaces an earlier run left (its pid is gone: killed by SIGKILL); which."""
    removed = []
    for name in our_namespaces():
        pid = _owner_pid(name)
        if pid is not None and pid != os.getpid() and Path(f"/proc/{pid}").exists():
            continue  # a live run's (another bench or test at the same time)
        _ip("ip", "netns", "del", name, check=False)
        removed.append(name)
    return removed


@dataclass(frozen=True)
class Link:
    """One capture host's veth pair to the fusion host."""

    index: int
    namespace: str  # the capture namespace
    fusion_if: str
    capture_if: str
    fusion_ip: str
    capture_ip: str


class Star:
    """The fusion namespace and one capture namespace per host, joined by shaped veths."""

    def __init__(self, hosts: int, rate: str) -> None:
        if not 1 <= hosts <= MAX_HOSTS:
            raise ValueError(f"--hosts {hosts}: expected 1 to {MAX_HOSTS}")
        tag = f"{PREFIX}{os.getpid()}"
        self.fusion = f"{tag}-f"
        self.rate = rate
        self.links = [_link(i, f"{tag}-c{i}") for i in range(hosts)]

    @property
    def namespaces(self) -> list[str]:
        return [self.fusion, *(link.namespace for link in self.links)]

    def build(self) -> None:
        atexit.register(self.remove)  # a second net behind the callers' finally
        for name in self.namespaces:
            _ip("ip", "netns", "add", name)
            _ip("ip", "-n", name, "link", "set", "lo", "up")
        for link in self.links:
            self._build_link(link)

    def _build_link(self, link: Link) -> None:
        _ip(
            "ip", "link", "add", link.fusion_if, "netns", self.fusion, "type", "veth",
            "peer", "name", link.capture_if, "netns", link.namespace,
        )  # fmt: skip
        for ns, dev, address in (
            (self.fusion, link.fusion_if, link.fusion_ip),
            (link.namespace, link.capture_if, link.capture_ip),
        ):
            _ip("ip", "-n", ns, "addr", "add", f"{address}/30", "dev", dev)
            _ip("ip", "-n", ns, "link", "set", dev, "up")
            _ip(
                "tc", "-n", ns, "qdisc", "add", "dev", dev, "root", "tbf",
                "rate", self.rate, "burst", TBF_BURST, "latency", TBF_LATENCY,
            )  # fmt: skip

    def remove(self) -> list[str]:
        """Delete this star's namespaces (their veths and qdiscs go with them), also one
        whose ``ip netns add`` an interruption cut short; the names still there after."""
        for name in reversed([n for n in our_namespaces() if n in self.namespaces]):
            _ip("ip", "netns", "del", name, check=False)
        return [n for n in our_namespaces() if n in self.namespaces]

    def qdisc_stats(self) -> dict[str, dict[str, int]]:
        """tbf counters per link end ("k0.capture", "k0.fusion"): sent bytes, drops, overlimits."""
        out = {}
        for link in self.links:
            for side, ns, dev in (
                ("capture", link.namespace, link.capture_if),
                ("fusion", self.fusion, link.fusion_if),
            ):
                shown = _ip("tc", "-n", ns, "-s", "-j", "qdisc", "show", "dev", dev, check=False)
                rows = json.loads(shown.stdout) if shown.returncode == 0 else []
                tbf: dict[str, Any] = next((r for r in rows if r.get("kind") == "tbf"), {})
                out[f"k{link.index}.{side}"] = {
                    k: int(tbf.get(k, 0)) for k in ("bytes", "drops", "overlimits")
                }
        return out


def _link(i: int, namespace: str) -> Link:
    net = ipaddress.ip_network(f"198.18.{i}.0/30")
    if not net.subnet_of(BENCH_NET):  # type: ignore[arg-type]
        raise ValueError(f"{net} is outside {BENCH_NET}")
    return Link(i, namespace, FUSION_IF.format(i=i), CAPTURE_IF, str(net[1]), str(net[2]))


# ----------------------------------------------------------------------------- the rig


def write_keys(folder: Path) -> None:
    """What ``kinectd keys FOLDER`` writes: a server pair, a client pair, authorized/."""
    generate_keys(folder, "server")
    public, _ = generate_keys(folder, "client")
    authorize_key(public, folder / "authorized")


def rig_config(
    folder: Path,
    star: Star,
    recordings: dict[str, Path],
    sync_clock: SyncClock,
    *,
    curve: bool = True,
) -> tuple[Path, Config]:
    """config.toml: sensor i replays its file, bound on its capture namespace's address; the
    fusion worker's sockets bind in the fusion namespace; CURVE on every socket (unless
    ``curve`` is False: plain tcp, to measure what CURVE costs)."""
    sensors = tuple(
        dataclasses.replace(
            s,
            driver=SensorDriver.REPLAY,
            recording=str(recordings[s.name].resolve()),
            endpoint=f"tcp://{link.capture_ip}:{CAPTURE_PORT}",
        )
        for s, link in zip(ring_sensors(len(star.links)), star.links, strict=True)
    )
    base = Config()
    service = dataclasses.replace(
        base.service,
        skeleton_endpoint=f"tcp://*:{SKELETON_PORT}",
        control_endpoint=f"tcp://127.0.0.1:{CONTROL_PORT}",
        sync_clock=sync_clock,
    )
    write_keys(folder / "keys")
    security = dataclasses.replace(
        base.security,
        curve=curve,
        server_key="keys/server.key_secret",
        client_key="keys/client.key_secret",
        authorized_keys="keys/authorized",
    )
    cfg = dataclasses.replace(base, sensors=sensors, service=service, security=security)
    path = folder / "config.toml"
    path.write_text(dump_config(cfg))
    return path, cfg


class NsProcess:
    """A command in a namespace (``ip netns exec``; ip execs it, so the pid is the command's),
    in its own process group, ending with this process (PR_SET_PDEATHSIG)."""

    def __init__(
        self, namespace: str, argv: Sequence[str], log_path: Path, *, stdout: bool = False
    ) -> None:
        bench_pid = os.getpid()
        with log_path.open("wb") as log:
            self.process = subprocess.Popen(
                ["ip", "netns", "exec", namespace, *argv],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE if stdout else log,
                stderr=log,
                start_new_session=True,
                # Started before this process makes any thread or zmq context.
                preexec_fn=lambda: die_with_parent(bench_pid),  # noqa: PLW1509
            )
        self.log_path = log_path

    @property
    def pid(self) -> int:
        return self.process.pid

    def stop(self) -> None:
        """SIGTERM, a bounded wait, then SIGKILL of its group."""
        stop_group(self.process, STOP_TIMEOUT_S)
        if self.process.stdout is not None:
            self.process.stdout.close()


def kinectd_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "kinectd", *args]


# ----------------------------------------------------------------------------- sampling


@dataclass
class Sample:
    """Counters at one instant (this host's monotonic clock)."""

    t_ns: int
    cpu_s: float
    rx_bytes: dict[str, int]  # per sensor, fusion side of its link (capture -> fusion)
    tx_bytes: dict[str, int]  # per sensor, fusion side (fusion -> capture)
    retrans: int  # TCP segments retransmitted, all namespaces


def _cpu_s(pids: Sequence[int]) -> float:
    total = 0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        total += int(fields[11]) + int(fields[12])
    return total / os.sysconf("SC_CLK_TCK")


def net_dev(pid: int) -> dict[str, tuple[int, int]]:
    """(rx bytes, tx bytes) per interface of ``pid``'s network namespace."""
    out = {}
    with contextlib.suppress(FileNotFoundError, ProcessLookupError):
        for line in Path(f"/proc/{pid}/net/dev").read_text().splitlines()[2:]:
            name, _, numbers = line.partition(":")
            values = numbers.split()
            out[name.strip()] = (int(values[0]), int(values[8]))
    return out


def tcp_retransmits(pid: int) -> int:
    with contextlib.suppress(FileNotFoundError, ProcessLookupError):
        rows = [r.split() for r in Path(f"/proc/{pid}/net/snmp").read_text().splitlines()]
        tcp = [r for r in rows if r and r[0] == "Tcp:"]
        if len(tcp) == 2:
            return int(tcp[1][tcp[0].index("RetransSegs")])
    return 0


def take_sample(star: Star, fusion_pid: int, capture_pids: Sequence[int]) -> Sample:
    dev = net_dev(fusion_pid)
    rx, tx = {}, {}
    for link in star.links:
        r, t = dev.get(link.fusion_if, (0, 0))
        rx[f"k{link.index}"], tx[f"k{link.index}"] = r, t
    pids = [fusion_pid, *capture_pids]
    return Sample(time.monotonic_ns(), _cpu_s(pids), rx, tx, sum(tcp_retransmits(p) for p in pids))


# ----------------------------------------------------------------------------- the probe


def probe_main(args: argparse.Namespace) -> int:
    """``_probe``: runs inside the fusion namespace; one JSON object on stdout."""
    cfg = load_config(args.config)
    base, sec = args.config.parent, cfg.security
    keys = None
    if sec.curve:
        keys = CurveKeys.from_files(
            base / sec.server_key, base / sec.client_key, base / sec.authorized_keys
        )
    transport = Transport(keys)
    out: dict[str, Any] = {"first_skeleton_s": None, "bad_messages": 0}
    try:
        sub = transport.subscriber(
            [f"tcp://127.0.0.1:{SKELETON_PORT}"], topics=[UNIFIED_TOPIC], hwm=100_000
        )
        control = Controller(f"tcp://127.0.0.1:{CONTROL_PORT}", transport=transport)
        # Each capture's own count of frames published (status.capture.<sensor>, 1/s),
        # over its link: what was sent, against what the fusion received and fused.
        captures = transport.subscriber(
            [s.endpoint for s in cfg.sensors], topics=["status.capture."], hwm=1000
        )
        out["capture_status"] = []
        out["first_skeleton_s"] = _every_sensor_fused(sub, len(cfg.sensors), args, out)
        if out["first_skeleton_s"] is None:
            out["error"] = f"not every sensor fused within {args.startup_timeout_s:g} s"
            return _emit(out)
        warm_end = time.monotonic() + args.warm_up_s
        while time.monotonic() < warm_end:
            sub.recv(0.1)
            _capture_statuses(captures, out)
        out["status_before"] = control.command("status")["status"]
        out["t0_ns"] = time.monotonic_ns()
        end_ns = out["t0_ns"] + round(args.seconds * 1e9)
        out["skeletons"] = _window(sub, captures, end_ns, args, out)
        out["t1_ns"] = time.monotonic_ns()
        out["status_after"] = control.command("status")["status"]
        post_end = time.monotonic() + 1.5  # one more status of each capture after the window
        while time.monotonic() < post_end:
            captures.readable(0.1)
            _capture_statuses(captures, out)
    finally:
        transport.close()
    return _emit(out)


def _skeleton(parts: list[bytes] | None, out: dict[str, Any]) -> SkeletonMessage | None:
    if parts is None:
        return None
    try:
        return skeleton_from_envelope(decode(parts))
    except ProtocolError:
        out["bad_messages"] += 1
        return None


def _every_sensor_fused(
    sub: Subscriber, sensors: int, args: argparse.Namespace, out: dict[str, Any]
) -> float | None:
    """The handshake: seconds until every sensor has been in a fused skeleton (not
    necessarily the same one: an overloaded rig may fuse few complete sets); None: not in
    time."""
    started = time.monotonic()
    deadline = started + args.startup_timeout_s
    seen: set[str] = set()
    while time.monotonic() < deadline:
        m = _skeleton(sub.recv(0.2), out)
        if m is not None:
            seen |= {f.sensor for f in m.fused}
        if len(seen) == sensors:
            return time.monotonic() - started
    return None


def _capture_statuses(captures: Subscriber, out: dict[str, Any]) -> None:
    """[sensor, host_ts_ns, frames] of every capture status waiting (at most 100)."""
    for _ in range(100):
        parts = captures.recv(0.0)
        if parts is None:
            return
        try:
            header = decode(parts).header
            sensor = str(header["component"]).removeprefix("capture.")
            out["capture_status"].append([sensor, int(header["host_ts_ns"]), int(header["frames"])])
        except (ProtocolError, KeyError, TypeError, ValueError):
            out["bad_messages"] += 1


def _window(
    sub: Subscriber,
    captures: Subscriber,
    end_ns: int,
    args: argparse.Namespace,
    out: dict[str, Any],
) -> list[list[Any]]:
    """[received_ns, seq, {sensor: [capture seq, capture host_ts_ns]}] per skeleton."""
    rows: list[list[Any]] = []
    cap = round(args.seconds * FRAME_RATE_HZ * 4) + 100  # bounded: 4x the frame rate
    while time.monotonic_ns() < end_ns and len(rows) < cap:
        parts = sub.recv(0.1)
        got_ns = time.monotonic_ns()
        _capture_statuses(captures, out)
        m = _skeleton(parts, out)
        if m is not None:
            fused = {f.sensor: [f.seq, f.host_ts_ns] for f in m.fused}
            rows.append([got_ns, m.seq, fused])
    return rows


def _emit(out: dict[str, Any]) -> int:
    sys.stdout.write(json.dumps(out) + "\n")
    sys.stdout.flush()
    return 0 if "error" not in out else 1


# ----------------------------------------------------------------------------- one run


@dataclass
class RunOptions:
    hosts: int = 4
    seconds: float = 20.0
    rate: str = "1gbit"
    frames: FrameContent = FrameContent.FULL
    sync_clock: SyncClock = SyncClock.WALL
    curve: bool = True
    warm_up_s: float = 4.0
    take_s: float = TAKE_SECONDS
    takes: Path = Path("bench-out/takes")
    startup_timeout_s: float = 90.0


@dataclass
class RunResult:
    options: dict[str, Any]
    probe: dict[str, Any]
    samples: list[Sample]
    qdisc: dict[str, dict[str, int]]
    leftover_namespaces: list[str]
    pids: list[int]  # every process started (ip netns exec ... kinectd, the probe)
    logs: dict[str, str] = field(default_factory=dict)


class BenchInterruptedError(Exception):
    """SIGTERM or SIGHUP: unwind through the finally blocks, as Ctrl-C does."""


# The signals received. A signal that lands while Python runs a finaliser (logging's lock
# release, say) has its exception printed and swallowed: the sampling loop raises it again.
_INTERRUPTS: list[str] = []


def _raise_interrupted(signum: int, _frame: FrameType | None) -> None:
    _INTERRUPTS.append(signal.Signals(signum).name)
    raise BenchInterruptedError(_INTERRUPTS[-1])


def _check_interrupted() -> None:
    if _INTERRUPTS:
        raise BenchInterruptedError(_INTERRUPTS[0])


def run_rig(options: RunOptions, folder: Path) -> RunResult:
    """Build the star, run the rig, measure, tear everything down (whatever happens)."""
    recordings = simulated_take(
        options.takes,
        options.hosts,
        options.take_s,
        with_rgb=options.frames is FrameContent.FULL,
        with_depth=options.frames is not FrameContent.SKELETON,
    )
    star = Star(options.hosts, options.rate)
    processes: list[NsProcess] = []
    try:
        star.build()
        config_path, cfg = rig_config(
            folder, star, recordings, options.sync_clock, curve=options.curve
        )
        probe, samples = _run_processes(star, cfg, config_path, options, folder, processes)
        qdisc = star.qdisc_stats()
    finally:
        # A second SIGTERM or Ctrl-C must not cut the clean-up short: held until it is done.
        held = signal.pthread_sigmask(signal.SIG_BLOCK, CLEAN_UP_SIGNALS)
        try:
            for p in reversed(processes):
                p.stop()
            left = star.remove()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)
    logs = {p.log_path.stem: p.log_path.read_text(errors="replace")[-2000:] for p in processes}
    opts = {**dataclasses.asdict(options), "frames": options.frames.value}
    opts["sync_clock"] = options.sync_clock.value
    opts["takes"] = str(options.takes)
    pids = [p.pid for p in processes]
    return RunResult(opts, probe, samples, qdisc, left, pids, logs)


def _run_processes(
    star: Star,
    cfg: Config,
    config_path: Path,
    options: RunOptions,
    folder: Path,
    processes: list[NsProcess],
) -> tuple[dict[str, Any], list[Sample]]:
    # Every sensor's replay starts at one instant, once all have started (kinectd run's way).
    epoch_ns = time.monotonic_ns() + round((2.0 + 0.75 * len(star.links)) * 1e9)
    captures = []
    for link, sensor in zip(star.links, cfg.sensors, strict=True):
        argv = kinectd_argv(
            "capture", "--sensor", sensor.name, "--config", str(config_path),
            "--epoch-ns", str(epoch_ns),
        )  # fmt: skip
        captures.append(NsProcess(link.namespace, argv, folder / f"capture.{sensor.name}.log"))
        processes.append(captures[-1])
    fusion = NsProcess(
        star.fusion,
        kinectd_argv("fusion", "--config", str(config_path), "--recordings", str(folder)),
        folder / "fusion.log",
    )
    processes.append(fusion)
    probe = NsProcess(
        star.fusion,
        [
            sys.executable, str(Path(__file__).resolve()), "_probe",
            "--config", str(config_path), "--seconds", str(options.seconds),
            "--warm-up-s", str(options.warm_up_s),
            "--startup-timeout-s", str(options.startup_timeout_s),
        ],
        folder / "probe.log",
        stdout=True,
    )  # fmt: skip
    processes.append(probe)
    samples = _sample_until_done(star, probe, fusion, captures, options)
    stdout = probe.process.stdout
    text = stdout.read().decode() if stdout is not None else ""
    result: dict[str, Any] = json.loads(text) if text.strip() else {"error": "probe said nothing"}
    return result, samples


def _sample_until_done(
    star: Star,
    probe: NsProcess,
    fusion: NsProcess,
    captures: Sequence[NsProcess],
    options: RunOptions,
) -> list[Sample]:
    """Counters every SAMPLE_PERIOD_S while the probe runs (bounded by its own deadlines)."""
    budget_s = options.startup_timeout_s + options.warm_up_s + options.seconds + 30.0
    max_samples = math.ceil(budget_s / SAMPLE_PERIOD_S) + 1
    samples: list[Sample] = []
    capture_pids = [c.pid for c in captures]
    for _ in range(max_samples):
        _check_interrupted()
        samples.append(take_sample(star, fusion.pid, capture_pids))
        with contextlib.suppress(subprocess.TimeoutExpired):
            probe.process.wait(timeout=SAMPLE_PERIOD_S)
        if probe.process.poll() is not None:
            break
        if fusion.process.poll() is not None or any(c.process.poll() is not None for c in captures):
            break  # a kinectd process died: the probe will time out; its logs say why
    return samples


# ----------------------------------------------------------------------------- results


def percentile(values: Sequence[float], q: float) -> float | None:
    """Nearest-rank percentile (None for no values)."""
    finite = sorted(v for v in values if math.isfinite(v))
    if not finite:
        return None
    return finite[min(len(finite) - 1, max(0, math.ceil(q / 100 * len(finite)) - 1))]


def _median(values: Sequence[float]) -> float | None:
    return percentile(values, 50)


def summarize(result: RunResult) -> dict[str, Any]:
    """The figures: per link bytes/s, latency, loss, CPU."""
    probe = result.probe
    if "error" in probe:
        return {"error": probe["error"], "logs": result.logs}
    t0, t1 = probe["t0_ns"], probe["t1_ns"]
    window_s = (t1 - t0) / 1e9
    rows = probe["skeletons"]
    sensors = sorted(probe["status_after"]["sensors"])
    latencies = [(got - max(ts for _, ts in fused.values())) / 1e6 for got, _, fused in rows]
    complete = [lat for lat, r in zip(latencies, rows, strict=True) if len(r[2]) == len(sensors)]
    return {
        "window_s": round(window_s, 2),
        "skeletons": len(rows),
        "skeletons_per_s": round(len(rows) / window_s, 2),
        "latency_p50_ms": _round(percentile(latencies, 50)),
        "latency_p99_ms": _round(percentile(latencies, 99)),
        "complete_latency_p50_ms": _round(percentile(complete, 50)),
        "complete_latency_p99_ms": _round(percentile(complete, 99)),
        "complete_sets": round(len(complete) / max(len(rows), 1), 4),
        "links": _links(result, t0, t1, sensors),
        "loss": _loss(probe, rows, sensors),
        "cpu_cores": _round(_window_rate(result.samples, t0, t1, lambda s: s.cpu_s), 3),
        "tcp_retransmits": _window_delta(result.samples, t0, t1, lambda s: s.retrans),
        "first_skeleton_s": _round(probe["first_skeleton_s"]),
    }


def _round(v: float | None, digits: int = 2) -> float | None:
    return None if v is None else round(v, digits)


def _in_window(samples: Sequence[Sample], t0: int, t1: int) -> list[Sample]:
    """The samples from the last one at or before t0 to the first at or after t1."""
    before = [s for s in samples if s.t_ns <= t0]
    after = [s for s in samples if s.t_ns >= t1]
    inside = [s for s in samples if t0 < s.t_ns < t1]
    return ([before[-1]] if before else []) + inside + ([after[0]] if after else [])


def _window_delta(samples: Sequence[Sample], t0: int, t1: int, get: Any) -> float | None:
    w = _in_window(samples, t0, t1)
    return None if len(w) < 2 else float(get(w[-1]) - get(w[0]))


def _window_rate(samples: Sequence[Sample], t0: int, t1: int, get: Any) -> float | None:
    w = _in_window(samples, t0, t1)
    if len(w) < 2:
        return None
    return float(get(w[-1]) - get(w[0])) / ((w[-1].t_ns - w[0].t_ns) / 1e9)


def _links(result: RunResult, t0: int, t1: int, sensors: Sequence[str]) -> dict[str, Any]:
    w = _in_window(result.samples, t0, t1)
    out = {}
    for name in sensors:
        rates = [
            (b.rx_bytes[name] - a.rx_bytes[name]) / ((b.t_ns - a.t_ns) / 1e9)
            for a, b in itertools.pairwise(w)
            if b.t_ns > a.t_ns
        ]
        q = result.qdisc
        out[name] = {
            "rx_bytes_per_s": _round(_window_rate(w, t0, t1, lambda s, n=name: s.rx_bytes[n]), 0),
            "rx_bytes_per_s_median": _round(_median(rates), 0),
            "tx_bytes_per_s": _round(_window_rate(w, t0, t1, lambda s, n=name: s.tx_bytes[n]), 0),
            # Since the link was made, up to the last sample (after the probe ended).
            "rx_bytes_total": result.samples[-1].rx_bytes[name] if result.samples else 0,
            "tbf_drops_capture_side": q.get(f"{name}.capture", {}).get("drops"),
            "tbf_overlimits_capture_side": q.get(f"{name}.capture", {}).get("overlimits"),
            "tbf_drops_fusion_side": q.get(f"{name}.fusion", {}).get("drops"),
        }
    return out


def _loss(probe: dict[str, Any], rows: Sequence[Any], sensors: Sequence[str]) -> dict[str, Any]:
    """Capture seq numbers missing from the fused sets; the fusion's own counters."""
    before, after = probe["status_before"], probe["status_after"]
    per_sensor = {}
    for name in sensors:
        seqs = sorted({fused[name][0] for _, _, fused in rows if name in fused})
        span = seqs[-1] - seqs[0] + 1 if seqs else 0
        restarts = sum(1 for a, b in itertools.pairwise(seqs) if b < a)
        published = _published(probe, name)
        per_sensor[name] = {
            "published_in_window": published,
            # Published but in no fused set: lost on the way, dropped by the matcher (late,
            # out of tolerance) or by a worker that fell behind (sets skipped).
            "not_fused": None if published is None else round(max(published - len(seqs), 0.0)),
            "frames_fused": len(seqs),
            "seq_span": span,
            "missing_by_seq": span - len(seqs),
            "fusion_frames_received": after["sensors"][name]["frames"]
            - before["sensors"][name]["frames"],
            "restarts": restarts,
        }
    sync_keys = ("dropped_late", "dropped_duplicate", "dropped_backwards", "dropped_tolerance",
                 "dropped_future", "sets_skipped")  # fmt: skip
    return {
        "sensors": per_sensor,
        "incomplete_sets": sum(1 for _, _, fused in rows if len(fused) < len(sensors)),
        "sync": {k: after["sync"][k] - before["sync"][k] for k in sync_keys},
        "bad_messages": sum(after["bad_messages"].values()) - sum(before["bad_messages"].values()),
        "probe_bad_messages": probe["bad_messages"],
    }


def _published(probe: dict[str, Any], sensor: str) -> float | None:
    """Frames the capture published during the window, from its statuses' counts (1/s)
    either side of it, interpolated to the window's ends."""
    points = sorted((t, n) for s, t, n in probe.get("capture_status", []) if s == sensor)
    t0, t1 = probe["t0_ns"], probe["t1_ns"]
    before = [p for p in points if p[0] <= t0]
    after = [p for p in points if p[0] >= t1]
    if not before or not after:
        return None
    (ta, na), (tb, nb) = before[-1], after[0]
    if tb <= ta:
        return None
    rate = (nb - na) / (tb - ta)
    return round(float(rate * (t1 - t0)), 1)


def machine() -> dict[str, Any]:
    return {"cores": os.cpu_count(), "load_average": [round(x, 2) for x in os.getloadavg()]}


def print_table(summary: dict[str, Any], options: RunOptions) -> None:
    if "error" in summary:
        print(f"FAILED: {summary['error']}")
        for name, text in summary.get("logs", {}).items():
            print(f"--- {name} ---\n{text}")
        return
    s = summary
    print(
        f"{options.hosts} capture hosts x 30 fps, {options.frames.value} frames, links tbf "
        f"{options.rate}, {'CURVE' if options.curve else 'plain tcp'}, "
        f"sync_clock {options.sync_clock.value}: "
        f"{s['skeletons_per_s']} skeletons/s over {s['window_s']} s, latency p50 "
        f"{s['latency_p50_ms']} / p99 {s['latency_p99_ms']} ms (complete sets "
        f"{s['complete_latency_p50_ms']} / {s['complete_latency_p99_ms']} ms), complete sets "
        f"{100 * s['complete_sets']:.1f} %, CPU {s['cpu_cores']} cores, "
        f"TCP retransmits {s['tcp_retransmits']}"
    )
    header = (
        "| link | capture -> fusion MB/s (mean) | per-second median | Mbit/s | fusion -> capture"
        " kB/s | tbf drops | published | fusion received | fused | not fused | missing by seq |"
    )
    print(header)
    print("|---" * 11 + "|")
    for name, link in s["links"].items():
        loss = s["loss"]["sensors"][name]
        rx = link["rx_bytes_per_s"] or 0.0
        print(
            f"| {name} | {rx / 1e6:.3f} | {(link['rx_bytes_per_s_median'] or 0) / 1e6:.3f} | "
            f"{rx * 8 / 1e6:.1f} | {(link['tx_bytes_per_s'] or 0) / 1e3:.1f} | "
            f"{link['tbf_drops_capture_side']} | {loss['published_in_window']} | "
            f"{loss['fusion_frames_received']} | {loss['frames_fused']} | "
            f"{loss['not_fused']} | {loss['missing_by_seq']} |"
        )
    print(
        f"incomplete sets {s['loss']['incomplete_sets']} of {s['skeletons']}; matcher "
        f"{s['loss']['sync']}; bad messages {s['loss']['bad_messages']}"
    )


# ----------------------------------------------------------------------------- main


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="mode")
    probe = sub.add_parser("_probe", help=argparse.SUPPRESS)
    probe.add_argument("--config", type=Path, required=True)
    probe.add_argument("--seconds", type=float, required=True)
    probe.add_argument("--warm-up-s", type=float, required=True)
    probe.add_argument("--startup-timeout-s", type=float, required=True)
    p.add_argument("--hosts", type=int, default=4, help="capture namespaces, one sensor each")
    p.add_argument("--seconds", type=float, default=20.0, help="measured window")
    p.add_argument("--rate", default="1gbit", help="tbf rate of every link end (tc syntax)")
    p.add_argument(
        "--frames", choices=[f.value for f in FrameContent], default=FrameContent.FULL.value
    )
    p.add_argument(
        "--sync-clock", choices=[c.value for c in SyncClock], default=SyncClock.WALL.value
    )
    p.add_argument(
        "--plain", action="store_true", help="no CURVE (plain tcp): to measure what it costs"
    )
    p.add_argument("--warm-up-s", type=float, default=4.0)
    p.add_argument("--take-seconds", type=float, default=TAKE_SECONDS)
    p.add_argument("--takes", type=Path, default=Path("bench-out/takes"))
    p.add_argument("--json", type=Path, metavar="OUT", help="also write the results as JSON")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.mode == "_probe":
        return probe_main(args)
    problem = netns_problem()
    if problem is not None:
        print(f"cannot run: {problem}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _raise_interrupted)
    signal.signal(signal.SIGHUP, _raise_interrupted)
    removed = remove_leftovers()
    if removed:
        print(f"removed namespaces an earlier run left: {', '.join(removed)}")
    options = RunOptions(
        hosts=args.hosts,
        seconds=args.seconds,
        rate=args.rate,
        frames=FrameContent(args.frames),
        sync_clock=SyncClock(args.sync_clock),
        curve=not args.plain,
        warm_up_s=args.warm_up_s,
        take_s=args.take_seconds,
        takes=args.takes,
    )
    before = machine()
    print(f"{before['cores']} cores, load average {before['load_average']}")
    try:
        with tempfile.TemporaryDirectory(prefix="kinectd-multihost-") as tmp:
            result = run_rig(options, Path(tmp))
    except NetnsCommandError as exc:
        print(f"cannot build the hosts: {exc}", file=sys.stderr)
        return 2
    except (BenchInterruptedError, KeyboardInterrupt) as exc:
        left = [n for n in our_namespaces() if n.startswith(f"{PREFIX}{os.getpid()}-")]
        print(f"interrupted ({exc or 'SIGINT'}); namespaces left behind: {left or 'none'}")
        return 130
    summary = summarize(result)
    after = machine()
    print_table(summary, options)
    print(f"load average after: {after['load_average']}")
    if result.leftover_namespaces:
        print(f"LEFT BEHIND: {result.leftover_namespaces}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        report = {**before, "load_average_after": after["load_average"],
                  "options": result.options, **summary}  # fmt: skip
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0 if "error" not in summary and not result.leftover_namespaces else 1


if __name__ == "__main__":
    sys.exit(main())
