"""The fusion step's parts that grew faster than the sensors now grow linearly, with the
same results (issue 16, "Scale"; bench/fusion_scaling.py measures the cost).

- own-cloud normals gather each candidate's own view only (was: every view, then masked);
- the body shape's bone-length products pair each candidate with its 4 cyclic neighbours
  (was: all C (C - 1) / 2 pairs): the same pairs up to 9 candidates.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from kinectd.fusion import shape as shape_module
from kinectd.fusion.normals import DepthView, _gather, depth_normals, orient_outward
from kinectd.fusion.shape import PAIRS_PER_SENSOR, BodyShapeEstimator, sensor_pairs
from kinectd.fusion.types import SensorFrame
from kinectd.geometry.camera import invert_rigid
from kinectd.geometry.depth import fit_plane_normals, nearest_indices
from kinectd.geometry.vectors import unit
from kinectd.sim.rig import ring_rig
from kinectd.sim.scene import simulate_sequence

FloatArray = npt.NDArray[np.float64]


@pytest.fixture(scope="module")
def take6() -> list[list[SensorFrame]]:
    rng = np.random.default_rng(5)
    sets = simulate_sequence("walk_circle", 0.1, ring_rig(6), rng, with_rgb=False)
    return [list(frames) for _, frames in sets]


def _views(frames: list[SensorFrame]) -> list[DepthView]:
    out = []
    for f in frames:
        assert f.depth_mm is not None
        m = f.calibration.world_from_sensor
        out.append(DepthView(f.depth_mm, f.calibration.depth, m, invert_rigid(m)))
    return out


def _own_normals_by_masking(
    positions: FloatArray, views: list[DepthView], own: npt.NDArray[np.intp]
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """The former NormalCloud.OWN: gather every view, then mask the others' points out."""
    pts, valid = _gather(views, positions, 7)
    per_view = pts.shape[1] // len(views)
    view_of = np.arange(pts.shape[1]) // per_view
    valid = valid & (view_of[None, :] == own[:, None])
    k = min(20, pts.shape[1])
    idx, near_ok = nearest_indices(pts, valid, np.nan_to_num(positions), k, 0.25)
    near = pts[np.arange(len(positions))[:, None], idx]
    normals, _, ok = fit_plane_normals(near, near_ok, max(3, k // 2), 0.02)
    ok &= np.isfinite(positions).all(axis=1)
    observers = np.stack([v.world_from_sensor[:3, 3] for v in views])
    seen_from = observers[idx // per_view]
    sight = np.sum(np.where(near_ok[..., None], unit(seen_from - near), 0.0), axis=1)
    normals = np.where(ok[:, None], orient_outward(np.nan_to_num(normals), sight), np.nan)
    return normals, ok


def test_own_cloud_normals_are_those_of_gathering_every_view(
    take6: list[list[SensorFrame]],
) -> None:
    found = 0
    for frames in take6:
        views = _views(frames)
        world = np.concatenate(
            [
                f.joints_m @ f.calibration.world_from_sensor[:3, :3].T + f.calibration.position_m
                for f in frames
            ]
        )
        own = np.repeat(np.arange(len(frames)), 20)
        own[:20] = -1  # a candidate without depth of its own
        world[25] = np.nan  # and an unknown position
        expected, expected_ok = _own_normals_by_masking(world, views, own)
        normals, _, ok = depth_normals(world, views, 20, 7, 0.25, 0.02, own)
        np.testing.assert_array_equal(ok, expected_ok)
        np.testing.assert_allclose(normals[ok], expected[ok], atol=1e-12)
        assert not ok[:20].any()
        found += int(ok.sum())
    assert found >= 10  # the comparison is about real normals


def test_sensor_pairs_are_all_pairs_up_to_nine_then_linear() -> None:
    for count in range(2, 2 * PAIRS_PER_SENSOR + 2):
        a, b = sensor_pairs(count)
        t = np.triu_indices(count, 1)
        np.testing.assert_array_equal(a, t[0])
        np.testing.assert_array_equal(b, t[1])
    for count in (10, 12, 16, 32):
        a, b = sensor_pairs(count)
        assert len(a) == PAIRS_PER_SENSOR * count
        assert (a < b).all()
        assert len({(int(x), int(y)) for x, y in zip(a, b, strict=True)}) == len(a)
        gap = b - a
        assert (np.minimum(gap, count - gap) <= PAIRS_PER_SENSOR).all()


def _shape_lengths(candidates: int) -> tuple[FloatArray, int]:
    rng = np.random.default_rng(2)
    truth = simulate_truth()
    states = np.full((candidates, 20), 2, dtype=np.uint8)
    shape = BodyShapeEstimator()
    for t in range(30):
        pos = truth[None] + rng.normal(0.0, 0.02, (candidates, 20, 3))
        shape.observe(pos, states, t * 33_333)
    return shape.ideal_lengths_m(), int(shape.samples_per_bone()["Spine"])


def simulate_truth() -> FloatArray:
    from kinectd.sim.motion import procedural_motion

    pose: FloatArray = procedural_motion("walk_circle", 0.1, 30.0)[0]
    return pose


@pytest.mark.parametrize("candidates", [2, 5, 9])
def test_the_body_shape_of_up_to_nine_candidates_is_unchanged(
    monkeypatch: pytest.MonkeyPatch, candidates: int
) -> None:
    """Up to nine facing candidates (a 16-ring's facing half) the estimate takes every pair,
    as the all-pairs estimator did: the same lengths, the same sample counts."""
    lengths, samples = _shape_lengths(candidates)
    monkeypatch.setattr(shape_module, "sensor_pairs", lambda c: np.triu_indices(c, 1))
    all_pairs, all_samples = _shape_lengths(candidates)
    np.testing.assert_array_equal(lengths, all_pairs)
    assert samples == all_samples


def test_the_body_shape_of_16_candidates_takes_a_linear_number_of_pairs(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Beyond nine, 4 C pairs instead of C (C - 1) / 2; the lengths stay within a millimetre
    of the all-pairs estimate (bench: docs/fusion.md, "Cost per frame set vs sensors")."""
    lengths, samples = _shape_lengths(16)
    monkeypatch.setattr(shape_module, "sensor_pairs", lambda c: np.triu_indices(c, 1))
    all_pairs, all_samples = _shape_lengths(16)
    assert samples == 30 * (4 * 16 + 16)  # pairs + single sensors, per frame set
    assert all_samples == 30 * (120 + 16)
    np.testing.assert_allclose(lengths, all_pairs, atol=1e-3)
