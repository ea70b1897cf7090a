"""``kinectd view FILE``: every frame set of a recording, logged to the 3-D viewer.

Three kinds of recording:

- fused (``kinectd fuse``): its ``skeleton.unified`` messages give the frame sets, the
  unified skeleton and the facing sensors; the fused captures it keeps have no images, so
  the depth images come from the recording it was fused from (its metadata's ``source``, or
  ``--frames``), matched by (sensor, seq); the pose of each sensor is the fused capture's
  (the one the fusion used, e.g. after ``--extrinsics-from-config``);
- recorded live (``kinectd record``): frames with images and ``skeleton.unified`` in one file;
- raw (``kinectd simulate``, imports): no skeletons; frames are matched into sets by host
  stamp as ``kinectd fuse`` matches them, and only the sensors are drawn.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from kinectd.offline.fuse import matched_sets, sensor_names
from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.messages import (
    UNIFIED_TOPIC,
    FrameMessage,
    SkeletonMessage,
    skeleton_from_envelope,
)
from kinectd.recording.frames import recorded_frames
from kinectd.recording.mcap_file import RecordingError, read_metadata, read_recording
from kinectd.validation import ParamError
from kinectd.viewer.rerun_log import SceneLogger
from kinectd.viewer.scene import FrameSetScene, SceneParams, frame_set_scene

log = logging.getLogger(__name__)

# The rate at which `kinectd fuse` matches frames into sets (FuseRequest.fps).
MATCH_FPS = 30.0


@dataclass(frozen=True)
class ViewRequest:
    recording: Path
    frames: Path | None = None  # fused recording: where its images are (default: its source)
    every: int = 1
    params: SceneParams = field(default_factory=SceneParams)

    def __post_init__(self) -> None:
        if self.every < 1:
            raise ParamError("every", "an integer >= 1", self.every)


@dataclass(frozen=True)
class ViewResult:
    frame_sets: int  # logged
    fused: bool  # the recording had unified skeletons
    images_from: Path | None  # where the depth images came from (None: raw FILE itself)
    wall_s: float


def run_view(request: ViewRequest, logger: SceneLogger) -> ViewResult:
    """Log every ``request.every``-th frame set of ``request.recording`` to ``logger``."""
    started = time.perf_counter()
    metadata = read_metadata(request.recording)  # RecordingError at once if not MCAP
    sensors = sensor_names(request.recording)
    skeletons = _unified(request.recording)
    if not skeletons:
        scenes = _raw_scenes(request, sensors)
        images: Path | None = None
    else:
        images = _image_source(request, metadata)
        fused_frames = _frames(request.recording) if images != request.recording else {}
        scenes = _fused_scenes(request, sensors, skeletons[:: request.every], images, fused_frames)
    count = 0
    for scene in scenes:
        logger.log(scene)
        count += 1
    return ViewResult(count, bool(skeletons), images, time.perf_counter() - started)


def _unified(path: Path) -> list[SkeletonMessage]:
    out = []
    for rec in read_recording(path, topics=[UNIFIED_TOPIC]):
        if rec.topic != UNIFIED_TOPIC:
            continue
        try:
            out.append(skeleton_from_envelope(decode(rec.parts)))
        except ProtocolError as exc:
            log.warning("%s: dropped a bad message: %s", path, exc)
    return out


def _frames(path: Path) -> dict[tuple[str, int], FrameMessage]:
    """A fused recording's captures (skeletons only, small), by (sensor, seq)."""
    out = {}
    for frame in _decoded_frames(path):
        out[(frame.sensor, frame.seq)] = frame
    return out


def _decoded_frames(path: Path) -> Iterator[FrameMessage]:
    return recorded_frames(path)  # with the images of a record --frames recording


def _image_source(request: ViewRequest, metadata: Mapping[str, str]) -> Path:
    """Which recording holds the depth images of ``request.recording``'s frame sets."""
    if request.frames is not None:
        if not request.frames.is_file():
            raise RecordingError(f"--frames {request.frames}: no such recording")
        return request.frames
    source = metadata.get("source")
    if not source:
        return request.recording  # recorded live: frames with images beside the skeletons
    # As written, relative to the fused file, or beside it (the pair moved together).
    beside = request.recording.parent
    for candidate in (Path(source), beside / source, beside / Path(source).name):
        if candidate.is_file():
            return candidate
    log.warning(
        "%s: the recording it was fused from (%s) is not there: skeletons only, no point "
        "clouds (give --frames RECORDING)",
        request.recording,
        source,
    )
    return request.recording


def _raw_scenes(request: ViewRequest, sensors: Sequence[str]) -> Iterator[FrameSetScene]:
    t0_ns: int | None = None
    for index, matched in enumerate(matched_sets(request.recording, sensors, MATCH_FPS)):
        if index % request.every:
            continue
        stamp_ns = max(f.host_ts_ns for f in matched.frames)
        t0_ns = stamp_ns if t0_ns is None else t0_ns
        time_s = (stamp_ns - t0_ns) / 1e9
        yield frame_set_scene(index, time_s, matched.frames, None, sensors, request.params)


def _fused_scenes(
    request: ViewRequest,
    sensors: Sequence[str],
    chosen: Sequence[SkeletonMessage],
    images: Path,
    fused_frames: Mapping[tuple[str, int], FrameMessage],
) -> Iterator[FrameSetScene]:
    t0_ns = chosen[0].host_ts_ns
    assembler = SetAssembler(chosen)
    ready: Iterator[tuple[SkeletonMessage, dict[str, FrameMessage]]] = (
        pair for frame in _decoded_frames(images) for pair in assembler.push(frame)
    )
    for msg, arrived in _chain(ready, assembler):
        frames = [_capture(f.sensor, f.seq, arrived, fused_frames) for f in msg.fused]
        present = [f for f in frames if f is not None]
        time_s = (msg.host_ts_ns - t0_ns) / 1e9
        yield frame_set_scene(msg.seq, time_s, present, msg.skeleton, sensors, request.params)


def _chain(
    ready: Iterator[tuple[SkeletonMessage, dict[str, FrameMessage]]], assembler: SetAssembler
) -> Iterator[tuple[SkeletonMessage, dict[str, FrameMessage]]]:
    yield from ready
    yield from assembler.flush()


def _capture(
    sensor: str,
    seq: int,
    arrived: Mapping[str, FrameMessage],
    fused_frames: Mapping[tuple[str, int], FrameMessage],
) -> FrameMessage | None:
    """The capture to draw: the fused one (its pose and joints are what the fusion used)
    with the images of the one from the image source."""
    fused = fused_frames.get((sensor, seq))
    with_images = arrived.get(sensor)
    if fused is None or with_images is None:
        return with_images if with_images is not None else fused
    return replace(
        fused,
        depth_mm=with_images.depth_mm,
        rgb=with_images.rgb,
        player_index=with_images.player_index,
    )


class SetAssembler:
    """Gathers the captures of each chosen skeleton's frame set as a recording streams by.

    A set is handed out once all its captures arrived; the sets before a complete one are
    handed out then too, complete or not (captures come in time order, so theirs are not
    coming), so at most a few sets of images are held at a time.
    """

    def __init__(self, skeletons: Sequence[SkeletonMessage]) -> None:
        self._sets = list(skeletons)
        self._member_of = {(f.sensor, f.seq): i for i, m in enumerate(self._sets) for f in m.fused}
        self._arrived: dict[int, dict[str, FrameMessage]] = {}
        self._next = 0

    def push(self, frame: FrameMessage) -> list[tuple[SkeletonMessage, dict[str, FrameMessage]]]:
        index = self._member_of.get((frame.sensor, frame.seq))
        if index is None or index < self._next:
            return []
        got = self._arrived.setdefault(index, {})
        got[frame.sensor] = frame
        if len(got) < len(self._sets[index].fused):
            return []
        return self._release(index + 1)

    def flush(self) -> list[tuple[SkeletonMessage, dict[str, FrameMessage]]]:
        """Every set not handed out yet, with whatever captures arrived."""
        return self._release(len(self._sets))

    def _release(self, end: int) -> list[tuple[SkeletonMessage, dict[str, FrameMessage]]]:
        out = [(self._sets[i], self._arrived.pop(i, {})) for i in range(self._next, end)]
        self._next = max(self._next, end)
        return out
