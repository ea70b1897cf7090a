"""Whether one sensor's frames come from one publisher: streams of ``seq``.

Every capture process numbers its frames ``seq`` 0, 1, 2, ... from its start. One sensor's
frames from one process therefore rise (with gaps where frames were lost); a restarted
process starts a new stream (seq back near 0) and the old one goes quiet. Frames that switch
*back* to a stream that had been left, while it is still alive, or that repeat a live
stream's seq (no publisher sends one seq twice), come from two publishers at once: a second
``kinectd capture`` for the sensor, an old process that did not die, or a spoofer publishing
``frame.<sensor>`` on an endpoint the fusion worker subscribes to (with CURVE off, anyone who
can bind one can). The frames cannot tell which one is genuine: this says so, and the
fusion worker warns and counts it.

Not detected: a single publisher impersonating a sensor whose own capture is down (its
stream simply replaces the old one, as a restart does). CURVE (``[security] curve``) is what
prevents spoofing; this only makes it visible.

Pure: no clock of its own (the caller passes its monotonic time).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

# Frames lost between two of one stream (dropped at a high-water mark, a stalled worker):
# up to 10 s at 30 fps still continue the stream.
MAX_SEQ_GAP: Final = 300
# A stream silent this long has ended (its process died or restarted).
STREAM_TIMEOUT_NS: Final = 1_000_000_000
SECOND_PUBLISHER_WARNING: Final = (
    "frame.%s comes from two publishers at once (their seq streams interleave): a second "
    "capture process, an old one still running, or a spoofer on an endpoint this worker "
    "subscribes to; the frames cannot tell which is genuine. Counted from now on in "
    "status.fusion second_publishers; [security] curve = true admits only known keys"
)


@dataclass
class _Stream:
    last_seq: int
    last_ns: int


@dataclass
class _SensorStreams:
    streams: list[_Stream] = field(default_factory=list)  # the current one last
    switches: int = 0


class SourceTracker:
    """Per sensor, the live seq streams; :meth:`observe` flags frames of a second one."""

    def __init__(self) -> None:
        self._sensors: dict[str, _SensorStreams] = {}

    def observe(self, sensor: str, seq: int, now_ns: int) -> bool:
        """Take one frame of ``sensor``; True if it repeats a live stream's seq or switches
        back to another live stream than the previous frame's (two publishers)."""
        state = self._sensors.setdefault(sensor, _SensorStreams())
        live = [s for s in state.streams if now_ns - s.last_ns <= STREAM_TIMEOUT_NS]
        repeated = next((s for s in live if s.last_seq == seq), None)
        if repeated is not None:
            repeated.last_ns = now_ns
            state.switches += 1
            return True
        stream = _continued(live, seq)
        switched = stream is not None and stream is not live[-1]
        if stream is None:
            stream = _Stream(seq, now_ns)  # a new process (or the first frame)
        else:
            live.remove(stream)
        stream.last_seq, stream.last_ns = seq, now_ns
        # Two streams suffice to see an interleaving; a third would be a third publisher.
        state.streams = [*live[-2:], stream]
        if switched:
            state.switches += 1
        return switched

    def switches(self, sensor: str) -> int:
        """How many frames of ``sensor`` were flagged by :meth:`observe`."""
        state = self._sensors.get(sensor)
        return 0 if state is None else state.switches


def _continued(live: list[_Stream], seq: int) -> _Stream | None:
    """The live stream ``seq`` continues: the current one if it can, else the closest."""
    candidates = [s for s in live if s.last_seq < seq <= s.last_seq + MAX_SEQ_GAP]
    if not candidates:
        return None
    if live[-1] in candidates:
        return live[-1]
    return max(candidates, key=lambda s: s.last_seq)
