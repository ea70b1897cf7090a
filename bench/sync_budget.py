"""The matcher's wait budget: how long past a missing frame's due time a set waits for it.

A randomized sweep over rigs (2-16 sensors with random phases, drift, USB latency and jitter,
dropped frames and bursts: ``kinectd.sim.clocks.random_clock``), transport (0.2-2 ms per
link, 0-30 ms for a far host) and load (each frame held up by 5-60 ms with a probability
drawn in 0-3 %, as on a loaded host; ``--max-spike-prob 0``: a quiet one). Each draw is run
through the live matcher once per budget: frames are pushed when they arrive, and the matcher
is polled every millisecond in between.

Per budget, over the draws (median and worst):

- ``lost_share``: frames the matcher did not put in a set (dropped as late, mostly) of those
  an unbounded wait puts in a set (the same frames replayed with ``flush``);
- ``complete_share``: complete sets as a share of the unbounded wait's;
- ``wait_p99_ms``: the 99th percentile over sets of how long after the newest frame in it
  arrived the set was emitted (what the budget adds to the latency).

Pure: no sockets or threads; the matcher is driven by the simulated arrival times.
Usage: python bench/sync_budget.py [--draws 24] [--seconds 10] [--budgets 0 5 10 15 20 30 50]
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass

import numpy as np

from kinectd.sim.clocks import frame_times, random_clock
from kinectd.sync.matcher import FrameSet, FrameSetMatcher, MatcherParams

MS = 1_000_000
POLL_NS = MS
SENSOR_COUNTS = (2, 4, 8, 16)


@dataclass(frozen=True)
class Arrival:
    arrival_ns: int
    sensor: str
    ts_ns: int  # the capture host's stamp


def _draw(
    rng: np.random.Generator, sensors: int, seconds: float, max_spike_prob: float
) -> list[Arrival]:
    """One rig's frames, with their arrival times at the fusion host (sorted)."""
    link_ms = float(rng.choice([rng.uniform(0.2, 2.0), rng.uniform(0.0, 30.0)]))
    spike_prob = float(rng.uniform(0.0, max_spike_prob))
    arrivals: list[Arrival] = []
    for i in range(sensors):
        clock = random_clock(rng)
        samples = frame_times(clock, seconds, rng)
        stamps = samples.host_ts_ns
        delay_ns = rng.uniform(0.8, 1.2, stamps.size) * link_ms * MS
        spikes = rng.random(stamps.size) < spike_prob
        delay_ns = delay_ns + spikes * rng.uniform(5, 60, stamps.size) * MS
        arrival = np.maximum.accumulate(stamps + delay_ns.astype(np.int64))
        arrivals += [Arrival(int(a), f"k{i}", int(t)) for a, t in zip(arrival, stamps, strict=True)]
    arrivals.sort(key=lambda a: (a.arrival_ns, a.sensor))
    return arrivals


Item = tuple[str, int]  # (sensor, arrival_ns)


def _live(params: MatcherParams, arrivals: list[Arrival]) -> list[tuple[int, FrameSet[Item]]]:
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    out: list[tuple[int, FrameSet[Item]]] = []
    clock_ns: int | None = None
    for a in arrivals:
        while clock_ns is not None and clock_ns + POLL_NS < a.arrival_ns:
            clock_ns += POLL_NS
            out += [(clock_ns, s) for s in matcher.poll(clock_ns)]
        clock_ns = a.arrival_ns
        item = (a.sensor, a.arrival_ns)
        out += [(a.arrival_ns, s) for s in matcher.push(a.sensor, a.ts_ns, item, a.arrival_ns)]
    return out + [(-1, s) for s in matcher.flush()]


def _unbounded(params: MatcherParams, arrivals: list[Arrival]) -> list[FrameSet[Item]]:
    """Stamp order, waiting for everything: what the matcher can make of these frames."""
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    sets: list[FrameSet[Item]] = []
    for a in sorted(arrivals, key=lambda a: (a.ts_ns, a.sensor)):
        sets += matcher.push(a.sensor, a.ts_ns, (a.sensor, a.arrival_ns), a.ts_ns)
    return sets + matcher.flush()


def _measure(
    params: MatcherParams, arrivals: list[Arrival], ideal: list[FrameSet[Item]]
) -> dict[str, float]:
    live = _live(params, arrivals)
    matched = sum(len(s.frames) for _, s in live)
    ideal_matched = sum(len(s.frames) for s in ideal)
    waits_ms = [
        (at_ns - max(arrival for _, arrival in s.frames.values())) / MS
        for at_ns, s in live
        if at_ns >= 0
    ]
    return {
        "lost_share": max(ideal_matched - matched, 0) / max(ideal_matched, 1),
        "complete_share": sum(s.complete for _, s in live) / max(sum(s.complete for s in ideal), 1),
        "wait_p99_ms": float(np.percentile(waits_ms, 99)) if waits_ms else float("nan"),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--draws", type=int, default=24, help="random rigs (default 24)")
    parser.add_argument("--seconds", type=float, default=10.0, help="per draw (default 10)")
    parser.add_argument(
        "--budgets", type=float, nargs="+", default=[0, 5, 10, 15, 20, 30, 50], help="ms"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--max-spike-prob",
        type=float,
        default=0.03,
        help="frames held up 5-60 ms: each draw's share uniform in [0, this] (default 0.03; "
        "0: a quiet host)",
    )
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    rows: dict[float, list[dict[str, float]]] = {b: [] for b in args.budgets}
    for d in range(args.draws):
        sensors = SENSOR_COUNTS[d % len(SENSOR_COUNTS)]
        arrivals = _draw(rng, sensors, args.seconds, args.max_spike_prob)
        names = tuple(f"k{i}" for i in range(sensors))
        ideal = _unbounded(MatcherParams(sensors=names), arrivals)
        for budget_ms in args.budgets:
            params = MatcherParams(sensors=names, wait_budget_ns=round(budget_ms * MS))
            rows[budget_ms].append(_measure(params, arrivals, ideal))
    print(
        f"{os.cpu_count()} cores (a pure computation); {args.draws} random rigs of "
        f"{'/'.join(map(str, SENSOR_COUNTS))} sensors, {args.seconds:g} s each, "
        f"up to {100 * args.max_spike_prob:g} % of frames held up 5-60 ms"
    )
    print(
        "budget ms | lost frames median / worst | complete sets median / worst | "
        "wait p99 ms median / worst"
    )
    for budget_ms, measured in rows.items():
        lost = [m["lost_share"] for m in measured]
        complete = [m["complete_share"] for m in measured]
        wait = [m["wait_p99_ms"] for m in measured]
        print(
            f"{budget_ms:9g} | {100 * np.median(lost):6.2f} % / {100 * max(lost):6.2f} % | "
            f"{100 * np.median(complete):6.1f} % / {100 * min(complete):6.1f} % | "
            f"{np.median(wait):6.1f} / {max(wait):6.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
