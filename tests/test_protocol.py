"""Wire protocol v1: envelope codec and message types (kinectd.protocol)."""

from __future__ import annotations

import dataclasses
import re

import msgpack
import numpy as np
import pytest

from kinectd.fusion.types import (
    FaceResult,
    FrameFeatures,
    SensorCalibration,
    SkeletonFlag,
    Terms,
    UnifiedSkeleton,
)
from kinectd.geometry.camera import Intrinsics, kinect_v1_rgb_from_depth, look_at
from kinectd.protocol.codec import (
    PROTOCOL_MAJOR,
    ProtocolError,
    decode,
    encode,
    join_payload,
    split_payload,
)
from kinectd.protocol.messages import (
    CalibrationMessage,
    FrameMessage,
    FrameSetEvaluation,
    FusedFrame,
    SkeletonMessage,
    TruthMessage,
    decode_frame,
    encode_message,
    message_from_envelope,
)
from kinectd.skeleton.states import TrackingState


def _frame(with_images: bool = True) -> FrameMessage:
    rng = np.random.default_rng(3)
    cal = SensorCalibration(world_from_sensor=look_at(np.array([0.0, 1.0, 2.5]), np.zeros(3)))
    return FrameMessage(
        sensor="k1",
        seq=41,
        frame_index=43,
        device_ts_us=4_294_967_000,
        host_ts_ns=1_234_567_890_123,
        wall_ts_ns=1_767_225_600_000_000_000,
        joints_m=rng.normal(size=(20, 3)).astype(np.float32),
        states=np.full(20, TrackingState.TRACKED, dtype=np.uint8),
        calibration=cal,
        skeleton_valid=True,
        depth_mm=rng.integers(0, 4000, (480, 640)).astype(np.uint16) if with_images else None,
        rgb=rng.integers(0, 255, (480, 640, 3)).astype(np.uint8) if with_images else None,
        player_index=(rng.random((480, 640)) < 0.1).astype(np.uint8) if with_images else None,
    )


def _skeleton() -> UnifiedSkeleton:
    rng = np.random.default_rng(4)
    return UnifiedSkeleton(
        timestamp_us=99,
        positions_m=rng.normal(size=(20, 3)),
        orientations_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (20, 1)),
        states=np.full(20, 2, dtype=np.uint8),
        source=np.arange(20, dtype=np.int16) % 3,
        weights=np.eye(3)[np.arange(20) % 3],
        joint_flags=np.zeros(20, dtype=np.uint8),
        flags=SkeletonFlag.HEADING_AMBIGUOUS,
        sensors=("k0", "k1", "k2"),
        facing=("k0", "k1"),
        heading_world=np.array([0.0, 0.0, 1.0]),
        terms=Terms(1.0, 2.0, 3.0, 4.5),
        normal_sources={"depth": 12, "skeleton": 8},
        faces_detected=("k0",),
    )


def test_frame_round_trip_is_exact() -> None:
    msg = _frame()
    back = decode_frame(encode_message(msg))
    assert back.sensor == "k1"
    assert back.seq == 41
    assert back.device_ts_us == msg.device_ts_us
    np.testing.assert_array_equal(back.joints_m, msg.joints_m)
    np.testing.assert_array_equal(back.depth_mm, msg.depth_mm)
    np.testing.assert_array_equal(back.rgb, msg.rgb)
    np.testing.assert_array_equal(back.player_index, msg.player_index)
    np.testing.assert_array_equal(
        back.calibration.world_from_sensor, msg.calibration.world_from_sensor
    )
    assert back.calibration.depth == msg.calibration.depth


def test_calibration_round_trip_keeps_every_field() -> None:
    cal = SensorCalibration(
        depth=Intrinsics(580.0, 581.5, 320.5, 240.25, 640, 480),
        rgb=Intrinsics(520.0, 521.0, 319.0, 250.0, 1280, 1024),
        world_from_sensor=look_at(np.array([2.5, 1.1, 0.3]), np.array([0.0, 0.9, 0.0])),
        rgb_from_depth=kinect_v1_rgb_from_depth(),
    )
    msg = CalibrationMessage("kin", 123_456_789, cal, "software", "freenect", "A00362A1")
    parts = encode_message(msg)
    assert parts[0] == b"calibration.kin"
    assert len(parts) == 2  # header only
    back = message_from_envelope(decode(parts))
    assert isinstance(back, CalibrationMessage)
    assert (back.sensor, back.host_ts_ns, back.registration, back.driver, back.serial) == (
        "kin",
        123_456_789,
        "software",
        "freenect",
        "A00362A1",
    )
    assert back.calibration.depth == cal.depth
    assert back.calibration.rgb == cal.rgb
    np.testing.assert_array_equal(back.calibration.world_from_sensor, cal.world_from_sensor)
    np.testing.assert_array_equal(back.calibration.rgb_from_depth, cal.rgb_from_depth)


def test_calibration_of_another_sensor_than_its_topic_is_rejected() -> None:
    msg = CalibrationMessage("k0", 0, SensorCalibration(), "none", "sim")
    parts = encode_message(msg)
    with pytest.raises(ProtocolError, match=r"calibration\.k9: header sensor 'k0' != topic"):
        message_from_envelope(decode([b"calibration.k9", *parts[1:]]))


def test_frame_without_images_has_only_two_buffers() -> None:
    parts = encode_message(_frame().without_images())
    assert len(parts) == 4  # topic, header, joints, states
    assert decode_frame(parts).depth_mm is None


def test_skeleton_round_trip() -> None:
    s = _skeleton()
    msg = SkeletonMessage("unified", 7, 10, 5, (FusedFrame("k0", 1, 2), FusedFrame("k1", 3, 4)), s)
    back = message_from_envelope(decode(encode_message(msg)))
    assert isinstance(back, SkeletonMessage)
    assert back.fused == msg.fused
    assert back.method == "unified"
    np.testing.assert_allclose(back.skeleton.positions_m, s.positions_m, atol=1e-6)
    assert back.skeleton.flags == SkeletonFlag.HEADING_AMBIGUOUS
    assert back.skeleton.facing == ("k0", "k1")
    assert back.skeleton.terms == s.terms
    np.testing.assert_array_equal(back.skeleton.source, s.source)


def test_truth_and_evaluation_round_trip() -> None:
    t = TruthMessage("k2", 5, 123, np.arange(60, dtype=np.float64).reshape(20, 3))
    back = message_from_envelope(decode(encode_message(t)))
    assert isinstance(back, TruthMessage)
    np.testing.assert_array_equal(back.joints_world_m, t.joints_world_m)
    e = FrameSetEvaluation(3, {"unified": 0.01, "sensor:k0": 0.2}, (0.1,) * 19)
    assert message_from_envelope(decode(encode_message(e))) == e


def test_payload_split_restores_the_wire_parts() -> None:
    parts = encode_message(_frame())
    assert split_payload("frame.k1", join_payload(parts)) == parts


def test_payload_cut_short_is_rejected() -> None:
    payload = join_payload(encode_message(_frame()))
    with pytest.raises(ProtocolError, match="ends inside buffer"):
        split_payload("frame.k1", payload[:-10])
    with pytest.raises(ProtocolError, match="bytes after the last buffer"):
        split_payload("frame.k1", payload + b"x")


def test_unknown_major_version_rejected() -> None:
    parts = encode("frame.k0", {"seq": 1})
    header = msgpack.unpackb(parts[1])
    header["v"] = [PROTOCOL_MAJOR + 1, 0]
    with pytest.raises(ProtocolError, match="major version"):
        decode([parts[0], msgpack.packb(header)])


def test_newer_minor_version_with_extra_keys_is_read() -> None:
    parts = encode_message(_frame(with_images=False))
    header = msgpack.unpackb(parts[1])
    header["v"] = [PROTOCOL_MAJOR, 99]
    header["some_future_key"] = {"x": 1}
    back = decode_frame([parts[0], msgpack.packb(header), *parts[2:]])
    assert back.seq == 41


def test_short_buffer_and_bad_shape_rejected() -> None:
    parts = encode_message(_frame(with_images=False))
    with pytest.raises(ProtocolError, match="buffer 'joints_m' has 236 bytes"):
        decode([*parts[:2], parts[2][:-4], parts[3]])
    with pytest.raises(ProtocolError, match="describes 2 buffers, message has 1"):
        decode(parts[:3])
    header = {k: v for k, v in msgpack.unpackb(parts[1]).items() if k not in ("v", "buffers")}
    bad = encode("frame.k1", header, {"joints_m": np.zeros((20, 2), np.float32)})
    with pytest.raises(ProtocolError, match=r"'joints_m' has shape \(20, 2\), expected \(\*, 3\)"):
        decode_frame(bad)


def test_header_field_of_wrong_type_is_named() -> None:
    parts = encode_message(_frame(with_images=False))
    header = msgpack.unpackb(parts[1])
    header["seq"] = "forty-one"
    with pytest.raises(ProtocolError, match="'seq'"):
        decode_frame([parts[0], msgpack.packb(header), *parts[2:]])


def test_not_msgpack_header_rejected() -> None:
    with pytest.raises(ProtocolError, match="not a msgpack map"):
        decode([b"frame.k0", b"\xc1"])


def test_big_endian_arrays_travel_little_endian() -> None:
    a = np.arange(6, dtype=">f4").reshape(2, 3)
    env = decode(encode("x.y", {}, {"a": a}))
    assert env.arrays["a"].dtype.str == "<f4"
    np.testing.assert_array_equal(env.arrays["a"], a)


def test_reserved_header_keys_and_bad_topics_rejected() -> None:
    with pytest.raises(ProtocolError, match="reserved"):
        encode("a.b", {"v": 1})
    with pytest.raises(ProtocolError, match="topic"):
        encode("has space", {})
    with pytest.raises(ProtocolError, match="cannot travel"):
        encode("a.b", {}, {"x": np.zeros(2, dtype=np.complex64)})


def _features(with_box: bool = True, face: FaceResult | None = None) -> FrameFeatures:
    rng = np.random.default_rng(5)
    normals = rng.normal(size=(20, 3)).astype(np.float32)
    normals[3] = np.nan  # no normal at this joint
    return FrameFeatures(
        normals_sensor=normals,
        surface_depth_m=rng.uniform(0.5, 4.0, 20).astype(np.float32),
        body_box_px=np.array([10, 20, 300, 470], dtype=np.int32) if with_box else None,
        face=face,
    )


@pytest.mark.parametrize("face", [None, FaceResult(True, None, 0.0), FaceResult(False, True, 66.5)])
def test_compact_frame_carries_its_features_exactly(face: FaceResult | None) -> None:
    msg = dataclasses.replace(_frame(with_images=False), features=_features(face=face))
    parts = encode_message(msg)
    back = decode_frame(parts)
    assert back.features is not None
    assert msg.features is not None
    np.testing.assert_array_equal(back.features.normals_sensor, msg.features.normals_sensor)
    np.testing.assert_array_equal(back.features.surface_depth_m, msg.features.surface_depth_m)
    np.testing.assert_array_equal(back.features.body_box_px, msg.features.body_box_px)
    assert back.features.face == face
    assert back.to_sensor_frame().features is back.features
    assert sum(len(p) for p in parts) < 20_000  # the compact frame's target


def test_frame_of_an_older_capture_has_no_features() -> None:
    msg = _frame(with_images=False)
    assert decode_frame(encode_message(msg)).features is None
    no_box = dataclasses.replace(msg, features=_features(with_box=False))
    back = decode_frame(encode_message(no_box)).features
    assert back is not None
    assert back.body_box_px is None


@pytest.mark.parametrize(
    ("features", "expected"),
    [
        (
            FrameFeatures(np.zeros((19, 3), np.float32), np.zeros(20, np.float32)),
            "'feat_normals_sensor' has shape (19, 3), expected (20, 3)",
        ),
        (
            FrameFeatures(np.zeros((20, 3), np.float32), np.zeros(21, np.float32)),
            "'feat_surface_depth_m' has shape (21,), expected (20,)",
        ),
        (
            FrameFeatures(
                np.zeros((20, 3), np.float32), np.zeros(20, np.float32), np.zeros(3, np.int32)
            ),
            "'feat_body_box_px' has shape (3,), expected (4,)",
        ),
    ],
)
def test_feature_block_of_the_wrong_shape_is_rejected_by_name(
    features: FrameFeatures, expected: str
) -> None:
    msg = dataclasses.replace(_frame(with_images=False), features=features)
    with pytest.raises(ProtocolError, match=re.escape(expected)):
        decode_frame(encode_message(msg))


@pytest.mark.parametrize(
    "face",
    [{"frontal": 1, "profile": None, "age_ms": 0}, {"frontal": True, "age_ms": -1.0}, "yes"],
)
def test_bad_face_result_is_rejected_by_name(face: object) -> None:
    msg = dataclasses.replace(_frame(with_images=False), features=_features())
    env = decode(encode_message(msg))
    header = {k: v for k, v in env.header.items() if k not in ("v", "buffers")}
    header["face"] = face
    with pytest.raises(ProtocolError, match="header 'face'"):
        decode_frame(encode(env.topic, header, dict(env.arrays)))
