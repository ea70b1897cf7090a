"""Surface normals at candidate joints, for the orientation term Phi.

From depth (the paper): the normal of the SVD plane through the ``neighbours`` points of the
merged (world-frame) point cloud nearest to the candidate joint. Neighbours are found without
a KD-tree: the joint is projected into every sensor's organized depth image, a W x W window
is gathered there, back-projected to the world, and the nearest points are kept
(kinectd.geometry.depth). The normal is oriented away from the body, i.e. towards the
sensors that measured the patch: a camera sees a surface only from outside. (Orienting
towards the patch's centroid, on the grounds that a Kinect joint lies behind the surface,
flips the normal of every joint that jitters in front of its surface.)

From skeleton geometry (no depth near the joint): torso joints take the actor's heading;
limb joints take the direction perpendicular to their bone that points out of the body and
forward. Candidates normalled this way are flagged NORMAL_FROM_SKELETON in the output.

Shapes: C candidate sensors, J joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kinectd.geometry.camera import Intrinsics
from kinectd.geometry.depth import (
    fit_plane_normals,
    gather_window_points,
    gather_window_points_stacked,
    nearest_indices,
)
from kinectd.geometry.vectors import unit
from kinectd.skeleton.topology import KINECT_V1, Topology

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_TORSO = (
    "HipCenter",
    "Spine",
    "ShoulderCenter",
    "Head",
    "ShoulderLeft",
    "ShoulderRight",
    "HipLeft",
    "HipRight",
)


@dataclass(frozen=True)
class DepthView:
    """One sensor's depth image with what is needed to lift it into the world frame."""

    depth_mm: npt.NDArray[np.uint16]
    intrinsics: Intrinsics
    world_from_sensor: FloatArray
    sensor_from_world: FloatArray


def depth_normals(
    positions_m: FloatArray,
    views: list[DepthView],
    neighbours: int,
    window_px: int,
    max_distance_m: float,
    max_surface_variation: float = 1.0,
    own_view: npt.NDArray[np.intp] | None = None,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Outward plane normals at each candidate from the merged depth clouds.

    Args:
        positions_m: (N, 3) world positions (NaN rows get no normal).
        views: the sensors whose depth images form the merged cloud.
        own_view: (N,) index into ``views`` of each candidate's own sensor (-1: none); when
            given, only that view's points are neighbours (``NormalCloud.OWN``).

    Returns:
        (normals (N, 3) unit, oriented by :func:`orient_outward`; centroids (N, 3) of the
        fitted patches; ok (N,)); rows with ok False are NaN.
    """
    n = positions_m.shape[0]
    if not views:
        nan = np.full((n, 3), np.nan)
        return nan, nan.copy(), np.zeros(n, dtype=bool)
    # k as if every view had been gathered (what the merged cloud offers), for both clouds.
    k = min(neighbours, len(views) * window_px * window_px)
    observers = np.stack([v.world_from_sensor[:3, 3] for v in views])
    if own_view is None:
        all_pts, all_valid = _gather(views, positions_m, window_px)
        # Axis 1 of the gathered points is view-major, the same number of pixels per view.
        view_of = np.arange(all_pts.shape[1]) // (all_pts.shape[1] // len(views))
    else:
        all_pts, all_valid, view_of = _gather_own(views, positions_m, window_px, own_view, k)
    idx, near_ok = nearest_indices(
        all_pts, all_valid, np.nan_to_num(positions_m), k, max_distance_m
    )
    rows = np.arange(n)[:, None]
    near = all_pts[rows, idx]
    normals, centroids, ok = fit_plane_normals(
        near, near_ok, min_points=max(3, k // 2), max_surface_variation=max_surface_variation
    )
    ok &= np.isfinite(positions_m).all(axis=1)
    seen_from = observers[view_of[rows, idx] if view_of.ndim == 2 else view_of[idx]]  # (N, k, 3)
    sight = np.sum(np.where(near_ok[..., None], unit(seen_from - near), 0.0), axis=1)
    normals = np.where(ok[:, None], orient_outward(np.nan_to_num(normals), sight), np.nan)
    return normals, centroids, ok


def _gather(
    views: list[DepthView], positions_m: FloatArray, window_px: int
) -> tuple[FloatArray, BoolArray]:
    """Window points of all views around each position: (N, M, 3) and valid (N, M)."""
    if len({v.depth_mm.shape for v in views}) == 1:
        intr = np.array(
            [
                [v.intrinsics.fx_px, v.intrinsics.fy_px, v.intrinsics.cx_px, v.intrinsics.cy_px]
                for v in views
            ]
        )
        return gather_window_points_stacked(
            [v.depth_mm for v in views],
            intr,
            np.stack([v.world_from_sensor for v in views]),
            positions_m,
            window_px,
        )
    pts, valid = zip(
        *(
            gather_window_points(
                v.depth_mm,
                v.intrinsics,
                v.world_from_sensor,
                v.sensor_from_world,
                positions_m,
                window_px,
            )
            for v in views
        ),
        strict=True,
    )
    return np.concatenate(pts, axis=1), np.concatenate(valid, axis=1)


def _gather_own(
    views: list[DepthView],
    positions_m: FloatArray,
    window_px: int,
    own_view: npt.NDArray[np.intp],
    k: int,
) -> tuple[FloatArray, BoolArray, npt.NDArray[np.intp]]:
    """Window points of each position's own view only: (N, M, 3), valid (N, M) and the view
    of each point (N, M), M = max(W * W, k) (invalid padding up to k).

    One window per candidate instead of one per candidate and view: the cost grows with the
    candidates alone, not with candidates x sensors. The points outside a candidate's own
    view were never its neighbours, so the normals are those of gathering every view.
    """
    n, m = positions_m.shape[0], window_px * window_px
    width = max(m, k)
    pts = np.zeros((n, width, 3))
    valid = np.zeros((n, width), dtype=bool)
    view_of = np.zeros((n, width), dtype=np.intp)
    for v in np.unique(own_view[own_view >= 0]):
        rows = np.flatnonzero(own_view == v)
        p, ok = _gather([views[v]], positions_m[rows], window_px)
        pts[rows, :m], valid[rows, :m], view_of[rows] = p, ok, v
    return pts, valid, view_of


def orient_outward(normals: FloatArray, sight: FloatArray) -> FloatArray:
    """Flip each normal (N, 3) to the side its patch was seen from: out of the body.

    A depth camera sees a surface point only from outside the body, so the outward normal
    there faces the camera. ``sight`` (N, 3) is the sum, over the patch's points, of the unit
    vectors from each point to the sensor that measured it. Unlike "towards the patch" or
    "away from the spine" this holds wherever the Kinect put the joint: in front of the
    surface, on it, or on the spine itself.
    """
    sign = np.where(np.sum(normals * sight, axis=1) < 0.0, -1.0, 1.0)
    out: FloatArray = normals * sign[:, None]
    return out


def spine_axis_points(positions_m: FloatArray, topology: Topology = KINECT_V1) -> FloatArray:
    """For every candidate joint, the nearest point on its own skeleton's spine segment.

    Args:
        positions_m: (C, J, 3).

    Returns:
        (C, J, 3).
    """
    hip = positions_m[:, topology.index("HipCenter"), :][:, None, :]
    top = positions_m[:, topology.index("ShoulderCenter"), :][:, None, :]
    seg = top - hip
    denom = np.maximum(np.sum(seg * seg, axis=2, keepdims=True), 1e-12)
    t = np.clip(np.sum((positions_m - hip) * seg, axis=2, keepdims=True) / denom, 0.0, 1.0)
    out: FloatArray = hip + t * seg
    return out


def skeleton_normals(
    positions_m: FloatArray, heading: FloatArray, topology: Topology = KINECT_V1
) -> FloatArray:
    """Normals (C, J, 3) from skeleton geometry alone.

    Torso joints face the actor's heading (3,). A limb joint's normal is perpendicular to its
    bone (parent -> joint) and points outward from the spine and forward: the part of a limb a
    sensor sees best is the side turned towards it, out of the body.
    """
    c, j, _ = positions_m.shape
    h = np.broadcast_to(heading, (c, j, 3))
    outward = positions_m - spine_axis_points(positions_m, topology)
    outward[..., 1] = 0.0
    outward = unit(outward)
    parents = np.array(topology.parents)
    parents[parents < 0] = topology.root
    bone = unit(positions_m - positions_m[:, parents, :])
    ref = np.nan_to_num(h) + np.nan_to_num(outward)
    perp = ref - np.sum(ref * np.nan_to_num(bone), axis=2, keepdims=True) * np.nan_to_num(bone)
    limb = unit(perp)
    torso = np.zeros(j, dtype=bool)
    torso[[topology.index(n) for n in _TORSO if n in topology.joints]] = True
    out = np.where(torso[None, :, None] | ~np.isfinite(limb), h, limb)
    result: FloatArray = np.array(out)
    return result


def candidate_normals(
    positions_m: FloatArray,
    views: list[DepthView],
    heading: FloatArray,
    neighbours: int,
    window_px: int,
    max_distance_m: float,
    topology: Topology = KINECT_V1,
    max_surface_variation: float = 1.0,
    own_view: npt.NDArray[np.intp] | None = None,
) -> tuple[FloatArray, BoolArray]:
    """Outward normals (C, J, 3) at every candidate, and which came from depth (C, J).

    Candidates without enough depth points, or whose neighbourhood is not planar (surface
    variation above ``max_surface_variation``), fall back to :func:`skeleton_normals`.
    ``own_view`` (C,) restricts each candidate sensor's neighbours to its own depth view.
    """
    c, j, _ = positions_m.shape
    flat = positions_m.reshape(c * j, 3)
    own = None if own_view is None else np.repeat(own_view, j)
    normals, _, ok = depth_normals(
        flat, views, neighbours, window_px, max_distance_m, max_surface_variation, own
    )
    fallback = skeleton_normals(positions_m, heading, topology).reshape(c * j, 3)
    out = np.where(ok[:, None], normals, fallback)
    return out.reshape(c, j, 3), ok.reshape(c, j)
