"""sd_notify over a real AF_UNIX datagram socket standing in for systemd's NOTIFY_SOCKET."""

from __future__ import annotations

from pathlib import Path

from kinectd.systemd import Notifier
from sdnotify import notify_socket


def test_a_manager_that_stops_reading_never_blocks_the_sender(tmp_path: Path) -> None:
    """Ten-odd datagrams fill the queue; the rest are dropped and counted, the caller goes on
    (pytest-timeout is the guard: a blocking send would hang here)."""
    sock, path = notify_socket(tmp_path)
    notifier = Notifier(path)
    try:
        for i in range(500):
            notifier.notify(status=f"fusion: {i} sets")
        assert notifier.failed_sends > 0
        first = sock.recv(4096).decode()
        assert first == "STATUS=fusion: 0 sets"
    finally:
        notifier.close()
        sock.close()


def test_datagrams_arrive_while_the_manager_reads(tmp_path: Path) -> None:
    sock, path = notify_socket(tmp_path)
    notifier = Notifier(path)
    try:
        notifier.notify(ready=1, status="up")
        assert sock.recv(4096).decode() == "READY=1\nSTATUS=up"
        assert notifier.failed_sends == 0
    finally:
        notifier.close()
        sock.close()


def test_without_a_socket_notify_is_a_no_op() -> None:
    notifier = Notifier(None)
    notifier.notify(ready=1)
    assert not notifier.enabled
