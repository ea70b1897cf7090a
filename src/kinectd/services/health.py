"""The fusion worker's health verdict over a recent window (pure: fed events and ``now_ns``).

The worker tells :class:`HealthMonitor` what happens (a frame of a sensor arrived, the
matcher emitted a frame set, a skeleton went out) with the time on its monotonic clock, and
asks for a :class:`HealthReport` at any ``now_ns``. Everything is judged over the last
``window_s`` seconds, never since start-up, so a pipeline that recovers is healthy again one
window later. Unhealthy when, over the window:

* skeletons/s < 80 % of the sensors' frame rate;
* complete sets < 80 % of the sets;
* a sensor delivers below half its frame rate (the reason names it);
* the latency p99 exceeds ``latency_budget_ms``;
* the output jumps: a joint of consecutive skeletons moving faster than
  ``max_joint_speed_m_s`` (between skeletons at most ``jump_gap_s`` apart in capture time; the
  time step counts as at least half a frame period), non-finite joints, or the output's
  capture time going back;
* frames arrive but no skeleton came out for ``stalled_after_s`` (or none yet since frames
  started);
* the worker's loop was held up: a step ended more than ``max_loop_stall_ms`` after its
  sleep was due to end (the process starved of CPU, or a step that took that long). Under
  load the output can keep its rate while every set waits; this says so before the latency
  does, and on a machine too busy to deliver the skeletons it names the cause.

Start-up: until the window has filled, rates are not judged (``warming_up``): for
``window_s`` after the worker starts while no frame has come, and for ``window_s`` after the
first frame. With no frame at all after that, every sensor is reported below its rate.
Latency, jumps and the stall are judged from the first event on.

Each reason says whose fault it is (:class:`Fault`): only the worker's own (a stall, or
skeletons/s below half of what its fastest sensor delivers) withholds systemd's watchdog,
since restarting the worker cannot speed up a sensor, a loaded machine or the scene.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import UnifiedSkeleton
from kinectd.skeleton.topology import KINECT_V1
from kinectd.validation import check_range

SKELETON_SHARE = 0.8  # of the frame rate
COMPLETE_SHARE = 0.8  # of the sets
SENSOR_SHARE = 0.5  # of the frame rate, per sensor
# Skeletons/s below this share of the fastest sensor's frames/s is the worker's own failure:
# its inputs would allow more.
WORKER_SHARE = 0.5

FloatArray = npt.NDArray[np.float64]


class Fault(Enum):
    """Whose problem a reason is, and so whether restarting the worker can help."""

    WORKER = "worker"  # the fusion worker is stuck or failing: WATCHDOG=1 is withheld
    INPUT = "input"  # sensors, machine load or the scene: reported only


@dataclass(frozen=True)
class Reason:
    text: str
    fault: Fault


@dataclass(frozen=True)
class HealthParams:
    window_s: float = 3.0
    latency_budget_ms: float = 100.0
    max_joint_speed_m_s: float = 20.0
    stalled_after_s: float = 2.0
    # A longer gap between outputs' capture times (the body lost and found again, a sensor
    # back after a pause) makes the next pose no jump.
    jump_gap_s: float = 0.5
    # Far above a step's usual cost (the fusion of one set, ~5-30 ms, and a drained burst),
    # at two frame periods of held-up output.
    max_loop_stall_ms: float = 200.0

    def __post_init__(self) -> None:
        check_range("window_s", self.window_s, low=0.1, high=600.0)
        check_range("latency_budget_ms", self.latency_budget_ms, low=1.0, high=60_000.0)
        check_range("max_joint_speed_m_s", self.max_joint_speed_m_s, low=0.1, high=10_000.0)
        check_range("stalled_after_s", self.stalled_after_s, low=0.01, high=600.0)
        check_range("jump_gap_s", self.jump_gap_s, low=0.0, high=600.0)
        check_range("max_loop_stall_ms", self.max_loop_stall_ms, low=1.0, high=600_000.0)


class EventWindow:
    """The times (ns) of the events of the last ``window_ns``, and the newest event's time."""

    def __init__(self, window_ns: int) -> None:
        self._window_ns = window_ns
        self._ns: deque[int] = deque()
        self.first_ns: int | None = None
        self.last_ns: int | None = None

    def add(self, now_ns: int) -> None:
        self._ns.append(now_ns)
        if self.first_ns is None:
            self.first_ns = now_ns
        self.last_ns = now_ns
        self._prune(now_ns)

    def count(self, now_ns: int) -> int:
        self._prune(now_ns)
        return len(self._ns)

    def _prune(self, now_ns: int) -> None:
        while self._ns and now_ns - self._ns[0] > self._window_ns:
            self._ns.popleft()


@dataclass(frozen=True)
class _Output:
    received_ns: int
    latency_ns: int
    speed_m_s: float | None  # fastest joint since the previous output (None: not compared)
    jump: str | None


@dataclass(frozen=True)
class HealthReport:
    healthy: bool
    reasons: tuple[Reason, ...]
    warming_up: bool
    window_s: float  # what the rates below were measured over
    skeletons_per_s: float
    sets_per_s: float
    complete_share: float | None  # None: no set in the window
    sensor_fps: Mapping[str, float]
    latency_ms: Mapping[str, float | None]  # p50, p95, p99 over the window
    jumps: int
    max_joint_speed_m_s: float | None
    max_loop_stall_ms: float = 0.0  # the longest a step was held up in the window

    @property
    def feeds_watchdog(self) -> bool:
        """No reason is the worker's own (see :class:`Fault`)."""
        return not any(r.fault is Fault.WORKER for r in self.reasons)

    def reason_texts(self) -> list[str]:
        return [r.text for r in self.reasons]

    def to_json(self) -> dict[str, Any]:
        """status.fusion's ``health`` block (``healthy`` and ``reasons`` sit beside it)."""
        return {
            "window_s": round(self.window_s, 3),
            "warming_up": self.warming_up,
            "feeds_watchdog": self.feeds_watchdog,
            "worker_reasons": [r.text for r in self.reasons if r.fault is Fault.WORKER],
            "skeletons_per_s": round(self.skeletons_per_s, 2),
            "sets_per_s": round(self.sets_per_s, 2),
            "complete_share": None
            if self.complete_share is None
            else round(self.complete_share, 4),
            "jumps": self.jumps,
            "max_loop_stall_ms": round(self.max_loop_stall_ms, 1),
            "max_joint_speed_m_s": None
            if self.max_joint_speed_m_s is None
            else round(self.max_joint_speed_m_s, 2),
        }


class HealthMonitor:
    """Events in, :class:`HealthReport` out; see the module docstring for the rules."""

    def __init__(
        self,
        params: HealthParams,
        sensors: Sequence[str],
        frame_period_ns: int,
        started_ns: int,
    ) -> None:
        self.params = params
        self._window_ns = round(params.window_s * 1e9)
        self._rate_hz = 1e9 / frame_period_ns
        self._started_ns = started_ns
        self._frames = {name: EventWindow(self._window_ns) for name in sensors}
        self._sets: deque[tuple[int, bool]] = deque()  # (emitted at, complete)
        self._outputs: deque[_Output] = deque()
        self._last_skeleton_ns: int | None = None
        self._stalls: deque[tuple[int, int]] = deque()  # (step ended at, held up by ns)
        # (timestamp_us, positions) of the previous output, per person (None: one person).
        self._previous: dict[int | None, tuple[int, FloatArray]] = {}
        self._min_step_s = frame_period_ns / 2e9

    # ------------------------------------------------------------------ events

    def sensor_window(self, sensor: str) -> EventWindow:
        """The window a sensor's frames go into (the worker's per-sensor stats feed it)."""
        return self._frames[sensor]

    def frame(self, sensor: str, now_ns: int) -> None:
        self._frames[sensor].add(now_ns)

    def frame_set(self, now_ns: int, complete: bool) -> None:
        self._sets.append((now_ns, complete))
        self._prune(now_ns)

    def skeleton(
        self,
        now_ns: int,
        latency_ns: int,
        skeleton: UnifiedSkeleton,
        person_id: int | None = None,
    ) -> None:
        """An output skeleton; with several persons, each one's is compared with that
        person's previous one (``person_id``)."""
        speed, jump = self._compare(skeleton, person_id)
        self._outputs.append(_Output(now_ns, latency_ns, speed, jump))
        self._last_skeleton_ns = now_ns
        self._prune(now_ns)

    def loop_step(self, now_ns: int, held_up_ns: int) -> None:
        """A step of the worker's loop ended ``held_up_ns`` after its sleep was due to end
        (<= 0: on time)."""
        if held_up_ns > 0:
            self._stalls.append((now_ns, held_up_ns))
        self._prune(now_ns)

    def _compare(
        self, skeleton: UnifiedSkeleton, person_id: int | None
    ) -> tuple[float | None, str | None]:
        """The fastest joint since the previous output, and why it is a jump (if it is)."""
        positions = np.asarray(skeleton.positions_m, dtype=np.float64)
        if not np.isfinite(positions).all():
            return None, "non-finite joint positions"
        previous = self._previous.get(person_id)
        self._previous[person_id] = (skeleton.timestamp_us, positions)
        if previous is None:
            return None, None
        step_s = (skeleton.timestamp_us - previous[0]) / 1e6
        if step_s < 0.0:
            return None, f"output time went back {-step_s * 1e3:.0f} ms"
        if step_s > self.params.jump_gap_s or positions.shape != previous[1].shape:
            return None, None
        moved_m = np.linalg.norm(positions - previous[1], axis=1)
        joint = int(np.argmax(moved_m))
        speed = float(moved_m[joint]) / max(step_s, self._min_step_s)
        if speed <= self.params.max_joint_speed_m_s:
            return speed, None
        name = KINECT_V1.joints[joint] if joint < KINECT_V1.num_joints else f"joint {joint}"
        return speed, f"{name} at {speed:.0f} m/s > {self.params.max_joint_speed_m_s:g}"

    def _prune(self, now_ns: int) -> None:
        while self._sets and now_ns - self._sets[0][0] > self._window_ns:
            self._sets.popleft()
        while self._outputs and now_ns - self._outputs[0].received_ns > self._window_ns:
            self._outputs.popleft()
        while self._stalls and now_ns - self._stalls[0][0] > self._window_ns:
            self._stalls.popleft()

    # ------------------------------------------------------------------ the verdict

    def report(self, now_ns: int) -> HealthReport:
        self._prune(now_ns)
        warming_up = self._warming_up(now_ns)
        span_s = self._span_s(now_ns, warming_up)
        sensor_fps = {n: w.count(now_ns) / span_s for n, w in self._frames.items()}
        skeletons_per_s = len(self._outputs) / span_s
        complete = sum(1 for _, c in self._sets if c)
        share = complete / len(self._sets) if self._sets else None
        latency = percentiles_ms([o.latency_ns for o in self._outputs])
        jumps = [o.jump for o in self._outputs if o.jump is not None]
        speeds = [o.speed_m_s for o in self._outputs if o.speed_m_s is not None]
        reasons = [*self._stall(now_ns)]
        if not warming_up:
            reasons += self._rates(skeletons_per_s, share, sensor_fps)
        p99 = latency["p99"]
        if p99 is not None and p99 > self.params.latency_budget_ms:
            reasons.append(
                Reason(
                    f"latency p99 {p99:.0f} ms over the {self.params.latency_budget_ms:g} ms "
                    "budget",
                    Fault.INPUT,
                )
            )
        stall_ms = max((ns for _, ns in self._stalls), default=0) / 1e6
        if stall_ms > self.params.max_loop_stall_ms:
            reasons.append(
                Reason(
                    f"the worker's loop was held up {stall_ms:.0f} ms (CPU starved, or a slow "
                    f"step; over {self.params.max_loop_stall_ms:g} ms)",
                    Fault.INPUT,
                )
            )
        if jumps:
            times = "once" if len(jumps) == 1 else f"{len(jumps)} times"
            reasons.append(
                Reason(
                    f"output jumped {times} in {self.params.window_s:g} s: {jumps[-1]}", Fault.INPUT
                )
            )
        return HealthReport(
            healthy=not reasons,
            reasons=tuple(reasons),
            warming_up=warming_up,
            window_s=span_s,
            skeletons_per_s=skeletons_per_s,
            sets_per_s=len(self._sets) / span_s,
            complete_share=share,
            sensor_fps=sensor_fps,
            latency_ms=latency,
            jumps=len(jumps),
            max_joint_speed_m_s=max(speeds) if speeds else None,
            max_loop_stall_ms=stall_ms,
        )

    def _first_frame_ns(self) -> int | None:
        firsts = [w.first_ns for w in self._frames.values() if w.first_ns is not None]
        return min(firsts) if firsts else None

    def _warming_up(self, now_ns: int) -> bool:
        first = self._first_frame_ns()
        return now_ns - (self._started_ns if first is None else first) < self._window_ns

    def _span_s(self, now_ns: int, warming_up: bool) -> float:
        """The time the rates are measured over: the window, or what of it has passed."""
        first = self._first_frame_ns()
        if not warming_up or first is None:
            return self.params.window_s
        return max(now_ns - first, 1e9 / self._rate_hz) / 1e9

    def _stall(self, now_ns: int) -> list[Reason]:
        """Frames arriving but no skeleton coming out: the worker's own failure."""
        after_ns = round(self.params.stalled_after_s * 1e9)
        heard = [w.last_ns for w in self._frames.values() if w.last_ns is not None]
        if not heard or now_ns - max(heard) > after_ns:
            return []
        last = self._last_skeleton_ns
        if last is None:
            return [Reason("frames arriving but no skeleton yet", Fault.WORKER)]
        if now_ns - last > after_ns:
            return [
                Reason(
                    f"frames arriving but no skeleton for {(now_ns - last) / 1e9:.1f} s",
                    Fault.WORKER,
                )
            ]
        return []

    def _rates(
        self, skeletons_per_s: float, share: float | None, sensor_fps: Mapping[str, float]
    ) -> list[Reason]:
        rate = self._rate_hz
        out: list[Reason] = []
        if skeletons_per_s < SKELETON_SHARE * rate:
            fastest = max(sensor_fps.values(), default=0.0)
            fault = Fault.WORKER if skeletons_per_s < WORKER_SHARE * fastest else Fault.INPUT
            out.append(
                Reason(
                    f"skeletons {skeletons_per_s:.1f}/s, below {SKELETON_SHARE:.0%} of {rate:g} Hz",
                    fault,
                )
            )
        if share is not None and share < COMPLETE_SHARE:
            out.append(
                Reason(
                    f"complete sets {share:.0%} of {len(self._sets)}, below {COMPLETE_SHARE:.0%}",
                    Fault.INPUT,
                )
            )
        for name, fps in sensor_fps.items():
            if fps < SENSOR_SHARE * rate:
                out.append(
                    Reason(f"{name} at {fps:.1f} fps, below half of {rate:g} Hz", Fault.INPUT)
                )
        return out


def percentiles_ms(latencies_ns: Sequence[int]) -> dict[str, float | None]:
    """p50, p95 and p99 of durations in ns, in milliseconds (None without any)."""
    if not latencies_ns:
        return {"p50": None, "p95": None, "p99": None}
    values = np.asarray(latencies_ns, dtype=np.float64) / 1e6
    p50, p95, p99 = np.percentile(values, [50, 95, 99])
    return {"p50": round(float(p50), 3), "p95": round(float(p95), 3), "p99": round(float(p99), 3)}
