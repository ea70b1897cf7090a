"""The clocked simulation session, projector cross-talk, truth tracks and the prefetch thread."""

from __future__ import annotations

import itertools
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from kinectd.fusion.types import SensorCalibration
from kinectd.offline.prefetch import Prefetch
from kinectd.sim.body import body_capsules
from kinectd.sim.clocks import SensorClock
from kinectd.sim.interference import Interference, interference_mask
from kinectd.sim.render import Environment, render_depth_labels
from kinectd.sim.rig import ring_rig
from kinectd.sim.session import Capture, SessionOptions, simulate_session
from kinectd.sim.truth import load_truth


def _clean_depths(num_sensors: int) -> tuple[list[np.ndarray], list[SensorCalibration]]:
    rig = ring_rig(num_sensors)
    pose = load_truth("builtin:walk_circle", 0.5).joints_world_m[0]
    capsules = body_capsules(pose)
    depths = [render_depth_labels(capsules, c, Environment())[0] for c in rig]
    return depths, rig


def test_interference_drops_patches_only_where_another_projector_lights() -> None:
    depths, rig = _clean_depths(2)
    rng = np.random.default_rng(0)
    always = Interference(drop_prob=1.0, patch_px=6)
    mask = interference_mask(depths[0], rig[0], [(depths[1], rig[1])], rng, always)
    assert mask.any()
    # Opposite sensors share the floor in front of both and the actor's sides, not everything.
    assert mask.mean() < 0.5 * (depths[0] > 0).mean()
    alone = interference_mask(depths[0], rig[0], [], rng, always)
    assert not alone.any()
    never = interference_mask(depths[0], rig[0], [(depths[1], rig[1])], rng, Interference(0.0))
    assert not never.any()


def test_interference_rate_follows_drop_prob() -> None:
    depths, rig = _clean_depths(2)
    full = interference_mask(
        depths[0], rig[0], [(depths[1], rig[1])], np.random.default_rng(1), Interference(1.0)
    )
    part = interference_mask(
        depths[0], rig[0], [(depths[1], rig[1])], np.random.default_rng(1), Interference(0.25)
    )
    assert np.all(full[part])  # every dropped patch is a lit one
    assert 0.15 < part.sum() / full.sum() < 0.35


def _session(seed: int, seconds: float = 1.0) -> list[Capture]:
    track = load_truth("builtin:turn_in_place", seconds)
    rig = ring_rig(3)
    clocks = [SensorClock(phase_s=0.004 * i, drop_prob=0.05, host_latency_s=0.02) for i in range(3)]
    options = SessionOptions(with_rgb=False)
    captures = simulate_session(
        track.times_s,
        track.joints_world_m,
        rig,
        ["a", "b", "c"],
        clocks,
        np.random.default_rng(seed),
        options,
    )
    return list(captures)


def test_session_captures_arrive_in_host_order_with_their_truth() -> None:
    captures = _session(4)
    stamps = [c.frame.host_ts_ns for c in captures]
    assert stamps == sorted(stamps)
    for name in "abc":
        mine = [c for c in captures if c.frame.sensor == name]
        assert [c.frame.seq for c in mine] == list(range(len(mine)))
        index = [c.frame.frame_index for c in mine]
        assert all(b > a for a, b in itertools.pairwise(index))
        assert 20 <= len(mine) <= 30  # ~30 fps for 1 s, some frames dropped
        for c in mine:
            assert c.truth.seq == c.frame.seq
            # Host stamp = exposure + latency (>= 0): never before the exposure.
            assert c.frame.host_ts_ns >= c.truth.exposure_ns
            assert c.frame.player_index is not None
            assert c.frame.player_index.shape == (480, 640)


def test_session_is_reproducible_and_seed_dependent() -> None:
    a, b, c = _session(5, 0.3), _session(5, 0.3), _session(6, 0.3)
    assert [x.frame.host_ts_ns for x in a] == [x.frame.host_ts_ns for x in b]
    np.testing.assert_array_equal(a[3].frame.joints_m, b[3].frame.joints_m)
    np.testing.assert_array_equal(a[3].frame.depth_mm, b[3].frame.depth_mm)
    assert not np.array_equal(a[3].frame.joints_m, c[3].frame.joints_m)


def test_session_rejects_mismatched_inputs() -> None:
    track = load_truth("builtin:punches", 0.2)
    with pytest.raises(ValueError, match="one per sensor"):
        list(
            simulate_session(
                track.times_s,
                track.joints_world_m,
                ring_rig(2),
                ["a"],
                [SensorClock()] * 2,
                np.random.default_rng(0),
            )
        )
    with pytest.raises(ValueError, match="unique"):
        list(
            simulate_session(
                track.times_s,
                track.joints_world_m,
                ring_rig(2),
                ["a", "a"],
                [SensorClock()] * 2,
                np.random.default_rng(0),
            )
        )


def test_load_truth_names_bad_specs(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"walk_circle.*builtin:moonwalk"):
        load_truth("builtin:moonwalk", 1.0)
    with pytest.raises(ValueError, match=r"\.bvh"):
        load_truth(str(tmp_path / "motion.txt"), 1.0)
    track = load_truth("builtin:walk_circle", 2.0)
    assert track.duration_s == pytest.approx(2.0 - 1 / 120)
    assert track.joints_world_m.shape == (240, 20, 3)


def test_prefetch_yields_everything_in_order() -> None:
    with Prefetch(range(1000), ahead=3) as items:
        assert list(items) == list(range(1000))


def test_prefetch_reraises_the_producer_error() -> None:
    def broken() -> Iterator[int]:
        yield 1
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"), Prefetch(broken()) as items:
        list(items)


def test_prefetch_stops_its_thread_when_left_early() -> None:
    def endless() -> Iterator[int]:
        i = 0
        while True:
            yield i
            i += 1

    before = threading.active_count()
    with Prefetch(endless(), ahead=2) as items:
        assert next(items) == 0
    assert threading.active_count() == before
