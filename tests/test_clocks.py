"""Per-sensor capture clocks: phase, drift, drops and bursts, device wrap, host stamps."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from kinectd.sim.clocks import (
    MAX_BURST_FRAMES,
    MIN_BURST_FRAMES,
    ClockSamples,
    SensorClock,
    device_clock_us,
    frame_times,
    random_clock,
    truth_at,
    unwrap_device_us,
)

IDEAL = SensorClock(
    phase_s=0.0123, drift_ppm=0.0, host_latency_s=0.02, host_jitter_s=0.0, drop_prob=0.0
)


def _runs_of_missing(frame_index: np.ndarray) -> np.ndarray:
    """Lengths of the runs of frames missing between consecutive surviving frames."""
    gaps = np.diff(frame_index) - 1
    return gaps[gaps > 0]


def test_ideal_clock_is_exactly_periodic_from_its_phase() -> None:
    s = frame_times(IDEAL, 10.0, np.random.default_rng(0))
    assert len(s) == math.ceil((10.0 - IDEAL.phase_s) * 30.0)
    assert s.exposure_true_s[0] == IDEAL.phase_s
    np.testing.assert_allclose(np.diff(s.exposure_true_s), 1.0 / 30.0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(s.frame_index, np.arange(len(s)))
    assert s.exposure_true_s[-1] < 10.0
    # Host = exposure + exactly the mean latency, to the nanosecond.
    expected_ns = np.rint((s.exposure_true_s + 0.02) * 1e9).astype(np.int64)
    np.testing.assert_array_equal(s.host_ts_ns, expected_ns)
    # Device clock without drift: 33333.3 us per frame, floored.
    assert set(np.diff(s.device_ts_us.astype(np.int64)).tolist()) <= {33333, 33334}
    assert s.exposure_true_s.dtype == np.float64
    assert s.frame_index.dtype == np.int64
    assert s.device_ts_us.dtype == np.uint32
    assert s.host_ts_ns.dtype == np.int64


def test_positive_drift_lengthens_the_true_period_by_that_factor() -> None:
    clock = SensorClock(drift_ppm=100.0, host_jitter_s=0.0, drop_prob=0.0)
    s = frame_times(clock, 3600.0, np.random.default_rng(1))
    period = (s.exposure_true_s[-1] - s.exposure_true_s[0]) / (len(s) - 1)
    assert period == pytest.approx((1 + 100e-6) / 30.0, rel=1e-12)
    # An hour at +100 ppm: 108000 / 1.0001 = 107989.2 frames start before 3600 s, i.e. 10
    # fewer whole frames than a perfect clock's 108000.
    assert len(s) == math.ceil(3600.0 / ((1 + 100e-6) / 30.0))
    assert 108_000 - len(s) == 10
    # The device's own clock sees the nominal period: same oscillator.
    device_span_us = int(unwrap_device_us(s.device_ts_us)[-1]) - int(s.device_ts_us[0])
    assert device_span_us / (len(s) - 1) == pytest.approx(1e6 / 30.0, abs=1e-3)


def test_drops_leave_gaps_at_the_configured_rate_and_bursts_of_2_to_5() -> None:
    clock = SensorClock(drop_prob=0.02, burst_drop_prob=0.3, host_jitter_s=0.0)
    s = frame_times(clock, 3600.0, np.random.default_rng(2))
    total = math.ceil((3600.0 - clock.phase_s) * 30.0)
    runs = _runs_of_missing(s.frame_index)
    lost_inside = int(runs.sum())
    lost_at_end = total - 1 - int(s.frame_index[-1])
    lost_at_start = int(s.frame_index[0])
    assert lost_inside + lost_at_end + lost_at_start + len(s) == total
    assert np.all(np.diff(s.frame_index) >= 1)
    # After each kept frame the next frame is a fresh Bernoulli(drop_prob) trial, so the
    # number of runs of lost frames that follow a kept frame is Binomial(kept, p).
    p, b = clock.drop_prob, clock.burst_drop_prob
    n_runs = len(runs) + (1 if lost_at_end > 0 else 0)
    kept = len(s)
    assert abs(n_runs - kept * p) < 5 * math.sqrt(kept * p * (1 - p))
    # A run is a single frame only if its drop is not a burst and the frame after it is
    # kept: P(length 1) = (1 - b)(1 - p), so the runs of >= 2 are Binomial(runs, q).
    q = 1 - (1 - b) * (1 - p)
    multi = int(np.count_nonzero(runs >= MIN_BURST_FRAMES))
    assert abs(multi - len(runs) * q) < 5 * math.sqrt(len(runs) * q * (1 - q))
    # Lost fraction against the renewal formula; the count of lost frames is compound
    # (events ~ Poisson-like, each losing L frames), variance ~ trials * p * E[L^2].
    mean_sq_len = (1 - b) * 1.0 + b * np.mean(
        np.arange(MIN_BURST_FRAMES, MAX_BURST_FRAMES + 1) ** 2
    )
    lost = total - len(s)
    sigma_lost = math.sqrt(total * p * mean_sq_len)
    assert abs(lost - total * clock.expected_drop_fraction) < 5 * sigma_lost
    # Bursts: every length 2-5 occurs; longer runs need a drop right after a burst (~p).
    lengths, counts = np.unique(runs, return_counts=True)
    by_len = dict(zip(lengths.tolist(), counts.tolist(), strict=True))
    for n in range(MIN_BURST_FRAMES, MAX_BURST_FRAMES + 1):
        assert by_len.get(n, 0) > 0
    longer = sum(c for n, c in by_len.items() if n > MAX_BURST_FRAMES)
    assert longer < 0.05 * len(runs)


def test_bursts_alone_are_runs_of_2_to_5() -> None:
    # Every drop a burst; a burst right after a burst (chance p) is the only way past 5.
    clock = SensorClock(drop_prob=0.001, burst_drop_prob=1.0)
    s = frame_times(clock, 3600.0, np.random.default_rng(9))
    runs = _runs_of_missing(s.frame_index)
    assert len(runs) > 50
    assert runs.min() >= MIN_BURST_FRAMES
    assert np.count_nonzero(runs > MAX_BURST_FRAMES) <= 2


def test_without_bursts_every_gap_is_one_frame() -> None:
    clock = SensorClock(drop_prob=0.01, burst_drop_prob=0.0)
    s = frame_times(clock, 600.0, np.random.default_rng(3))
    runs = _runs_of_missing(s.frame_index)
    assert len(runs) > 0
    # Two single drops back to back happen with p^2 per frame: allow a handful.
    assert np.count_nonzero(runs > 1) <= 3


def test_device_stamps_wrap_and_unwrap_to_the_true_device_clock() -> None:
    # Start 2 s before the 32-bit wrap so a 10 s run crosses it.
    clock = SensorClock(device_offset_us=2**32 - 2_000_000, drift_ppm=-37.0, drop_prob=0.05)
    s = frame_times(clock, 10.0, np.random.default_rng(4))
    raw = s.device_ts_us.astype(np.int64)
    assert np.any(np.diff(raw) < 0)  # it wrapped
    unwrapped = unwrap_device_us(s.device_ts_us)
    assert unwrapped.dtype == np.int64
    assert np.all(np.diff(unwrapped) > 0)
    np.testing.assert_array_equal(unwrapped, device_clock_us(clock, s.exposure_true_s))
    # ... and that clock is the true time scaled by the oscillator, from its origin.
    expected = clock.device_offset_us + s.exposure_true_s * 1e6 / (1 - 37e-6)
    np.testing.assert_allclose(unwrapped, expected, rtol=0, atol=1.0)
    np.testing.assert_array_equal(unwrapped % 2**32, raw)


def test_unwrap_with_fewer_bits_and_edge_cases() -> None:
    truth = np.arange(0, 10 * 2**16, 20_000, dtype=np.int64) + 12345
    wrapped = (truth % 2**16).astype(np.uint32)
    np.testing.assert_array_equal(unwrap_device_us(wrapped, wrap_bits=16), truth)
    assert unwrap_device_us(np.zeros(0, dtype=np.uint32)).shape == (0,)
    with pytest.raises(ValueError, match="wrap_bits"):
        unwrap_device_us(wrapped, wrap_bits=33)
    with pytest.raises(ValueError, match="device_ts_us"):
        unwrap_device_us(np.array([1.5, 2.5]))
    with pytest.raises(ValueError, match="device_ts_us"):
        unwrap_device_us(np.array([2**16], dtype=np.uint32), wrap_bits=16)


def test_host_stamps_are_monotonic_with_the_configured_latency_and_jitter() -> None:
    clock = SensorClock(host_latency_s=0.02, host_jitter_s=0.002, drop_prob=0.0)
    s = frame_times(clock, 600.0, np.random.default_rng(5))
    assert np.all(np.diff(s.host_ts_ns) >= 0)
    latency = s.host_ts_ns * 1e-9 - s.exposure_true_s
    n = len(s)
    # Mean of n normals: standard error jitter / sqrt(n); std: ~ jitter / sqrt(2 n).
    assert abs(latency.mean() - 0.02) < 5 * 0.002 / math.sqrt(n) + 1e-9
    assert abs(latency.std(ddof=1) - 0.002) < 5 * 0.002 / math.sqrt(2 * n) + 1e-9
    assert latency.min() >= 0


def test_host_stamps_never_go_back_or_precede_exposure_under_huge_jitter() -> None:
    # Jitter far above the period would reorder stamps and push latencies below 0.
    clock = SensorClock(host_latency_s=0.005, host_jitter_s=0.05, drop_prob=0.0)
    s = frame_times(clock, 60.0, np.random.default_rng(6))
    assert np.all(np.diff(s.host_ts_ns) >= 0)
    latency_ns = s.host_ts_ns - np.rint(s.exposure_true_s * 1e9).astype(np.int64)
    assert latency_ns.min() >= 0
    # The enforcement did something: stamps that would have gone back tie with the previous.
    assert np.count_nonzero(np.diff(s.host_ts_ns) == 0) > 0


def test_truth_at_interpolates_a_linear_motion_exactly() -> None:
    tk = np.linspace(0.0, 2.0, 61)
    velocity = np.array([[0.5, -0.2, 1.0], [0.0, 0.3, -0.7]])  # (J=2, 3) m/s
    start = np.array([[1.0, 0.9, 0.0], [-1.0, 1.5, 2.0]])
    truth = start[None] + tk[:, None, None] * velocity[None]
    t = np.array([0.0, 0.0123, 1.0 / 3.0, 1.5, 1.99999, 2.0])
    got = truth_at(t, tk, truth)
    assert got.shape == (6, 2, 3)
    np.testing.assert_allclose(got, start[None] + t[:, None, None] * velocity[None], atol=1e-12)
    # At the truth's own times it returns the samples themselves.
    np.testing.assert_allclose(truth_at(tk, tk, truth), truth, atol=1e-12)


def test_truth_at_uses_each_sensors_own_instants() -> None:
    tk = np.linspace(0.0, 5.0, 151)
    truth = np.zeros((151, 20, 3))
    truth[:, :, 0] = tk[:, None]  # x = t
    a = frame_times(random_clock(np.random.default_rng(7)), 4.0, np.random.default_rng(8))
    got = truth_at(a.exposure_true_s, tk, truth)
    np.testing.assert_allclose(got[:, 0, 0], a.exposure_true_s, atol=1e-12)


def test_truth_at_validation() -> None:
    tk = np.array([0.0, 1.0])
    truth = np.zeros((2, 20, 3))
    with pytest.raises(ValueError, match="times_s"):
        truth_at(np.array([1.5]), tk, truth)
    with pytest.raises(ValueError, match="truth_times_s"):
        truth_at(np.array([0.5]), np.array([1.0, 0.0]), truth)
    with pytest.raises(ValueError, match="truth"):
        truth_at(np.array([0.5]), tk, np.zeros((3, 20, 3)))
    with pytest.raises(ValueError, match="times_s"):
        truth_at(np.zeros((2, 2)), tk, truth)


def test_determinism_with_a_seeded_generator() -> None:
    def run(seed: int) -> tuple[SensorClock, ClockSamples]:
        rng = np.random.default_rng(seed)
        clock = random_clock(rng)
        return clock, frame_times(clock, 30.0, rng)

    (c1, s1), (c2, s2), (c3, s3) = run(11), run(11), run(12)
    assert c1 == c2
    assert c1 != c3
    for name in ("exposure_true_s", "frame_index", "device_ts_us", "host_ts_ns"):
        np.testing.assert_array_equal(getattr(s1, name), getattr(s2, name))
    assert not np.array_equal(s1.host_ts_ns[:10], s3.host_ts_ns[:10])


def test_random_clock_is_plausible_and_overridable() -> None:
    rng = np.random.default_rng(13)
    for _ in range(50):
        c = random_clock(rng)
        assert c.nominal_fps == 30.0
        assert 0 <= c.phase_s < 1 / 30.0
        assert -50 <= c.drift_ppm <= 50
        assert 0 <= c.device_offset_us < 2**32
        assert 0.015 <= c.host_latency_s <= 0.03
        assert 0.001 <= c.host_jitter_s <= 0.003
    a = random_clock(np.random.default_rng(14))
    b = random_clock(np.random.default_rng(14), drop_prob=0.0, drift_ppm=5.0)
    assert b.drop_prob == 0.0
    assert b.drift_ppm == 5.0
    assert (a.phase_s, a.device_offset_us) == (b.phase_s, b.device_offset_us)
    slow = random_clock(np.random.default_rng(15), nominal_fps=15.0, device_wrap_bits=24)
    assert 0 <= slow.phase_s < 1 / 15.0
    assert slow.device_offset_us < 2**24
    with pytest.raises(ValueError, match="no_such_field"):
        random_clock(rng, no_such_field=1.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("nominal_fps", 0.0),
        ("nominal_fps", math.inf),
        ("phase_s", -0.1),
        ("drift_ppm", -1e6),
        ("drift_ppm", math.nan),
        ("device_offset_us", -1),
        ("device_offset_us", 2**32),
        ("device_offset_us", 1.5),
        ("device_wrap_bits", 33),
        ("device_wrap_bits", 0),
        ("host_latency_s", -0.001),
        ("host_jitter_s", -0.001),
        ("drop_prob", 1.0),
        ("drop_prob", -0.1),
        ("burst_drop_prob", 1.5),
    ],
)
def test_validation_names_the_field(field: str, value: float) -> None:
    bad: dict[str, Any] = {field: value}
    with pytest.raises(ValueError, match=field):
        SensorClock(**bad)


def test_frame_times_validation() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="duration_s"):
        frame_times(SensorClock(), -1.0, rng)
    with pytest.raises(ValueError, match="device_wrap_bits"):
        frame_times(SensorClock(device_wrap_bits=16), 1.0, rng)
    empty = frame_times(SensorClock(phase_s=2.0), 1.0, rng)
    assert len(empty) == 0
    assert empty.host_ts_ns.shape == (0,)
