"""The frame sets the live fusion worker fused, rebuilt from a recording of the bus.

Every ``skeleton.unified`` names the captures it was made from (``fused``: sensor, seq, host
stamp). A recording of a live session (``kinectd record``) holds those skeletons and the
``frame.<sensor>`` messages, so the worker's own sets can be put together again and fused
offline (``kinectd fuse --sets live``) instead of matching the frames anew: the offline
matcher cannot know which frames came too late live, or which sets the worker skipped when
it fell behind. Fused from the worker's first set on (its skeleton ``seq`` 0) with the
same fusion parameters, the offline skeletons are the live ones, which
:class:`LiveComparison` checks.

Shapes: J joints.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.messages import FrameMessage, FusedFrame, skeleton_from_envelope
from kinectd.recording.mcap_file import RecordingError, read_recording

LIVE_TOPIC = "skeleton.unified"
# A capture missing this long after the other sensors' stamps passed its own is not coming
# (its sensor stopped): the sets after it need not wait, nor be held in memory, till the end.
_GIVE_UP_NS = 2_000_000_000


@dataclass(frozen=True)
class LiveSkeleton:
    """One skeleton the live worker published: its ``seq``, its captures and its pose.

    ``positions_m`` (J, 3) float32 as the wire carried it; ``flags`` its SkeletonFlag bits.
    """

    seq: int
    members: tuple[FusedFrame, ...]
    positions_m: npt.NDArray[np.float32]
    flags: int

    @property
    def newest_ns(self) -> int:
        return max(m.host_ts_ns for m in self.members)


def read_live_skeletons(recordings: Sequence[Path]) -> list[LiveSkeleton]:
    """The recordings' ``skeleton.unified`` messages in ``seq`` order (one per seq).

    Raises:
        RecordingError: none of the recordings has one, or one cannot be decoded.
    """
    by_seq: dict[int, LiveSkeleton] = {}
    for path in recordings:
        for rec in read_recording(path, topics=[LIVE_TOPIC]):
            if rec.topic != LIVE_TOPIC:
                continue  # "skeleton.unified" also prefixes longer names
            try:
                msg = skeleton_from_envelope(decode(rec.parts))
            except ProtocolError as exc:
                raise RecordingError(f"{path}: a bad {LIVE_TOPIC} message: {exc}") from exc
            positions = np.asarray(msg.skeleton.positions_m, dtype=np.float32)
            by_seq[msg.seq] = LiveSkeleton(msg.seq, msg.fused, positions, int(msg.skeleton.flags))
    if not by_seq:
        names = ", ".join(map(str, recordings))
        raise RecordingError(
            f"{names}: no {LIVE_TOPIC} messages; --sets live rebuilds the sets the live "
            f"worker fused from them (record the session with kinectd record)"
        )
    return [by_seq[seq] for seq in sorted(by_seq)]


@dataclass
class LiveSetStats:
    """How the rebuilding went: ``sets`` rebuilt, ``incomplete`` of them lacking a capture
    the worker had (the recorder lost it), ``first_seq`` the first skeleton's seq (> 0: the
    recording began after the worker's first set, whose state it cannot know)."""

    sets: int = 0
    incomplete: int = 0
    first_seq: int | None = None


def live_sets(
    frames: Iterable[FrameMessage],
    plan: Sequence[LiveSkeleton],
    sensors: Sequence[str],
    stats: LiveSetStats,
) -> Iterator[tuple[LiveSkeleton, list[FrameMessage]]]:
    """Each planned skeleton with its captures (in ``sensors`` order), in ``seq`` order.

    ``frames``: each sensor's in its own order (a recording's are in the order they reached
    the recorder, so sensors interleave by arrival, not by stamp): once a sensor's frame
    stamped after a set's member of that sensor has come, the member cannot come any more,
    so a set goes out when complete or then, without what is missing.
    """
    stats.first_seq = plan[0].seq if plan else None
    slots: dict[tuple[str, int, int], int] = {}
    for index, skeleton in enumerate(plan):
        for m in skeleton.members:
            slots[(m.sensor, m.seq, m.host_ts_ns)] = index
    found: dict[int, dict[str, FrameMessage]] = {}
    newest_ns: dict[str, int] = {}
    newest_all_ns = -(2**63)
    head = 0

    def gone(member: FusedFrame) -> bool:
        own_ns = newest_ns.get(member.sensor, member.host_ts_ns)
        return own_ns > member.host_ts_ns or newest_all_ns > member.host_ts_ns + _GIVE_UP_NS

    def ready(final: bool) -> Iterator[tuple[LiveSkeleton, list[FrameMessage]]]:
        nonlocal head
        while head < len(plan):
            skeleton, got = plan[head], found.get(head, {})
            missing = [m for m in skeleton.members if m.sensor not in got]
            if missing and not final and not all(gone(m) for m in missing):
                return  # a missing capture may still come
            found.pop(head, None)
            stats.sets += 1
            stats.incomplete += bool(missing)
            head += 1
            yield skeleton, [got[name] for name in sensors if name in got]

    for frame in frames:
        index = slots.pop((frame.sensor, frame.seq, frame.host_ts_ns), -1)
        if index >= head:  # -1: no set of the worker's holds it
            found.setdefault(index, {})[frame.sensor] = frame
        newest_ns[frame.sensor] = max(
            newest_ns.get(frame.sensor, frame.host_ts_ns), frame.host_ts_ns
        )
        newest_all_ns = max(newest_all_ns, frame.host_ts_ns)
        yield from ready(final=False)
    yield from ready(final=True)


@dataclass
class LiveComparison:
    """The offline skeletons against the live ones: ``compared`` sets, ``equal`` of them
    with the same float32 positions (NaN where NaN) and flags, the largest difference of a
    joint both place (metres) and the first live seq that differs."""

    compared: int = 0
    equal: int = 0
    max_difference_m: float = 0.0
    first_difference_seq: int | None = None

    def add(self, live: LiveSkeleton, positions_m: npt.NDArray[np.floating], flags: int) -> None:
        """One offline skeleton (``positions_m`` (J, 3), its flags) against ``live``."""
        positions = np.asarray(positions_m, dtype=np.float32)
        self.compared += 1
        same = np.array_equal(positions, live.positions_m, equal_nan=True)
        if same and flags == live.flags:
            self.equal += 1
            return
        if self.first_difference_seq is None:
            self.first_difference_seq = live.seq
        both = np.isfinite(positions).all(axis=1) & np.isfinite(live.positions_m).all(axis=1)
        if both.any():
            delta = np.linalg.norm(positions[both] - live.positions_m[both], axis=1)
            self.max_difference_m = max(self.max_difference_m, float(delta.max()))
