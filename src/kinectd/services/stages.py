"""Where a skeleton's latency goes, stage by stage (pure: stamps in, durations out).

Every stamp here is on the fusion host's monotonic clock. A capture's own stamps (exposure,
capture publish; ``CaptureStages``, on the capture host's clock) are moved onto it by the
frame's clock offset, which the fusion worker works out as it receives the frame (0 with
``sync_clock = monotonic``: one host, one clock). A skeleton's breakdown follows its newest
capture (the largest exposure stamp, as ``latency_ns`` does), through five stages:

=============  =====================================================================
capture        exposure -> capture publish (registration, tracker, building the frame)
transport      capture publish -> fusion receive (encoding, ZeroMQ, the inbox queue,
               decoding)
matcher_wait   fusion receive -> fuse start (waiting for the rest of the set)
fuse           fuse start -> fused (``Fuser.step``)
publish        fused -> skeleton publish (building the message)
=============  =====================================================================

They add up to ``end_to_end`` (exposure -> skeleton publish) exactly, per skeleton. Over a
window the means add up too (percentiles do not). A skeleton whose newest capture lacks a
stamp (a protocol 1.2 capture) has no breakdown: it is counted nowhere, not as bad.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping, Sequence

from kinectd.protocol.messages import FrameMessage, FusedFrameStages, SkeletonStages
from kinectd.services.health import percentiles_ms

STAGES = ("capture", "transport", "matcher_wait", "fuse", "publish")
END_TO_END = "end_to_end"
# Receipts kept per sensor for frames the matcher still holds: far more than it ever does
# (a set waits at most sync_wait_ms), so only frames it dropped fall out.
RECEIPTS_PER_SENSOR = 64


def stage_durations_ns(stages: SkeletonStages) -> dict[str, int] | None:
    """The five stages of the newest capture's path, and ``end_to_end``, in ns (None when a
    stamp of that path is unknown)."""
    if not stages.frames:
        return None
    newest = max(stages.frames, key=lambda f: f.exposure_ns)
    published, received = newest.capture_published_ns, newest.received_ns
    if published is None or received is None:
        return None
    return {
        "capture": published - newest.exposure_ns,
        "transport": received - published,
        "matcher_wait": stages.fuse_start_ns - received,
        "fuse": stages.fused_ns - stages.fuse_start_ns,
        "publish": stages.published_ns - stages.fused_ns,
        END_TO_END: stages.published_ns - newest.exposure_ns,
    }


def summary_ms(durations: Iterable[Mapping[str, int]]) -> dict[str, dict[str, float | None]]:
    """Per stage and ``end_to_end``: p50, p95, p99 (kinectd.services.health.percentiles_ms)
    and the mean, in ms."""
    rows = list(durations)
    out: dict[str, dict[str, float | None]] = {}
    for name in (*STAGES, END_TO_END):
        values = [row[name] for row in rows]
        out[name] = {**percentiles_ms(values), "mean": _mean_ms(values)}
    return out


def _mean_ms(values_ns: Sequence[int]) -> float | None:
    return round(sum(values_ns) / len(values_ns) / 1e6, 3) if values_ns else None


class Receipts:
    """When each pending frame reached the fusion worker, and its clock offset, until the
    set it is in is fused (bounded: a frame the matcher dropped falls out in time)."""

    def __init__(self, sensors: int) -> None:
        self._limit = RECEIPTS_PER_SENSOR * max(sensors, 1)
        self._by_frame: dict[tuple[str, int], tuple[int, int]] = {}

    def __len__(self) -> int:
        return len(self._by_frame)

    def add(self, frame: FrameMessage, received_ns: int, clock_offset_ns: int) -> None:
        """``clock_offset_ns`` moves the capture host's monotonic stamps onto the fusion's."""
        key = (frame.sensor, frame.host_ts_ns)
        self._by_frame.pop(key, None)  # a repeat goes to the back, as the newest
        self._by_frame[key] = (received_ns, clock_offset_ns)
        while len(self._by_frame) > self._limit:
            del self._by_frame[next(iter(self._by_frame))]

    def take(self, frame: FrameMessage) -> FusedFrameStages:
        """The frame's stamps on the fusion clock; forgets its receipt."""
        receipt = self._by_frame.pop((frame.sensor, frame.host_ts_ns), None)
        received_ns, offset_ns = (None, 0) if receipt is None else receipt
        exposure_ns, published_ns = frame.host_ts_ns, None
        if frame.stages is not None:
            exposure_ns, published_ns = frame.stages.exposure_ns, frame.stages.published_ns
        return FusedFrameStages(
            exposure_ns + offset_ns,
            None if published_ns is None else published_ns + offset_ns,
            received_ns,
        )


class StageWindow:
    """The stage breakdowns of the skeletons of the last ``window_ns``."""

    def __init__(self, window_ns: int) -> None:
        self._window_ns = window_ns
        self._rows: deque[tuple[int, dict[str, int]]] = deque()

    def add(self, now_ns: int, stages: SkeletonStages) -> None:
        durations = stage_durations_ns(stages)
        if durations is not None:
            self._rows.append((now_ns, durations))
        self._prune(now_ns)

    def report(self, now_ns: int) -> dict[str, object]:
        """status.fusion ``stages_ms``: ``skeletons`` (how many had a breakdown in the window)
        and, per stage and ``end_to_end``, p50 / p95 / p99 / mean in ms."""
        self._prune(now_ns)
        return {"skeletons": len(self._rows), **summary_ms(row for _, row in self._rows)}

    def _prune(self, now_ns: int) -> None:
        while self._rows and now_ns - self._rows[0][0] > self._window_ns:
            self._rows.popleft()
