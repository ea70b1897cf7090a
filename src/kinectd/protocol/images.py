"""The image topics of protocol 1.3: ``depth.<sensor>`` and ``rgb.<sensor>``.

A capture process publishes a compact ``frame.<sensor>`` (skeleton, calibration, features)
and, at its sensor's ``depth_rate_hz`` / ``rgb_rate_hz`` and only while someone subscribes,
the images of the same capture on these topics. ``seq`` is the frame's ``seq`` (the
capture's publisher count) and ``host_ts_ns`` its host stamp: (sensor, seq) joins an image
to its frame (:mod:`kinectd.protocol.joining`).

``depth.<sensor>``: ``depth_mm`` (H, W) uint16 and optionally ``player_index`` (H, W) uint8
of the same size. ``rgb.<sensor>``: ``rgb`` (H, W, 3) uint8. Any bad field is a
:class:`~kinectd.protocol.codec.ProtocolError` naming the topic and the field.

This module depends on the codec only, so that :mod:`kinectd.protocol.messages` can
dispatch to it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from kinectd.protocol.codec import Envelope, Part, ProtocolError, decode, encode, short_repr

DEPTH_PREFIX = "depth."
RGB_PREFIX = "rgb."
IMAGE_PREFIXES = (DEPTH_PREFIX, RGB_PREFIX)


def depth_topic(sensor: str) -> str:
    return DEPTH_PREFIX + sensor


def rgb_topic(sensor: str) -> str:
    return RGB_PREFIX + sensor


@dataclass(frozen=True)
class DepthMessage:
    """One capture's depth image (topic ``depth.<sensor>``), joined to its frame by ``seq``."""

    sensor: str
    seq: int
    host_ts_ns: int
    depth_mm: npt.NDArray[np.uint16]
    player_index: npt.NDArray[np.uint8] | None = None

    @property
    def topic(self) -> str:
        return depth_topic(self.sensor)


@dataclass(frozen=True)
class RgbMessage:
    """One capture's colour image (topic ``rgb.<sensor>``), joined to its frame by ``seq``."""

    sensor: str
    seq: int
    host_ts_ns: int
    rgb: npt.NDArray[np.uint8]

    @property
    def topic(self) -> str:
        return rgb_topic(self.sensor)


ImageMessage = DepthMessage | RgbMessage


def _header(kind: str, sensor: str, seq: int, host_ts_ns: int) -> dict[str, Any]:
    return {"kind": kind, "sensor": sensor, "seq": seq, "host_ts_ns": host_ts_ns}


def encode_depth(msg: DepthMessage) -> list[bytes]:
    arrays: dict[str, npt.NDArray[Any]] = {"depth_mm": np.asarray(msg.depth_mm, dtype=np.uint16)}
    if msg.player_index is not None:
        arrays["player_index"] = np.asarray(msg.player_index, dtype=np.uint8)
    header = _header("depth", msg.sensor, msg.seq, msg.host_ts_ns)
    return encode(depth_topic(msg.sensor), header, arrays)


def encode_rgb(msg: RgbMessage) -> list[bytes]:
    header = _header("rgb", msg.sensor, msg.seq, msg.host_ts_ns)
    return encode(rgb_topic(msg.sensor), header, {"rgb": np.asarray(msg.rgb, dtype=np.uint8)})


def encode_image(msg: ImageMessage) -> list[bytes]:
    return encode_depth(msg) if isinstance(msg, DepthMessage) else encode_rgb(msg)


def _sensor(env: Envelope, prefix: str) -> str:
    if not env.topic.startswith(prefix) or len(env.topic) == len(prefix):
        raise ProtocolError(f"topic {env.topic!r}: expected {prefix}<sensor>")
    sensor = env.topic[len(prefix) :]
    if env.header.get("sensor") != sensor:
        raise ProtocolError(
            f"{env.topic}: header 'sensor' = {short_repr(env.header.get('sensor'))}, "
            f"expected {sensor!r} (the topic's)"
        )
    return sensor


def _int(env: Envelope, key: str) -> int:
    value = env.header.get(key)
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ProtocolError(
            f"{env.topic}: header {key!r} = {short_repr(value)}, expected an integer >= 0"
        )
    return value


def _image(
    env: Envelope, name: str, dtype: str, dims: int, shape: tuple[int, ...] | None = None
) -> npt.NDArray[Any]:
    """The named buffer: ``dims`` dimensions of ``dtype`` (of ``shape`` when given)."""
    a = env.arrays.get(name)
    if a is None:
        raise ProtocolError(f"{env.topic}: buffer {name!r} missing")
    if a.dtype.str != dtype:
        raise ProtocolError(
            f"{env.topic}: buffer {name!r} has dtype {a.dtype.str}, expected {dtype}"
        )
    wrong_dims = a.ndim != dims or (dims == 3 and a.shape[2] != 3) or 0 in a.shape
    if wrong_dims or (shape is not None and a.shape != shape):
        expected = {2: "(H, W)", 3: "(H, W, 3)"}[dims] if shape is None else str(shape)
        raise ProtocolError(
            f"{env.topic}: buffer {name!r} has shape {a.shape}, expected {expected}"
        )
    return a


def depth_from_envelope(env: Envelope) -> DepthMessage:
    sensor = _sensor(env, DEPTH_PREFIX)
    depth = _image(env, "depth_mm", "<u2", 2)
    players = (
        _image(env, "player_index", "|u1", 2, depth.shape) if "player_index" in env.arrays else None
    )
    return DepthMessage(sensor, _int(env, "seq"), _int(env, "host_ts_ns"), depth, players)


def rgb_from_envelope(env: Envelope) -> RgbMessage:
    sensor = _sensor(env, RGB_PREFIX)
    return RgbMessage(
        sensor, _int(env, "seq"), _int(env, "host_ts_ns"), _image(env, "rgb", "|u1", 3)
    )


def is_image_topic(topic: str) -> bool:
    return topic.startswith(IMAGE_PREFIXES)


def image_from_envelope(env: Envelope) -> ImageMessage:
    """A ``depth.*`` or ``rgb.*`` message; ProtocolError for anything else."""
    if env.topic.startswith(DEPTH_PREFIX):
        return depth_from_envelope(env)
    if env.topic.startswith(RGB_PREFIX):
        return rgb_from_envelope(env)
    raise ProtocolError(f"topic {env.topic!r}: expected depth.<sensor> or rgb.<sensor>")


def decode_image(parts: Sequence[Part]) -> ImageMessage:
    return image_from_envelope(decode(parts))
