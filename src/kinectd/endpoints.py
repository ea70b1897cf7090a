"""ZeroMQ endpoint strings: what a bind occupies, whether two binds clash, and whether an
endpoint is reachable from other hosts.

Pure string logic (no sockets, no name lookups): the config checks its bound endpoints with
it before any process starts, and the CLI warns about exposed plain-text sockets with it.

What clashes, as the Linux kernel and libzmq see it:

- ``tcp``: two binds clash when their ports are equal and their addresses overlap: the same
  address, or either one a wildcard (``*``, ``0.0.0.0``, ``::``), which covers every
  interface. ``tcp://127.0.0.1:P`` and ``tcp://10.0.0.2:P`` do not clash (the kernel lets
  both bind). An ephemeral port (``*``, ``!``, 0) never clashes. ``localhost`` is taken as
  127.0.0.1; interface names (``tcp://eth0:P``) are compared by name only.
- ``ipc``: the same path (normalised). libzmq unlinks an existing socket file when it binds,
  so the second binder silently steals the path from the first: worse than an error.
- ``inproc``: the same name.
"""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass
from enum import Enum
from typing import Final

from kinectd.errors import KinectdError


class EndpointKind(Enum):
    TCP = "tcp"
    IPC = "ipc"
    INPROC = "inproc"


WILDCARD: Final = "*"
_WILDCARDS: Final = frozenset({"*", "0.0.0.0", "::", "[::]"})
_EPHEMERAL_PORTS: Final = frozenset({"*", "!", "0"})


class EndpointError(KinectdError, ValueError):
    """An endpoint string that is not ``tcp://host:port``, ``ipc://path`` or ``inproc://name``."""


@dataclass(frozen=True)
class BindAddress:
    """What binding an endpoint occupies.

    ``address``: tcp: the host, normalised (``WILDCARD`` for any interface, ``localhost`` as
    127.0.0.1, IPv6 without brackets); ipc: the normalised path; inproc: the name.
    ``port``: tcp only; None for an ephemeral port (and for ipc, inproc).
    """

    kind: EndpointKind
    address: str
    port: int | None = None

    @property
    def wildcard(self) -> bool:
        return self.kind is EndpointKind.TCP and self.address == WILDCARD


def bind_address(endpoint: str) -> BindAddress:
    """Parse ``endpoint`` (EndpointError if it is none of the three kinds)."""
    scheme, sep, rest = endpoint.partition("://")
    if not sep or not rest:
        raise EndpointError(f"{endpoint!r}: expected tcp://host:port, ipc://path or inproc://name")
    try:
        kind = EndpointKind(scheme)
    except ValueError:
        raise EndpointError(f"{endpoint!r}: unknown transport {scheme!r}") from None
    if kind is EndpointKind.IPC:
        return BindAddress(kind, rest if rest.startswith("@") else os.path.normpath(rest))
    if kind is EndpointKind.INPROC:
        return BindAddress(kind, rest)
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise EndpointError(f"{endpoint!r}: expected tcp://host:port")
    if port in _EPHEMERAL_PORTS:
        return BindAddress(kind, _normal_host(host), None)
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise EndpointError(f"{endpoint!r}: port {port!r} is not 1..65535 or *")
    return BindAddress(kind, _normal_host(host), int(port))


def _normal_host(host: str) -> str:
    if host in _WILDCARDS:
        return WILDCARD
    if host == "localhost":
        return "127.0.0.1"
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def clash(a: BindAddress, b: BindAddress) -> bool:
    """Whether binding both ``a`` and ``b`` on one host fails (or steals, for ipc)."""
    if a.kind is not b.kind:
        return False
    if a.kind is not EndpointKind.TCP:
        return a.address == b.address
    if a.port is None or a.port != b.port:
        return False
    return a.wildcard or b.wildcard or a.address == b.address


def reachable_from_other_hosts(endpoint: str) -> bool:
    """Whether a bind on ``endpoint`` accepts connections from other hosts: tcp on anything
    but a loopback address (a wildcard, a LAN address, an interface name)."""
    address = bind_address(endpoint)
    if address.kind is not EndpointKind.TCP:
        return False
    try:
        return not ipaddress.ip_address(address.address).is_loopback
    except ValueError:  # "*", an interface name or a host name: assume it is exposed
        return address.address != "lo"
