"""Compact frames joined back to their images (protocol 1.3).

A capture process publishes a capture's ``depth.<sensor>`` and ``rgb.<sensor>`` messages
before its compact ``frame.<sensor>``, on one socket, so every subscriber (and every
recording of it) sees a frame's images before the frame. :class:`FrameJoiner` keeps the
images it was given until their frame comes and returns the frame with them; a frame of an
older capture (images inside ``frame.<sensor>``) passes through unchanged, and a frame whose
images were not published (a lower image rate) comes without them.

Pure: no sockets, no clock. Its memory is bounded: it keeps the images of at most
:data:`MAX_PENDING` captures per topic and forgets those of captures older than the newest
frame of their sensor (that frame's images were published before it, or never).
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from collections.abc import Callable

from kinectd.protocol.codec import Envelope, ProtocolError
from kinectd.protocol.images import (
    DepthMessage,
    ImageMessage,
    RgbMessage,
    image_from_envelope,
    is_image_topic,
)
from kinectd.protocol.messages import FrameMessage, frame_from_envelope

MAX_PENDING = 8


def with_images(
    frame: FrameMessage, depth: DepthMessage | None, rgb: RgbMessage | None
) -> FrameMessage:
    """``frame`` with the images of the same capture; ProtocolError naming the topic when an
    image is not this frame's (sensor, seq) or not of the size its calibration says."""
    changes: dict[str, object] = {}
    cal = frame.calibration
    if depth is not None:
        _check(frame, depth, (cal.depth.height_px, cal.depth.width_px))
        changes["depth_mm"] = depth.depth_mm
        changes["player_index"] = depth.player_index
    if rgb is not None:
        _check(frame, rgb, (cal.rgb.height_px, cal.rgb.width_px, 3))
        changes["rgb"] = rgb.rgb
    return dataclasses.replace(frame, **changes) if changes else frame  # type: ignore[arg-type]


def _check(frame: FrameMessage, image: ImageMessage, shape: tuple[int, ...]) -> None:
    if (image.sensor, image.seq) != (frame.sensor, frame.seq):
        raise ProtocolError(
            f"{image.topic}: seq {image.seq} joined to frame.{frame.sensor} seq {frame.seq}"
        )
    got = image.depth_mm.shape if isinstance(image, DepthMessage) else image.rgb.shape
    if got != shape:
        raise ProtocolError(
            f"{image.topic}: image of shape {got}, but frame.{frame.sensor}'s calibration "
            f"says {shape}"
        )


class FrameJoiner:
    """Joins ``frame.*`` envelopes to the ``depth.*`` / ``rgb.*`` envelopes before them.

    ``on_bad_image`` gets the ProtocolError of an image that does not fit its frame (another
    size than the frame's calibration): the image is dropped, the frame goes on without it.
    Without one, such an error is raised from :meth:`join` (the frame is then lost too).
    """

    def __init__(self, on_bad_image: Callable[[ProtocolError], None] | None = None) -> None:
        self._pending: dict[str, OrderedDict[int, ImageMessage]] = {}
        self._on_bad_image = on_bad_image
        self.joined = 0  # images that went into a frame
        self.unmatched = 0  # images forgotten without their frame (it was lost or dropped)

    def push(self, env: Envelope) -> FrameMessage | None:
        """The frame (with its images) for a ``frame.*`` envelope; None after storing an
        image. ProtocolError for a bad message of either kind (nothing is stored then)."""
        if is_image_topic(env.topic):
            self.add_image(image_from_envelope(env))
            return None
        return self.join(frame_from_envelope(env))

    def add_image(self, image: ImageMessage) -> None:
        queue = self._pending.setdefault(image.topic, OrderedDict())
        queue[image.seq] = image
        while len(queue) > MAX_PENDING:
            queue.popitem(last=False)
            self.unmatched += 1

    def join(self, frame: FrameMessage) -> FrameMessage:
        depth = self._take(f"depth.{frame.sensor}", frame.seq)
        rgb = self._take(f"rgb.{frame.sensor}", frame.seq)
        for image in (depth, rgb):
            if image is None:
                continue
            try:
                frame = with_images(
                    frame,
                    image if isinstance(image, DepthMessage) else None,
                    image if isinstance(image, RgbMessage) else None,
                )
            except ProtocolError as exc:
                if self._on_bad_image is None:
                    raise
                self._on_bad_image(exc)
                continue
            self.joined += 1
        return frame

    def _take(self, topic: str, seq: int) -> ImageMessage | None:
        queue = self._pending.get(topic)
        if not queue:
            return None
        image = queue.pop(seq, None)
        # Older captures' images will find no frame any more (it came before them, or never).
        for old in [s for s in queue if s < seq]:
            del queue[old]
            self.unmatched += 1
        return image
