"""``kinectd view --live``: the running pipeline's frame sets, logged as they are fused.

One subscriber takes the capture processes' ``frame.<sensor>`` messages and the fusion
worker's ``skeleton.unified``. The captures of the last second are kept per sensor; each
unified skeleton is drawn with the captures it names (``fused``: sensor and seq), so what
is shown is exactly what the fusion fused. A skeleton and its captures come over different
connections, so a skeleton can overtake them: it waits for them (at most
``MAX_WAITING`` skeletons, or until the bus goes quiet). Without a fusion worker nothing
is drawn.
"""

from __future__ import annotations

import logging
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field

from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.images import IMAGE_PREFIXES
from kinectd.protocol.joining import FrameJoiner
from kinectd.protocol.messages import (
    FRAME_PREFIX,
    UNIFIED_TOPIC,
    FrameMessage,
    SkeletonMessage,
    skeleton_from_envelope,
)
from kinectd.transport import Subscriber
from kinectd.viewer.rerun_log import SceneLogger
from kinectd.viewer.scene import SceneParams, frame_set_scene

log = logging.getLogger(__name__)

# The images come on their own topics (protocol 1.3): subscribing makes the captures send
# them (at their depth_rate_hz / rgb_rate_hz); they are joined to their frames here.
TOPICS = (FRAME_PREFIX, UNIFIED_TOPIC, *IMAGE_PREFIXES)
KEPT_FRAMES_PER_SENSOR = 30  # one second at 30 Hz: a skeleton comes well within that
POLL_S = 0.2
MAX_WAITING = 8  # skeletons waiting for their captures: ~0.25 s at 30 Hz


@dataclass
class LiveStats:
    frames: int = 0
    skeletons: int = 0
    logged: int = 0
    bad_messages: int = 0
    missing_captures: int = 0  # named by a skeleton but no longer (or never) kept


@dataclass
class LiveViewer:
    """Pairs skeletons with their captures and logs every ``every``-th frame set."""

    logger: SceneLogger
    sensors: tuple[str, ...]  # the configured sensors: their colours
    every: int = 1
    params: SceneParams = field(default_factory=SceneParams)
    stats: LiveStats = field(default_factory=LiveStats)
    _kept: dict[str, OrderedDict[int, FrameMessage]] = field(default_factory=dict)
    _waiting: deque[SkeletonMessage] = field(default_factory=deque)
    _t0_ns: int | None = None
    _joiner: FrameJoiner = field(default_factory=FrameJoiner)

    def on_frame(self, frame: FrameMessage) -> None:
        self.stats.frames += 1
        kept = self._kept.setdefault(frame.sensor, OrderedDict())
        kept[frame.seq] = frame
        while len(kept) > KEPT_FRAMES_PER_SENSOR:
            kept.popitem(last=False)
        self._release()

    def on_skeleton(self, msg: SkeletonMessage) -> None:
        self.stats.skeletons += 1
        if (self.stats.skeletons - 1) % self.every:
            return
        self._waiting.append(msg)
        self._release()

    def flush(self) -> None:
        """Log the waiting skeletons with whatever captures came (the bus went quiet)."""
        while self._waiting:
            self._log(self._waiting.popleft())

    def _has_captures(self, msg: SkeletonMessage) -> bool:
        return all(f.seq in self._kept.get(f.sensor, {}) for f in msg.fused)

    def _release(self) -> None:
        """Log waiting skeletons in order while the oldest has its captures (or too many
        wait)."""
        while self._waiting and (
            self._has_captures(self._waiting[0]) or len(self._waiting) > MAX_WAITING
        ):
            self._log(self._waiting.popleft())

    def _log(self, msg: SkeletonMessage) -> None:
        frames = []
        for f in msg.fused:
            frame = self._kept.get(f.sensor, OrderedDict()).get(f.seq)
            if frame is None:
                self.stats.missing_captures += 1
            else:
                frames.append(frame)
        self._t0_ns = msg.host_ts_ns if self._t0_ns is None else self._t0_ns
        time_s = (msg.host_ts_ns - self._t0_ns) / 1e9
        self.logger.log(
            frame_set_scene(msg.seq, time_s, frames, msg.skeleton, self.sensors, self.params)
        )
        self.stats.logged += 1

    def on_parts(self, parts: list[bytes]) -> None:
        """One message off the bus; a bad one is counted and dropped."""
        try:
            env = decode(parts)
            if env.topic.startswith((FRAME_PREFIX, *IMAGE_PREFIXES)):
                frame = self._joiner.push(env)
                if frame is not None:
                    self.on_frame(frame)
            elif env.topic == UNIFIED_TOPIC:
                self.on_skeleton(skeleton_from_envelope(env))
        except ProtocolError as exc:
            self.stats.bad_messages += 1
            log.warning("dropped a bad message: %s", exc)


def run_live(
    subscriber: Subscriber, viewer: LiveViewer, should_stop: Callable[[], bool]
) -> LiveStats:
    """Log what ``subscriber`` (subscribed to :data:`TOPICS`) receives until ``should_stop``."""
    while not should_stop():
        parts = subscriber.recv(POLL_S)
        if parts is None:
            viewer.flush()
        else:
            viewer.on_parts(parts)
    viewer.flush()
    return viewer.stats
