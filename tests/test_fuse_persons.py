"""``kinectd fuse`` with ``[fusion] persons = "many"``: two people seen by three sensors, every
sensor reporting both bodies (in its own order, with its own ids), fused into one skeleton
per person with a stable person_id, never mixing the two, and persons events on entry."""

from __future__ import annotations

import dataclasses
from collections import defaultdict
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.cli import main
from kinectd.fusion.params import FacingDetector, FusionParams, PersonsMode
from kinectd.fusion.types import SensorCalibration
from kinectd.geometry.camera import invert_rigid, look_at, transform_points
from kinectd.offline.fuse import FuseRequest, run_fuse
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import (
    FrameMessage,
    PersonEvent,
    PersonsMessage,
    SkeletonMessage,
    TrackedBody,
    TruthMessage,
    encode_frame,
    encode_truth,
    message_from_envelope,
)
from kinectd.recording.mcap_file import RecordingWriter, read_recording
from kinectd.skeleton.states import TrackingState
from person_scenes import pose

FloatArray = npt.NDArray[np.float64]
SETS = 60
PERIOD_NS = 33_333_333
SENSORS = ("k0", "k1", "k2")


def _actors(t: int) -> FloatArray:
    """(2, J, 3) two people 2 m apart walking side by side along z, facing +z."""
    z = -1.0 + 0.03 * t
    return np.stack([pose((-1.0, z), (0.0, 1.0)), pose((1.0, z), (0.0, 1.0))])


def _rig() -> list[FloatArray]:
    target = (0.0, 0.9, 0.5)
    return [look_at(p, target) for p in ((0.0, 1.0, 3.5), (-3.0, 1.0, 1.5), (3.0, 1.0, 1.5))]


def _write_take(path: Path) -> None:
    rng = np.random.default_rng(2)
    rig = _rig()
    with RecordingWriter(path, metadata={"sensors": ",".join(SENSORS)}) as writer:
        for t in range(SETS):
            actors = _actors(t)
            for c, (name, world_from) in enumerate(zip(SENSORS, rig, strict=True)):
                stamp = t * PERIOD_NS + c * 1000
                local = transform_points(invert_rigid(world_from), actors)
                local = local + rng.normal(scale=0.01, size=local.shape)
                # Sensor k1 reports the second person first, with its own ids.
                order = (1, 0) if name == "k1" else (0, 1)
                bodies = [
                    TrackedBody(
                        10 * c + k,
                        local[k].astype(np.float32),
                        np.full(20, TrackingState.TRACKED, dtype=np.uint8),
                    )
                    for k in order
                ]
                frame = FrameMessage(
                    sensor=name,
                    seq=t,
                    frame_index=t,
                    device_ts_us=stamp // 1000,
                    host_ts_ns=stamp,
                    wall_ts_ns=stamp,
                    joints_m=bodies[0].joints_m,
                    states=bodies[0].states,
                    calibration=SensorCalibration(world_from_sensor=world_from),
                    body_id=bodies[0].body_id,
                    other_bodies=(bodies[1],),
                )
                body_actor = {10 * c + k: k for k in order}
                truth = TruthMessage(name, t, stamp, actors[0], actors[1:], body_actor)
                writer.write(encode_truth(truth), stamp)
                writer.write(encode_frame(frame), stamp)


def _params(persons: PersonsMode) -> FusionParams:
    base = FusionParams()
    facing = dataclasses.replace(base.facing, detector=FacingDetector.GEOMETRIC)
    return dataclasses.replace(base, facing=facing, persons=persons)


def _read(path: Path) -> tuple[list[SkeletonMessage], list[PersonsMessage], list[TruthMessage]]:
    skeletons, persons, truths = [], [], []
    for rec in read_recording(path):
        msg = message_from_envelope(decode(rec.parts))
        if isinstance(msg, SkeletonMessage) and msg.method == "unified":
            skeletons.append(msg)
        elif isinstance(msg, PersonsMessage):
            persons.append(msg)
        elif isinstance(msg, TruthMessage) and msg.sensor == "k0":
            truths.append(msg)
    return skeletons, persons, truths


@pytest.fixture(scope="module")
def take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("persons") / "two.mcap"
    _write_take(path)
    return path


def test_two_people_fuse_to_two_stable_persons_that_never_mix(take: Path, tmp_path: Path) -> None:
    out = tmp_path / "two.fused.mcap"
    result = run_fuse(FuseRequest(take, out, _params(PersonsMode.MANY), baselines=False), None)
    assert result.frame_sets == SETS
    assert result.warnings == ()
    skeletons, persons, truths = _read(out)
    truth_by_seq = {t.seq: t.actors_world_m() for t in truths}
    by_person: dict[int, list[int]] = defaultdict(list)  # person -> nearest actor per set
    errors: dict[int, list[float]] = defaultdict(list)
    for msg in skeletons:
        assert msg.person_id is not None
        actors = truth_by_seq[msg.seq]
        placed = msg.skeleton.positions_m
        per_actor = [float(np.nanmean(np.linalg.norm(placed - a, axis=-1))) for a in actors]
        by_person[msg.person_id].append(int(np.argmin(per_actor)))
        errors[msg.person_id].append(min(per_actor))
        # One body per sensor: a skeleton's captures are of distinct sensors.
        assert len({f.sensor for f in msg.fused}) == len(msg.fused) == 3
    assert len(by_person) == 2
    # Each person id is one actor throughout, and the two ids are the two actors.
    assert sorted(actor for nearest in by_person.values() for actor in set(nearest)) == [0, 1]
    for pid, nearest in by_person.items():
        assert len(set(nearest)) == 1, (pid, nearest)
        # Confirmation takes a few sets, then every set has the person.
        assert len(nearest) >= SETS - 5
        assert np.median(errors[pid]) < 0.03, errors[pid]
    entered = [m for m in persons if m.event is PersonEvent.ENTERED]
    assert sorted(m.person_id for m in entered) == sorted(by_person)
    assert entered[-1].persons == tuple(sorted(by_person))


def test_the_one_person_fuse_keeps_the_primary_bodies_and_no_person_id(
    take: Path, tmp_path: Path
) -> None:
    out = tmp_path / "one.fused.mcap"
    run_fuse(FuseRequest(take, out, _params(PersonsMode.ONE), baselines=False), None)
    skeletons, persons, _ = _read(out)
    assert len(skeletons) == SETS
    assert all(m.person_id is None for m in skeletons)
    assert persons == []


def test_the_cli_option_picks_the_persons_mode(take: Path, tmp_path: Path) -> None:
    config = tmp_path / "geometric.toml"
    config.write_text('[fusion.facing]\ndetector = "geometric"\n')
    out = tmp_path / "cli.fused.mcap"
    args = ["fuse", str(take), "--out", str(out), "--persons", "many", "--config", str(config)]
    assert main(args) == 0
    skeletons, _, _ = _read(out)
    assert {m.person_id for m in skeletons} == {1, 2}
