"""``kinectd evaluate``: a fused recording -> the report of every method (and plots).

Reads what ``kinectd fuse`` wrote: the ``skeleton.<method>`` messages, the fused captures
(``frame.<sensor>``, skeleton only), their ground truth (``truth.<sensor>``) and the per-set
``eval.frame_set`` measurements, lines them up by the skeletons' ``seq`` and hands the arrays
to the pure :func:`kinectd.evaluation.report.build_report`.

Truth of a fused skeleton: the mean of the truths of the captures it was fused from (the
sensors exposed up to a frame period apart; the fusion has no better instant to be judged
at). Truth of ``sensor:<name>``: that sensor's own capture in the set.
"""

from __future__ import annotations

import json
import logging
import tempfile
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from kinectd.evaluation import plots
from kinectd.evaluation.html import PlotImage, render_html
from kinectd.evaluation.metrics import bone_lengths_m, per_joint_error_m
from kinectd.evaluation.report import SENSOR_PREFIX, MethodSeries, build_report
from kinectd.fusion.types import UnifiedSkeleton
from kinectd.geometry.camera import transform_points
from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.messages import (
    FrameMessage,
    FrameSetEvaluation,
    SkeletonMessage,
    TruthMessage,
    message_from_envelope,
)
from kinectd.recording.mcap_file import ReadStats, read_metadata, read_recording
from kinectd.skeleton.topology import KINECT_V1

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
UNIFIED = "unified"


@dataclass
class FusedRecording:
    """A fused recording's messages, indexed."""

    skeletons: dict[str, dict[int, SkeletonMessage]] = field(
        default_factory=lambda: defaultdict(dict)
    )
    frames: dict[tuple[str, int], FrameMessage] = field(default_factory=dict)
    truths: dict[tuple[str, int], TruthMessage] = field(default_factory=dict)
    evaluations: dict[int, FrameSetEvaluation] = field(default_factory=dict)
    bad_messages: int = 0
    sensors: tuple[str, ...] = ()  # as the fused recording's metadata lists them


def read_fused(path: Path) -> FusedRecording:
    out = FusedRecording(
        sensors=tuple(filter(None, read_metadata(path).get("sensors", "").split(",")))
    )
    stats = ReadStats()
    for rec in read_recording(path, stats=stats):
        try:
            msg = message_from_envelope(decode(rec.parts))
        except ProtocolError as exc:
            out.bad_messages += 1
            log.warning("%s: dropped a bad message: %s", path, exc)
            continue
        if isinstance(msg, SkeletonMessage):
            out.skeletons[msg.method][msg.seq] = msg
        elif isinstance(msg, FrameMessage):
            out.frames[(msg.sensor, msg.seq)] = msg
        elif isinstance(msg, TruthMessage):
            out.truths[(msg.sensor, msg.seq)] = msg
        elif isinstance(msg, FrameSetEvaluation):
            out.evaluations[msg.seq] = msg
    out.bad_messages += stats.bad_messages
    return out


@dataclass(frozen=True)
class Aligned:
    """Everything the report and the plots need, as arrays over the T frame sets."""

    seqs: list[int]
    times_s: FloatArray
    sensors: tuple[str, ...]
    methods: dict[str, MethodSeries]
    ideal_m: FloatArray
    source: npt.NDArray[np.int16]  # (T, J) unified's source sensor index
    weights: FloatArray  # (T, J, C)


def _set_truth(fused: FusedRecording, msg: SkeletonMessage) -> FloatArray | None:
    truths = [fused.truths.get((f.sensor, f.seq)) for f in msg.fused]
    found = [t.joints_world_m for t in truths if t is not None]
    if not found or len(found) != len(truths):
        return None
    mean: FloatArray = np.mean(found, axis=0)
    return mean


def _sensor_row(
    fused: FusedRecording, msg: SkeletonMessage, sensor: str
) -> tuple[FloatArray, FloatArray | None]:
    j = KINECT_V1.num_joints
    for f in msg.fused:
        if f.sensor != sensor:
            continue
        frame = fused.frames.get((f.sensor, f.seq))
        truth = fused.truths.get((f.sensor, f.seq))
        t = truth.joints_world_m if truth is not None else None
        if frame is None or not frame.skeleton_valid:
            return np.full((j, 3), np.nan), t
        world = transform_points(
            frame.calibration.world_from_sensor, frame.joints_m.astype(np.float64)
        )
        return world, t
    return np.full((j, 3), np.nan), None


def _stack_truth(rows: list[FloatArray | None]) -> FloatArray | None:
    if all(r is None for r in rows):
        return None
    j = KINECT_V1.num_joints
    return np.stack([r if r is not None else np.full((j, 3), np.nan) for r in rows])


def _all_sensors(fused: FusedRecording) -> tuple[str, ...]:
    """Every sensor that took part in any set, in order of first appearance."""
    names = list(fused.sensors)
    for msg in fused.skeletons[UNIFIED].values():
        names.extend(n for n in msg.skeleton.sensors if n not in names)
    return tuple(names)


def align(fused: FusedRecording) -> Aligned:
    if UNIFIED not in fused.skeletons:
        raise ValueError("no skeleton.unified messages: is this the output of kinectd fuse?")
    unified = fused.skeletons[UNIFIED]
    seqs = sorted(unified)
    sensors = _all_sensors(fused)
    set_truth = [_set_truth(fused, unified[s]) for s in seqs]
    methods: dict[str, MethodSeries] = {}
    for name, by_seq in sorted(fused.skeletons.items()):
        j = KINECT_V1.num_joints
        pos = np.stack(
            [
                by_seq[s].skeleton.positions_m if s in by_seq else np.full((j, 3), np.nan)
                for s in seqs
            ]
        )
        methods[name] = MethodSeries(pos, _stack_truth(set_truth), _bbox(fused, seqs, name))
    for sensor in sensors:
        rows = [_sensor_row(fused, unified[s], sensor) for s in seqs]
        name = SENSOR_PREFIX + sensor
        methods[name] = MethodSeries(
            np.stack([r[0] for r in rows]),
            _stack_truth([r[1] for r in rows]),
            _bbox(fused, seqs, name),
        )
    last_eval = fused.evaluations.get(seqs[-1])
    b = len(KINECT_V1.bones)
    ideal = (
        np.asarray(last_eval.ideal_bone_lengths_m) if last_eval is not None else np.full(b, np.nan)
    )
    if ideal.shape != (b,):
        ideal = np.full(b, np.nan)
    return Aligned(
        seqs=seqs,
        times_s=np.array([unified[s].skeleton.timestamp_us for s in seqs], dtype=np.float64) / 1e6,
        sensors=sensors,
        methods=methods,
        ideal_m=ideal,
        source=np.stack([_global_source(unified[s].skeleton, sensors) for s in seqs]),
        weights=np.stack([_global_weights(unified[s].skeleton, sensors) for s in seqs]),
    )


def _columns(skeleton: UnifiedSkeleton, sensors: Sequence[str]) -> npt.NDArray[np.intp]:
    """Index in ``sensors`` of each of the skeleton's own sensors (a set may lack some)."""
    return np.array([sensors.index(n) for n in skeleton.sensors], dtype=np.intp)


def _global_source(skeleton: UnifiedSkeleton, sensors: Sequence[str]) -> npt.NDArray[np.int16]:
    """(J,) source indices into ``sensors`` (-1 stays -1)."""
    cols = _columns(skeleton, sensors)
    src = skeleton.source.astype(np.intp)
    out = np.where(src >= 0, cols[np.clip(src, 0, None)] if cols.size else -1, -1)
    return out.astype(np.int16)


def _global_weights(skeleton: UnifiedSkeleton, sensors: Sequence[str]) -> FloatArray:
    """(J, C) weights over all of ``sensors`` (0 for sensors absent from the set)."""
    out = np.zeros((skeleton.weights.shape[0], len(sensors)))
    out[:, _columns(skeleton, sensors)] = skeleton.weights
    return out


def _bbox(fused: FusedRecording, seqs: list[int], name: str) -> FloatArray:
    values = []
    for s in seqs:
        e = fused.evaluations.get(s)
        values.append(e.bbox_error.get(name, np.nan) if e is not None else np.nan)
    return np.asarray(values, dtype=np.float64)


def frame_time_s(times_s: FloatArray) -> float:
    steps = np.diff(times_s)
    return float(np.median(steps)) if steps.size else 1.0 / 30.0


def evaluate(path: Path) -> tuple[dict[str, Any], Aligned]:
    fused = read_fused(path)
    aligned = align(fused)
    report = build_report(aligned.methods, aligned.ideal_m, frame_time_s(aligned.times_s))
    truth_bbox = _bbox(fused, aligned.seqs, "truth")
    report["truth_bbox_error"] = (
        float(np.nanmean(truth_bbox)) if np.isfinite(truth_bbox).any() else None
    )
    report["recording"] = str(path)
    report["sensors"] = list(aligned.sensors)
    report["bad_messages"] = fused.bad_messages
    return report, aligned


def write_json(report: Mapping[str, Any], out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2, sort_keys=False, allow_nan=False) + "\n")


def write_plots(aligned: Aligned, out_dir: Path) -> list[Path]:
    """``bone_lengths.png``, ``joint_errors.png`` (only when some method has ground truth:
    an imported take has none) and ``sources.png`` in ``out_dir`` (created if needed)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    times_s = aligned.times_s - aligned.times_s[0]
    lengths = {
        n: bone_lengths_m(aligned.methods[n].positions_m)
        for n in [UNIFIED, *(SENSOR_PREFIX + s for s in aligned.sensors)]
    }
    per_joint = {
        n: per_joint_error_m(s.positions_m, s.truth_m)
        for n, s in aligned.methods.items()
        if s.truth_m is not None and not n.startswith(SENSOR_PREFIX)
    }
    sensors = list(aligned.sensors)
    joints = list(KINECT_V1.joints)
    bones = [KINECT_V1.bone_name(c) for _, c in KINECT_V1.bones]
    paths = [
        plots.plot_bone_lengths(
            times_s,
            lengths,
            aligned.ideal_m,
            bones,
            out_dir / "bone_lengths.png",
            sensor_names=sensors,
        )
    ]
    if per_joint:
        paths.append(
            plots.plot_joint_errors(
                per_joint, joints, out_dir / "joint_errors.png", sensor_names=sensors
            )
        )
    paths.append(
        plots.plot_sources(
            times_s, aligned.source, sensors, joints, out_dir / "sources.png", aligned.weights
        )
    )
    return paths


def html_plots(aligned: Aligned) -> list[PlotImage]:
    """The plots of :func:`write_plots` as PNG bytes, for the HTML page."""
    # The plot functions write files; a private folder keeps them out of the user's way.
    with tempfile.TemporaryDirectory(prefix="kinectd-html-") as tmp:
        return [PlotImage(p.stem, p.read_bytes()) for p in write_plots(aligned, Path(tmp))]


def write_html(report: Mapping[str, Any], aligned: Aligned, out: Path) -> None:
    """The report and its plots as one self-contained HTML page (built before writing)."""
    page = render_html(report, html_plots(aligned))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page, encoding="utf-8")


def _cell(value: object, scale: float, digits: int) -> str:
    return f"{value * scale:.{digits}f}" if isinstance(value, float) else "-"


def format_table(report: Mapping[str, Any]) -> str:
    """A plain-text table of the report's headline numbers, one row per method."""
    lines = [
        f"{report['frames']} frame sets, sensors {', '.join(report.get('sensors', []))}",
        f"{'method':<22} {'MPJPE cm':>9} {'p95 cm':>7} {'swaps %':>8} {'bone dev mm':>12} "
        f"{'jitter m/s2':>12} {'bbox %':>7}",
    ]
    for name, m in report["methods"].items():
        label = f"{name} ({m['sensor']})" if "sensor" in m else name
        lines.append(
            f"{label:<22} {_cell(m.get('mpjpe_m'), 100, 2):>9} "
            f"{_cell(m.get('mpjpe_p95_m'), 100, 2):>7} {_cell(m.get('lr_swap_rate'), 100, 1):>8} "
            f"{_cell(m.get('bone_length_abs_dev_mean_m'), 1000, 1):>12} "
            f"{_cell(m.get('jitter_m_s2'), 1, 1):>12} {_cell(m.get('bbox_error'), 100, 2):>7}"
        )
    return "\n".join(lines) + "\n"
