"""``kinectd export --csv / --c3d``: a fused recording's skeletons as a CSV table or a C3D file.

Reads only the ``skeleton.<method>`` messages of a recording written by ``kinectd fuse`` (the
captures and truths beside them are not decoded), lines them up by ``seq``
(:func:`kinectd.export.table.skeleton_track`) and hands them to the pure writers of
:mod:`kinectd.export.table` and :mod:`kinectd.export.c3d`. Formats in docs/export.md.
"""

from __future__ import annotations

import csv
import logging
from dataclasses import dataclass
from pathlib import Path

from kinectd.errors import KinectdError
from kinectd.export import c3d
from kinectd.export.table import CSV_COLUMNS, SkeletonTrack, frame_rows, skeleton_track
from kinectd.fusion.types import UnifiedSkeleton
from kinectd.progress import Progress, Ticker
from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.messages import SkeletonMessage, message_from_envelope
from kinectd.recording.mcap_file import ReadStats, read_metadata, read_recording
from kinectd.skeleton.topology import KINECT_V1

log = logging.getLogger(__name__)

SKELETON_PREFIX = "skeleton."


class ExportError(KinectdError, ValueError):
    """The recording has nothing to export (the message names the file and what is missing)."""


@dataclass(frozen=True)
class TableExport:
    """What an export wrote: ``skeletons`` fused skeletons as ``frames`` frames (a C3D file
    has a frame of invalid points for each lost frame set) at ``rate_hz``."""

    skeletons: int
    frames: int
    rate_hz: float | None = None


def _skeletons(
    fused: Path, prefix: str
) -> tuple[dict[str, list[tuple[int, UnifiedSkeleton]]], int]:
    found: dict[str, list[tuple[int, UnifiedSkeleton]]] = {}
    stats = ReadStats()
    bad = 0
    for rec in read_recording(fused, topics=[prefix], stats=stats):
        try:
            msg = message_from_envelope(decode(rec.parts))
        except ProtocolError as exc:
            bad += 1
            log.warning("%s: dropped a bad message: %s", fused, exc)
            continue
        if isinstance(msg, SkeletonMessage):
            found.setdefault(msg.method, []).append((msg.seq, msg.skeleton))
    return found, bad + stats.bad_messages


def read_track(fused: Path, method: str = "unified") -> SkeletonTrack:
    """The ``skeleton.<method>`` skeletons of a fused recording, in seq order.

    Raises ExportError naming the file and the methods it has when it has none of these.
    """
    found, bad = _skeletons(fused, f"{SKELETON_PREFIX}{method}")
    if bad:
        log.warning("%s: %d bad messages skipped", fused, bad)
    skeletons = found.get(method)
    if not skeletons:
        methods = sorted(_skeletons(fused, SKELETON_PREFIX)[0])
        have = f"it has {', '.join(methods)}" if methods else "it has no skeletons"
        raise ExportError(
            f"{fused}: no skeleton.{method} messages ({have}); is it a kinectd fuse output?"
        )
    sensors = tuple(filter(None, read_metadata(fused).get("sensors", "").split(",")))
    try:
        return skeleton_track(skeletons, sensors)
    except ValueError as exc:
        raise ExportError(f"{fused}: skeleton.{method}: {exc}") from exc


def check_outputs(fused: Path, csv_out: Path | None, c3d_out: Path | None) -> None:
    """Raise before anything is written if an output cannot be: the input itself as an
    output, a C3D name not ending in .c3d, or ezc3d not installed."""
    for out in (csv_out, c3d_out):
        if out is not None and out.resolve() == fused.resolve():
            raise ExportError(f"{out}: is the fused recording being read; choose another name")
    if c3d_out is not None:
        c3d.check_path(c3d_out)
        c3d.require_ezc3d()


def write_csv(
    fused: Path, out: Path, method: str = "unified", progress: Progress | None = None
) -> TableExport:
    """Write the fused skeletons as CSV, one row per frame and joint (``progress``: frames)."""
    check_outputs(fused, out, None)
    track = read_track(fused, method)
    ticker = Ticker(progress, len(track), "frames")
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as stream:
        writer = csv.writer(stream, lineterminator="\n")
        writer.writerow(CSV_COLUMNS)
        for t in range(len(track)):
            writer.writerows(frame_rows(track, t, KINECT_V1.joints))
            ticker.add()
    return TableExport(len(track), len(track))


def write_c3d(
    fused: Path,
    out: Path,
    method: str = "unified",
    progress: Progress | None = None,
) -> TableExport:
    """Write the fused skeletons as a C3D file of one point per joint (``progress``: frames)."""
    check_outputs(fused, None, out)
    track = read_track(fused, method)
    ticker = Ticker(progress, len(track), "frames")
    try:
        points = c3d.c3d_points(track, KINECT_V1.joints)
    except ValueError as exc:
        raise ExportError(f"{fused}: skeleton.{method}: {exc}") from exc
    out.parent.mkdir(parents=True, exist_ok=True)
    c3d.write_c3d(points, out)
    ticker.finish()
    return TableExport(len(track), points.points_mm.shape[2], points.rate_hz)
