"""Multi-person evaluation: CLEAR-MOT counts and per-actor metrics after a track assignment.

Pure numpy/scipy: arrays in, frozen dataclasses out; nothing here reads files or clocks. The
conventions are ``kinectd.evaluation.metrics``'s: positions in metres in one world frame,
NaN for missing data, ValueError naming the argument for bad shapes and parameters.

Shapes: P true actors, T frames, J joints, K predicted tracks. The truth is one (P, T, J, 3)
array, NaN where an actor is absent; the prediction is a mapping ``track id -> (T, J, 3)``,
NaN where that track has no skeleton. An actor (a track) is *present* in a frame when any of
its joints is finite there; the K axis follows the mapping's iteration order.

Distance and gate: a truth and a track are comparable in a frame only when both are present
and their distance (``distance``) is finite and at most ``gate_m``:

- ``"torso_centroid"`` (default): the distance between the centroids of the torso joints
  (``torso_joints``) finite in both skeletons, the same joints on each side so that a joint
  missing in one does not move the other's centroid. This is the default because identity
  is a question of *where the person is*, and the torso is what every tracker places well:
  a flailing arm, a left/right swap or a track with missing limbs still sits on the right
  person, and gating on MPJPE would turn such pose errors into misses and false positives,
  counting them twice (once here, once in the per-person MPJPE). It also keeps the gate's
  meaning independent of the pose: 0.5 m is about a body width, well above a tracker's
  torso error (centimetres) and lag, and about the distance between the torso centres of
  two people standing shoulder to shoulder.
- ``"mpjpe"``: the mean distance over the joints finite in both (the frame's MPJPE); stricter,
  for when a track must also get the pose roughly right to count.

Two things are computed:

- ``clear_mot``: CLEAR-MOT (Bernardin & Stiefelhagen 2008) per frame: last frame's matches
  are kept while still within the gate, the remaining truths and tracks are matched by the
  Hungarian method (most matches first, then the smallest total distance); misses (FN),
  false positives (FP), ID switches, fragmentations, MOTA and MOTP.
- ``assign_tracks``: one track per actor for the whole take (one-to-one, Hungarian on the
  number of frames within the gate); ``evaluate_multiperson`` does both and adds, per actor,
  the assigned track's coverage, MPJPE (``metrics.mpjpe_m``) and any other metric through
  a hook (``PersonResult``). ``assigned_track_array`` stacks the assigned tracks like the
  truth, (P, T, J, 3), for code that computes a method's metrics one actor at a time.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal, TypeVar

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from kinectd.evaluation.metrics import mpjpe_m
from kinectd.skeleton.topology import KINECT_V1, KINECT_V1_TORSO, Topology

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

TrackId = Hashable
TrackIdT = TypeVar("TrackIdT", bound=Hashable)
"""A track id type: the mapping's key type, kept through ``assign_tracks``."""
GateDistance = Literal["torso_centroid", "mpjpe"]
PairMetric = Callable[[FloatArray, FloatArray], Any]
"""A per-person metric hook: ``fn(pred, truth)``, both (T, J, 3), returning anything."""

GATE_M = 0.5
"""Default matching gate, metres (on the ``distance`` chosen)."""
TORSO_JOINTS: tuple[str, ...] = KINECT_V1_TORSO
"""Default torso joints (Kinect v1 names) for the ``"torso_centroid"`` distance."""

UNMATCHED = -1
"""``ClearMot.matched_track`` entry for an actor matched to no track in that frame."""


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class ClearMot:
    """CLEAR-MOT counts over a take.

    Attributes:
        frames: T.
        num_objects: truth objects over frames (sum over frames of the actors present): the
            MOTA denominator. Frames where an actor is absent are not counted.
        num_predictions: track skeletons over frames (sum over frames of the tracks present).
        matches: matched (actor, track) pairs over frames.
        misses: present actors left unmatched (FN), summed over frames.
        false_positives: present tracks left unmatched (FP), summed over frames.
        id_switches: matches whose track differs from the actor's previous match (in any
            earlier frame, not necessarily the last one).
        fragmentations: times an actor's matched status, over the frames it is present,
            resumes after an interruption (unmatched -> matched after its first match). An
            ID switch alone is no fragmentation: the actor stays matched.
        mota: 1 - (misses + false_positives + id_switches) / num_objects; NaN when
            num_objects is 0. Can be negative.
        motp_m: mean ``distance`` of the matched pairs, metres; NaN without matches.
        gate_m: the gate used, metres.
        distance: the distance used (``"torso_centroid"`` or ``"mpjpe"``).
        track_ids: the K track ids, in the order of the mapping.
        matched_track: (P, T) index into ``track_ids`` of each actor's match, ``UNMATCHED``
            (-1) where it has none (absent or missed).
        match_distance_m: (P, T) distance of each match, metres; NaN where unmatched.
        id_switches_per_actor: (P,) tuple of each actor's ID switches.
        fragmentations_per_actor: (P,) tuple of each actor's fragmentations.
        misses_per_actor: (P,) tuple of each actor's misses.
    """

    frames: int
    num_objects: int
    num_predictions: int
    matches: int
    misses: int
    false_positives: int
    id_switches: int
    fragmentations: int
    mota: float
    motp_m: float
    gate_m: float
    distance: GateDistance
    track_ids: tuple[TrackId, ...]
    matched_track: IntArray = field(repr=False, compare=False)
    match_distance_m: FloatArray = field(repr=False, compare=False)
    id_switches_per_actor: tuple[int, ...]
    fragmentations_per_actor: tuple[int, ...]
    misses_per_actor: tuple[int, ...]


@dataclass(frozen=True)
class PersonResult:
    """One true actor's metrics against the track assigned to it for the whole take.

    Attributes:
        actor: the actor's index p in the truth's P axis.
        track_id: the assigned track's id; None when no track is ever within the gate of
            this actor (or all such tracks went to other actors).
        frames_present: frames in which the actor is present.
        frames_both_present: frames in which the actor and the assigned track are both present.
        frames_covered: frames in which the assigned track is within the gate of the actor.
        covered_fraction: frames_covered / frames_present; NaN when the actor is never present.
        mpjpe_m: ``metrics.mpjpe_m`` of the assigned track against the actor over the frames
            both are present (including frames where the track is on someone else: holding
            the identity is part of the error); NaN without a track.
        extra: name -> value of each ``extra_metrics`` hook; None without a track.
    """

    actor: int
    track_id: TrackId | None
    frames_present: int
    frames_both_present: int
    frames_covered: int
    covered_fraction: float
    mpjpe_m: float
    extra: Mapping[str, Any]


@dataclass(frozen=True)
class MultiPersonResult:
    """``clear_mot``, the track assignment and the per-actor results over one take.

    Attributes:
        clear_mot: the CLEAR-MOT counts (top-level ``id_switches``, ``mota`` of a report).
        people: (P,) one ``PersonResult`` per true actor, in truth order (a report's
            ``methods.<name>.mpjpe_m`` and other metrics for each actor).
        assignment: (P,) the track id assigned to each actor, None for none.
    """

    clear_mot: ClearMot
    people: tuple[PersonResult, ...]
    assignment: tuple[TrackId | None, ...]

    @property
    def id_switches(self) -> int:
        return self.clear_mot.id_switches

    @property
    def mota(self) -> float:
        return self.clear_mot.mota


# --------------------------------------------------------------------------- validation


def _as_float(name: str, value: npt.ArrayLike) -> FloatArray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        kind = type(value).__name__
        raise ValueError(f"{name}: expected an array of numbers, got {kind}") from None


def _check_truth(truth: npt.ArrayLike) -> FloatArray:
    t = _as_float("truth", truth)
    if t.ndim != 4 or t.shape[3] != 3:
        raise ValueError(f"truth: expected shape (P, T, J, 3), got {t.shape}")
    return t


def _check_tracks(
    tracks: Mapping[TrackIdT, npt.ArrayLike], num_frames: int, num_joints: int
) -> tuple[tuple[TrackIdT, ...], FloatArray]:
    """The K ids and the tracks stacked as (K, T, J, 3)."""
    if not isinstance(tracks, Mapping):
        raise ValueError(
            f"tracks: expected a mapping track id -> (T, J, 3) array, got {type(tracks).__name__}"
        )
    ids = tuple(tracks)
    stacked = np.empty((len(ids), num_frames, num_joints, 3))
    for k, tid in enumerate(ids):
        name = f"tracks[{tid!r}]"
        a = _as_float(name, tracks[tid])
        if a.shape != (num_frames, num_joints, 3):
            raise ValueError(
                f"{name}: expected shape ({num_frames}, {num_joints}, 3) (T, J, 3) to match "
                f"truth, got {a.shape}"
            )
        stacked[k] = a
    return ids, stacked


def _check_gate(gate_m: float) -> float:
    if not (isinstance(gate_m, (int, float)) and np.isfinite(gate_m) and gate_m > 0.0):
        raise ValueError(f"gate_m: expected a finite number > 0 (metres), got {gate_m!r}")
    return float(gate_m)


def _torso_indices(
    distance: str, topology: Topology, torso_joints: Sequence[str], num_joints: int
) -> IntArray | None:
    """Joint indices the distance averages over; None for all joints (``"mpjpe"``)."""
    if distance == "mpjpe":
        return None
    if distance != "torso_centroid":
        raise ValueError(f"distance: expected 'torso_centroid' or 'mpjpe', got {distance!r}")
    if num_joints != topology.num_joints:
        raise ValueError(
            f"truth: expected shape (P, T, {topology.num_joints}, 3) for topology "
            f"{topology.name}, got J = {num_joints}"
        )
    unknown = [n for n in torso_joints if n not in topology.joints]
    if unknown or not torso_joints:
        raise ValueError(
            f"torso_joints: expected joint names of topology {topology.name}, got unknown {unknown}"
            if unknown
            else "torso_joints: expected at least one joint name"
        )
    return np.array([topology.index(n) for n in torso_joints], dtype=np.intp)


# --------------------------------------------------------------------------- distances


def _present(a: FloatArray) -> BoolArray:
    """(..., T) True where any joint of the (..., T, J, 3) skeletons is finite."""
    out: BoolArray = np.asarray(np.isfinite(a).all(axis=-1).any(axis=-1))
    return out


def _pair_distance(truth: FloatArray, track: FloatArray, centroid: bool) -> FloatArray:
    """(T,) distance between one (T, J', 3) truth and one track; NaN where not comparable."""
    both: BoolArray = np.asarray(np.isfinite(truth).all(axis=-1) & np.isfinite(track).all(axis=-1))
    count = both.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        if centroid:
            # Centroids over the joints finite on both sides, so a missing joint on one side
            # drops out of the other's centroid too.
            diff = np.where(both[..., None], truth - track, 0.0).sum(axis=-2)
            out: FloatArray = np.where(count > 0, np.linalg.norm(diff, axis=-1) / count, np.nan)
        else:
            err = np.linalg.norm(np.where(both[..., None], truth - track, 0.0), axis=-1)
            out = np.where(count > 0, err.sum(axis=-1) / count, np.nan)
    return out


def _distances(truth: FloatArray, tracks: FloatArray, joints: IntArray | None) -> FloatArray:
    """(P, K, T) distance of every (actor, track) pair per frame; NaN where not comparable."""
    t = truth if joints is None else truth[:, :, joints]  # (P, T, J', 3)
    p = tracks if joints is None else tracks[:, :, joints]  # (K, T, J', 3)
    out: FloatArray = np.full((t.shape[0], p.shape[0], t.shape[1]), np.nan)
    # Pair by pair rather than broadcast: (P, K, T, J, 3) temporaries would take hundreds of
    # megabytes for a ten-minute take with a few people and a dozen tracks.
    for i in range(t.shape[0]):
        for k in range(p.shape[0]):
            out[i, k] = _pair_distance(t[i], p[k], centroid=joints is not None)
    return out


def pair_distances_m(
    truth: npt.ArrayLike,
    tracks: Mapping[TrackIdT, npt.ArrayLike],
    *,
    distance: GateDistance = "torso_centroid",
    topology: Topology = KINECT_V1,
    torso_joints: Sequence[str] = TORSO_JOINTS,
) -> tuple[tuple[TrackIdT, ...], FloatArray]:
    """The gating distance between every actor and every track in every frame.

    Args:
        truth: (P, T, J, 3) true joint positions, metres; NaN where an actor is absent.
        tracks: track id -> (T, J, 3) predicted joint positions, metres; NaN where absent.
        distance: ``"torso_centroid"`` or ``"mpjpe"`` (module docstring).
        topology: names the joints for ``torso_joints`` (J must be its joint count when
            ``distance`` is ``"torso_centroid"``).
        torso_joints: joint names whose centroid is compared.

    Returns:
        The K track ids (mapping order) and (P, K, T) metres, NaN where the pair is not
        comparable (either absent, or no joint of the distance finite in both).
    """
    t = _check_truth(truth)
    joints = _torso_indices(distance, topology, torso_joints, t.shape[2])
    ids, stacked = _check_tracks(tracks, t.shape[1], t.shape[2])
    return ids, _distances(t, stacked, joints)


# --------------------------------------------------------------------------- CLEAR-MOT


def _hungarian(cost: FloatArray, valid: BoolArray) -> Iterator[tuple[int, int]]:
    """Pairs (row, col) of a one-to-one matching over ``valid`` entries: most pairs first,
    then the smallest total cost."""
    if not valid.any():
        return
    # An invalid entry costs more than all valid ones together, so the optimum never trades
    # a valid pair for a cheaper total: it maximises the number of valid pairs first.
    big = float(cost[valid].sum()) + 1.0
    rows, cols = linear_sum_assignment(np.where(valid, cost, big))
    for r, c in zip(rows, cols, strict=True):
        if valid[r, c]:
            yield int(r), int(c)


def _clear_mot(
    present_truth: BoolArray,
    present_track: BoolArray,
    dist: FloatArray,
    gate_m: float,
    distance: GateDistance,
    ids: tuple[TrackId, ...],
) -> ClearMot:
    num_actors, num_tracks, num_frames = dist.shape
    within = np.isfinite(dist) & (dist <= gate_m)
    matched = np.full((num_actors, num_frames), UNMATCHED, dtype=np.intp)
    match_dist = np.full((num_actors, num_frames), np.nan)
    last_track = np.full(num_actors, UNMATCHED, dtype=np.intp)  # previous match, any frame
    switches = np.zeros(num_actors, dtype=np.intp)
    false_pos = 0
    for t in range(num_frames):
        taken = np.zeros(num_tracks, dtype=np.bool_)
        # Bernardin & Stiefelhagen: a correspondence from the previous frame stands while it
        # is still within the gate, even if the Hungarian optimum would now prefer another.
        if t > 0:
            for i in np.flatnonzero(matched[:, t - 1] != UNMATCHED):
                k = int(matched[i, t - 1])
                if within[i, k, t]:
                    matched[i, t] = k
                    taken[k] = True
        rows = np.flatnonzero(present_truth[:, t] & (matched[:, t] == UNMATCHED))
        cols = np.flatnonzero(present_track[:, t] & ~taken)
        grid = np.ix_(rows, cols)
        for r, c in _hungarian(dist[:, :, t][grid], within[:, :, t][grid]):
            matched[rows[r], t] = cols[c]
            taken[cols[c]] = True
        for i in np.flatnonzero(matched[:, t] != UNMATCHED):
            k = int(matched[i, t])
            match_dist[i, t] = dist[i, k, t]
            if last_track[i] != UNMATCHED and last_track[i] != k:
                switches[i] += 1
            last_track[i] = k
        false_pos += int((present_track[:, t] & ~taken).sum())

    is_matched = matched != UNMATCHED
    misses = (present_truth & ~is_matched).sum(axis=1)
    frags = []
    for actor in range(num_actors):
        seq: BoolArray = is_matched[actor, present_truth[actor]]
        # Only resumptions count: the unmatched stretch before the first match is a late
        # start, and one after the last match an early end, neither a fragmentation.
        seq = seq[int(np.argmax(seq)) :] if seq.any() else seq[:0]
        frags.append(int((seq[1:] & ~seq[:-1]).sum()))
    num_objects = int(present_truth.sum())
    num_matches = int(is_matched.sum())
    fn, idsw = int(misses.sum()), int(switches.sum())
    mota = 1.0 - (fn + false_pos + idsw) / num_objects if num_objects else float("nan")
    motp = float(np.nanmean(match_dist)) if num_matches else float("nan")
    matched.flags.writeable = False
    match_dist.flags.writeable = False
    return ClearMot(
        frames=num_frames,
        num_objects=num_objects,
        num_predictions=int(present_track.sum()),
        matches=num_matches,
        misses=fn,
        false_positives=false_pos,
        id_switches=idsw,
        fragmentations=sum(frags),
        mota=mota,
        motp_m=motp,
        gate_m=gate_m,
        distance=distance,
        track_ids=ids,
        matched_track=matched,
        match_distance_m=match_dist,
        id_switches_per_actor=tuple(int(s) for s in switches),
        fragmentations_per_actor=tuple(frags),
        misses_per_actor=tuple(int(m) for m in misses),
    )


def clear_mot(
    truth: npt.ArrayLike,
    tracks: Mapping[TrackIdT, npt.ArrayLike],
    *,
    gate_m: float = GATE_M,
    distance: GateDistance = "torso_centroid",
    topology: Topology = KINECT_V1,
    torso_joints: Sequence[str] = TORSO_JOINTS,
) -> ClearMot:
    """CLEAR-MOT (Bernardin & Stiefelhagen 2008) of the tracks against the true actors.

    Per frame t: every (actor, track) matched in frame t - 1 stays matched if both are
    present and still within the gate; the other present actors and tracks are matched by
    the Hungarian method over the pairs within the gate (the most pairs, then the smallest
    total distance). A match whose track differs from the actor's previous match (in any
    earlier frame) is an ID switch; a present actor left unmatched is a miss, a present
    track left unmatched a false positive. The gate is inclusive (distance <= gate_m).

    Args:
        truth: (P, T, J, 3) true joint positions, metres; NaN where an actor is absent.
        tracks: track id -> (T, J, 3) predicted joint positions, metres; NaN where absent.
        gate_m: the matching gate, metres, > 0.
        distance: ``"torso_centroid"`` (default) or ``"mpjpe"`` (module docstring).
        topology: names the joints for ``torso_joints``.
        torso_joints: joint names whose centroid is compared (``"torso_centroid"``).

    Returns:
        The counts and ratios (``ClearMot``).
    """
    gate = _check_gate(gate_m)
    t = _check_truth(truth)
    joints = _torso_indices(distance, topology, torso_joints, t.shape[2])
    ids, stacked = _check_tracks(tracks, t.shape[1], t.shape[2])
    dist = _distances(t, stacked, joints)
    return _clear_mot(_present(t), _present(stacked), dist, gate, distance, ids)


# --------------------------------------------------------------------------- assignment


def _assign(dist: FloatArray, gate_m: float) -> tuple[IntArray, IntArray]:
    """(P,) track index per actor (-1 for none) and (P, K) frames within the gate."""
    within = np.isfinite(dist) & (dist <= gate_m)
    count = within.sum(axis=2)  # (P, K)
    num_actors, num_tracks = count.shape
    out = np.full(num_actors, UNMATCHED, dtype=np.intp)
    if num_actors == 0 or num_tracks == 0:
        return out, count
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, np.where(within, dist, 0.0).sum(axis=2) / count, gate_m)
    # Frames covered decide; the mean distance only breaks ties. Each tie term is below
    # 1 / (n + 1) for n = min(P, K) assigned pairs, so their sum (< 1) cannot outweigh one
    # frame of coverage.
    tie = (mean / gate_m) / (min(num_actors, num_tracks) + 1)
    rows, cols = linear_sum_assignment(-count.astype(np.float64) + tie)
    for r, c in zip(rows, cols, strict=True):
        if count[r, c] > 0:
            out[r] = c
    return out, count


def assign_tracks(
    truth: npt.ArrayLike,
    tracks: Mapping[TrackIdT, npt.ArrayLike],
    *,
    gate_m: float = GATE_M,
    distance: GateDistance = "torso_centroid",
    topology: Topology = KINECT_V1,
    torso_joints: Sequence[str] = TORSO_JOINTS,
) -> tuple[TrackIdT | None, ...]:
    """The one track that best covers each true actor over the whole take.

    One-to-one (Hungarian): maximises the total number of frames in which an actor's track
    is within the gate of it (an ID-level assignment in the spirit of IDF1, independent of
    the frame-by-frame CLEAR-MOT matching); among equally covering assignments, the one with
    the smaller mean distance over the covered frames. An actor that no remaining track ever
    comes within the gate of gets None.

    Args:
        truth: (P, T, J, 3) true joint positions, metres; NaN where an actor is absent.
        tracks: track id -> (T, J, 3) predicted joint positions, metres; NaN where absent.
        gate_m, distance, topology, torso_joints: as for ``clear_mot``.

    Returns:
        (P,) the track id assigned to each actor, None for none.
    """
    gate = _check_gate(gate_m)
    ids, dist = pair_distances_m(
        truth, tracks, distance=distance, topology=topology, torso_joints=torso_joints
    )
    index, _ = _assign(dist, gate)
    return tuple(None if k == UNMATCHED else ids[k] for k in index)


def assigned_track_array(
    truth: npt.ArrayLike,
    tracks: Mapping[TrackIdT, npt.ArrayLike],
    assignment: Sequence[TrackIdT | None],
) -> FloatArray:
    """Each actor's assigned track stacked like the truth, for per-actor metric code.

    Args:
        truth: (P, T, J, 3) true joint positions, metres (gives the shape).
        tracks: track id -> (T, J, 3) predicted joint positions, metres.
        assignment: (P,) track id per actor, None for none (``assign_tracks``).

    Returns:
        (P, T, J, 3) metres: actor p's assigned track, all NaN for an actor without one.
    """
    t = _check_truth(truth)
    ids, stacked = _check_tracks(tracks, t.shape[1], t.shape[2])
    if len(assignment) != t.shape[0]:
        raise ValueError(
            f"assignment: expected {t.shape[0]} entries (P,) to match truth, got {len(assignment)}"
        )
    out: FloatArray = np.full(t.shape, np.nan)
    for p, tid in enumerate(assignment):
        if tid is None:
            continue
        if tid not in tracks:
            raise ValueError(f"assignment: track id {tid!r} (actor {p}) is not in tracks")
        out[p] = stacked[ids.index(tid)]
    return out


def _person(
    actor: int,
    truth: FloatArray,
    track: FloatArray | None,
    track_id: TrackId | None,
    covered: int,
    extra_metrics: Mapping[str, PairMetric],
) -> PersonResult:
    present = _present(truth)
    frames_present = int(present.sum())
    fraction = covered / frames_present if frames_present else float("nan")
    if track is None:
        return PersonResult(
            actor=actor,
            track_id=None,
            frames_present=frames_present,
            frames_both_present=0,
            frames_covered=0,
            covered_fraction=0.0 if frames_present else float("nan"),
            mpjpe_m=float("nan"),
            extra=MappingProxyType({name: None for name in extra_metrics}),
        )
    both = present & _present(track)
    # The hooks see only the frames both exist, in place (NaN elsewhere) so that the time
    # axis is kept for metrics over consecutive frames.
    pred = np.where(both[:, None, None], track, np.nan)
    true = np.where(both[:, None, None], truth, np.nan)
    return PersonResult(
        actor=actor,
        track_id=track_id,
        frames_present=frames_present,
        frames_both_present=int(both.sum()),
        frames_covered=covered,
        covered_fraction=fraction,
        mpjpe_m=mpjpe_m(pred, true),
        extra=MappingProxyType({name: fn(pred, true) for name, fn in extra_metrics.items()}),
    )


def _check_extra(extra_metrics: Mapping[str, PairMetric] | None) -> Mapping[str, PairMetric]:
    if extra_metrics is None:
        return {}
    if not isinstance(extra_metrics, Mapping) or not all(
        isinstance(k, str) and callable(v) for k, v in extra_metrics.items()
    ):
        raise ValueError("extra_metrics: expected a mapping name -> callable(pred, truth)")
    return extra_metrics


def evaluate_multiperson(
    truth: npt.ArrayLike,
    tracks: Mapping[TrackIdT, npt.ArrayLike],
    *,
    gate_m: float = GATE_M,
    distance: GateDistance = "torso_centroid",
    topology: Topology = KINECT_V1,
    torso_joints: Sequence[str] = TORSO_JOINTS,
    extra_metrics: Mapping[str, PairMetric] | None = None,
) -> MultiPersonResult:
    """CLEAR-MOT, the track assignment and every actor's metrics against its track.

    Args:
        truth: (P, T, J, 3) true joint positions, metres; NaN where an actor is absent.
        tracks: track id -> (T, J, 3) predicted joint positions, metres; NaN where absent.
        gate_m, distance, topology, torso_joints: as for ``clear_mot``.
        extra_metrics: name -> ``fn(pred, truth)`` called per actor with its assigned track
            and its truth, both (T, J, 3) and NaN outside the frames where both are present;
            e.g. ``{"bone_length_std_m": lambda p, t: bone_length_std_m(p)}`` or
            ``{"lr_swap_rate": lr_swap_rate}``. Not called for an actor without a track.

    Returns:
        ``MultiPersonResult``: ``clear_mot``, ``people`` (P,) and ``assignment`` (P,).
    """
    gate = _check_gate(gate_m)
    hooks = _check_extra(extra_metrics)
    t = _check_truth(truth)
    joints = _torso_indices(distance, topology, torso_joints, t.shape[2])
    ids, stacked = _check_tracks(tracks, t.shape[1], t.shape[2])
    dist = _distances(t, stacked, joints)
    mot = _clear_mot(_present(t), _present(stacked), dist, gate, distance, ids)
    index, count = _assign(dist, gate)
    people = tuple(
        _person(
            p,
            t[p],
            None if k == UNMATCHED else stacked[k],
            None if k == UNMATCHED else ids[k],
            0 if k == UNMATCHED else int(count[p, k]),
            hooks,
        )
        for p, k in enumerate(index)
    )
    assignment = tuple(None if k == UNMATCHED else ids[k] for k in index)
    return MultiPersonResult(clear_mot=mot, people=people, assignment=assignment)
