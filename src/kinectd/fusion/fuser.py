"""One fusion step per frame set: facing sensors -> terms -> exact DP (select | blend) -> filter.

:class:`Fuser` is the thin stateful shell around the pure terms: it remembers the previous
frame set (temporal term, hysteresis), the ideal bone lengths and the output filter. The face
detector is injected (kinectd.vision implements it) so this module needs no OpenCV.

Shapes: C sensors in the frame set, F facing (candidate) sensors, J joints, B bones.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from kinectd.fusion import costs, dp
from kinectd.fusion.blend import blend_positions, candidate_weights
from kinectd.fusion.bones import BoneLengthEstimator
from kinectd.fusion.facing import (
    FacingDecision,
    FacingTracker,
    SensorView,
    face_search,
    torso_forward,
)
from kinectd.fusion.filters import OneEuroFilter
from kinectd.fusion.normals import DepthView, candidate_normals, skeleton_normals
from kinectd.fusion.params import (
    FacingDetector,
    FusionMode,
    FusionParams,
    NormalCloud,
    OutputFilter,
    TemporalReference,
    Weights,
)
from kinectd.fusion.shape import BodyShapeEstimator
from kinectd.fusion.solver import SolveOutcome
from kinectd.fusion.solving import SolveStage, weighted_mean
from kinectd.fusion.types import (
    FaceDetector,
    JointFlag,
    SensorFrame,
    SkeletonFlag,
    Terms,
    UnifiedSkeleton,
)
from kinectd.geometry.camera import invert_rigid, transform_points
from kinectd.geometry.depth import depth_at_pixels
from kinectd.geometry.rotations import joint_orientations
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1, Topology

FloatArray = npt.NDArray[np.float64]

log = logging.getLogger(__name__)

# A sensor absent for longer than this loses its per-sensor memory (hysteresis, previous
# skeleton) and rejoins as if new.
_REJOIN_GAP_US = 1_000_000
_MAX_JOINT_M = 1e3


@dataclass(frozen=True)
class _Prepared:
    """A frame set lifted into the world frame."""

    frames: tuple[SensorFrame, ...]
    joints_world_m: FloatArray  # (C, J, 3), NaN where rejected
    states: npt.NDArray[np.uint8]  # (C, J)
    valid: npt.NDArray[np.bool_]  # (C,) skeleton present
    timestamp_us: int


@dataclass(frozen=True)
class _CandidateCosts:
    """The per-candidate terms of one frame set, all (F, J)."""

    phi: FloatArray
    n_dot_v: FloatArray
    omega: FloatArray
    reliability: FloatArray  # R
    occlusion: FloatArray  # O
    from_depth: npt.NDArray[np.bool_]  # normal fitted to depth (else skeleton geometry)
    usable: npt.NDArray[np.bool_]  # finite position
    no_candidate: npt.NDArray[np.bool_]  # (J,) no candidate at all

    @property
    def ro(self) -> FloatArray:
        out: FloatArray = self.reliability * self.occlusion
        return out


class Fuser:
    """Fuses frame sets of C sensors into unified skeletons, one call per frame set."""

    def __init__(
        self,
        params: FusionParams | None = None,
        face_detector: FaceDetector | None = None,
        topology: Topology = KINECT_V1,
        actor_profile_m: Mapping[str, float] | None = None,
    ) -> None:
        self.params = params or FusionParams()
        self._face_detector = face_detector
        self._topology = topology
        self._bones = topology.bones_array()
        self._facing = FacingTracker(self.params.facing, topology)
        self._solving = self.params.mode is FusionMode.SOLVE
        # solve mode: the actor's shape and the track; the other modes: the paper's ideal
        # lengths.
        self._stage = SolveStage(self.params, topology, actor_profile_m)
        self._lengths = BoneLengthEstimator(self.params.bone_lengths, topology, actor_profile_m)
        self._filter = self._make_filter()
        self._previous: UnifiedSkeleton | None = None
        self._previous_by_sensor: dict[str, FloatArray] = {}
        self._last_seen_us: dict[str, int] = {}
        self._filter_ts_us: int | None = None
        self._faces: dict[str, tuple[int, bool]] = {}  # sensor -> (searched at us, found)
        self._last_fit_us: int | None = None  # the last skeleton fitted to measurements

    def _make_filter(self) -> OneEuroFilter | None:
        if self.params.filter is OutputFilter.NONE:
            return None
        p = self.params.one_euro
        return OneEuroFilter(min_cutoff_hz=p.min_cutoff_hz, beta=p.beta, d_cutoff_hz=p.d_cutoff_hz)

    @property
    def bone_lengths(self) -> BoneLengthEstimator | BodyShapeEstimator:
        """The ideal bone lengths (in ``solve`` mode: the solver's actor shape)."""
        return self._stage.shape if self._solving else self._lengths

    @property
    def solver_failures(self) -> int:
        """Frame sets whose fit failed (previous skeleton kept, ``SOLVER_FAILED``)."""
        return self._stage.solver.failures

    def reset_bone_lengths(self) -> None:
        """Start estimating the ideal bone lengths again (e.g. a new actor)."""
        self.bone_lengths.reset()

    def reset(self) -> None:
        """Forget everything learnt from previous frame sets except a loaded actor profile."""
        self._facing.reset()
        self.bone_lengths.reset()
        self._previous = None
        self._previous_by_sensor.clear()
        self._last_seen_us.clear()
        self._filter_ts_us = None
        self._faces.clear()
        self._last_fit_us = None
        if self._filter is not None:
            self._filter.reset()
        self._stage.reset()

    def step(self, frames: Sequence[SensorFrame]) -> UnifiedSkeleton:
        """Fuse one frame set (one SensorFrame per sensor, any subset of the sensors)."""
        prep = self._prepare(frames)
        views = [
            SensorView(
                f.sensor,
                prep.joints_world_m[i],
                prep.states[i],
                f.calibration.position_m,
                bool(prep.valid[i]),
            )
            for i, f in enumerate(prep.frames)
        ]
        decision = self._facing.update(views, self._detect_faces(prep, views), prep.timestamp_us)
        facing = np.array(decision.facing, dtype=bool) & prep.valid
        if facing.any():
            skeleton = self._fuse(prep, decision, np.flatnonzero(facing))
        elif self._solving:
            skeleton = self._solve_without_facing(prep, decision)
        else:
            return self._stale(prep, decision)
        self._remember(prep, skeleton)
        return skeleton

    # -- preparation -------------------------------------------------------------------------

    def _prepare(self, frames: Sequence[SensorFrame]) -> _Prepared:
        if not frames:
            raise ValueError("frames: expected at least one SensorFrame")
        names = [f.sensor for f in frames]
        if len(set(names)) != len(names):
            raise ValueError(f"frames: sensor names must be unique, got {names}")
        j = self._topology.num_joints
        world = np.full((len(frames), j, 3), np.nan)
        states = np.zeros((len(frames), j), dtype=np.uint8)
        valid: npt.NDArray[np.bool_] = np.zeros(len(frames), dtype=bool)
        for i, f in enumerate(frames):
            _check_frame(f, j)
            # A coordinate beyond any room is as unknown as NaN (and would overflow squares).
            finite = np.asarray((np.abs(f.joints_m) < _MAX_JOINT_M).all(axis=1), dtype=bool)
            w = transform_points(
                f.calibration.world_from_sensor, np.where(finite[:, None], f.joints_m, 0.0)
            )
            world[i] = np.where(finite[:, None], w, np.nan)
            states[i] = np.where(finite, f.states, TrackingState.NOT_TRACKED)
            valid[i] = f.skeleton_valid and bool(finite.any())
        ts = round(float(np.mean([f.timestamp_us for f in frames])))
        return _Prepared(tuple(frames), world, states, valid, ts)

    def _detect_faces(self, prep: _Prepared, views: Sequence[SensorView]) -> dict[str, bool] | None:
        """Per valid sensor with a face search: whether it showed a face. The capture's own
        search (``features.face``) where the frame carries one, else the detector on the
        frame's RGB (an older capture process or an imported take)."""
        if self.params.facing.detector is FacingDetector.GEOMETRIC:
            return None
        edge = {
            i: f.features.face
            for i, f in enumerate(prep.frames)
            if prep.valid[i] and f.features is not None and f.features.face is not None
        }
        if self._face_detector is None and not edge:
            return None
        profiles = self._facing.profile_search(views)
        # The capture tried the profiles whenever no frontal face showed; a profile counts
        # only where the tracker would have searched for one.
        found = {
            prep.frames[i].sensor: face.frontal or (bool(face.profile) and profiles[i])
            for i, face in edge.items()
        }
        if self._face_detector is not None:
            self._search_images(prep, profiles, set(edge), found)
        return found

    def _search_images(
        self,
        prep: _Prepared,
        profiles: Sequence[bool],
        skip: set[int],
        found: dict[str, bool],
    ) -> None:
        """The fusion-side face search on the frames' RGB, every ``face_period_ms``."""
        detector = self._face_detector
        if detector is None:
            return
        head = self._topology.index("Head")
        period_us = round(self.params.facing.face_period_ms * 1000)
        for i, f in enumerate(prep.frames):
            if f.rgb is None or not prep.valid[i] or i in skip:
                continue
            recent = self._faces.get(f.sensor)
            if recent is not None and 0 <= prep.timestamp_us - recent[0] < period_us:
                found[f.sensor] = recent[1]
                continue
            search = face_search(f.joints_m[head], f.calibration, self.params.facing)
            hit = search is not None and bool(
                detector.detect(f.rgb, replace(search, profiles=profiles[i]))
            )
            searched_us = prep.timestamp_us
            if recent is None:
                # Back-date each sensor's first search by a different share of the period,
                # so that the sensors' searches spread over the period instead of all
                # falling into one frame set (its latency would carry all C of them).
                searched_us -= period_us * i // len(prep.frames)
            self._faces[f.sensor] = (searched_us, hit)
            found[f.sensor] = hit

    # -- fusion ------------------------------------------------------------------------------

    def _fuse(
        self, prep: _Prepared, decision: FacingDecision, cand: npt.NDArray[np.intp]
    ) -> UnifiedSkeleton:
        pos = prep.joints_world_m[cand]  # (F, J, 3)
        states = prep.states[cand]
        if not self._solving:
            self._lengths.observe(pos, states)
        heading = decision.heading
        if not np.isfinite(heading).all():
            heading = _mean_forward(pos, self._topology)
        c = self._candidate_costs(prep, cand, pos, states, heading)
        choice, unary, pairwise, length_err, flags = self._optimise(pos, c)
        outcome: SolveOutcome | None = None
        if self._solving:
            outcome, positions, weights_fc = self._solve(
                prep, pos, states, choice, unary, pairwise, flags, c.ro
            )
        else:
            positions, weights_fc = self._positions(pos, choice, unary, pairwise, flags, c.ro)
            positions[c.no_candidate] = self._previous_positions()[c.no_candidate]

        joints = np.arange(self._topology.num_joints)
        # In solve mode a relabelled limb can leave a joint without a finite candidate.
        unseen = c.no_candidate | ~(weights_fc.sum(axis=1) > 0)
        seen = ~unseen
        flags[unseen] |= np.uint8(JointFlag.NO_CANDIDATE)
        flags[(c.occlusion[choice, joints] > 1.0) & seen] |= np.uint8(JointFlag.OCCLUDED)
        skeleton_normal = ~c.from_depth[choice, joints] & seen
        flags[skeleton_normal] |= np.uint8(JointFlag.NORMAL_FROM_SKELETON)
        terms = _terms(c, length_err, choice, self._bones, self.params.weights)
        positions = self._filtered(positions, prep.timestamp_us, flags)

        weights_c = np.zeros((self._topology.num_joints, len(prep.frames)))
        weights_c[:, cand] = weights_fc
        weights_c[unseen] = 0.0
        return UnifiedSkeleton(
            timestamp_us=prep.timestamp_us,
            positions_m=positions,
            orientations_xyzw=self._orientations(positions, heading),
            states=np.where(seen, states[choice, joints], TrackingState.NOT_TRACKED).astype(
                np.uint8
            ),
            source=np.where(seen, cand[choice], -1).astype(np.int16),
            weights=weights_c,
            joint_flags=flags,
            flags=self._skeleton_flags(decision, outcome),
            sensors=tuple(f.sensor for f in prep.frames),
            facing=tuple(prep.frames[i].sensor for i in cand),
            heading_world=np.asarray(decision.heading, dtype=np.float64),
            terms=terms,
            normal_sources={
                "depth": int(c.from_depth.sum()),
                "skeleton": int((~c.from_depth & c.usable).sum()),
            },
            faces_detected=_faces(prep, decision),
        )

    def _candidate_costs(
        self,
        prep: _Prepared,
        cand: npt.NDArray[np.intp],
        pos: FloatArray,
        states: npt.NDArray[np.uint8],
        heading: FloatArray,
    ) -> _CandidateCosts:
        """phi, omega, R and O of every candidate (F, J), and where its normal came from."""
        normals, from_depth = self._normals(prep, cand, pos, heading)
        sensor_pos = np.stack([prep.frames[i].calibration.position_m for i in cand])
        phi, ndotv = costs.orientation_phi(normals, pos, sensor_pos)
        usable = np.asarray(np.isfinite(pos).all(axis=2), dtype=bool)
        return _CandidateCosts(
            phi=phi,
            n_dot_v=ndotv,
            omega=costs.temporal_omega(pos, self._temporal_reference(prep, cand)),
            reliability=costs.reliability(states),
            occlusion=self._occlusion(prep, cand),
            from_depth=from_depth & usable,
            usable=usable,
            no_candidate=np.asarray(~usable.any(axis=0), dtype=bool),
        )

    def _optimise(
        self, pos: FloatArray, c: _CandidateCosts
    ) -> tuple[
        npt.NDArray[np.intp], FloatArray, dict[int, FloatArray], FloatArray, npt.NDArray[np.uint8]
    ]:
        """The exact DP optimum of Eq. 1: (choice, unary, pairwise, bone errors, joint flags)."""
        w = self.params.weights
        ro = c.ro
        unary = costs.unary_costs(c.phi, c.n_dot_v, c.omega, ro, c.usable, w.alpha, w.gamma)
        flags = np.zeros(self._topology.num_joints, dtype=np.uint8)
        discarded = ~np.isfinite(unary).any(axis=1) & ~c.no_candidate
        if discarded.any():
            fallback = costs.least_bad_unary(c.phi, c.omega, ro, c.usable, w.alpha, w.gamma)
            unary[discarded] = fallback[discarded]
            flags[discarded] |= np.uint8(JointFlag.ALL_DISCARDED)
        # A joint nobody saw must not constrain its neighbours: free it in the DP.
        unary[c.no_candidate] = 0.0
        length_err = costs.bone_length_errors(pos, self._bones, self.bone_lengths.ideal_lengths_m())
        length_err[c.no_candidate[self._bones[:, 0]] | c.no_candidate[self._bones[:, 1]]] = 0.0
        pairwise = costs.bone_pairwise(length_err, ro, self._bones, w.beta)
        choice, _ = dp.solve(unary, pairwise, self._topology.parents)
        return choice, unary, pairwise, length_err, flags

    def _positions(
        self,
        pos: FloatArray,
        choice: npt.NDArray[np.intp],
        unary: FloatArray,
        pairwise: dict[int, FloatArray],
        flags: npt.NDArray[np.uint8],
        ro: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        joints = np.arange(self._topology.num_joints)
        if self.params.mode is FusionMode.BLEND:
            marginals = dp.min_marginals(unary, pairwise, self._topology.parents)
            blend = self.params.blend
            blended, wts = blend_positions(
                pos,
                choice,
                marginals,
                blend.temperature,
                blend.inlier_radius_m,
                prior=(ro**-blend.state_power).T,
            )
            flags[(wts > 1e-6).sum(axis=1) > 1] |= np.uint8(JointFlag.BLENDED)
            return blended, wts
        one_hot = np.zeros((len(joints), pos.shape[0]))
        one_hot[joints, choice] = 1.0
        return np.array(pos[choice, joints]), one_hot

    # -- solve mode --------------------------------------------------------------------

    def _solve(
        self,
        prep: _Prepared,
        pos: FloatArray,
        states: npt.NDArray[np.uint8],
        choice: npt.NDArray[np.intp],
        unary: FloatArray,
        pairwise: dict[int, FloatArray],
        flags: npt.NDArray[np.uint8],
        ro: FloatArray,
    ) -> tuple[SolveOutcome, FloatArray, FloatArray]:
        """The rigid body fitted to the facing candidates weighted as blend weighs them:
        (outcome, positions (J, 3), shares (J, F))."""
        marginals = dp.min_marginals(unary, pairwise, self._topology.parents)
        blend = self.params.blend
        prior = (ro**-blend.state_power).T
        weights = candidate_weights(
            pos, choice, marginals, blend.temperature, blend.inlier_radius_m, prior
        ).T  # (F, J)
        anchor = weighted_mean(pos, weights)  # the blend: where a new track starts
        outcome, shares = self._stage.facing(pos, states, weights, anchor, prep.timestamp_us)
        flags |= np.uint8(JointFlag.SOLVED)
        return outcome, outcome.positions_m, shares

    def _solve_without_facing(self, prep: _Prepared, decision: FacingDecision) -> UnifiedSkeleton:
        """No sensor judged facing: every sensor's skeleton, mirror-resolved (by the
        heading's verdict, else against the prediction), at a low weight; with no skeleton at
        all, the prediction for a bounded time, then the last skeleton held."""
        valid = np.flatnonzero(prep.valid)
        if valid.size == 0:
            return self._predicted(prep, decision)
        # A known heading says which sensors saw the back (their skeletons are mirrored).
        mirrored = None if decision.ambiguous else np.array(decision.mirrored)[valid]
        outcome, shares, total = self._stage.fallback(
            prep.joints_world_m[valid], prep.states[valid], mirrored, prep.timestamp_us
        )
        j = self._topology.num_joints
        flags = np.full(j, JointFlag.SOLVED, dtype=np.uint8)
        flags[total <= 0] |= np.uint8(JointFlag.NO_CANDIDATE)
        weights_c = np.zeros((j, len(prep.frames)))
        weights_c[:, valid] = shares
        best_state = prep.states[np.argmax(weights_c, axis=1), np.arange(j)]
        states = np.where(total > 0, best_state, TrackingState.NOT_TRACKED).astype(np.uint8)
        return self._solved_skeleton(
            prep, decision, outcome, weights_c, flags, states, SkeletonFlag.NO_FACING
        )

    def _predicted(self, prep: _Prepared, decision: FacingDecision) -> UnifiedSkeleton:
        """Nobody tracked: the solver's prediction while it is recent enough, else STALE."""
        outcome = self._stage.predict(prep.timestamp_us, self._last_fit_us)
        if outcome is None:
            return self._stale(prep, decision)
        j = self._topology.num_joints
        flags = np.full(j, JointFlag.SOLVED | JointFlag.NO_CANDIDATE, dtype=np.uint8)
        states = np.zeros(j, dtype=np.uint8)
        weights = np.zeros((j, len(prep.frames)))
        return self._solved_skeleton(prep, decision, outcome, weights, flags, states)

    def _solved_skeleton(
        self,
        prep: _Prepared,
        decision: FacingDecision,
        outcome: SolveOutcome,
        weights_c: FloatArray,
        joint_flags: npt.NDArray[np.uint8],
        states: npt.NDArray[np.uint8],
        extra: SkeletonFlag = SkeletonFlag.NONE,
    ) -> UnifiedSkeleton:
        """A skeleton of the solver outside the facing path (no candidates' terms)."""
        positions = outcome.positions_m
        return UnifiedSkeleton(
            timestamp_us=prep.timestamp_us,
            positions_m=positions,
            orientations_xyzw=self._orientations(positions, decision.heading),
            states=states,
            source=np.where(weights_c.max(axis=1) > 0, weights_c.argmax(axis=1), -1).astype(
                np.int16
            ),
            weights=weights_c,
            joint_flags=joint_flags,
            flags=self._skeleton_flags(decision, outcome) | extra,
            sensors=tuple(f.sensor for f in prep.frames),
            facing=(),
            heading_world=np.asarray(decision.heading, dtype=np.float64),
            terms=Terms(np.nan, np.nan, np.nan, np.nan),
            faces_detected=_faces(prep, decision),
        )

    def _normals(
        self,
        prep: _Prepared,
        cand: npt.NDArray[np.intp],
        pos: FloatArray,
        heading: FloatArray,
    ) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
        """Outward world normals (F, J, 3) of the candidates, and which came from depth.

        A candidate whose frame carries features takes its capture's own-cloud normals,
        rotated into the world (``cloud = "own"``; with ``"merged"`` only when the frame set
        has no depth images to merge); the others are fitted here to the frame set's depth
        images; what has neither takes the skeleton-geometry normal.
        """
        n = self.params.normals
        views = _depth_views(prep)
        merged = n.cloud is NormalCloud.MERGED and bool(views)
        edge = np.array([not merged and prep.frames[i].features is not None for i in cand])
        normals = skeleton_normals(pos, heading, self._topology)
        from_depth = np.zeros(pos.shape[:2], dtype=bool)
        rest = np.flatnonzero(~edge)
        if views and rest.size:
            normals[rest], from_depth[rest] = candidate_normals(
                pos[rest],
                views,
                heading,
                n.neighbours,
                n.window_px,
                n.max_distance_m,
                self._topology,
                n.max_surface_variation,
                own_view=None if merged else _own_views(prep, cand[rest]),
            )
        for row in np.flatnonzero(edge):
            f = prep.frames[cand[row]]
            features = f.features
            if features is None:
                continue
            rotation = f.calibration.world_from_sensor[:3, :3]
            world = features.normals_sensor.astype(np.float64) @ rotation.T
            ok = np.isfinite(world).all(axis=1)
            normals[row, ok] = world[ok]
            from_depth[row] = ok
        return normals, from_depth

    def _occlusion(self, prep: _Prepared, cand: npt.NDArray[np.intp]) -> FloatArray:
        """O (F, J): each candidate tested against its own sensor's depth image (as its
        capture read it, else the frame's image)."""
        out = np.ones((len(cand), self._topology.num_joints))
        tol = self.params.normals.occlusion_tolerance_m
        for row, i in enumerate(cand):
            f = prep.frames[i]
            uv, z = f.calibration.depth.project(f.joints_m)
            if f.features is not None:
                surface = f.features.surface_depth_m.astype(np.float64)
            elif f.depth_mm is not None:
                surface = depth_at_pixels(f.depth_mm, uv)
            else:
                continue
            out[row] = costs.occlusion_factor(z, surface, tol)
        return out

    def _temporal_reference(self, prep: _Prepared, cand: npt.NDArray[np.intp]) -> FloatArray:
        j = self._topology.num_joints
        if self.params.temporal_reference is TemporalReference.SENSOR:
            nan = np.full((j, 3), np.nan)
            return np.stack(
                [self._previous_by_sensor.get(prep.frames[i].sensor, nan) for i in cand]
            )
        return self._previous_positions()

    def _previous_positions(self) -> FloatArray:
        if self._previous is None:
            return np.full((self._topology.num_joints, 3), np.nan)
        return self._previous.positions_m

    def _filtered(
        self, positions: FloatArray, timestamp_us: int, flags: npt.NDArray[np.uint8]
    ) -> FloatArray:
        if self._filter is None:
            return positions
        flags |= np.uint8(JointFlag.FILTERED)
        # Frame-set times may step back when a sensor with a lagging clock joins or leaves
        # (they are means of the fused frames' stamps); the filter needs increasing time.
        if self._filter_ts_us is not None:
            timestamp_us = max(timestamp_us, self._filter_ts_us + 1)
        self._filter_ts_us = timestamp_us
        out: FloatArray = self._filter(positions, timestamp_us / 1e6)
        return out

    def _orientations(self, positions: FloatArray, heading: FloatArray) -> FloatArray:
        if self._solving:
            # Each torso body's own frame: forward kinematics of these gives the positions.
            return joint_orientations(positions, self._topology, rigid_torso=True)
        return joint_orientations(positions, self._topology, forward_hint=_finite_or_none(heading))

    def _skeleton_flags(
        self, decision: FacingDecision, outcome: SolveOutcome | None = None
    ) -> SkeletonFlag:
        flags = SkeletonFlag.NONE
        if outcome is not None and outcome.reinitialised:
            flags |= SkeletonFlag.REINITIALISED
        if outcome is not None and outcome.failed:
            flags |= SkeletonFlag.SOLVER_FAILED
        if outcome is not None and outcome.predicted:
            flags |= SkeletonFlag.PREDICTED
        if decision.ambiguous:
            flags |= SkeletonFlag.HEADING_AMBIGUOUS
        if decision.geometric_fallback:
            flags |= SkeletonFlag.GEOMETRIC_FALLBACK
        if self.bone_lengths.warming_up:
            flags |= SkeletonFlag.BONE_LENGTHS_WARMING_UP
        return flags

    # -- memory ------------------------------------------------------------------------------

    def _remember(self, prep: _Prepared, skeleton: UnifiedSkeleton) -> None:
        self._previous = skeleton
        if not skeleton.held:
            self._last_fit_us = skeleton.timestamp_us
        self._forget_absent(prep)
        for i, f in enumerate(prep.frames):
            if prep.valid[i]:
                self._previous_by_sensor[f.sensor] = prep.joints_world_m[i]
            else:
                self._previous_by_sensor.pop(f.sensor, None)

    def _forget_absent(self, prep: _Prepared) -> None:
        """A sensor gone for longer than a gap rejoins with a clean slate (no old memory)."""
        for f in prep.frames:
            self._last_seen_us[f.sensor] = prep.timestamp_us
        for name, seen in list(self._last_seen_us.items()):
            if prep.timestamp_us - seen > _REJOIN_GAP_US:
                del self._last_seen_us[name]
                self._previous_by_sensor.pop(name, None)
                self._facing.forget(name)

    def _stale(self, prep: _Prepared, decision: FacingDecision) -> UnifiedSkeleton:
        """No usable sensor: repeat the previous skeleton, flagged STALE."""
        j, c = self._topology.num_joints, len(prep.frames)
        prev = self._previous
        flags = self._skeleton_flags(decision) | SkeletonFlag.STALE
        names = tuple(f.sensor for f in prep.frames)
        for i, f in enumerate(prep.frames):
            if not prep.valid[i]:
                self._previous_by_sensor.pop(f.sensor, None)
        if prev is None:
            nan3 = np.full((j, 3), np.nan)
            return UnifiedSkeleton(
                timestamp_us=prep.timestamp_us,
                positions_m=nan3,
                orientations_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (j, 1)),
                states=np.zeros(j, dtype=np.uint8),
                source=np.full(j, -1, dtype=np.int16),
                weights=np.zeros((j, c)),
                joint_flags=np.full(j, JointFlag.NO_CANDIDATE, dtype=np.uint8),
                flags=flags,
                sensors=names,
                facing=(),
                heading_world=np.asarray(decision.heading),
                terms=Terms(np.nan, np.nan, np.nan, np.nan),
                faces_detected=_faces(prep, decision),
            )
        return UnifiedSkeleton(
            timestamp_us=prep.timestamp_us,
            positions_m=prev.positions_m.copy(),
            orientations_xyzw=prev.orientations_xyzw.copy(),
            states=prev.states.copy(),
            source=np.full(j, -1, dtype=np.int16),
            weights=np.zeros((j, c)),
            joint_flags=prev.joint_flags.copy(),
            flags=flags,
            sensors=names,
            facing=(),
            heading_world=prev.heading_world.copy(),
            terms=prev.terms,
            faces_detected=_faces(prep, decision),
        )


def _check_frame(frame: SensorFrame, num_joints: int) -> None:
    """Reject malformed frames with a message naming the sensor and the field."""
    name = frame.sensor
    if np.shape(frame.joints_m) != (num_joints, 3):
        raise ValueError(
            f"sensor {name}: joints_m: expected shape ({num_joints}, 3), "
            f"got {np.shape(frame.joints_m)}"
        )
    if np.shape(frame.states) != (num_joints,):
        raise ValueError(
            f"sensor {name}: states: expected shape ({num_joints},), got {np.shape(frame.states)}"
        )
    states = np.asarray(frame.states)
    # Negative or fractional states would be wrapped or truncated by the uint8 cast below.
    if not np.issubdtype(states.dtype, np.integer) or np.any(
        (states < 0) | (states > TrackingState.TRACKED)
    ):
        raise ValueError(
            f"sensor {name}: states: expected integer TrackingState values 0..2, "
            f"got {states.dtype} {states.tolist()}"
        )
    features = frame.features
    if features is not None:
        for field, got, want in (
            ("normals_sensor", np.shape(features.normals_sensor), (num_joints, 3)),
            ("surface_depth_m", np.shape(features.surface_depth_m), (num_joints,)),
        ):
            if got != want:
                raise ValueError(
                    f"sensor {name}: features.{field}: expected shape {want}, got {got}"
                )
    # Images are indexed through the calibration's intrinsics: another size would be read at
    # the wrong pixels without any error.
    depth = frame.calibration.depth
    if frame.depth_mm is not None and (
        frame.depth_mm.shape != (depth.height_px, depth.width_px)
        or frame.depth_mm.dtype != np.uint16
    ):
        raise ValueError(
            f"sensor {name}: depth_mm: expected a ({depth.height_px}, {depth.width_px}) uint16 "
            f"image, got {frame.depth_mm.dtype} {frame.depth_mm.shape}"
        )
    rgb = frame.calibration.rgb
    if frame.rgb is not None and (
        frame.rgb.shape != (rgb.height_px, rgb.width_px, 3) or frame.rgb.dtype != np.uint8
    ):
        raise ValueError(
            f"sensor {name}: rgb: expected a ({rgb.height_px}, {rgb.width_px}, 3) uint8 image, "
            f"got {frame.rgb.dtype} {frame.rgb.shape}"
        )


def _own_views(prep: _Prepared, cand: npt.NDArray[np.intp]) -> npt.NDArray[np.intp]:
    """Each candidate's index among the depth views (-1: none), for ``NormalCloud.OWN``."""
    with_depth = [i for i, f in enumerate(prep.frames) if f.depth_mm is not None]
    return np.array([with_depth.index(i) if i in with_depth else -1 for i in cand], dtype=np.intp)


def _depth_views(prep: _Prepared) -> list[DepthView]:
    views = []
    for f in prep.frames:
        if f.depth_mm is None:
            continue
        m = f.calibration.world_from_sensor
        views.append(DepthView(f.depth_mm, f.calibration.depth, m, invert_rigid(m)))
    return views


def _mean_forward(pos: FloatArray, topology: Topology) -> FloatArray:
    fwd = torso_forward(pos, topology)
    fwd = fwd[np.isfinite(fwd).all(axis=1)]
    if not len(fwd):
        return np.full(3, np.nan)
    m = fwd.mean(axis=0)
    m[1] = 0.0
    n = np.linalg.norm(m)
    return m / n if n > 1e-9 else np.full(3, np.nan)


def _faces(prep: _Prepared, decision: FacingDecision) -> tuple[str, ...]:
    return tuple(
        f.sensor for f, hit in zip(prep.frames, decision.face_detected, strict=True) if hit
    )


def _finite_or_none(v: FloatArray) -> FloatArray | None:
    return v if np.isfinite(v).all() else None


def _terms(
    c: _CandidateCosts,
    length_err: FloatArray,
    choice: npt.NDArray[np.intp],
    bones: npt.NDArray[np.intp],
    w: Weights,
) -> Terms:
    """Phi, Psi, Omega (Eqs. 2-4) and f (Eq. 1) of the chosen configuration."""
    joints = np.arange(c.phi.shape[1])
    seen = ~c.no_candidate
    ro = c.ro
    chosen_ro = ro[choice, joints][seen]
    phi_total = float(np.sum(np.nan_to_num(c.phi[choice, joints], nan=2.0)[seen] * chosen_ro))
    omega_total = float(np.sum(c.omega[choice, joints][seen] * chosen_ro))
    parent, child = bones[:, 0], bones[:, 1]
    err = length_err[np.arange(len(bones)), choice[parent], choice[child]]
    psi_total = float(np.nansum(err * (ro[choice[parent], parent] + ro[choice[child], child])))
    f = w.alpha * phi_total + w.beta * psi_total + w.gamma * omega_total
    return Terms(phi=phi_total, psi=psi_total, omega=omega_total, f=f)
