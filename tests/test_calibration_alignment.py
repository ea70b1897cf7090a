"""Views without timestamps put on one timeline by their motion
(:mod:`kinectd.calibration.alignment`), and the NW-UCLA importer using it. The views are
the built-in walk's ground truth seen from two ring sensors, with Kinect-sized noise and
mirrored back views, one of them at a lower rate over part of the take: the rate and
offset are known."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from kinectd.calibration.alignment import AlignmentParams, align_by_motion
from kinectd.calibration.skeleton import CalibrationError
from kinectd.geometry.camera import invert_rigid, look_at, transform_points
from kinectd.offline.importers import NwUclaAlignment, load_nw_ucla
from kinectd.sim.truth import load_truth
from kinectd.skeleton.topology import mirror_permutation

TRUTH_PER_FRAME = 4  # the truth is at 120 Hz, a Kinect at 30


@pytest.fixture(scope="module")
def circle_120hz() -> np.ndarray:
    return load_truth("builtin:walk_circle", 8.0).joints_world_m


@pytest.fixture(scope="module")
def walk_120hz(circle_120hz: np.ndarray) -> np.ndarray:
    """The circle walked with a wandering centre: a regular circle's motion cannot be
    aligned (see the ambiguity test)."""
    t_s = np.arange(len(circle_120hz)) / 120.0
    drift = np.stack([0.5 * np.sin(0.6 * t_s), 0 * t_s, 0.08 * t_s], axis=-1)
    out: np.ndarray = circle_120hz + drift[:, None, :]
    return out


def _view(
    world: np.ndarray, angle_rad: float, index: np.ndarray, noise_m: float, seed: int
) -> np.ndarray:
    """(Ts, J, 3) a sensor's skeletons at 30 Hz frame indices ``index`` (fractional)."""
    pose = look_at((np.cos(angle_rad) * 2.5, 1.0, np.sin(angle_rad) * 2.5), (0.0, 0.9, 0.0))
    at = world[np.rint(index * TRUTH_PER_FRAME).astype(int)]
    local = transform_points(invert_rigid(pose), at)
    forward = np.cross(at[:, 8] - at[:, 4], [0.0, 1.0, 0.0])
    back = np.einsum("ti,ti->t", forward, pose[:3, 3] - at[:, 0]) < 0
    local[back] = local[back][:, mirror_permutation()]
    rng = np.random.default_rng(seed)
    out: np.ndarray = local + rng.normal(scale=noise_m, size=local.shape)
    return out


@pytest.mark.parametrize(("rate", "offset"), [(1.0, 30.0), (1.5, 12.0), (2.0, 50.0)])
def test_a_partial_lower_rate_view_is_placed_at_its_true_rate_and_offset(
    walk_120hz: np.ndarray, rate: float, offset: float
) -> None:
    reference = _view(walk_120hz, np.pi / 2, np.arange(200.0), 0.02, seed=1)
    index = offset + np.arange(int((190 - offset) / rate)) * rate
    source = _view(walk_120hz, 0.0, index, 0.02, seed=2)
    found = align_by_motion(reference, source)
    assert found.rate == pytest.approx(rate, abs=0.03)
    assert found.offset_frames == pytest.approx(offset, abs=1.0)
    assert found.residual_m < 0.05  # 2 cm noise per coordinate on both views
    assert not found.ambiguous(AlignmentParams())


def test_a_regular_circle_is_reported_ambiguous(circle_120hz: np.ndarray) -> None:
    # Walking a circle at constant speed, a later instant is an earlier one rotated about
    # the centre: every offset fits rigidly.
    reference = _view(circle_120hz, np.pi / 2, np.arange(200.0), 0.02, seed=1)
    source = _view(circle_120hz, 0.0, 30.0 + np.arange(120.0), 0.02, seed=2)
    assert align_by_motion(reference, source).ambiguous(AlignmentParams())


def test_views_that_never_overlap_enough_are_an_error(walk_120hz: np.ndarray) -> None:
    reference = _view(walk_120hz, 0.0, np.arange(8.0), 0.0, seed=1)
    with pytest.raises(CalibrationError, match="never overlap"):
        align_by_motion(reference, reference)


def test_nw_ucla_import_aligns_views_by_motion_by_default(
    walk_120hz: np.ndarray, tmp_path: Path
) -> None:
    views = {
        "v01": _view(walk_120hz, np.pi / 2, np.arange(200.0), 0.01, seed=1),
        "v02": _view(walk_120hz, 0.0, 40.0 + np.arange(80) * 1.25, 0.01, seed=2),
    }
    paths = []
    for name, skeletons in views.items():
        path = tmp_path / f"a04_s01_e00_{name}.json"
        path.write_text(json.dumps({"skeletons": skeletons.round(5).tolist(), "label": 4}))
        paths.append(path)
    take = load_nw_ucla(paths)
    period_ns = 33_333_333
    np.testing.assert_allclose(np.diff(take.sensors["v02"].times_ns), 1.25 * period_ns, rtol=0.03)
    assert take.sensors["v02"].times_ns[0] == pytest.approx(40 * period_ns, abs=period_ns)
    assert "aligned by motion on v01" in take.alignment
    stretched = load_nw_ucla(paths, NwUclaAlignment.STRETCH)
    assert stretched.sensors["v02"].times_ns[0] == 0
    assert "stretched" in stretched.alignment
