"""kinectd.sync.motion_offsets: sensor clock offsets from the body's motion."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.sync.motion_offsets import estimate_clock_offsets, motion_offset, motion_signal

PERIOD_NS = 33_333_333


def _motion(t_s: npt.NDArray[np.float64], seed: int = 3) -> npt.NDArray[np.float64]:
    """(T, 20, 3) joints of a smooth, non-periodic motion: the body centre wanders and bobs
    (sums of sinusoids of incommensurate frequencies), each joint sways about it."""
    rng = np.random.default_rng(seed)
    freqs = rng.uniform(0.15, 1.4, size=(20 + 1, 3, 3))
    phases = rng.uniform(0, 2 * np.pi, size=freqs.shape)
    amps = np.concatenate([np.full((1, 3, 3), 0.15), np.full((20, 3, 3), 0.05)])
    waves = (amps * np.sin(2 * np.pi * freqs * t_s[:, None, None, None] + phases)).sum(-1)
    rest = rng.normal(scale=0.3, size=(20, 3))
    return np.asarray(waves[:, :1] + waves[:, 1:] + rest, dtype=np.float64)  # (T, 20, 3)


def _rotated(joints: npt.NDArray[np.float64], yaw: float) -> npt.NDArray[np.float64]:
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.asarray(joints @ r.T + np.array([0.4, -0.2, 2.5]), dtype=np.float64)


def _sensor(
    seconds: float, phase_ns: int, offset_ns: int, noise_m: float, yaw: float, seed: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """A sensor capturing at 30 fps from ``phase_ns`` (true time), stamping offset_ns late."""
    capture_ns = phase_ns + np.arange(int(seconds * 30)) * PERIOD_NS
    joints = _rotated(_motion(capture_ns / 1e9), yaw)
    joints += np.random.default_rng(seed).normal(scale=noise_m, size=joints.shape)
    return (capture_ns + offset_ns).astype(np.int64), joints


@pytest.mark.parametrize(
    ("offset_ms", "noise_m", "tolerance_ms"),
    [(1.0, 0.002, 0.5), (40.0, 0.002, 0.5), (-17.5, 0.002, 0.5), (40.0, 0.01, 1.0)],
)
def test_a_known_offset_is_found_at_sub_frame_resolution(
    offset_ms: float, noise_m: float, tolerance_ms: float
) -> None:
    offset_ns = int(offset_ms * 1e6)
    ref = _sensor(20, 0, 0, noise_m, 0.0, 1)
    other = _sensor(20, 11_000_000, offset_ns, noise_m, 2.1, 2)  # other pose, other phase
    found = estimate_clock_offsets({"a": ref, "b": other})
    b = found["b"]
    assert b is not None
    assert b.reliable
    assert b.offset_ms == pytest.approx(offset_ms, abs=tolerance_ms)
    assert b.correlation > 0.9
    assert found["a"] is not None
    assert found["a"].offset_ns == 0.0


def test_no_motion_is_not_reliable_and_no_overlap_is_none() -> None:
    t = np.arange(90) * PERIOD_NS
    still = np.ones((90, 20, 3)) + np.random.default_rng(0).normal(scale=0.002, size=(90, 20, 3))
    moving = _sensor(3, 0, 0, 0.0, 0.0, 1)
    result = motion_offset(motion_signal(*moving), motion_signal(t, still))
    assert result is not None
    assert not result.reliable
    late = (t + 60 * 10**9, moving[1])
    assert motion_offset(motion_signal(*moving), motion_signal(*late)) is None


def test_untracked_frames_and_gaps_do_not_break_the_estimate() -> None:
    ref = _sensor(20, 0, 0, 0.002, 0.0, 1)
    times, joints = _sensor(20, 5_000_000, 40_000_000, 0.002, 1.0, 2)
    joints[100:130] = np.nan  # a second without a skeleton
    keep = np.ones(len(times), dtype=bool)
    keep[300:302] = False  # two dropped frames
    found = estimate_clock_offsets({"a": ref, "b": (times[keep], joints[keep])})["b"]
    assert found is not None
    assert found.reliable
    assert found.offset_ms == pytest.approx(40.0, abs=0.5)


def test_periodic_motion_is_flagged_ambiguous() -> None:
    """A metronome-like bob repeats every 0.8 s: lags a period apart fit as well."""
    t = np.arange(600) * PERIOD_NS

    def bob(times_ns: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        y = 0.1 * np.sin(2 * np.pi * times_ns / 0.8e9)
        joints = np.zeros((len(times_ns), 20, 3))
        joints[..., 1] = y[:, None]
        joints[..., 2] = 2.5
        return joints

    found = motion_offset(motion_signal(t, bob(t)), motion_signal(t + 10**7, bob(t)))
    assert found is not None
    assert found.correlation > 0.99
    assert found.rival_correlation > 0.99
    assert not found.reliable
