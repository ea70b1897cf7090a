"""``kinectd evaluate`` of a take of several performers: person skeletons -> arrays.

A multi-person fuse (protocol 1.4) writes one ``skeleton.<method>`` message per person per
frame set, each with its ``person_id`` and the set's ``timestamp_us``; the truths
(``truth.<sensor>``) carry every actor (``TruthMessage.actors_world_m``). This module lines
them up into the arrays :func:`kinectd.evaluation.persons_report.persons_report` takes:

- Frame sets: the distinct ``seq`` of the ``skeleton.unified`` messages, ascending (a
  multi-person ``kinectd fuse`` gives every person's message of a set the set's ``seq``;
  their ``timestamp_us`` differ, each the mean of that person's own captures'). A set's time
  is the mean of its messages' ``timestamp_us``. A frame set in which no person was output
  has no message and is not seen.
- Truth of a set: per actor, the mean of the truths of the captures its unified messages
  were fused from (the single-person rule, ``kinectd.offline.evaluate``); an actor absent
  (NaN) at one of those captures is absent from the set, and a set with a capture without
  truth has none (all NaN).
- A one-person fuse of a take of several actors (no person ids, truth of several actors):
  each method's one stream is one track, id ``ANONYMOUS``, over the sets by ``seq``.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from kinectd.evaluation.persons_report import ANONYMOUS, UNIFIED, persons_report
from kinectd.evaluation.report import SENSOR_PREFIX
from kinectd.protocol.messages import FusedFrame, PersonEvent, SkeletonMessage
from kinectd.skeleton.topology import KINECT_V1

if TYPE_CHECKING:  # evaluate imports this module: no import cycle at run time
    from kinectd.offline.evaluate import FusedRecording

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class PersonFrames:
    """A fused recording's person skeletons over its T frame sets.

    Attributes:
        seqs: (T,) each frame set's ``seq``.
        times_us: (T,) each frame set's time: its skeletons' mean ``timestamp_us``.
        truth_m: (P, T, J, 3) every actor's truth, metres; NaN where absent or unknown;
            P = 0 without any truth.
        tracks: method -> person id -> (T, J, 3) that person's skeletons, NaN elsewhere.
        flags: method -> person id -> (T,) their ``SkeletonFlag`` bits, 0 elsewhere.
        messages: method -> person id -> {frame-set index: its message}.
    """

    seqs: list[int]
    times_us: IntArray
    truth_m: FloatArray
    tracks: dict[str, dict[int, FloatArray]]
    flags: dict[str, dict[int, IntArray]]
    messages: dict[str, dict[int, dict[int, SkeletonMessage]]]


def is_multiperson(fused: FusedRecording) -> bool:
    """Whether the recording needs the persons block: skeletons with person ids, or truth
    of more than one actor."""
    if any(fused.person_skeletons.values()):
        return True
    return any(
        t.other_actors_world_m is not None and len(t.other_actors_world_m) > 0
        for t in fused.truths.values()
    )


def _set_truth(fused: FusedRecording, captures: Sequence[FusedFrame]) -> FloatArray | None:
    """(A, J, 3) the actors' mean truth over the captures, None if any lacks one."""
    truths = [fused.truths.get((f.sensor, f.seq)) for f in captures]
    if not truths or any(t is None for t in truths):
        return None
    actors = [t.actors_world_m() for t in truths if t is not None]
    count = max(a.shape[0] for a in actors)
    j = actors[0].shape[1]
    # A capture may know fewer actors (an older writer): the ones it lacks are unknown.
    padded = [np.concatenate([a, np.full((count - a.shape[0], j, 3), np.nan)]) for a in actors]
    mean: FloatArray = np.mean(padded, axis=0)
    return mean


def _messages(fused: FusedRecording) -> dict[str, list[SkeletonMessage]]:
    """Every method's messages: the person skeletons, else the one-person streams."""
    if any(fused.person_skeletons.values()):
        return {m: list(v) for m, v in fused.person_skeletons.items() if v}
    return {m: list(v.values()) for m, v in fused.skeletons.items() if v}


def person_frames(fused: FusedRecording) -> PersonFrames:
    """The person skeletons and the actors' truth as arrays (module docstring)."""
    msgs = _messages(fused)
    keys = sorted({msg.seq for msg in msgs.get(UNIFIED, [])})
    index = {k: i for i, k in enumerate(keys)}
    num_frames = len(keys)
    j = KINECT_V1.num_joints
    messages: dict[str, dict[int, dict[int, SkeletonMessage]]] = {}
    duplicates = 0
    for name, items in sorted(msgs.items()):
        if name.startswith(SENSOR_PREFIX):
            continue
        out: dict[int, dict[int, SkeletonMessage]] = {}
        for msg in items:
            t = index.get(msg.seq)
            if t is None:
                continue  # a set without a unified skeleton: not one of the frame sets
            pid = msg.person_id if msg.person_id is not None else ANONYMOUS
            if t in out.setdefault(pid, {}):
                duplicates += 1
                continue
            out[pid][t] = msg
        messages[name] = out
    if duplicates:
        log.warning("%d skeletons repeat a person in a frame set: the first one kept", duplicates)
    unified = messages.get(UNIFIED, {})
    times = np.array(
        [
            round(np.mean([m[t].skeleton.timestamp_us for m in unified.values() if t in m]))
            for t in range(num_frames)
        ],
        dtype=np.int64,
    )
    truth = _truth(fused, unified, num_frames, j)
    tracks: dict[str, dict[int, FloatArray]] = {}
    flags: dict[str, dict[int, IntArray]] = {}
    for name, by_person in messages.items():
        tracks[name], flags[name] = {}, {}
        for pid, by_set in sorted(by_person.items()):
            pos = np.full((num_frames, j, 3), np.nan)
            f = np.zeros(num_frames, dtype=np.int64)
            for t, msg in by_set.items():
                pos[t] = msg.skeleton.positions_m
                f[t] = int(msg.skeleton.flags)
            tracks[name][pid], flags[name][pid] = pos, f
    return PersonFrames(keys, times, truth, tracks, flags, messages)


def _truth(
    fused: FusedRecording,
    unified: Mapping[int, Mapping[int, SkeletonMessage]],
    num_frames: int,
    num_joints: int,
) -> FloatArray:
    per_set: list[FloatArray | None] = []
    for t in range(num_frames):
        captures: dict[tuple[str, int], FusedFrame] = {}
        for by_set in unified.values():
            if t in by_set:
                captures.update({(f.sensor, f.seq): f for f in by_set[t].fused})
        per_set.append(_set_truth(fused, list(captures.values())))
    actors = max((a.shape[0] for a in per_set if a is not None), default=0)
    out = np.full((actors, num_frames, num_joints, 3), np.nan)
    for t, a in enumerate(per_set):
        if a is not None:
            out[: a.shape[0], t] = a
    return out


def primary_person(frames: PersonFrames, assignment: Sequence[object]) -> int | None:
    """The person the single-person part of the report is about: the one assigned to actor
    0 (whose truth that part judges against), else the one with the most skeletons."""
    unified = frames.messages.get(UNIFIED, {})
    if assignment and isinstance(assignment[0], int) and assignment[0] in unified:
        return assignment[0]
    counts = Counter({pid: len(by_set) for pid, by_set in unified.items()})
    if not counts:
        return None
    return min(counts, key=lambda pid: (-counts[pid], pid))


def with_person(fused: FusedRecording, frames: PersonFrames, person: int) -> FusedRecording:
    """``fused`` with ``skeletons`` holding one person's skeletons (under their frame sets'
    ``seq``), for the single-person evaluation."""
    skeletons: dict[str, dict[int, SkeletonMessage]] = dict(fused.skeletons)
    for name, by_person in frames.messages.items():
        by_set = by_person.get(person, {})
        skeletons[name] = {frames.seqs[t]: msg for t, msg in by_set.items()}
    return dataclasses.replace(fused, skeletons=skeletons)


def persons_block(
    fused: FusedRecording, frames: PersonFrames, *, frame_time_s: float
) -> dict[str, Any]:
    """The report's multi-person keys (``persons_report``), plus the ``persons`` topic's
    events (``person_events``: how many persons entered and left)."""
    times_s = frames.times_us.astype(np.float64) / 1e6
    step = times_s if (np.diff(times_s) > 0).all() else None
    if frames.truth_m.shape[0] == 0:
        # No truth (an imported take): nothing to match the tracks against.
        block: dict[str, Any] = {
            "persons": [],
            "person_ids": [p for p in sorted(frames.tracks.get(UNIFIED, {})) if p != ANONYMOUS],
            **dict.fromkeys(
                (
                    "id_switches",
                    "mota",
                    "motp_m",
                    "fragmentations",
                    "false_positives",
                    "misses",
                )
            ),
        }
    else:
        block = persons_report(
            frames.truth_m,
            frames.tracks,
            flags=frames.flags,
            frame_time_s=frame_time_s,
            times_s=step,
        )
    events = Counter(e.event for e in fused.person_events)
    block["person_events"] = {e.value: events.get(e, 0) for e in PersonEvent}
    return block
