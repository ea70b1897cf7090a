"""Clock offsets as running medians, as robust capture drivers do.

:class:`ClockOffsetEstimator` (capture process): each frame gives host_ts_ns - device_ns,
the device clock (``device_ts_us``, 32-bit, wrapping) unwrapped and in ns. USB latency only
ever adds to it, with jitter and the odd long stall, so the median over the last frames is a
steady estimate of the offset plus the typical latency.

:class:`ArrivalOffsetTracker` (fusion worker): each frame gives its arrival time minus its
capture stamp: the capture host's clock offset plus the transport delay. Its median is the
sensor's apparent offset; a drift from the first estimate beyond a limit (a clock stepping,
queues growing) is reported once per excursion. Pure: stamps in, estimates out.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class ClockOffsetEstimator:
    """``update(device_ts_us, host_ts_ns)`` -> the current offset estimate in ns."""

    def __init__(self, window: int = 90, wrap_bits: int = 32) -> None:
        if window < 1:
            raise ValueError(f"window: expected an int >= 1, got {window!r}")
        self._span = 1 << wrap_bits
        self._samples: deque[int] = deque(maxlen=window)
        self._last_raw: int | None = None
        self._wraps = 0

    def _unwrapped_us(self, device_ts_us: int) -> int:
        if self._last_raw is not None:
            step = (device_ts_us - self._last_raw) % self._span
            if step >= self._span // 2:  # went backwards: a restart, not a wrap
                self._samples.clear()
                self._wraps = 0
            elif device_ts_us < self._last_raw:
                self._wraps += 1
        self._last_raw = device_ts_us
        return device_ts_us + self._wraps * self._span

    def update(self, device_ts_us: int, host_ts_ns: int) -> int:
        self._samples.append(host_ts_ns - self._unwrapped_us(device_ts_us) * 1000)
        return int(np.median(np.fromiter(self._samples, dtype=np.int64)))

    @property
    def samples(self) -> int:
        return len(self._samples)


class ArrivalOffsetTracker:
    """``update(received_ns - stamp_ns)`` -> True when the offset has just drifted too far."""

    def __init__(self, drift_limit_ns: int, window: int = 64, settle: int = 30) -> None:
        if window < 1 or not 1 <= settle <= window:
            raise ValueError(
                f"window, settle: expected 1 <= settle <= window, got {window}, {settle}"
            )
        self._limit_ns = drift_limit_ns
        self._settle = settle
        self._samples: deque[int] = deque(maxlen=window)
        self._baseline_ns: int | None = None
        self.offset_ns = 0
        self.drifted = False

    def update(self, sample_ns: int) -> bool:
        self._samples.append(sample_ns)
        self.offset_ns = int(np.median(np.fromiter(self._samples, dtype=np.int64)))
        if self._baseline_ns is None:
            if len(self._samples) >= self._settle:
                self._baseline_ns = self.offset_ns
            return False
        beyond = abs(self.drift_ns) > self._limit_ns
        newly = beyond and not self.drifted
        if beyond:
            self.drifted = True
        elif abs(self.drift_ns) <= self._limit_ns // 2:
            self.drifted = False  # back in line: a later excursion is reported again
        return newly

    @property
    def drift_ns(self) -> int:
        return 0 if self._baseline_ns is None else self.offset_ns - self._baseline_ns

    @property
    def samples(self) -> int:
        return len(self._samples)
