"""Features at the edge (kinectd.fusion.edge): what a capture computes from its own depth and
RGB, and the Fuser consuming it.

The equivalence tests fuse simulated takes twice: once from the full frames (images, the
fusion computing the ``cloud = "own"`` normals, the occlusion test and the face search), once
from compact frames (no images, the features EdgeFeatures computed per sensor), and require
the same skeletons. Joints go through float32 first in both, as the wire carries them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.fusion.edge import EdgeFeatures, EdgeParams, body_box_px
from kinectd.fusion.fuser import Fuser
from kinectd.fusion.normals import DepthView, depth_normals
from kinectd.fusion.params import (
    FacingDetector,
    FacingParams,
    FusionMode,
    FusionParams,
    NormalCloud,
    NormalParams,
    needs_depth_images,
)
from kinectd.fusion.types import (
    FaceBox,
    FaceResult,
    FaceSearch,
    FrameFeatures,
    JointFlag,
    SensorCalibration,
    SensorFrame,
    UnifiedSkeleton,
)
from kinectd.geometry.camera import invert_rigid, transform_points
from kinectd.sim import ProceduralMotion, ring_rig, simulate_sequence
from kinectd.skeleton import KINECT_V1

FloatArray = npt.NDArray[np.float64]
FrameSets = list[list[SensorFrame]]

OWN = NormalParams(cloud=NormalCloud.OWN)
GEOMETRIC = FacingParams(detector=FacingDetector.GEOMETRIC)
HEAD = KINECT_V1.index("Head")


def on_the_wire(frames: Sequence[SensorFrame]) -> list[SensorFrame]:
    """The frames as the fusion decodes them: joints rounded through float32."""
    return [
        dataclasses.replace(f, joints_m=f.joints_m.astype(np.float32).astype(np.float64))
        for f in frames
    ]


def take(
    motion: ProceduralMotion,
    seconds: float,
    *,
    sensors: int = 4,
    seed: int,
    fps: float = 30.0,
    with_rgb: bool = False,
    first_angle_deg: float = 0.0,
) -> FrameSets:
    rig = ring_rig(sensors, first_angle_deg=first_angle_deg)
    rng = np.random.default_rng(seed)
    return [
        on_the_wire(frames)
        for _, frames in simulate_sequence(
            motion, seconds, rig, rng, fps=fps, with_rgb=with_rgb, with_depth=True
        )
    ]


@pytest.fixture(scope="module")
def punches() -> FrameSets:
    return take(ProceduralMotion.PUNCHES, 0.4, seed=2)


@pytest.fixture(scope="module")
def walk3() -> FrameSets:
    return take(ProceduralMotion.WALK_CIRCLE, 0.4, sensors=3, seed=7, first_angle_deg=20.0)


@pytest.fixture(scope="module")
def turn_rgb() -> FrameSets:
    return take(ProceduralMotion.TURN_IN_PLACE, 1.2, seed=4, fps=10.0, with_rgb=True)


def compact(
    sets: FrameSets, params: FusionParams, detector: object = None, *, only: set[str] | None = None
) -> FrameSets:
    """The sets as 1.3 captures publish them: features, no images (for the sensors in
    ``only``; the others keep their full frames, as an older capture process sends them)."""
    edges: dict[str, EdgeFeatures] = {}
    out = []
    for frames in sets:
        row = []
        for f in frames:
            if only is not None and f.sensor not in only:
                row.append(f)
                continue
            edge = edges.setdefault(
                f.sensor,
                EdgeFeatures(EdgeParams.from_fusion(params), detector),  # type: ignore[arg-type]
            )
            features = edge.of_frame(f)
            assert features is not None
            row.append(dataclasses.replace(f, depth_mm=None, rgb=None, features=features))
        out.append(row)
    return out


def fuse(fuser: Fuser, sets: FrameSets) -> list[UnifiedSkeleton]:
    return [fuser.step(frames) for frames in sets]


def assert_same_skeletons(a: list[UnifiedSkeleton], b: list[UnifiedSkeleton]) -> None:
    assert len(a) == len(b)
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        np.testing.assert_allclose(x.positions_m, y.positions_m, atol=1e-6, err_msg=f"set {k}")
        np.testing.assert_array_equal(x.joint_flags, y.joint_flags, err_msg=f"set {k}")
        np.testing.assert_array_equal(x.source, y.source, err_msg=f"set {k}")
        assert x.flags == y.flags, k
        assert x.facing == y.facing, k
        assert x.faces_detected == y.faces_detected, k
        assert x.normal_sources == y.normal_sources, k


# -- equivalence -----------------------------------------------------------------------------


@pytest.mark.parametrize("mode", list(FusionMode))
def test_features_fuse_to_the_same_skeletons_as_the_full_frames(
    punches: FrameSets, mode: FusionMode
) -> None:
    params = FusionParams(mode=mode, normals=OWN, facing=GEOMETRIC)
    full = fuse(Fuser(params), punches)
    edge = fuse(Fuser(params), compact(punches, params))
    assert_same_skeletons(full, edge)
    # The test means something: depth normals and the occlusion test took part.
    assert sum(s.normal_sources["depth"] for s in full) > 0


def test_equivalence_holds_on_another_rig_and_motion(walk3: FrameSets) -> None:
    params = FusionParams(mode=FusionMode.SELECT, normals=OWN, facing=GEOMETRIC)
    assert_same_skeletons(fuse(Fuser(params), walk3), fuse(Fuser(params), compact(walk3, params)))


def test_edge_normals_rotated_into_the_world_are_the_fusion_own_normals(
    punches: FrameSets,
) -> None:
    n = OWN
    edge = EdgeFeatures(EdgeParams(normals=n, facing=GEOMETRIC), None)
    compared = 0
    for frames in punches[:4]:
        views = [
            DepthView(
                f.depth_mm,  # type: ignore[arg-type]
                f.calibration.depth,
                f.calibration.world_from_sensor,
                invert_rigid(f.calibration.world_from_sensor),
            )
            for f in frames
        ]
        for i, f in enumerate(frames):
            features = edge.of_frame(f)
            assert features is not None
            world = transform_points(f.calibration.world_from_sensor, f.joints_m)
            fused, _, ok = depth_normals(
                world,
                views,
                n.neighbours,
                n.window_px,
                n.max_distance_m,
                n.max_surface_variation,
                own_view=np.full(len(world), i, dtype=np.intp),
            )
            rotated = features.normals_sensor @ f.calibration.world_from_sensor[:3, :3].T
            np.testing.assert_array_equal(np.isfinite(rotated).all(axis=1), ok)
            np.testing.assert_allclose(rotated[ok], fused[ok], atol=1e-6)
            compared += int(ok.sum())
    assert compared > 0


def test_face_results_are_those_of_the_fusion_search(turn_rgb: FrameSets) -> None:
    haar = pytest.importorskip("kinectd.vision.faces").HaarFaceDetector()
    # Every frame set searched (no period): the fusion-side and the edge searches line up.
    for detector in (FacingDetector.FACE, FacingDetector.BOTH):
        facing = FacingParams(detector=detector, face_period_ms=0.0)
        params = FusionParams(mode=FusionMode.SELECT, normals=OWN, facing=facing)
        full = fuse(Fuser(params, face_detector=haar), turn_rgb)
        edge = fuse(Fuser(params), compact(turn_rgb, params, haar))
        assert_same_skeletons(full, edge)
        assert sum(len(s.faces_detected) for s in full) > len(full) // 2  # faces were seen


# -- mixed and degraded frame sets -----------------------------------------------------------


def test_sensors_with_and_without_features_fuse_together(punches: FrameSets) -> None:
    params = FusionParams(mode=FusionMode.BLEND, normals=OWN, facing=GEOMETRIC)
    mixed = compact(punches, params, only={"k0", "k2"})
    assert mixed[0][0].features is not None
    assert mixed[0][1].features is None
    assert mixed[0][1].depth_mm is not None
    assert_same_skeletons(fuse(Fuser(params), punches), fuse(Fuser(params), mixed))


def test_frames_with_neither_features_nor_depth_get_skeleton_normals_and_no_occlusion(
    punches: FrameSets,
) -> None:
    params = FusionParams(mode=FusionMode.SELECT, normals=OWN, facing=GEOMETRIC)
    bare = [[dataclasses.replace(f, depth_mm=None) for f in frames] for frames in punches]
    out = fuse(Fuser(params), bare)
    for s in out:
        assert s.normal_sources["depth"] == 0
        seen = (s.joint_flags & JointFlag.NO_CANDIDATE) == 0
        assert ((s.joint_flags[seen] & JointFlag.NORMAL_FROM_SKELETON) != 0).all()
        assert not (s.joint_flags & JointFlag.OCCLUDED).any()


def test_merged_cloud_uses_the_depth_images_and_features_only_without_them(
    punches: FrameSets,
) -> None:
    merged = FusionParams(
        mode=FusionMode.SELECT, facing=GEOMETRIC, normals=NormalParams(cloud=NormalCloud.MERGED)
    )
    assert needs_depth_images(merged)
    assert not needs_depth_images(FusionParams())  # the default: own, from the features
    with_features = compact(punches, merged)
    # Features and the depth images (the worker subscribed to depth.<sensor>): the paper's.
    both = [
        [dataclasses.replace(c, depth_mm=f.depth_mm) for c, f in zip(cs, fs, strict=True)]
        for cs, fs in zip(with_features, punches, strict=True)
    ]
    assert_same_skeletons(fuse(Fuser(merged), punches), fuse(Fuser(merged), both))
    # No depth arrived: the captures' own-cloud normals rather than none at all.
    own = FusionParams(mode=FusionMode.SELECT, normals=OWN, facing=GEOMETRIC)
    assert_same_skeletons(fuse(Fuser(own), punches), fuse(Fuser(merged), with_features))


def test_a_feature_block_of_the_wrong_shape_is_rejected_naming_it(punches: FrameSets) -> None:
    params = FusionParams(normals=OWN, facing=GEOMETRIC)
    frames = compact(punches[:1], params)[0]
    features = frames[1].features
    assert features is not None
    bad = dataclasses.replace(features, normals_sensor=features.normals_sensor[:5])
    frames[1] = dataclasses.replace(frames[1], features=bad)
    with pytest.raises(ValueError, match=r"sensor k1: features.normals_sensor"):
        Fuser(params).step(frames)


# -- the edge computation --------------------------------------------------------------------


class CountingDetector:
    """A face detector returning fixed boxes and recording its searches."""

    def __init__(self, kinds: Sequence[str]) -> None:
        self.kinds = list(kinds)
        self.searches: list[FaceSearch] = []

    def detect(self, rgb: npt.NDArray[np.uint8], search: FaceSearch) -> list[FaceBox]:
        self.searches.append(search)
        return [FaceBox(search.x0_px, search.y0_px, 40, 40, kind) for kind in self.kinds]


def one_frame(punches: FrameSets) -> SensorFrame:
    f = punches[0][0]
    cal = f.calibration
    rgb = np.zeros((cal.rgb.height_px, cal.rgb.width_px, 3), dtype=np.uint8)
    return dataclasses.replace(f, rgb=rgb)


def compute_at(
    edge: EdgeFeatures, f: SensorFrame, host_ts_ns: int, **changes: object
) -> FrameFeatures | None:
    args: dict[str, object] = {
        "joints_m": f.joints_m,
        "states": f.states,
        "skeleton_valid": f.skeleton_valid,
        "calibration": f.calibration,
        "host_ts_ns": host_ts_ns,
        "depth_mm": f.depth_mm,
        "rgb": f.rgb,
        "player_index": None,
    }
    args.update(changes)
    return edge.compute(**args)  # type: ignore[arg-type]


def test_a_frame_without_depth_has_no_features(punches: FrameSets) -> None:
    f = one_frame(punches)
    edge = EdgeFeatures(EdgeParams.from_fusion(FusionParams()), CountingDetector(["frontal"]))
    assert compute_at(edge, f, 0, depth_mm=None) is None


def test_the_face_search_runs_every_period_and_repeats_its_result_with_its_age(
    punches: FrameSets,
) -> None:
    f = one_frame(punches)
    detector = CountingDetector(["frontal"])
    params = FusionParams(facing=FacingParams(face_period_ms=100.0))
    edge = EdgeFeatures(EdgeParams.from_fusion(params), detector)
    ages, searched = [], []
    for k in range(7):  # 30 fps: 0, 33.3, ..., 200 ms
        features = compute_at(edge, f, 10**12 + k * 33_333_333)
        assert features is not None
        assert features.face is not None
        assert features.face == FaceResult(True, None, features.face.age_ms)
        ages.append(round(features.face.age_ms, 3))
        searched.append(len(detector.searches))
    assert ages == [0.0, 33.333, 66.667, 100.0, 0.0, 33.333, 66.667]
    assert searched == [1, 1, 1, 1, 2, 2, 2]
    # The search is the fusion's (around the head, profiles included).
    assert all(s.profiles for s in detector.searches)
    # A clock that stepped back searches again rather than reporting a negative age.
    features = compute_at(edge, f, 10**12)
    assert features is not None
    assert features.face == FaceResult(True, None, 0.0)
    assert len(detector.searches) == 3


def test_face_period_zero_searches_every_frame(punches: FrameSets) -> None:
    f = one_frame(punches)
    detector = CountingDetector([])
    params = FusionParams(facing=FacingParams(face_period_ms=0.0))
    edge = EdgeFeatures(EdgeParams.from_fusion(params), detector)
    for k in range(3):
        features = compute_at(edge, f, k * 33_333_333)
        assert features is not None
        assert features.face == FaceResult(False, False, 0.0)  # searched, profiles too: none
    assert len(detector.searches) == 3


@pytest.mark.parametrize(
    ("kinds", "expected"),
    [
        (["frontal"], (True, None)),
        (["blazeface"], (True, None)),
        (["profile_left"], (False, True)),
        (["profile_right"], (False, True)),
        ([], (False, False)),
    ],
)
def test_the_face_result_says_which_cascade_found_the_face(
    punches: FrameSets, kinds: list[str], expected: tuple[bool, bool | None]
) -> None:
    f = one_frame(punches)
    edge = EdgeFeatures(EdgeParams.from_fusion(FusionParams()), CountingDetector(kinds))
    features = compute_at(edge, f, 0)
    assert features is not None
    assert features.face == FaceResult(*expected, age_ms=0.0)


def test_no_face_search_without_rgb_detector_skeleton_or_with_geometric_facing(
    punches: FrameSets,
) -> None:
    f = one_frame(punches)
    detector = CountingDetector(["frontal"])
    params = EdgeParams.from_fusion(FusionParams())
    for edge, changes in (
        (EdgeFeatures(params, detector), {"rgb": None}),
        (EdgeFeatures(params, None), {}),
        (EdgeFeatures(params, detector), {"skeleton_valid": False}),
        (EdgeFeatures(EdgeParams(params.normals, GEOMETRIC), detector), {}),
    ):
        features = compute_at(edge, f, 0, **changes)
        assert features is not None
        assert features.face is None
    assert detector.searches == []
    # No head joint: no region to search; nothing ran.
    joints = f.joints_m.copy()
    joints[HEAD] = np.nan
    features = compute_at(EdgeFeatures(params, detector), f, 0, joints_m=joints)
    assert features is not None
    assert features.face == FaceResult(False, None, 0.0)


def test_fusion_counts_a_profile_and_a_frontal_face_from_the_features(punches: FrameSets) -> None:
    params = FusionParams(mode=FusionMode.SELECT, normals=OWN, facing=FacingParams())
    frames = compact(punches[:1], params)[0]
    faces = [FaceResult(True, None, 0.0), FaceResult(False, True, 40.0), None, None]
    with_faces = []
    for f, face in zip(frames, faces, strict=True):
        assert f.features is not None
        with_faces.append(
            dataclasses.replace(f, features=dataclasses.replace(f.features, face=face))
        )
    # First frame set: no heading yet, so every sensor's profiles count.
    s = Fuser(params).step(with_faces)
    assert s.faces_detected == ("k0", "k1")


def test_body_box_is_the_users_pixels_with_depth() -> None:
    depth = np.zeros((480, 640), dtype=np.uint16)
    player = np.zeros((480, 640), dtype=np.uint8)
    player[100:300, 200:260] = 1
    depth[120:300, 190:250] = 2000  # the user's pixels without depth do not count
    box = body_box_px(depth, player)
    assert box is not None
    assert box.dtype == np.int32
    assert box.tolist() == [200, 120, 250, 300]
    assert body_box_px(depth, None) is None
    assert body_box_px(depth, np.zeros_like(player)) is None
    with pytest.raises(ValueError, match="player_index"):
        body_box_px(depth, player[:10])


def test_bad_inputs_are_named(punches: FrameSets) -> None:
    f = one_frame(punches)
    edge = EdgeFeatures(EdgeParams.from_fusion(FusionParams()), None)
    with pytest.raises(ValueError, match="joints_m"):
        compute_at(edge, f, 0, joints_m=f.joints_m[:4])
    with pytest.raises(ValueError, match="depth_mm"):
        compute_at(edge, f, 0, depth_mm=np.zeros((10, 10), dtype=np.uint16))
    with pytest.raises(ValueError, match="states"):
        compute_at(edge, f, 0, states=f.states[:3])


def test_features_are_float32_of_the_joint_count(punches: FrameSets) -> None:
    cal = SensorCalibration()
    f = punches[0][0]
    features = compute_at(EdgeFeatures(EdgeParams.from_fusion(FusionParams()), None), f, 0)
    assert features is not None
    assert features.normals_sensor.dtype == np.float32
    assert features.normals_sensor.shape == (KINECT_V1.num_joints, 3)
    assert features.surface_depth_m.dtype == np.float32
    assert features.surface_depth_m.shape == (KINECT_V1.num_joints,)
    assert np.isfinite(features.surface_depth_m).sum() > KINECT_V1.num_joints // 2
    finite = np.isfinite(features.normals_sensor).all(axis=1)
    np.testing.assert_allclose(np.linalg.norm(features.normals_sensor[finite], axis=1), 1.0, 1e-6)
    # Outward: towards the sensor at the origin that saw the patch.
    assert (np.sum(features.normals_sensor[finite] * -f.joints_m[finite], axis=1) > 0).all()
    assert cal.depth == f.calibration.depth
