"""The simulated scene: motion, rig, ray-cast depth/labels/RGB, Kinect tracker model."""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import (
    KINECT_V1_DEPTH,
    invert_rigid,
    look_at,
    transform_points,
)
from kinectd.sim import (
    LABEL_BACKGROUND,
    BodyPart,
    Capsules,
    DepthNoise,
    Environment,
    FaceDrawing,
    KinectNoise,
    ProceduralMotion,
    add_depth_noise,
    body_capsules,
    face_photo,
    facing_angle_deg,
    heading_of,
    kinect_skeleton,
    mirror_permutation,
    procedural_motion,
    render,
    render_depth,
    render_depth_labels,
    render_rgb,
    ring_rig,
    sensor_names,
    simulate_frame,
    simulate_sequence,
)
from kinectd.sim.kinect import knee_flexion_rad
from kinectd.sim.render import raycast
from kinectd.skeleton import KINECT_V1, TrackingState

J = {name: i for i, name in enumerate(KINECT_V1.joints)}
NO_ENV = Environment(floor=False)
# Every random part of the tracker off: positions are the deterministic model.
QUIET = KinectNoise().without_jitter()


def _sphere(centre: tuple[float, float, float], radius_m: float) -> Capsules:
    c = np.array([centre], dtype=np.float64)
    return Capsules(c, c.copy(), np.array([radius_m]))


def _guard_pose() -> npt.NDArray[np.float64]:
    """PUNCHES at t = 0: boxing guard, heading 0 (facing +z, i.e. sensor k0 of ring_rig)."""
    pose: npt.NDArray[np.float64] = procedural_motion(ProceduralMotion.PUNCHES, 0.1)[0]
    return pose


def _rotated(joints: npt.NDArray[np.float64], degrees: float) -> npt.NDArray[np.float64]:
    """Joints turned about the vertical axis through the origin (heading += degrees)."""
    a = np.radians(degrees)
    r = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    out: npt.NDArray[np.float64] = joints @ r.T
    return out


def _to_sensor(cal: SensorCalibration, points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    return transform_points(invert_rigid(cal.world_from_sensor), points)


# --- motion -------------------------------------------------------------------------------


@pytest.mark.parametrize("motion", list(ProceduralMotion))
def test_bone_lengths_are_constant_and_body_is_plausible(motion: ProceduralMotion) -> None:
    p = procedural_motion(motion, 6.0)
    assert p.shape == (180, 20, 3)
    bones = KINECT_V1.bones_array()
    lengths = np.linalg.norm(p[:, bones[:, 1]] - p[:, bones[:, 0]], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(lengths[0], lengths.shape), atol=1e-9)
    names = {
        KINECT_V1.bone_name(child): length
        for (_, child), length in zip(KINECT_V1.bones, lengths[0], strict=True)
    }
    assert names["Left upper arm"] == pytest.approx(0.28)
    assert names["Right lower leg"] == pytest.approx(0.41)
    # Standing on the floor, ~1.75 m tall (head capsule top), nothing below the floor.
    assert p[..., 1].min() >= 0.0
    head = body_capsules(p[0])
    top = head.b[BodyPart.HEAD, 1] + head.radius_m[BodyPart.HEAD]
    assert 1.68 < top < 1.80
    soles = np.minimum(
        p[:, [J["AnkleLeft"], J["AnkleRight"]], 1].min(axis=1) - 0.09,
        p[:, [J["FootLeft"], J["FootRight"]], 1].min(axis=1) - 0.04,
    )
    np.testing.assert_allclose(soles, 0.0, atol=1e-9)


def test_turn_in_place_turns_a_full_circle_on_the_spot() -> None:
    p = procedural_motion("turn_in_place", 4.0 + 1.0 / 30.0)  # 0 .. 4 s inclusive
    h = heading_of(p)
    np.testing.assert_allclose(np.linalg.norm(h, axis=1), 1.0)
    assert np.all(h[:, 1] == 0.0)
    yaw = np.unwrap(np.arctan2(h[:, 0], h[:, 2]))
    assert np.degrees(yaw[-1] - yaw[0]) == pytest.approx(360.0, abs=12.0)
    assert np.all(np.diff(yaw) > 0.0)  # always turning the same way
    assert np.abs(p[:, J["HipCenter"], [0, 2]]).max() < 0.05


def test_walk_circle_stays_on_its_circle_facing_along_the_path() -> None:
    p = procedural_motion(ProceduralMotion.WALK_CIRCLE, 5.0)
    hip = p[:, J["HipCenter"]]
    np.testing.assert_allclose(np.hypot(hip[:, 0], hip[:, 2]), 0.8, atol=1e-6)
    tangent = np.gradient(hip, axis=0)
    tangent[:, 1] = 0.0
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    assert np.all(np.sum(heading_of(p) * tangent, axis=1) > 0.97)
    # Knees bend and arms swing.
    assert np.ptp(p[:, J["HandLeft"], 1]) > 0.02
    knee_angle = np.linalg.norm(p[:, J["AnkleLeft"]] - p[:, J["HipLeft"]], axis=1)
    assert np.ptp(knee_angle) > 0.05


def test_heading_of_matches_the_documented_convention() -> None:
    p = _guard_pose()
    np.testing.assert_allclose(heading_of(p), [0.0, 0.0, 1.0], atol=1e-9)  # heading 0 = +z
    np.testing.assert_allclose(heading_of(_rotated(p, 90.0)), [1.0, 0.0, 0.0], atol=1e-9)
    assert facing_angle_deg(p, (0.0, 1.0, 3.0)) == pytest.approx(0.0, abs=1e-6)
    assert facing_angle_deg(p, (0.0, 1.0, -3.0)) == pytest.approx(180.0, abs=1e-6)


def test_unknown_motion_is_rejected() -> None:
    with pytest.raises(ValueError, match="name"):
        procedural_motion("moonwalk", 1.0)
    with pytest.raises(ValueError, match="seconds"):
        procedural_motion("punches", 0.0)


# --- rig ----------------------------------------------------------------------------------


def test_ring_rig_sensors_look_at_the_centre() -> None:
    rig = ring_rig(4, radius_m=2.5, height_m=1.0, target_height_m=0.9)
    assert sensor_names(4) == ["k0", "k1", "k2", "k3"]
    np.testing.assert_allclose(rig[0].position_m, [0.0, 1.0, 2.5], atol=1e-12)
    for i, cal in enumerate(rig):
        pos = cal.position_m
        assert np.hypot(pos[0], pos[2]) == pytest.approx(2.5)
        assert pos[1] == pytest.approx(1.0)
        assert np.degrees(np.arctan2(pos[0], pos[2])) % 360.0 == pytest.approx(90.0 * i, abs=1e-9)
        uv, z = cal.depth.project(_to_sensor(cal, np.array([0.0, 0.9, 0.0])))
        np.testing.assert_allclose(uv, [cal.depth.cx_px, cal.depth.cy_px], atol=1e-6)
        assert z == pytest.approx(np.hypot(2.5, 0.1))
        np.testing.assert_array_equal(cal.rgb_from_depth, np.eye(4))


# --- depth and labels ---------------------------------------------------------------------


def test_sphere_depth_is_exact_and_silhouette_matches_projection() -> None:
    cal = SensorCalibration()  # at the world origin, looking along +z
    depth, label = render_depth_labels(_sphere((0.0, 0.0, 2.0), 0.2), cal, NO_ENV)
    assert depth.dtype == np.uint16
    assert label.dtype == np.int16
    u, v = round(KINECT_V1_DEPTH.cx_px), round(KINECT_V1_DEPTH.cy_px)
    assert depth[v, u] == 1800
    # The tangent cone of a sphere at distance d spans 2 f r / sqrt(d^2 - r^2) pixels.
    expected_w = 2.0 * KINECT_V1_DEPTH.fx_px * 0.2 / np.sqrt(2.0**2 - 0.2**2)
    expected_h = 2.0 * KINECT_V1_DEPTH.fy_px * 0.2 / np.sqrt(2.0**2 - 0.2**2)
    cols = np.flatnonzero((depth > 0).any(axis=0))
    rows = np.flatnonzero((depth > 0).any(axis=1))
    assert cols.size == pytest.approx(expected_w, abs=1.5)
    assert rows.size == pytest.approx(expected_h, abs=1.5)
    assert np.all(label[depth > 0] == 0)
    assert np.all(label[depth == 0] == LABEL_BACKGROUND)
    # Off-centre pixels: the exact ray-sphere entry depth, to the millimetre.
    for du in (-40, 25):
        ray = np.array(
            [
                (KINECT_V1_DEPTH.cx_px - (u + du)) / KINECT_V1_DEPTH.fx_px,
                (KINECT_V1_DEPTH.cy_px - v) / KINECT_V1_DEPTH.fy_px,
                1.0,
            ]
        )
        c = np.array([0.0, 0.0, 2.0])
        b = ray @ c
        t = (b - np.sqrt(b * b - (ray @ ray) * (c @ c - 0.04))) / (ray @ ray)
        assert abs(int(depth[v, u + du]) - t * 1000.0) <= 0.5


def test_capsule_depth_and_extent() -> None:
    cal = SensorCalibration()
    caps = Capsules(np.array([[-0.3, 0.0, 2.0]]), np.array([[0.3, 0.0, 2.0]]), np.array([0.1]))
    depth = render_depth(caps, cal, NO_ENV)
    v = round(KINECT_V1_DEPTH.cy_px)
    u = round(KINECT_V1_DEPTH.cx_px)
    assert depth[v, u] == 1900
    cols = np.flatnonzero(depth[v] > 0)
    half_len_px = KINECT_V1_DEPTH.fx_px * 0.3 / 2.0
    cap_px = KINECT_V1_DEPTH.fx_px * 0.1 / np.sqrt(2.0**2 - 0.1**2)
    assert cols.size == pytest.approx(2 * (half_len_px + cap_px), abs=3.0)
    rows = np.flatnonzero(depth[:, u] > 0)
    assert rows.size == pytest.approx(
        2.0 * KINECT_V1_DEPTH.fy_px * 0.1 / np.sqrt(2.0**2 - 0.1**2), abs=1.5
    )


def test_depth_range_and_floor() -> None:
    cal = SensorCalibration(world_from_sensor=look_at((0.0, 1.0, 0.0), (0.0, 1.0, 1.0)))
    near, near_label = render_depth_labels(_sphere((0.0, 1.0, 0.6), 0.05), cal, NO_ENV)
    far, _ = render_depth_labels(_sphere((0.0, 1.0, 5.0), 0.3), cal, NO_ENV)
    assert not near.any()
    assert not far.any()
    assert (near_label == 0).any()  # labels name what is hit even out of range
    floor = render_depth(Capsules(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)), cal)
    # A horizontal camera 1 m up sees the floor at z = h fy / (v - cy) below the horizon.
    for v in (400, 470):
        expected_mm = 1000.0 * 1.0 * KINECT_V1_DEPTH.fy_px / (v - KINECT_V1_DEPTH.cy_px)
        assert abs(int(floor[v, 320]) - expected_mm) <= 0.5
    assert not floor[: int(KINECT_V1_DEPTH.cy_px)].any()  # sky: nothing up there
    assert not floor[300].any()  # floor beyond 4 m reads 0


def test_wall_is_rendered_when_asked() -> None:
    rig = ring_rig(radius_m=1.5)
    empty = Capsules(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    depth = render_depth(empty, rig[0], Environment(floor=False, wall_radius_m=2.0))
    u, v = round(KINECT_V1_DEPTH.cx_px), round(KINECT_V1_DEPTH.cy_px)
    # 1.5 m to the centre + 2 m beyond, along an axis sloping down 0.1 m per 1.5 m.
    assert depth[v, u] == pytest.approx(3500.0 * np.hypot(1.0, 0.1 / 1.5), abs=3)
    assert not render_depth(empty, rig[0], NO_ENV).any()


def test_bounding_box_culling_loses_no_pixel(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(11)
    a = np.column_stack(
        [rng.uniform(-2, 2, 12), rng.uniform(-1.5, 1.5, 12), rng.uniform(0.9, 4, 12)]
    )
    b = a + rng.normal(0.0, 0.3, a.shape)
    b[:, 2] = np.maximum(b[:, 2], 0.9)
    caps = Capsules(a, b, rng.uniform(0.03, 0.3, 12))
    cal = SensorCalibration()
    culled = render_depth_labels(caps, cal, NO_ENV, max_depth_m=10.0)
    monkeypatch.setattr(render, "_capsule_box", lambda a, b, r, i: (0, 0, i.width_px, i.height_px))
    full = render_depth_labels(caps, cal, NO_ENV, max_depth_m=10.0)
    np.testing.assert_array_equal(culled[0], full[0])
    np.testing.assert_array_equal(culled[1], full[1])
    assert (full[1] >= 0).sum() > 10_000


def test_label_image_names_the_nearest_part() -> None:
    cal = SensorCalibration()
    caps = Capsules(
        np.array([[0.0, 0.0, 3.0], [0.05, 0.0, 2.0]]),
        np.array([[0.0, 0.0, 3.0], [0.05, 0.0, 2.0]]),
        np.array([0.5, 0.1]),
    )
    depth, label = render_depth_labels(caps, cal, NO_ENV)
    u, v = round(KINECT_V1_DEPTH.cx_px), round(KINECT_V1_DEPTH.cy_px)
    u_near = round(KINECT_V1_DEPTH.cx_px - KINECT_V1_DEPTH.fx_px * 0.05 / 2.0)
    assert label[v, u_near] == 1
    assert depth[v, u_near] == 1900
    assert label[v, u + 80] == 0  # beside the small sphere: the big one behind
    # On the body: from the front, the fists of the guard cover the chest; the head is HEAD.
    rig = ring_rig()
    pose = _guard_pose()
    _, body_label = render_depth_labels(body_capsules(pose), rig[0])
    uv, _ = rig[0].depth.project(_to_sensor(rig[0], pose))
    px = np.rint(uv).astype(int)
    assert body_label[px[J["Head"], 1], px[J["Head"], 0]] == BodyPart.HEAD
    assert body_label[px[J["HandRight"], 1], px[J["HandRight"], 0]] == BodyPart.HAND_RIGHT
    assert body_label[px[J["HipLeft"], 1], px[J["HipLeft"], 0]] in (
        BodyPart.PELVIS,
        BodyPart.THIGH_LEFT,
    )


def test_depth_noise_grows_with_distance_and_drops_edge_pixels() -> None:
    rng = np.random.default_rng(3)
    flat1 = np.full((200, 200), 1000, dtype=np.uint16)
    flat3 = np.full((200, 200), 3000, dtype=np.uint16)
    n1 = add_depth_noise(flat1, rng).astype(float)
    n3 = add_depth_noise(flat3, rng).astype(float)
    assert 1.0 < n1.std() < 3.0  # 1.4 mm Gaussian + 2.9 mm quantisation steps
    assert 10.0 < n3.std() < 20.0  # 12.8 mm + 26 mm steps
    assert abs(n3.mean() - 3000.0) < 3.0
    assert np.unique(n3).size < 30  # quantised like disparity
    step = np.full((100, 100), 1500, dtype=np.uint16)
    step[:, 50:] = 3000
    step[:, :5] = 0
    noisy = add_depth_noise(step, rng)
    holes = noisy == 0
    assert holes[:, :5].all()  # no reading stays no reading
    # Holes only next to the jump (and next to the no-reading band).
    cols = np.flatnonzero(holes[:, 6:].any(axis=0)) + 6
    assert cols.size > 0
    assert cols.min() >= 49
    assert cols.max() <= 52
    assert holes[:, 50].mean() > 0.4  # far side of the edge loses most pixels
    quiet = add_depth_noise(
        step,
        rng,
        DepthNoise(edge_drop_prob=0.0, edge_second_drop_prob=0.0, near_edge_drop_prob=0.0),
    )
    assert not (quiet[:, 5:] == 0).any()
    assert holes[:, 5].any()  # beside no reading: the near-side edge pixel flickers too


# --- Kinect skeleton model ----------------------------------------------------------------


def _skeletons(
    pose: npt.NDArray[np.float64], params: KinectNoise, seed: int = 0
) -> list[tuple[npt.NDArray[np.float64], npt.NDArray[np.uint8]]]:
    rng = np.random.default_rng(seed)
    caps = body_capsules(pose)
    out = []
    for cal in ring_rig():
        depth, label = render_depth_labels(caps, cal)
        out.append(kinect_skeleton(pose, cal, depth, label, rng, params=params))
    return out


def test_front_sensor_gets_the_truth_and_back_sensor_a_mirrored_pose() -> None:
    pose = _guard_pose()  # faces k0, back to k2
    rig = ring_rig()
    skeletons = _skeletons(pose, KinectNoise())
    front, front_states = skeletons[0]
    back, back_states = skeletons[2]
    front_w = transform_points(rig[0].world_from_sensor, front)
    back_w = transform_points(rig[2].world_from_sensor, back)
    assert np.all(front_states == TrackingState.TRACKED)
    # Within the jitter: a few cm, the unstable Kinect knees (~4 cm per axis) up to ~15 cm.
    errors = np.linalg.norm(front_w - pose, axis=1)
    knees = [J["KneeLeft"], J["KneeRight"]]
    assert np.delete(errors, knees).max() < 0.1
    assert errors[knees].max() < 0.2
    for cal, joints_w in ((rig[0], front_w), (rig[2], back_w)):
        to_sensor = cal.position_m - joints_w[J["Spine"]]
        to_sensor[1] = 0.0
        assert heading_of(joints_w) @ (to_sensor / np.linalg.norm(to_sensor)) > 0.9
    # Left and right swapped against the truth (the torso joints are tracked, not inferred).
    perm = mirror_permutation()
    assert KINECT_V1.joints[perm[J["ShoulderLeft"]]] == "ShoulderRight"
    for name in ("ShoulderLeft", "ShoulderRight", "HipLeft", "HipRight"):
        j = J[name]
        assert back_states[j] == TrackingState.TRACKED
        assert np.linalg.norm(back_w[j] - pose[perm[j]]) < 0.08
        assert np.linalg.norm(back_w[j] - pose[j]) > 0.12
    # In the back sensor's frame the mirrored skeleton is a normal front view: right has larger x.
    assert back[J["ShoulderRight"], 0] > back[J["ShoulderLeft"], 0]


def test_occluded_joints_are_inferred_and_pulled_toward_the_occluder() -> None:
    pose = _guard_pose()
    rig = ring_rig()
    skeletons = _skeletons(pose, QUIET)
    # k1 (ring angle 90, on the actor's left) does not see the right arm behind the chest.
    joints, states = skeletons[1]
    for name in ("WristRight", "HandRight"):
        assert states[J[name]] == TrackingState.INFERRED
    for name in ("WristLeft", "HandLeft", "ElbowLeft", "Head", "ShoulderCenter"):
        assert states[J[name]] == TrackingState.TRACKED
    truth = _to_sensor(rig[1], pose)
    tracked = states == TrackingState.TRACKED
    np.testing.assert_allclose(joints[tracked], truth[tracked], atol=1e-12)
    hand = J["HandRight"]
    assert joints[hand, 2] < truth[hand, 2] - 0.05  # pulled toward the occluding surface
    # From the back (k2) the fists in front of the chest are hidden as well.
    back_states = skeletons[2][1]
    for name in ("HandLeft", "HandRight"):
        assert back_states[J[name]] == TrackingState.INFERRED
    assert np.all(skeletons[0][1] == TrackingState.TRACKED)


def test_out_of_view_joints_are_not_tracked_with_a_finite_guess() -> None:
    pose = _guard_pose()
    # A sensor 1.3 m in front of the actor at chest height: head and feet leave the image.
    cal = SensorCalibration(world_from_sensor=look_at((0.0, 1.1, 1.3), (0.0, 1.1, 0.0)))
    depth, label = render_depth_labels(body_capsules(pose), cal)
    joints, states = kinect_skeleton(
        pose, cal, depth, label, np.random.default_rng(0), params=QUIET
    )
    uv, _z = cal.depth.project(_to_sensor(cal, pose))
    outside = (
        (uv[:, 1] < 0)
        | (uv[:, 1] > cal.depth.height_px - 1)
        | (uv[:, 0] < 0)
        | (uv[:, 0] > cal.depth.width_px - 1)
    )
    assert outside[J["FootLeft"]]
    assert outside[J["AnkleRight"]]
    np.testing.assert_array_equal(states == TrackingState.NOT_TRACKED, outside)
    assert np.all(np.isfinite(joints))
    guess_uv, _ = cal.depth.project(joints[outside])
    assert np.all((guess_uv[:, 1] >= -0.5) & (guess_uv[:, 1] <= cal.depth.height_px - 0.5))
    # Beyond the depth range: nothing tracked at all.
    far = SensorCalibration(world_from_sensor=look_at((0.0, 1.0, 6.0), (0.0, 1.0, 0.0)))
    depth, label = render_depth_labels(body_capsules(pose), far)
    _, far_states = kinect_skeleton(pose, far, depth, label, np.random.default_rng(0))
    assert np.all(far_states == TrackingState.NOT_TRACKED)


def test_tracked_jitter_has_the_configured_size() -> None:
    pose = _guard_pose()
    cal = ring_rig()[0]
    caps = body_capsules(pose)
    depth, label = render_depth_labels(caps, cal)
    rng = np.random.default_rng(5)
    truth = _to_sensor(cal, pose)
    errors = np.stack(
        [kinect_skeleton(pose, cal, depth, label, rng)[0] - truth for _ in range(200)]
    )
    # Each call is a fresh tracker: a joint's error is a new bias + shared offset (+ the
    # pelvis block's, + the hips' vertical part, a third of it per axis) + own part.
    params = KinectNoise()
    own = params.joint_sigmas_m()
    own[[J["KneeLeft"], J["KneeRight"]]] = params.knee_sigma_m(knee_flexion_rad(pose))
    pelvis_block = np.isin(KINECT_V1.joints, ["HipCenter", "Spine", "HipLeft", "HipRight"])
    hips = np.isin(KINECT_V1.joints, ["HipLeft", "HipRight"])
    expected = np.sqrt(
        own**2
        + params.sigma_shared_m**2
        + params.sigma_bias_m**2
        + np.where(pelvis_block, params.sigma_pelvis_m**2, 0.0)
        + np.where(hips, params.sigma_hip_vertical_m**2 / 3.0, 0.0)
    )
    np.testing.assert_allclose(errors.std(axis=(0, 2)), expected, rtol=0.15)
    # The shared offset cancels between joints: the pelvis bone sees only own parts and bias.
    pelvis = errors[:, J["Spine"]] - errors[:, J["HipCenter"]]
    steady = np.sqrt(2.0 * (params.sigma_torso_m**2 + params.sigma_bias_m**2))
    assert pelvis.std() == pytest.approx(steady, rel=0.15)
    # The fitted pattern (docs/realism.md): knees > elbows > hands > pelvis.
    sig = params.joint_sigmas_m()
    assert sig[J["KneeLeft"]] > sig[J["ElbowLeft"]] > sig[J["HandLeft"]] > sig[J["Spine"]]


def _placed(
    offset_m: float | None, seed: int = 0
) -> list[tuple[npt.NDArray[np.float64], npt.NDArray[np.uint8]]]:
    """Skeletons of the guard pose from every ring sensor, jitter-free, with this offset."""
    return _skeletons(_guard_pose(), dataclasses.replace(QUIET, surface_offset_m=offset_m), seed)


def test_surface_offset_puts_tracked_joints_behind_the_seen_surface() -> None:
    pose = _guard_pose()
    cal = ring_rig()[0]  # in front of the actor
    depth, _label = render_depth_labels(body_capsules(pose), cal)
    truth = _to_sensor(cal, pose)
    spine = J["Spine"]
    joints, states = _placed(0.039)[0]
    assert states[spine] == TrackingState.TRACKED
    u, v = np.rint(cal.depth.project(truth[spine : spine + 1])[0][0]).astype(int)
    surface = truth[spine] * (depth[v, u] / 1000.0) / truth[spine, 2]  # on the joint's ray
    reported = joints[spine]
    # On the ray through the true joint, 0.039 m beyond the rendered surface.
    ray = truth[spine] / np.linalg.norm(truth[spine])
    np.testing.assert_allclose(reported / np.linalg.norm(reported), ray, atol=1e-9)
    assert np.linalg.norm(reported) - np.linalg.norm(surface) == pytest.approx(0.039, abs=0.003)
    # Biased toward the sensor, the more so the nearer the joint is put to the surface: the
    # trunk (r 0.135) is much thicker than the offset.
    radius = 0.135
    error = np.linalg.norm(reported - truth[spine])
    assert reported[2] < truth[spine, 2] - 0.05
    assert error == pytest.approx(radius - 0.039, abs=0.01)
    deeper = _placed(0.08)[0][0][spine]
    assert np.linalg.norm(deeper - truth[spine]) < error - 0.03
    assert deeper[2] < truth[spine, 2]
    # Never deeper than the joint's depth plus its radius (stays inside the body).
    capped = _placed(1.0)[0][0][spine]
    assert capped[2] == pytest.approx(truth[spine, 2] + radius, abs=1e-9)


def test_surface_offset_leaves_inferred_joints_and_default_unchanged() -> None:
    default = _skeletons(_guard_pose(), KinectNoise(), 4)
    unset = _skeletons(_guard_pose(), KinectNoise(surface_offset_m=None), 4)
    for (a, sa), (b, sb) in zip(default, unset, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(sa, sb)
    # k1 sees the right hand occluded (INFERRED): placement only touches TRACKED joints.
    off, on = _placed(None)[1], _placed(0.039)[1]
    np.testing.assert_array_equal(off[1], on[1])
    inferred = on[1] == TrackingState.INFERRED
    assert inferred.any()
    np.testing.assert_array_equal(off[0][inferred], on[0][inferred])
    assert not np.allclose(off[0][~inferred], on[0][~inferred])
    for bad in (-0.01, float("nan")):
        with pytest.raises(ValueError, match="surface_offset_m"):
            KinectNoise(surface_offset_m=bad)


# --- RGB and faces ------------------------------------------------------------------------


def _face_pixels(
    pose: npt.NDArray[np.float64],
    cal: SensorCalibration,
    face: npt.NDArray[np.uint8],
    drawing: FaceDrawing | None = None,
) -> npt.NDArray[np.bool_]:
    drawing = drawing or FaceDrawing()
    caps = body_capsules(pose)
    with_face = render_rgb(caps, cal, pose, face, drawing=drawing)
    without = render_rgb(caps, cal, pose, None, drawing=drawing)
    assert with_face.shape == (cal.rgb.height_px, cal.rgb.width_px, 3)
    assert with_face.dtype == np.uint8
    changed: npt.NDArray[np.bool_] = np.any(with_face != without, axis=-1)
    return changed


def test_face_photo_is_drawn_only_for_sensors_the_actor_faces() -> None:
    photo = face_photo()
    assert photo.shape == (152, 152, 3)
    assert photo.dtype == np.uint8
    assert photo.std() > 30.0  # a photograph, not a flat patch
    rig = ring_rig()
    pose = _rotated(_guard_pose(), 20.0)  # front k0 at 20 deg, k1 at 70 deg, k2, k3 behind/side
    counts = [int(_face_pixels(pose, cal, photo).sum()) for cal in rig]
    assert counts[0] > 500  # ~ the head's ~40 x 50 px at 2.5 m
    assert 0 < counts[1] < counts[0]  # 70 deg: narrowed and pushed to the visible side
    assert counts[2] == 0
    assert counts[3] == 0
    # The pasted pixels carry the photo's colours (skin, hair), not the flat head colour.
    caps = body_capsules(pose)
    image = render_rgb(caps, rig[0], pose, photo)
    pasted = image[_face_pixels(pose, rig[0], photo)].astype(float)
    assert pasted.std(axis=0).mean() > 20.0
    assert (
        np.abs(pasted.mean(axis=0) - photo[40:110, 40:110].reshape(-1, 3).mean(axis=0)).max() < 45.0
    )


def test_face_is_scaled_with_depth_and_clipped_to_the_head() -> None:
    magenta = np.zeros((152, 152, 3), dtype=np.uint8)
    magenta[..., 0] = 255
    magenta[..., 2] = 255
    small = FaceDrawing(face_width_m=0.05)  # crop 0.08 m wide: fits inside the head
    pose = _guard_pose()
    rig = ring_rig()
    mask = _face_pixels(pose, rig[0], magenta, small)
    cols = np.flatnonzero(mask.any(axis=0))
    head_z = _to_sensor(rig[0], pose[[J["Head"]]])[0, 2]
    expected = 0.05 / (95.0 / 152.0) * rig[0].rgb.fx_px / (head_z - 0.08)
    assert cols.size == pytest.approx(expected, abs=2.0)
    # Full size: clipped to the head, never painted over the body or background.
    caps = body_capsules(pose)
    big = _face_pixels(pose, rig[0], magenta)
    world_from_rgb = rig[0].world_from_sensor
    hits = raycast(caps.transformed(invert_rigid(world_from_rgb)), rig[0].rgb, world_from_rgb)
    assert big.any()
    assert np.all(hits.label[big] == BodyPart.HEAD)
    # Turned 60 deg away: narrower.
    turned = _face_pixels(_rotated(pose, 60.0), rig[0], magenta, small)
    assert 0 < np.flatnonzero(turned.any(axis=0)).size < cols.size


# --- scene --------------------------------------------------------------------------------


def test_simulate_frame_returns_one_sensor_frame_per_sensor() -> None:
    rig = ring_rig()
    names = sensor_names(4)
    pose = _guard_pose()
    frames = simulate_frame(pose, rig, names, np.random.default_rng(0), 1234)
    assert [f.sensor for f in frames] == names
    for f, cal in zip(frames, rig, strict=True):
        assert f.timestamp_us == 1234
        assert f.calibration is cal
        assert f.joints_m.shape == (20, 3)
        assert f.joints_m.dtype == np.float64
        assert f.states.shape == (20,)
        assert f.states.dtype == np.uint8
        assert f.depth_mm is not None
        assert f.depth_mm.shape == (480, 640)
        assert f.depth_mm.dtype == np.uint16
        assert f.rgb is not None
        assert f.rgb.shape == (480, 640, 3)
        assert f.skeleton_valid
    bare = simulate_frame(
        pose, rig, names, np.random.default_rng(0), 0, with_rgb=False, with_depth=False
    )
    assert all(f.rgb is None and f.depth_mm is None for f in bare)
    with pytest.raises(ValueError, match="names"):
        simulate_frame(pose, rig, names[:3], np.random.default_rng(0), 0)


def test_simulate_sequence_is_timed_and_reproducible() -> None:
    rig = ring_rig()

    def run(
        seed: int,
    ) -> list[tuple[npt.NDArray[np.float64], list[npt.NDArray[np.float64]], list[int]]]:
        seq = simulate_sequence(
            "walk_circle", 0.2, rig, np.random.default_rng(seed), with_rgb=False, with_depth=False
        )
        return [
            (truth, [f.joints_m for f in frames], [f.timestamp_us for f in frames])
            for truth, frames in seq
        ]

    a, b = run(7), run(7)
    assert len(a) == 6
    stamps = [s[0] for _, _, s in a]
    assert stamps == [i * 33333 for i in range(6)]
    assert all(len(set(s)) == 1 for _, _, s in a)  # one stamp per frame set, no clock offsets
    truth = procedural_motion("walk_circle", 0.2)
    for (t1, j1, _), (t2, j2, _), t in zip(a, b, truth, strict=True):
        np.testing.assert_array_equal(t1, t)
        np.testing.assert_array_equal(t1, t2)
        for x, y in zip(j1, j2, strict=True):
            np.testing.assert_array_equal(x, y)
    assert not np.array_equal(run(8)[0][1][0], a[0][1][0])
