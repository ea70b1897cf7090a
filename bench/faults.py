"""Faults: one valid ``frame.k0`` stamped in the future, injected into a running pipeline.

A second publisher cannot bind a capture's endpoint, but the fusion worker's inbox only
connects to the endpoints its config names. So the bench runs the captures
(``kinectd run --no-fusion``, --sensors sensors replaying a simulated take, free loopback
ports) and the fusion worker (``kinectd fusion``) from two configs that differ in one
endpoint: the worker's k0 is this bench's relay, which forwards every ``frame.k0`` of the
real k0 capture unchanged except one, at --before-s, which it re-stamps --future-s ahead
(host and wall stamps; a clock step on the capture host looks the same). It subscribes to
``skeleton.unified`` and ``status.fusion`` and reports, per second, skeletons/s and
``healthy`` / ``reasons``, and for the windows of --after-s before and after the injection:
the frame sets not fused (one is due per frame period of [service] frame_rate_hz; one made
of the future-stamped frame does not count), the longest time without a skeleton, and the
matcher's counters.

Target (issue 15): the future frame costs at most one frame set: sets lost after the
injection minus those lost in the same time before it <= 1 (on a busy machine the
baseline itself varies: compare with the "before" column).

Usage: python bench/faults.py [--future-s 15 3600] [--before-s 20] [--after-s 20]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kinectd.config import Config
from kinectd.config_dump import dump_config
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import encode_frame, frame_from_envelope
from kinectd.transport import Publisher, Subscriber, Transport
from pipeline_probe import (
    BenchInterruptedError,
    BusProbe,
    Pipeline,
    Received,
    RigDriver,
    free_tcp_port,
    raise_on_termination,
    rig_config,
)

STARTUP_TIMEOUT_S = 90.0
WARM_UP_S = 5.0
MAX_EXTRA_SETS_LOST = 1
FUTURE_MARGIN_MS = 1000.0


class Relay:
    """frame.k0 from the capture's endpoint to the bench's, one frame re-stamped on demand."""

    def __init__(self, transport: Transport, source: str, sink: str, topic: str) -> None:
        self._sub: Subscriber = transport.subscriber([source], topics=[topic])
        self._pub: Publisher = transport.publisher(sink)
        self._shift_ns: int | None = None
        self.injected: dict[str, int] | None = None  # the re-stamped frame's stamps

    def inject_next(self, shift_ns: int) -> None:
        self._shift_ns = shift_ns

    def pump(self, timeout_s: float) -> None:
        parts = self._sub.recv(timeout_s)
        while parts is not None:
            if self._shift_ns is not None:
                frame = frame_from_envelope(decode(parts))
                future = dataclasses.replace(
                    frame,
                    host_ts_ns=frame.host_ts_ns + self._shift_ns,
                    wall_ts_ns=frame.wall_ts_ns + self._shift_ns,
                )
                parts = encode_frame(future)
                self.injected = {
                    "frame_index": frame.frame_index,
                    "host_ts_ns": future.host_ts_ns,
                    "shift_ns": self._shift_ns,
                    "sent_ns": time.monotonic_ns(),
                }
                self._shift_ns = None
            self._pub.send(parts)
            parts = self._sub.recv(0.0)


@dataclass
class Trace:
    skeletons: list[Received] = field(default_factory=list)
    statuses: list[Received] = field(default_factory=list)


def _configs(folder: Path, args: argparse.Namespace) -> tuple[Path, Path, Config, str, str]:
    """The captures' config, the fusion worker's (k0 on the relay), and k0's two endpoints."""
    capture_path, cfg = rig_config(folder, args.sensors, RigDriver.REPLAY, args.takes, args.take_s)
    relay = f"tcp://127.0.0.1:{free_tcp_port()}"
    k0 = cfg.sensors[0]
    sensors = (dataclasses.replace(k0, endpoint=relay), *cfg.sensors[1:])
    fusion_path = folder / "fusion.toml"
    fusion_path.write_text(dump_config(dataclasses.replace(cfg, sensors=sensors)))
    return capture_path, fusion_path, cfg, k0.endpoint, relay


def _record(probe: BusProbe, relay: Relay, trace: Trace, end: float, pipes: list[Pipeline]) -> None:
    while time.monotonic() < end:
        for pipe in pipes:
            if pipe.exited() is not None:
                raise RuntimeError(f"kinectd {pipe.command[0]} exited; see {pipe.log_path}")
        relay.pump(timeout_s=0.002)
        got = probe.receive(timeout_s=0.002)
        while got is not None:
            (trace.skeletons if got.skeleton is not None else trace.statuses).append(got)
            got = probe.receive(timeout_s=0.0)


def _from_the_future(r: Received) -> bool:
    """A skeleton whose newest capture stamp is ahead of its own arrival here."""
    return r.skeleton is not None and r.end_to_end_ms() < -FUTURE_MARGIN_MS


def _longest_silence_s(skeletons: list[Received], start_ns: int, end_ns: int) -> float:
    times = [start_ns, *(r.received_ns for r in skeletons), end_ns]
    return max(b - a for a, b in itertools.pairwise(times)) / 1e9


def _window(trace: Trace, start_ns: int, end_ns: int, period_ns: float) -> dict[str, Any]:
    inside = [r for r in trace.skeletons if start_ns <= r.received_ns < end_ns]
    usable = sum(1 for r in inside if not _from_the_future(r))
    return {
        "skeletons": len(inside),
        # One set per frame period is due; those made of the future-stamped frame don't count.
        "sets_lost": max(round((end_ns - start_ns) / period_ns) - usable, 0),
        "future_stamped_skeletons": sum(1 for r in inside if _from_the_future(r)),
        "longest_silence_s": round(_longest_silence_s(inside, start_ns, end_ns), 3),
    }


def _per_second(trace: Trace, start_ns: int, end_ns: int) -> list[dict[str, Any]]:
    rows = []
    for second in range(math.floor((end_ns - start_ns) / 1e9)):
        lo, hi = start_ns + second * 1_000_000_000, start_ns + (second + 1) * 1_000_000_000
        statuses = [r.status for r in trace.statuses if lo <= r.received_ns < hi and r.status]
        last = statuses[-1] if statuses else {}
        rows.append(
            {
                "t_s": second,
                "skeletons": sum(1 for r in trace.skeletons if lo <= r.received_ns < hi),
                "healthy": last.get("healthy"),
                "reasons": last.get("reasons"),
            }
        )
    return rows


def _scenario(args: argparse.Namespace, folder: Path, shift_s: float) -> dict[str, Any]:
    capture_path, fusion_path, cfg, k0_endpoint, relay_endpoint = _configs(folder, args)
    out = args.out.with_suffix("")
    captures = Pipeline(capture_path, Path(f"{out}-{shift_s:g}s-run.log"), ("run", "--no-fusion"))
    fusion = Pipeline(fusion_path, Path(f"{out}-{shift_s:g}s-fusion.log"), ("fusion",))
    period_ns = 1e9 / cfg.service.frame_rate_hz
    with contextlib.ExitStack() as stack:
        stack.enter_context(captures)
        stack.enter_context(fusion)
        transport = Transport()
        stack.callback(transport.close)
        relay = Relay(transport, k0_endpoint, relay_endpoint, "frame.k0")
        probe = stack.enter_context(BusProbe(cfg.service.skeleton_endpoint))
        trace = Trace()
        warm_end = time.monotonic() + STARTUP_TIMEOUT_S
        while not trace.skeletons and time.monotonic() < warm_end:
            _record(probe, relay, trace, time.monotonic() + 0.2, [captures, fusion])
        if not trace.skeletons:
            raise RuntimeError(f"no skeleton within {STARTUP_TIMEOUT_S:g} s; see {fusion.log_path}")
        _record(probe, relay, trace, time.monotonic() + WARM_UP_S, [captures, fusion])
        trace = Trace()
        start_ns = time.monotonic_ns()
        _record(probe, relay, trace, time.monotonic() + args.before_s, [captures, fusion])
        relay.inject_next(round(shift_s * 1e9))
        while relay.injected is None:
            _record(probe, relay, trace, time.monotonic() + 0.01, [captures, fusion])
        inject_ns = relay.injected["sent_ns"]
        _record(probe, relay, trace, time.monotonic() + args.after_s, [captures, fusion])
        end_ns = time.monotonic_ns()
    leftovers = captures.leftovers + fusion.leftovers
    window_ns = min(round(args.after_s * 1e9), inject_ns - start_ns)
    before = _window(trace, inject_ns - window_ns, inject_ns, period_ns)
    after = _window(trace, inject_ns, inject_ns + window_ns, period_ns)
    last_status = trace.statuses[-1].status if trace.statuses else {}
    extra = after["sets_lost"] - before["sets_lost"]
    return {
        "future_s": shift_s,
        "injected": relay.injected,
        "window_s": round(window_ns / 1e9, 2),
        "before": before,
        "after": after,
        "extra_sets_lost": extra,
        "passed": extra <= MAX_EXTRA_SETS_LOST and not leftovers,
        "left_behind_pids": leftovers,
        "last_status_sync": (last_status or {}).get("sync"),
        "last_status_bad_messages": (last_status or {}).get("bad_messages"),
        "seconds": _per_second(trace, start_ns, end_ns),
        "injected_at_s": round((inject_ns - start_ns) / 1e9, 2),
    }


def _print(r: dict[str, Any]) -> None:
    print(f"future frame +{r['future_s']:g} s, injected at {r['injected_at_s']:g} s:")
    print(" ".join(f"{row['t_s']}:{row['skeletons']}" for row in r["seconds"]))
    unhealthy = [
        f"{row['t_s']} ({'; '.join(map(str, row['reasons'])) if row['reasons'] else '-'})"
        for row in r["seconds"]
        if row["healthy"] is False
    ]
    print(f"  unhealthy seconds: {', '.join(unhealthy) if unhealthy else 'none'}")
    for name in ("before", "after"):
        w = r[name]
        print(
            f"  {r['window_s']:g} s {name}: {w['skeletons']} skeletons, {w['sets_lost']} sets "
            f"lost, longest silence {w['longest_silence_s']:.2f} s, "
            f"{w['future_stamped_skeletons']} skeletons carrying the future stamp"
        )
    print(f"  matcher: {r['last_status_sync']}")
    verdict = "PASS" if r["passed"] else "FAIL"
    print(f"{verdict}  +{r['future_s']:g} s costs {r['extra_sets_lost']} extra sets (target <= 1)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--future-s", type=float, nargs="+", default=[15.0, 3600.0])
    p.add_argument("--before-s", type=float, default=20.0)
    p.add_argument("--after-s", type=float, default=20.0)
    p.add_argument("--sensors", type=int, default=4)
    p.add_argument("--take-s", type=float, default=10.0, help="the replayed take's length")
    p.add_argument("--takes", type=Path, default=Path("bench-out/takes"), help="take cache")
    p.add_argument("--out", type=Path, default=Path("bench-out/faults.json"))
    args = p.parse_args()
    if args.before_s <= 0 or args.after_s <= 0 or args.sensors < 2:
        p.error("--before-s and --after-s must be > 0, --sensors >= 2")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    raise_on_termination()
    results = []
    try:
        for shift_s in args.future_s:
            with tempfile.TemporaryDirectory(prefix="kinectd-faults-") as tmp:
                results.append(_scenario(args, Path(tmp), shift_s))
            _print(results[-1])
    except (RuntimeError, BenchInterruptedError, KeyboardInterrupt) as exc:
        print(f"faults did not complete: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    report = {"cores": os.cpu_count(), "sensors": args.sensors, "scenarios": results}
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"{os.cpu_count()} cores; wrote {args.out}")
    return 0 if all(r["passed"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
