"""``kinectd evaluate`` of hand-made fused recordings of several performers: the ``persons``
block and the CLEAR-MOT keys of the JSON report against numbers counted by hand."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from kinectd.cli import main
from kinectd.evaluation.metrics import mpjpe_m
from kinectd.offline.evaluate import evaluate
from persons_takes import PersonsTake, single_take, swap_take, write_take

# Person 7 has a 1/8 m error on its actor, 9 one of 1/4 m (unified; select: half that).
# Until frame set 5 they are on actors 0 and 1; from 6 on they are swapped, 2 m away.
OFF_UNIFIED = (6 * 0.125 + 4 * math.hypot(2.0, 0.125)) / 10  # actor 0 vs person 7
OFF_UNIFIED_9 = (6 * 0.25 + 4 * math.hypot(2.0, 0.25)) / 10  # actor 1 vs person 9
OFF_SELECT = (6 * 0.0625 + 4 * math.hypot(2.0, 0.0625)) / 10


def _report(tmp_path: Path, take: PersonsTake, **kwargs: Any) -> dict[str, Any]:
    rec = write_take(tmp_path / "take.fused.mcap", take, **kwargs)
    out = tmp_path / "report.json"
    assert main(["evaluate", str(rec), "--json", str(out)]) == 0
    report: dict[str, Any] = json.loads(out.read_text())
    return report


@pytest.mark.parametrize("stagger_us", [0, 4000])
def test_two_actors_swapping_ids_count_two_switches(tmp_path: Path, stagger_us: int) -> None:
    take = swap_take()
    # Frame sets by seq: a person's timestamp_us is its own captures' mean, not the set's.
    report = _report(tmp_path, take, stagger_us=stagger_us)
    # 2 actors x 10 frame sets = 20 objects; the swap costs each actor one switch, the
    # phantom person 11 (2 frame sets, 10 m from anyone) two false positives.
    assert report["id_switches"] == 2
    assert report["false_positives"] == 2
    assert report["misses"] == 0
    assert report["fragmentations"] == 0
    assert report["mota"] == pytest.approx(1 - (0 + 2 + 2) / 20)
    # Torso-centre distance of each match: 1/8 m for person 7, 1/4 m for 9, one each per set.
    assert report["motp_m"] == pytest.approx((0.125 + 0.25) / 2)
    assert report["person_ids"] == [7, 9, 11]
    assert report["clear_mot"]["num_objects"] == 20
    assert report["person_events"] == {"entered": 2, "left": 0}

    persons = report["persons"]
    assert [p["actor"] for p in persons] == [0, 1]
    # Each keeps its first id for 6 of 10 sets: assigned, and covered 0.6.
    assert [p["person_id"] for p in persons] == [7, 9]
    assert [p["covered_fraction"] for p in persons] == [pytest.approx(0.6)] * 2
    assert [p["id_switches"] for p in persons] == [1, 1]
    first, second = persons
    assert first["methods"]["unified"]["mpjpe_m"] == pytest.approx(OFF_UNIFIED)
    assert second["methods"]["unified"]["mpjpe_m"] == pytest.approx(OFF_UNIFIED_9)
    assert first["methods"]["select"]["mpjpe_m"] == pytest.approx(OFF_SELECT)
    # The per-person MPJPE is metrics.mpjpe_m of the assigned track against the actor.
    for p, pid in ((0, 7), (1, 9)):
        for method in ("unified", "select"):
            expected = mpjpe_m(take.track_array(method, pid), take.truth[p])
            assert persons[p]["methods"][method]["mpjpe_m"] == pytest.approx(expected)
    # The other single-person metrics are there too, on that person.
    assert persons[0]["methods"]["unified"]["frames_with_output"] == 10
    assert persons[0]["methods"]["unified"]["lr_swap_rate"] is not None
    assert "per_joint_mpjpe_m" in persons[0]["methods"]["unified"]
    # The single-person part of the report is about actor 0's person.
    assert report["primary_person_id"] == 7
    assert report["methods"]["unified"]["mpjpe_m"] == pytest.approx(OFF_UNIFIED)
    assert report["frames"] == 10


def test_a_lost_frame_set_is_a_miss_and_a_fragmentation(tmp_path: Path) -> None:
    take = swap_take(phantom=False)
    del take.tracks["unified"][9][3]  # actor 1 unmatched in set 3, matched again in 4
    report = _report(tmp_path, take)
    assert report["misses"] == 1
    assert report["fragmentations"] == 1
    assert report["false_positives"] == 0
    assert report["id_switches"] == 2
    assert report["mota"] == pytest.approx(1 - (1 + 0 + 2) / 20)
    second = report["persons"][1]
    assert (second["misses"], second["fragmentations"]) == (1, 1)
    # Person 9 on actor 1 in sets 0-2, 4, 5 (5 of 10), and on actor 0 in 6-9.
    assert second["covered_fraction"] == pytest.approx(0.5)
    expected = (5 * 0.25 + 4 * math.hypot(2.0, 0.25)) / 9
    assert second["methods"]["unified"]["mpjpe_m"] == pytest.approx(expected)


def test_a_one_person_fuse_of_two_actors_misses_the_second(tmp_path: Path) -> None:
    report = _report(tmp_path, single_take(frames=6, actors=(0.0, 2.0)))
    first, second = report["persons"]
    # The one unnamed stream follows actor 0: assigned (no id), covering it throughout.
    assert (first["person_id"], first["tracked"], first["covered_fraction"]) == (None, True, 1.0)
    assert first["methods"]["unified"]["mpjpe_m"] == pytest.approx(0.125)
    assert (second["person_id"], second["tracked"], second["methods"]) == (None, False, {})
    assert report["misses"] == 6
    assert report["mota"] == pytest.approx(1 - 6 / 12)
    assert report["person_ids"] == []
    # The single-person report is there as always.
    assert report["methods"]["unified"]["mpjpe_m"] == pytest.approx(0.125)


def test_a_one_person_recording_has_no_persons_keys(tmp_path: Path) -> None:
    rec = write_take(tmp_path / "one.fused.mcap", single_take())
    report, _ = evaluate(rec)
    for key in ("persons", "id_switches", "mota", "motp_m", "person_ids", "clear_mot"):
        assert key not in report
    assert report["methods"]["unified"]["mpjpe_m"] == pytest.approx(0.125)


def test_html_and_terminal_show_the_persons(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = write_take(tmp_path / "take.fused.mcap", swap_take())
    page = tmp_path / "report.html"
    assert main(["evaluate", str(rec), "--html", str(page)]) == 0
    printed = capsys.readouterr().out
    assert "MOTA 80.0 %" in printed
    assert "ID switches 2" in printed
    assert f"actor 0: person 7, covered 60.0 %, MPJPE unified {OFF_UNIFIED * 100:.2f} cm" in (
        printed
    )
    text = page.read_text()
    assert "<h2>Persons</h2>" in text
    table = text.split('<table class="persons">', 1)[1].split("</table>", 1)[0]
    rows = table.split("<tbody>", 1)[1].split("</tr>")[:2]
    cells = [[c.rsplit(">", 1)[1] for c in row.split("</td>")[:-1]] for row in rows]
    assert cells[0][:6] == ["0", "7", "60.0", "1", "0", "0"]
    assert cells[0][6:] == [f"{OFF_UNIFIED * 100:.2f}", f"{OFF_SELECT * 100:.2f}"]
    assert cells[1][:2] == ["1", "9"]
    assert "<th>MOTA</th><td>80.0 %</td>" in text
    assert "<th>false positives</th><td>2</td>" in text


def test_the_report_is_json_without_nan(tmp_path: Path) -> None:
    take = swap_take()
    take.truth[1, :4] = np.nan  # actor 1 enters at set 4: no objects before
    report = _report(tmp_path, take)
    assert report["clear_mot"]["num_objects"] == 10 + 6
    assert report["persons"][1]["frames_present"] == 6


def test_person_skeletons_without_truth_list_the_ids_only(tmp_path: Path) -> None:
    rec = write_take(tmp_path / "imported.fused.mcap", swap_take(), with_truth=False)
    page = tmp_path / "report.html"
    out = tmp_path / "report.json"
    assert main(["evaluate", str(rec), "--json", str(out), "--html", str(page)]) == 0
    report = json.loads(out.read_text())
    assert report["persons"] == []
    assert report["person_ids"] == [7, 9, 11]
    assert report["mota"] is None
    assert report["id_switches"] is None
    # The single-person part is about the person with the most skeletons (7 and 9 tie: 7).
    assert report["primary_person_id"] == 7
    assert "<th>MOTA</th><td>\u2013</td>" in page.read_text()
