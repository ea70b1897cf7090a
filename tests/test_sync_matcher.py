"""Frame-set matching of free-running sensors: grouping, waiting, drops, offsets, determinism."""

from __future__ import annotations

import itertools
import statistics
from collections import Counter
from collections.abc import Iterable, Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kinectd.sim.clocks import SensorClock, frame_times, random_clock
from kinectd.sync import (
    DEFAULT_FRAME_PERIOD_NS,
    DEFAULT_TOLERANCE_NS,
    DEFAULT_WAIT_BUDGET_NS,
    FrameSet,
    FrameSetMatcher,
    MatcherParams,
)
from kinectd.validation import ParamError

PERIOD_NS = DEFAULT_FRAME_PERIOD_NS
MS = 1_000_000

Item = tuple[str, int]  # (sensor, device frame index): identifies a frame
Frame = tuple[int, str, int]  # (host stamp ns, sensor, device frame index)


def _clock(phase_ms: float, *, jitter_ms: float = 0.0, drift_ppm: float = 0.0) -> SensorClock:
    return SensorClock(
        phase_s=phase_ms * 1e-3,
        drift_ppm=drift_ppm,
        host_latency_s=0.02,
        host_jitter_s=jitter_ms * 1e-3,
        drop_prob=0.0,
    )


def _frames(clocks: dict[str, SensorClock], duration_s: float, seed: int = 0) -> list[Frame]:
    """Every sensor's frames, in host-stamp order (ties: sensor name)."""
    rng = np.random.default_rng(seed)
    frames: list[Frame] = []
    for name, clock in clocks.items():
        samples = frame_times(clock, duration_s, rng)
        stamps = samples.host_ts_ns.tolist()
        indices = samples.frame_index.tolist()
        frames += [(int(ts), name, int(i)) for ts, i in zip(stamps, indices, strict=True)]
    return sorted(frames)


def _random_frames(n: int, duration_s: float, seed: int, **overrides: float) -> list[Frame]:
    rng = np.random.default_rng(seed)
    clocks = {f"k{i}": random_clock(rng, **overrides) for i in range(n)}
    return _frames(clocks, duration_s, seed)


def _replay(matcher: FrameSetMatcher[Item], frames: Iterable[Frame]) -> list[FrameSet[Item]]:
    """Push in the given order with now = the newest stamp seen, then flush."""
    sets: list[FrameSet[Item]] = []
    now_ns: int | None = None
    for ts_ns, name, index in frames:
        now_ns = ts_ns if now_ns is None else max(now_ns, ts_ns)
        sets += matcher.push(name, ts_ns, (name, index), now_ns)
    return sets + matcher.flush()


def _run_live(
    matcher: FrameSetMatcher[Item],
    arrivals: Iterable[tuple[int, Frame]],
    *,
    poll_step_ns: int = MS,
) -> list[tuple[int, FrameSet[Item]]]:
    """Push frames at their arrival times and poll every ``poll_step_ns`` in between;
    returns (time of emission, set) pairs, then the flushed rest (stamped -1)."""
    emitted: list[tuple[int, FrameSet[Item]]] = []
    clock_ns: int | None = None
    for arrival_ns, (ts_ns, name, index) in sorted(arrivals):
        while clock_ns is not None and clock_ns + poll_step_ns < arrival_ns:
            clock_ns += poll_step_ns
            emitted += [(clock_ns, s) for s in matcher.poll(clock_ns)]
        clock_ns = arrival_ns
        emitted += [(arrival_ns, s) for s in matcher.push(name, ts_ns, (name, index), arrival_ns)]
    return emitted + [(-1, s) for s in matcher.flush()]


def _check_sets(sets: Sequence[FrameSet[Item]], params: MatcherParams) -> None:
    """The contract every output must meet."""
    used: set[Item] = set()
    previous_ns: int | None = None
    for frame_set in sets:
        assert set(frame_set.frames) == set(frame_set.timestamps_ns)
        assert frame_set.frames, "no empty sets"
        assert len(frame_set.frames) >= params.min_sensors
        assert frame_set.missing == tuple(s for s in params.sensors if s not in frame_set.frames)
        for name, item in frame_set.frames.items():
            assert item[0] == name
            assert item not in used, f"{item} used twice"
            used.add(item)
            offset_ns = frame_set.timestamps_ns[name] - frame_set.reference_ns
            assert abs(offset_ns) <= params.tolerance_ns
        if previous_ns is not None:
            assert frame_set.reference_ns > previous_ns
        previous_ns = frame_set.reference_ns


def _check_accounting(matcher: FrameSetMatcher[Item]) -> None:
    s = matcher.stats
    dropped = (
        s.frames_dropped_late
        + s.frames_dropped_duplicate
        + s.frames_dropped_backwards
        + s.frames_dropped_future
        + s.frames_dropped_tolerance
        + s.frames_dropped_sparse
    )
    accounted = s.frames_matched + dropped + s.frames_unknown_sensor + matcher.pending_frames
    assert accounted == s.frames_pushed


def _changes(values: Sequence[int]) -> int:
    return sum(x != y for x, y in itertools.pairwise(values))


def _index_offsets(sets: Iterable[FrameSet[Item]], first: str, second: str) -> Counter[int]:
    """How the two sensors' frame counters pair up in the sets holding both."""
    return Counter(
        fs.frames[second][1] - fs.frames[first][1]
        for fs in sets
        if first in fs.frames and second in fs.frames
    )


# --------------------------------------------------------------------------------------
# Parameters


def test_params_defaults() -> None:
    params = MatcherParams(sensors=("a", "b"))
    assert params.tolerance_ns == DEFAULT_TOLERANCE_NS == PERIOD_NS // 2 + 1
    assert params.wait_budget_ns == DEFAULT_WAIT_BUDGET_NS
    assert params.min_sensors == 1
    assert dict(params.clock_offsets_ns) == {}


def test_params_keep_their_own_copies() -> None:
    sensors = ["a", "b"]
    offsets = {"b": 5}
    params = MatcherParams(sensors=sensors, clock_offsets_ns=offsets)  # type: ignore[arg-type]
    sensors.append("c")
    offsets["b"] = 7
    assert params.sensors == ("a", "b")
    assert params.clock_offsets_ns["b"] == 5


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"sensors": ()}, "sensors"),
        ({"sensors": "ab"}, "sensors"),
        ({"sensors": ("a", "a")}, "sensors"),
        ({"sensors": ("a", "")}, "sensors"),
        ({"sensors": ("a", 3)}, "sensors"),
        ({"tolerance_ns": 0}, "tolerance_ns"),
        ({"tolerance_ns": 2 * PERIOD_NS}, "tolerance_ns"),
        ({"tolerance_ns": 1.5e7}, "tolerance_ns"),
        ({"tolerance_ns": True}, "tolerance_ns"),
        ({"wait_budget_ns": -1}, "wait_budget_ns"),
        ({"min_sensors": 0}, "min_sensors"),
        ({"min_sensors": 3}, "min_sensors"),
        ({"frame_period_ns": 0}, "frame_period_ns"),
        ({"absent_after_ns": PERIOD_NS - 1}, "absent_after_ns"),
        ({"relearn_phase_after_ns": 10 * MS}, "relearn_phase_after_ns"),
        ({"clock_offsets_ns": {"zz": 1}}, "clock_offsets_ns"),
        ({"clock_offsets_ns": {"b": 1.5}}, "clock_offsets_ns.b"),
        ({"clock_offsets_ns": [("b", 1)]}, "clock_offsets_ns"),
    ],
)
def test_params_reject_impossible_values(overrides: dict[str, object], key: str) -> None:
    fields: dict[str, object] = {"sensors": ("a", "b"), **overrides}
    with pytest.raises(ParamError) as err:
        MatcherParams(**fields)  # type: ignore[arg-type]
    assert err.value.key == key
    assert key in str(err.value)


# --------------------------------------------------------------------------------------
# Grouping


@pytest.mark.parametrize("seed", range(8))
def test_four_free_running_sensors_without_drops_give_complete_sets(seed: int) -> None:
    frames = _random_frames(4, 10.0, seed, drop_prob=0.0)
    params = MatcherParams(sensors=("k0", "k1", "k2", "k3"))
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    sets = _replay(matcher, frames)
    _check_sets(sets, params)
    _check_accounting(matcher)
    per_sensor = len(frames) // 4
    assert abs(len(sets) - per_sensor) <= 1
    complete = sum(fs.complete for fs in sets)
    assert complete >= 0.95 * len(sets)
    assert matcher.stats.frames_matched >= 0.99 * len(frames)
    assert matcher.stats.complete_sets == complete == sum(not fs.missing for fs in sets)
    # The pairing of the sensors' frame counters changes only when drift moves the cut
    # (rarely, and for good): never back and forth.
    for other in ("k1", "k2", "k3"):
        pairing = [fs.frames[other][1] - fs.frames["k0"][1] for fs in sets if fs.complete]
        assert _changes(pairing) <= 1


@pytest.mark.parametrize("phase_ms", [15.0, 16.0, 16.6, 16.7, 17.5])
def test_two_sensors_half_a_period_apart_do_not_alternate(phase_ms: float) -> None:
    # At a half-period offset each frame of b is as near a's previous frame as its next, and
    # 3 ms jitter moves it back and forth across the tolerance edge of a nearest-set rule.
    clocks = {"a": _clock(0.0, jitter_ms=3.0), "b": _clock(phase_ms, jitter_ms=3.0)}
    frames = _frames(clocks, 20.0, seed=1)
    params = MatcherParams(sensors=("a", "b"))
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    sets = _replay(matcher, frames)
    _check_sets(sets, params)
    complete = [fs for fs in sets if fs.complete]
    assert len(complete) >= 0.98 * len(sets)
    # The first frames may pick the looser pairing; it then changes once, for good.
    pairing = [fs.frames["b"][1] - fs.frames["a"][1] for fs in complete]
    assert _changes(pairing) <= 1
    spans_ns = [fs.timestamps_ns["b"] - fs.timestamps_ns["a"] for fs in complete[-100:]]
    assert abs(statistics.mean(spans_ns)) <= PERIOD_NS / 2 + MS
    assert matcher.stats.frames_dropped_duplicate == 0


def test_a_sensor_almost_a_period_behind_pairs_with_the_next_frame() -> None:
    # b exposes 30 ms after a, i.e. 3.3 ms before a's next frame: that is its partner.
    clocks = {"a": _clock(1.0, jitter_ms=1.0), "b": _clock(31.0, jitter_ms=1.0)}
    sets = _replay(FrameSetMatcher(MatcherParams(sensors=("a", "b"))), _frames(clocks, 5.0))
    assert _index_offsets(sets, "a", "b") == Counter({-1: len(sets) - 2})
    spans_ns = [abs(fs.timestamps_ns["b"] - fs.timestamps_ns["a"]) for fs in sets if fs.complete]
    assert max(spans_ns) < 8 * MS
    # a's first frame and b's last have no partner.
    assert (sets[0].missing, sets[-1].missing) == (("b",), ("a",))


def test_the_cut_follows_drift_without_losing_frames() -> None:
    # 100 ppm relative drift slides b by a whole period in ~11 min; in 2 min it moves 12 ms,
    # from 9 ms behind a to 21 ms behind (12 ms ahead of a's next frame): the pairing changes
    # once, by moving the cut, past the middle of the period plus the hysteresis.
    clocks = {"a": _clock(0.0, jitter_ms=1.0), "b": _clock(9.0, jitter_ms=1.0, drift_ppm=100.0)}
    frames = _frames(clocks, 120.0, seed=2)
    params = MatcherParams(sensors=("a", "b"))
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    sets = _replay(matcher, frames)
    _check_sets(sets, params)
    offsets = _index_offsets(sets, "a", "b")
    assert set(offsets) == {0, -1}
    # Changed once (no back and forth): the pairing is a step function of time.
    pairing = [fs.frames["b"][1] - fs.frames["a"][1] for fs in sets if fs.complete]
    assert _changes(pairing) == 1
    assert matcher.stats.frames_matched == len(frames)


def test_dropped_frames_leave_their_sensor_missing() -> None:
    clocks = {"a": _clock(0.0), "b": _clock(5.0), "c": _clock(10.0)}
    lost = {("b", 10), ("b", 20), ("b", 21), ("b", 22), ("c", 21)}
    frames = [f for f in _frames(clocks, 2.0) if (f[1], f[2]) not in lost]
    params = MatcherParams(sensors=("a", "b", "c"))
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    sets = _replay(matcher, frames)
    _check_sets(sets, params)
    by_index = {fs.frames["a"][1]: fs for fs in sets}
    assert len(by_index) == len(sets) == 60
    for index, frame_set in by_index.items():
        # Never merged with a neighbouring frame of the same sensor.
        assert {item[1] for item in frame_set.frames.values()} == {index}
        expected_missing = tuple(s for s in ("b", "c") if (s, index) in lost)
        assert frame_set.missing == expected_missing


def test_reference_advances_one_period_even_when_a_sensor_is_missing() -> None:
    clocks = {"a": _clock(0.0), "b": _clock(12.0)}
    frames = [f for f in _frames(clocks, 2.0) if f[1:] not in {("b", 30), ("b", 31)}]
    sets = _replay(FrameSetMatcher(MatcherParams(sensors=("a", "b"))), frames)
    assert [fs.frames["a"][1] for fs in sets if not fs.complete] == [30, 31]
    steps_ns = [b.reference_ns - a.reference_ns for a, b in itertools.pairwise(sets)]
    assert max(abs(step - PERIOD_NS) for step in steps_ns) < 10_000  # 10 us
    # Centred between the sensors' phases (a at 0, b at 12 ms), missing b or not.
    offsets_ns = [fs.reference_ns - fs.timestamps_ns["a"] for fs in sets]
    assert max(abs(offset_ns - 6 * MS) for offset_ns in offsets_ns) < 10_000


def test_clock_offsets_bring_remote_stamps_onto_the_fusion_clock() -> None:
    clocks = {"a": _clock(0.0, jitter_ms=2.0), "b": _clock(8.0, jitter_ms=2.0)}
    local = _frames(clocks, 3.0, seed=4)
    offset_ns = 7_300_000_123  # the remote host's clock reads this much behind
    remote = sorted((ts - offset_ns if name == "b" else ts, name, i) for ts, name, i in local)
    params = MatcherParams(sensors=("a", "b"), clock_offsets_ns={"b": offset_ns})
    # Replayed in local order (the fusion host sees them so), with the remote stamps.
    remote_by_item = {(name, i): ts for ts, name, i in remote}
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    sets: list[FrameSet[Item]] = []
    for ts, name, i in local:
        sets += matcher.push(name, remote_by_item[(name, i)], (name, i), ts)
    sets += matcher.flush()
    expected = _replay(FrameSetMatcher(MatcherParams(sensors=("a", "b"))), local)
    assert sets == expected  # the same sets, stamps reported on the fusion clock
    _check_sets(sets, params)


# --------------------------------------------------------------------------------------
# Live: waiting, stalls, out-of-order arrival


def test_out_of_order_arrival_across_sensors_still_matches() -> None:
    # b's frames reach the fusion host 20 ms after a's frames of the same instant.
    clocks = {"a": _clock(0.0, jitter_ms=1.0), "b": _clock(1.0, jitter_ms=1.0)}
    frames = _frames(clocks, 3.0, seed=5)
    arrivals = [(ts + (20 * MS if name == "b" else 0), (ts, name, i)) for ts, name, i in frames]
    params = MatcherParams(sensors=("a", "b"))
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    emitted = _run_live(matcher, arrivals)
    sets = [fs for _, fs in emitted]
    _check_sets(sets, params)
    assert all(fs.complete for fs in sets)
    assert _index_offsets(sets, "a", "b") == Counter({0: len(sets)})
    # Each set leaves when b's frame arrives, well inside the wait budget.
    delays_ns = [at - fs.reference_ns for at, fs in emitted if at >= 0]
    assert len(delays_ns) >= len(sets) - 1
    assert max(delays_ns) < 25 * MS


def test_a_stalled_sensor_delays_sets_by_at_most_the_budget_and_then_not_at_all() -> None:
    clocks = {"a": _clock(0.0), "b": _clock(2.0), "c": _clock(4.0)}
    stop_ns = 1_000 * MS  # c's capture stalls here...
    resume_ns = 1_500 * MS  # ...and comes back here (same phase: a USB hiccup)
    frames = [f for f in _frames(clocks, 2.5) if f[1] != "c" or not stop_ns <= f[0] < resume_ns]
    params = MatcherParams(sensors=("a", "b", "c"))
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    emitted = _run_live(matcher, [(ts, (ts, n, i)) for ts, n, i in frames])
    _check_sets([fs for _, fs in emitted], params)
    budget_ns = params.wait_budget_ns + 2 * MS  # from c's due time: 2 ms after the centre
    for at_ns, frame_set in emitted:
        delay_ns = at_ns - frame_set.reference_ns
        if frame_set.complete:
            assert delay_ns < 5 * MS  # out with c's frame
        elif at_ns >= 0:
            assert delay_ns <= budget_ns + MS  # polled every 1 ms
    waited = [fs for at, fs in emitted if not fs.complete and at - fs.reference_ns > 10 * MS]
    incomplete = [fs for _, fs in emitted if not fs.complete]
    # Only until c counts as absent (absent_after_ns): afterwards sets leave at once.
    assert 1 <= len(waited) <= params.absent_after_ns // PERIOD_NS + 1
    assert len(incomplete) >= 14
    # c rejoins: its frames are matched again, with its old phase.
    after = [fs for _, fs in emitted if fs.reference_ns > resume_ns + 2 * PERIOD_NS]
    assert after
    assert all(fs.complete for fs in after)
    assert matcher.stats.frames_dropped_late <= 1


def test_a_restarted_sensor_is_matched_again_at_its_new_phase() -> None:
    a = _frames({"a": _clock(0.0, jitter_ms=1.0)}, 6.0, seed=6)
    b_old = [
        f for f in _frames({"b": _clock(6.0, jitter_ms=1.0)}, 6.0, seed=7) if f[0] < 2_000 * MS
    ]
    # b's capture process restarts: silent for 1.5 s, then exposing 14 ms later.
    b_new = _frames({"b": _clock(20.0, jitter_ms=1.0)}, 6.0, seed=8)
    b_new = [(ts, name, i + 10_000) for ts, name, i in b_new if ts >= 3_500 * MS]
    params = MatcherParams(sensors=("a", "b"))
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    sets = _replay(matcher, sorted(a + b_old + b_new))
    _check_sets(sets, params)
    _check_accounting(matcher)
    silent = [fs for fs in sets if 2_100 * MS < fs.reference_ns < 3_400 * MS]
    assert silent
    assert all(fs.missing == ("b",) for fs in silent)
    rejoined = [fs for fs in sets if 3_600 * MS < fs.reference_ns < 5_900 * MS]
    assert len(rejoined) >= 60
    assert all(fs.complete for fs in rejoined)
    assert matcher.stats.frames_dropped_late + matcher.stats.frames_dropped_tolerance <= 1


def test_waiting_is_bounded_by_the_budget_without_further_frames() -> None:
    params = MatcherParams(sensors=("a", "b"))
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    t0 = 5_000 * MS
    assert matcher.push("a", t0, ("a", 0), t0) == []  # b not heard yet: the grid waits
    # b's phase is unknown: its frame is due up to half a period after the slot's centre.
    due_ns = t0 + PERIOD_NS // 2 + params.wait_budget_ns
    assert matcher.poll(due_ns - 1) == []
    (first,) = matcher.poll(due_ns)
    assert first.missing == ("b",)
    assert first.frames == {"a": ("a", 0)}
    assert matcher.push("a", t0 + PERIOD_NS, ("a", 1), t0 + PERIOD_NS) == []
    assert matcher.poll(due_ns + PERIOD_NS - 1) == []
    assert len(matcher.poll(due_ns + PERIOD_NS)) == 1


def test_a_lost_frame_is_given_up_on_a_budget_after_it_was_due() -> None:
    # a exposes 6 ms before the slot's centre, b 6 ms after; frames arrive 3 ms after their
    # stamps. Waiting for a lost frame costs the budget past its own due time (its phase plus
    # its lag), not the rest of the slot.
    params = MatcherParams(sensors=("a", "b"), wait_budget_ns=8 * MS)
    offset_ns = {"a": -6 * MS, "b": 6 * MS}
    lag_ns = 3 * MS

    def push(name: str, k: int) -> list[FrameSet[Item]]:
        ts = t0 + k * PERIOD_NS + offset_ns[name]
        return matcher.push(name, ts, (name, k), ts + lag_ns)

    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    t0 = 1_000 * MS
    for k in range(20):
        assert all(fs.complete for fs in push("a", k) + push("b", k))
    # b's frame 20 is lost: given up on 6 + 3 + 8 ms after the centre.
    ref_ns = t0 + 20 * PERIOD_NS
    assert push("a", 20) == []
    assert matcher.poll(ref_ns + 17 * MS - 1) == []
    (frame_set,) = matcher.poll(ref_ns + 17 * MS)
    assert (frame_set.reference_ns, frame_set.missing) == (ref_ns, ("b",))
    # a's frame 21 is lost: it was due at -6 + 3 + 8 = 5 ms, so b's frame (at 9 ms) goes out
    # at once.
    assert all(fs.complete for fs in matcher.poll(ref_ns + PERIOD_NS))
    (frame_set,) = push("b", 21)
    assert (frame_set.reference_ns, frame_set.missing) == (ref_ns + PERIOD_NS, ("a",))
    _check_accounting(matcher)


# --------------------------------------------------------------------------------------
# Drops and counters


def _established(params: MatcherParams, slots: int = 10) -> tuple[FrameSetMatcher[Item], int]:
    """A matcher that has matched ``slots`` sets of sensors exposing together; returns it and
    the stamp of the next slot."""
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    t0 = 1_000 * MS
    for k in range(slots):
        for name in params.sensors:
            ts = t0 + k * PERIOD_NS
            assert all(fs.reference_ns == ts for fs in matcher.push(name, ts, (name, k), ts))
    return matcher, t0 + slots * PERIOD_NS


def test_unknown_sensor_is_counted_and_never_raises() -> None:
    params = MatcherParams(sensors=("a", "b"))
    matcher, t = _established(params)
    assert matcher.push("zz", t, ("zz", 0), t) == []
    assert matcher.stats.frames_unknown_sensor == 1
    assert matcher.pending_frames == 0
    _check_accounting(matcher)


def test_second_frame_of_a_sensor_in_one_set_keeps_the_nearer() -> None:
    params = MatcherParams(sensors=("a", "b"))
    matcher, t = _established(params)
    assert matcher.push("a", t - 6 * MS, ("a", 100), t) == []
    assert matcher.push("a", t + 1 * MS, ("a", 101), t) == []
    (frame_set,) = matcher.push("b", t, ("b", 100), t)
    assert frame_set.frames == {"a": ("a", 101), "b": ("b", 100)}
    assert matcher.stats.frames_dropped_duplicate == 1
    # One arriving after its set left is a duplicate too.
    assert matcher.push("a", t + 4 * MS, ("a", 102), t + 4 * MS) == []
    assert matcher.stats.frames_dropped_duplicate == 2
    assert matcher.pending_frames == 0
    _check_accounting(matcher)


def test_frame_for_an_emitted_set_is_late() -> None:
    params = MatcherParams(sensors=("a", "b"))
    matcher, t = _established(params)
    assert matcher.push("a", t, ("a", 100), t) == []
    (frame_set,) = matcher.poll(t + params.wait_budget_ns)
    assert frame_set.missing == ("b",)
    t_late = t + params.wait_budget_ns + MS
    assert matcher.push("b", t + 2 * MS, ("b", 100), t_late) == []
    assert matcher.stats.frames_dropped_late == 1
    # b's next frame is matched normally.
    t1 = t + PERIOD_NS
    assert matcher.push("a", t1, ("a", 101), t1) == []
    (next_set,) = matcher.push("b", t1, ("b", 101), t1)
    assert next_set.complete
    _check_accounting(matcher)


def test_stamps_going_backwards_are_dropped_and_the_stream_goes_on() -> None:
    params = MatcherParams(sensors=("a", "b"))
    matcher, t = _established(params)
    assert matcher.push("a", t - 50 * MS, ("a", 99), t) == []
    assert matcher.push("a", t - PERIOD_NS, ("a", 98), t) == []  # a repeated stamp
    assert matcher.stats.frames_dropped_backwards == 2
    assert matcher.push("a", t, ("a", 100), t) == []
    (frame_set,) = matcher.push("b", t, ("b", 100), t)
    assert frame_set.complete
    _check_accounting(matcher)


def test_sets_below_min_sensors_are_discarded() -> None:
    params = MatcherParams(sensors=("a", "b", "c"), min_sensors=2)
    matcher, t = _established(params)
    assert matcher.push("a", t, ("a", 100), t) == []
    assert matcher.poll(t + params.wait_budget_ns) == []
    stats = matcher.stats
    assert (stats.sets_discarded_sparse, stats.frames_dropped_sparse) == (1, 1)
    _check_accounting(matcher)


def test_frames_beyond_the_tolerance_are_dropped() -> None:
    params = MatcherParams(sensors=("a", "b"), tolerance_ns=4 * MS)
    clocks = {"a": _clock(0.0), "b": _clock(6.0)}  # 3 ms either side of the reference
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    shifted = [
        (ts + 2 * MS if (n, i) == ("b", 20) else ts, n, i) for ts, n, i in _frames(clocks, 1)
    ]
    sets = _replay(matcher, sorted(shifted))
    _check_sets(sets, params)
    assert matcher.stats.frames_dropped_tolerance == 1
    assert [fs.frames["a"][1] for fs in sets if not fs.complete] == [20]


def test_flush_emits_everything_pending_in_time_order() -> None:
    # Stamps up to 1 s ahead are trusted here (max_ahead_ns), so that with now_ns far behind
    # them nothing times out; c (configured) never sends.
    params = MatcherParams(sensors=("a", "b", "c"), max_ahead_ns=2 * 10**9)
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    frames = [f for f in _frames({"a": _clock(0.0), "b": _clock(3.0)}, 1.0)]
    for ts, name, i in frames:
        assert matcher.push(name, ts, (name, i), 0) == []
    assert matcher.pending_frames == len(frames)
    sets = matcher.flush()
    _check_sets(sets, params)
    assert matcher.pending_frames == 0
    assert len(sets) == len(frames) // 2
    assert all(fs.missing == ("c",) for fs in sets)
    assert matcher.flush() == []
    _check_accounting(matcher)


def test_long_silence_is_skipped_without_stepping_through_it() -> None:
    params = MatcherParams(sensors=("a", "b"))
    matcher, t = _established(params)
    t2 = t + 3600 * 10**9  # an hour later: 108 000 empty slots
    assert matcher.poll(t2) == []
    sets: list[FrameSet[Item]] = []
    for k in range(6):
        ts = t2 + k * PERIOD_NS
        sets += matcher.push("a", ts, ("a", 100 + k), ts)
        sets += matcher.push("b", ts + MS, ("b", 100 + k), ts + MS)
    _check_sets(sets, params)
    # Both came back from silence; b's first frame may find its set gone already.
    assert len(sets) >= 5
    assert all(fs.complete for fs in sets[-4:])
    assert all(abs(fs.reference_ns - fs.timestamps_ns["a"]) < MS for fs in sets)


# --------------------------------------------------------------------------------------
# Properties


clock_draws = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 2**32 - 1),
        "sensors": st.integers(2, 4),
        "drop_prob": st.sampled_from([0.0, 0.02, 0.08]),
        "burst_drop_prob": st.sampled_from([0.0, 0.5]),
    }
)


def _draw_frames(draw: dict[str, int | float], duration_s: float = 2.0) -> list[Frame]:
    return _random_frames(
        int(draw["sensors"]),
        duration_s,
        int(draw["seed"]),
        drop_prob=float(draw["drop_prob"]),
        burst_drop_prob=float(draw["burst_drop_prob"]),
    )


@settings(max_examples=60, deadline=None)
@given(draw=clock_draws)
def test_every_output_meets_the_contract(draw: dict[str, int | float]) -> None:
    frames = _draw_frames(draw)
    params = MatcherParams(sensors=tuple(f"k{i}" for i in range(int(draw["sensors"]))))
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    sets = _replay(matcher, frames)
    _check_sets(sets, params)
    _check_accounting(matcher)
    assert matcher.pending_frames == 0


@settings(max_examples=60, deadline=None)
@given(draw=clock_draws, lag_seed=st.integers(0, 2**32 - 1), max_lag_ms=st.integers(0, 40))
def test_arrival_order_across_sensors_does_not_change_the_sets(
    draw: dict[str, int | float], lag_seed: int, max_lag_ms: int
) -> None:
    # Frames reach the fusion host up to max_lag_ms after their stamps, each sensor's in
    # order; now_ns is the newest stamp seen. With the lag under wait_budget - period and
    # no sensor going absent, every set is final before it times out.
    frames = _draw_frames(draw)
    n = int(draw["sensors"])
    params = MatcherParams(
        sensors=tuple(f"k{i}" for i in range(n)),
        wait_budget_ns=100 * MS,
        absent_after_ns=5 * 10**9,
        relearn_phase_after_ns=5 * 10**9,
    )
    rng = np.random.default_rng(lag_seed)
    arrivals: list[tuple[int, int, Frame]] = []
    for name in params.sensors:
        previous_ns = -(2**62)
        for frame in (f for f in frames if f[1] == name):
            lag_ns = int(rng.integers(0, max_lag_ms * MS + 1))
            arrival_ns = max(previous_ns + 1, frame[0] + lag_ns)
            arrivals.append((arrival_ns, int(rng.integers(0, 2**31)), frame))
            previous_ns = arrival_ns
    # Random tie-breaks between sensors, each sensor's own order kept by construction.
    online_order = [frame for _, _, frame in sorted(arrivals, key=lambda a: (a[0], a[1]))]
    offline: FrameSetMatcher[Item] = FrameSetMatcher(params)
    online: FrameSetMatcher[Item] = FrameSetMatcher(params)
    assert _replay(online, _per_sensor_order(online_order)) == _replay(offline, frames)
    assert online.stats == offline.stats


def _per_sensor_order(frames: list[Frame]) -> list[Frame]:
    """Check (and return) an arrival order that keeps each sensor's stamps increasing."""
    last: dict[str, int] = {}
    for ts, name, _ in frames:
        assert ts > last.get(name, -(2**62))
        last[name] = ts
    return frames


@settings(max_examples=25, deadline=None)
@given(draw=clock_draws, lag_seed=st.integers(0, 2**32 - 1))
def test_live_sets_leave_within_the_wait_budget(
    draw: dict[str, int | float], lag_seed: int
) -> None:
    # Each sensor reaches the fusion host over its own link: 0-30 ms of latency, 0-5 ms of
    # jitter; the worker polls every 2 ms.
    frames = _draw_frames(draw)
    params = MatcherParams(sensors=tuple(f"k{i}" for i in range(int(draw["sensors"]))))
    rng = np.random.default_rng(lag_seed)
    link_ns = {name: int(rng.integers(0, 30 * MS)) for name in params.sensors}
    arrivals: list[tuple[int, Frame]] = []
    previous_ns: dict[str, int] = {}
    for frame in frames:
        ts_ns, name, _ = frame
        arrival_ns = ts_ns + link_ns[name] + int(rng.integers(0, 5 * MS))
        arrival_ns = max(arrival_ns, previous_ns.get(name, arrival_ns - 1) + 1)
        previous_ns[name] = arrival_ns
        arrivals.append((arrival_ns, frame))
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(params)
    emitted = _run_live(matcher, arrivals, poll_step_ns=2 * MS)
    _check_sets([fs for _, fs in emitted], params)
    _check_accounting(matcher)
    delays_ns = [at_ns - fs.reference_ns for at_ns, fs in emitted if at_ns >= 0]
    # The budget counts from when the awaited sensor's frames are due: its phase (within half
    # a period of the centre) plus its measured lag (its link's latency plus jitter).
    lag_ns = max(link_ns.values()) + 5 * MS
    due_ns = PERIOD_NS // 2 + lag_ns
    assert max(delays_ns[1:], default=0) <= params.wait_budget_ns + due_ns + 2 * MS
    # The first set waits for the grid too (laid once every sensor's first frame is in, or
    # the budget but at least a period has passed), whose first centre may precede the
    # first frame by half a period.
    grid_wait_ns = max(params.wait_budget_ns, PERIOD_NS)
    assert delays_ns[0] <= grid_wait_ns + lag_ns + PERIOD_NS // 2 + 2 * MS
    # ... and never later than the lag that was measured for the sensors.
    measured_ns = max(v for v in matcher.arrival_lags_ns.values() if v is not None)
    assert measured_ns <= lag_ns
