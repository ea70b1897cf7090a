"""``kinectd export`` of hand-made fused recordings of several performers: one file per
person (``<stem>.person<ID><suffix>``), ``--person ID``, and a clear refusal of an id the
recording does not have."""

from __future__ import annotations

import csv
import logging
from pathlib import Path

import numpy as np
import pytest

from kinectd.cli import main
from kinectd.offline.export import read_series
from kinectd.offline.export_tables import ExportError, person_ids, person_path, read_track
from kinectd.skeleton.topology import KINECT_V1
from persons_takes import J, single_take, swap_take, write_take


@pytest.fixture
def swap(tmp_path: Path) -> Path:
    return write_take(tmp_path / "take.fused.mcap", swap_take(), stagger_us=4000)


def _positions(path: Path) -> np.ndarray:
    """(T, J, 3) the CSV's positions, frames in file order."""
    with path.open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) % J == 0
    assert [r["joint"] for r in rows[:J]] == list(KINECT_V1.joints)
    return np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in rows]).reshape(-1, J, 3)


def test_each_person_gets_a_file_of_its_own_skeletons(swap: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    code = main(["export", str(swap), "--csv", str(out / "t.csv"), "--bvh", str(out / "t.bvh")])
    assert code == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(f"t.person{i}.{ext}" for i in (7, 9, 11) for ext in ("csv", "bvh"))
    take = swap_take()
    for pid in (7, 9):
        got = _positions(out / f"t.person{pid}.csv")
        np.testing.assert_array_equal(got, take.track_array("unified", pid))
    assert _positions(out / "t.person11.csv").shape == (2, J, 3)
    assert (out / "t.person11.bvh").read_text().count("\nFrames: 2\n") == 1


def test_person_exports_only_that_person_under_the_given_name(swap: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["export", str(swap), "--csv", str(out / "nine.csv"), "--person", "9"]) == 0
    assert [p.name for p in out.iterdir()] == ["nine.csv"]
    np.testing.assert_array_equal(
        _positions(out / "nine.csv"), swap_take().track_array("unified", 9)
    )


def test_an_absent_person_is_refused_naming_the_ids_present(
    swap: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    out = tmp_path / "out"
    with caplog.at_level(logging.ERROR):
        code = main(["export", str(swap), "--bvh", str(out / "t.bvh"), "--person", "4"])
    assert code == 1
    assert "has no person 4 (person ids: 7, 9, 11)" in caplog.text
    assert str(swap) in caplog.text
    assert not out.exists()
    with pytest.raises(ExportError, match=r"no person 4 \(person ids: 7, 9, 11\)"):
        read_series(swap, person=4)


def test_without_a_person_the_functions_refuse_several(swap: Path, tmp_path: Path) -> None:
    assert person_ids(swap) == (7, 9, 11)
    with pytest.raises(ExportError, match=r"several persons \(person ids: 7, 9, 11\)"):
        read_track(swap)
    with pytest.raises(ExportError, match="several persons"):
        read_series(swap)
    series = read_series(swap, person=11)
    assert series.positions_m.shape == (2, J, 3)
    assert np.diff(series.times_s) == pytest.approx([1 / 30], abs=1e-4)
    assert len(read_track(swap, person=7)) == 10


def test_a_one_person_recording_exports_as_before(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    rec = write_take(tmp_path / "one.fused.mcap", single_take())
    out = tmp_path / "out"
    assert main(["export", str(rec), "--csv", str(out / "one.csv")]) == 0
    assert [p.name for p in out.iterdir()] == ["one.csv"]
    assert _positions(out / "one.csv").shape == (6, J, 3)
    with caplog.at_level(logging.ERROR):
        assert main(["export", str(rec), "--csv", str(out / "two.csv"), "--person", "1"]) == 1
    assert "no person 1 (person ids: none: the skeletons carry no person ids)" in caplog.text
    assert not (out / "two.csv").exists()


def test_a_recording_of_one_person_id_keeps_the_given_name(tmp_path: Path) -> None:
    take = swap_take(phantom=False)
    del take.tracks["unified"][9]
    rec = write_take(tmp_path / "seven.fused.mcap", take)
    out = tmp_path / "out"
    assert main(["export", str(rec), "--csv", str(out / "seven.csv")]) == 0
    assert [p.name for p in out.iterdir()] == ["seven.csv"]


def test_person_path() -> None:
    assert person_path(Path("a/take.bvh"), 3) == Path("a/take.person3.bvh")
    assert person_path(Path("take.fused.csv"), 12) == Path("take.fused.person12.csv")
