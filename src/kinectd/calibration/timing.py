"""Putting several sensors' skeleton streams on one timeline, for calibration.

Frame sets pair frames up to half a period apart, and each sensor's stamps carry its own
latency: for a person walking around the rig, a consistent time offset between two sensors
displaces one view along the walk, which a rigid fit takes for a rotation about the centre
(at 1 m/s on a 1 m circle, 20 ms cost ~1°). So each sensor's skeletons are resampled
(linear interpolation between its neighbouring frames) at the reference sensor's frame
times, optionally shifted by a known latency difference. (A search for the shift by the
residual of a rigid fit was tried: under Kinect noise the residual is too flat in the shift
to find a few milliseconds.)

Host stamps carry each sensor's own USB latency (15-30 ms in the simulator; a few ms between
real sensors), so two sensors' stamps for one instant differ by their latencies' difference.
Nothing in one sensor's stamps tells its latency, but hardware-synced sensors expose at the
same instants: :func:`frame_locked_offsets_ns` finds, for each, the shift (within half a frame
period) that puts its frames on the reference's frame grid (:class:`TimeAlignment`). On
simulated Azure-profile rigs (``bench/calibration.py --profiles``) it takes the median
position error from 3.2 to 2.8 cm and the rotation error from 0.74 to 0.67 deg
(docs/calibration.md).

Pure numpy. Shapes: T frames of a track, N resampled times, J joints, C sensors.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np
import numpy.typing as npt

from kinectd.skeleton.states import TrackingState

FloatArray = npt.NDArray[np.float64]


SYNC_METADATA_KEY = "sync"
"""A recording's metadata key naming how its sensors' clocks ran: ``hardware`` (exposures
synced: the simulator's Azure profile, ``import ... --hardware-sync``) or ``free``."""
HARDWARE_SYNC = "hardware"
FREE_RUNNING = "free"


class TimeAlignment(Enum):
    """How the sensors' stamps are put on one timeline (``calibrate skeleton --sync``)."""

    STAMPS = "stamps"  # the stamps (plus any known offset) are taken as simultaneous
    FRAME_LOCKED = "frame-locked"  # hardware-synced: frames are moved onto the reference's


@dataclass(frozen=True)
class Track:
    """One sensor's skeletons: (T,) stamps (ns, increasing), (T, J, 3) joints, (T, J) states."""

    times_ns: npt.NDArray[np.int64]
    joints_m: FloatArray
    states: npt.NDArray[np.uint8]


def resample(
    track: Track, times_ns: npt.NDArray[np.int64], max_gap_ns: int = 70_000_000
) -> tuple[FloatArray, npt.NDArray[np.uint8]]:
    """(N, J, 3) joints and (N, J) states of ``track`` at ``times_ns``: linear between the two
    neighbouring frames (state: the lower of theirs); NaN / not tracked where the neighbours
    are further apart than ``max_gap_ns`` or the time is outside the track."""
    t = track.times_ns
    i = np.searchsorted(t, times_ns, side="right") - 1
    if len(t) >= 2:
        # The last frame's own time interpolates (weight 1) to that frame, not off the end.
        i = np.where(times_ns == t[-1], len(t) - 2, i)
    ok = (i >= 0) & (i < len(t) - 1)
    i = np.clip(i, 0, max(len(t) - 2, 0))
    if len(t) < 2:
        ok[:] = False
        i[:] = 0
    gap = t[np.minimum(i + 1, len(t) - 1)] - t[i]
    ok &= (gap > 0) & (gap <= max_gap_ns)
    w = np.where(ok, (times_ns - t[i]) / np.where(gap > 0, gap, 1), 0.0)[:, None, None]
    j0, j1 = track.joints_m[i], track.joints_m[np.minimum(i + 1, len(t) - 1)]
    joints = np.where(ok[:, None, None], j0 * (1 - w) + j1 * w, np.nan)
    states = np.minimum(track.states[i], track.states[np.minimum(i + 1, len(t) - 1)])
    states = np.where(ok[:, None], states, TrackingState.NOT_TRACKED).astype(np.uint8)
    return joints, states


def common_timeline(
    tracks: Sequence[Track], reference: int = 0, offsets_ns: Sequence[int] | None = None
) -> tuple[FloatArray, npt.NDArray[np.uint8]]:
    """(T, C, J, 3) joints and (T, C, J) states at the reference's frame times; sensor c is
    read at those times + ``offsets_ns[c]`` (its latency minus the reference's, when known;
    default 0: the stamps are taken as simultaneous)."""
    ref = tracks[reference]
    offsets = list(offsets_ns) if offsets_ns is not None else [0] * len(tracks)
    joints, states = [], []
    for c, track in enumerate(tracks):
        if c == reference:
            joints.append(ref.joints_m)
            states.append(ref.states)
            continue
        j, s = resample(track, ref.times_ns + offsets[c])
        joints.append(j)
        states.append(s)
    return np.stack(joints, axis=1), np.stack(states, axis=1)


def frame_grid_ns(times_ns: npt.NDArray[np.int64]) -> tuple[float, float] | None:
    """A track's frame grid: (time of frame 0, period), both ns, the least-squares line
    through its stamps against their frame numbers (a dropped frame skips a number), so stamp
    jitter averages out over the take instead of adding up; None with fewer than 2 frames."""
    t = times_ns.astype(np.float64)
    steps = np.diff(t)
    steps = steps[steps > 0]
    if len(t) < 2 or not len(steps):
        return None
    rough = float(np.median(steps))
    # Numbered step by step: a numbering from the first stamp would slip a frame over a long
    # take for a rough period a fraction of a percent off.
    frame = np.concatenate([[0.0], np.cumsum(np.maximum(np.rint(np.diff(t) / rough), 0.0))])
    if frame[-1] <= 0:
        return None
    period, origin = np.polyfit(frame, t, 1)
    return float(origin), float(period)


def frame_locked_offsets_ns(
    tracks: Sequence[Track], reference: int = 0, offsets_ns: Sequence[int] | None = None
) -> list[int]:
    """Per track, the read offset (as :func:`common_timeline` takes it) that puts its frames
    on the reference's frame grid, for sensors that expose together (hardware sync).

    Each track is first moved by ``offsets_ns`` (a known coarse offset, default 0); what is
    left of its stamps' lag behind the reference's grid (:func:`frame_grid_ns`), wrapped into
    half a frame period either side, is its latency difference: the circular mean over its
    frames (stamp jitter averages out). A track too short to tell keeps its coarse offset.
    """
    coarse = list(offsets_ns) if offsets_ns is not None else [0] * len(tracks)
    grid = frame_grid_ns(tracks[reference].times_ns)
    out = []
    for c, track in enumerate(tracks):
        if c == reference or grid is None or len(track.times_ns) < 2:
            out.append(coarse[c])
            continue
        origin, period = grid
        angle = 2 * np.pi * ((track.times_ns - coarse[c]).astype(np.float64) - origin) / period
        mean = np.arctan2(np.sin(angle).mean(), np.cos(angle).mean())
        out.append(coarse[c] + round(float(mean) * period / (2 * np.pi)))
    return out
