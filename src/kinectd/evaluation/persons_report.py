"""The ``persons`` block of an evaluation report: several true actors, several tracks.

Pure: arrays in, a JSON-ready dict out (``kinectd evaluate`` reads the recording and adds
the dict to the report; docs/evaluation.md "Several performers"). Shapes: P true actors,
T frame sets, J joints, B bones.

One method, the ``reference`` (``unified``), decides who is who: its tracks are matched to
the actors by :func:`kinectd.evaluation.multiperson.evaluate_multiperson` (CLEAR-MOT, frame by
frame, and one track per actor for the whole take), and the top-level ``id_switches``,
``mota``, ``motp_m``, ``fragmentations``, ``false_positives`` and ``misses`` are its
CLEAR-MOT. Every other method is then judged, actor by actor, on the skeletons carrying the
person id assigned to that actor: the person ids come from the person tracker, before the
fusion, so every method of one fuse shares them, and judging each method on the same person
keeps the per-method numbers comparable (a method does not get a better-fitting track of its
own choosing).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from kinectd.evaluation.multiperson import GATE_M, GateDistance, evaluate_multiperson
from kinectd.evaluation.report import MethodSeries, method_metrics
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

UNIFIED = "unified"
ANONYMOUS = -1
"""The track id of a method's one unnamed stream (a one-person fuse of a take of several
actors); written as ``null`` in the report."""


def _json_float(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _json_id(track_id: int | None) -> int | None:
    return None if track_id is None or track_id == ANONYMOUS else int(track_id)


def _check(
    truth_m: FloatArray,
    tracks: Mapping[str, Mapping[int, FloatArray]],
    flags: Mapping[str, Mapping[int, IntArray]],
    reference: str,
) -> None:
    if truth_m.ndim != 4 or truth_m.shape[3] != 3:
        raise ValueError(f"truth_m: expected shape (P, T, J, 3), got {truth_m.shape}")
    if reference not in tracks:
        raise ValueError(f"tracks: no {reference!r} (the reference method); got {sorted(tracks)}")
    t = truth_m.shape[1]
    for name, by_id in flags.items():
        for pid, f in by_id.items():
            if np.shape(f) != (t,):
                raise ValueError(f"flags[{name!r}][{pid}]: expected shape ({t},) (T,)")


def persons_report(
    truth_m: FloatArray,
    tracks: Mapping[str, Mapping[int, FloatArray]],
    *,
    flags: Mapping[str, Mapping[int, IntArray]] | None = None,
    frame_time_s: float,
    times_s: FloatArray | None = None,
    ideal_m: FloatArray | None = None,
    reference: str = UNIFIED,
    gate_m: float = GATE_M,
    distance: GateDistance = "torso_centroid",
) -> dict[str, Any]:
    """The report's multi-person keys.

    Args:
        truth_m: (P, T, J, 3) every actor's truth per frame set, metres; NaN where absent.
        tracks: method -> person id -> (T, J, 3) that person's skeletons, metres; NaN in the
            frame sets without one. ``reference`` must be among the methods.
        flags: method -> person id -> (T,) ``SkeletonFlag`` bits (0 without a skeleton);
            None for none anywhere.
        frame_time_s: the median frame-set step, seconds (jitter).
        times_s: (T,) strictly increasing frame-set times, or None (evenly spaced).
        ideal_m: (B,) ideal bone lengths to judge every person's bones against; None for
            unknown (the fusion's per-set ideal lengths are one person's).
        reference: the method whose tracks are assigned to the actors (``unified``).
        gate_m, distance: the CLEAR-MOT gate (``evaluation.multiperson``).

    Returns:
        ``persons`` (one entry per actor, in actor order: ``actor``, ``person_id``,
        ``tracked``, ``frames_present``, ``frames_covered``, ``covered_fraction``, the
        actor's ``id_switches``, ``misses``, ``fragmentations``, and ``methods.<name>`` the
        single-person metrics of that person's skeletons), ``person_ids``, the reference's
        CLEAR-MOT (``id_switches``, ``mota``, ``motp_m``, ``fragmentations``,
        ``false_positives``, ``misses``) and ``clear_mot`` (how it was counted).
    """
    truth = np.asarray(truth_m, dtype=np.float64)
    flags = flags or {}
    _check(truth, tracks, flags, reference)
    num_frames = truth.shape[1]
    ref = dict(sorted(tracks[reference].items()))
    result = evaluate_multiperson(truth, ref, gate_m=gate_m, distance=distance)
    mot = result.clear_mot
    ideal = (
        np.asarray(ideal_m, dtype=np.float64)
        if ideal_m is not None
        else np.full(len(KINECT_V1.bones), np.nan)
    )
    nothing = np.full((num_frames, truth.shape[2], 3), np.nan)
    people = []
    for p, person in enumerate(result.people):
        pid = cast("int | None", person.track_id)  # the ids of ``tracks``: ints
        methods: dict[str, Any] = {}
        if pid is not None:
            for name in tracks:
                pos = tracks[name].get(pid, nothing)
                f = flags.get(name, {}).get(pid)
                series = MethodSeries(
                    pos,
                    truth[p],
                    np.full(num_frames, np.nan),
                    flags=None if f is None else np.asarray(f, dtype=np.int64),
                    times_s=times_s,
                    # A person's frame sets are those with a skeleton of them: a held
                    # skeleton without output counts only there.
                    input_present=np.asarray(np.isfinite(pos).all(axis=-1).any(axis=-1)),
                )
                methods[name] = method_metrics(series, ideal, frame_time_s)
        people.append(
            {
                "actor": p,
                "person_id": _json_id(pid),
                "tracked": pid is not None,
                "frames_present": person.frames_present,
                "frames_covered": person.frames_covered,
                "covered_fraction": _json_float(person.covered_fraction),
                "id_switches": mot.id_switches_per_actor[p],
                "misses": mot.misses_per_actor[p],
                "fragmentations": mot.fragmentations_per_actor[p],
                "methods": methods,
            }
        )
    return {
        "persons": people,
        "person_ids": [i for i in (_json_id(k) for k in ref) if i is not None],
        "id_switches": mot.id_switches,
        "mota": _json_float(mot.mota),
        "motp_m": _json_float(mot.motp_m),
        "fragmentations": mot.fragmentations,
        "false_positives": mot.false_positives,
        "misses": mot.misses,
        "clear_mot": {
            "method": reference,
            "gate_m": mot.gate_m,
            "distance": mot.distance,
            "actors": int(truth.shape[0]),
            "num_objects": mot.num_objects,
            "num_predictions": mot.num_predictions,
            "matches": mot.matches,
        },
    }


def format_persons(report: Mapping[str, Any], methods: Sequence[str] = (UNIFIED,)) -> str:
    """A short plain-text summary of the report's ``persons`` block ("" without one)."""
    persons = report.get("persons")
    if persons is None:
        return ""

    def num(value: object, scale: float, digits: int) -> str:
        return f"{value * scale:.{digits}f}" if isinstance(value, float) else "-"

    mota = num(report.get("mota"), 100.0, 1)
    motp = num(report.get("motp_m"), 100.0, 2)
    lines = [
        f"persons: {len(persons)} actors, person ids {report.get('person_ids', [])}; "
        f"MOTA {mota} %, MOTP {motp} cm, ID switches {report.get('id_switches')}, "
        f"misses {report.get('misses')}, false positives {report.get('false_positives')}, "
        f"fragmentations {report.get('fragmentations')}"
    ]
    for entry in persons:
        pid = entry["person_id"] if entry["person_id"] is not None else "-"
        covered = num(entry.get("covered_fraction"), 100.0, 1)
        errors = ", ".join(
            f"{name} {num(entry['methods'][name].get('mpjpe_m'), 100.0, 2)} cm"
            for name in methods
            if name in entry["methods"]
        )
        lines.append(
            f"  actor {entry['actor']}: person {pid}, covered {covered} %"
            + (f", MPJPE {errors}" if errors else "")
        )
    return "\n".join(lines) + "\n"
