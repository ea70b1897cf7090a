"""Pacing and looping of a finite stream of timed frames (shared by the replay and sim drivers).

A *lap* is one pass over the source: (t_ns, frame) items with t_ns increasing (the recorded
host stamps, or the simulated ones). Played in real time, item k of a lap is due at
``start + lap_offset + (t_k - t_0)`` on the injected clock; looped, each lap continues the
previous one's time line, frame counter and device clock one frame period after its end, so
a consumer sees one unbroken stream.

With an :class:`Anchor` the time line is shared: stream time ``origin_ns`` is due at clock
time ``epoch_ns`` in every process given the same anchor (the host's monotonic clock is one
clock for all its processes), so sensors replayed or simulated by separate capture processes
stay as simultaneous as they were recorded, whenever each process started. Items already
more than ``OVERDUE_PERIODS`` frame periods overdue are skipped, as a live sensor's frames
are lost while nobody reads them (a shorter lag, a busy moment, is caught up). Skipping only
helps a source whose items cost less than a period to produce (a recording): when the next
item is later still than the one skipped (the simulator rendering slower than real time, or
a busy host), skipping stops and overdue items are delivered at once, late, until one is on
time again (then skipping may resume); otherwise such a source would render and skip for
ever and publish nothing. The anchor never moves, so a stream that can catch up does.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Generator
from dataclasses import dataclass, replace

from kinectd.clock import Clock
from kinectd.drivers.base import Capabilities, DriverFrame, Pacing

log = logging.getLogger(__name__)

_DEVICE_WRAP = 2**32
OVERDUE_PERIODS = 3

Lap = Generator[tuple[int, DriverFrame], None, None]


@dataclass(frozen=True)
class Anchor:
    """Stream time ``origin_ns`` plays at clock time ``epoch_ns``.

    ``lap_ns``: looped, lap k starts ``k * lap_ns`` after lap 0 on the shared time line (the
    take's length, the same for every sensor of it). Without it a lap continues one period
    after its own last item, so sensors whose recorded spans differ (their phases, clock
    drift, a frame lost at the end) drift apart lap after lap: after minutes they would show
    the actor at different moments of the take.
    """

    epoch_ns: int
    origin_ns: int
    lap_ns: int | None = None


class PacedStream:
    """``read(timeout_s)`` over laps made by ``make_lap(lap_number)``."""

    def __init__(
        self,
        make_lap: Callable[[int], Lap],
        *,
        pacing: Pacing,
        loop: bool,
        clock: Clock,
        period_ns: int = 33_333_333,
        anchor: Anchor | None = None,
    ) -> None:
        self._make_lap = make_lap
        self._anchor = anchor
        self.skipped = 0  # items dropped for being overdue (anchored streams only)
        self.behind = 0  # times skipping did not catch up (then overdue items are delivered)
        self._skipping_helps = True
        self._pacing = pacing
        self._loop = loop
        self._clock = clock
        self._period_ns = period_ns
        self._lap_number = 0
        self._lap: Lap = make_lap(0)
        self._pending: tuple[int, DriverFrame] | None = None
        self._start_ns: int | None = None  # clock time at which the first item was due
        self._t0_ns: int | None = None  # stream time of the first item
        self._lap_base: tuple[int, DriverFrame] | None = None  # where the next lap continues
        self._shift_ns = 0  # added to the current lap's source times
        self._index_shift = 0
        self._device_shift_us = 0
        self._last: tuple[int, DriverFrame] | None = None
        self._first_source_ns: int | None = None  # lap 0's first item's time
        self._first_device_us: int | None = None  # and its device stamp
        self._lap_ns: int | None = None  # a lap's length, whole periods (from the first seam)
        self.finished = False

    def close(self) -> None:
        """Close the current lap (and whatever file or generator it holds)."""
        self._lap.close()
        self.finished = True

    def read(self, timeout_s: float) -> DriverFrame | None:
        item = self._peek()
        if item is not None and not self._overdue(item[0]):
            self._skipping_helps = True  # on time again
        while self._skipping_helps and item is not None and self._overdue(item[0]):
            late_ns = self._late_ns(item[0])
            self._pending = None
            self._last = item  # a skipped item still ends its lap: the next one continues it
            self.skipped += 1
            item = self._peek()
            if item is not None and self._late_ns(item[0]) >= late_ns:
                self._fell_behind()  # the next item came later still: deliver it, late
        if item is None:
            return None
        t_ns, frame = item
        if self._pacing is Pacing.REALTIME and not self._wait_until(t_ns, timeout_s):
            return None
        self._pending = None
        self._last = item
        return frame

    def _peek(self) -> tuple[int, DriverFrame] | None:
        if self._pending is None and not self.finished:
            self._pending = self._next()
        return self._pending

    def _next(self) -> tuple[int, DriverFrame] | None:
        item = next(self._lap, None)
        if item is None and self._loop and self._last is not None:
            self._lap_number += 1
            self._lap = self._make_lap(self._lap_number)
            self._lap_base = (self._lap_start_ns(*self._last), self._last[1])
            item = next(self._lap, None)
        if item is None:
            self.finished = True
            return None
        return self._shifted(*item)

    def _lap_start_ns(self, last_ns: int, last: DriverFrame) -> int:
        """Where the next lap's first item goes on the stream's time line: a whole number of
        frame periods after the first lap's start, so that a looped sensor keeps its phase
        (the fusion's matcher groups sensors by phase). The lap is the anchor's (the take's
        length, shared by the sensors of a take) or this stream's first lap in device time
        plus one period (its host stamps jitter)."""
        after_last_ns = last_ns + self._period_ns
        if self._first_source_ns is None or self._first_device_us is None:
            return after_last_ns
        if self._lap_ns is None:
            self._lap_ns = self._lap_periods(last, self._first_device_us) * self._period_ns
        # Never before the previous lap's end (a lap_ns shorter than what was recorded).
        return max(self._first_source_ns + self._lap_number * self._lap_ns, after_last_ns)

    def _lap_periods(self, last: DriverFrame, first_device_us: int) -> int:
        lap_ns = None if self._anchor is None else self._anchor.lap_ns
        if lap_ns is not None:
            return -(-lap_ns // self._period_ns)  # the take's length, rounded up
        span_us = (last.device_ts_us - first_device_us) % _DEVICE_WRAP
        return round(span_us * 1000 / self._period_ns) + 1

    def _shifted(self, t_ns: int, frame: DriverFrame) -> tuple[int, DriverFrame]:
        if self._first_source_ns is None:
            self._first_source_ns = t_ns
            self._first_device_us = frame.device_ts_us
        if self._lap_base is not None and self._last is not None:
            # First item of a new lap: continue the time line, counter and device clock (a
            # gap to a shared lap start counts as the frames a sensor would have lost).
            next_t_ns, last = self._lap_base
            gap_ns = next_t_ns - self._last[0]
            self._shift_ns = next_t_ns - t_ns
            self._index_shift = (
                last.frame_index + max(1, round(gap_ns / self._period_ns)) - frame.frame_index
            )
            # The device clock moves with the played time line, so each frame keeps the
            # offset between its device and host stamps that it was recorded with. Bridging
            # the seam from the last frame instead took that frame's and this one's host
            # jitter into the device clock: its offset walked by milliseconds a lap, and the
            # fusion's matcher dropped frames as out of tolerance.
            self._device_shift_us = self._shift_ns // 1000
            self._lap_base = None
        shifted_ns = t_ns + self._shift_ns
        if self._t0_ns is None:
            self._t0_ns = shifted_ns
        out = replace(
            frame,
            frame_index=frame.frame_index + self._index_shift,
            device_ts_us=(frame.device_ts_us + self._device_shift_us) % _DEVICE_WRAP,
        )
        return shifted_ns, out

    def _overdue(self, t_ns: int) -> bool:
        if self._anchor is None or self._pacing is not Pacing.REALTIME:
            return False
        return self._late_ns(t_ns) > OVERDUE_PERIODS * self._period_ns

    def _late_ns(self, t_ns: int) -> int:
        """How long ago the anchored item stamped ``t_ns`` was due (only with an anchor)."""
        if self._anchor is None:
            return 0
        return self._clock.monotonic_ns() - (self._anchor.epoch_ns + t_ns - self._anchor.origin_ns)

    def _fell_behind(self) -> None:
        if self.behind == 0:
            log.warning(
                "frames cost more than their period to produce: skipping does not catch up "
                "(%d skipped); delivering them late until one is on time",
                self.skipped,
            )
        self.behind += 1
        self._skipping_helps = False

    def _wait_until(self, t_ns: int, timeout_s: float) -> bool:
        """Sleep until the item stamped ``t_ns`` is due; False if that is beyond the timeout."""
        now_ns = self._clock.monotonic_ns()
        if self._anchor is not None:
            self._start_ns, self._t0_ns = self._anchor.epoch_ns, self._anchor.origin_ns
        elif self._start_ns is None or self._t0_ns is None:
            self._start_ns, self._t0_ns = now_ns, t_ns
        wait_s = (self._start_ns + (t_ns - self._t0_ns) - now_ns) / 1e9
        if wait_s > timeout_s:
            self._clock.sleep(timeout_s)
            return False
        self._clock.sleep(wait_s)
        return True


class PacedDriver:
    """A :class:`~kinectd.drivers.base.Driver` over a :class:`PacedStream` of laps made by
    ``_lap`` (replay and sim differ only in where their laps come from)."""

    def __init__(
        self,
        capabilities: Capabilities,
        *,
        pacing: Pacing,
        loop: bool,
        clock: Clock,
        anchor: Anchor | None = None,
        period_ns: int = 33_333_333,
    ) -> None:
        self._capabilities = capabilities
        self._stream = PacedStream(
            self._lap, pacing=pacing, loop=loop, clock=clock, period_ns=period_ns, anchor=anchor
        )

    def _lap(self, lap_number: int) -> Lap:
        raise NotImplementedError  # each driver says where its frames come from

    @property
    def capabilities(self) -> Capabilities:
        return self._capabilities

    @property
    def finished(self) -> bool:
        return self._stream.finished

    def read(self, timeout_s: float) -> DriverFrame | None:
        return self._stream.read(timeout_s)

    def close(self) -> None:
        self._stream.close()
