"""``kinectd fuse`` and ``kinectd info`` on one session's per-sensor recordings (as the demo
and split simulations write them): the same frame sets and skeletons as the combined file."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from kinectd.cli import main
from kinectd.config import Config
from kinectd.offline.fuse import FuseRequest, run_fuse
from kinectd.offline.simulate import SimulateRequest, run_simulate, split_paths
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import skeleton_from_envelope
from kinectd.recording.mcap_file import read_metadata, read_recording
from kinectd.recording.session import SessionError, read_session_file, session_problems


@pytest.fixture(scope="module")
def takes(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path]]:
    """The same seeded 1 s take of three sensors, once combined and once split."""
    folder = tmp_path_factory.mktemp("sessions")
    combined, split = folder / "take.mcap", folder / "split" / "take.mcap"
    split.parent.mkdir()
    for out, split_sensors in ((combined, False), (split, True)):
        request = SimulateRequest(
            "builtin:walk_circle",
            out,
            seconds=1.0,
            sensors=3,
            seed=5,
            with_rgb=False,
            split_sensors=split_sensors,
        )
        run_simulate(request, Config())
    return combined, split_paths(split, ["k0", "k1", "k2"])


def _unified(path: Path) -> list[tuple[int, list[tuple[str, int]], np.ndarray]]:
    out = []
    for rec in read_recording(path, topics=["skeleton.unified"]):
        m = skeleton_from_envelope(decode(rec.parts))
        out.append((m.seq, [(f.sensor, f.frame_index) for f in m.fused], m.skeleton.positions_m))
    return out


def test_fusing_the_per_sensor_files_equals_fusing_the_combined_one(
    takes: tuple[Path, dict[str, Path]], tmp_path: Path
) -> None:
    combined, split = takes
    params = Config().fusion
    one, many = tmp_path / "one.mcap", tmp_path / "many.mcap"
    a = run_fuse(FuseRequest(combined, one, params, baselines=False), None)
    paths = list(split.values())
    b = run_fuse(FuseRequest(paths[0], many, params, baselines=False, more=tuple(paths[1:])), None)
    assert a.frame_sets == b.frame_sets > 20
    assert a.frames_read == b.frames_read
    expected, got = _unified(one), _unified(many)
    assert [(s, f) for s, f, _ in got] == [(s, f) for s, f, _ in expected]
    for (_, _, p_got), (_, _, p_expected) in zip(got, expected, strict=True):
        np.testing.assert_array_equal(p_got, p_expected)
    meta = read_metadata(many)
    assert meta["sensors"] == "k0,k1,k2"
    assert meta["sources"] == ",".join(map(str, paths))
    assert "source" not in meta
    assert read_metadata(one)["source"] == str(combined)  # one file: as before


def test_fuse_cli_takes_several_files_and_refuses_a_sensor_twice(
    takes: tuple[Path, dict[str, Path]], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    _, split = takes
    out = tmp_path / "f.mcap"
    args = ["fuse", *map(str, split.values()), "--out", str(out), "--no-baselines"]
    assert main(args) == 0
    assert len(_unified(out)) > 20
    again = tmp_path / "again.k1.mcap"
    shutil.copyfile(split["k1"], again)
    bad = tmp_path / "bad.mcap"
    assert main(["fuse", str(split["k0"]), str(split["k1"]), str(again), "--out", str(bad)]) == 1
    assert f"sensor k1 is in both {split['k1']} and {again}" in caplog.text
    assert not bad.exists()


def test_files_of_other_takes_are_not_one_session(takes: tuple[Path, dict[str, Path]]) -> None:
    combined, split = takes
    a = read_session_file(split["k0"])
    other = read_session_file(combined)
    problems = session_problems([a, other])
    assert any(f"sensor k0 is in both {split['k0']} and {combined}" in p for p in problems)
    moved = type(a)(a.path, ("k9",), a.start_ns, a.end_ns, {**a.metadata, "seed": "99"})
    problems = session_problems([read_session_file(split["k1"]), moved])
    assert problems == [f"not one take: their seed differ ({split['k1']}: 5, {a.path}: 99)"]
    assert a.start_ns is not None
    assert a.end_ns is not None
    later = type(a)(a.path, ("k9",), a.end_ns + 10**10, a.end_ns + 2 * 10**10, a.metadata)
    (problem,) = session_problems([read_session_file(split["k1"]), later])
    assert problem.startswith(f"not one session: the frames of {split['k1']} end before")
    assert issubclass(SessionError, Exception)


def test_info_of_several_files_prints_each_and_the_session(
    takes: tuple[Path, dict[str, Path]], capsys: pytest.CaptureFixture[str]
) -> None:
    _, split = takes
    assert main(["info", *map(str, split.values())]) == 0
    out = capsys.readouterr().out
    for sensor, path in split.items():
        assert f"{path}: " in out  # each file's own block, as for one file
        assert f"  frame.{sensor} " in out
    session = out[out.index("session: 3 recordings") :]
    for sensor, path in split.items():
        assert f"  {sensor:<12} {path}: " in session
    assert "of which every file holds" in session


def test_info_of_files_that_are_not_one_session_exits_1(
    takes: tuple[Path, dict[str, Path]],
    capsys: pytest.CaptureFixture[str],
    caplog: pytest.LogCaptureFixture,
) -> None:
    combined, split = takes
    assert main(["info", str(combined), str(split["k0"])]) == 1
    assert "session: 2 recordings" in capsys.readouterr().out
    assert f"sensor k0 is in both {combined} and {split['k0']}" in caplog.text
