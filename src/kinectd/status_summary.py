"""The human summary of a fusion worker's status (``kinectd ctl status``; ``--json`` is raw).

Pure: a ``status.fusion`` dict in, text out. Keys a worker does not send (an older one) are
left out rather than failing.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def fusion_summary(status: Mapping[str, Any]) -> str:
    """A few lines: the verdict and its reasons first, then what it was judged on."""
    lines = _verdict(status)
    health: Mapping[str, Any] = status.get("health", {})
    if "window_s" in health:
        warm = " (warming up: rates not judged yet)" if health.get("warming_up") else ""
        lines.append(f"window:        last {health['window_s']:g} s{warm}")
    lines += _sensors(status.get("sensors", {}))
    lines.append(_sets(status, health))
    lines.append(_skeletons(status, health))
    lines.append(_latency(status, health))
    lines += _stages(status.get("stages_ms", {}))
    sync: Mapping[str, Any] = status.get("sync", {})
    if sync:
        counters = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in sync.items() if k != "clock")
        lines.append(f"sync:          clock {sync.get('clock', '?')}; {counters}")
    lines.append(f"subscriptions: {status.get('subscriptions', '?')}")
    lines.append(f"recording:     {status.get('recording') or 'none'}")
    lines.append(_bad_messages(status.get("bad_messages", {})))
    return "\n".join(lines) + "\n"


def _verdict(status: Mapping[str, Any]) -> list[str]:
    if status.get("healthy"):
        return ["fusion: healthy"]
    lines = ["fusion: UNHEALTHY"]
    lines += [f"  - {reason}" for reason in status.get("reasons", [])]
    if status.get("health", {}).get("feeds_watchdog") is False:
        lines.append("  (the worker's own fault: systemd's watchdog is not fed)")
    return lines


def _sensors(sensors: Mapping[str, Mapping[str, Any]]) -> list[str]:
    lines = ["sensors:"]
    for name, s in sensors.items():
        seen = s.get("last_seen_s")
        parts = [
            f"  {name:<8} {s.get('fps', 0.0):5.1f} fps",
            f"{s.get('frames', 0)} frames",
            f"{s.get('dropped', 0)} dropped",
            "never seen" if seen is None else f"seen {seen:.1f} s ago",
        ]
        offset = s.get("clock_offset_ms")
        if offset is not None:
            parts.append(f"offset {offset:.1f} ms" + (" DRIFTED" if s.get("clock_drifted") else ""))
        lines.append(", ".join(parts))
    return lines


def _share(part: float, whole: float) -> str:
    return f"{100.0 * part / whole:.0f} %" if whole else "-"


def _sets(status: Mapping[str, Any], health: Mapping[str, Any]) -> str:
    fused, complete = status.get("sets_fused", 0), status.get("complete_sets", 0)
    text = f"sets:          {fused} fused, {complete} complete ({_share(complete, fused)})"
    if "sets_per_s" in health:
        share = health.get("complete_share")
        recent = "-" if share is None else f"{100.0 * share:.0f} %"
        text += f"; recently {health['sets_per_s']:.1f}/s, {recent} complete"
    return text


def _skeletons(status: Mapping[str, Any], health: Mapping[str, Any]) -> str:
    rate = health.get("skeletons_per_s")
    text = "skeletons:     " + ("?" if rate is None else f"{rate:.1f}/s")
    kinds: Mapping[str, int] = status.get("skeletons", {})
    if kinds:
        text += "; " + ", ".join(f"{k} {v}" for k, v in kinds.items())
    speed = health.get("max_joint_speed_m_s")
    if speed is not None:
        text += f"; fastest joint {speed:.1f} m/s"
    if health.get("jumps"):
        text += f", {health['jumps']} jumps"
    return text


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f} ms"


def _latency(status: Mapping[str, Any], health: Mapping[str, Any]) -> str:
    latency: Mapping[str, float | None] = status.get("latency_ms", {})
    text = f"latency:       p50 {_ms(latency.get('p50'))}, p99 {_ms(latency.get('p99'))}"
    if "latency_budget_ms" in health:
        text += f" (budget {health['latency_budget_ms']:g} ms)"
    fuse: Mapping[str, float | None] = status.get("fuse_ms", {})
    if fuse.get("p50") is not None:
        text += f"; fusing p50 {_ms(fuse['p50'])}"
    return text


_STAGE_NAMES = {
    "capture": "capture",
    "transport": "transport",
    "matcher_wait": "matcher wait",
    "fuse": "fuse",
    "publish": "publish",
}


def _stages(stages: Mapping[str, Any]) -> list[str]:
    """Two lines: each stage's p50, then the means, which add up to the end-to-end mean."""
    if not stages.get("skeletons"):
        return []
    known = [k for k in _STAGE_NAMES if k in stages]
    p50s = ", ".join(f"{_STAGE_NAMES[k]} {_num(stages[k].get('p50'))}" for k in known)
    means = " + ".join(_num(stages[k].get("mean")) for k in known)
    total: Mapping[str, float | None] = stages.get("end_to_end", {})
    return [
        f"stages p50:    {p50s} ms",
        f"stages mean:   {means} = {_num(total.get('mean'))} ms end to end "
        f"(p99 {_ms(total.get('p99'))}; {stages['skeletons']} skeletons)",
    ]


def _num(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def _bad_messages(bad: Mapping[str, int]) -> str:
    if not bad:
        return "bad messages:  none"
    listed = "; ".join(f"{reason}: {count}" for reason, count in bad.items())
    return f"bad messages:  {sum(bad.values())} ({listed})"
