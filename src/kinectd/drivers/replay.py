"""``replay`` driver: one sensor's frames from a recording, at the recorded pace (or ``rate``
times it) or at once, optionally looped (the default driver of tests and the demo).

A recording of protocol 1.3 captures holds compact ``frame.<sensor>`` messages and, when
recorded with ``kinectd record --frames``, the images on ``depth.<sensor>`` /
``rgb.<sensor>``: they are joined back to their frames (kinectd.protocol.joining), so the
replaying capture process recomputes the features from the same images. Older recordings
carry the images inside the frames.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

from kinectd.clock import Clock, SystemClock
from kinectd.drivers.base import Capabilities, DriverError, DriverFrame, Pacing
from kinectd.drivers.paced import Anchor, Lap, PacedDriver
from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.images import depth_topic, rgb_topic
from kinectd.protocol.joining import FrameJoiner
from kinectd.protocol.messages import FRAME_PREFIX, FrameMessage, frame_topic
from kinectd.recording.mcap_file import (
    CheckedChunks,
    read_metadata,
    read_recording,
    summarize,
)

log = logging.getLogger(__name__)

FRAME_PERIOD_NS = 33_333_333  # a Kinect v1's 30 fps
DEVICE_WRAP_US = 2**32  # device_ts_us is a 32-bit counter


@dataclass(frozen=True)
class ReplayTiming:
    """How a sensor's recording plays: ``rate`` times the recorded pace; ``origin_ns``, the
    recorded stamp that plays at the epoch (None: the file's first frame); ``lap_ns``, the
    recorded length of a lap when looped (None: the file's ``seconds`` metadata, if any).
    A session split into one file per sensor gives every file the same origin and lap."""

    rate: float = 1.0
    origin_ns: int | None = None
    lap_ns: int | None = None


def paced_ns(recorded_ns: int, origin_ns: int, rate: float) -> int:
    """The stream time of a frame recorded at ``recorded_ns`` played ``rate`` times as fast
    (``origin_ns`` stays where it is)."""
    return origin_ns + round((recorded_ns - origin_ns) / rate)


def driver_frame(msg: FrameMessage) -> DriverFrame:
    """What the sensor delivered, without what the capture process added (stamps, pose)."""
    return DriverFrame(
        device_ts_us=msg.device_ts_us,
        frame_index=msg.frame_index,
        depth_mm=msg.depth_mm,
        rgb=msg.rgb,
        joints_m=msg.joints_m,
        states=msg.states,
        skeleton_valid=msg.skeleton_valid,
        player_index=msg.player_index,
        features=msg.features,
        body_id=msg.body_id,
        other_bodies=msg.other_bodies,
    )


class ReplayDriver(PacedDriver):
    """Plays ``frame.<sensor>`` of ``path``; frames stamped by their recorded host time."""

    def __init__(
        self,
        path: Path,
        sensor: str,
        *,
        pacing: Pacing = Pacing.REALTIME,
        loop: bool = False,
        clock: Clock | None = None,
        epoch_ns: int | None = None,
        timing: ReplayTiming = ReplayTiming(),
    ) -> None:
        """``epoch_ns``: the clock time at which the recording's first frame (of any sensor)
        plays, shared by the processes replaying its other sensors (``timing``: a shared time
        origin and lap length for a session in several files, and the playback rate)."""
        if not math.isfinite(timing.rate) or timing.rate <= 0:
            raise DriverError(f"replay rate {timing.rate!r}: expected a number > 0")
        self._path = path
        self._topic = frame_topic(sensor)
        self._rate = timing.rate
        self._topics = (self._topic, depth_topic(sensor), rgb_topic(sensor))
        self.bad_messages = 0
        self._checked = CheckedChunks()  # a looped lap re-reads bytes whose CRC passed
        first = self._first_frame()
        self._first_device_us = first.device_ts_us
        self._origin_ns = (
            timing.origin_ns if timing.origin_ns is not None else self._first_stamp_ns()
        )
        take_ns = timing.lap_ns if timing.lap_ns is not None else self._take_ns()
        capabilities = Capabilities(
            depth=first.depth_mm is not None,
            rgb=first.rgb is not None,
            skeleton=first.joints_m is not None,
        )
        anchor = (
            None
            if epoch_ns is None
            else Anchor(
                epoch_ns,
                self._origin_ns,
                lap_ns=None if take_ns is None else round(take_ns / self._rate),
            )
        )
        super().__init__(
            capabilities,
            pacing=pacing,
            loop=loop,
            clock=clock or SystemClock(),
            anchor=anchor,
            period_ns=round(FRAME_PERIOD_NS / self._rate),
        )

    def _take_ns(self) -> int | None:
        """The take's length from its metadata (``seconds``, as ``kinectd simulate`` writes
        it): every sensor of the take loops on it, so their laps stay together."""
        seconds = read_metadata(self._path).get("seconds")
        try:
            value = float(seconds) if seconds is not None else None
        except ValueError:
            value = None
        if value is None or not math.isfinite(value) or value <= 0:
            return None
        return round(value * 1e9)

    def _first_stamp_ns(self) -> int:
        """Log time of the recording's first frame of any sensor: the take's time origin."""
        for rec in read_recording(self._path, topics=[FRAME_PREFIX]):
            return rec.log_time_ns
        return 0

    def _first_frame(self) -> FrameMessage:
        for _, msg in self._messages():
            return msg
        sensors = sorted(
            t.topic[len(FRAME_PREFIX) :]
            for t in summarize(self._path).topics
            if t.topic.startswith(FRAME_PREFIX)
        )
        raise DriverError(
            f"{self._path}: no {self._topic} messages; the recording's sensors: "
            f"{', '.join(sensors) or 'none'}"
        )

    def _messages(self) -> Iterator[tuple[int, FrameMessage]]:
        joiner = FrameJoiner(on_bad_image=self._bad)
        for rec in read_recording(self._path, topics=self._topics, checked=self._checked):
            if rec.topic not in self._topics:
                continue  # "frame.k1" also prefixes "frame.k10"
            try:
                frame = joiner.push(decode(rec.parts))
            except ProtocolError as exc:
                self._bad(exc)
                continue
            if frame is not None:
                yield rec.log_time_ns, frame

    def _bad(self, exc: ProtocolError) -> None:
        self.bad_messages += 1
        log.warning("%s: dropped a bad message: %s", self._path, exc)

    def _lap(self, lap_number: int) -> Lap:
        device_origin_us = self._first_device_us
        for t_ns, msg in self._messages():
            frame = driver_frame(msg)
            if self._rate != 1.0:
                # The device clock runs as fast as the host's played one (the fusion checks
                # each sensor's device clock against its host stamps).
                elapsed_us = (frame.device_ts_us - device_origin_us) % DEVICE_WRAP_US
                device_us = (device_origin_us + round(elapsed_us / self._rate)) % DEVICE_WRAP_US
                frame = replace(frame, device_ts_us=device_us)
            yield paced_ns(t_ns, self._origin_ns, self._rate), frame
