"""Whole simulated frame sets: every sensor's skeleton, depth and RGB for one true pose.

Shapes: T frames, C sensors, J = 20 joints.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import SensorCalibration, SensorFrame
from kinectd.sim.body import body_capsules
from kinectd.sim.kinect import KinectNoise, SimulatedTracker
from kinectd.sim.motion import ProceduralMotion, procedural_motion
from kinectd.sim.render import (
    DepthNoise,
    Environment,
    FaceDrawing,
    RgbImage,
    add_depth_noise,
    face_photo,
    render_depth_labels,
    render_rgb,
)
from kinectd.sim.rig import sensor_names
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SceneOptions:
    """Everything about a simulated scene besides the pose and the rig.

    ``face_image`` None means :func:`kinectd.sim.render.face_photo`.
    """

    environment: Environment = field(default_factory=Environment)
    depth_noise: DepthNoise = field(default_factory=DepthNoise)
    face_drawing: FaceDrawing = field(default_factory=FaceDrawing)
    face_image: RgbImage | None = None


# Module-level defaults (frozen dataclasses, shared safely between calls).
DEFAULT_KINECT_NOISE = KinectNoise()
DEFAULT_SCENE = SceneOptions()


def simulate_frame(
    joints_world_m: npt.ArrayLike,
    rig: Sequence[SensorCalibration],
    names: Sequence[str],
    rng: np.random.Generator,
    timestamp_us: int,
    *,
    with_rgb: bool = True,
    with_depth: bool = True,
    noise: KinectNoise = DEFAULT_KINECT_NOISE,
    options: SceneOptions = DEFAULT_SCENE,
    trackers: Sequence[SimulatedTracker] | None = None,
) -> list[SensorFrame]:
    """One SensorFrame per sensor (C) of a true pose (J, 3) in the world.

    Skeletons come from the noise-free depth and labels; the depth image handed out has
    :func:`add_depth_noise` applied. ``skeleton_valid`` is False during a tracker's skeleton
    loss or when too few joints are in view for the tracker to report anyone
    (:func:`kinectd.sim.kinect.tracks_body`).

    ``trackers`` (one per sensor, C) carry each sensor's tracker state across frames; they
    observe at ``timestamp_us`` / 1e6 s and use their own ``KinectNoise`` (``noise`` is then
    unused). Without them every sensor gets a fresh ``SimulatedTracker(noise, rng)``: a
    stateless frame, as :func:`kinectd.sim.kinect.kinect_skeleton`.
    """
    joints = np.asarray(joints_world_m, dtype=np.float64)
    if joints.shape != (KINECT_V1.num_joints, 3):
        raise ValueError(
            f"joints_world_m: expected shape ({KINECT_V1.num_joints}, 3), got {joints.shape}"
        )
    if len(names) != len(rig):
        raise ValueError(f"names: expected {len(rig)} names (one per sensor), got {len(names)}")
    if trackers is not None and len(trackers) != len(rig):
        raise ValueError(
            f"trackers: expected {len(rig)} trackers (one per sensor), got {len(trackers)}"
        )
    capsules = body_capsules(joints)
    face = options.face_image
    if face is None and with_rgb:
        face = face_photo()
    frames = []
    for i, (name, calibration) in enumerate(zip(names, rig, strict=True)):
        depth, labels = render_depth_labels(capsules, calibration, options.environment)
        tracker = SimulatedTracker(noise, rng) if trackers is None else trackers[i]
        skeleton, states, valid = tracker.observe(
            joints, calibration, depth, labels, timestamp_us / 1e6
        )
        rgb = None
        if with_rgb:
            rgb = render_rgb(
                capsules,
                calibration,
                joints,
                face,
                environment=options.environment,
                drawing=options.face_drawing,
            )
        frames.append(
            SensorFrame(
                sensor=name,
                joints_m=skeleton,
                states=states,
                calibration=calibration,
                timestamp_us=int(timestamp_us),
                depth_mm=add_depth_noise(depth, rng, options.depth_noise) if with_depth else None,
                rgb=rgb,
                skeleton_valid=valid,
            )
        )
    return frames


def simulate_sequence(
    name: ProceduralMotion | str,
    seconds: float,
    rig: Sequence[SensorCalibration],
    rng: np.random.Generator,
    *,
    names: Sequence[str] | None = None,
    fps: float = 30.0,
    start_us: int = 0,
    with_rgb: bool = True,
    with_depth: bool = True,
    noise: KinectNoise = DEFAULT_KINECT_NOISE,
    options: SceneOptions = DEFAULT_SCENE,
) -> Iterator[tuple[FloatArray, list[SensorFrame]]]:
    """Frames of a procedural motion: yields (truth (J, 3) world, C SensorFrames) T times.

    Frame i is stamped ``start_us + i * round(1e6 / fps)`` (33333 us apart at 30 fps); all
    sensors share the stamp (no clock offsets or drift yet). ``names`` defaults to k0, k1, ...
    Each sensor has its own :class:`~kinectd.sim.kinect.SimulatedTracker` for the whole
    sequence (bias, correlated noise and failure bursts carry across frames).
    """
    truth = procedural_motion(name, seconds, fps)
    labels = list(names) if names is not None else sensor_names(len(rig))
    period_us = round(1e6 / fps)
    trackers = [SimulatedTracker(noise, rng) for _ in rig]
    for i, pose in enumerate(truth):
        frames = simulate_frame(
            pose,
            rig,
            labels,
            rng,
            start_us + i * period_us,
            with_rgb=with_rgb,
            with_depth=with_depth,
            noise=noise,
            options=options,
            trackers=trackers,
        )
        yield pose, frames
