"""The health verdict (kinectd.services.health), pure: events and ``now_ns`` injected.

One test per reason, the start-up rules, the recovery one window later, and which reasons
withhold systemd's watchdog (only the worker's own faults).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from kinectd.config import ConfigError, load_config
from kinectd.fusion.types import SkeletonFlag, Terms, UnifiedSkeleton
from kinectd.services.health import Fault, HealthMonitor, HealthParams, HealthReport
from kinectd.validation import ParamError

SENSORS = ("k0", "k1", "k2", "k3")
PERIOD_NS = 33_333_333  # 30 Hz
T0 = 10**12
WINDOW_S = 3.0


def _skeleton(timestamp_us: int, offset_m: float = 0.0) -> UnifiedSkeleton:
    positions = np.linspace(0.0, 1.9, 60).reshape(20, 3) + offset_m
    return UnifiedSkeleton(
        timestamp_us=timestamp_us,
        positions_m=positions,
        orientations_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (20, 1)),
        states=np.full(20, 2, dtype=np.uint8),
        source=np.zeros(20, dtype=np.int16),
        weights=np.ones((20, 1)),
        joint_flags=np.zeros(20, dtype=np.uint8),
        flags=SkeletonFlag.NONE,
        sensors=("k0",),
        facing=("k0",),
        heading_world=np.array([0.0, 0.0, 1.0]),
        terms=Terms(0.0, 0.0, 0.0, 0.0),
    )


class Pipeline:
    """Drives a HealthMonitor as the worker would: frames, sets, skeletons, one per period."""

    def __init__(self, **params: float) -> None:
        self.params = HealthParams(window_s=WINDOW_S, **params)
        self.monitor = HealthMonitor(self.params, SENSORS, PERIOD_NS, started_ns=T0)
        self.now_ns = T0
        self.k = 0
        self.offset_m = 0.0

    def run(
        self,
        seconds: float,
        *,
        every: dict[str, int] | None = None,  # sensor -> delivers one period in N
        skeletons: bool = True,
        latency_ms: float = 10.0,
        step_m: float = 0.01,  # how far the body moves per period (0.3 m/s)
    ) -> HealthReport:
        every = every or {}
        for _ in range(round(seconds * 1e9 / PERIOD_NS)):
            self.k += 1
            self.now_ns = T0 + self.k * PERIOD_NS
            present = [s for s in SENSORS if self.k % every.get(s, 1) == 0]
            for s in present:
                self.monitor.frame(s, self.now_ns)
            if present:
                self.monitor.frame_set(self.now_ns, complete=len(present) == len(SENSORS))
                if skeletons:
                    self.offset_m += step_m
                    self.monitor.skeleton(
                        self.now_ns,
                        round(latency_ms * 1e6),
                        _skeleton(self.now_ns // 1000, self.offset_m),
                    )
        return self.monitor.report(self.now_ns)


def _texts(report: HealthReport) -> list[str]:
    return report.reason_texts()


def _reason(report: HealthReport, prefix: str, suffix: str) -> str:
    """The one reason of this shape (rates over a window of 3 s hold 90 or 91 periods)."""
    (text,) = [t for t in _texts(report) if t.startswith(prefix) and t.endswith(suffix)]
    return text


def test_a_pipeline_at_full_rate_is_healthy_with_no_reasons() -> None:
    report = Pipeline().run(5.0)
    assert report.healthy
    assert report.reasons == ()
    assert not report.warming_up
    assert report.skeletons_per_s == pytest.approx(30.0, abs=0.5)
    assert report.complete_share == 1.0
    assert all(fps == pytest.approx(30.0, abs=0.5) for fps in report.sensor_fps.values())
    assert report.latency_ms["p99"] == pytest.approx(10.0)
    assert report.max_joint_speed_m_s == pytest.approx(
        math.sqrt(3) * 0.01 / (PERIOD_NS / 1e9), rel=1e-3
    )
    assert report.feeds_watchdog


def test_a_sensor_below_half_its_rate_is_named() -> None:
    # k3 delivers every 4th period: 7.5 fps; three of four sets lack it.
    report = Pipeline().run(5.0, every={"k3": 4})
    assert not report.healthy
    assert report.sensor_fps["k3"] == pytest.approx(7.5, abs=0.4)
    _reason(report, "k3 at 7.", " fps, below half of 30 Hz")
    assert not any(t.startswith(("k0", "k1", "k2")) for t in _texts(report))
    assert report.complete_share == pytest.approx(0.25, abs=0.01)
    _reason(report, "complete sets 25% of 9", ", below 80%")
    # Sets still come at the frame rate (the others are on time): no skeleton-rate reason.
    assert not any(t.startswith("skeletons") for t in _texts(report))
    # A slow sensor is upstream: restarting the worker would not help.
    assert {r.fault for r in report.reasons} == {Fault.INPUT}
    assert report.feeds_watchdog


def test_a_sensor_at_just_over_half_its_rate_passes_but_sets_are_incomplete() -> None:
    report = Pipeline().run(5.0, every={"k1": 2})  # 15 fps: not below half
    assert not any(t.startswith("k1") for t in _texts(report))
    _reason(report, "complete sets 5", ", below 80%")


def test_every_sensor_slow_gives_too_few_skeletons_and_names_each_sensor() -> None:
    report = Pipeline().run(5.0, every=dict.fromkeys(SENSORS, 3))  # all at 10 fps
    assert report.skeletons_per_s == pytest.approx(10.0, abs=0.4)
    _reason(report, "skeletons 10.", "/s, below 80% of 30 Hz")
    for s in SENSORS:
        _reason(report, f"{s} at 10.", " fps, below half of 30 Hz")
    assert report.complete_share == 1.0  # they are slow together: every set is complete
    assert report.feeds_watchdog  # the worker fuses all its sensors deliver


def test_too_few_skeletons_from_sensors_at_full_rate_is_the_workers_fault() -> None:
    pipeline = Pipeline()
    pipeline.run(1.0)
    for _ in range(round(3.5e9 / PERIOD_NS)):  # frames at 30 fps, a skeleton every 3rd set
        pipeline.k += 1
        pipeline.now_ns = T0 + pipeline.k * PERIOD_NS
        for s in SENSORS:
            pipeline.monitor.frame(s, pipeline.now_ns)
        pipeline.monitor.frame_set(pipeline.now_ns, complete=True)
        if pipeline.k % 3 == 0:
            pipeline.monitor.skeleton(pipeline.now_ns, 10_000_000, _skeleton(pipeline.k * 33_333))
    report = pipeline.monitor.report(pipeline.now_ns)
    skeleton_reasons = [r for r in report.reasons if r.text.startswith("skeletons")]
    assert len(skeleton_reasons) == 1
    assert report.skeletons_per_s == pytest.approx(10.0, abs=0.4)
    assert skeleton_reasons[0].fault is Fault.WORKER
    assert not report.feeds_watchdog


def test_frames_in_and_no_skeleton_out_is_a_stall_of_the_worker() -> None:
    pipeline = Pipeline()
    assert pipeline.run(1.0).healthy
    report = pipeline.run(2.5, skeletons=False)
    assert "frames arriving but no skeleton for 2.5 s" in _texts(report)
    stall = next(r for r in report.reasons if r.text.startswith("frames arriving"))
    assert stall.fault is Fault.WORKER
    assert not report.feeds_watchdog


def test_frames_before_any_skeleton_count_as_a_stall_at_once() -> None:
    monitor = HealthMonitor(HealthParams(), SENSORS, PERIOD_NS, started_ns=T0)
    monitor.frame("k0", T0 + 1000)
    report = monitor.report(T0 + 2000)
    assert report.reason_texts() == ["frames arriving but no skeleton yet"]
    assert not report.feeds_watchdog


def test_latency_p99_over_the_budget() -> None:
    assert Pipeline(latency_budget_ms=100.0).run(5.0, latency_ms=99.0).healthy
    report = Pipeline(latency_budget_ms=100.0).run(5.0, latency_ms=140.0)
    assert _texts(report) == ["latency p99 140 ms over the 100 ms budget"]
    assert report.reasons[0].fault is Fault.INPUT
    assert report.feeds_watchdog


def test_a_loop_held_up_past_the_bound_is_named_and_clears_a_window_later() -> None:
    """Starved of CPU, the worker keeps its rate while every set waits: the held-up loop
    is the reason (the machine's load: the watchdog stays fed)."""
    pipeline = Pipeline()
    assert pipeline.run(4.0).healthy
    pipeline.monitor.loop_step(pipeline.now_ns, 150_000_000)  # under the 200 ms bound
    assert pipeline.monitor.report(pipeline.now_ns).healthy
    pipeline.monitor.loop_step(pipeline.now_ns, 340_000_000)
    report = pipeline.monitor.report(pipeline.now_ns)
    assert _texts(report) == [
        "the worker's loop was held up 340 ms (CPU starved, or a slow step; over 200 ms)"
    ]
    assert report.reasons[0].fault is Fault.INPUT
    assert report.feeds_watchdog
    assert report.to_json()["max_loop_stall_ms"] == 340.0
    assert pipeline.run(WINDOW_S + 0.5).healthy


def test_a_joint_moving_faster_than_the_bound_is_an_output_jump() -> None:
    pipeline = Pipeline(max_joint_speed_m_s=20.0)
    assert pipeline.run(4.0).healthy
    # One skeleton 1 m further along each axis within one period.
    pipeline.k += 1
    pipeline.now_ns = T0 + pipeline.k * PERIOD_NS
    for s in SENSORS:
        pipeline.monitor.frame(s, pipeline.now_ns)
    pipeline.monitor.frame_set(pipeline.now_ns, complete=True)
    jumped = _skeleton(pipeline.now_ns // 1000, pipeline.offset_m + 1.0)
    pipeline.monitor.skeleton(pipeline.now_ns, 10_000_000, jumped)
    report = pipeline.monitor.report(pipeline.now_ns)
    assert report.jumps == 1
    (text,) = _texts(report)
    # Every joint moved sqrt(3) m: 52 m/s (the fastest named).
    assert re.fullmatch(r"output jumped once in 3 s: [A-Za-z]+ at 52 m/s > 20", text), text
    assert report.feeds_watchdog
    # Jumping back is the second jump; a window later the output is steady again: healthy.
    assert pipeline.run(0.5).jumps == 2
    assert pipeline.run(3.5).healthy


def test_a_pose_after_a_long_gap_is_no_jump() -> None:
    monitor = HealthMonitor(HealthParams(jump_gap_s=0.5), SENSORS, PERIOD_NS, started_ns=T0)
    monitor.skeleton(T0, 0, _skeleton(0))
    monitor.skeleton(T0 + 600_000_000, 0, _skeleton(600_000, 1.0))  # 1.7 m in 0.6 s apart
    assert monitor.report(T0 + 600_000_000).jumps == 0


def test_non_finite_joints_and_time_going_back_are_jumps() -> None:
    monitor = HealthMonitor(HealthParams(), SENSORS, PERIOD_NS, started_ns=T0)
    monitor.skeleton(T0, 0, _skeleton(1_000_000))
    broken = _skeleton(1_033_333)
    broken.positions_m[4] = [1e30, np.inf, 0.0]
    monitor.skeleton(T0 + PERIOD_NS, 0, broken)
    monitor.skeleton(T0 + 2 * PERIOD_NS, 0, _skeleton(900_000))  # before the first
    report = monitor.report(T0 + 2 * PERIOD_NS)
    assert report.jumps == 2
    assert report.reason_texts() == ["output jumped 2 times in 3 s: output time went back 100 ms"]


def test_start_up_waits_a_window_before_judging_rates() -> None:
    monitor = HealthMonitor(HealthParams(window_s=WINDOW_S), SENSORS, PERIOD_NS, started_ns=T0)
    idle = monitor.report(T0 + 2_000_000_000)
    assert idle.healthy
    assert idle.warming_up
    silent = monitor.report(T0 + 3_500_000_000)
    assert not silent.warming_up
    assert [f"{s} at 0.0 fps, below half of 30 Hz" for s in SENSORS] == [
        t for t in silent.reason_texts() if "fps" in t
    ]
    assert silent.feeds_watchdog  # no frames at all: the captures' own watchdogs act


def test_the_first_window_after_the_first_frame_judges_no_rates() -> None:
    pipeline = Pipeline()
    report = pipeline.run(1.5, every={"k3": 4})
    assert report.warming_up
    assert report.healthy
    assert report.window_s == pytest.approx(1.5, abs=0.05)  # rates over what has passed
    assert report.sensor_fps["k3"] == pytest.approx(7.5, abs=1.0)
    assert not pipeline.run(2.0, every={"k3": 4}).healthy


def test_a_pipeline_recovers_one_window_after_the_fault_goes() -> None:
    pipeline = Pipeline()
    assert not pipeline.run(5.0, every={"k2": 10}).healthy
    assert not pipeline.run(1.0).healthy  # the window still holds the slow seconds
    assert pipeline.run(2.5).healthy


def test_the_json_block_says_whether_the_watchdog_is_fed() -> None:
    pipeline = Pipeline()
    pipeline.run(1.0)
    block = pipeline.run(2.5, skeletons=False).to_json()
    assert block["feeds_watchdog"] is False
    # Both the stall and too few skeletons while the sensors are at their rate.
    assert block["worker_reasons"][0] == "frames arriving but no skeleton for 2.5 s"
    assert block["worker_reasons"][1].startswith("skeletons ")
    assert block["window_s"] == WINDOW_S


def test_health_params_are_checked() -> None:
    with pytest.raises(ParamError, match="latency_budget_ms"):
        HealthParams(latency_budget_ms=0.0)
    with pytest.raises(ParamError, match="window_s"):
        HealthParams(window_s=math.nan)


def test_the_health_budgets_come_from_the_service_table(tmp_path: Path) -> None:
    path = tmp_path / "config.toml"
    path.write_text("[service]\nlatency_budget_ms = 40.0\nhealth_window_s = 5.0\n")
    service = load_config(path).service
    assert (service.latency_budget_ms, service.health_window_s) == (40.0, 5.0)
    assert service.max_joint_speed_m_s == 20.0
    path.write_text("[service]\nlatency_budget_ms = 0.0\n")
    with pytest.raises(ConfigError, match=r"config\.toml: .*latency_budget_ms"):
        load_config(path)
