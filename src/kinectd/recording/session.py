"""One session in several recordings: which file holds which sensor, and whether they belong
together.

The demo and split simulations write one file per sensor (``input.<sensor>.mcap``); a studio
may record each capture host on its own. ``kinectd fuse``, ``info`` and ``replay`` take such
files together when they are one session: every sensor in one file only, the take's
parameters (the simulator's metadata) the same where the files state them, and their frames'
spans overlapping (files recorded at different times on one host do not).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from kinectd.protocol.messages import FRAME_PREFIX
from kinectd.recording.mcap_file import RecordingError, RecordingSummary, summarize
from kinectd.sync.matcher import DEFAULT_FRAME_PERIOD_NS

# Metadata that names the take (kinectd simulate writes them); files stating different values
# are different takes.
SESSION_KEYS = ("motion", "seed", "seconds", "start_s", "actor_offset_m")


class SessionError(RecordingError):
    """Recordings given together that are not one session (a sensor in two files, another
    take, no common time); the text names the files."""


@dataclass(frozen=True)
class SessionFile:
    """A recording's part of a session: its sensors (``frame.<sensor>`` topics) and when."""

    path: Path
    sensors: tuple[str, ...]
    start_ns: int | None  # first frame's log time (None: no frames)
    end_ns: int | None
    metadata: dict[str, str]


def session_file(summary: RecordingSummary) -> SessionFile:
    """The sensors and frame span of a summarized recording (in the order its metadata
    lists them, else by name)."""
    frames = [t for t in summary.topics if t.topic.startswith(FRAME_PREFIX)]
    found = {t.topic[len(FRAME_PREFIX) :] for t in frames}
    listed = [n for n in summary.metadata.get("sensors", "").split(",") if n in found]
    sensors = (*listed, *sorted(found - set(listed)))
    start = min((t.first_log_time_ns for t in frames), default=None)
    end = max((t.last_log_time_ns for t in frames), default=None)
    return SessionFile(summary.path, sensors, start, end, summary.metadata)


def read_session_file(path: Path) -> SessionFile:
    """:func:`session_file` of ``path`` (RecordingError naming a missing file)."""
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    return session_file(summarize(path))


def session_problems(files: Sequence[SessionFile]) -> list[str]:
    """Why ``files`` are not one session, one line per reason naming the files ([] when they
    are). Files without frames are left out (a session's skeleton recording, say)."""
    with_frames = [f for f in files if f.sensors]
    problems: list[str] = []
    owner: dict[str, Path] = {}
    for f in with_frames:
        for sensor in f.sensors:
            if sensor in owner:
                problems.append(f"sensor {sensor} is in both {owner[sensor]} and {f.path}")
            else:
                owner[sensor] = f.path
    for key in SESSION_KEYS:
        stated = [(f.path, f.metadata[key]) for f in with_frames if key in f.metadata]
        if len({value for _, value in stated}) > 1:
            values = ", ".join(f"{path}: {value}" for path, value in stated)
            problems.append(f"not one take: their {key} differ ({values})")
    problems += _overlap_problems(with_frames)
    return problems


def _overlap_problems(files: Sequence[SessionFile]) -> list[str]:
    spans = [(f.path, f.start_ns, f.end_ns) for f in files]
    known = [(p, s, e) for p, s, e in spans if s is not None and e is not None]
    if len(known) < 2:
        return []
    latest_start = max(known, key=lambda span: span[1])
    earliest_end = min(known, key=lambda span: span[2])
    if latest_start[1] <= earliest_end[2]:
        return []
    return [
        f"not one session: the frames of {earliest_end[0]} end before those of "
        f"{latest_start[0]} begin ({(latest_start[1] - earliest_end[2]) / 1e9:.1f} s apart)"
    ]


def sensor_files(files: Sequence[SessionFile]) -> dict[str, Path]:
    """Sensor -> the file holding it, in the order given; SessionError (naming the files)
    when they are not one session, RecordingError naming a file without frames."""
    for f in files:
        if not f.sensors:
            raise RecordingError(f"{f.path}: no frame.<sensor> messages (no sensor to replay)")
    problems = session_problems(files)
    if problems:
        raise SessionError("; ".join(problems))
    return {sensor: f.path for f in files for sensor in f.sensors}


def session_origin_ns(files: Sequence[SessionFile]) -> int:
    """The session's first frame's log time (files with frames only)."""
    starts = [f.start_ns for f in files if f.start_ns is not None]
    if not starts:
        raise RecordingError("no frame.<sensor> messages in any recording")
    return min(starts)


def session_lap_ns(files: Sequence[SessionFile]) -> int:
    """A lap of the session: the take's ``seconds`` when every file states the same, else
    its frames' span plus one frame period."""
    seconds = {f.metadata.get("seconds") for f in files}
    if len(seconds) == 1:
        value = _positive_float(seconds.pop())
        if value is not None:
            return round(value * 1e9)
    starts = [f.start_ns for f in files if f.start_ns is not None]
    ends = [f.end_ns for f in files if f.end_ns is not None]
    return max(ends) - min(starts) + DEFAULT_FRAME_PERIOD_NS


def _positive_float(text: str | None) -> float | None:
    try:
        value = float(text) if text is not None else None
    except ValueError:
        return None
    return value if value is not None and math.isfinite(value) and value > 0 else None
