"""Skeleton calibration accepts a pair's fit by its conditioning, not by thickness alone:
a squat (thin but well posed) calibrates, someone standing still is refused for too little
motion, a short take for too few frames with the pooling hint, pooled short takes
calibrate, a 6-sensor take without --config calibrates all six, and the reported
bootstrap uncertainty is of the size of the true error. Synthetic takes
(tests/calibration_takes.py): numpy joint tracks, a random ring rig, 1-2 cm noise."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from calibration_takes import Take, make_take, pose_errors, write
from kinectd.calibration.skeleton import (
    CalibrationError,
    Condition,
    RigCalibrationError,
    SensorPose,
    SkeletonCalibrationParams,
    calibrate_rig,
    compare,
    thickness_m,
)
from kinectd.cli import main
from kinectd.config import load_config
from kinectd.geometry.camera import invert_rigid


def _relative_errors(take: Take, poses: dict[str, np.ndarray]) -> list[tuple[float, float]]:
    """Each sensor's (deg, m) error of its pose relative to k0, against the truth."""
    ref_truth, ref_got = take.rig[0], poses[take.names[0]]
    return [
        pose_errors(invert_rigid(ref_truth) @ truth, invert_rigid(ref_got) @ poses[name])
        for name, truth in zip(take.names, take.rig, strict=True)
    ]


def test_a_squat_thin_in_one_direction_calibrates_within_1_deg_and_2_cm() -> None:
    take = make_take("squat", 8.0, 4, noise_m=0.01, seed=3)
    # Thin: the thickness rule of before issue 17 (0.25 m) refused this take.
    tracked = take.joints[:, 0].reshape(-1, 3)
    assert thickness_m(tracked) < 0.15
    poses = calibrate_rig(take.joints, take.states, take.names, take.rig[0])
    for name, truth in zip(take.names, take.rig, strict=True):
        angle, dist = pose_errors(truth, poses[name].world_from_sensor)
        assert angle < 1.0, name
        assert dist < 0.02, name


@pytest.mark.parametrize("motion", ["kick", "punch"])
def test_kicks_and_punches_in_place_calibrate(motion: str) -> None:
    take = make_take(motion, 8.0, 3, noise_m=0.01, seed=4)
    poses = calibrate_rig(take.joints, take.states, take.names, take.rig[0])
    for name, truth in zip(take.names, take.rig, strict=True):
        angle, dist = pose_errors(truth, poses[name].world_from_sensor)
        assert angle < 1.0, (name, angle)
        assert dist < 0.02, (name, dist)


def test_standing_still_is_refused_for_too_little_motion_with_the_numbers() -> None:
    take = make_take("still", 8.0, 3, noise_m=0.01, seed=5)
    with pytest.raises(RigCalibrationError) as raised:
        calibrate_rig(take.joints, take.states, take.names, take.rig[0])
    assert {a.refused for a in raised.value.refusals} == {Condition.MOTION}
    text = str(raised.value)
    assert "k1 (against k0): too little motion" in text
    assert "RMS about their mean position" in text
    assert "residual of" in text


def test_compare_never_rounds_a_value_onto_its_bound() -> None:
    value, bound = compare(0.2496, 0.25, "m")
    assert (value, bound) == ("0.2496 m", "0.2500 m")
    assert compare(0.021, 0.04, "cm", 100) == ("2.1 cm", "4.0 cm")


def test_a_14_frame_take_is_refused_with_the_frame_count_and_the_pooling_hint(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    take = make_take("walk", 14 / 30, 2, noise_m=0.01, seed=6)
    rec = write(take, tmp_path / "short.mcap")
    out = tmp_path / "rig.toml"
    assert main(["calibrate", "skeleton", str(rec), "--out", str(out)]) == 1
    assert not out.exists()
    assert str(rec) in caplog.text
    assert "the take has 14 frames of k1 seen with k0, at least 30 are needed" in caplog.text
    assert "pool takes: kinectd calibrate skeleton A.mcap B.mcap ..." in caplog.text


def test_two_short_takes_refused_alone_calibrate_pooled(tmp_path: Path) -> None:
    rng_takes = [make_take("walk", 24 / 30, 3, noise_m=0.01, seed=7)]
    # The same rig (sensors not moved), a second short take of another motion.
    second = make_take("squat", 24 / 30, 3, noise_m=0.01, seed=7)
    rng_takes.append(second)
    assert all(np.allclose(a, b) for a, b in zip(rng_takes[0].rig, second.rig, strict=True))
    recs = [write(t, tmp_path / f"t{k}.mcap", k * 10**10) for k, t in enumerate(rng_takes)]
    for rec in recs:
        with pytest.raises(CalibrationError, match="too few frames"):
            calibrate_alone(rec, tmp_path)
    out = tmp_path / "pooled.toml"
    assert main(["calibrate", "skeleton", *map(str, recs), "--out", str(out)]) == 0
    cfg = load_config(out)
    got = {s.name: s.calibration().world_from_sensor for s in cfg.sensors}
    for angle, dist in _relative_errors(second, got):
        assert angle < 1.0
        assert dist < 0.02


def calibrate_alone(rec: Path, tmp_path: Path) -> None:
    from kinectd.offline.calibrate import CalibrateRequest, run_calibrate

    run_calibrate(CalibrateRequest((rec,), tmp_path / "alone.toml"), None)


def test_a_six_sensor_take_without_config_calibrates_all_six(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    take = make_take("walk", 8.0, 6, noise_m=0.01, seed=8)
    rec = write(take, tmp_path / "six.mcap")
    out = tmp_path / "rig.toml"
    assert main(["calibrate", "skeleton", str(rec), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    cfg = load_config(out)
    assert [s.name for s in cfg.sensors] == [f"k{c}" for c in range(6)]
    got = {s.name: s.calibration().world_from_sensor for s in cfg.sensors}
    for name, (angle, dist) in zip(take.names, _relative_errors(take, got), strict=True):
        assert angle < 1.0, (name, angle)
        assert dist < 0.02, (name, dist)
        if name != "k0":
            assert f"{name}: against k" in printed
            assert "uncertainty" in printed
    text = out.read_text()
    assert text.count("# calibrate skeleton: against") == 5  # the uncertainty, per sensor
    # The written config fuses every recorded sensor (no RGB here: geometric facing).
    out.write_text(text.replace('detector = "both"', 'detector = "geometric"'))
    fused = tmp_path / "six.fused.mcap"
    args = ["fuse", str(rec), "--out", str(fused), "--no-baselines", "--extrinsics-from-config"]
    capsys.readouterr()
    assert main([*args, "--config", str(out)]) == 0
    sets = re.search(r": (\d+) frame sets from", capsys.readouterr().out)
    assert sets is not None
    assert int(sets.group(1)) > 200  # of 240


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_the_reported_uncertainty_is_the_size_of_the_true_error(seed: int) -> None:
    take = make_take("squat", 6.0, 3, noise_m=0.02, seed=seed)
    poses = calibrate_rig(take.joints, take.states, take.names, take.rig[0])
    for name, truth in zip(take.names[1:], take.rig[1:], strict=True):
        pose = poses[name]
        angle, dist = pose_errors(truth, pose.world_from_sensor)
        assert pose.rotation_spread_deg > 0
        assert pose.translation_spread_m > 0
        # The spread is neither vacuous (far above the error) nor blind (far below it).
        assert angle < 3 * pose.rotation_spread_deg, (name, angle, pose.rotation_spread_deg)
        assert dist < 3 * pose.translation_spread_m, (name, dist, pose.translation_spread_m)
        assert pose.rotation_spread_deg < 1.5
        assert pose.translation_spread_m < 0.03


def test_pooled_takes_still_too_short_count_the_frames_per_take() -> None:
    a = make_take("walk", 10 / 30, 2, noise_m=0.01, seed=9)
    b = make_take("squat", 12 / 30, 2, noise_m=0.01, seed=9)
    joints = np.concatenate([a.joints, b.joints])
    states = np.concatenate([a.states, b.states])
    takes = np.repeat(np.array([0, 1], dtype=np.intp), [10, 12])
    with pytest.raises(RigCalibrationError) as raised:
        calibrate_rig(joints, states, a.names, a.rig[0], take_of_set=takes)
    assert "the 2 takes have 22 frames of k1 seen with k0 (10 + 12), at least 30" in str(
        raised.value
    )
    assert "pool more takes" in str(raised.value)


def test_the_bootstrap_is_deterministic() -> None:
    take = make_take("kick", 4.0, 3, noise_m=0.01, seed=10)
    first = calibrate_rig(take.joints, take.states, take.names, take.rig[0])
    again = calibrate_rig(take.joints, take.states, take.names, take.rig[0])
    for name in take.names:
        assert first[name].rotation_spread_deg == again[name].rotation_spread_deg
        assert first[name].translation_spread_m == again[name].translation_spread_m
        np.testing.assert_array_equal(first[name].world_from_sensor, again[name].world_from_sensor)


def test_with_a_config_the_recorded_sensors_are_calibrated_and_mismatches_named(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    take = make_take("walk", 8.0, 4, noise_m=0.01, seed=14)
    rec = write(take, tmp_path / "four.mcap")
    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        "".join(
            f'[[sensors]]\nname = "{n}"\ndriver = "sim"\nposition_m = [{x}, 1, 2]\n'
            "target_m = [0, 1, 0]\n"
            for n, x in (("k1", 0), ("k0", 1), ("k9", 2))
        )
    )
    out = tmp_path / "calibrated.toml"
    code = main(["calibrate", "skeleton", str(rec), "--out", str(out), "--config", str(cfg)])
    assert code == 0
    assert "config sensors k9 are not in the recording" in caplog.text
    assert "recorded sensors k2, k3 are not in the config" in caplog.text
    written = load_config(out)
    assert [s.name for s in written.sensors] == ["k1", "k0", "k9", "k2", "k3"]
    poses = {s.name: s.calibration().world_from_sensor for s in written.sensors}
    configured = {s.name: s.calibration().world_from_sensor for s in load_config(cfg).sensors}
    # The config's first recorded sensor is the reference and keeps its pose; k9 is kept.
    np.testing.assert_allclose(poses["k1"], configured["k1"], atol=1e-8)
    np.testing.assert_allclose(poses["k9"], configured["k9"], atol=1e-8)
    for name in ("k0", "k2", "k3"):
        truth = invert_rigid(take.rig[1]) @ take.rig[int(name[1])]
        angle, dist = pose_errors(truth, invert_rigid(poses["k1"]) @ poses[name])
        assert angle < 1.0, name
        assert dist < 0.02, name


def test_a_chained_sensor_above_the_bounds_is_warned_with_its_chain() -> None:
    from kinectd.offline.calibrate import CalibrateResult

    eye = np.eye(4)
    poses = {
        "k0": SensorPose(eye, None, 0.0, 0),
        "k1": SensorPose(eye, "k0", 0.03, 100, 1.0, 0.04),
        "k2": SensorPose(eye, "k1", 0.03, 100, 2.4, 0.13),
    }
    warnings = CalibrateResult(poses, 100).warnings(100.0, SkeletonCalibrationParams())
    assert warnings == [
        "k2: uncertainty 2.4 deg / 13 cm > 2.0 deg / 10 cm in the world frame, chained "
        "through k0 -> k1 -> k2: record longer or pool takes"
    ]


def test_a_pooled_take_of_a_moved_rig_is_left_out_and_named(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    same = [make_take("walk", 2.0, 3, noise_m=0.01, seed=7)]
    same.append(make_take("squat", 2.0, 3, noise_m=0.01, seed=7))
    moved = make_take("walk", 1.5, 3, noise_m=0.01, seed=8)  # another rig, the same names
    takes = [*same, moved]
    recs = [write(t, tmp_path / f"t{k}.mcap", k * 10**10) for k, t in enumerate(takes)]
    out = tmp_path / "pooled.toml"
    # The two takes of one rig (120 frame sets) are the largest consensus; the moved take
    # fits none of it and is named.
    assert main(["calibrate", "skeleton", *map(str, recs), "--out", str(out)]) == 0
    got = {s.name: s.calibration().world_from_sensor for s in load_config(out).sensors}
    for angle, dist in _relative_errors(same[0], got):
        assert angle < 1.0
        assert dist < 0.03
    for name in ("k1", "k2"):
        assert re.search(
            rf"{name} \(against k\d\): left out {re.escape(str(recs[2]))}: \d+ of its 45 "
            r"frame sets fit the pose the other takes agree on",
            caplog.text,
        ), caplog.text
    assert str(recs[0]) + ":" not in caplog.text


def test_a_pooled_take_off_its_timeline_does_not_count_against_the_inlier_share() -> None:
    good = [make_take(m, 40 / 30, 3, noise_m=0.01, seed=7) for m in ("walk", "squat")]
    # A long take of the same rig whose views are 2 and 4 s apart in time: no pose fits it.
    off = make_take("walk", 200 / 30, 3, noise_m=0.01, seed=7)
    off_joints = off.joints.copy()
    off_joints[:, 1] = np.roll(off.joints[:, 1], 60, axis=0)
    off_joints[:, 2] = np.roll(off.joints[:, 2], 120, axis=0)
    joints = np.concatenate([good[0].joints, good[1].joints, off_joints])
    states = np.concatenate([good[0].states, good[1].states, off.states])
    takes = np.repeat(np.array([0, 1, 2], dtype=np.intp), [40, 40, 200])
    names = ["a.mcap", "b.mcap", "off.mcap"]
    poses = calibrate_rig(
        joints, states, off.names, off.rig[0], take_of_set=takes, take_names=names
    )
    for name in ("k1", "k2"):
        (left_out,) = poses[name].left_out
        assert (left_out.name, left_out.candidate_sets) == ("off.mcap", 200)
        assert left_out.supporting_sets < 0.3 * 200
    got = {n: p.world_from_sensor for n, p in poses.items()}
    for angle, dist in _relative_errors(good[0], got):
        assert angle < 1.0
        assert dist < 0.03
    # Counted as one take, the 80 agreeing sets are under 30 % of the 280.
    with pytest.raises(RigCalibrationError, match="too few consistent frame sets"):
        calibrate_rig(joints, states, off.names, off.rig[0])
