"""Overload: the live pipeline through a CPU hog on every core, per second.

Starts the pipeline as bench/soak.py does (``kinectd run``, --sensors sensors replaying a
simulated take, free loopback ports), subscribes to ``skeleton.unified`` and
``status.fusion``, and runs three phases: --steady-s of steady state, then --hog-s with
``os.cpu_count()`` x --hogs-per-core busy-loop processes (plain ``python`` spinning at
--hog-nice, -10 by default: at nice 0 the pipeline's sleeping processes win the scheduler
and keep 30/s, measured; each also ends itself after --hog-s plus a margin, and the bench SIGKILLs
their process group at the end of the phase whatever happens), then --recover-s of
recovery. Per second of receive time it prints skeletons/s, end-to-end latency p50 (arrival
here minus the host stamp of the newest capture fused), and what status.fusion said that
second: ``healthy`` and ``reasons`` (shown as "-" when the key is absent).

Targets (exit code 1 and the failed ones listed when any fails):
- during the hog, skeletons keep coming: >= 5 in every whole second of it;
- ``healthy`` false with a reason in every status.fusion from --health-grace-s after the hog
  starts (status is published once a second over windows of recent sets) to its end;
- >= 29 skeletons/s in every whole second from 2 s after the hog stops to the end.

Usage: python bench/overload.py [--hog-s 20] [--steady-s 15] [--recover-s 15]
       [--sensors 4] [--hogs-per-core 2] [--out bench-out/overload.json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline_probe import (
    BenchInterruptedError,
    BusProbe,
    Pipeline,
    Received,
    RigDriver,
    percentiles_ms,
    raise_on_termination,
    warmed_up_rig,
)

STARTUP_TIMEOUT_S = 90.0
WARM_UP_S = 5.0
MIN_RATE_UNDER_LOAD = 5
MIN_RATE_RECOVERED = 29
RECOVERY_S = 2.0
HOG_MARGIN_S = 5.0  # a hog outlives its phase by at most this, even if the bench is killed


@contextlib.contextmanager
def cpu_hog(processes: int, seconds: float, nice: int = 0) -> Iterator[list[int]]:
    """``processes`` busy loops at ``nice`` in one new process group, SIGKILLed on leaving
    the block (a negative ``nice`` needs root)."""
    code = (
        "import os, time\n"
        f"os.setpriority(os.PRIO_PROCESS, 0, {nice})\n"
        f"end = time.monotonic() + {seconds + HOG_MARGIN_S}\n"
        "while time.monotonic() < end:\n"
        "    pass\n"
    )
    hogs: list[subprocess.Popen[bytes]] = []
    try:
        for _ in range(processes):
            group = hogs[0].pid if hogs else 0  # the first one leads the group
            hogs.append(
                subprocess.Popen(
                    [sys.executable, "-c", code], stdin=subprocess.DEVNULL, process_group=group
                )
            )
        yield [h.pid for h in hogs]
    finally:
        if hogs:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(hogs[0].pid, signal.SIGKILL)
        for hog in hogs:
            hog.wait(timeout=10.0)


def _reasons(status: dict[str, Any]) -> list[str] | None:
    """status.fusion's ``reasons`` as a list of strings (None when the key is absent)."""
    if "reasons" not in status:
        return None
    value = status["reasons"]
    if isinstance(value, dict):
        return [f"{k}: {v}" for k, v in value.items()]
    if isinstance(value, list | tuple):
        return [str(v) for v in value]
    return [str(value)] if value else []


@dataclass
class Second:
    """What arrived in one second of receive time."""

    skeletons: int = 0
    latency_ms: list[float] = field(default_factory=list)
    statuses: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class Timeline:
    start_ns: int
    seconds: dict[int, Second] = field(default_factory=dict)
    status_times: list[tuple[float, dict[str, Any]]] = field(default_factory=list)

    def add(self, got: Received) -> None:
        t_s = (got.received_ns - self.start_ns) / 1e9
        bucket = self.seconds.setdefault(math.floor(t_s), Second())
        if got.skeleton is not None:
            bucket.skeletons += 1
            bucket.latency_ms.append(got.end_to_end_ms())
        elif got.status is not None:
            bucket.statuses.append(got.status)
            self.status_times.append((t_s, got.status))

    def rate(self, second: int) -> int:
        return self.seconds.get(second, Second()).skeletons


def _read_until(probe: BusProbe, pipeline: Pipeline, timeline: Timeline, end: float) -> None:
    while time.monotonic() < end:
        if pipeline.exited() is not None:
            raise RuntimeError(f"kinectd run exited; see {pipeline.log_path}")
        got = probe.receive(timeout_s=min(0.1, max(end - time.monotonic(), 0.0)))
        if got is not None:
            timeline.add(got)


@dataclass(frozen=True)
class Phases:
    """Phase boundaries in seconds from the timeline's start."""

    hog_start_s: float
    hog_end_s: float
    end_s: float


def _run(args: argparse.Namespace, probe: BusProbe, pipeline: Pipeline) -> tuple[Timeline, Phases]:
    timeline = Timeline(start_ns=time.monotonic_ns())
    t0 = timeline.start_ns / 1e9
    # The probe (a subscriber like a game engine) is to measure the pipeline, not its own
    # starvation: above the hogs, once the pipeline's processes have started at nice 0.
    if args.probe_nice is not None:
        os.setpriority(os.PRIO_PROCESS, 0, args.probe_nice)
    _read_until(probe, pipeline, timeline, time.monotonic() + args.steady_s)
    hog_start = time.monotonic()
    processes = (os.cpu_count() or 1) * args.hogs_per_core
    with cpu_hog(processes, args.hog_s, args.hog_nice):
        _read_until(probe, pipeline, timeline, hog_start + args.hog_s)
    hog_end = time.monotonic()
    _read_until(probe, pipeline, timeline, hog_end + args.recover_s)
    return timeline, Phases(hog_start - t0, hog_end - t0, time.monotonic() - t0)


def _check(timeline: Timeline, phases: Phases, grace_s: float) -> dict[str, list[str]]:
    """Each target -> what violated it ([] when it passed)."""
    hog = range(math.ceil(phases.hog_start_s), math.floor(phases.hog_end_s))
    starved = [f"s{s}: {timeline.rate(s)}/s" for s in hog if timeline.rate(s) < MIN_RATE_UNDER_LOAD]
    health: list[str] = []
    judged = [
        (t, st)
        for t, st in timeline.status_times
        if phases.hog_start_s + grace_s <= t <= phases.hog_end_s
    ]
    if not judged:
        health.append("no status.fusion arrived during the hog")
    for t, st in judged:
        reasons = _reasons(st)
        if st.get("healthy", True):
            health.append(f"{t:.1f} s: healthy true")
        elif reasons is None:
            health.append(f"{t:.1f} s: healthy false but no 'reasons' key")
        elif not reasons:
            health.append(f"{t:.1f} s: healthy false with no reason")
    recovered = range(math.ceil(phases.hog_end_s + RECOVERY_S), math.floor(phases.end_s))
    slow = [
        f"s{s}: {timeline.rate(s)}/s" for s in recovered if timeline.rate(s) < MIN_RATE_RECOVERED
    ]
    return {
        f">= {MIN_RATE_UNDER_LOAD} skeletons/s every second of the hog": starved,
        f"healthy false with a reason during the hog (from +{grace_s:g} s)": health,
        f">= {MIN_RATE_RECOVERED} skeletons/s from {RECOVERY_S:g} s after the hog": slow,
    }


def _phase(second: int, phases: Phases) -> str:
    if second < phases.hog_start_s:
        return "steady"
    return "hog" if second < phases.hog_end_s else "recover"


def _table(timeline: Timeline, phases: Phases) -> list[dict[str, Any]]:
    rows = []
    for second in range(math.floor(phases.end_s)):
        bucket = timeline.seconds.get(second, Second())
        last = bucket.statuses[-1] if bucket.statuses else None
        rows.append(
            {
                "t_s": second,
                "phase": _phase(second, phases),
                "skeletons": bucket.skeletons,
                "latency_p50_ms": percentiles_ms(bucket.latency_ms)["p50"],
                "healthy": None if last is None else last.get("healthy"),
                "reasons": None if last is None else _reasons(last),
                "sensor_fps": None
                if last is None
                else {k: v.get("fps") for k, v in last.get("sensors", {}).items()},
            }
        )
    return rows


def _print(rows: list[dict[str, Any]], report: dict[str, Any]) -> None:
    print(
        f"{report['cores']} cores, {report['sensors']} sensors ({report['driver']}), hog: "
        f"{report['hog_processes']} busy loops at nice {report['hog_nice']} "
        f"for {report['hog_s']:g} s"
    )
    print(f"{'t s':>4} {'phase':<8} {'skel/s':>6} {'lat p50 ms':>10} {'healthy':>8}  reasons")
    for r in rows:
        healthy = "-" if r["healthy"] is None else str(r["healthy"]).lower()
        latency = "-" if r["latency_p50_ms"] is None else f"{r['latency_p50_ms']:.0f}"
        reasons = "-" if r["reasons"] is None else "; ".join(r["reasons"]) or "(none)"
        print(
            f"{r['t_s']:>4} {r['phase']:<8} {r['skeletons']:>6} {latency:>10} {healthy:>8}  "
            f"{reasons}"
        )
    steady = report["steady_skeletons_per_s_median"]
    if steady is not None and steady < MIN_RATE_RECOVERED:
        print(
            f"note: the steady phase already ran at {steady}/s (median) before the hog: the "
            "machine is busy, so the recovery target measures it, not only the pipeline"
        )
    for name, problems in report["targets"].items():
        shown = "" if not problems else ": " + ", ".join(problems[:12])
        more = f" (+{len(problems) - 12} more)" if len(problems) > 12 else ""
        print(f"{'FAIL' if problems else 'PASS'}  {name}{shown}{more}")


def _overload(args: argparse.Namespace, folder: Path) -> dict[str, Any]:
    log_path = args.out.with_suffix(".log")
    rig = warmed_up_rig(
        folder,
        log_path,
        sensors=args.sensors,
        driver=args.driver,
        takes=args.takes,
        take_s=args.take_s,
        warm_up_s=WARM_UP_S,
        startup_timeout_s=STARTUP_TIMEOUT_S,
    )
    with rig as (_, pipeline, probe):
        timeline, phases = _run(args, probe, pipeline)
    targets = _check(timeline, phases, args.health_grace_s)
    targets["no process left behind"] = [str(pid) for pid in pipeline.leftovers]
    rows = _table(timeline, phases)
    steady = [r["skeletons"] for r in rows if r["phase"] == "steady"]
    return {
        "cores": os.cpu_count(),
        "sensors": args.sensors,
        "driver": args.driver.value,
        "hog_processes": (os.cpu_count() or 1) * args.hogs_per_core,
        "hog_nice": args.hog_nice,
        "probe_nice": args.probe_nice,
        "hog_s": round(phases.hog_end_s - phases.hog_start_s, 2),
        "hog_start_s": round(phases.hog_start_s, 2),
        "hog_end_s": round(phases.hog_end_s, 2),
        "steady_skeletons_per_s_median": sorted(steady)[len(steady) // 2] if steady else None,
        "seconds": rows,
        "targets": targets,
        "failed": [name for name, problems in targets.items() if problems],
        "log": str(log_path),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steady-s", type=float, default=15.0)
    p.add_argument("--hog-s", type=float, default=20.0)
    p.add_argument("--recover-s", type=float, default=15.0)
    p.add_argument("--hogs-per-core", type=int, default=2)
    p.add_argument("--health-grace-s", type=float, default=3.0)
    # At nice 0 the pipeline's processes, which sleep between frames, win the scheduler
    # against busy loops and keep 30/s (healthy, truthfully); a hog at a higher priority
    # (another job of the studio's machine) is what takes the CPU away from them.
    p.add_argument("--hog-nice", type=int, default=-10, help="the hogs' nice (root for < 0)")
    p.add_argument(
        "--probe-nice",
        type=int,
        default=-15 if os.geteuid() == 0 else None,
        help="this bench's own nice once the pipeline runs (default -15 as root, else unchanged)",
    )
    p.add_argument("--sensors", type=int, default=4)
    p.add_argument("--driver", type=RigDriver, choices=list(RigDriver), default=RigDriver.REPLAY)
    p.add_argument("--take-s", type=float, default=10.0, help="replay: the take's length")
    p.add_argument("--takes", type=Path, default=Path("bench-out/takes"), help="take cache")
    p.add_argument("--out", type=Path, default=Path("bench-out/overload.json"))
    args = p.parse_args()
    if min(args.steady_s, args.hog_s, args.recover_s) <= 0 or args.hogs_per_core < 1:
        p.error("phases must be > 0 s and --hogs-per-core >= 1")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    raise_on_termination()
    try:
        with tempfile.TemporaryDirectory(prefix="kinectd-overload-") as tmp:
            report = _overload(args, Path(tmp))
    except (RuntimeError, BenchInterruptedError, KeyboardInterrupt) as exc:
        print(f"overload did not complete: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    _print(report["seconds"], report)
    print(f"wrote {args.out} (pipeline log {report['log']})")
    if report["failed"]:
        print("failed targets: " + "; ".join(report["failed"]))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
