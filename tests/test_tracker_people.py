"""BlazePose with ``max_people`` > 1: mediapipe's PoseLandmarker on the wheel's own models
(real inference), body ids kept across frames, and the bodies in the capture's frames."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest
from skimage import data as skimage_data

from kinectd.config import SkeletonSource, default_sensors
from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import Intrinsics
from kinectd.tracking.blazepose import BlazePoseTracker
from kinectd.tracking.tracker import BodyIds, SkeletonFromRgbd, torso_px
from kinectd.validation import ParamError

GAP_PX = 200


def _astronaut() -> npt.NDArray[np.uint8]:
    image: npt.NDArray[np.uint8] = skimage_data.astronaut()  # type: ignore[no-untyped-call]
    return image


def _two_people(shift_px: int = 0) -> npt.NDArray[np.uint8]:
    """skimage's astronaut and her mirror image, a grey gap between (the detector merges two
    people whose boxes touch), shifted right by ``shift_px`` (moving people)."""
    a = _astronaut()
    gap = np.full((a.shape[0], GAP_PX, 3), 128, dtype=np.uint8)
    scene = np.concatenate([a, gap, a[:, ::-1]], axis=1)
    return np.ascontiguousarray(np.roll(scene, shift_px, axis=1))


@pytest.fixture(scope="module")
def one() -> Iterator[BlazePoseTracker]:
    with BlazePoseTracker(static_image_mode=True) as tracker:
        yield tracker


@pytest.fixture(scope="module")
def many() -> Iterator[BlazePoseTracker]:
    with BlazePoseTracker(static_image_mode=True, max_people=3) as tracker:
        yield tracker


def test_the_assembled_pose_landmarker_agrees_with_the_legacy_graph(
    one: BlazePoseTracker, many: BlazePoseTracker
) -> None:
    """The .task bundle made from the wheel's models finds what the legacy graph finds."""
    a = _astronaut()
    legacy = one.landmarks(a)
    (found,) = many.all_landmarks(a)
    assert legacy is not None
    upper = slice(0, 13)  # face and shoulders: in the image
    assert np.abs(legacy.uv_px[upper] - found.uv_px[upper]).max() < 2.0
    assert found.world_m is not None


def test_two_people_in_one_image_are_two_landmark_sets(many: BlazePoseTracker) -> None:
    scene = _two_people()
    people = many.all_landmarks(scene)
    assert len(people) == 2
    centres = sorted(float(torso_px(p)[0]) for p in people)
    width = _astronaut().shape[1]
    assert centres[0] < width < width + GAP_PX < centres[1]


def test_two_people_keep_their_body_ids_over_frames() -> None:
    """Video mode, both people moving right 8 px a frame: two bodies a frame, the same two
    ids throughout, each id staying on its person (left / right)."""
    scene = _two_people()
    height, width = scene.shape[:2]
    cam = Intrinsics(600.0, 600.0, (width - 1) / 2, (height - 1) / 2, width, height)
    calibration = SensorCalibration(depth=cam, rgb=cam)
    depth = np.full((height, width), 2500, dtype=np.uint16)
    with BlazePoseTracker(max_people=2) as source:
        tracker = SkeletonFromRgbd(source, calibration, time.perf_counter)
        sides: dict[int, set[str]] = {}
        for frame in range(5):
            out = tracker.process(_two_people(8 * frame), depth)
            bodies: list[tuple[int, npt.NDArray[np.floating]]] = [(out.body_id, out.joints_m)]
            bodies += [(b.body_id, b.joints_m) for b in out.other_bodies]
            assert out.skeleton_valid
            assert len(bodies) == 2, frame
            assert out.body_id < out.other_bodies[0].body_id  # the lowest id is the primary
            for body_id, joints in bodies:
                # x in the camera frame: left of the image centre is negative.
                sides.setdefault(body_id, set()).add("left" if joints[0, 0] < 0 else "right")
    assert sorted(sides) == [0, 1]
    assert sorted(next(iter(s)) for s in sides.values()) == ["left", "right"]
    assert all(len(s) == 1 for s in sides.values())


def test_body_ids_follow_the_nearest_torso_and_newcomers_get_new_ids() -> None:
    ids = BodyIds(max_jump_px=50.0)
    assert ids.assign(np.array([[100.0, 200.0], [400.0, 200.0]])) == [0, 1]
    # Listed the other way round and moved a little: the ids follow the people.
    assert ids.assign(np.array([[410.0, 205.0], [95.0, 200.0]])) == [1, 0]
    # One left, a newcomer far away: a new id, never a reused one.
    assert ids.assign(np.array([[700.0, 200.0], [90.0, 200.0]])) == [2, 0]
    assert ids.assign(np.empty((0, 2))) == []
    assert ids.assign(np.array([[90.0, 200.0]])) == [3]  # after a frame with nobody: new


def test_max_people_is_checked_in_the_tracker_and_the_config() -> None:
    with pytest.raises(ValueError, match="max_people: expected an integer >= 1"):
        BlazePoseTracker(max_people=0)
    base = default_sensors()[0]
    assert base.max_people == 1
    assert replace(base, skeleton=SkeletonSource.BLAZEPOSE, max_people=3).max_people == 3
    with pytest.raises(ParamError, match="max_people"):
        replace(base, max_people=2)  # skeleton = "driver": nothing would use it
    with pytest.raises(ParamError, match="max_people"):
        replace(base, skeleton=SkeletonSource.BLAZEPOSE, max_people=0)
