"""The BlazePose RGB-D skeleton tracker: install state, mapping, lifting, real photographs,
the simulator's frames, and the error without the extra."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import cv2
import cv2.data
import matplotlib.cbook
import matplotlib.image
import numpy as np
import pytest
from skimage import data as skimage_data

from kinectd.config import Config
from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import (
    KINECT_V1_RGB,
    Intrinsics,
    invert_rigid,
    kinect_v1_rgb_from_depth,
    transform_points,
)
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import FrameMessage, TruthMessage, message_from_envelope
from kinectd.recording.mcap_file import read_recording
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1
from kinectd.tracking import landmarks as lm
from kinectd.tracking.blazepose import BlazePoseTracker
from kinectd.tracking.lifting import (
    HALF_THICKNESS_M,
    OCCLUSION_MARGIN_M,
    half_thickness_m,
    lift_joints,
    surface_depth_mm,
)
from kinectd.tracking.tracker import SkeletonFromRgbd

J = KINECT_V1.num_joints
L = lm.NUM_LANDMARKS


def _index(name: str) -> int:
    return lm.BLAZEPOSE_LANDMARKS.index(name)


# ---------------------------------------------------------------- install


def _installed(name: str) -> bool:
    try:
        importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return False
    return True


def test_only_the_headless_opencv_is_installed() -> None:
    assert _installed("mediapipe"), "the tracker extra is part of dev: ./dev setup installs it"
    assert _installed("opencv-contrib-python-headless")
    assert not _installed("opencv-contrib-python"), "./dev setup's headless_opencv step"
    assert not _installed("opencv-python")
    assert hasattr(cv2, "aruco")
    assert cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50) is not None


def test_mediapipe_wheel_ships_the_pose_models() -> None:
    files = {str(f) for f in importlib.metadata.files("mediapipe") or []}
    assert "mediapipe/modules/pose_landmark/pose_landmark_full.tflite" in files
    assert "mediapipe/modules/pose_detection/pose_detection.tflite" in files


def test_missing_mediapipe_is_a_clear_error() -> None:
    code = (
        "import sys; sys.modules['mediapipe'] = None\n"
        "from kinectd.tracking.blazepose import BlazePoseTracker, TrackerUnavailableError\n"
        "try:\n    BlazePoseTracker()\n"
        "except TrackerUnavailableError as e:\n    print(e); sys.exit(3)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert proc.returncode == 3, proc.stderr
    assert "pip install 'kinectd[tracker]'" in proc.stdout
    assert "opencv-contrib-python-headless" in proc.stdout


def test_only_the_full_model_is_accepted() -> None:
    with pytest.raises(ValueError, match="model_complexity"):
        BlazePoseTracker(model_complexity=2)
    with pytest.raises(ValueError, match="min_detection_confidence"):
        BlazePoseTracker(min_detection_confidence=1.5)


# ---------------------------------------------------------------- mapping


def test_mapping_table_covers_every_kinect_joint() -> None:
    w = lm.MAPPING_WEIGHTS
    assert w.shape == (J, L)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    with pytest.raises(ValueError, match="no rows"):
        lm.mapping_weights({"HipCenter": {"left_hip": 1.0}})
    bad = dict(lm.MAPPING_TABLE) | {"Head": {"left_ear": 0.5}}
    with pytest.raises(ValueError, match="Head"):
        lm.mapping_weights(bad)


def _landmark_pixels() -> np.ndarray:
    rng = np.random.default_rng(1)
    return rng.uniform(0, 600, (L, 2))


def test_joint_pixels_follow_the_table() -> None:
    uv = _landmark_pixels()
    out = lm.joint_pixels(uv)
    hips = 0.5 * (uv[_index("left_hip")] + uv[_index("right_hip")])
    shoulders = 0.5 * (uv[_index("left_shoulder")] + uv[_index("right_shoulder")])
    k = KINECT_V1.index
    np.testing.assert_allclose(out[k("HipCenter")], hips + 0.12 * (shoulders - hips))
    np.testing.assert_allclose(out[k("Spine")], hips + 0.33 * (shoulders - hips))
    np.testing.assert_allclose(out[k("ShoulderCenter")], shoulders)
    ears = 0.5 * (uv[_index("left_ear")] + uv[_index("right_ear")])
    np.testing.assert_allclose(out[k("Head")], ears)
    np.testing.assert_allclose(out[k("WristLeft")], uv[_index("left_wrist")])
    hand = uv[[_index("right_index"), _index("right_pinky"), _index("right_thumb")]].mean(0)
    np.testing.assert_allclose(out[k("HandRight")], hand)
    foot = 0.6 * uv[_index("left_foot_index")] + 0.4 * uv[_index("left_heel")]
    np.testing.assert_allclose(out[k("FootLeft")], foot)


def test_a_missing_landmark_spoils_only_its_joints() -> None:
    uv = _landmark_pixels()
    uv[_index("left_hip")] = np.nan
    out = lm.joint_pixels(uv)
    bad = {KINECT_V1.joints[j] for j in np.flatnonzero(np.isnan(out).any(axis=1))}
    assert bad == {"HipCenter", "Spine", "HipLeft"}


def test_visibility_thresholds_and_the_weakest_landmark() -> None:
    vis = np.array([0.0, 0.29, 0.3, 0.5, 0.649, 0.65, 1.0, np.nan])
    states = lm.visibility_to_state(vis)
    t, i, n = TrackingState.TRACKED, TrackingState.INFERRED, TrackingState.NOT_TRACKED
    assert states.tolist() == [n, n, i, i, i, t, t, n]
    landmark_vis = np.ones(L)
    landmark_vis[_index("right_pinky")] = 0.4
    joint_vis = lm.joint_visibility(landmark_vis)
    assert joint_vis[KINECT_V1.index("HandRight")] == 0.4
    assert joint_vis[KINECT_V1.index("WristRight")] == 1.0
    with pytest.raises(ValueError, match="thresholds"):
        lm.visibility_to_state(vis, tracked_min=0.2, inferred_min=0.5)


# ---------------------------------------------------------------- lifting

CAM = Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)


def _wall(z_mm: int) -> np.ndarray:
    return np.full((CAM.height_px, CAM.width_px), z_mm, dtype=np.uint16)


def test_window_takes_the_near_surface_past_a_small_gap() -> None:
    # A body 5 cm in front of a wall at 2 m covers u < 320; the joint's pixel sits just
    # off it, so most of the window shows the wall.
    depth = _wall(2050)
    depth[:, :320] = 2000
    z = surface_depth_mm(depth, np.array([[321.0, 200.0], [330.0, 200.0]]))
    assert z[0] == 2000.0
    assert z[1] == 2050.0  # no body in the window: the wall


def test_edge_and_flying_pixels_are_rejected() -> None:
    depth = _wall(3000)
    depth[:, :320] = 1500
    depth[:, 320] = 2200  # flying pixels between body and wall, as a Kinect leaves them
    depth[:, 321] = 2900
    z = surface_depth_mm(depth, np.array([[320.0, 200.0], [321.0, 200.0], [324.0, 200.0]]))
    # Columns 319 and 321 are edges, 320 flies: the body's interior (u <= 318) decides.
    assert z[0] == 1500.0
    assert z[1] == 1500.0
    assert z[2] == 3000.0  # only the body's edge and the flying pixels in reach: the wall


def test_one_surface_with_quantised_noise_stays_one_surface() -> None:
    rng = np.random.default_rng(0)
    z_m = 3.5
    step_m = 2.85e-3 * z_m**2
    noisy = z_m + rng.normal(0.0, 1.425e-3 * z_m**2, (CAM.height_px, CAM.width_px))
    depth = (np.round(noisy / step_m) * step_m * 1000).astype(np.uint16)
    z = surface_depth_mm(depth, np.array([[100.0, 100.0], [400.0, 300.0]]))
    np.testing.assert_allclose(z, 3500.0, atol=step_m * 1000)


def test_no_depth_off_image_and_mask() -> None:
    depth = _wall(2000)
    depth[100:120, 100:120] = 0
    uv = np.array([[110.0, 110.0], [-5.0, 10.0], [np.nan, 3.0], [300.0, 300.0]])
    z = surface_depth_mm(depth, uv)
    assert np.isnan(z[:3]).all()
    assert z[3] == 2000.0
    depth[:, 296:] = 1200  # something nearer than the body, outside the body mask
    mask = np.zeros(depth.shape, dtype=bool)
    mask[:, :296] = True
    at_edge = np.array([[295.0, 300.0]])
    assert surface_depth_mm(depth, at_edge, mask=mask)[0] == 2000.0
    assert surface_depth_mm(depth, at_edge)[0] == 1200.0


def test_thickness_goes_along_the_viewing_ray() -> None:
    depth = _wall(2000)
    uv = np.array([[50.0, 400.0], [319.5, 239.5]])
    thickness = np.array([0.1, 0.05])
    out = lift_joints(uv, depth, CAM, np.eye(4), thickness).joints_m
    surface = CAM.backproject(uv[:, 0], uv[:, 1], np.array([2.0, 2.0]))
    step = out - surface
    np.testing.assert_allclose(np.linalg.norm(step, axis=1), thickness, atol=1e-9)
    ray = surface / np.linalg.norm(surface, axis=1, keepdims=True)
    np.testing.assert_allclose(step / thickness[:, None], ray, atol=1e-9)
    np.testing.assert_allclose(out[1], [0.0, 0.0, 2.05], atol=1e-9)


def test_round_trip_through_the_rgb_camera() -> None:
    """Joints in the depth camera's frame -> surfaces seen by the RGB camera -> lifted back."""
    rgb_from_depth = kinect_v1_rgb_from_depth()
    rng = np.random.default_rng(4)
    joints = np.column_stack(
        [rng.uniform(-0.6, 0.6, J), rng.uniform(-0.5, 0.5, J), rng.uniform(1.5, 3.5, J)]
    )
    thickness = half_thickness_m()
    in_rgb = transform_points(rgb_from_depth, joints)
    ray = in_rgb / np.linalg.norm(in_rgb, axis=1, keepdims=True)
    surface = in_rgb - thickness[:, None] * ray
    uv, z_m = KINECT_V1_RGB.project(surface)
    depth = np.zeros((480, 640), dtype=np.uint16)
    for (u, v), z in zip(np.rint(uv).astype(int), z_m, strict=True):
        depth[v - 4 : v + 5, u - 4 : u + 5] = round(z * 1000)  # a patch facing the camera
    out = lift_joints(uv, depth, KINECT_V1_RGB, rgb_from_depth, thickness).joints_m
    np.testing.assert_allclose(out, joints, atol=1.5e-3)  # mm rounding of the depth


def test_hidden_joint_takes_the_model_depth() -> None:
    depth = _wall(2000)
    uv = np.array([[100.0, 100.0], [200.0, 100.0], [300.0, 100.0], [400.0, 100.0]])
    thickness = np.full(4, 0.05)
    # The model puts joint 3 0.3 m behind the others: the wall hides it.
    model_z = np.array([0.0, 0.0, 0.0, 0.3]) + 7.0
    anchors = np.array([True, True, True, False])
    measured = lift_joints(uv, depth, CAM, np.eye(4), thickness).joints_m
    lifted = lift_joints(uv, depth, CAM, np.eye(4), thickness, model_z_m=model_z, anchors=anchors)
    assert lifted.from_model.tolist() == [False, False, False, True]
    np.testing.assert_allclose(lifted.joints_m[:3], measured[:3])
    # Placed by the anchors' median offset, on the joint's own viewing ray.
    expected_z = np.median(measured[:3, 2]) + 0.3
    assert lifted.joints_m[3, 2] == pytest.approx(expected_z)
    ray = measured[3] / np.linalg.norm(measured[3])
    np.testing.assert_allclose(lifted.joints_m[3] / np.linalg.norm(lifted.joints_m[3]), ray)
    # Within the margin the measured depth stands.
    model_z[3] = 7.0 + 0.9 * OCCLUSION_MARGIN_M
    near = lift_joints(uv, depth, CAM, np.eye(4), thickness, model_z_m=model_z, anchors=anchors)
    assert not near.from_model.any()


def test_half_thickness_table() -> None:
    assert set(HALF_THICKNESS_M) == set(KINECT_V1.joints)
    t = dict(zip(KINECT_V1.joints, half_thickness_m(), strict=True))
    assert t["Spine"] == 0.10
    assert t["Head"] == 0.08
    assert t["HandLeft"] == 0.03


# ---------------------------------------------------------------- glue


class _Fixed:
    """A landmark source handing out one fixed result (stands in for the model)."""

    def __init__(self, found: lm.Landmarks | None) -> None:
        self.found = found

    def landmarks(self, rgb: np.ndarray) -> lm.Landmarks | None:
        return self.found


def _ticks() -> Iterator[float]:
    yield from (float(t) for t in range(100))


def test_skeleton_from_rgbd_registers_depth_and_times_itself() -> None:
    cal = SensorCalibration(rgb_from_depth=kinect_v1_rgb_from_depth())
    depth = np.full((cal.depth.height_px, cal.depth.width_px), 2500, dtype=np.uint16)
    rgb = np.zeros((cal.rgb.height_px, cal.rgb.width_px, 3), dtype=np.uint8)
    uv = np.tile([[300.0, 250.0]], (L, 1)) + np.arange(L)[:, None]
    vis = np.full(L, 0.9)
    vis[_index("left_ankle")] = 0.1
    found = lm.Landmarks(uv, vis, np.zeros(L))
    ticks = _ticks()
    tracker = SkeletonFromRgbd(_Fixed(found), cal, lambda: next(ticks))
    out = tracker.process(rgb, depth)
    assert out.skeleton_valid
    assert (out.landmarks_s, out.lifting_s) == (1.0, 1.0)
    ankle = KINECT_V1.index("AnkleLeft")
    assert out.states[ankle] == TrackingState.NOT_TRACKED
    assert np.isnan(out.joints_m[ankle]).all()
    others = np.delete(np.arange(J), ankle)
    assert (out.states[others] == TrackingState.TRACKED).all()
    # A wall 2.5 m from the depth camera: every joint a half-thickness behind it.
    depth_z = out.joints_m[others, 2]
    assert np.all((depth_z > 2.51) & (depth_z < 2.62)), depth_z

    nobody = SkeletonFromRgbd(_Fixed(None), cal, time.perf_counter).process(rgb, depth)
    assert not nobody.skeleton_valid
    assert np.isnan(nobody.joints_m).all()
    assert (nobody.states == TrackingState.NOT_TRACKED).all()
    with pytest.raises(ValueError, match="depth_mm"):
        tracker.process(rgb, depth[:100])


# ---------------------------------------------------------------- real photographs


@pytest.fixture(scope="module")
def photo_tracker() -> Iterator[BlazePoseTracker]:
    with BlazePoseTracker(static_image_mode=True) as tracker:
        yield tracker


def _haar_face(rgb: np.ndarray) -> tuple[int, int, int, int]:
    cascade = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    faces = cascade.detectMultiScale(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), 1.1, 5)
    assert len(faces) == 1
    x, y, w, h = (int(c) for c in faces[0])
    return x, y, w, h


def _grace_hopper() -> np.ndarray:
    path = matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)
    return np.asarray(matplotlib.image.imread(path))


@pytest.mark.parametrize("photo", ["astronaut", "grace_hopper"])
def test_blazepose_finds_the_person_in_a_portrait(
    photo_tracker: BlazePoseTracker, photo: str
) -> None:
    """Public-domain portraits: skimage's astronaut (NASA) and matplotlib's Grace Hopper
    (US Navy); the face box comes from OpenCV's Haar cascade, not from mediapipe."""
    rgb = skimage_data.astronaut() if photo == "astronaut" else _grace_hopper()  # type: ignore[no-untyped-call]
    x, y, w, h = _haar_face(rgb)
    found = photo_tracker.landmarks(rgb)
    assert found is not None
    face = [_index(n) for n in ("nose", "left_eye", "right_eye", "mouth_left", "mouth_right")]
    for i in face:
        u, v = found.uv_px[i]
        assert x <= u <= x + w, lm.BLAZEPOSE_LANDMARKS[i]
        assert y <= v <= y + h, lm.BLAZEPOSE_LANDMARKS[i]
        assert found.visibility[i] > 0.9
    shoulders = found.uv_px[[_index("left_shoulder"), _index("right_shoulder")]]
    assert np.all(shoulders[:, 1] > y + h)  # below the face
    # Facing the camera: the person's left shoulder is on the image's right.
    assert shoulders[0, 0] > x + w > x > shoulders[1, 0]
    upper = found.uv_px[: _index("right_shoulder") + 1]
    assert lm.inside_image(upper, rgb.shape[1], rgb.shape[0]).all()


def test_blazepose_lands_on_the_cameraman(photo_tracker: BlazePoseTracker) -> None:
    """skimage's CC0 cameraman, in profile behind his camera, wears a black coat in a bright
    scene: the landmarks BlazePose sees best land on it."""
    gray = skimage_data.camera()  # type: ignore[no-untyped-call]
    found = photo_tracker.landmarks(np.repeat(gray[..., None], 3, axis=2))
    assert found is not None
    assert np.median(gray) > 100
    for name in ("right_shoulder", "right_elbow", "left_hip", "right_hip"):
        i = _index(name)
        assert found.visibility[i] > 0.9, name
        u, v = np.rint(found.uv_px[i]).astype(int)
        assert gray[v - 2 : v + 3, u - 2 : u + 3].mean() < 60, name


# ---------------------------------------------------------------- the simulator's frames


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tracker") / "take.mcap"
    run_simulate(SimulateRequest("builtin:walk_circle", out, 1.0, sensors=2, seed=5), Config())
    return out


@pytest.mark.slow
def test_blazepose_tracks_the_simulated_actor(simulated: Path) -> None:
    frames: dict[tuple[str, int], FrameMessage] = {}
    truth: dict[tuple[str, int], np.ndarray] = {}
    for rec in read_recording(simulated, ["frame.", "truth."]):
        msg = message_from_envelope(decode(rec.parts))
        if isinstance(msg, FrameMessage):
            frames[msg.sensor, msg.seq] = msg
        elif isinstance(msg, TruthMessage):
            truth[msg.sensor, msg.seq] = msg.joints_world_m
    trackers: dict[str, SkeletonFromRgbd] = {}
    errors, states, found = [], [], 0
    for key in sorted(frames.keys() & truth.keys()):
        f = frames[key]
        assert f.rgb is not None
        assert f.depth_mm is not None
        if key[0] not in trackers:
            trackers[key[0]] = SkeletonFromRgbd(
                BlazePoseTracker(), f.calibration, time.perf_counter
            )
        out = trackers[key[0]].process(f.rgb, f.depth_mm)
        found += out.skeleton_valid
        in_sensor = transform_points(invert_rigid(f.calibration.world_from_sensor), truth[key])
        errors.append(np.linalg.norm(out.joints_m - in_sensor, axis=1))
        states.append(out.states)
    for tracker in trackers.values():
        tracker.source.close()  # type: ignore[attr-defined]
    e, s = np.array(errors), np.array(states)
    assert found >= 0.95 * len(errors)
    tracked = e[s == TrackingState.TRACKED]
    assert tracked.size > 0.4 * e.size
    assert np.median(tracked) < 0.05
    head = e[:, KINECT_V1.index("Head")]
    assert np.nanmedian(head) < 0.05
    trunk = e[:, [KINECT_V1.index(n) for n in ("HipCenter", "Spine", "ShoulderCenter")]]
    assert np.nanmedian(trunk) < 0.08


def test_landmarks_validate_shapes() -> None:
    with pytest.raises(ValueError, match="visibility"):
        lm.Landmarks(np.zeros((L, 2)), np.zeros(3), np.zeros(L))
    found = lm.Landmarks(np.zeros((L, 2)), np.zeros(L), np.zeros(L))
    with pytest.raises(ValueError, match="world_m"):
        replace(found, world_m=np.zeros((L, 2)))
