"""examples/node: a Node.js subscriber decodes kinectd's skeleton stream without Python.

Python publishes real ``skeleton.unified`` messages (kinectd's own encoder) on a real ZeroMQ
PUB socket, interleaved with malformed ones; ``node subscriber.mjs --json`` must print every
skeleton exactly as Python encoded it (float32 values bit for bit) and survive the bad ones.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from kinectd.fusion.types import SkeletonFlag, Terms, UnifiedSkeleton
from kinectd.protocol.messages import (
    FusedFrame,
    PersonEvent,
    PersonsMessage,
    SkeletonMessage,
    encode_persons,
    encode_skeleton,
)
from kinectd.skeleton.topology import KINECT_V1
from kinectd.transport import Transport

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "node"
NODE = shutil.which("node")
NPM = shutil.which("npm")
COUNT = 5
SENSORS = ("k0", "k1", "k2")
# Above 2**53: a JavaScript number would round it; the subscriber must keep it exact.
HOST_TS0_NS = 2**62 + 12345

pytestmark = pytest.mark.skipif(
    NODE is None or NPM is None,
    reason="needs node and npm on PATH (Debian: apt install nodejs npm)",
)
# The fixture node_example (npm ci in examples/node) is in conftest.py: shared with the
# live-pipeline test.


def _message(seq: int, rng: np.random.Generator) -> SkeletonMessage:
    j = KINECT_V1.num_joints
    quats = rng.normal(size=(j, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[quats[:, 3] < 0] *= -1
    source = rng.integers(-1, len(SENSORS), size=j).astype(np.int16)
    weights = np.zeros((j, len(SENSORS)))
    weights[source >= 0, source[source >= 0]] = 1.0
    heading = np.array([np.nan, 0.0, np.nan]) if seq % 2 else np.array([0.6, 0.0, -0.8])
    skeleton = UnifiedSkeleton(
        timestamp_us=1_000_000 + 33_333 * seq,
        positions_m=rng.normal(scale=1.5, size=(j, 3)),  # float64: float32 on the wire
        orientations_xyzw=quats,
        states=rng.integers(0, 3, size=j).astype(np.uint8),
        source=source,
        weights=weights,
        joint_flags=rng.integers(0, 4, size=j).astype(np.uint8),
        flags=SkeletonFlag.STALE if seq % 3 == 0 else SkeletonFlag.HEADING_AMBIGUOUS,
        sensors=SENSORS,
        facing=SENSORS[: 1 + seq % 3],
        heading_world=heading,
        terms=Terms(1.0, 2.0, 3.0, 4.5),
        normal_sources={"depth": 12, "skeleton": 8},
        faces_detected=("k0",),
    )
    fused = tuple(FusedFrame(name, seq, HOST_TS0_NS + seq) for name in SENSORS)
    return SkeletonMessage("unified", seq, HOST_TS0_NS + seq, 2_500_000 + seq, fused, skeleton)


def _malformed(parts: list[bytes]) -> list[list[bytes]]:
    """Three broken variants of a good skeleton message, on the same topic."""
    header = msgpack.unpackb(parts[1])
    future = msgpack.packb({**header, "v": [2, 0]})
    short = [*parts[:2], parts[2][:-4], *parts[3:]]  # positions_m 4 bytes short
    missing = parts[:-1]  # header describes 6 buffers, message has 5
    return [[parts[0], future, *parts[2:]], short, missing]


def _floats(a: Any) -> Any:
    """float32 values as the JSON printed them: exact doubles, NaN as null."""
    values = np.asarray(a, dtype=np.float32).astype(np.float64).tolist()

    def fix(x: Any) -> Any:
        if isinstance(x, list):
            return [fix(v) for v in x]
        return None if math.isnan(x) else x

    return fix(values)


def test_node_subscriber_decodes_unified_skeletons_published_by_python(
    node_example: Path, tmp_path: Path
) -> None:
    rng = np.random.default_rng(7)
    transport = Transport()
    sent: dict[int, SkeletonMessage] = {}
    out_path, err_path = tmp_path / "stdout.jsonl", tmp_path / "stderr.txt"
    try:
        publisher = transport.publisher("tcp://127.0.0.1:*")
        command = [str(NODE), "subscriber.mjs", "--endpoint", publisher.endpoint]
        command += ["--count", str(COUNT), "--json"]
        with out_path.open("w") as out, err_path.open("w") as err:
            proc = subprocess.Popen(
                command,
                cwd=node_example,
                stdout=out,
                stderr=err,
            )
            try:
                # ZeroMQ's slow joiner: messages before the subscription arrives are dropped,
                # so publish until the subscriber has had its COUNT skeletons and exited.
                deadline = time.monotonic() + 30.0
                seq = 0
                while proc.poll() is None and time.monotonic() < deadline:
                    msg = _message(seq, rng)
                    sent[seq] = msg
                    parts = encode_skeleton(msg)
                    publisher.send(parts)
                    for bad in _malformed(parts):
                        publisher.send(bad)
                    # Passes ZeroMQ's prefix filter; the subscriber must ignore it.
                    decoy = SkeletonMessage("unified2", 10_000 + seq, 0, 0, (), msg.skeleton)
                    publisher.send(encode_skeleton(decoy))
                    seq += 1
                    time.sleep(0.05)
                returncode = proc.wait(timeout=5)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    finally:
        transport.close()

    stdout, stderr = out_path.read_text(), err_path.read_text()
    assert returncode == 0, stderr
    lines = [json.loads(line) for line in stdout.splitlines()]
    assert len(lines) == COUNT, stdout
    seqs = [line["seq"] for line in lines]
    assert seqs == sorted(seqs)
    assert len(set(seqs)) == COUNT
    assert all(s in sent for s in seqs), seqs  # none of the "skeleton.unified2" decoys

    for line in lines:
        msg = sent[line["seq"]]
        s = msg.skeleton
        assert line["topic"] == "skeleton.unified"
        assert line["joint_names"] == list(KINECT_V1.joints)
        assert line["positions_m"] == _floats(s.positions_m)
        assert line["orientations_xyzw"] == _floats(s.orientations_xyzw)
        assert line["states"] == s.states.tolist()
        assert line["source"] == s.source.tolist()
        assert line["source_sensors"] == [SENSORS[i] if i >= 0 else None for i in s.source]
        assert line["joint_flags"] == s.joint_flags.tolist()
        assert line["facing"] == list(s.facing)
        assert line["sensors"] == list(SENSORS)
        assert line["faces_detected"] == ["k0"]
        assert line["heading_world"] == [None if math.isnan(x) else x for x in s.heading_world]
        assert line["stale"] == s.stale
        assert line["flags"] == int(s.flags)
        assert line["timestamp_us"] == s.timestamp_us
        assert line["host_ts_ns"] == msg.host_ts_ns  # exact beyond 2**53
        assert line["latency_ns"] == msg.latency_ns

    # Between the first and the last skeleton it printed, the subscriber met every kind of
    # malformed message at least COUNT - 1 times, reported each and went on.
    warnings = [w for w in stderr.splitlines() if "warning: skipped bad message" in w]
    assert len(warnings) >= 3 * (COUNT - 1), stderr
    assert any("protocol major version 2" in w for w in warnings), stderr
    assert any("buffer 'positions_m' has 236 bytes" in w for w in warnings), stderr
    assert any("header describes 6 buffers, message has 5" in w for w in warnings), stderr
    assert all("skeleton.unified" in w for w in warnings), stderr
    assert f"{COUNT} skeletons" in stderr


def test_node_joint_names_match_kinect_v1_topology(node_example: Path) -> None:
    proc = subprocess.run(
        [
            str(NODE),
            "--input-type=module",
            "-e",
            'import { KINECT_V1_JOINTS } from "./kinectd-protocol.mjs";'
            "console.log(JSON.stringify(KINECT_V1_JOINTS));",
        ],
        cwd=node_example,
        capture_output=True,
        text=True,
        timeout=20,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == list(KINECT_V1.joints)


def test_node_subscriber_prints_every_persons_skeleton_and_the_persons_events(
    node_example: Path, tmp_path: Path
) -> None:
    rng = np.random.default_rng(8)
    transport = Transport()
    out_path, err_path = tmp_path / "stdout.jsonl", tmp_path / "stderr.txt"
    try:
        publisher = transport.publisher("tcp://127.0.0.1:*")
        command = [str(NODE), "subscriber.mjs", "--endpoint", publisher.endpoint]
        command += ["--count", str(2 * COUNT), "--json"]
        with out_path.open("w") as out, err_path.open("w") as err:
            proc = subprocess.Popen(command, cwd=node_example, stdout=out, stderr=err)
            try:
                deadline = time.monotonic() + 30.0
                seq = 0
                while proc.poll() is None and time.monotonic() < deadline:
                    # Each set: an entered event for person 2 (repeated: the first ones
                    # may be lost to the slow joiner), then one skeleton per person.
                    event = PersonsMessage(PersonEvent.ENTERED, 2, seq, HOST_TS0_NS, (1, 2))
                    publisher.send(encode_persons(event))
                    for person in (1, 2):
                        msg = dataclasses.replace(_message(seq, rng), person_id=person)
                        publisher.send(encode_skeleton(msg))
                    seq += 1
                    time.sleep(0.05)
                returncode = proc.wait(timeout=5)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    finally:
        transport.close()
    stdout, stderr = out_path.read_text(), err_path.read_text()
    assert returncode == 0, stderr
    lines = [json.loads(line) for line in stdout.splitlines()]
    skeletons = [line for line in lines if line["topic"] == "skeleton.unified"]
    events = [line for line in lines if line["topic"] == "persons"]
    assert len(skeletons) == 2 * COUNT
    assert {line["person_id"] for line in skeletons} == {1, 2}
    assert events, stdout
    assert all(e["event"] == "entered" and e["person_id"] == 2 for e in events)
    assert all(e["persons"] == [1, 2] and e["host_ts_ns"] == HOST_TS0_NS for e in events)
