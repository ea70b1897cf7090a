"""ZeroMQ transport (the only module that imports zmq): one context per process.

Messages are the protocol's multipart ``[topic, header, buffers...]`` (kinectd.protocol).
Sockets that bind are servers (capture PUB, fusion XPUB, control REP); sockets that connect
are clients (SUB, REQ). A PUB or XPUB socket drops messages for a subscriber that falls
behind its high-water mark, so a slow subscriber never slows a publisher; HWMs are counted
in messages.

Optional CURVE security (:class:`CurveKeys`): every server socket encrypts and accepts only
clients whose public key is in the authorised-keys folder (a ZAP authenticator, run by
pyzmq on a thread that :meth:`Transport.close` stops); every client socket authenticates
with its own key pair and checks the server's public key. A client with a wrong key gets
nothing: the handshake fails and no message is delivered.
"""

from __future__ import annotations

import datetime
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

from kinectd.endpoints import EndpointError, reachable_from_other_hosts
from kinectd.errors import KinectdError
from kinectd.protocol.codec import Part

log = logging.getLogger(__name__)

DEFAULT_HWM = 100  # ~3 s of frames at 30 fps
# On close a publisher gets this long to hand its queued messages over (the last frames of a
# stream that ended), without hanging on a subscriber that went away.
PUBLISHER_LINGER_MS = 500
PLAIN_TEXT_BIND_WARNING = (
    "%s: bound without CURVE on an interface other hosts can reach: anyone there may "
    "subscribe, and anyone who can bind a capture endpoint may feed the fusion worker frames "
    "under a sensor's name; set [security] curve = true (kinectd keys) or bind 127.0.0.1"
)
PLAIN_TEXT_CONNECT_WARNING = (
    "%s: subscribed without CURVE to another host: its messages are neither encrypted nor "
    "authenticated (anyone on the path may forge them); set [security] curve = true"
)


class TransportError(KinectdError, RuntimeError):
    """A socket operation failed (e.g. sending on a closed socket)."""


class BindError(TransportError):
    """A server socket could not bind its endpoint (in use by another program, an address
    this host does not have, no permission); names the endpoint."""

    def __init__(self, endpoint: str, reason: str) -> None:
        self.endpoint = endpoint
        self.reason = reason
        super().__init__(f"cannot bind {endpoint}: {reason}")


class CurveKeyError(TransportError, ValueError):
    """A CURVE key file is missing or malformed (names the file)."""


@dataclass(frozen=True)
class CurveKeys:
    """CURVE keys of one process (Z85-encoded, as zmq.auth's certificate files hold them).

    ``server_public``/``server_secret``: the key pair every kinectd server socket uses
    (``server_secret`` None in a process that only connects). ``client_public`` /
    ``client_secret``: this process's own pair for the sockets it connects. ``authorized_dir``:
    the folder of clients' public certificates a server accepts.
    """

    server_public: bytes
    server_secret: bytes | None
    client_public: bytes
    client_secret: bytes
    authorized_dir: Path

    @classmethod
    def from_files(cls, server_key: Path, client_key: Path, authorized_dir: Path) -> CurveKeys:
        server_public, server_secret = _load_certificate(server_key)
        client_public, client_secret = _load_certificate(client_key)
        if client_secret is None:
            raise CurveKeyError(f"{client_key}: no secret key (expected a .key_secret certificate)")
        if server_secret is not None and not authorized_dir.is_dir():
            # Only a host that binds (holds the server's secret) checks clients' keys.
            raise CurveKeyError(f"{authorized_dir}: not a folder of authorised public keys")
        return cls(server_public, server_secret, client_public, client_secret, authorized_dir)


def _load_certificate(path: Path) -> tuple[bytes, bytes | None]:
    try:
        public, secret = zmq.auth.load_certificate(str(path))
    except (OSError, ValueError) as exc:
        raise CurveKeyError(f"{path}: not a CURVE certificate ({exc})") from exc
    return public, secret


# A secret key is readable by its owner only; it is created with this mode (not chmod-ed
# afterwards), so that it is never readable by others, not even for a moment.
SECRET_KEY_MODE = 0o600
PUBLIC_KEY_MODE = 0o644


def generate_keys(folder: Path, name: str) -> tuple[Path, Path]:
    """Write ``name.key`` (public, 0644) and ``name.key_secret`` (0600) in ``folder``; their
    paths. Existing files of that name are replaced (atomically: a reader sees the old key
    or the new one, never half a file).

    zmq.auth.create_certificates writes with the umask's mode (0644: world-readable secret
    keys), so the certificates are written here, in its format (zmq.auth.load_certificate
    reads them).
    """
    folder.mkdir(parents=True, exist_ok=True)
    public, secret = zmq.curve_keypair()
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    public_path, secret_path = folder / f"{name}.key", folder / f"{name}.key_secret"
    _write_certificate(public_path, _certificate(stamp, "Public", public, None), PUBLIC_KEY_MODE)
    _write_certificate(
        secret_path, _certificate(stamp, "**Secret**", public, secret), SECRET_KEY_MODE
    )
    return public_path, secret_path


def authorize_key(public: Path, folder: Path) -> Path:
    """Copy the public certificate ``public`` into the authorised-keys ``folder`` (0644)."""
    folder.mkdir(parents=True, exist_ok=True)
    copy = folder / public.name
    _write_certificate(copy, public.read_text(encoding="ascii"), PUBLIC_KEY_MODE)
    return copy


def _certificate(stamp: str, kind: str, public: bytes, secret: bytes | None) -> str:
    lines = [
        f"#   ****  Generated on {stamp} by kinectd  ****",
        f"#   ZeroMQ CURVE {kind} Certificate",
        "",
        "metadata",
        "curve",
        f'    public-key = "{public.decode("ascii")}"',
    ]
    if secret is not None:
        lines.append(f'    secret-key = "{secret.decode("ascii")}"')
    return "\n".join(lines) + "\n"


def _write_certificate(path: Path, text: str, mode: int) -> None:
    """``text`` into ``path``: a new file opened with ``mode`` (O_EXCL, no symlink
    followed) beside it, then renamed over ``path``."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, mode)
    try:
        with os.fdopen(fd, "w", encoding="ascii") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


class Transport:
    """Owns the process's zmq context; ``close`` ends every socket made from it."""

    def __init__(self, curve: CurveKeys | None = None) -> None:
        self._context = zmq.Context()
        self._sockets: list[zmq.Socket[bytes]] = []
        self._curve = curve
        self._auth: ThreadAuthenticator | None = None
        if curve is not None and curve.server_secret is not None:
            self._auth = ThreadAuthenticator(self._context)
            self._auth.start()
            self._auth.configure_curve(domain="*", location=str(curve.authorized_dir))

    def _socket(self, kind: int, *, server: bool) -> zmq.Socket[bytes]:
        sock: zmq.Socket[bytes] = self._context.socket(kind)
        curve = self._curve
        if curve is not None:
            if server:
                if curve.server_secret is None:
                    raise CurveKeyError("binding a CURVE socket needs the server's secret key")
                sock.curve_server = True
                sock.curve_publickey = curve.server_public
                sock.curve_secretkey = curve.server_secret
            else:
                sock.curve_serverkey = curve.server_public
                sock.curve_publickey = curve.client_public
                sock.curve_secretkey = curve.client_secret
        self._sockets.append(sock)
        return sock

    def _bind(self, sock: zmq.Socket[bytes], endpoint: str) -> None:
        _bind(sock, endpoint)
        if self._curve is None and _exposed(endpoint):
            log.warning(PLAIN_TEXT_BIND_WARNING, endpoint)

    def publisher(self, endpoint: str, hwm: int = DEFAULT_HWM) -> Publisher:
        sock = self._socket(zmq.PUB, server=True)
        sock.setsockopt(zmq.SNDHWM, hwm)
        sock.setsockopt(zmq.LINGER, PUBLISHER_LINGER_MS)
        self._bind(sock, endpoint)
        return Publisher(sock)

    def xpublisher(self, endpoint: str, hwm: int) -> XPublisher:
        """A publisher that also reports its subscribers' (un)subscriptions."""
        sock = self._socket(zmq.XPUB, server=True)
        # Report every (un)subscription, not only a topic's first and last.
        sock.setsockopt(zmq.XPUB_VERBOSER, 1)
        sock.setsockopt(zmq.SNDHWM, hwm)
        sock.setsockopt(zmq.LINGER, PUBLISHER_LINGER_MS)
        self._bind(sock, endpoint)
        return XPublisher(sock)

    def subscriber(
        self,
        endpoints: Sequence[str],
        topics: Sequence[str] = ("",),
        hwm: int = DEFAULT_HWM,
        *,
        kernel_buffer_bytes: int | None = None,
    ) -> Subscriber:
        """``kernel_buffer_bytes``: the OS receive buffer (SO_RCVBUF; None: the system's)."""
        sock = self._socket(zmq.SUB, server=False)
        sock.setsockopt(zmq.RCVHWM, hwm)
        if kernel_buffer_bytes is not None:
            sock.setsockopt(zmq.RCVBUF, kernel_buffer_bytes)
        sock.setsockopt(zmq.LINGER, 0)
        for topic in topics:
            sock.setsockopt(zmq.SUBSCRIBE, topic.encode("ascii"))
        for endpoint in endpoints:
            sock.connect(endpoint)
            if self._curve is None and _exposed(endpoint):
                log.warning(PLAIN_TEXT_CONNECT_WARNING, endpoint)
        return Subscriber(sock)

    def replier(self, endpoint: str) -> Replier:
        sock = self._socket(zmq.REP, server=True)
        sock.setsockopt(zmq.LINGER, 0)
        self._bind(sock, endpoint)
        return Replier(sock)

    def requester(self, endpoint: str) -> Requester:
        sock = self._socket(zmq.REQ, server=False)
        sock.setsockopt(zmq.LINGER, 0)
        # Without these a lost reply would wedge the socket in its send/receive lock-step.
        sock.setsockopt(zmq.REQ_RELAXED, 1)
        sock.setsockopt(zmq.REQ_CORRELATE, 1)
        sock.connect(endpoint)
        return Requester(sock)

    def close(self) -> None:
        for sock in self._sockets:
            sock.close()  # each with its own LINGER
        self._sockets.clear()
        if self._auth is not None:
            self._auth.stop()
            self._auth = None
        self._context.term()


def _exposed(endpoint: str) -> bool:
    try:
        return reachable_from_other_hosts(endpoint)
    except EndpointError:  # bound or connected by libzmq all the same: not ours to judge
        return False


def _bind(sock: zmq.Socket[bytes], endpoint: str) -> None:
    try:
        sock.bind(endpoint)
    except zmq.ZMQError as exc:
        sock.close(linger=0)
        reason = zmq.strerror(exc.errno) if exc.errno is not None else str(exc)
        raise BindError(endpoint, reason) from exc


class _Endpoint:
    def __init__(self, socket: zmq.Socket[bytes]) -> None:
        self._socket = socket

    @property
    def endpoint(self) -> str:
        """The bound endpoint (with the real port when bound to ``tcp://...:*``)."""
        value = self._socket.getsockopt(zmq.LAST_ENDPOINT)
        return value.decode() if isinstance(value, bytes) else str(value)

    def readable(self, timeout_s: float) -> bool:
        return bool(self._socket.poll(round(timeout_s * 1000)))


class Publisher(_Endpoint):
    def send(self, parts: Sequence[Part]) -> None:
        try:
            self._socket.send_multipart(list(parts), copy=False)
        except zmq.ZMQError as exc:
            raise TransportError(f"send failed: {exc}") from exc


class XPublisher(Publisher):
    def subscription_events(self) -> list[tuple[bool, bytes]]:
        """(subscribed?, topic prefix) for each (un)subscription since the last call."""
        events: list[tuple[bool, bytes]] = []
        while self._socket.poll(0):
            frame = self._socket.recv()
            if frame:
                events.append((frame[0] == 1, frame[1:]))
        return events


class Subscriber(_Endpoint):
    def recv(self, timeout_s: float) -> list[bytes] | None:
        """The next multipart message, or None when none arrived within ``timeout_s``."""
        if not self._socket.poll(round(timeout_s * 1000)):
            return None
        return self._socket.recv_multipart()

    def recv_views(self, timeout_s: float) -> list[memoryview] | None:
        """Like :meth:`recv`, without copying: each part a view of ZeroMQ's own buffer (a
        640x480 depth + RGB frame is ~1.8 MB; copying it costs ~1.4 ms)."""
        if not self._socket.poll(round(timeout_s * 1000)):
            return None
        return [frame.buffer for frame in self._socket.recv_multipart(copy=False)]


class Replier(_Endpoint):
    def recv(self, timeout_s: float) -> bytes | None:
        """The next request (a single frame), or None; every request must get a reply."""
        if not self._socket.poll(round(timeout_s * 1000)):
            return None
        return b"".join(self._socket.recv_multipart())

    def reply(self, payload: bytes) -> None:
        self._socket.send(payload)


class Requester(_Endpoint):
    def request(self, payload: bytes, timeout_s: float) -> bytes | None:
        """Send one request and wait for its reply; None after ``timeout_s`` without one."""
        self._socket.send(payload)
        if not self._socket.poll(round(timeout_s * 1000)):
            return None
        return self._socket.recv()


class Poller:
    """Waits on several sockets at once (the fusion worker's inbox, control and XPUB)."""

    def __init__(self, endpoints: Sequence[_Endpoint]) -> None:
        self._poller = zmq.Poller()
        self._sockets = [e._socket for e in endpoints]
        for sock in self._sockets:
            self._poller.register(sock, zmq.POLLIN)

    def wait(self, timeout_s: float) -> list[bool]:
        """Block until one has a message (or ``timeout_s``); which ones do, in order."""
        ready = dict(self._poller.poll(max(0, round(timeout_s * 1000))))
        return [sock in ready for sock in self._sockets]
