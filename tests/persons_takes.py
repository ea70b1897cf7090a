"""Small hand-made fused recordings of several performers (protocol 1.4), for the tests of
``kinectd evaluate`` and ``kinectd export`` per person.

Everything is chosen to be exact in float32 (the skeletons' wire type): joints on a 1/16 m
grid, offsets of 1/8 m, so that the expected numbers can be computed by hand.

Shapes: P actors, T frame sets, J joints.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import SkeletonFlag, Terms, UnifiedSkeleton
from kinectd.protocol.messages import (
    FusedFrame,
    PersonEvent,
    PersonsMessage,
    SkeletonMessage,
    TruthMessage,
    encode_persons,
    encode_skeleton,
    encode_truth,
)
from kinectd.recording.mcap_file import RecordingWriter
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]

J = KINECT_V1.num_joints
SENSOR = "k1"
STEP_US = 33_333  # one frame set every 1/30 s


def pose(x_m: float) -> FloatArray:
    """(J, 3) a fixed pose standing at ``x_m``: joint j at (x, j / 16, 0)."""
    out = np.zeros((J, 3))
    out[:, 0] = x_m
    out[:, 1] = np.arange(J) / 16.0
    return out


def skeleton(positions_m: FloatArray, timestamp_us: int, flags: int = 0) -> UnifiedSkeleton:
    return UnifiedSkeleton(
        timestamp_us=timestamp_us,
        positions_m=np.asarray(positions_m, dtype=np.float64),
        orientations_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (J, 1)),
        states=np.full(J, TrackingState.TRACKED, dtype=np.uint8),
        source=np.zeros(J, dtype=np.int16),
        weights=np.ones((J, 1)),
        joint_flags=np.zeros(J, dtype=np.uint8),
        flags=SkeletonFlag(flags),
        sensors=(SENSOR,),
        facing=(SENSOR,),
        heading_world=np.array([0.0, 0.0, 1.0]),
        terms=Terms(0.0, 0.0, 0.0, 0.0),
    )


@dataclass
class PersonsTake:
    """A take: ``truth`` (P, T, J, 3) and ``tracks`` method -> person id -> {t: (J, 3)}
    (a person without an entry at t has no skeleton in that frame set)."""

    truth: FloatArray
    tracks: dict[str, dict[int | None, dict[int, FloatArray]]]
    events: list[PersonsMessage] = field(default_factory=list)

    @property
    def frames(self) -> int:
        return int(self.truth.shape[1])

    def track_array(self, method: str, person: int | None) -> FloatArray:
        """(T, J, 3) one person's skeletons, NaN where absent."""
        out = np.full((self.frames, J, 3), np.nan)
        for t, p in self.tracks[method][person].items():
            out[t] = p
        return out


def write_take(
    path: Path, take: PersonsTake, *, stagger_us: int = 0, with_truth: bool = True
) -> Path:
    """Write ``take`` as ``kinectd fuse`` would: per frame set the truth of its one capture
    (every actor), then each method's skeleton of each person, all under the set's ``seq``.
    ``stagger_us``: the k-th person's skeletons are stamped k * stagger_us later (a person's
    ``timestamp_us`` is the mean of its own captures'); without ``with_truth`` no truth is
    written (an imported take)."""
    with RecordingWriter(path, metadata={"sensors": SENSOR, "mode": "solve"}) as writer:
        events = sorted(take.events, key=lambda e: e.timestamp_us)
        for t in range(take.frames):
            stamp = (t + 1) * 1_000_000
            for e in [e for e in events if e.timestamp_us == t * STEP_US]:
                writer.write(encode_persons(e), stamp)
            truth = take.truth[:, t]
            if with_truth:
                writer.write(
                    encode_truth(
                        TruthMessage(
                            SENSOR,
                            t,
                            t * STEP_US * 1000,
                            truth[0],
                            other_actors_world_m=truth[1:] if len(truth) > 1 else None,
                        )
                    ),
                    stamp,
                )
            fused = (FusedFrame(SENSOR, t, stamp),)
            for method, persons in take.tracks.items():
                for k, (pid, by_t) in enumerate(persons.items()):
                    if t not in by_t:
                        continue
                    stamped = skeleton(by_t[t], t * STEP_US + k * stagger_us)
                    msg = SkeletonMessage(method, t, stamp, 0, fused, stamped, person_id=pid)
                    writer.write(encode_skeleton(msg), stamp)
    return path


def swap_take(methods: Mapping[str, float] | None = None, *, phantom: bool = True) -> PersonsTake:
    """Two actors, at x = 0 and x = 2 m, for 10 frame sets; persons 7 and 9 follow them
    (7 on actor 0, 9 on actor 1) until their ids swap after frame set 5; with ``phantom``,
    person 11 stands at x = 10 m in frame sets 2 and 3 (two false positives).

    ``methods``: method -> z error of person 7, metres (person 9 has twice that)."""
    methods = methods or {"unified": 0.125, "select": 0.0625}
    frames = 10
    truth = np.stack([np.stack([pose(0.0)] * frames), np.stack([pose(2.0)] * frames)])
    tracks: dict[str, dict[int | None, dict[int, FloatArray]]] = {}
    for method, err in methods.items():
        seven: dict[int, FloatArray] = {}
        nine: dict[int, FloatArray] = {}
        for t in range(frames):
            on_first = t < 6
            seven[t] = pose(0.0 if on_first else 2.0) + np.array([0.0, 0.0, err])
            nine[t] = pose(2.0 if on_first else 0.0) + np.array([0.0, 0.0, 2 * err])
        persons: dict[int | None, dict[int, FloatArray]] = {7: seven, 9: nine}
        if phantom:
            persons[11] = {2: pose(10.0), 3: pose(10.0)}
        tracks[method] = persons
    events = [
        PersonsMessage(PersonEvent.ENTERED, 7, 0, 0, (7,)),
        PersonsMessage(PersonEvent.ENTERED, 9, 0, 0, (7, 9)),
    ]
    return PersonsTake(truth, tracks, events)


def single_take(frames: int = 6, actors: Sequence[float] = (0.0,)) -> PersonsTake:
    """A one-person fuse (no person ids) of actors standing at ``actors`` x positions;
    ``unified`` follows actor 0 with a 1/8 m z error."""
    truth = np.stack([np.stack([pose(x)] * frames) for x in actors])
    unified = {t: pose(actors[0]) + np.array([0.0, 0.0, 0.125]) for t in range(frames)}
    return PersonsTake(truth, {"unified": {None: unified}})
