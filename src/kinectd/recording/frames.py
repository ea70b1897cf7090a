"""A recording's frames with their images: ``frame.<sensor>`` joined to the
``depth.<sensor>`` / ``rgb.<sensor>`` messages that ``kinectd record --frames`` wrote
(protocol 1.3); a recording of older captures has the images inside its frames already.
For the readers that need images (view, calibrate, icp)."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.images import IMAGE_PREFIXES
from kinectd.protocol.joining import FrameJoiner
from kinectd.protocol.messages import FRAME_PREFIX, FrameMessage
from kinectd.recording.mcap_file import ReadStats, read_recording

log = logging.getLogger(__name__)


def recorded_frames(
    path: Path, *, images: bool = True, stats: ReadStats | None = None
) -> Iterator[FrameMessage]:
    """The frames of ``path`` in file order (``images``: joined to their images); a bad
    message is logged, counted in ``stats.bad_messages`` and skipped."""
    counts = stats if stats is not None else ReadStats()

    def bad(exc: ProtocolError) -> None:
        counts.bad_messages += 1
        log.warning("%s: dropped a bad message: %s", path, exc)

    joiner = FrameJoiner(on_bad_image=bad)
    topics = [FRAME_PREFIX, *IMAGE_PREFIXES] if images else [FRAME_PREFIX]
    for rec in read_recording(path, topics=topics, stats=counts):
        try:
            frame = joiner.push(decode(rec.parts))
        except ProtocolError as exc:
            bad(exc)
            continue
        if frame is not None:
            yield frame
