"""systemd's notify protocol (sd_notify): READY, WATCHDOG and STATUS datagrams.

A no-op without a socket, so the same code runs under systemd and outside it. The socket path
comes from the environment variable ``NOTIFY_SOCKET``, which only the CLI reads; a leading
``@`` names an abstract socket.
"""

from __future__ import annotations

import logging
import socket

log = logging.getLogger(__name__)


class Notifier:
    def __init__(self, socket_path: str | None) -> None:
        self._address: str | None = None
        self._socket: socket.socket | None = None
        self.failed_sends = 0
        if socket_path:
            self._address = "\0" + socket_path[1:] if socket_path.startswith("@") else socket_path
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            # A manager that stops reading fills the datagram queue (about ten messages):
            # a blocking send would then freeze the service's loop, so a full queue drops.
            self._socket.setblocking(False)

    @property
    def enabled(self) -> bool:
        return self._socket is not None

    def notify(self, **fields: str | int) -> None:
        """Send ``KEY=value`` lines (keys upper-cased); errors are logged, never raised."""
        if self._socket is None or self._address is None:
            return
        payload = "\n".join(f"{k.upper()}={v}" for k, v in fields.items()).encode()
        try:
            self._socket.sendto(payload, self._address)
        except OSError as exc:
            self.failed_sends += 1
            if self.failed_sends == 1 or self.failed_sends % 1000 == 0:
                log.warning(
                    "sd_notify to %s failed (%d so far): %s", self._address, self.failed_sends, exc
                )

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None


def watchdog_interval_s(watchdog_usec: str | None) -> float | None:
    """How often to feed the watchdog: half of systemd's ``WATCHDOG_USEC`` (None if unset)."""
    if not watchdog_usec:
        return None
    try:
        usec = int(watchdog_usec)
    except ValueError:
        log.warning("WATCHDOG_USEC=%r is not an integer; watchdog not fed", watchdog_usec)
        return None
    return usec / 2e6 if usec > 0 else None
