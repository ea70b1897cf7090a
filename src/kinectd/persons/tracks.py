"""Person tracks with stable ids over a session, from per-set associations.

Shapes use fixed letters: J joints, B bodies of one sensor, P person tracks.

The tracker is pure: the caller passes each frame set's time, there is no clock, no thread
and no I/O, so a recorded take replays to the same ids and events.

Life of a track: a group of bodies no person accepts starts a *candidate*; it is
*confirmed* (gets the next person id, an "entered" event) after ``confirm_consecutive``
sets in a row or ``confirm_hits`` of its last ``confirm_window`` sets. A candidate missed
``candidate_max_misses`` sets in a row is dropped without an event (a reflection, a chair).
A confirmed person that is missed is matched in a second pass with the wider
``reid_gate_m`` for up to ``reid_window_s`` (re-identification after an occlusion); one
missed for longer than ``max_missing_s`` dies (a "left" event). Ids are never reused.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from kinectd.persons.association import (
    NUM_JOINTS,
    Association,
    AssociationParams,
    FloatArray,
    SensorBodies,
    associate,
    merge_members,
    torso_centroids,
)
from kinectd.validation import ParamError, check_range

_NS_PER_S = 1e9


class Prediction(Enum):
    """How a track's torso centroid is carried to the next set."""

    CONSTANT_VELOCITY = "constant_velocity"
    CONSTANT_POSITION = "constant_position"


class TrackStatus(Enum):
    CANDIDATE = "candidate"
    CONFIRMED = "confirmed"


class EventKind(Enum):
    ENTERED = "entered"
    LEFT = "left"


@dataclass(frozen=True)
class TrackerParams:
    """Birth, confirmation, death and prediction rules of :class:`PersonTracker`.

    Attributes:
        association: gates and costs of the per-set association.
        confirm_consecutive: N, sets in a row that confirm a candidate.
        confirm_hits: M, sets within the last ``confirm_window`` that confirm a candidate.
        confirm_window: K, the window of the M-of-K rule (K >= M).
        candidate_max_misses: consecutive misses that drop a candidate.
        max_missing_s: a confirmed person missed for longer than this dies ("left").
        reid_window_s: how long after its last sighting a missed person can still be
            re-identified; at most ``max_missing_s``, so a "left" is final.
        prediction: constant velocity or constant position.
        velocity_smoothing: weight of the newest velocity estimate (1: no smoothing).
        max_speed_mps: velocity estimates are clipped to this speed: a jump (a wrong body
            for one set) must not fling the prediction away.
        max_extrapolation_s: the prediction stops moving after this long without a sighting,
            since a person does not keep walking in a straight line behind an occluder.
    """

    association: AssociationParams = field(default_factory=AssociationParams)
    confirm_consecutive: int = 3
    confirm_hits: int = 4
    confirm_window: int = 6
    candidate_max_misses: int = 2
    max_missing_s: float = 1.0
    reid_window_s: float = 1.0
    prediction: Prediction = Prediction.CONSTANT_VELOCITY
    velocity_smoothing: float = 0.5
    max_speed_mps: float = 3.0
    max_extrapolation_s: float = 0.3

    def __post_init__(self) -> None:
        if not isinstance(self.association, AssociationParams):
            raise ParamError("association", "an AssociationParams", self.association)
        for key in (
            "confirm_consecutive",
            "confirm_hits",
            "confirm_window",
            "candidate_max_misses",
        ):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ParamError(key, "an integer", value)
            check_range(key, value, low=1)
        if self.confirm_window < self.confirm_hits:
            raise ParamError(
                "confirm_window",
                f"an integer >= confirm_hits ({self.confirm_hits})",
                self.confirm_window,
            )
        check_range("max_missing_s", self.max_missing_s, low=0.0)
        check_range("reid_window_s", self.reid_window_s, low=0.0, high=self.max_missing_s)
        if not isinstance(self.prediction, Prediction):
            raise ParamError(
                "prediction", f"one of {[m.value for m in Prediction]}", self.prediction
            )
        check_range("velocity_smoothing", self.velocity_smoothing, low=0.0, low_open=True, high=1.0)
        check_range("max_speed_mps", self.max_speed_mps, low=0.0, low_open=True)
        check_range("max_extrapolation_s", self.max_extrapolation_s, low=0.0)


@dataclass(frozen=True)
class PersonEvent:
    """A person entered (was confirmed) or left (died) at frame set time ``set_ts_ns``."""

    kind: EventKind
    person_id: int
    set_ts_ns: int


@dataclass(frozen=True)
class TrackedPerson:
    """A track after a set.

    Attributes:
        person_id: the stable id, None for a candidate.
        status: candidate or confirmed.
        centroid_m: (3,) torso centroid, world frame: observed in this set, else predicted.
        velocity_mps: (3,) the centroid's estimated velocity.
        members: (sensor index, body index) of the bodies assigned in this set.
        mirrored: per member, True where that body is labelled left/right swapped.
        missing_s: time since the last set the person was seen in (0 when seen now).
    """

    person_id: int | None
    status: TrackStatus
    centroid_m: FloatArray
    velocity_mps: FloatArray
    members: tuple[tuple[int, int], ...]
    mirrored: tuple[bool, ...]
    missing_s: float


@dataclass(frozen=True)
class TrackerUpdate:
    """What one :meth:`PersonTracker.update` produced.

    Attributes:
        set_ts_ns: the frame set's time.
        persons: the confirmed persons alive after the set (seen or missing), by id.
        candidates: the candidates alive after the set.
        events: "left" events first, then "entered", each in id order.
        association: the set's raw association (persons indexed as the tracks were before
            the set, then the new ones).
    """

    set_ts_ns: int
    persons: tuple[TrackedPerson, ...]
    candidates: tuple[TrackedPerson, ...]
    events: tuple[PersonEvent, ...]
    association: Association

    def person(self, person_id: int) -> TrackedPerson | None:
        return next((p for p in self.persons if p.person_id == person_id), None)


@dataclass
class _Track:
    status: TrackStatus
    person_id: int | None
    joints_m: FloatArray  # (J, 3), NaN where never seen
    centroid_m: FloatArray  # (3,)
    velocity_mps: FloatArray  # (3,)
    last_seen_ns: int
    hits: deque[bool]
    consecutive: int = 1
    misses: int = 0
    members: tuple[tuple[int, int], ...] = ()
    mirrored: tuple[bool, ...] = ()


class PersonTracker:
    """Keeps person tracks with stable ids across frame sets; see the module docstring."""

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params or TrackerParams()
        self._tracks: list[_Track] = []
        self._next_id = 1
        self._last_ts_ns: int | None = None

    def predicted_joints(self, set_ts_ns: int) -> FloatArray:
        """(P, J, 3) every track's joints carried to ``set_ts_ns``, in track order."""
        if not self._tracks:
            return np.zeros((0, NUM_JOINTS, 3))
        return np.stack([self._predict(t, set_ts_ns)[0] for t in self._tracks])

    def _predict(self, track: _Track, set_ts_ns: int) -> tuple[FloatArray, FloatArray]:
        if self.params.prediction is Prediction.CONSTANT_POSITION:
            return track.joints_m, track.centroid_m
        dt = min((set_ts_ns - track.last_seen_ns) / _NS_PER_S, self.params.max_extrapolation_s)
        shift = track.velocity_mps * max(dt, 0.0)
        return track.joints_m + shift, track.centroid_m + shift

    def update(self, sensors: Sequence[SensorBodies], set_ts_ns: int) -> TrackerUpdate:
        """Associate one frame set's bodies and advance the tracks.

        Args:
            sensors: every sensor's bodies in the world frame (a sensor that saw nobody
                passes zero bodies; its index still counts in ``members``).
            set_ts_ns: the set's time; must increase from call to call.
        """
        if self._last_ts_ns is not None and set_ts_ns <= self._last_ts_ns:
            raise ValueError(
                f"set_ts_ns {set_ts_ns} does not follow the previous set's {self._last_ts_ns}"
            )
        self._last_ts_ns = set_ts_ns
        params = self.params
        window_ns = params.reid_window_s * _NS_PER_S
        ref = self.predicted_joints(set_ts_ns)
        lost = np.array(
            [t.misses > 0 and t.status is TrackStatus.CONFIRMED for t in self._tracks],
            dtype=np.bool_,
        )
        recent = np.array(
            [set_ts_ns - t.last_seen_ns <= window_ns for t in self._tracks], dtype=np.bool_
        )
        missed = lost & recent
        if (lost & ~recent).any():
            # Past the re-identification window a person only waits to be declared gone:
            # a body turning up there now is someone else.
            ref = ref.copy()
            ref[lost & ~recent] = np.nan
        association = associate(sensors, ref, params.association, missed=missed)

        for index, track in enumerate(self._tracks):
            self._advance(track, index, association, sensors, set_ts_ns)
        for k in range(association.num_new):
            person = association.num_tracks + k
            joints, seen = merge_members(association, sensors, person)
            centroid = torso_centroids(joints[None], seen[None])[0]
            self._tracks.append(
                _Track(
                    status=TrackStatus.CANDIDATE,
                    person_id=None,
                    joints_m=joints,
                    centroid_m=centroid,
                    velocity_mps=np.zeros(3),
                    last_seen_ns=set_ts_ns,
                    hits=deque([True], maxlen=params.confirm_window),
                    members=association.members(person),
                    mirrored=_flags(association, person),
                )
            )

        events: list[PersonEvent] = []
        kept: list[_Track] = []
        max_missing_ns = params.max_missing_s * _NS_PER_S
        for track in self._tracks:
            if track.status is TrackStatus.CONFIRMED:
                if set_ts_ns - track.last_seen_ns > max_missing_ns:
                    if track.person_id is not None:
                        events.append(PersonEvent(EventKind.LEFT, track.person_id, set_ts_ns))
                    continue
            elif track.misses >= params.candidate_max_misses:
                continue
            kept.append(track)
        self._tracks = kept
        for track in self._tracks:
            if track.status is TrackStatus.CANDIDATE and (
                track.consecutive >= params.confirm_consecutive
                or sum(track.hits) >= params.confirm_hits
            ):
                track.status = TrackStatus.CONFIRMED
                track.person_id = self._next_id
                self._next_id += 1
                events.append(PersonEvent(EventKind.ENTERED, track.person_id, set_ts_ns))

        persons = tuple(
            self._public(t, set_ts_ns) for t in self._tracks if t.status is TrackStatus.CONFIRMED
        )
        candidates = tuple(
            self._public(t, set_ts_ns) for t in self._tracks if t.status is TrackStatus.CANDIDATE
        )
        return TrackerUpdate(
            set_ts_ns,
            tuple(sorted(persons, key=lambda p: p.person_id or 0)),
            candidates,
            tuple(events),
            association,
        )

    def _advance(
        self,
        track: _Track,
        index: int,
        association: Association,
        sensors: Sequence[SensorBodies],
        set_ts_ns: int,
    ) -> None:
        members = association.members(index)
        if not members:
            track.misses += 1
            track.consecutive = 0
            track.hits.append(False)
            track.members, track.mirrored = (), ()
            return
        params = self.params
        predicted, _ = self._predict(track, set_ts_ns)
        joints, seen = merge_members(association, sensors, index)
        centroid = torso_centroids(joints[None], seen[None])[0]
        dt = (set_ts_ns - track.last_seen_ns) / _NS_PER_S
        if dt > 0.0 and np.isfinite(centroid).all():
            measured = (centroid - track.centroid_m) / dt
            speed = float(np.linalg.norm(measured))
            if speed > params.max_speed_mps:
                measured *= params.max_speed_mps / speed
            a = params.velocity_smoothing
            track.velocity_mps = a * measured + (1.0 - a) * track.velocity_mps
        # Joints not seen in this set keep their predicted place, so the limb term still
        # has a full body to compare with while an arm is occluded.
        track.joints_m = np.where(seen[:, None], joints, predicted)
        if np.isfinite(centroid).all():
            track.centroid_m = centroid
        track.last_seen_ns = set_ts_ns
        track.misses = 0
        track.consecutive += 1
        track.hits.append(True)
        track.members = members
        track.mirrored = _flags(association, index)

    def _public(self, track: _Track, set_ts_ns: int) -> TrackedPerson:
        _, centroid = self._predict(track, set_ts_ns)
        return TrackedPerson(
            person_id=track.person_id,
            status=track.status,
            centroid_m=centroid.copy(),
            velocity_mps=track.velocity_mps.copy(),
            members=track.members,
            mirrored=track.mirrored,
            missing_s=(set_ts_ns - track.last_seen_ns) / _NS_PER_S,
        )


def _flags(association: Association, person: int) -> tuple[bool, ...]:
    return tuple(bool(association.mirrored[s][b]) for s, b in association.members(person))
