"""The per-frame Fuser, on the simulator (accuracy, modes, bone lengths, sensor drop-outs) and
on hand-built frames (degenerate inputs: no facing sensor, one sensor, discarded and missing
candidates, NaN/inf joints, malformed frames).

Simulated sequences are short and shared per module (the simulator, not the fusion, is what
takes the time); they have no RGB and, where the normals do not matter, no depth.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.fusion.fuser import Fuser
from kinectd.fusion.params import (
    BoneLengthParams,
    FacingDetector,
    FacingParams,
    FusionMode,
    FusionParams,
    NormalCloud,
    NormalParams,
    OutputFilter,
    TemporalReference,
)
from kinectd.fusion.types import (
    FaceBox,
    FaceSearch,
    JointFlag,
    SensorCalibration,
    SensorFrame,
    SkeletonFlag,
    UnifiedSkeleton,
)
from kinectd.geometry.camera import invert_rigid, transform_points
from kinectd.sim import (
    ProceduralMotion,
    facing_angle_deg,
    procedural_motion,
    ring_rig,
    simulate_sequence,
)
from kinectd.skeleton import KINECT_V1, TrackingState
from scenes import (
    NUM_JOINTS,
    PERIOD_US,
    J,
    candidates_world,
    faces_by_facing_angle,
    rig_at,
    sensor_frames,
    standing_skeleton,
)

FloatArray = npt.NDArray[np.float64]
SimSequence = list[tuple[FloatArray, list[SensorFrame]]]

RING4 = ring_rig(4)
BLEND = FusionParams(mode=FusionMode.BLEND)
# The paper's merged cloud, for the tests of a normal fitted to another sensor's depth.
MERGED = NormalParams(cloud=NormalCloud.MERGED)
RELAXED_KNEES_M = 0.03
TURN_SECONDS, TURN_FPS = 2.0, 15.0  # half a turn at 90 deg/s, 30 frame sets


def simulate(
    motion: ProceduralMotion,
    seconds: float,
    fps: float,
    *,
    seed: int,
    with_depth: bool,
) -> SimSequence:
    rng = np.random.default_rng(seed)
    return list(
        simulate_sequence(
            motion,
            seconds,
            RING4,
            rng,
            fps=fps,
            with_rgb=False,
            with_depth=with_depth,
        )
    )


@pytest.fixture(scope="module")
def turn() -> SimSequence:
    return simulate(
        ProceduralMotion.TURN_IN_PLACE, TURN_SECONDS, TURN_FPS, seed=1, with_depth=False
    )


@pytest.fixture(scope="module")
def punches_depth() -> SimSequence:
    return simulate(ProceduralMotion.PUNCHES, 0.3, 30.0, seed=2, with_depth=True)


@pytest.fixture(scope="module")
def punches() -> SimSequence:
    return simulate(ProceduralMotion.PUNCHES, 1.2, 30.0, seed=3, with_depth=False)


def run(fuser: Fuser, sequence: SimSequence) -> list[UnifiedSkeleton]:
    return [fuser.step(frames) for _, frames in sequence]


def joint_errors_m(positions_m: FloatArray, truth_m: FloatArray) -> FloatArray:
    out: FloatArray = np.linalg.norm(positions_m - truth_m, axis=-1)
    return out


def hand_built(
    heading_deg: float = 0.0,
    rig: Sequence[SensorCalibration] = RING4,
    timestamp_us: int = 0,
    *,
    mirrored: set[int] | None = None,
    offsets_m: dict[int, FloatArray] | None = None,
) -> list[SensorFrame]:
    """Noise-free frames of a standing actor (relaxed knees); behind sensors mirrored."""
    world = standing_skeleton(heading_deg, knee_bend_m=RELAXED_KNEES_M)
    return sensor_frames(world, rig, timestamp_us, mirrored=mirrored, offsets_m=offsets_m)


def without_skeleton(frames: list[SensorFrame]) -> list[SensorFrame]:
    return [dataclasses.replace(f, skeleton_valid=False) for f in frames]


def replace_joint(frame: SensorFrame, joint: str, value: Sequence[float]) -> SensorFrame:
    joints = frame.joints_m.copy()
    joints[J(joint)] = value
    return dataclasses.replace(frame, joints_m=joints)


# -- accuracy on the simulator ---------------------------------------------------------------


def test_unified_is_closer_to_truth_than_the_mean_single_sensor(turn: SimSequence) -> None:
    out = run(Fuser(), turn)
    unified, single = [], []
    for (truth, frames), s in zip(turn, out, strict=True):
        unified.append(joint_errors_m(s.positions_m, truth).mean())
        # Only the sensors the actor truly faces: the mirrored ones would flatter the fusion.
        front = [
            f
            for f in frames
            if f.skeleton_valid and facing_angle_deg(truth, f.calibration.position_m) < 90.0
        ]
        single.append(np.mean([joint_errors_m(w, truth).mean() for w in candidates_world(front)]))
    assert np.mean(unified) < 0.85 * np.mean(single)
    assert np.max(unified) < 0.08


def test_no_left_right_swap_through_the_turn(turn: SimSequence) -> None:
    for (truth, _), s in zip(turn, run(Fuser(), turn), strict=True):
        for side, other in (("Left", "Right"), ("Right", "Left")):
            for part in ("Shoulder", "Hip"):
                own = np.linalg.norm(s.positions_m[J(part + side)] - truth[J(part + side)])
                swapped = np.linalg.norm(s.positions_m[J(part + side)] - truth[J(part + other)])
                assert own < swapped, (s.timestamp_us, part + side)


def test_heading_and_facing_follow_the_turn(turn: SimSequence) -> None:
    for (truth, frames), s in zip(turn, run(Fuser(), turn), strict=True):
        forward = np.cross([0.0, 1.0, 0.0], truth[J("ShoulderRight")] - truth[J("ShoulderLeft")])
        forward /= np.linalg.norm(forward)
        assert float(s.heading_world @ forward) > np.cos(np.radians(30.0))
        assert s.facing
        for name in s.facing:  # never a sensor that sees the actor from behind
            cal = frames[s.sensors.index(name)].calibration
            assert facing_angle_deg(truth, cal.position_m) < 90.0 + 20.0


def test_with_depth_the_normals_come_from_depth(punches_depth: SimSequence) -> None:
    from_depth = 0
    for _, frames in punches_depth:
        s = Fuser().step(frames)
        facing_candidates = len(s.facing) * NUM_JOINTS
        assert s.normal_sources["depth"] + s.normal_sources["skeleton"] == facing_candidates
        assert s.normal_sources["depth"] > 0
        from_depth += int((~s.joint_flags & JointFlag.NORMAL_FROM_SKELETON).astype(bool).sum())
    assert from_depth > 0  # some chosen candidates had a depth normal


def _mean_error_and_discards(
    params: FusionParams, sequence: SimSequence, *, strip_depth: bool
) -> tuple[float, int]:
    frames_of = [
        (t, [dataclasses.replace(f, depth_mm=None) for f in frames] if strip_depth else frames)
        for t, frames in sequence
    ]
    out = run(Fuser(params), frames_of)
    err = float(
        np.mean(
            [
                joint_errors_m(s.positions_m, t).mean()
                for (t, _), s in zip(sequence, out, strict=True)
            ]
        )
    )
    discards = sum(int((s.joint_flags & JointFlag.ALL_DISCARDED).astype(bool).sum()) for s in out)
    return err, discards


@pytest.mark.xfail(
    reason="merged-cloud normals (the paper): the simulator puts joints on the body parts' "
    "axes, so the points nearest a joint come from several sides; even with non-planar fits "
    "rejected, fusion with depth is ~0.1-0.2 cm worse than without on punches (docs/fusion.md)",
    strict=False,
)
def test_merged_depth_normals_do_not_make_the_fusion_worse(punches_depth: SimSequence) -> None:
    select = FusionParams(mode=FusionMode.SELECT, normals=MERGED)
    with_depth, discards = _mean_error_and_discards(select, punches_depth, strip_depth=False)
    no_depth, _ = _mean_error_and_discards(select, punches_depth, strip_depth=True)
    assert with_depth <= no_depth + 0.0005
    assert discards <= len(punches_depth)


def test_own_view_depth_normals_do_not_make_select_worse(punches_depth: SimSequence) -> None:
    # The paper's select mode; in blend mode the orientation test barely matters (discarded
    # candidates are still averaged), see docs/evaluation.md.
    params = FusionParams(mode=FusionMode.SELECT, normals=NormalParams(cloud=NormalCloud.OWN))
    with_depth, discards = _mean_error_and_discards(params, punches_depth, strip_depth=False)
    no_depth, _ = _mean_error_and_discards(params, punches_depth, strip_depth=True)
    assert with_depth <= no_depth + 0.0005
    assert discards <= len(punches_depth)


# -- no facing sensor / one sensor -----------------------------------------------------------


def test_no_facing_sensor_repeats_the_previous_skeleton_flagged_stale() -> None:
    fuser = Fuser(BLEND)  # solve mode predicts, then holds: tests/test_fuser_solve.py
    first = fuser.step(hand_built())
    assert not first.stale
    stale = fuser.step(without_skeleton(hand_built(timestamp_us=PERIOD_US)))
    assert stale.stale
    assert stale.flags & SkeletonFlag.STALE
    np.testing.assert_array_equal(stale.positions_m, first.positions_m)
    np.testing.assert_array_equal(stale.orientations_xyzw, first.orientations_xyzw)
    assert stale.facing == ()
    assert stale.timestamp_us == PERIOD_US
    assert (stale.source == -1).all()
    assert not stale.weights.any()
    # The next good frame set fuses again.
    again = fuser.step(hand_built(timestamp_us=2 * PERIOD_US))
    assert not again.stale
    assert again.facing


def test_no_sensor_on_the_very_first_frame_gives_a_nan_skeleton_flagged_stale() -> None:
    s = Fuser().step(without_skeleton(hand_built()))
    assert s.stale
    assert np.isnan(s.positions_m).all()
    assert (s.joint_flags & JointFlag.NO_CANDIDATE).all()
    assert (s.source == -1).all()
    assert (s.states == TrackingState.NOT_TRACKED).all()
    np.testing.assert_allclose(np.linalg.norm(s.orientations_xyzw, axis=1), 1.0)
    assert s.weights.shape == (NUM_JOINTS, 4)


def test_all_skeletons_nan_counts_as_no_sensor() -> None:
    frames = [
        dataclasses.replace(f, joints_m=np.full((NUM_JOINTS, 3), np.nan)) for f in hand_built()
    ]
    s = Fuser().step(frames)
    assert s.stale
    assert np.isnan(s.positions_m).all()


def test_one_sensor_facing_the_actor_is_taken_as_is() -> None:
    rig = rig_at([0.0])
    frames = hand_built(rig=rig)
    s = Fuser(BLEND).step(frames)  # solve mode fits its body: tests/test_solver.py
    assert s.facing == ("k0",)
    assert (s.source == 0).all()
    np.testing.assert_allclose(s.weights, 1.0)
    np.testing.assert_allclose(s.positions_m, candidates_world(frames)[0], atol=1e-12)


def test_one_sensor_on_the_simulator_runs_every_frame(punches: SimSequence) -> None:
    fuser = Fuser()
    for truth, frames in punches[:15]:
        s = fuser.step(frames[:1])  # k0, in front of the boxer
        assert s.facing == ("k0",)
        assert joint_errors_m(s.positions_m, truth).mean() < 0.08


# -- discarded and missing candidates --------------------------------------------------------


def back_of_head_seen_by(frame: SensorFrame, head_world_m: FloatArray) -> SensorFrame:
    """The frame with a depth image that is empty except for a small flat patch 8 cm in front
    of ``head_world_m`` (the surface this sensor sees of the head). A depth normal fitted
    there faces this sensor, i.e. away from sensors on the other side of the actor."""
    intr = frame.calibration.depth
    head = transform_points(invert_rigid(frame.calibration.world_from_sensor), head_world_m)
    uv, z = intr.project(head)
    depth = np.zeros((intr.height_px, intr.width_px), dtype=np.uint16)
    u, v = round(float(uv[0])), round(float(uv[1]))
    depth[v - 4 : v + 5, u - 4 : u + 5] = round((float(z) - 0.08) * 1000.0)
    return dataclasses.replace(frame, depth_mm=depth)


FRONT_PAIR_AND_BACK = rig_at([-30.0, 30.0, 180.0])


def test_a_joint_whose_every_candidate_is_discarded_takes_the_least_bad() -> None:
    # The only depth near the head is the back sensor's: both front candidates' normals face
    # k2, away from k0 and k1 (n . v < 0).
    frames = hand_built(rig=FRONT_PAIR_AND_BACK)
    head = J("Head")
    frames[2] = back_of_head_seen_by(frames[2], candidates_world(frames)[0, head])
    states = frames[1].states.copy()
    states[head] = TrackingState.INFERRED  # k1's head is the less reliable one (R = 2)
    frames[1] = dataclasses.replace(frames[1], states=states)
    s = Fuser(FusionParams(mode=FusionMode.SELECT, normals=MERGED)).step(frames)
    assert s.facing == ("k0", "k1")
    assert s.joint_flags[head] & JointFlag.ALL_DISCARDED
    assert not s.joint_flags[head] & JointFlag.NORMAL_FROM_SKELETON  # its normal was from depth
    assert s.source[head] == 0
    np.testing.assert_allclose(s.positions_m[head], candidates_world(frames)[0, head])
    others = np.arange(NUM_JOINTS) != head
    assert not (s.joint_flags[others] & JointFlag.ALL_DISCARDED).any()
    assert np.isfinite(s.terms.f)


def test_a_discarded_candidate_gives_way_to_one_that_kept_its_joint() -> None:
    # k1's head is 10 cm to the side, out of reach of the back sensor's patch: its normal
    # comes from the skeleton and faces k1, so only k0's head is discarded.
    offset = np.zeros((NUM_JOINTS, 3))
    offset[J("Head"), 0] = 0.1
    frames = hand_built(rig=FRONT_PAIR_AND_BACK, offsets_m={1: offset})
    frames[2] = back_of_head_seen_by(frames[2], candidates_world(frames)[0, J("Head")])
    s = Fuser(FusionParams(normals=MERGED)).step(frames)
    assert s.source[J("Head")] == 1
    assert not s.joint_flags[J("Head")] & JointFlag.ALL_DISCARDED
    assert s.joint_flags[J("Head")] & JointFlag.NORMAL_FROM_SKELETON


def test_profile_sensors_lose_every_torso_candidate_and_keep_the_least_bad() -> None:
    # Both sensors 93 deg from the heading: facing (<= 95), but the torso's normal (the
    # heading) turns away from both, so every torso joint falls back to the least bad.
    rig = rig_at([93.0, -93.0])
    frames = hand_built(rig=rig, mirrored=set())
    s = Fuser(FusionParams(mode=FusionMode.SELECT)).step(frames)
    assert s.facing == ("k0", "k1")
    torso = [J(n) for n in ("HipCenter", "Spine", "ShoulderCenter", "Head")]
    assert (s.joint_flags[torso] & JointFlag.ALL_DISCARDED).all()
    cand = candidates_world(frames)
    np.testing.assert_allclose(s.positions_m, cand[s.source, np.arange(NUM_JOINTS)])


@pytest.mark.parametrize("mode", list(FusionMode))
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_candidate_is_rejected(mode: FusionMode, bad: float) -> None:
    rig = rig_at([-40.0, 0.0, 40.0])
    rng = np.random.default_rng(7)
    offsets = {i: rng.normal(0.0, 0.01, (NUM_JOINTS, 3)) for i in range(3)}
    frames = hand_built(rig=rig, offsets_m=offsets)
    frames[1] = replace_joint(frames[1], "Head", [bad, 0.0, 2.0])
    frames[2] = replace_joint(frames[2], "ElbowLeft", [0.1, bad, bad])
    s = Fuser(FusionParams(mode=mode)).step(frames)
    assert s.facing == ("k0", "k1", "k2")
    assert np.isfinite(s.positions_m).all()
    assert s.source[J("Head")] != 1
    assert s.source[J("ElbowLeft")] != 2
    assert s.weights[J("Head"), 1] == 0.0
    assert s.weights[J("ElbowLeft"), 2] == 0.0
    assert not s.joint_flags[J("Head")] & JointFlag.NO_CANDIDATE
    cand = candidates_world(frames)
    np.testing.assert_allclose(
        s.positions_m[J("Head")], cand[s.source[J("Head")], J("Head")], atol=0.05
    )


def test_a_joint_nan_in_every_sensor_holds_the_previous_position() -> None:
    fuser = Fuser(BLEND)  # solve mode places it by the body and the motion prior
    first = fuser.step(hand_built())
    hand = J("HandLeft")
    frames = [
        replace_joint(f, "HandLeft", [np.nan] * 3) for f in hand_built(timestamp_us=PERIOD_US)
    ]
    s = fuser.step(frames)
    assert s.joint_flags[hand] & JointFlag.NO_CANDIDATE
    np.testing.assert_array_equal(s.positions_m[hand], first.positions_m[hand])
    assert s.source[hand] == -1
    assert s.states[hand] == TrackingState.NOT_TRACKED
    assert not s.weights[hand].any()
    assert not s.stale
    # The joint's neighbours are still fused normally.
    wrist = J("WristLeft")
    assert not s.joint_flags[wrist] & JointFlag.NO_CANDIDATE
    assert s.source[wrist] >= 0
    np.testing.assert_allclose(np.linalg.norm(s.orientations_xyzw, axis=1), 1.0)
    assert np.isfinite(s.terms.f)


def test_a_joint_nan_in_every_sensor_on_the_first_frame_is_nan() -> None:
    frames = [replace_joint(f, "FootRight", [np.nan] * 3) for f in hand_built()]
    s = Fuser(BLEND).step(frames)  # solve mode places it by the body model
    foot = J("FootRight")
    assert s.joint_flags[foot] & JointFlag.NO_CANDIDATE
    assert np.isnan(s.positions_m[foot]).all()
    assert np.isfinite(np.delete(s.positions_m, foot, axis=0)).all()
    np.testing.assert_allclose(np.linalg.norm(s.orientations_xyzw, axis=1), 1.0)


# -- sensors coming and going ----------------------------------------------------------------


@pytest.mark.parametrize("reference", list(TemporalReference))
@pytest.mark.parametrize("output_filter", list(OutputFilter))
def test_a_sensor_drops_out_and_rejoins(
    punches: SimSequence, reference: TemporalReference, output_filter: OutputFilter
) -> None:
    fuser = Fuser(FusionParams(temporal_reference=reference, filter=output_filter))
    gone = range(10, 20)
    for i, (truth, every) in enumerate(punches):
        frames = [f for f in every if f.sensor != "k0"] if i in gone else every
        s = fuser.step(frames)
        assert s.sensors == tuple(f.sensor for f in frames)
        assert s.weights.shape == (NUM_JOINTS, len(frames))
        assert np.isfinite(s.positions_m).all()
        assert joint_errors_m(s.positions_m, truth).mean() < 0.1
        if i in gone:
            assert "k0" not in s.facing
            assert s.facing  # a side sensor carries on
        elif i >= gone.stop:
            assert "k0" in s.facing


def test_sensors_may_come_in_any_order() -> None:
    frames = hand_built()
    a = Fuser().step(frames)
    b = Fuser().step(frames[::-1])
    assert set(a.facing) == set(b.facing)
    np.testing.assert_allclose(a.positions_m, b.positions_m, atol=1e-9)


# -- malformed frames ------------------------------------------------------------------------


def _malformed() -> list[tuple[str, str, dict[str, object]]]:
    j = NUM_JOINTS
    return [
        ("joints-rows", "joints_m", {"joints_m": np.zeros((j - 1, 3))}),
        ("joints-cols", "joints_m", {"joints_m": np.zeros((j, 2))}),
        ("states-shape", "states", {"states": np.full(j - 1, 2, dtype=np.uint8)}),
        ("states-3", "states", {"states": np.full(j, 3, dtype=np.uint8)}),
        ("states-negative", "states", {"states": np.full(j, -1, dtype=np.int8)}),
        ("states-fraction", "states", {"states": np.full(j, 1.5)}),
        ("depth-dtype", "depth_mm", {"depth_mm": np.zeros((480, 640), dtype=np.float32)}),
        ("depth-3d", "depth_mm", {"depth_mm": np.zeros((480, 640, 1), dtype=np.uint16)}),
        ("depth-size", "depth_mm", {"depth_mm": np.zeros((240, 320), dtype=np.uint16)}),
        ("rgb-dtype", "rgb", {"rgb": np.zeros((480, 640, 3), dtype=np.float64)}),
        ("rgb-gray", "rgb", {"rgb": np.zeros((480, 640), dtype=np.uint8)}),
        ("rgb-size", "rgb", {"rgb": np.zeros((240, 320, 3), dtype=np.uint8)}),
    ]


@pytest.mark.parametrize(
    ("field", "change"), [c[1:] for c in _malformed()], ids=[c[0] for c in _malformed()]
)
@pytest.mark.parametrize("index", [0, 2], ids=["front-sensor", "back-sensor"])
def test_malformed_frames_raise_naming_the_sensor_and_field(
    field: str, change: dict[str, object], index: int
) -> None:
    frames = hand_built()
    frames[index] = dataclasses.replace(frames[index], **change)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=rf"sensor k{index}: {field}"):
        Fuser().step(frames)


def test_an_empty_frame_set_or_duplicate_names_raise() -> None:
    with pytest.raises(ValueError, match="frames"):
        Fuser().step([])
    frames = hand_built()
    with pytest.raises(ValueError, match="unique"):
        Fuser().step([frames[0], dataclasses.replace(frames[1], sensor="k0")])


# -- normals, modes, filter, orientations ------------------------------------------------------


def test_without_depth_normals_come_from_skeleton_geometry(turn: SimSequence) -> None:
    for _, frames in turn[:5]:
        s = Fuser().step(frames)
        assert s.normal_sources["depth"] == 0
        assert s.normal_sources["skeleton"] == len(s.facing) * NUM_JOINTS
        assert (s.joint_flags & JointFlag.NORMAL_FROM_SKELETON).all()


def test_select_mode_weights_are_one_hot_and_match_the_source(turn: SimSequence) -> None:
    fuser = Fuser(FusionParams(mode=FusionMode.SELECT))
    for _, frames in turn[:10]:
        s = fuser.step(frames)
        cand = candidates_world(frames)
        assert set(np.unique(s.weights)) <= {0.0, 1.0}
        np.testing.assert_array_equal(s.weights.sum(axis=1), 1.0)
        np.testing.assert_array_equal(np.argmax(s.weights, axis=1), s.source)
        np.testing.assert_allclose(s.positions_m, cand[s.source, np.arange(NUM_JOINTS)], atol=1e-12)
        for j, c in enumerate(s.source):
            assert s.sensors[c] in s.facing
            assert s.states[j] == frames[c].states[j]
        assert not (s.joint_flags & JointFlag.BLENDED).any()


def test_blend_mode_positions_are_convex_combinations_of_candidates(turn: SimSequence) -> None:
    fuser = Fuser(FusionParams(mode=FusionMode.BLEND))
    blended_any = False
    for _, frames in turn[:10]:
        s = fuser.step(frames)
        cand = np.nan_to_num(candidates_world(frames))
        assert (s.weights >= 0.0).all()
        np.testing.assert_allclose(s.weights.sum(axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(
            s.positions_m, np.einsum("jc,cjk->jk", s.weights, cand), atol=1e-12
        )
        off = [i for i, n in enumerate(s.sensors) if n not in s.facing]
        assert not s.weights[:, off].any()
        several = (s.weights > 1e-6).sum(axis=1) > 1
        np.testing.assert_array_equal(several, s.joint_flags & JointFlag.BLENDED > 0)
        blended_any |= bool(several.any())
    assert blended_any


@pytest.mark.parametrize("reference", list(TemporalReference))
def test_both_temporal_references_run(turn: SimSequence, reference: TemporalReference) -> None:
    fuser = Fuser(FusionParams(temporal_reference=reference))
    out = run(fuser, turn[:15])
    errors = [joint_errors_m(s.positions_m, t).mean() for (t, _), s in zip(turn, out, strict=False)]
    assert np.mean(errors) < 0.05
    assert all(np.isfinite(s.terms.f) and s.terms.omega >= 0.0 for s in out)
    assert out[0].terms.omega == 0.0  # nothing to compare with on the first frame
    assert any(s.terms.omega > 0.0 for s in out[1:])


def test_one_euro_output_filter_flags_filtered_and_smooths(turn: SimSequence) -> None:
    plain = run(Fuser(), turn[:10])
    filtered = run(Fuser(FusionParams(filter=OutputFilter.ONE_EURO)), turn[:10])
    assert all((s.joint_flags & JointFlag.FILTERED).all() for s in filtered)
    assert not any((s.joint_flags & JointFlag.FILTERED).any() for s in plain)
    np.testing.assert_allclose(filtered[0].positions_m, plain[0].positions_m)  # passes through
    assert not np.allclose(filtered[5].positions_m, plain[5].positions_m)

    def jitter(out: list[UnifiedSkeleton]) -> float:
        p = np.stack([s.positions_m for s in out])
        return float(np.abs(np.diff(p, n=2, axis=0)).mean())

    assert jitter(filtered) < jitter(plain)


def test_orientations_are_unit_quaternions(turn: SimSequence) -> None:
    for s in run(Fuser(), turn):
        assert s.orientations_xyzw.shape == (NUM_JOINTS, 4)
        np.testing.assert_allclose(np.linalg.norm(s.orientations_xyzw, axis=1), 1.0, atol=1e-9)


def test_terms_combine_into_f(turn: SimSequence) -> None:
    p = FusionParams()
    for s in run(Fuser(p), turn[:5]):
        t = s.terms
        w = p.weights
        assert t.f == pytest.approx(w.alpha * t.phi + w.beta * t.psi + w.gamma * t.omega)
        assert min(t.phi, t.psi, t.omega) >= 0.0


def test_heading_ambiguous_is_flagged_in_a_symmetric_rig_without_evidence() -> None:
    world = standing_skeleton(45.0)  # between k0 and k1, straight legs, no faces
    s = Fuser().step(sensor_frames(world, RING4, 0))
    assert s.flags & SkeletonFlag.HEADING_AMBIGUOUS
    assert len(s.facing) == 2


# -- faces -------------------------------------------------------------------------------------


class MarkedImageDetector:
    """Finds a face in every image whose pixels are not all zero; records the searches."""

    def __init__(self) -> None:
        self.searches: list[FaceSearch] = []

    def detect(self, rgb: npt.NDArray[np.uint8], search: FaceSearch) -> list[FaceBox]:
        self.searches.append(search)
        if not rgb.any():
            return []
        return [
            FaceBox(search.x0_px, search.y0_px, search.min_face_px, search.min_face_px, "frontal")
        ]


def with_rgb(frames: list[SensorFrame], marked: set[str]) -> list[SensorFrame]:
    out = []
    for f in frames:
        rgb = np.zeros((f.calibration.rgb.height_px, f.calibration.rgb.width_px, 3), np.uint8)
        if f.sensor in marked:
            rgb[0, 0] = 1
        out.append(dataclasses.replace(f, rgb=rgb))
    return out


def test_face_mode_fuses_the_sensors_with_faces() -> None:
    detector = MarkedImageDetector()
    # Searched in every frame set: what the misses count is then one per set.
    params = FusionParams(facing=FacingParams(detector=FacingDetector.FACE, face_period_ms=0.0))
    fuser = Fuser(params, face_detector=detector)
    s = fuser.step(with_rgb(hand_built(), {"k0"}))
    assert s.facing == ("k0",)
    assert not s.flags & SkeletonFlag.GEOMETRIC_FALLBACK
    assert len(detector.searches) == 4  # every valid sensor with RGB is searched
    # No face anywhere: the geometric decision, flagged.
    misses = params.facing.face_miss_frames
    for i in range(1, misses + 1):  # k0 keeps its place through the misses
        s = fuser.step(with_rgb(hand_built(timestamp_us=i * PERIOD_US), set()))
        assert s.facing == ("k0",)
    s = fuser.step(with_rgb(hand_built(timestamp_us=(misses + 1) * PERIOD_US), set()))
    assert s.flags & SkeletonFlag.GEOMETRIC_FALLBACK
    assert set(s.facing) == {"k0", "k1", "k3"}


def test_faces_are_searched_once_per_face_period_and_reused_in_between() -> None:
    detector = MarkedImageDetector()
    params = FusionParams(facing=FacingParams(detector=FacingDetector.FACE, face_period_ms=100.0))
    fuser = Fuser(params, face_detector=detector)
    per_set = []
    for i in range(9):  # 9 sets at 30 fps: 0, 33, ..., 267 ms
        before = len(detector.searches)
        fuser.step(with_rgb(hand_built(timestamp_us=i * PERIOD_US), {"k0"}))
        per_set.append(len(detector.searches) - before)
    # Each of the 4 sensors is searched 3 times (100 ms apart or more) ...
    assert len(detector.searches) == 4 * 3
    # ... and after the first set the searches are spread out, never all in one set.
    assert per_set[0] == 4
    assert max(per_set[1:]) <= 2
    s = fuser.step(with_rgb(hand_built(timestamp_us=9 * PERIOD_US), {"k0"}))
    assert s.facing == ("k0",)  # the reused results still decide


def test_face_search_is_centred_on_the_head_the_sensor_reports() -> None:
    detector = MarkedImageDetector()
    frames = with_rgb(hand_built(rig=rig_at([0.0])), {"k0"})
    Fuser(face_detector=detector).step(frames)
    (search,) = detector.searches
    uv, _ = frames[0].calibration.rgb.project(frames[0].joints_m[J("Head")])
    assert search.x0_px < uv[0] < search.x1_px
    assert search.y0_px < uv[1] < search.y1_px


def test_geometric_mode_never_calls_the_detector() -> None:
    detector = MarkedImageDetector()
    params = FusionParams(facing=FacingParams(detector=FacingDetector.GEOMETRIC))
    Fuser(params, face_detector=detector).step(with_rgb(hand_built(), {"k0"}))
    assert detector.searches == []


# -- bone lengths ----------------------------------------------------------------------------


def true_bone_lengths_m(motion: ProceduralMotion) -> FloatArray:
    truth = procedural_motion(motion, 0.5)
    bones = KINECT_V1.bones_array()
    lengths = np.linalg.norm(truth[:, bones[:, 1]] - truth[:, bones[:, 0]], axis=2)
    np.testing.assert_allclose(lengths, lengths[:1].repeat(len(truth), axis=0), atol=1e-9)
    out: FloatArray = lengths[0]
    return out


@pytest.mark.parametrize(
    "mode",
    [
        FusionMode.SOLVE,
        pytest.param(
            FusionMode.BLEND,
            marks=pytest.mark.xfail(
                reason="the paper's estimate (median of each sensor's tracked bone norms): "
                "with the fitted Kinect knee noise (AR(1), 0.33 s, 4-11 cm) 2 s of a turn give "
                "only a few independent leg samples: thighs/shins come out up to 6 cm off "
                "(14-64 mm worst bone over seeds 1-10; 12-42 mm after 6 s). The solver's "
                "estimator (pairs of sensors, inliers of the fit) passes (docs/fusion.md)",
                strict=False,
            ),
        ),
    ],
)
def test_bone_lengths_after_warm_up_match_the_simulated_actor(
    turn: SimSequence, mode: FusionMode
) -> None:
    warmup = len(turn)
    fuser = Fuser(FusionParams(bone_lengths=BoneLengthParams(warmup_frames=warmup)))
    out = run(fuser, turn)
    assert all(s.flags & SkeletonFlag.BONE_LENGTHS_WARMING_UP for s in out[:-1])
    assert not fuser.bone_lengths.warming_up
    ideal = fuser.bone_lengths.ideal_lengths_m()
    assert np.isfinite(ideal).all()
    np.testing.assert_allclose(
        ideal, true_bone_lengths_m(ProceduralMotion.TURN_IN_PLACE), atol=0.03
    )
    # Frozen: more frames do not move them.
    after = fuser.step(turn[0][1])
    assert not after.flags & SkeletonFlag.BONE_LENGTHS_WARMING_UP
    np.testing.assert_array_equal(fuser.bone_lengths.ideal_lengths_m(), ideal)


def test_reset_bone_lengths_restarts_the_warm_up(turn: SimSequence) -> None:
    lengths = BoneLengthParams(warmup_frames=5, min_samples=3)
    fuser = Fuser(FusionParams(mode=FusionMode.BLEND, bone_lengths=lengths))
    run(fuser, turn[:5])
    assert not fuser.bone_lengths.warming_up
    fuser.reset_bone_lengths()
    assert fuser.bone_lengths.warming_up
    assert np.isnan(fuser.bone_lengths.ideal_lengths_m()).all()
    s = fuser.step(turn[5][1])
    assert s.flags & SkeletonFlag.BONE_LENGTHS_WARMING_UP
    out = run(fuser, turn[6:10])
    assert not out[-1].flags & SkeletonFlag.BONE_LENGTHS_WARMING_UP


def test_an_actor_profile_skips_the_warm_up() -> None:
    profile = {"Pelvis": 0.1}
    fuser = Fuser(BLEND, actor_profile_m=profile)
    s = fuser.step(hand_built())
    assert not s.flags & SkeletonFlag.BONE_LENGTHS_WARMING_UP
    fuser.reset_bone_lengths()
    assert fuser.bone_lengths.as_profile() == profile


# -- the frames stay in the sensor's frame -----------------------------------------------------


def test_positions_are_world_positions_of_the_chosen_sensor() -> None:
    frames = hand_built()
    s = Fuser(BLEND).step(frames)  # blend and select take sensors' joints as they are
    for j, c in enumerate(s.source):
        f = frames[c]
        back = transform_points(invert_rigid(f.calibration.world_from_sensor), s.positions_m[j])
        np.testing.assert_allclose(back, f.joints_m[j], atol=1e-12)


# -- the real Viola-Jones cascades on simulated RGB ------------------------------------------


def test_real_haar_cascades_see_faces_only_for_sensors_the_actor_faces() -> None:
    from kinectd.vision.faces import HaarFaceDetector

    tally = faces_by_facing_angle(Fuser(face_detector=HaarFaceDetector()), 2.0)
    assert tally.front_total > 20
    assert tally.front_hits / tally.front_total >= 0.8
    assert tally.back_hits == 0


def test_frame_set_time_stepping_back_does_not_break_the_filter() -> None:
    # The frame-set time is the mean of the fused frames' stamps: when a sensor with a lagging
    # clock is alone in a frame set, the time steps back. The filter must keep running.
    world = standing_skeleton(0.0, knee_bend_m=0.03)
    rig = ring_rig(4)
    fuser = Fuser(FusionParams(filter=OutputFilter.ONE_EURO))
    frames = sensor_frames(world, rig, 100_000)
    first = fuser.step(frames)
    lagging = dataclasses.replace(frames[0], timestamp_us=53_333)
    second = fuser.step([lagging])
    assert second.joint_flags.astype(bool).all()  # FILTERED on every joint, no exception
    assert np.isfinite(second.positions_m).all()
    np.testing.assert_allclose(second.positions_m, first.positions_m, atol=0.05)


def test_a_sensor_absent_for_over_a_second_rejoins_without_its_old_hysteresis() -> None:
    p = FacingParams()
    rig = ring_rig(4)
    fuser = Fuser(FusionParams(facing=p))
    # Facing k0 with k1 inside max_angle: k1 facing.
    world = standing_skeleton(0.0, knee_bend_m=0.03)
    assert "k1" in fuser.step(sensor_frames(world, rig, 0)).facing
    # Turn so that k1 sits at max_angle + 5 deg: hysteresis keeps it while it stays present.
    turned = standing_skeleton(-(p.max_angle_deg + 5.0 - 90.0), knee_bend_m=0.03)
    # k1's skeleton stays unmirrored (just past the actor's side, as a Kinect would still see it).
    assert "k1" in fuser.step(sensor_frames(turned, rig, PERIOD_US, mirrored={2})).facing
    # k1 leaves for 2 s; when it comes back at the same angle it must earn its place anew.
    others = [f for f in sensor_frames(turned, rig, 0, mirrored={2}) if f.sensor != "k1"]
    for i in range(2, 70):
        others = [dataclasses.replace(f, timestamp_us=i * PERIOD_US) for f in others]
        fuser.step(others)
    back = fuser.step(sensor_frames(turned, rig, 70 * PERIOD_US, mirrored={2}))
    assert "k1" not in back.facing
    # Control: without the absence, the same frame keeps k1 (hysteresis).
    again = Fuser(FusionParams(facing=p))
    again.step(sensor_frames(world, rig, 0))
    for i in range(1, 70):
        kept = again.step(sensor_frames(turned, rig, i * PERIOD_US, mirrored={2}))
    assert "k1" in kept.facing
