"""Which sensor body belongs to which person, for one synchronized frame set.

Shapes use fixed letters: J joints (Kinect v1, 20), B bodies of one sensor, P persons (the
references the bodies are matched against), K new persons started in this set.

Every sensor is solved on its own with the Hungarian method over a gated cost, so a sensor
gives at most one body to a person and a body goes to at most one person: two persons'
joints never end up in one skeleton. Bodies no person accepts are grouped across sensors
into new persons (again at most one body per sensor each), instead of being forced onto
the nearest existing person.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from kinectd.skeleton.topology import KINECT_V1, KINECT_V1_TORSO, mirror_permutation
from kinectd.validation import ParamError, check_range

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

TORSO_JOINTS: tuple[str, ...] = KINECT_V1_TORSO
NUM_JOINTS = KINECT_V1.num_joints
_TORSO_MASK: BoolArray = np.zeros(NUM_JOINTS, dtype=np.bool_)
_TORSO_MASK[[KINECT_V1.index(name) for name in TORSO_JOINTS]] = True
_MIRROR: IntArray = mirror_permutation(KINECT_V1)

# Dummy columns cost more than any gated pair, so the solver takes every pairing the gate
# allows before it starts a new person; forbidden pairs cost more than a dummy column.
_NEW_COST = 1.0e3
_FORBIDDEN_COST = 1.0e6

UNUSABLE = -1
"""Marks a body with too few tracked torso joints to be placed (``Association.person``)."""
_FREE = -2  # a usable body no track took, until the new persons are formed


class LimbTerm(Enum):
    """When the cost adds the mean joint distance to the torso-centroid distance."""

    NEVER = "never"
    NEAR = "near"  # only for persons with another person closer than ``near_m``
    ALWAYS = "always"


class MirrorHandling(Enum):
    """Whether a body may be matched with its left/right labels swapped."""

    DETECT = "detect"  # a sensor behind a person reports it mirrored: try both labellings
    OFF = "off"  # take every body as reported


@dataclass(frozen=True)
class AssociationParams:
    """Gates and cost weights of the per-set association.

    Attributes:
        gate_m: largest torso-centroid distance at which a body may join a tracked person
            (or a new person's first body); beyond it the body starts a new person.
        reid_gate_m: the same for a person that was missed in the previous set: its
            prediction has drifted during the occlusion, so the gate is wider.
        near_m: persons whose centroids are closer than this to another person are "near";
            with ``LimbTerm.NEAR`` only their costs get the limb term.
        limb_weight: weight of the limb term (mean joint distance, metres) in the cost.
        limb_term: when the limb term is added.
        mirror: whether to try the left/right swapped labelling.
        mirror_margin_m: the swapped labelling is taken only when its mean joint distance is
            lower by at least this much (a front view is not flipped on noise).
        min_torso_joints: fewest tracked torso joints a body needs to be placed at all.
        min_limb_joints: fewest joints a body and a person must share for the limb term and
            the mirror decision; with fewer the body is taken as reported, torso only.
    """

    gate_m: float = 0.5
    reid_gate_m: float = 1.0
    near_m: float = 1.0
    limb_weight: float = 1.0
    limb_term: LimbTerm = LimbTerm.NEAR
    mirror: MirrorHandling = MirrorHandling.DETECT
    mirror_margin_m: float = 0.02
    min_torso_joints: int = 2
    min_limb_joints: int = 4

    def __post_init__(self) -> None:
        check_range("gate_m", self.gate_m, low=0.0, low_open=True)
        check_range("reid_gate_m", self.reid_gate_m, low=self.gate_m)
        check_range("near_m", self.near_m, low=0.0)
        check_range("limb_weight", self.limb_weight, low=0.0)
        check_range("mirror_margin_m", self.mirror_margin_m, low=0.0)
        for key in ("min_torso_joints", "min_limb_joints"):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ParamError(key, "an integer", value)
        check_range("min_torso_joints", self.min_torso_joints, low=1, high=len(TORSO_JOINTS))
        check_range("min_limb_joints", self.min_limb_joints, low=1, high=NUM_JOINTS)
        if not isinstance(self.limb_term, LimbTerm):
            raise ParamError("limb_term", f"one of {[m.value for m in LimbTerm]}", self.limb_term)
        if not isinstance(self.mirror, MirrorHandling):
            raise ParamError("mirror", f"one of {[m.value for m in MirrorHandling]}", self.mirror)


@dataclass(frozen=True)
class SensorBodies:
    """The bodies one sensor reported in a frame set, already in the world frame.

    Attributes:
        sensor: the sensor's configured name.
        joints_m: (B, J, 3) Kinect v1 joints in the world frame, metres; NaN where absent.
        tracked: (B, J) True where the joint is tracked (inferred joints are False: they are
            guesses that would pull the centroid).
    """

    sensor: str
    joints_m: FloatArray
    tracked: BoolArray

    def __post_init__(self) -> None:
        joints = np.asarray(self.joints_m, dtype=np.float64)
        tracked = np.asarray(self.tracked, dtype=np.bool_)
        if joints.ndim == 2 and joints.shape[0] == 0:
            joints = joints.reshape(0, NUM_JOINTS, 3)
        if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3):
            raise ValueError(
                f"sensor {self.sensor}: joints_m has shape {joints.shape}, "
                f"expected (B, {NUM_JOINTS}, 3)"
            )
        tracked = tracked.reshape(joints.shape[0], NUM_JOINTS) if tracked.size == 0 else tracked
        if tracked.shape != joints.shape[:2]:
            raise ValueError(
                f"sensor {self.sensor}: tracked has shape {tracked.shape}, "
                f"expected {joints.shape[:2]}"
            )
        # A joint marked tracked but without a position is absent.
        tracked = tracked & _finite(joints, 2)
        object.__setattr__(self, "joints_m", joints)
        object.__setattr__(self, "tracked", tracked)

    @property
    def num_bodies(self) -> int:
        return int(self.joints_m.shape[0])

    @staticmethod
    def empty(sensor: str) -> SensorBodies:
        return SensorBodies(
            sensor, np.zeros((0, NUM_JOINTS, 3)), np.zeros((0, NUM_JOINTS), dtype=np.bool_)
        )


@dataclass(frozen=True)
class SensorMatch:
    """One sensor's bodies placed against P references.

    Attributes:
        person: (B,) index of the reference each body joins, -1 for none (beyond the gate,
            or ``UNUSABLE`` when it has too few torso joints; ``usable`` tells them apart).
        usable: (B,) the body has enough tracked torso joints to be placed.
        mirrored: (B,) the body matched with its left/right labels swapped.
        torso_m: (B,) torso-centroid distance to the reference joined, NaN for none.
        cost: (B,) the assignment cost paid, NaN for none.
    """

    person: IntArray
    usable: BoolArray
    mirrored: BoolArray
    torso_m: FloatArray
    cost: FloatArray


@dataclass(frozen=True)
class Association:
    """Every sensor's bodies assigned to persons for one frame set.

    Persons 0..P-1 are the references passed in (the tracks), P..P+K-1 are new persons
    started from bodies no reference accepted.

    Attributes:
        person: per sensor, (B_s,) the person each body belongs to, ``UNUSABLE`` (-1) for a
            body with too few tracked torso joints.
        mirrored: per sensor, (B_s,) True where the body is labelled left/right swapped
            relative to its person (a new person's labelling is its members' majority's).
        torso_m: per sensor, (B_s,) torso-centroid distance to the person's reference (a new
            person's reference is its first body), NaN for an unusable body.
        num_tracks: P.
        num_new: K.
    """

    person: tuple[IntArray, ...]
    mirrored: tuple[BoolArray, ...]
    torso_m: tuple[FloatArray, ...]
    num_tracks: int
    num_new: int
    _members: dict[int, tuple[tuple[int, int], ...]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        members: dict[int, list[tuple[int, int]]] = {}
        for s, persons in enumerate(self.person):
            for b, p in enumerate(persons.tolist()):
                if p >= 0:
                    members.setdefault(p, []).append((s, b))
        self._members.update({p: tuple(m) for p, m in members.items()})

    @property
    def num_persons(self) -> int:
        return self.num_tracks + self.num_new

    def members(self, person: int) -> tuple[tuple[int, int], ...]:
        """The (sensor index, body index) pairs of a person, in sensor order."""
        return self._members.get(person, ())


def _finite(values: FloatArray, axis: int) -> BoolArray:
    """True where every value along ``axis`` is finite."""
    return np.asarray(np.isfinite(values).all(axis=axis), dtype=np.bool_)


def torso_centroids(joints_m: FloatArray, tracked: BoolArray, min_joints: int = 1) -> FloatArray:
    """(B, 3) mean of each body's tracked torso joints; NaN rows for bodies with fewer than
    ``min_joints`` of them. Inputs: (B, J, 3) joints and (B, J) tracked."""
    mask = tracked & _TORSO_MASK[None, :]
    count = mask.sum(axis=1)
    total = np.where(mask[:, :, None], joints_m, 0.0).sum(axis=1)
    out = np.full((joints_m.shape[0], 3), np.nan)
    ok = count >= min_joints
    out[ok] = total[ok] / count[ok, None]
    return out


def near_persons(centroids_m: FloatArray, near_m: float) -> BoolArray:
    """(P,) True for a person with another person's centroid closer than ``near_m``.
    Input (P, 3); a NaN centroid is near nobody."""
    if centroids_m.shape[0] < 2:
        return np.zeros(centroids_m.shape[0], dtype=np.bool_)
    dist = np.linalg.norm(centroids_m[:, None, :] - centroids_m[None, :, :], axis=2)
    np.fill_diagonal(dist, np.inf)
    return np.asarray(np.nan_to_num(dist, nan=np.inf).min(axis=1) < near_m)


def _pair_distances(
    body_m: FloatArray, body_ok: BoolArray, ref_m: FloatArray
) -> tuple[FloatArray, FloatArray, IntArray]:
    """Torso-centroid distance, mean joint distance and the number of shared joints for
    every (body, reference) pair: (B, P) each. Inputs (B, J, 3), (B, J), (P, J, 3).

    The centroids are taken over the torso joints both sides have, because a body that
    sees only its hips has a centroid half a torso below one that sees everything."""
    ref_ok = _finite(ref_m, 2)
    both = body_ok[:, None, :] & ref_ok[None, :, :]
    diff = np.where(both[..., None], body_m[:, None] - ref_m[None, :], 0.0)
    torso = both & _TORSO_MASK
    torso_n = torso.sum(axis=2)
    torso_mean = (
        np.where(torso[..., None], diff, 0.0).sum(axis=2) / np.maximum(torso_n, 1)[..., None]
    )
    torso_m = np.linalg.norm(torso_mean, axis=2)
    # Without a shared torso joint compare whole centroids: the joints' layouts differ.
    body_c = torso_centroids(body_m, body_ok)
    ref_c = torso_centroids(ref_m, ref_ok)
    whole = np.linalg.norm(body_c[:, None] - ref_c[None, :], axis=2)
    torso_m = np.where(torso_n > 0, torso_m, whole)
    shared = both.sum(axis=2)
    limb_m = np.linalg.norm(diff, axis=3).sum(axis=2) / np.maximum(shared, 1)
    limb_m = np.where(shared > 0, limb_m, np.nan)
    return torso_m, limb_m, shared.astype(np.intp)


def assign_sensor(
    joints_m: FloatArray,
    tracked: BoolArray,
    ref_joints_m: FloatArray,
    gates_m: FloatArray,
    near: BoolArray,
    params: AssociationParams,
    *,
    allowed: BoolArray | None = None,
) -> SensorMatch:
    """Place one sensor's B bodies against P references with the Hungarian method.

    Args:
        joints_m: (B, J, 3) the bodies' joints, world frame, NaN where absent.
        tracked: (B, J) tracked joints.
        ref_joints_m: (P, J, 3) the references' (predicted) joints, NaN where unknown.
        gates_m: (P,) each reference's torso-centroid gate.
        near: (P,) references that get the limb term under ``LimbTerm.NEAR``.
        params: gates and weights.
        allowed: optional (B, P) pairs that may be matched at all (default: every pair).

    Returns:
        The placement; a body no reference accepts has ``person`` -1.
    """
    num_b = joints_m.shape[0]
    num_p = ref_joints_m.shape[0]
    usable = _finite(torso_centroids(joints_m, tracked, params.min_torso_joints), 1)
    person = np.full(num_b, -1, dtype=np.intp)
    mirrored = np.zeros(num_b, dtype=np.bool_)
    torso_out = np.full(num_b, np.nan)
    cost_out = np.full(num_b, np.nan)
    if num_b == 0 or num_p == 0:
        return SensorMatch(person, usable, mirrored, torso_out, cost_out)

    torso_m, limb_m, shared = _pair_distances(joints_m, tracked, ref_joints_m)
    flip = np.zeros((num_b, num_p), dtype=np.bool_)
    if params.mirror is MirrorHandling.DETECT:
        torso_f, limb_f, shared_f = _pair_distances(
            joints_m[:, _MIRROR], tracked[:, _MIRROR], ref_joints_m
        )
        enough = (shared >= params.min_limb_joints) & (shared_f >= params.min_limb_joints)
        flip = enough & (limb_f < limb_m - params.mirror_margin_m)
        torso_m = np.where(flip, torso_f, torso_m)
        limb_m = np.where(flip, limb_f, limb_m)
        shared = np.where(flip, shared_f, shared)

    if params.limb_term is LimbTerm.ALWAYS:
        with_limb = np.ones((num_b, num_p), dtype=np.bool_)
    elif params.limb_term is LimbTerm.NEAR:
        with_limb = np.broadcast_to(near[None, :], (num_b, num_p))
    else:
        with_limb = np.zeros((num_b, num_p), dtype=np.bool_)
    with_limb = with_limb & (shared >= params.min_limb_joints)
    cost = torso_m + np.where(with_limb, params.limb_weight * np.nan_to_num(limb_m), 0.0)

    feasible = usable[:, None] & (torso_m <= gates_m[None, :]) & np.isfinite(cost)
    if allowed is not None:
        feasible &= allowed
    if not feasible.any():
        return SensorMatch(person, usable, mirrored, torso_out, cost_out)
    # B x (P + B): each body's own dummy column is "start a new person".
    matrix = np.full((num_b, num_p + num_b), _FORBIDDEN_COST)
    matrix[:, :num_p] = np.where(feasible, cost, _FORBIDDEN_COST)
    matrix[np.arange(num_b), num_p + np.arange(num_b)] = _NEW_COST
    rows, cols = linear_sum_assignment(matrix)
    for b, p in zip(rows.tolist(), cols.tolist(), strict=True):
        if p < num_p and feasible[b, p]:
            person[b] = p
            mirrored[b] = flip[b, p]
            torso_out[b] = torso_m[b, p]
            cost_out[b] = cost[b, p]
    return SensorMatch(person, usable, mirrored, torso_out, cost_out)


def associate(
    sensors: Sequence[SensorBodies],
    ref_joints_m: FloatArray,
    params: AssociationParams,
    *,
    missed: BoolArray | None = None,
) -> Association:
    """Assign every sensor's bodies to the P tracked persons or to new persons.

    Args:
        sensors: each sensor's bodies in the world frame.
        ref_joints_m: (P, J, 3) the tracked persons' predicted joints for this set (NaN
            where unknown), in each person's own labelling.
        params: gates and weights.
        missed: optional (P,) persons missed in the previous set. They are matched in a
            second pass, with ``reid_gate_m``, to the bodies the others left: a person seen
            a moment ago has the better claim on a body than one predicted through an
            occlusion.

    Returns:
        The assignment; see :class:`Association`.
    """
    ref = np.asarray(ref_joints_m, dtype=np.float64).reshape(-1, NUM_JOINTS, 3)
    num_p = ref.shape[0]
    lost = np.zeros(num_p, dtype=np.bool_) if missed is None else np.asarray(missed, bool)
    if lost.shape != (num_p,):
        raise ValueError(f"missed has shape {lost.shape}, expected ({num_p},)")
    near = near_persons(torso_centroids(ref, _finite(ref, 2)), params.near_m)
    # A negative gate shuts a person out of a pass.
    first_gates = np.where(lost, -1.0, params.gate_m)
    second_gates = np.where(lost, params.reid_gate_m, -1.0)

    persons: list[IntArray] = []
    flags: list[BoolArray] = []
    torsos: list[FloatArray] = []
    for bodies in sensors:
        first = assign_sensor(
            bodies.joints_m, bodies.tracked, ref, first_gates, near & ~lost, params
        )
        person, mirrored, torso = first.person.copy(), first.mirrored.copy(), first.torso_m
        torso = torso.copy()
        if lost.any():
            free_body = first.usable & (person < 0)
            taken = np.zeros(num_p, dtype=np.bool_)
            taken[person[person >= 0]] = True
            allowed = free_body[:, None] & lost[None, :] & ~taken[None, :]
            second = assign_sensor(
                bodies.joints_m, bodies.tracked, ref, second_gates, near, params, allowed=allowed
            )
            hit = second.person >= 0
            person[hit] = second.person[hit]
            mirrored[hit] = second.mirrored[hit]
            torso[hit] = second.torso_m[hit]
        person[first.usable & (person < 0)] = _FREE
        person[~first.usable] = UNUSABLE
        persons.append(person)
        flags.append(mirrored)
        torsos.append(torso)

    num_new = _group_new(sensors, persons, flags, torsos, num_p, params)
    return Association(tuple(persons), tuple(flags), tuple(torsos), num_p, num_new)


def _group_new(
    sensors: Sequence[SensorBodies],
    persons: list[IntArray],
    flags: list[BoolArray],
    torsos: list[FloatArray],
    num_tracks: int,
    params: AssociationParams,
) -> int:
    """Group the bodies no track took into new persons, at most one body per sensor each;
    fills ``persons``, ``flags`` and ``torsos`` in place and returns K.

    Sensors are visited in order and each one's leftovers are matched (the same gated
    Hungarian step) against the new persons so far, whose reference is their first body."""
    seeds: list[FloatArray] = []
    for s, bodies in enumerate(sensors):
        free = np.flatnonzero(persons[s] == _FREE)
        if free.size == 0:
            continue
        joints, tracked = bodies.joints_m[free], bodies.tracked[free]
        if seeds:
            ref = np.stack(seeds)
            near = near_persons(torso_centroids(ref, _finite(ref, 2)), params.near_m)
            match = assign_sensor(
                joints, tracked, ref, np.full(len(seeds), params.gate_m), near, params
            )
        else:
            match = None
        for i, b in enumerate(free.tolist()):
            if match is not None and match.person[i] >= 0:
                persons[s][b] = num_tracks + int(match.person[i])
                flags[s][b] = bool(match.mirrored[i])
                torsos[s][b] = float(match.torso_m[i])
            else:
                persons[s][b] = num_tracks + len(seeds)
                flags[s][b] = False
                torsos[s][b] = 0.0
                seeds.append(np.where(tracked[i][:, None], joints[i], np.nan))
    # The first body's labelling is arbitrary (it may be a back view): a new person takes
    # its members' majority labelling.
    for k in range(len(seeds)):
        hits = [(s, np.flatnonzero(p == num_tracks + k)) for s, p in enumerate(persons)]
        count = sum(idx.size for _, idx in hits)
        flipped = sum(int(flags[s][idx].sum()) for s, idx in hits)
        if 2 * flipped > count:
            for s, idx in hits:
                flags[s][idx] = ~flags[s][idx]
    return len(seeds)


def merge_members(
    association: Association, sensors: Sequence[SensorBodies], person: int
) -> tuple[FloatArray, BoolArray]:
    """A person's joints as the plain mean over its member bodies, each in the person's
    labelling: (J, 3) with NaN where no member tracks the joint, and (J,) tracked.

    This is the tracker's reference for the next set's prediction, not the fused skeleton
    (the fusion picks joints with its own costs)."""
    total = np.zeros((NUM_JOINTS, 3))
    count = np.zeros(NUM_JOINTS)
    for s, b in association.members(person):
        joints = sensors[s].joints_m[b]
        ok = sensors[s].tracked[b]
        if association.mirrored[s][b]:
            joints, ok = joints[_MIRROR], ok[_MIRROR]
        total += np.where(ok[:, None], joints, 0.0)
        count += ok
    out = np.full((NUM_JOINTS, 3), np.nan)
    seen = count > 0
    out[seen] = total[seen] / count[seen, None]
    return out, seen
