"""Sanity checks on the wire: frames with an impossible pose, absurd joints or another
topology, published on a real ZeroMQ socket to a FusionService, are dropped and counted by
reason, and no skeleton.unified is made of them."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import msgpack
import numpy as np
import pytest

from fusion_rig import make_rig, simulated_sets
from kinectd.protocol.codec import ProtocolError
from kinectd.protocol.messages import FrameMessage, decode_frame, encode_frame
from kinectd.protocol.sanity import MAX_JOINT_M, joints_problem, pose_problem
from kinectd.transport import Transport


@pytest.fixture(scope="module")
def frame_sets(tmp_path_factory: pytest.TempPathFactory) -> list[list[FrameMessage]]:
    return simulated_sets(tmp_path_factory.mktemp("sanity"))


def _posed(frame: FrameMessage, world_from_sensor: np.ndarray) -> FrameMessage:
    cal = dataclasses.replace(frame.calibration, world_from_sensor=world_from_sensor)
    return dataclasses.replace(frame, calibration=cal)


def _scaled(m: np.ndarray, factor: float) -> np.ndarray:
    out = m.copy()
    out[:3, :3] *= factor
    return out


def _mirrored(m: np.ndarray) -> np.ndarray:
    out: np.ndarray = m @ np.diag([-1.0, 1.0, 1.0, 1.0])
    return out


def _sheared(m: np.ndarray) -> np.ndarray:
    shear = np.eye(4)
    shear[0, 1] = 0.2
    out: np.ndarray = m @ shear
    return out


def _entry(m: np.ndarray, row: int, col: int, value: float) -> np.ndarray:
    out = m.copy()
    out[row, col] = value
    return out


def _joints(frame: FrameMessage, value: float) -> FrameMessage:
    joints = frame.joints_m.copy()
    joints[3] = [value, 0.0, 1.0]
    return dataclasses.replace(frame, joints_m=joints)


def _topology(frame: FrameMessage, name: str, joints: int) -> list[bytes]:
    """``frame`` re-encoded with another topology claim and joint count."""
    j = np.zeros((joints, 3), np.float32)
    j[:, 2] = 2.0
    return encode_frame(
        dataclasses.replace(frame, joints_m=j, states=np.full(joints, 2, np.uint8), topology=name)
    )


Spoil = Callable[[FrameMessage], list[bytes]]
# (case, how to spoil k0's frame, the reason it is counted under)
CASES: list[tuple[str, Spoil, str]] = [
    ("scale 2", lambda f: encode_frame(_posed(f, _scaled(f.calibration.world_from_sensor, 2))),
     "world_from_sensor not a rotation (scaled or sheared)"),
    ("rotation entry 1e10",
     lambda f: encode_frame(_posed(f, _entry(f.calibration.world_from_sensor, 0, 1, 1e10))),
     "world_from_sensor not a rotation (scaled or sheared)"),
    ("translation 1e10",
     lambda f: encode_frame(_posed(f, _entry(f.calibration.world_from_sensor, 0, 3, 1e10))),
     "world_from_sensor farther than 1000 m from the origin"),
    ("sheared", lambda f: encode_frame(_posed(f, _sheared(f.calibration.world_from_sensor))),
     "world_from_sensor not a rotation (scaled or sheared)"),
    ("det -1", lambda f: encode_frame(_posed(f, _mirrored(f.calibration.world_from_sensor))),
     "world_from_sensor mirrored (det -1)"),
    ("last row",
     lambda f: encode_frame(_posed(f, _entry(f.calibration.world_from_sensor, 3, 0, 1))),
     "world_from_sensor last row not [0, 0, 0, 1]"),
    ("NaN pose",
     lambda f: encode_frame(_posed(f, _entry(f.calibration.world_from_sensor, 1, 1, np.nan))),
     "header 'world_from_sensor' must be a finite 4x4 list of rows"),
    ("joint 1e30 m", lambda f: encode_frame(_joints(f, 1e30)),
     "joint farther than 100 m from its sensor"),
    ("joint inf", lambda f: encode_frame(_joints(f, np.inf)),
     "joint farther than 100 m from its sensor"),
    ("joint 1 km", lambda f: encode_frame(_joints(f, 1000.0)),
     "joint farther than 100 m from its sensor"),
    ("kinect_v2 with 20 joints", lambda f: _topology(f, "kinect_v2", 20),
     "20 joints, but topology 'kinect_v2' has 25"),
    ("kinect_v2 with 25 joints", lambda f: _topology(f, "kinect_v2", 25),
     "topology kinect_v2 (25 joints), expected kinect_v1"),
    ("kinect_v1 with 19 joints", lambda f: _topology(f, "kinect_v1", 19),
     "19 joints, but topology 'kinect_v1' has 20"),
    ("unknown topology", lambda f: _topology(f, "coco17", 17),
     # (a reason is counted by its first 80 characters)
     "header 'topology' = 'coco17', expected one of azure_kinect, kinect_v1, kinect_v2"),
]  # fmt: skip


def test_spoiled_frames_are_dropped_counted_by_reason_and_never_fused(
    frame_sets: list[list[FrameMessage]], transport: Transport, tmp_path: Path
) -> None:
    rig = make_rig(transport, tmp_path)
    expected: dict[str, int] = {}
    for k, (_, spoil, reason) in enumerate(CASES):
        frames = [rig.stamp(f, k, i) for i, f in enumerate(frame_sets[k % len(frame_sets)])]
        rig.send_set([spoil(frames[0]), *(encode_frame(f) for f in frames[1:])], k)
        expected[reason] = expected.get(reason, 0) + 1
    k = len(CASES)
    good = [rig.stamp(f, k, i) for i, f in enumerate(frame_sets[k % len(frame_sets)])]
    rig.send_set([encode_frame(f) for f in good], k)
    assert dict(rig.service.bad_messages) == expected
    received = rig.received()
    assert len(received) == len(CASES) + 1
    for message in received[:-1]:  # the spoiled k0 frame is in none of them ...
        assert [f.sensor for f in message.fused] == ["k1", "k2", "k3"]
        positions = message.skeleton.positions_m
        assert np.all(np.abs(positions[np.isfinite(positions)]) < 5.0)  # a person in the room
    assert [f.sensor for f in received[-1].fused] == ["k0", "k1", "k2", "k3"]  # ... k0 is fine
    status = rig.service.status()
    assert status["bad_messages"] == expected
    assert status["sensors"]["k0"]["frames"] == 1  # only the good one reached the matcher


def test_a_good_frame_round_trips_with_every_check() -> None:
    rng = np.random.default_rng(1)
    joints = rng.normal(size=(20, 3)).astype(np.float32)
    joints[5] = np.nan  # an unseen joint is fine
    assert joints_problem(joints) is None
    assert joints_problem(np.full((20, 3), MAX_JOINT_M, np.float32)) is None
    assert joints_problem(np.full((20, 3), -MAX_JOINT_M * 1.01, np.float32)) is not None
    m = np.eye(4)
    m[:3, 3] = [3.0, 1.0, -2.0]
    assert pose_problem(m) is None
    assert pose_problem(m[:3]) == "world_from_sensor not a finite 4x4 matrix"


def test_decoding_rejects_a_topology_claim_the_joints_do_not_match(
    frame_sets: list[list[FrameMessage]],
) -> None:
    parts = encode_frame(frame_sets[0][0])
    header = msgpack.unpackb(parts[1])
    with pytest.raises(ProtocolError, match="20 joints, but topology 'nite' has 15"):
        decode_frame([parts[0], msgpack.packb({**header, "topology": "nite"}), *parts[2:]])
    assert decode_frame(parts).topology == "kinect_v1"
