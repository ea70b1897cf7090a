"""Several actors in the simulator: z-buffered render, per-sensor tracker limits, occlusion by
another actor, body ids, protocol 1.4 frames and truth, the ``simulate`` CLI contract."""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kinectd.cli import main
from kinectd.config import Config
from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import KINECT_V1_DEPTH, KINECT_V1_RGB, look_at, transform_points
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import FrameMessage, TruthMessage, message_from_envelope
from kinectd.recording.mcap_file import read_metadata, read_recording
from kinectd.sim.actors import (
    BodyIds,
    actor_capsules,
    keep_nearest,
    label_owner,
    render_scene,
)
from kinectd.sim.body import body_capsules
from kinectd.sim.clocks import random_clock
from kinectd.sim.kinect import KinectNoise
from kinectd.sim.profiles import RigProfile, profile_params
from kinectd.sim.render import face_photo, render_depth_labels, render_rgb, render_rgb_actors
from kinectd.sim.session import Capture, SessionOptions, simulate_session
from kinectd.sim.truth import load_truth, turned
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import mirror_permutation

# No fast-motion failures: body ids then change only through the scene (occlusion, limits).
_STEADY = replace(KinectNoise(), burst_rate_per_s=0.0)


def _sensor(x: float, z: float) -> SensorCalibration:
    return SensorCalibration(
        depth=KINECT_V1_DEPTH,
        rgb=KINECT_V1_RGB,
        world_from_sensor=look_at(np.array([x, 1.0, z]), np.array([0.0, 0.9, 0.0])),
        rgb_from_depth=np.eye(4),
    )


def _session(
    actors: list[tuple[str, float, float, float]],
    rig: list[SensorCalibration],
    seconds: float,
    noise: KinectNoise = _STEADY,
    seed: int = 0,
) -> list[Capture]:
    """Captures of actors (motion, x, z, heading_deg) seen by rig, no RGB, no frame drops."""
    tracks = [turned(load_truth(m, seconds, offset_m=(x, z)), h, (x, z)) for m, x, z, h in actors]
    rng = np.random.default_rng(seed)
    clocks = [random_clock(rng, drop_prob=0.0) for _ in rig]
    names = [f"k{i}" for i in range(len(rig))]
    truth = np.stack([t.joints_world_m for t in tracks])
    options = SessionOptions(with_rgb=False, noise=noise)
    return list(simulate_session(tracks[0].times_s, truth, rig, names, clocks, rng, options))


def _world(frame: FrameMessage, joints_m: np.ndarray) -> np.ndarray:
    return transform_points(frame.calibration.world_from_sensor, joints_m.astype(np.float64))


def test_two_actors_are_two_bodies_with_stable_ids_near_their_truth() -> None:
    rig = [_sensor(-1.2, 3.0), _sensor(0.0, 3.2), _sensor(1.2, 3.0)]
    captures = _session(
        [("builtin:punches", -1.0, 0.0, 0.0), ("builtin:turn_in_place", 1.0, 0.0, 0.0)],
        rig,
        1.5,
    )
    ids: dict[str, set[int]] = {}
    for c in captures:
        bodies = c.frame.bodies()
        assert len(bodies) == 2, (c.frame.sensor, c.frame.seq)
        assert c.frame.body_id == bodies[0].body_id
        actors = c.truth.actors_world_m()
        assert actors.shape == (2, 20, 3)
        assert c.truth.body_actor is not None
        # The primary is the lowest actor index; every body maps to a distinct actor.
        assert c.truth.body_actor[c.frame.body_id] == 0
        assert sorted(c.truth.body_actor.values()) == [0, 1]
        for body in bodies:
            own = c.truth.body_actor[body.body_id]
            tracked = body.states == TrackingState.TRACKED
            world = _world(c.frame, body.joints_m)
            # A back view comes back left/right mirrored (the Kinect v1 SDK's habit).
            error = min(
                np.median(np.linalg.norm(world - truth, axis=1)[tracked])
                for truth in (actors[own], actors[own][mirror_permutation()])
            )
            other = np.median(np.linalg.norm(world - actors[1 - own], axis=1)[tracked])
            assert error < 0.1
            assert other > 1.0
        ids.setdefault(c.frame.sensor, set()).update(b.body_id for b in bodies)
        assert c.frame.player_index is not None
        assert set(np.unique(c.frame.player_index)) <= {0, 1, 2}
    # Nobody lost: each sensor numbered exactly its two actors, once.
    assert all(len(v) == 2 for v in ids.values()), ids


def test_the_kinect_v1_limit_keeps_the_two_nearest_and_azure_keeps_all() -> None:
    rig = [_sensor(0.0, 3.2)]
    actors = [
        ("builtin:punches", 0.9, -0.2, 0.0),  # farthest (~3.5 m)
        ("builtin:turn_in_place", -0.9, 0.6, 0.0),  # ~2.7 m
        ("builtin:punches", 0.0, 1.0, 0.0),  # nearest (~2.2 m)
    ]
    captures = _session(actors, rig, 1.0)
    assert profile_params(RigProfile.KINECT_V1).tracker_limit == 2
    for c in captures:
        assert len(c.frame.bodies()) == 2
        assert c.truth.body_actor is not None
        assert sorted(c.truth.body_actor.values()) == [1, 2]
        assert c.truth.body_actor[c.frame.body_id] == 1  # the lowest tracked actor
        assert c.truth.other_actors_world_m is not None
        assert c.truth.other_actors_world_m.shape == (2, 20, 3)
    azure = replace(profile_params(RigProfile.AZURE).noise, burst_rate_per_s=0.0)
    assert azure.max_bodies == 6
    wide = _session(actors, rig, 0.3, noise=azure)
    assert all(len(c.frame.bodies()) == 3 for c in wide)


def test_an_actor_between_the_sensor_and_another_hides_it_and_it_comes_back_with_a_new_id() -> None:
    rig = [_sensor(0.0, 2.8)]
    # Actor 0 walks a circle behind actor 1 (who punches 1.9 m in front of the sensor):
    # beside it at first, right behind it around 1.3 s, out the other side by 2.5 s.
    captures = _session(
        [("builtin:walk_circle", 0.0, -0.1, 90.0), ("builtin:punches", 0.0, 0.9, 0.0)],
        rig,
        2.5,
    )
    ids = []  # actor 0's body id per frame, None while not tracked
    inferred = []
    for c in captures:
        assert c.truth.body_actor is not None
        mine = [b for b, a in c.truth.body_actor.items() if a == 0]
        ids.append(mine[0] if mine else None)
        if mine:
            body = next(b for b in c.frame.bodies() if b.body_id == mine[0])
            inferred.append(np.mean(body.states == TrackingState.INFERRED))
        # Actor 1 stands in the open the whole time.
        assert 1 in c.truth.body_actor.values()
    assert ids[0] is not None
    lost = [i for i, v in enumerate(ids) if v is None]
    assert lost, "actor 0 was never lost behind actor 1"
    back = [v for v in ids[lost[-1] :] if v is not None]
    assert back, "actor 0 never came back"
    assert back[0] != ids[0]
    # Partly behind actor 1 before it is lost: occluded joints are INFERRED.
    assert max(inferred) > 0.2


def test_the_depth_image_shows_the_nearer_actor_where_they_overlap() -> None:
    pose = load_truth("builtin:punches", 0.1).joints_world_m[0]
    far = pose + np.array([0.0, 0.0, -0.5])
    near = pose + np.array([0.2, 0.0, 1.0])
    cal = _sensor(0.0, 3.2)
    depth, labels = render_scene(actor_capsules([far, near]), cal)
    depth_far, labels_far = render_depth_labels(body_capsules(far), cal)
    depth_near, labels_near = render_depth_labels(body_capsules(near), cal)
    overlap = (labels_far >= 0) & (labels_near >= 0)
    assert overlap.sum() > 500
    assert np.array_equal(depth[overlap], np.minimum(depth_far, depth_near)[overlap])
    assert np.all(depth_near[overlap] < depth_far[overlap])
    assert np.all(label_owner(labels)[overlap] == 1)
    # One actor is render_depth_labels exactly.
    alone, alone_labels = render_scene(actor_capsules([far]), cal)
    assert np.array_equal(alone, depth_far)
    assert np.array_equal(alone_labels, labels_far)


def test_keep_nearest_and_body_ids() -> None:
    kept = keep_nearest([True, True, False, True], [3.0, 1.0, 0.5, 2.0], 2)
    assert kept.tolist() == [False, True, False, True]
    ids = BodyIds()
    assert ids.update([True, True]) == {0: 1, 1: 2}
    assert ids.update([True, False]) == {0: 1}
    assert ids.update([True, True]) == {0: 1, 1: 3}  # reacquired: a new id
    with pytest.raises(ValueError, match="max_bodies"):
        KinectNoise(max_bodies=0)


def test_the_cli_contract(tmp_path: Path) -> None:
    out = tmp_path / "two.mcap"
    argv = [
        "simulate",
        "--motion",
        "builtin:walk_circle",
        "--motion",
        "builtin:punches",
        "--actor-offset-m",
        "0,0",
        "--actor-offset-m",
        "2,0",
        "--seconds",
        "1",
        "--sensors",
        "2",
        "--no-rgb",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    meta = read_metadata(out)
    assert meta["motions"] == "builtin:walk_circle,builtin:punches"
    assert meta["actors"] == "2"
    assert meta["actor_offsets_m"] == "0.000000,0.000000;2.000000,0.000000"
    frames = truths = bodies = 0
    for m in read_recording(out):
        msg = message_from_envelope(decode(m.parts))
        if isinstance(msg, TruthMessage):
            truths += 1
            assert msg.actors_world_m().shape == (2, 20, 3)
            # Actor 1 stands 2 m along x from actor 0's circle centre.
            assert abs(float(np.mean(msg.actors_world_m()[1, :, 0])) - 2.0) < 0.3
        elif isinstance(msg, FrameMessage):
            frames += 1
            assert len(msg.bodies()) <= 2
            bodies += len(msg.bodies())
            # (On the default 2.5 m ring actor 1 at x = 2 m is mostly out of view.)
    assert frames == truths > 40
    assert bodies > frames // 2


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        (["--actor-offset-m", "1"], "--actor-offset-m"),
        (["--actor-offset-m", "a,1"], "--actor-offset-m"),
        (["--actor-offset-m", "0,0", "--actor-offset-m", "1,0"], "actor_offset_m"),
        (["--actor-heading-deg", "0", "--actor-heading-deg", "5"], "actor_heading_deg"),
    ],
)
def test_bad_actor_options_name_the_option(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, extra: list[str], named: str
) -> None:
    argv = ["simulate", "--motion", "builtin:punches", "--seconds", "0.2", "--no-rgb"]
    with caplog.at_level(logging.ERROR):
        assert main([*argv, *extra, "--out", str(tmp_path / "x.mcap")]) == 1
    assert named in caplog.text
    assert not (tmp_path / "x.mcap").exists()


# sha256 of every message of a one-actor take made at 99e5472, before several actors: the
# one-actor path must stay bit for bit (test_rig_profiles.py checks older takes' digests).
def test_a_one_actor_take_is_unchanged(tmp_path: Path) -> None:
    # The digests of tests/test_rig_profiles.py: the takes of before several actors.
    from test_rig_profiles import BEFORE_PROFILES, _digest

    out = tmp_path / "one.mcap"
    run_simulate(
        SimulateRequest("builtin:punches", out, seconds=0.3, sensors=2, seed=3, with_rgb=False),
        Config(),
    )
    assert _digest(out) == BEFORE_PROFILES[("builtin:punches", 2, 3)]
    assert read_metadata(out)["actors"] == "1"


def test_rgb_of_several_actors_is_z_buffered_and_one_actor_is_render_rgb() -> None:
    pose = load_truth("builtin:punches", 0.1).joints_world_m[0]
    near = pose + np.array([0.2, 0.0, 1.0])
    cal = _sensor(0.0, 3.2)
    face = face_photo()
    one = render_rgb_actors([body_capsules(pose)], cal, [pose], face)
    assert np.array_equal(one, render_rgb(body_capsules(pose), cal, pose, face))
    both = render_rgb_actors(actor_capsules([pose, near]), cal, [pose, near], face)
    alone_near = render_rgb(body_capsules(near), cal, near, face)
    behind = pose + np.array([0.0, 0.0, 100.0])  # behind the sensor: an empty scene
    empty = render_rgb(body_capsules(behind), cal, behind, face)
    mask = np.any(alone_near != empty, axis=-1)  # where the near actor shows alone
    assert mask.sum() > 1000
    # The near actor covers the far one: there the image is the near actor's alone.
    assert np.array_equal(both[mask], alone_near[mask])
    alone_far = render_rgb(body_capsules(pose), cal, pose, face)
    assert np.any(alone_far[mask] != both[mask])
