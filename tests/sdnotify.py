"""A datagram socket standing in for systemd's NOTIFY_SOCKET, for the sd_notify tests."""

from __future__ import annotations

import socket
from pathlib import Path


def notify_socket(tmp_path: Path) -> tuple[socket.socket, str]:
    """A bound AF_UNIX datagram socket (0.2 s receive timeout) and its path."""
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(0.2)
    return sock, path


def datagrams(sock: socket.socket) -> list[str]:
    """Every datagram received until 0.2 s pass without one."""
    out = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except TimeoutError:
            return out
