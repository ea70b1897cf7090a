"""ZeroMQ transport (the only module that imports zmq): one context per process, PUB and SUB.

Messages are the protocol's multipart ``[topic, header, buffers...]`` (kinectd.protocol).
A PUB socket drops messages for a subscriber that falls behind its high-water mark, so a slow
subscriber never slows a publisher; the HWM is sized in messages.
"""

from __future__ import annotations

from collections.abc import Sequence

import zmq

from kinectd.protocol.codec import Part

DEFAULT_HWM = 100  # ~3 s of frames at 30 fps
# On close a publisher gets this long to hand its queued messages over (the last frames of a
# stream that ended), without hanging on a subscriber that went away.
PUBLISHER_LINGER_MS = 500


class Transport:
    """Owns the process's zmq context; ``close`` ends every socket made from it."""

    def __init__(self) -> None:
        self._context = zmq.Context()
        self._sockets: list[zmq.Socket[bytes]] = []

    def publisher(self, endpoint: str, hwm: int = DEFAULT_HWM) -> Publisher:
        sock: zmq.Socket[bytes] = self._context.socket(zmq.PUB)
        sock.setsockopt(zmq.SNDHWM, hwm)
        sock.setsockopt(zmq.LINGER, PUBLISHER_LINGER_MS)
        sock.bind(endpoint)
        self._sockets.append(sock)
        return Publisher(sock)

    def subscriber(
        self, endpoints: Sequence[str], topics: Sequence[str] = ("",), hwm: int = DEFAULT_HWM
    ) -> Subscriber:
        sock: zmq.Socket[bytes] = self._context.socket(zmq.SUB)
        sock.setsockopt(zmq.RCVHWM, hwm)
        sock.setsockopt(zmq.LINGER, 0)
        for topic in topics:
            sock.setsockopt(zmq.SUBSCRIBE, topic.encode("ascii"))
        for endpoint in endpoints:
            sock.connect(endpoint)
        self._sockets.append(sock)
        return Subscriber(sock)

    def close(self) -> None:
        for sock in self._sockets:
            sock.close()  # each with its own LINGER
        self._sockets.clear()
        self._context.term()


class Publisher:
    def __init__(self, socket: zmq.Socket[bytes]) -> None:
        self._socket = socket

    @property
    def endpoint(self) -> str:
        """The bound endpoint (with the real port when bound to ``tcp://...:*``)."""
        value = self._socket.getsockopt(zmq.LAST_ENDPOINT)
        return value.decode() if isinstance(value, bytes) else str(value)

    def send(self, parts: Sequence[Part]) -> None:
        self._socket.send_multipart(list(parts), copy=False)


class Subscriber:
    def __init__(self, socket: zmq.Socket[bytes]) -> None:
        self._socket = socket

    def recv(self, timeout_s: float) -> list[bytes] | None:
        """The next multipart message, or None when none arrived within ``timeout_s``."""
        if not self._socket.poll(round(timeout_s * 1000)):
            return None
        return self._socket.recv_multipart()
