"""A small typed client of the fusion worker: unified skeletons and control commands.

>>> from kinectd.client import Subscriber
>>> with Subscriber("tcp://127.0.0.1:5570") as skeletons:   # doctest: +SKIP
...     for message in skeletons:
...         head = message.skeleton.positions_m[3]          # (J, 3) world metres
...         print(message.seq, message.latency_ns / 1e6, message.skeleton.facing, head)

A message that does not decode is dropped and counted (``bad_messages``), never raised:
a subscriber must outlive whatever a publisher sends. Each Subscriber or Controller owns its
ZeroMQ context unless handed a :class:`~kinectd.transport.Transport` to share.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from types import TracebackType
from typing import Any

from kinectd.errors import KinectdError
from kinectd.protocol.codec import ProtocolError, decode
from kinectd.protocol.messages import UNIFIED_TOPIC, SkeletonMessage, skeleton_from_envelope
from kinectd.transport import CurveKeys, Transport

log = logging.getLogger(__name__)

DEFAULT_SKELETON_ENDPOINT = "tcp://127.0.0.1:5570"
DEFAULT_CONTROL_ENDPOINT = "tcp://127.0.0.1:5571"


class _Owned:
    def __init__(self, transport: Transport | None, curve: CurveKeys | None) -> None:
        self._own = transport is None
        self._transport = transport if transport is not None else Transport(curve)

    def close(self) -> None:
        if self._own:
            self._transport.close()

    def __enter__(self) -> _Owned:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class Subscriber(_Owned):
    """Unified skeletons from a fusion worker (topic ``skeleton.unified`` by default)."""

    def __init__(
        self,
        endpoint: str = DEFAULT_SKELETON_ENDPOINT,
        *,
        topic: str = UNIFIED_TOPIC,
        curve: CurveKeys | None = None,
        transport: Transport | None = None,
    ) -> None:
        super().__init__(transport, curve)
        self._socket = self._transport.subscriber([endpoint], topics=[topic])
        self.bad_messages = 0

    def __enter__(self) -> Subscriber:
        return self

    def receive(self, timeout_s: float) -> SkeletonMessage | None:
        """The next skeleton, or None when none arrived within ``timeout_s``."""
        parts = self._socket.recv(timeout_s)
        while parts is not None:
            try:
                return skeleton_from_envelope(decode(parts))
            except ProtocolError as exc:
                self.bad_messages += 1
                log.warning("dropped a bad message: %s", exc)
            parts = self._socket.recv(0.0)
        return None

    def __iter__(self) -> Iterator[SkeletonMessage]:
        """Skeletons as they come, forever (stop by breaking out of the loop)."""
        while True:
            message = self.receive(timeout_s=1.0)
            if message is not None:
                yield message


class ControlError(KinectdError, RuntimeError):
    """The fusion worker did not answer, or answered ``ok: false`` (its error message)."""


class Controller(_Owned):
    """Text commands to a fusion worker's control socket; JSON replies as dicts."""

    def __init__(
        self,
        endpoint: str = DEFAULT_CONTROL_ENDPOINT,
        *,
        curve: CurveKeys | None = None,
        transport: Transport | None = None,
    ) -> None:
        super().__init__(transport, curve)
        self._endpoint = endpoint
        self._socket = self._transport.requester(endpoint)

    def __enter__(self) -> Controller:
        return self

    def command(self, line: str, timeout_s: float = 5.0) -> dict[str, Any]:
        """Send e.g. ``"status"`` or ``"weights 0.5 0.3 0.2"``; the reply (ControlError if
        none came within ``timeout_s`` or it says ``ok: false``)."""
        reply = self._socket.request(line.encode(), timeout_s)
        if reply is None:
            raise ControlError(
                f"{self._endpoint}: no reply within {timeout_s} s to {line!r}: is the fusion "
                "worker running (kinectd run, or systemctl status kinectd-fusion), and is this "
                "its [service] control_endpoint (--endpoint, --config)? A worker under heavy "
                "load can also take longer (--timeout-s)"
            )
        try:
            data: dict[str, Any] = json.loads(reply)
        except ValueError as exc:
            raise ControlError(
                f"{self._endpoint}: a reply that is not JSON: {reply[:80]!r}"
            ) from exc
        if not data.get("ok", False):
            raise ControlError(f"{line!r}: {data.get('error', 'failed')}")
        return data
