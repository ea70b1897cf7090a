"""The matcher's survey of all sensors asks for the lag floors once (O(C)), not once per
sensor (O(C^2) per survey, O(C^3) per frame set): the same floors (issue 16, "Scale")."""

from __future__ import annotations

import numpy as np

from kinectd.sync.matcher import FrameSetMatcher, MatcherParams, _LagFloors


def test_lag_floors_without_each_sensor_are_the_others_minimum() -> None:
    rng = np.random.default_rng(0)
    for _ in range(300):
        count = int(rng.integers(0, 8))
        lags = [int(x) for x in rng.integers(0, 4, count)]  # small range: many ties
        floors = _LagFloors()
        for i, lag in enumerate(lags):
            floors.add(i, lag)
        assert floors.lowest_ns == (min(lags) if lags else None)
        for i in range(count):
            others = lags[:i] + lags[i + 1 :]
            assert floors.without(i) == (min(others) if others else None)


def test_sixteen_sensors_with_a_clock_far_behind_are_matched_without_it() -> None:
    """The floors at the seam: a sensor whose frames arrive seconds late is out of line (not
    waited for), the other fifteen form complete sets."""
    period = 33_333_333
    names = tuple(f"k{i}" for i in range(16))
    matcher: FrameSetMatcher[str] = FrameSetMatcher(MatcherParams(sensors=names))
    sets = []
    events = []
    for k in range(60):
        for i, name in enumerate(names):
            ts = k * period + i * 100_000
            lag = 3_000_000_000 if name == "k15" else 2_000_000
            events.append((ts + lag, name, ts))
    for now, name, ts in sorted(events):
        sets += matcher.push(name, ts, name, now)
    late = [s for s in sets[10:] if len(s.frames) >= 15]
    assert len(late) >= 40
    assert all("k15" not in s.frames for s in late[:40])
