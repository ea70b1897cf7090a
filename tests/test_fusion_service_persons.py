"""The live fusion worker with ``[fusion] persons = "many"``: real ZeroMQ sockets, a manual
clock; two people seen by four sensors, each reporting both bodies: one skeleton.unified per
person and set with a stable person_id, and the persons events on their topic."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fusion_rig import SENSORS, make_rig
from handshake import DEADLINE_S, wait_until
from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import invert_rigid, look_at, transform_points
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import (
    FrameMessage,
    PersonEvent,
    PersonsMessage,
    TrackedBody,
    encode_frame,
    message_from_envelope,
)
from kinectd.skeleton.states import TrackingState
from kinectd.transport import Transport
from person_scenes import pose

FloatArray = npt.NDArray[np.float64]
SETS = 12


def _frames(k: int, rig_poses: list[FloatArray], rng: np.random.Generator) -> list[FrameMessage]:
    actors = np.stack([pose((-1.0, 0.02 * k), (0.0, 1.0)), pose((1.0, 0.02 * k), (0.0, 1.0))])
    out = []
    for c, (name, world_from) in enumerate(zip(SENSORS, rig_poses, strict=True)):
        local = transform_points(invert_rigid(world_from), actors)
        local = local + rng.normal(scale=0.01, size=local.shape)
        bodies = [
            TrackedBody(
                5 * c + a, local[a].astype(np.float32), np.full(20, TrackingState.TRACKED, np.uint8)
            )
            for a in ((1, 0) if c % 2 else (0, 1))
        ]
        if c == 3:
            bodies = [b for b in bodies if b.body_id == 5 * c]  # k3 sees only the first person
        out.append(
            FrameMessage(
                sensor=name,
                seq=k,
                frame_index=k,
                device_ts_us=0,
                host_ts_ns=0,
                wall_ts_ns=0,
                joints_m=bodies[0].joints_m,
                states=bodies[0].states,
                calibration=SensorCalibration(world_from_sensor=world_from),
                body_id=bodies[0].body_id,
                other_bodies=tuple(bodies[1:]),
            )
        )
    return out


def test_two_people_go_out_as_two_persons_with_their_events(
    transport: Transport, tmp_path: Path
) -> None:
    rig = make_rig(transport, tmp_path, persons=True)
    events = transport.subscriber([f"ipc://{tmp_path}/skeletons"], topics=["persons"])

    def joined() -> bool:
        rig.service.step()
        return rig.service.subscriptions >= 2

    wait_until(joined, "the subscription to the persons events", poll_s=0.0)
    target = (0.0, 0.9, 0.0)
    positions = [(0.0, 1.0, 3.5), (3.5, 1.0, 0.0), (0.0, 1.0, -3.5), (-3.5, 1.0, 0.0)]
    rig_poses = [look_at(p, target) for p in positions]
    rng = np.random.default_rng(4)
    for k in range(SETS):
        frames = [rig.stamp(f, k, i) for i, f in enumerate(_frames(k, rig_poses, rng))]
        rig.send_set([encode_frame(f) for f in frames], k)
    assert rig.service.sets_fused == SETS
    persons_of_set: dict[int, set[int]] = defaultdict(set)
    x_of_person: dict[int, list[float]] = defaultdict(list)
    fused_of_person: dict[int, set[int]] = defaultdict(set)
    while (m := rig.skeletons.receive(timeout_s=0.5)) is not None:
        assert m.person_id is not None
        # Every message decoded (the subscriber drops bad ones): its stage stamps are its
        # own captures', one per fused entry, also for the person k3 does not see.
        assert m.stages is not None
        assert len(m.stages.frames) == len(m.fused)
        fused_of_person[m.person_id].add(len(m.fused))
        persons_of_set[m.seq].add(m.person_id)
        x_of_person[m.person_id].append(float(np.nanmean(m.skeleton.positions_m[:, 0])))
    # Confirmed after 3 sets, then both persons in every set, each on its own side.
    assert all(persons_of_set[k] == {1, 2} for k in range(3, SETS)), persons_of_set
    assert sorted(fused_of_person.values(), key=min) == [{3}, {4}]
    sides = {pid: np.sign(np.median(xs)) for pid, xs in x_of_person.items()}
    assert sorted(sides.values()) == [-1.0, 1.0]
    assert all(np.sign(x) == sides[pid] for pid, xs in x_of_person.items() for x in xs)
    received: list[object] = []
    while (parts := events.recv(timeout_s=DEADLINE_S if not received else 0.5)) is not None:
        received.append(message_from_envelope(decode(parts)))
    assert [(m.event, m.person_id) for m in received if isinstance(m, PersonsMessage)] == [
        (PersonEvent.ENTERED, 1),
        (PersonEvent.ENTERED, 2),
    ]
