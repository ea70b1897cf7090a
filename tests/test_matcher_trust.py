"""The matcher's bounded trust in time stamps (future frames, clock steps, a sensor far off
the others) and its deadlines under load (frames arriving seconds late). Pure: frames are
pushed at chosen arrival times, the clock is the argument."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

import pytest

from kinectd.sync.matcher import FrameSet, FrameSetMatcher, MatcherParams, skip_backlog
from test_sync_matcher import MS, Frame, Item, _check_accounting, _check_sets, _clock, _frames
from test_sync_matcher import _run_live as run_live

S = 10**9
SENSORS = ("k0", "k1", "k2", "k3")
PARAMS = MatcherParams(sensors=SENSORS)


def _truth(seconds: float = 8.0) -> list[Frame]:
    """Four sensors 1 ms apart, 1 ms jitter: every frame has its partners."""
    return _frames({s: _clock(float(i), jitter_ms=1.0) for i, s in enumerate(SENSORS)}, seconds)


def _live(
    frames: list[Frame],
    truth: list[Frame],
    lag_ns: Callable[[int], int] = lambda ts: 2 * MS,
    extra: list[tuple[int, Frame]] | None = None,
) -> tuple[FrameSetMatcher[Item], list[tuple[int, FrameSet[Item]]]]:
    """Frames (possibly re-stamped) arriving at their true stamp (in ``truth``) + lag, in
    each sensor's order."""
    true_ns = {(n, i): ts for ts, n, i in truth}
    arrivals: list[tuple[int, Frame]] = []
    last: dict[str, int] = {}
    for frame in sorted(frames, key=lambda f: true_ns.get(f[1:], f[0])):
        _, name, index = frame
        t = true_ns.get((name, index), frame[0])
        arrival_ns = max(t + lag_ns(t), last.get(name, -1) + 1)
        last[name] = arrival_ns
        arrivals.append((arrival_ns, frame))
    matcher: FrameSetMatcher[Item] = FrameSetMatcher(PARAMS)
    emitted = run_live(matcher, arrivals + (extra or []), poll_step_ns=MS)
    _check_sets([fs for _, fs in emitted], PARAMS)
    _check_accounting(matcher)
    return matcher, emitted


def _pairing(sets: list[FrameSet[Item]], sensor: str) -> Counter[int]:
    return Counter(fs.frames[sensor][1] - fs.frames["k0"][1] for fs in sets if sensor in fs.frames)


@pytest.mark.parametrize("ahead_s", [15, 3600])
@pytest.mark.parametrize("replaces", [False, True], ids=["extra", "instead"])
def test_a_frame_stamped_far_ahead_costs_at_most_one_set(ahead_s: int, replaces: bool) -> None:
    truth = _truth()
    wild_ts, _, _ = next(f for f in truth if f[1:] == ("k0", 100))
    wild: Frame = (wild_ts + ahead_s * S, "k0", 100 if replaces else 9999)
    if replaces:
        frames = [wild if f[1:] == ("k0", 100) else f for f in truth]
        matcher, emitted = _live(frames, truth)
    else:  # it comes just before k0's real frame
        matcher, emitted = _live(truth, truth, extra=[(wild_ts + 2 * MS - 1, wild)])
    sets = [fs for _, fs in emitted]
    assert len(sets) == len(truth) // 4  # every slot gave a set
    assert sum(not fs.complete for fs in sets) == (1 if replaces else 0)
    stats = matcher.stats
    assert (stats.frames_dropped_future, stats.frames_dropped_backwards) == (1, 0)
    assert stats.sensors_reanchored == 0  # one wild stamp is not a clock step


@pytest.mark.parametrize("step_s", [5.0, -3.0, 3600.0, -0.2, 0.2])
def test_a_clock_step_is_reanchored_counted_and_its_frames_pair_again(step_s: float) -> None:
    step_at_ns = 3 * S
    truth = _truth()
    frames = sorted(
        (ts + round(step_s * S) if n == "k1" and ts > step_at_ns else ts, n, i)
        for ts, n, i in truth
    )
    matcher, emitted = _live(frames, truth)
    sets = [fs for _, fs in emitted]
    assert matcher.stats.sensors_reanchored == 1
    assert matcher.reanchors["k1"] == 1
    # Its stamps are moved back by the step, to within the arrival lag's jitter.
    assert abs(matcher.clock_steps_ns["k1"] + round(step_s * S)) <= 3 * MS
    after = [fs for fs in sets if fs.reference_ns > step_at_ns]
    missing = [fs for fs in after if not fs.complete]
    assert len(missing) <= PARAMS.reanchor_frames  # 0.27 s at 30 fps
    assert all(fs.complete for fs in after[PARAMS.reanchor_frames :])
    assert _pairing(after, "k1") == Counter({0: len(after) - len(missing)})
    assert len(sets) == len(frames) // 4  # the others never waited


@pytest.mark.parametrize("off_s", [10.0, -10.0])
def test_a_sensor_far_off_the_others_from_the_start_does_not_hold_them(off_s: float) -> None:
    truth = _truth()
    frames = sorted((ts + round(off_s * S) if n == "k2" else ts, n, i) for ts, n, i in truth)
    matcher, emitted = _live(frames, truth)
    sets = [fs for _, fs in emitted]
    delays_ns = [at - fs.reference_ns for at, fs in emitted if at >= 0]
    # The grid stays on the others: nobody waits seconds for k2 (nor runs on its clock).
    assert max(delays_ns) < PARAMS.wait_budget_ns + 20 * MS
    assert len(sets) == len(frames) // 4
    assert matcher.stats.sensors_reanchored == 1
    assert sum(not fs.complete for fs in sets) <= PARAMS.reanchor_frames + 2
    assert set(_pairing(sets, "k2")) == {0}


def _overload_lag(ts_ns: int) -> int:
    """Frames arrive 2 ms late, then the host gets busy: the lag grows to 2.5 s in 2 s, stays,
    and falls back in 3 s as the backlog drains."""
    t = ts_ns / S
    if t < 4:
        return 2 * MS
    if t < 6:
        return round(2 * MS + (t - 4) * 1.25 * S)
    if t < 12:
        return round(2.5 * S)
    if t < 15:
        return round(2.5 * S - (t - 12) * (2.5 * S / 3))
    return 2 * MS


def test_frames_arriving_seconds_late_still_give_sets_every_second() -> None:
    truth = _truth(20.0)
    matcher, emitted = _live(truth, truth, lag_ns=_overload_lag)
    per_second: Counter[int] = Counter()
    complete: Counter[int] = Counter()
    for at_ns, frame_set in emitted:
        per_second[at_ns // S] += 1
        complete[at_ns // S] += frame_set.complete
    # Output falls while the lag grows (frames come in at 13/s per sensor), never to zero.
    assert all(per_second[second] >= 10 for second in range(4, 20)), per_second
    # At a steady 2.5 s lag every set is complete again; so it is once the lag is gone.
    assert all(complete[second] == 30 for second in (9, 10, 11, 16, 17, 18)), complete
    assert matcher.stats.sensors_reanchored == 0  # a delay is not a clock step
    assert len(emitted) == len(truth) // 4


def test_a_worker_stall_does_not_drop_every_later_frame() -> None:
    # The worker stops for 2.5 s at 3 s; afterwards every frame arrives 2.5 s late.
    truth = _truth(10.0)
    matcher, emitted = _live(
        truth, truth, lag_ns=lambda ts: 2 * MS if ts < 3 * S else round(2.5 * S)
    )
    sets = [fs for _, fs in emitted]
    late = [fs for fs in sets if fs.reference_ns > 3.2 * S]
    assert len(late) >= 0.95 * (len(truth) // 4 - 3.2 * 30)
    assert all(fs.complete for fs in late)
    assert matcher.stats.frames_dropped_late <= 6


def test_skip_backlog_keeps_the_sets_near_the_newest() -> None:
    sets = [FrameSet[Item](k * 33 * MS, {}, {}, ()) for k in range(10)]
    # Three periods (99 ms) behind the newest is within 100 ms.
    assert [fs.reference_ns for fs in skip_backlog(sets, 100 * MS)] == [
        k * 33 * MS for k in range(6, 10)
    ]
    assert skip_backlog(sets[:1], 0) == sets[:1]
    assert skip_backlog([], 100 * MS) == []


def test_max_ahead_and_reanchor_frames_are_checked() -> None:
    from kinectd.validation import ParamError

    with pytest.raises(ParamError, match="max_ahead_ns"):
        MatcherParams(sensors=SENSORS, max_ahead_ns=-1)
    with pytest.raises(ParamError, match="reanchor_frames"):
        MatcherParams(sensors=SENSORS, reanchor_frames=1)
