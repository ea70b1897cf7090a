"""Clocks the I/O shell runs on, injected so that tests can drive time.

:class:`SystemClock` reads the host's monotonic and wall clocks and really sleeps;
:class:`ManualClock` only moves when told (``sleep`` advances it), for tests.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def monotonic_ns(self) -> int: ...

    def wall_ns(self) -> int: ...

    def sleep(self, seconds: float) -> None: ...


class SystemClock:
    """The host's clocks (``time.monotonic_ns``, ``time.time_ns``) and ``time.sleep``."""

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def wall_ns(self) -> int:
        return time.time_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0.0:
            time.sleep(seconds)


class ManualClock:
    """A clock that only moves in :meth:`sleep` or :meth:`advance`; wall = origin + monotonic."""

    def __init__(self, start_ns: int = 0, wall_origin_ns: int = 1_767_225_600 * 10**9) -> None:
        self._now_ns = start_ns
        self._wall_origin_ns = wall_origin_ns
        self.slept_s: list[float] = []

    def monotonic_ns(self) -> int:
        return self._now_ns

    def wall_ns(self) -> int:
        return self._wall_origin_ns + self._now_ns

    def sleep(self, seconds: float) -> None:
        self.slept_s.append(seconds)
        if seconds > 0.0:
            self._now_ns += round(seconds * 1e9)

    def advance(self, seconds: float) -> None:
        self._now_ns += round(seconds * 1e9)
