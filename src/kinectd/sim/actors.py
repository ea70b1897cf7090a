"""Several actors in one scene: the combined render, who hides whom, who is tracked, body ids.

A scene of A actors is rendered as ONE capsule set (actor a's part k is capsule
``a * PARTS + k``, :func:`kinectd.sim.render.concat_capsules`), so a single z-buffered ray
cast gives each sensor's depth with the nearer surface winning and a combined label image
that names both the actor and the part of every body pixel. Each actor's own tracker sees
the combined depth but only its own parts as "own" (:func:`actor_labels`): another actor in
front of one of its joints is then an occluder like any other, which the existing occlusion
logic of :class:`kinectd.sim.kinect.SimulatedTracker` turns into an INFERRED joint pulled
toward the occluding surface.

What a sensor does with the bodies it sees:

* a body more than ``KinectNoise.lost_occluded_fraction`` of whose joints are hidden behind
  another actor is lost (:func:`hidden_fraction`), as is one the tracker itself drops
  (too few joints in view, a skeleton-loss burst);
* of the rest, at most ``KinectNoise.max_bodies`` are tracked: the nearest win
  (:func:`keep_nearest`);
* every (sensor, actor) track has an id that stays while it is tracked and a new one when it
  is reacquired after a loss (:class:`BodyIds`), as a real Kinect numbers its users.

Pure numpy, no randomness. Shapes: A actors, J joints, P = ``PARTS`` body parts, H x W
pixels.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import SensorCalibration
from kinectd.sim.body import BodyPart, Capsules, body_capsules
from kinectd.sim.kinect import KinectNoise, occluded_joints
from kinectd.sim.render import (
    LABEL_BACKGROUND,
    DepthImage,
    Environment,
    LabelImage,
    concat_capsules,
    render_depth_labels,
)

FloatArray = npt.NDArray[np.float64]

PARTS = len(BodyPart)  # capsules per actor
_DEFAULT_ENVIRONMENT = Environment()


def actor_capsules(poses_world_m: Sequence[npt.ArrayLike]) -> list[Capsules]:
    """One capsule set per actor (A) around each true pose (J, 3), world frame."""
    return [body_capsules(p) for p in poses_world_m]


def render_scene(
    capsules_world: Sequence[Capsules],
    calibration: SensorCalibration,
    environment: Environment = _DEFAULT_ENVIRONMENT,
) -> tuple[DepthImage, LabelImage]:
    """Noise-free depth (H, W) uint16 mm and combined labels (H, W) int16 of every actor.

    A combined label is ``actor * PARTS + part`` (-1: no body); one actor gives
    :func:`kinectd.sim.render.render_depth_labels`'s images exactly.
    """
    return render_depth_labels(concat_capsules(capsules_world), calibration, environment)


def label_owner(labels: LabelImage) -> npt.NDArray[np.intp]:
    """(H, W) actor index of each pixel of a combined label image, -1 where no body."""
    out: npt.NDArray[np.intp] = np.where(labels >= 0, labels // PARTS, -1).astype(np.intp)
    return out


def actor_labels(labels: LabelImage, actor: int) -> LabelImage:
    """(H, W) part labels of ``actor``'s own pixels, -1 elsewhere (other actors included):
    what that actor's tracker takes for its own body."""
    own = (labels >= 0) & (labels // PARTS == actor)
    out: LabelImage = np.where(own, labels % PARTS, LABEL_BACKGROUND).astype(np.int16)
    return out


def hidden_fraction(
    pose_world_m: npt.ArrayLike,
    calibration: SensorCalibration,
    depth_mm: DepthImage,
    labels: LabelImage,
    actor: int,
    params: KinectNoise,
) -> float:
    """Fraction of ``actor``'s J joints occluded by ANOTHER actor (its own limbs excluded).

    ``pose_world_m`` (J, 3) is the actor's true pose, ``depth_mm`` / ``labels`` (H, W) the
    sensor's noise-free combined images (:func:`render_scene`).
    """
    occluded, pixels = occluded_joints(
        pose_world_m, calibration, depth_mm, actor_labels(labels, actor), params
    )
    owner = label_owner(labels)[pixels[:, 1], pixels[:, 0]]
    by_other = occluded & (owner >= 0) & (owner != actor)
    return float(np.count_nonzero(by_other)) / float(occluded.shape[0])


def keep_nearest(
    candidates: npt.ArrayLike, distances_m: npt.ArrayLike, limit: int
) -> npt.NDArray[np.bool_]:
    """(A,) which candidate bodies a tracker following at most ``limit`` keeps: the nearest
    (ties: the lower actor index)."""
    ok = np.asarray(candidates, dtype=bool)
    d = np.asarray(distances_m, dtype=np.float64)
    order = sorted(np.flatnonzero(ok).tolist(), key=lambda a: (float(d[a]), a))
    out = np.zeros(ok.shape, dtype=bool)
    out[order[:limit]] = True
    return out


class BodyIds:
    """One sensor's body ids: an actor keeps its id while tracked and gets a fresh one (the
    next of the sensor's counter, from ``first_id``) each time it is reacquired."""

    def __init__(self, first_id: int = 1) -> None:
        self._next = first_id
        self._ids: dict[int, int] = {}

    def update(self, tracked: npt.ArrayLike) -> dict[int, int]:
        """{actor: body id} of the actors tracked now ((A,) bool), in actor order."""
        now = np.asarray(tracked, dtype=bool)
        ids: dict[int, int] = {}
        for actor in np.flatnonzero(now).tolist():
            if actor in self._ids:
                ids[actor] = self._ids[actor]
            else:
                ids[actor] = self._next
                self._next += 1
        self._ids = ids
        return dict(ids)
