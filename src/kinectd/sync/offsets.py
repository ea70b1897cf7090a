"""Device-to-host clock offset of one sensor: a running median, as robust capture drivers do.

Each frame gives host_ts_ns - device_ns, the device clock (``device_ts_us``, 32-bit,
wrapping) unwrapped and in ns. USB latency only ever adds to it, with jitter and the odd
long stall, so the median over the last frames is a steady estimate of the offset plus the
typical latency. Pure: stamps in, estimate out.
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
