"""Frame-set matching: group free-running sensors' frames into sets taken at nearly one instant.

Every Kinect free-runs at ~30 fps with its own phase and drift and loses frames; each capture
process stamps its frames with its host's monotonic clock. :class:`FrameSetMatcher` groups
those frames into :class:`FrameSet` s (at most one frame per sensor) for the fusion worker. It
is pure: no threads, sockets or clocks of its own; the time of the caller (``now_ns``) comes in
as an argument.

Clock: every time here is an integer number of nanoseconds on the fusion host's monotonic
clock. A sensor's stamp ``ts_ns`` is brought onto it by adding
``MatcherParams.clock_offsets_ns[sensor]`` (0 for sensors on the fusion host); every
timestamp the matcher reports is such a corrected stamp.

Grouping rule (a slot grid with per-sensor phases):

* Slots. The matcher keeps a grid of slots, one per frame period ``P``
  (``frame_period_ns``); slot k has a centre ``r_k``, which is the ``reference_ns`` of the
  set it yields. The grid starts from the sensors' first frames and after each emitted set
  it is re-centred on the midpoint (midrange) of the sensors' phases, so ``r_k`` is the
  middle of the instants the sensors expose at; it does not jump when a sensor is missing.
* Phases. Each sensor has a phase ``phi``: where its frames fall relative to a slot centre,
  learned from its first frame, then smoothed (the mean of its first 64 frames' offsets, then
  an exponential average with gain 1/64), so host jitter hardly moves it and drift is
  followed.
* Assignment. A frame of sensor s belongs to the slot whose *expected time for s*,
  ``r_k + phi_s``, is nearest: its window is ``[r_k + phi_s - P/2, r_k + phi_s + P/2)``. A
  sensor's windows tile its time line, so each frame falls into exactly one slot and a
  sensor's neighbouring frames can never share a set: a dropped frame leaves its sensor
  missing from that set. Because the window is centred on the sensor's own expected time,
  jitter up to nearly half a period is absorbed, whatever the other sensors' phases; two
  sensors 16 ms apart at 30 fps (the tolerance edge of a "nearest reference" rule) pair the
  same way frame after frame. A frame of a sensor without a phase (new, or back after a long
  silence) joins the slot whose centre is nearest and sets the phase.
* Tolerance. A set's member lies within ``tolerance_ns`` of ``reference_ns``; a frame of the
  slot farther out is dropped (``frames_dropped_tolerance``). A second frame of one sensor in
  one slot keeps the one nearer the reference (``frames_dropped_duplicate``).
* The cut. Where one slot ends and the next begins should be the widest gap between the
  sensors' phases (on the circle of one period): the first slot puts it there. Later it
  moves only when a gap between phases inside a slot is wider than the gap across the cut
  by more than an eighth of a period (4 ms at 30 fps; drift slowly reorders the gaps); the
  sensors after that gap then move to the next slot (one set goes out without them). The
  margin, far above the smoothed phases' noise, keeps the cut still at near ties (two
  sensors half a period apart, or phases spread evenly), so sets never alternate between
  two pairings. A sensor that (re)acquires a phase lets the cut be chosen afresh.
* Emission, in increasing ``reference_ns``. A slot is emitted as soon as every live sensor
  has delivered its frame for it or a later frame (so none of its frames can still come),
  otherwise once ``now_ns >= reference_ns + due + wait_budget_ns``: ``due`` is the latest,
  over the sensors still awaited, of ``phi_s`` (``P/2`` while unknown) plus the sensor's
  arrival lag (below), so the budget counts from when the missing frame should have come.
  A sensor exposing early in the slot is given up on early: waiting for a lost frame (the
  common case of an incomplete set) costs the budget, not the rest of the slot.
  A sensor is live while its newest stamp (plus how much later than the earliest sensor's
  its frames arrive) is no older than ``absent_after_ns`` before the slot's centre
  (sensors not yet heard from count from the first frame); an absent one is not waited for, so a
  stalled sensor delays a few sets by the budget and then none. Its phase is kept through
  short absences and forgotten after ``relearn_phase_after_ns`` of silence. The grid itself
  is laid once every sensor has sent a frame or the budget has passed since the earliest
  one (at least a period, so that every sensor's first frame is in); as the first centre
  may precede that frame by up to half a period, the first set alone may leave up to half a
  period past its budget.
* Late frames. A frame falling into a slot that has already been emitted (or passed empty)
  is dropped: as a duplicate if its sensor is in that set, else as late. A stamp not newer
  than its sensor's newest stamp (a clock that went back) is dropped as backwards.
* Arrival lag. Each sensor's lag (``now_ns`` minus corrected stamp: the transport delay,
  or a queue on a busy host) is the second largest of its last 16 frames'. It is part of a
  slot's deadline (``due``), so frames that come seconds late under load still meet it. The
  grid never passes an empty slot on the clock's word alone (only to reach queued frames),
  so after a stall the late frames still find their slots.
* Bounded trust. A frame stamped more than ``max_ahead_ns`` ahead of ``now_ns`` is dropped
  (``frames_dropped_future``) and never becomes its sensor's newest stamp, so one wild
  stamp costs its own frame only. A sensor whose lag exceeds another's by more than
  ``max_ahead_ns`` (its clock behind theirs) neither lays the grid nor is waited for.
* Re-anchoring. ``reanchor_frames`` dropped frames of one sensor in a row (ahead of the
  bound, going backwards, or, after those or on a sensor far behind the others, behind the
  passed slots by more than ``max_ahead_ns``), each newer than the one before and arriving
  within half a period of one lag, are a clock step: the sensor's stamps are moved so that
  they arrive with its lag from before (or the others' lag, when its own was already out
  of line), its phase and newest stamp are learned afresh (``sensors_reanchored``).

Determinism: the sets depend only on the frames' corrected stamps, never on the order in
which different sensors' frames arrive, as long as each set is complete or final before it
times out: if every frame arrives less than ``wait_budget_ns - P/2`` after its stamp (a
frame lies within ``P/2`` of its expected time) and no sensor goes absent, any interleaving
that keeps each sensor's own order, with ``now_ns`` the newest stamp seen, yields the same
sets as the stamp-ordered replay.

Limitations:

* All sensors run at ``frame_period_ns`` (or a whole multiple of it); clock offsets are
  constant.
* A sensor coming back from an absence is not waited for until its first frame is in, so
  that frame is dropped as late if the live sensors completed its set first.
* With phases spread over most of the period (four sensors evenly spaced) the outermost
  frames sit near ``+-tolerance_ns`` of the reference and jitter drops a few per cent of
  them (``frames_dropped_tolerance``); a sensor whose clock restarts within
  ``relearn_phase_after_ns`` at a new phase is followed only at the smoothing's pace.
* The first frames fix the first cut from single samples: with 3 ms jitter and two sensors
  near a tie it may start on the looser pairing and move once as the phases settle.
* A clock step smaller than ``max_ahead_ns`` forward is not told from a change of delay:
  the sensor is matched by its stamps, off by the step. A sensor whose delivery alone
  falls behind the others' by more than ``max_ahead_ns`` is treated as a clock behind
  theirs: re-anchored (counted), though its stamps were right.
* With the lag growing faster than real time (a queue building up at once), frames miss
  deadlines measured on the lag of a frame before: sets get smaller until the lag settles.
"""

from __future__ import annotations

import dataclasses
import itertools
import operator
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Generic, TypeVar

from kinectd.validation import ParamError, check_range

T = TypeVar("T")

DEFAULT_FRAME_PERIOD_NS = 33_333_333  # 30 fps
DEFAULT_TOLERANCE_NS = 16_666_667  # half a 30 fps period
# Past the due time (bench/sync_budget.py: random rigs of 2-16 sensors; on a quiet host no
# frame is lost from 10 ms on, with 0-3 % of frames held up 5-60 ms 20 ms loses ~1 %).
DEFAULT_WAIT_BUDGET_NS = 20_000_000
DEFAULT_ABSENT_AFTER_NS = 100_000_000  # three periods: one lost frame is not an absence
DEFAULT_RELEARN_PHASE_AFTER_NS = 1_000_000_000  # a capture process restarts in seconds
# Trust in stamps ahead of the fusion clock: none is ahead on one host (a frame is stamped
# before it arrives), so this is what clock offsets may be wrong by (NTP over the internet:
# tens of ms), plus three 30 fps periods of margin.
DEFAULT_MAX_AHEAD_NS = 150_000_000
# A run of this many frames at one new offset is a clock step (0.27 s at 30 fps): a single
# wild stamp, or a few, never re-anchors a sensor.
DEFAULT_REANCHOR_FRAMES = 8

# Phase smoothing: the phase is the mean of a sensor's first frames' offsets, then an
# exponential average moving by 1/64 of each deviation. That cuts 3 ms host jitter on two
# sensors to ~0.4 ms in their phase difference, far below the cut's margin, while lagging
# +-50 ppm drift (3 us per frame) by only ~0.2 ms.
_PHASE_GAIN_DIV = 64
# The cut moves only for a gap wider than the current one by an eighth of a period, far above
# the smoothed phases' noise, so jitter cannot make sets alternate between two cuts.
_RECUT_MARGIN_DIV = 8
# A sensor's arrival lag is the second largest of its last 16 frames' (now - stamp), half a
# second at 30 fps: while a queue builds up under load it trails the newest frame's lag by
# one frame (a median would trail by eight, and every frame would miss its deadline), one
# frame stuck in a burst does not move it, and it forgets a lag half a second after it went.
_LAG_WINDOW = 16


def _check_int(key: str, value: object, *, low: int, high: int | None = None) -> None:
    """Raise ParamError unless ``value`` is an int (not a bool) within ``[low, high]``."""
    if isinstance(value, bool) or not isinstance(value, int):
        bounds = f" >= {low}" + (f" and <= {high}" if high is not None else "")
        raise ParamError(key, f"an integer{bounds}", value)
    check_range(key, value, low=low, high=high)


def _checked_sensors(value: object) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Iterable):
        raise ParamError("sensors", "a tuple of sensor names", value)
    names = tuple(value)
    if not names:
        raise ParamError("sensors", "at least one sensor name", value)
    if not all(isinstance(name, str) and name for name in names):
        raise ParamError("sensors", "non-empty strings", value)
    if len(set(names)) != len(names):
        raise ParamError("sensors", "distinct names", value)
    return names


def _checked_offsets(value: object, sensors: tuple[str, ...]) -> dict[str, int]:
    if not isinstance(value, Mapping):
        raise ParamError("clock_offsets_ns", "a mapping of sensor name to integer ns", value)
    offsets: dict[str, int] = {}
    for name, offset in value.items():
        if name not in sensors:
            raise ParamError("clock_offsets_ns", f"keys among the sensors {sensors}", name)
        if isinstance(offset, bool) or not isinstance(offset, int):
            raise ParamError(f"clock_offsets_ns.{name}", "an integer number of ns", offset)
        offsets[name] = offset
    return offsets


@dataclass(frozen=True)
class MatcherParams:
    """How frames are grouped into sets.

    * ``sensors``: the configured sensors' names, in the order sets list them.
    * ``tolerance_ns``: a set's members lie within this of its ``reference_ns``; default half
      a 30 fps period.
    * ``wait_budget_ns``: how long past a missing live sensor's due time (its expected time
      in the slot plus its arrival lag) the matcher waits for its frame before emitting what
      it has. Jitter beyond the lag (the second largest of 16 arrivals) must fit in it.
    * ``clock_offsets_ns``: added to a sensor's stamps to bring them onto the fusion host's
      clock (sensors captured on other hosts); missing sensors get 0.
    * ``min_sensors``: sets with fewer frames are discarded (counted, not emitted).
    * ``frame_period_ns``: the sensors' nominal frame period (the slot spacing).
    * ``absent_after_ns``: a sensor whose newest stamp is this much older than a slot's
      centre is absent: not waited for. At least one period.
    * ``relearn_phase_after_ns``: a sensor silent this long has its phase forgotten and
      learned afresh from its next frame (a restarted capture process exposes at another
      phase); shorter gaps (burst drops, USB hiccups) keep it. At least ``absent_after_ns``.
    * ``max_ahead_ns``: a frame whose corrected stamp is more than this ahead of ``now_ns`` is
      dropped (``frames_dropped_future``): no clock can be trusted that far off.
    * ``reanchor_frames``: this many dropped frames of one sensor in a row (ahead of the
      bound, or going backwards) at one consistent offset re-anchor it: its clock stepped.
    """

    sensors: tuple[str, ...]
    tolerance_ns: int = DEFAULT_TOLERANCE_NS
    wait_budget_ns: int = DEFAULT_WAIT_BUDGET_NS
    clock_offsets_ns: Mapping[str, int] = field(default_factory=dict)
    min_sensors: int = 1
    frame_period_ns: int = DEFAULT_FRAME_PERIOD_NS
    absent_after_ns: int = DEFAULT_ABSENT_AFTER_NS
    relearn_phase_after_ns: int = DEFAULT_RELEARN_PHASE_AFTER_NS
    max_ahead_ns: int = DEFAULT_MAX_AHEAD_NS
    reanchor_frames: int = DEFAULT_REANCHOR_FRAMES

    def __post_init__(self) -> None:
        sensors = _checked_sensors(self.sensors)
        _check_int("frame_period_ns", self.frame_period_ns, low=2)
        _check_int("tolerance_ns", self.tolerance_ns, low=1, high=self.frame_period_ns)
        _check_int("wait_budget_ns", self.wait_budget_ns, low=0)
        _check_int("absent_after_ns", self.absent_after_ns, low=self.frame_period_ns)
        _check_int("relearn_phase_after_ns", self.relearn_phase_after_ns, low=self.absent_after_ns)
        _check_int("min_sensors", self.min_sensors, low=1, high=len(sensors))
        _check_int("max_ahead_ns", self.max_ahead_ns, low=0)
        _check_int("reanchor_frames", self.reanchor_frames, low=2)
        offsets = _checked_offsets(self.clock_offsets_ns, sensors)
        # Own immutable copies: a caller's list or dict changed later must not change us.
        object.__setattr__(self, "sensors", sensors)
        object.__setattr__(self, "clock_offsets_ns", MappingProxyType(offsets))


@dataclass(frozen=True)
class FrameSet(Generic[T]):
    """Frames of several sensors taken at nearly the same instant.

    * ``reference_ns``: the set's time (fusion host clock): its slot's centre.
    * ``frames``: sensor name -> item, in the configured sensor order.
    * ``timestamps_ns``: sensor name -> the frame's corrected stamp, each within
      ``tolerance_ns`` of ``reference_ns``.
    * ``missing``: the configured sensors without a frame here, in configured order.
    """

    reference_ns: int
    frames: Mapping[str, T]
    timestamps_ns: Mapping[str, int]
    missing: tuple[str, ...]

    @property
    def complete(self) -> bool:
        """Every configured sensor contributed."""
        return not self.missing


@dataclass
class MatcherStats:
    """What happened to the pushed frames (counts since the matcher was made).

    Every pushed frame ends up in exactly one of: ``frames_matched``, a ``frames_dropped_*``
    counter, ``frames_unknown_sensor``, or still pending.
    """

    frames_pushed: int = 0
    frames_matched: int = 0  # in an emitted set
    sets_emitted: int = 0
    complete_sets: int = 0  # emitted with every configured sensor
    frames_dropped_late: int = 0  # fell into a slot already emitted or passed
    frames_dropped_duplicate: int = 0  # a second frame of its sensor for one set
    frames_dropped_backwards: int = 0  # stamp not newer than its sensor's newest
    frames_dropped_future: int = 0  # stamped more than max_ahead_ns ahead of now
    frames_dropped_tolerance: int = 0  # farther than tolerance_ns from its set's reference
    frames_dropped_sparse: int = 0  # in a set discarded for having < min_sensors frames
    sets_discarded_sparse: int = 0
    frames_unknown_sensor: int = 0
    sensors_reanchored: int = 0  # clock steps followed (not frames: every sensor, each time)


@dataclass(frozen=True, slots=True)
class _Frame(Generic[T]):
    ts_ns: int  # corrected stamp
    item: T


@dataclass(slots=True)
class _Track(Generic[T]):
    """One sensor's pending frames (stamp order) and what the matcher knows of it."""

    index: int  # position in MatcherParams.sensors: breaks ties deterministically
    queue: deque[_Frame[T]] = field(default_factory=deque)
    phase_ns: int | None = None  # expected offset from a slot centre; None: not known
    phase_samples: int = 0  # frames averaged into phase_ns, up to _PHASE_GAIN_DIV
    newest_ns: int | None = None  # newest accepted stamp
    start_ns: int | None = None  # where its window in the next slot begins (earlier: late)
    last_used_ns: int | None = None  # stamp of its frame in the last slot it filled
    fresh: bool = False  # phase just learned from one frame: the cut is re-chosen freely
    lags_ns: deque[int] = field(default_factory=lambda: deque(maxlen=_LAG_WINDOW))
    lag_ns: int | None = None  # how late its frames arrive (see _LAG_WINDOW)
    step_ns: int = 0  # added to its stamps since its clock stepped (re-anchoring)
    reanchors: int = 0
    run: list[tuple[int, int]] = field(default_factory=list)  # dropped (stamp, lag) in a row

    def add_lag(self, lag_ns: int) -> None:
        self.lags_ns.append(lag_ns)
        self.lag_ns = sorted(self.lags_ns)[-2] if len(self.lags_ns) > 1 else lag_ns

    def restart_phase(self, phase_ns: int | None) -> None:
        """Forget the learned phase; start again from ``phase_ns`` (one frame's offset)."""
        self.phase_ns = phase_ns
        self.phase_samples = 0


@dataclass(slots=True)
class _Survey:
    """A slot's state: where each sensor's window ends, who has frames in it, who is awaited."""

    ends_ns: dict[str, int]  # sensor -> end (exclusive) of its window in this slot
    counts: dict[str, int]  # sensor -> frames queued in its window (1 unless duplicated)
    waiting: bool  # a live sensor has nothing queued, so its frame may still come
    next_offset: int | None  # slots ahead to the first queued frame beyond this slot
    due_ns: int = 0  # after the slot's centre, when the awaited sensors' frames are due


@dataclass(slots=True)
class _LagFloors:
    """The smallest arrival lag of the sensors, and the smallest without any one of them."""

    lowest_ns: int | None = None
    lowest_index: int = -1  # whose lag lowest_ns is
    second_ns: int | None = None  # the smallest of the others (equal to lowest_ns on a tie)

    def add(self, index: int, lag_ns: int) -> None:
        if self.lowest_ns is None or lag_ns < self.lowest_ns:
            self.second_ns, self.lowest_ns, self.lowest_index = self.lowest_ns, lag_ns, index
        elif self.second_ns is None or lag_ns < self.second_ns:
            self.second_ns = lag_ns

    def without(self, index: int) -> int | None:
        """The smallest lag of the sensors other than ``index``; None: unknown."""
        return self.second_ns if index == self.lowest_index else self.lowest_ns


def _round_div(value: int, divisor: int) -> int:
    """``value / divisor`` rounded to the nearest integer (halves up), in integers."""
    return (value + divisor // 2) // divisor


class FrameSetMatcher(Generic[T]):
    """Groups several sensors' frames into :class:`FrameSet` s; see the module docstring.

    ``push`` a frame as it arrives, ``poll`` when time passes without frames (to emit sets
    whose wait budget has run out), ``flush`` at the end of a stream. Each returns the sets
    that became ready, in increasing ``reference_ns``. Offline (a recording replayed at full
    speed), pass each frame's own stamp as ``now_ns``.
    """

    def __init__(self, params: MatcherParams) -> None:
        self._params = params
        self._period_ns = params.frame_period_ns
        self._half_ns = params.frame_period_ns // 2
        self._tracks: dict[str, _Track[T]] = {
            name: _Track(index=i) for i, name in enumerate(params.sensors)
        }
        self._next_ref_ns: int | None = None  # centre of the next slot; None before the first
        self._origin_ns = 0  # the first slot's centre: "last heard" of sensors never heard
        self._stats = MatcherStats()

    @property
    def params(self) -> MatcherParams:
        return self._params

    @property
    def stats(self) -> MatcherStats:
        """A snapshot of the counters."""
        return dataclasses.replace(self._stats)

    @property
    def pending_frames(self) -> int:
        """Frames accepted but not yet emitted or dropped."""
        return sum(len(track.queue) for track in self._tracks.values())

    @property
    def arrival_lags_ns(self) -> dict[str, int | None]:
        """Per sensor: how much later than their corrected stamps its frames arrive (the
        second largest ``now_ns - stamp`` of its last 16; None before its first): its
        deadlines run that much later."""
        return {name: track.lag_ns for name, track in self._tracks.items()}

    @property
    def clock_steps_ns(self) -> dict[str, int]:
        """Per sensor: what re-anchoring adds to its stamps (0 until its clock stepped)."""
        return {name: track.step_ns for name, track in self._tracks.items()}

    @property
    def reanchors(self) -> dict[str, int]:
        """Per sensor: how often its clock stepped and it was re-anchored."""
        return {name: track.reanchors for name, track in self._tracks.items()}

    def push(self, sensor: str, ts_ns: int, item: T, now_ns: int) -> list[FrameSet[T]]:
        """Add one frame (stamp ``ts_ns`` on its sensor's clock) and emit the sets now ready.

        ``now_ns`` is the fusion host's current time. A frame of an unknown sensor, or with a
        stamp not newer than its sensor's previous one, is dropped and counted.
        """
        self._stats.frames_pushed += 1
        now_ns = operator.index(now_ns)
        self._enqueue(sensor, operator.index(ts_ns), item, now_ns)
        return self._drain(now_ns, final=False)

    def poll(self, now_ns: int) -> list[FrameSet[T]]:
        """Emit the sets whose wait budget has run out by ``now_ns`` (and any now ready)."""
        return self._drain(operator.index(now_ns), final=False)

    def flush(self) -> list[FrameSet[T]]:
        """End of stream: emit every pending frame's set, in time order, waiting for nothing."""
        return self._drain(0, final=True)

    def _enqueue(self, sensor: str, ts_ns: int, item: T, now_ns: int) -> None:
        track = self._tracks.get(sensor) if isinstance(sensor, str) else None
        if track is None:
            self._stats.frames_unknown_sensor += 1
            return
        corrected_ns = ts_ns + self._params.clock_offsets_ns.get(sensor, 0) + track.step_ns
        # A stamp far ahead would hold its sensor's queue (and, as its newest stamp, every
        # later frame) hostage until the clock got there: it is not trusted.
        if corrected_ns > now_ns + self._params.max_ahead_ns:
            self._stats.frames_dropped_future += 1
            self._note_step(track, corrected_ns, now_ns)
            return
        # Each queue stays in stamp order; a restarted or stepped clock is not trusted.
        if track.newest_ns is not None and corrected_ns <= track.newest_ns:
            self._stats.frames_dropped_backwards += 1
            self._note_step(track, corrected_ns, now_ns)
            return
        track.add_lag(now_ns - corrected_ns)
        # Far behind slots already passed: late. After stamps that went back, or on a sensor
        # whose frames arrive far later than the others' (a clock behind theirs), that is a
        # clock that stepped back; a host that merely delays every sensor's frames moves all
        # lags, and the lag-shifted deadlines keep its frames in line.
        stale_ns = track.start_ns is not None and track.start_ns - self._params.max_ahead_ns
        if stale_ns and corrected_ns < stale_ns:
            self._stats.frames_dropped_late += 1
            if track.run or self._out_of_line(track):
                self._note_step(track, corrected_ns, now_ns)
            return
        track.run.clear()
        track.newest_ns = corrected_ns
        track.queue.append(_Frame(corrected_ns, item))

    def _note_step(self, track: _Track[T], corrected_ns: int, now_ns: int) -> None:
        """Count a dropped frame towards a clock step: a run of them, each newer than the one
        before and arriving at one lag (within half a period), is one."""
        lag_ns = now_ns - corrected_ns
        run = track.run
        if run and (corrected_ns <= run[-1][0] or abs(lag_ns - run[0][1]) > self._half_ns):
            run.clear()
        run.append((corrected_ns, lag_ns))
        if len(run) >= self._params.reanchor_frames:
            self._reanchor(track)

    def _reanchor(self, track: _Track[T]) -> None:
        """Follow a stepped clock: move the sensor's stamps so that its frames arrive with the
        lag they had before (or, never seen in line, the other sensors' lag), and learn its
        phase and newest stamp afresh. Frames still queued came before the step: they keep
        their stamps."""
        lags_ns = sorted(lag_ns for _, lag_ns in track.run)
        run_lag_ns = lags_ns[len(lags_ns) // 2]
        target_ns = self._target_lag_ns(track)
        track.step_ns += run_lag_ns - target_ns
        track.run.clear()
        track.lags_ns.clear()  # measured on the old stamps
        track.add_lag(target_ns)
        track.restart_phase(None)
        track.newest_ns = track.queue[-1].ts_ns if track.queue else None
        track.reanchors += 1
        self._stats.sensors_reanchored += 1

    def _target_lag_ns(self, track: _Track[T]) -> int:
        """Its own lag from before the step, unless that was already out of line with the
        other sensors' (a clock wrong from the start): then theirs."""
        others = sorted(
            t.lag_ns for t in self._tracks.values() if t is not track and t.lag_ns is not None
        )
        own_ns = track.lag_ns
        if not others:
            return own_ns if own_ns is not None else 0
        others_ns = others[len(others) // 2]
        if own_ns is not None and abs(own_ns - others_ns) <= self._params.max_ahead_ns:
            return own_ns
        return others_ns

    def _lag_floors(self) -> _LagFloors:
        """The two smallest arrival lags, once per survey of all sensors (O(C), where asking
        each sensor for the others' floor would be O(C^2)); lags change only on a push."""
        floors = _LagFloors()
        for t in self._tracks.values():
            if t.lag_ns is not None:
                floors.add(t.index, t.lag_ns)
        return floors

    def _out_of_line(self, track: _Track[T], floors: _LagFloors | None = None) -> bool:
        """Its frames arrive more than ``max_ahead_ns`` later than another sensor's: its clock
        is behind theirs (or its link that slow); it is not waited for, nor lays the grid."""
        floor_ns = (floors or self._lag_floors()).without(track.index)
        if track.lag_ns is None or floor_ns is None:
            return False
        return track.lag_ns - floor_ns > self._params.max_ahead_ns

    def _due_ns(self, tracks: Iterable[_Track[T]]) -> int:
        """How long after a slot's centre these sensors' frames are due (>= 0): each one's
        expected offset in the slot (its phase; half a period while not known) plus how late
        its frames arrive (its lag). The wait budget counts from then, so frames late by a
        steady transport delay or queue (an overloaded host) are still waited for, and a
        sensor exposing early in the slot is given up on early (its frame was lost)."""
        due_ns = [
            (self._half_ns if t.phase_ns is None else t.phase_ns) + (t.lag_ns or 0) for t in tracks
        ]
        return max([0, *due_ns])

    def _drain(self, now_ns: int, *, final: bool) -> list[FrameSet[T]]:
        """Emit (or pass, if empty) slots in grid order while they are ready."""
        emitted: list[FrameSet[T]] = []
        if self._next_ref_ns is None and not self._start_grid(now_ns, final=final):
            return emitted
        ref_ns = self._next_ref_ns
        while ref_ns is not None and self.pending_frames:
            survey = self._survey(ref_ns)
            timed_out = final or now_ns >= ref_ns + survey.due_ns + self._params.wait_budget_ns
            if survey.waiting and not timed_out:
                break
            if survey.counts:
                frame_set = self._emit(ref_ns, survey)
                if frame_set is not None:
                    emitted.append(frame_set)
            else:
                jump = self._empty_jump(ref_ns, survey, now_ns, final=final)
                if jump is None:
                    break
                self._pass(ref_ns, survey, jump)
            ref_ns = self._next_ref_ns
        return emitted

    def _start_grid(self, now_ns: int, *, final: bool) -> bool:
        """Acquire the grid once no frame earlier than the earliest queued one can still come.

        The sensors whose first frame lies within a period of the earliest frame get their
        phases from it and the cut goes straight to the widest gap between them; the first
        slot is centred on them.
        """
        # A grid laid on a clock far behind the others' would hold their frames back that far.
        floors = self._lag_floors()
        heads = {
            name: t.queue[0].ts_ns
            for name, t in self._tracks.items()
            if t.queue and not self._out_of_line(t, floors)
        }
        if not heads:
            return False
        earliest_ns = min(heads.values())
        everyone_queued = all(t.queue for t in self._tracks.values())
        lag_ns = max([0, *(t.lag_ns for t in self._tracks.values() if t.lag_ns is not None)])
        # Every sensor's first frame lies within a period of the earliest: the first cut is
        # chosen among all of them however small the budget.
        wait_ns = max(self._params.wait_budget_ns, self._period_ns)
        if not (final or everyone_queued or now_ns >= earliest_ns + lag_ns + wait_ns):
            return False
        for name, head_ns in heads.items():
            if head_ns < earliest_ns + self._period_ns:
                self._tracks[name].restart_phase(head_ns - earliest_ns)
        self._next_ref_ns = earliest_ns
        self._origin_ns = earliest_ns
        self._retune_grid(margin_ns=0)
        return True

    def _survey(self, ref_ns: int) -> _Survey:
        """Drop frames of passed slots, then see where each sensor stands for slot ``ref_ns``."""
        survey = _Survey(ends_ns={}, counts={}, waiting=False, next_offset=None)
        awaited: list[_Track[T]] = []
        floors = self._lag_floors()
        for name, track in self._tracks.items():
            self._drop_passed(track, track.start_ns)
            if track.phase_ns is None and track.queue:
                self._phase_from_head(track, ref_ns)
            # A sensor still without a phase has nothing queued before this slot's end.
            end_ns = ref_ns + (track.phase_ns or 0) + self._half_ns
            survey.ends_ns[name] = end_ns
            if not track.queue:
                if self._is_live(track, ref_ns, floors):
                    survey.waiting = True
                    awaited.append(track)
                continue
            count = self._count_before(track.queue, end_ns)
            if count:
                survey.counts[name] = count
                continue
            offset = 1 + (track.queue[0].ts_ns - end_ns) // self._period_ns
            if survey.next_offset is None or offset < survey.next_offset:
                survey.next_offset = offset
        survey.due_ns = self._due_ns(awaited)
        return survey

    def _phase_from_head(self, track: _Track[T], ref_ns: int) -> None:
        """Give a sensor without a phase the offset of its first queued frame from the nearest
        slot centre, once that frame is not beyond slot ``ref_ns``."""
        offset_ns = track.queue[0].ts_ns - ref_ns
        if offset_ns >= self._half_ns:
            return  # its slot is yet to come: the grid may still move before it does
        phase_ns = (offset_ns + self._half_ns) % self._period_ns - self._half_ns
        track.restart_phase(phase_ns)
        track.fresh = True
        # A frame nearest an earlier slot's centre belongs to a slot already passed.
        self._drop_passed(track, ref_ns + phase_ns - self._half_ns)

    def _drop_passed(self, track: _Track[T], start_ns: int | None) -> None:
        """Drop queued frames before ``start_ns``: they fall into slots already passed."""
        while start_ns is not None and track.queue and track.queue[0].ts_ns < start_ns:
            frame = track.queue.popleft()
            last_ns = track.last_used_ns
            if last_ns is not None and abs(frame.ts_ns - last_ns) < self._half_ns:
                self._stats.frames_dropped_duplicate += 1
            else:
                self._stats.frames_dropped_late += 1

    @staticmethod
    def _count_before(queue: deque[_Frame[T]], end_ns: int) -> int:
        count = 0
        for frame in queue:
            if frame.ts_ns >= end_ns:
                break
            count += 1
        return count

    def _is_live(self, track: _Track[T], ref_ns: int, floors: _LagFloors) -> bool:
        """Heard from within ``absent_after_ns`` of the slot's centre, counting in how much
        later than the earliest sensors' its frames arrive (a delayed or stepped-back clock
        is not an absent one)."""
        if self._out_of_line(track, floors):
            return False
        floor_ns = floors.lowest_ns
        behind_ns = max((track.lag_ns or 0) - (floor_ns or 0), 0)
        return self._heard_ns(track) + behind_ns >= ref_ns - self._params.absent_after_ns

    def _heard_ns(self, track: _Track[T]) -> int:
        """Its newest stamp; the grid's origin for a sensor never heard from."""
        return track.newest_ns if track.newest_ns is not None else self._origin_ns

    def _empty_jump(self, ref_ns: int, survey: _Survey, now_ns: int, *, final: bool) -> int | None:
        """How many slots an empty slot's grid may advance; None: nothing to advance to.

        Never past a slot whose frames may still come (a live sensor is awaited and the slot
        has not timed out), so passing the empty slots cannot make any frame late; and never
        beyond the queued frames: with none queued, the clock alone moves nothing. (After
        the worker stalled, deadlines measured on the old lag have all passed, but its frames
        still come, stamped where the grid stands: moving it to the clock would drop them
        all as late, for good.)
        """
        jump = survey.next_offset
        if jump is not None and survey.waiting and not final:
            budget_ns = self._params.wait_budget_ns + survey.due_ns
            first_open = (now_ns - budget_ns - ref_ns) // self._period_ns + 1
            jump = min(jump, first_open)
        return jump

    def _emit(self, ref_ns: int, survey: _Survey) -> FrameSet[T] | None:
        """Take slot ``ref_ns``'s frames, move the grid on, and build its set."""
        frames: dict[str, T] = {}
        stamps_ns: dict[str, int] = {}
        for name, track in self._tracks.items():
            count = survey.counts.get(name, 0)
            if not count:
                continue
            frame = self._take(track, count, ref_ns)
            self._learn_phase(track, frame.ts_ns, ref_ns)
            track.last_used_ns = frame.ts_ns
            if abs(frame.ts_ns - ref_ns) > self._params.tolerance_ns:
                self._stats.frames_dropped_tolerance += 1
                continue
            frames[name] = frame.item
            stamps_ns[name] = frame.ts_ns
        self._pass(ref_ns, survey, 1)
        fresh = any(track.fresh for track in self._tracks.values())
        # A phase learned from one frame may have picked the wrong side of the cut.
        self._retune_grid(margin_ns=0 if fresh else self._period_ns // _RECUT_MARGIN_DIV)
        for track in self._tracks.values():
            track.fresh = False
        return self._make_set(ref_ns, frames, stamps_ns)

    def _take(self, track: _Track[T], count: int, ref_ns: int) -> _Frame[T]:
        """Pop a sensor's ``count`` frames of one slot; keep the one nearest the centre."""
        frames = [track.queue.popleft() for _ in range(count)]
        kept = min(frames, key=lambda f: (abs(f.ts_ns - ref_ns), f.ts_ns))
        self._stats.frames_dropped_duplicate += count - 1
        return kept

    @staticmethod
    def _learn_phase(track: _Track[T], ts_ns: int, ref_ns: int) -> None:
        """Fold a frame's offset from its slot centre into its sensor's phase."""
        offset_ns = ts_ns - ref_ns
        phase_ns = track.phase_ns
        if phase_ns is None:
            track.restart_phase(offset_ns)
            phase_ns = offset_ns
        track.phase_samples = min(track.phase_samples + 1, _PHASE_GAIN_DIV)
        track.phase_ns = phase_ns + _round_div(offset_ns - phase_ns, track.phase_samples)

    def _pass(self, ref_ns: int, survey: _Survey, slots: int) -> None:
        """Move the grid ``slots`` slots on from ``ref_ns``; frames before it are now late."""
        skipped_ns = (slots - 1) * self._period_ns
        for name, track in self._tracks.items():
            track.start_ns = survey.ends_ns[name] + skipped_ns
        forget_before_ns = ref_ns + skipped_ns - self._params.relearn_phase_after_ns
        for track in self._tracks.values():
            if track.phase_ns is not None and self._heard_ns(track) < forget_before_ns:
                track.restart_phase(None)  # it may come back at another phase: re-learn it
        self._next_ref_ns = ref_ns + slots * self._period_ns

    def _retune_grid(self, margin_ns: int) -> None:
        """Move the cut if a gap wider by ``margin_ns`` exists, then centre the next slot on the
        phases (the sensors' expected times stay where they are)."""
        phased = sorted(
            (track.phase_ns, track.index, track)
            for track in self._tracks.values()
            if track.phase_ns is not None
        )
        if not phased or self._next_ref_ns is None:
            return
        phases_ns = self._recut([phase_ns for phase_ns, _, _ in phased], margin_ns)
        # Centre on the midrange; a shift of a period or more back would reorder the sets.
        shift_ns = max((min(phases_ns) + max(phases_ns)) // 2, 1 - self._period_ns)
        self._next_ref_ns += shift_ns
        for (_, _, track), phase_ns in zip(phased, phases_ns, strict=True):
            track.phase_ns = phase_ns - shift_ns

    def _recut(self, phases_ns: list[int], margin_ns: int) -> list[int]:
        """The sorted phases, with those after the widest inner gap moved a period back (to the
        next slot) if that gap is wider than the gap across the cut by more than ``margin_ns``.
        """
        if len(phases_ns) < 2:
            return phases_ns
        gaps_ns = [b - a for a, b in itertools.pairwise(phases_ns)]
        widest = max(range(len(gaps_ns)), key=lambda i: (gaps_ns[i], -i))
        across_ns = self._period_ns - (phases_ns[-1] - phases_ns[0])
        if gaps_ns[widest] <= across_ns + margin_ns:
            return phases_ns
        cut = widest + 1
        return phases_ns[:cut] + [phase_ns - self._period_ns for phase_ns in phases_ns[cut:]]

    def _make_set(
        self, ref_ns: int, frames: dict[str, T], stamps_ns: dict[str, int]
    ) -> FrameSet[T] | None:
        if not frames:
            return None
        if len(frames) < self._params.min_sensors:
            self._stats.sets_discarded_sparse += 1
            self._stats.frames_dropped_sparse += len(frames)
            return None
        missing = tuple(name for name in self._params.sensors if name not in frames)
        self._stats.sets_emitted += 1
        self._stats.frames_matched += len(frames)
        self._stats.complete_sets += not missing
        return FrameSet(
            reference_ns=ref_ns,
            frames=MappingProxyType(frames),
            timestamps_ns=MappingProxyType(stamps_ns),
            missing=missing,
        )


def skip_backlog(sets: Sequence[FrameSet[T]], max_backlog_ns: int) -> list[FrameSet[T]]:
    """The sets worth fusing of those ready at once: the ones within ``max_backlog_ns`` of the
    newest. A consumer that fell behind skips the older ones instead of falling further
    behind by fusing them."""
    if not sets:
        return []
    newest_ns = max(frame_set.reference_ns for frame_set in sets)
    return [fs for fs in sets if newest_ns - fs.reference_ns <= max_backlog_ns]
