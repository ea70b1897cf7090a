"""Soak: the whole live pipeline for --minutes, its memory, completeness, seq and latency.

Starts ``kinectd run`` (the supervisor, one ``kinectd capture`` per sensor, the fusion
worker) with a temporary config.toml of --sensors sensors (default 4, the default ring) on
free loopback TCP ports, and subscribes to ``skeleton.unified`` and
``status.fusion`` over ZeroMQ like any client. Once the first skeleton came and --warm-up-s
passed, it measures for --minutes. The sensors (--driver) replay a simulated take in a loop
at its recorded pace, as ``kinectd demo`` does (default; the take, --take-s long, is
simulated once into bench-out/takes/), or run the simulator live (``driver = "sim"``: on two
cores four live renderers publish a few frames per second, so that measures the machine).

- RSS (VmRSS from /proc/<pid>/status) of the supervisor and each of its children, every
  --sample-s (15 s); growth per process from the first minute of samples after one minute
  (at half the window for windows shorter than two minutes) to the last minute, medians of
  four samples each (one sample alone swings with the frames a process holds);
- skeletons received against expected: [service] frame_rate_hz (30 Hz, the simulated Kinect
  v1's nominal rate; each simulated sensor's clock drifts by at most +-50 ppm) times the
  window; the simulated sensors drop ~1 % of frames each, but a set is fused from the
  sensors that are there, so one skeleton per frame period is due (the replayed take loops
  with its frame counter and clock continued, so its rate stays 30 Hz across laps);
- gaps in skeleton.unified's ``seq`` (and restarts of the fusion worker: seq going back);
- latency percentiles: end to end, this process's arrival time minus the host stamp of the
  newest capture a skeleton fused (one host, one monotonic clock), and the message's own
  ``latency_ns`` (the fusion worker's publication minus that stamp).

At the end it prints a table, checks the targets (>= 99.5 % of expected skeletons, no seq
gap, RSS growth < 5 MB per process after the first minute) and writes --out (JSON). The
pipeline runs in its own process group: on any exit (the end, Ctrl-C, SIGTERM, an error)
it gets SIGTERM, then the whole group SIGKILL, and the group is checked empty.

Usage: python bench/soak.py --minutes 10 [--sensors 4] [--driver replay|sim]
       [--out bench-out/soak.json]
Exit code 0 when every target passed, 1 when one failed, 2 when the pipeline did not run or
the soak was interrupted (Ctrl-C, SIGTERM: the JSON then holds what was measured so far).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline_probe import (
    BenchInterruptedError,
    BusProbe,
    Pipeline,
    RigDriver,
    SeqCounter,
    percentiles_ms,
    process_tree,
    raise_on_termination,
    rss_mb,
    warmed_up_rig,
)

TARGET_RECEIVED_PCT = 99.5
TARGET_RSS_GROWTH_MB = 5.0
RSS_BASELINE_S = 60.0  # growth counts from the first minute on
GROWTH_SAMPLES = 4  # a minute of samples at the default 15 s
STARTUP_TIMEOUT_S = 90.0


@dataclass
class Rss:
    """RSS samples (seconds into the window, MB) of one role's processes."""

    samples: list[tuple[float, float]] = field(default_factory=list)
    pids: list[int] = field(default_factory=list)  # more than one: the process was restarted

    def growth_mb(self, baseline_s: float) -> float | None:
        """The median of the last GROWTH_SAMPLES samples minus that of the first as many
        from ``baseline_s`` on: a capture's RSS swings by +-6 MB with the 1.5 MB frames it
        holds at the instant of a sample, which last-minus-first would report as growth."""
        later = [mb for t, mb in self.samples if t >= baseline_s]
        if len(later) < 2 or len(self.pids) != 1:
            return None
        n = max(1, min(GROWTH_SAMPLES, len(later) // 2))
        return float(np.median(later[-n:]) - np.median(later[:n]))


@dataclass
class Soak:
    window_s: float
    sample_s: float
    latency_end_to_end_ms: list[float] = field(default_factory=list)
    latency_published_ms: list[float] = field(default_factory=list)
    seq: SeqCounter = field(default_factory=SeqCounter)
    received: int = 0
    rss: dict[str, Rss] = field(default_factory=dict)
    status: dict[str, Any] | None = None  # the last status.fusion
    unhealthy_statuses: int = 0
    statuses: int = 0
    # status.fusion reasons by kind (the text before its first number), for what was wrong
    reason_kinds: dict[str, int] = field(default_factory=dict)
    interrupted: bool = False

    def sample_rss(self, pid: int, t_s: float) -> None:
        for role, member in process_tree(pid).items():
            mb = rss_mb(member)
            if mb is None:
                continue
            entry = self.rss.setdefault(role, Rss())
            if member not in entry.pids:
                entry.pids.append(member)
            entry.samples.append((round(t_s, 1), round(mb, 2)))


def _measure(probe: BusProbe, pipeline: Pipeline, soak: Soak) -> float:
    """Read the bus for the window (or until Ctrl-C / SIGTERM: ``soak.interrupted``); the
    time measured in seconds."""
    start = time.monotonic()
    try:
        _read(probe, pipeline, soak, start)
    except (KeyboardInterrupt, BenchInterruptedError):
        soak.interrupted = True
    elapsed = min(time.monotonic() - start, soak.window_s)
    soak.sample_rss(pipeline.pid, elapsed)  # the last sample: at the end of the window
    return elapsed


def _read(probe: BusProbe, pipeline: Pipeline, soak: Soak, start: float) -> None:
    end = start + soak.window_s
    next_sample = start
    while True:
        now = time.monotonic()
        if now >= end:
            return
        if now >= next_sample:
            soak.sample_rss(pipeline.pid, now - start)
            next_sample += soak.sample_s
        if pipeline.exited() is not None:
            raise RuntimeError(f"kinectd run exited during the soak; see {pipeline.log_path}")
        got = probe.receive(timeout_s=min(0.2, max(end - now, 0.0)))
        if got is None:
            continue
        if got.status is not None:
            soak.status = got.status
            soak.statuses += 1
            soak.unhealthy_statuses += not got.status.get("healthy", False)
            for reason in got.status.get("reasons", []):
                kind = re.split(r"\d", str(reason), maxsplit=1)[0].strip()
                soak.reason_kinds[kind] = soak.reason_kinds.get(kind, 0) + 1
            continue
        if got.skeleton is None or got.received_ns > round(end * 1e9):
            continue
        soak.received += 1
        soak.seq.add(got.skeleton.seq)
        soak.latency_end_to_end_ms.append(got.end_to_end_ms())
        soak.latency_published_ms.append(got.skeleton.latency_ns / 1e6)


def _report(
    soak: Soak, elapsed_s: float, rate_hz: float, args: argparse.Namespace
) -> dict[str, Any]:
    expected = rate_hz * elapsed_s
    baseline_s = RSS_BASELINE_S if soak.window_s >= 2 * RSS_BASELINE_S else soak.window_s / 2
    growth = {role: r.growth_mb(baseline_s) for role, r in sorted(soak.rss.items())}
    received_pct = 100.0 * soak.received / expected if expected > 0 else 0.0
    targets = {
        "received_pct >= 99.5": received_pct >= TARGET_RECEIVED_PCT,
        "no seq gap": soak.seq.gaps == 0 and soak.seq.restarts == 0,
        "rss growth < 5 MB per process": all(
            g is not None and g < TARGET_RSS_GROWTH_MB for g in growth.values()
        ),
    }
    status = soak.status or {}
    return {
        "cores": os.cpu_count(),
        "sensors": args.sensors,
        "driver": args.driver.value,
        "window_s": round(elapsed_s, 1),
        "rate_hz": rate_hz,
        "expected": round(expected, 1),
        "received": soak.received,
        "received_pct": round(received_pct, 3),
        "seq_gaps": soak.seq.gaps,
        "seq_missing": soak.seq.missing,
        "seq_restarts": soak.seq.restarts,
        "latency_end_to_end_ms": percentiles_ms(soak.latency_end_to_end_ms),
        "latency_published_ms": percentiles_ms(soak.latency_published_ms),
        "rss_baseline_s": baseline_s,
        "rss_growth_mb": {k: None if v is None else round(v, 2) for k, v in growth.items()},
        "rss_samples_mb": {role: r.samples for role, r in sorted(soak.rss.items())},
        "restarted": sorted(role for role, r in soak.rss.items() if len(r.pids) > 1),
        "status_messages": soak.statuses,
        "status_unhealthy": soak.unhealthy_statuses,
        "status_reasons": dict(sorted(soak.reason_kinds.items(), key=lambda kv: -kv[1])),
        "fusion_sets_fused": status.get("sets_fused"),
        "fusion_complete_sets": status.get("complete_sets"),
        "fusion_sync": status.get("sync"),
        "fusion_bad_messages": status.get("bad_messages"),
        "targets": targets,
        "passed": all(targets.values()),
    }


def _print(report: dict[str, Any]) -> None:
    print(
        f"{report['cores']} cores, {report['sensors']} sensors ({report['driver']}), "
        f"{report['window_s']:g} s measured"
    )
    print(
        f"skeletons: {report['received']} received of {report['expected']:g} expected "
        f"({report['rate_hz']:g} Hz x window) = {report['received_pct']:.2f} %"
    )
    print(
        f"seq: {report['seq_gaps']} gaps ({report['seq_missing']} missing), "
        f"{report['seq_restarts']} restarts"
    )
    for name in ("latency_end_to_end_ms", "latency_published_ms"):
        p = report[name]
        print(f"{name}: p50 {p['p50']} p95 {p['p95']} p99 {p['p99']}")
    print(
        f"{'process':<14} {'first MB':>9} {'last MB':>9} "
        f"{'growth MB after ' + format(report['rss_baseline_s'], 'g') + ' s':>24}"
    )
    for role, samples in report["rss_samples_mb"].items():
        growth = report["rss_growth_mb"][role]
        if growth is not None:
            shown = f"{growth:+.2f}"
        elif role in report["restarted"]:
            shown = "n/a (restarted)"
        else:
            shown = "n/a (few samples)"
        print(f"{role:<14} {samples[0][1]:>9.1f} {samples[-1][1]:>9.1f} {shown:>24}")
    print(
        f"status.fusion: {report['status_messages']} messages, "
        f"{report['status_unhealthy']} unhealthy"
    )
    for kind, count in report["status_reasons"].items():
        print(f"  {count:>5}  {kind}")
    for name, ok in report["targets"].items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")


def _soak(args: argparse.Namespace, folder: Path) -> dict[str, Any]:
    log_path = args.out.with_suffix(".log")
    rig = warmed_up_rig(
        folder,
        log_path,
        sensors=args.sensors,
        driver=args.driver,
        takes=args.takes,
        take_s=args.take_s,
        warm_up_s=args.warm_up_s,
        startup_timeout_s=STARTUP_TIMEOUT_S,
    )
    with rig as (cfg, pipeline, probe):
        soak = Soak(window_s=args.minutes * 60.0, sample_s=args.sample_s)
        elapsed = _measure(probe, pipeline, soak)
    report = _report(soak, elapsed, cfg.service.frame_rate_hz, args)
    report["left_behind_pids"] = pipeline.leftovers
    report["interrupted"] = soak.interrupted
    report["targets"]["no process left behind"] = not pipeline.leftovers
    report["targets"]["ran the whole window"] = not soak.interrupted
    report["passed"] = all(report["targets"].values())
    report["log"] = str(log_path)
    return report


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0, help="length of the measured window")
    p.add_argument("--sensors", type=int, default=4)
    p.add_argument("--driver", type=RigDriver, choices=list(RigDriver), default=RigDriver.REPLAY)
    p.add_argument("--take-s", type=float, default=10.0, help="replay: the take's length")
    p.add_argument("--takes", type=Path, default=Path("bench-out/takes"), help="take cache")
    p.add_argument("--sample-s", type=float, default=15.0, help="RSS sampling period")
    p.add_argument("--warm-up-s", type=float, default=5.0, help="after the first skeleton")
    p.add_argument("--out", type=Path, default=Path("bench-out/soak.json"))
    args = p.parse_args()
    if args.minutes <= 0 or args.sample_s <= 0 or args.sensors < 1:
        p.error("--minutes and --sample-s must be > 0, --sensors >= 1")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    raise_on_termination()
    try:
        with tempfile.TemporaryDirectory(prefix="kinectd-soak-") as tmp:
            report = _soak(args, Path(tmp))
    except (RuntimeError, BenchInterruptedError, KeyboardInterrupt) as exc:
        print(f"soak did not complete: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    _print(report)
    print(f"wrote {args.out} (pipeline log {report['log']})")
    if report["interrupted"]:
        return 2
    return 0 if report["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
