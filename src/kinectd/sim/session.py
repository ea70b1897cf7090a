"""A simulated capture session: free-running sensors sampling a moving actor, in arrival order.

Every sensor follows its own :class:`~kinectd.sim.clocks.SensorClock` (phase, drift, drops,
host latency), so the sensors of one "frame set" see the actor at slightly different
instants, exactly as a real rig does. Each capture renders the actor at its true exposure
time (ground truth linearly interpolated from a dense truth track), runs the sensor's
skeleton tracker, adds depth noise and cross-talk from the other projectors, and comes out
as the two messages a capture process (and the simulator's ground-truth channel) would
publish: a :class:`~kinectd.protocol.messages.FrameMessage` and a
:class:`~kinectd.protocol.messages.TruthMessage`. Captures are yielded in host-stamp order,
the order in which a fusion worker on the bus receives them.

Pure numpy: randomness from the passed generator (one independent child stream per sensor,
so a sensor's frames do not depend on the others'), no wall clock (``wall_origin_ns`` is
passed in).

Several actors (``truth_world_m`` of shape (A, K, J, 3)) share the scene: every sensor
renders them all with one z-buffer and tracks up to its limit of them, each with its own
tracker state (:mod:`kinectd.sim.actors`); frames then carry several bodies and the truth all
actors. One actor takes exactly the draws and output it always did.

Shapes: A actors, K truth samples, C sensors, J joints, H x W pixels.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import SensorCalibration
from kinectd.protocol.messages import FrameMessage, TrackedBody, TruthMessage
from kinectd.sim.actors import (
    BodyIds,
    actor_capsules,
    actor_labels,
    hidden_fraction,
    keep_nearest,
    label_owner,
    render_scene,
)
from kinectd.sim.body import body_capsules
from kinectd.sim.clocks import ClockSamples, SensorClock, frame_times, truth_at
from kinectd.sim.interference import Interference, interference_mask
from kinectd.sim.kinect import KinectNoise, SimulatedTracker
from kinectd.sim.render import (
    add_depth_noise,
    face_photo,
    render_depth_labels,
    render_rgb,
    render_rgb_actors,
)
from kinectd.sim.scene import DEFAULT_SCENE, SceneOptions

FloatArray = npt.NDArray[np.float64]
DepthImage = npt.NDArray[np.uint16]

# 2026-01-01T00:00:00Z: a fixed wall-clock origin keeps recordings byte-reproducible.
DEFAULT_WALL_ORIGIN_NS = 1_767_225_600 * 1_000_000_000


@dataclass(frozen=True)
class SessionOptions:
    """What each capture carries and how the sensors misbehave besides their clocks."""

    with_rgb: bool = True
    with_depth: bool = True
    noise: KinectNoise = field(default_factory=KinectNoise)
    scene: SceneOptions = DEFAULT_SCENE
    interference: Interference = field(default_factory=Interference)
    wall_origin_ns: int = DEFAULT_WALL_ORIGIN_NS


@dataclass(frozen=True)
class Capture:
    """One frame as its capture process publishes it, and the truth at its exposure."""

    frame: FrameMessage
    truth: TruthMessage


@dataclass(frozen=True)
class _Event:
    host_ts_ns: int
    sensor: int
    sample: int  # index into that sensor's ClockSamples


def _schedule(samples: Sequence[ClockSamples]) -> list[_Event]:
    """All captures of all sensors in host-stamp order (ties: lower sensor index first)."""
    events = [
        _Event(int(s.host_ts_ns[k]), c, k) for c, s in enumerate(samples) for k in range(len(s))
    ]
    events.sort(key=lambda e: (e.host_ts_ns, e.sensor, e.sample))
    return events


class _SensorState:
    """Per-sensor mutable state: random stream, tracker, latest noise-free depth."""

    def __init__(
        self,
        name: str,
        calibration: SensorCalibration,
        rng: np.random.Generator,
        noise: KinectNoise,
        actors: int = 1,
    ) -> None:
        self.name = name
        self.calibration = calibration
        self.rng = rng
        self.tracker = SimulatedTracker(noise, rng)
        # Actors past the first get trackers of their own (own bias, own noise processes) on
        # child streams, so the one-actor path draws exactly what it always drew.
        self.trackers = [self.tracker] + [
            SimulatedTracker(noise, child)
            for child in (rng.spawn(actors - 1) if actors > 1 else [])
        ]
        self.body_ids = BodyIds()
        self.clean_depth: DepthImage | None = None
        self.seq = 0


def simulate_session(
    truth_times_s: npt.ArrayLike,
    truth_world_m: npt.ArrayLike,
    rig: Sequence[SensorCalibration],
    names: Sequence[str],
    clocks: Sequence[SensorClock],
    rng: np.random.Generator,
    options: SessionOptions = SessionOptions(),
) -> Iterator[Capture]:
    """Every sensor's captures over the truth's time span, in host-stamp order.

    Args:
        truth_times_s: (K,) strictly increasing true times of the truth samples, seconds on
            the host monotonic clock (the session runs from the first to the last).
        truth_world_m: (K, J, 3) true world joints of one actor, or (A, K, J, 3) of A
            actors on the same time axis (A = 1 is the one-actor case, draw for draw).
        rig, names, clocks: one calibration, name and clock per sensor (C each).
        rng: the session's generator; each sensor draws from its own spawned child.
        options: content and misbehaviour of the captures.
    """
    times = np.asarray(truth_times_s, dtype=np.float64)
    truth = np.asarray(truth_world_m, dtype=np.float64)
    if truth.ndim == 4 and truth.shape[0] == 1:
        truth = truth[0]
    if truth.ndim not in {3, 4}:
        raise ValueError(f"truth_world_m: expected (K, J, 3) or (A, K, J, 3), got {truth.shape}")
    actors = 1 if truth.ndim == 3 else truth.shape[0]
    if not (len(rig) == len(names) == len(clocks)):
        raise ValueError(
            f"rig, names, clocks: expected one per sensor, got {len(rig)}, {len(names)}, "
            f"{len(clocks)}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"names: sensor names must be unique, got {list(names)}")
    if times.ndim != 1 or times.shape[0] < 2:
        raise ValueError(f"truth_times_s: expected (K,) with K >= 2, got {times.shape}")
    streams = rng.spawn(len(rig))
    states = [
        _SensorState(n, cal, s, options.noise, actors)
        for n, cal, s in zip(names, rig, streams, strict=True)
    ]
    # Clocks run from the truth's start; their frames are shifted onto its time axis.
    duration_s = float(times[-1] - times[0])
    samples = [
        frame_times(clock, duration_s, st.rng) for clock, st in zip(clocks, states, strict=True)
    ]
    face = (
        face_photo()
        if options.with_rgb and options.scene.face_image is None
        else options.scene.face_image
    )
    capture = _capture if actors == 1 else _capture_actors
    for event in _schedule(samples):
        yield capture(event, samples[event.sensor], states, times, truth, face, options)


def _capture(
    event: _Event,
    samples: ClockSamples,
    states: Sequence[_SensorState],
    times: FloatArray,
    truth: FloatArray,
    face: npt.NDArray[np.uint8] | None,
    options: SessionOptions,
) -> Capture:
    st = states[event.sensor]
    exposure_s = float(times[0] + samples.exposure_true_s[event.sample])
    pose = truth_at(np.array([exposure_s]), times, truth)[0]
    capsules = body_capsules(pose)
    clean, labels = render_depth_labels(capsules, st.calibration, options.scene.environment)
    st.clean_depth = clean
    joints, states_j, valid = st.tracker.observe(pose, st.calibration, clean, labels, exposure_s)
    depth = None
    if options.with_depth:
        depth = add_depth_noise(clean, st.rng, options.scene.depth_noise)
        others = [
            (o.clean_depth, o.calibration)
            for o in states
            if o is not st and o.clean_depth is not None
        ]
        depth[interference_mask(clean, st.calibration, others, st.rng, options.interference)] = 0
    rgb = None
    if options.with_rgb:
        rgb = render_rgb(
            capsules,
            st.calibration,
            pose,
            face,
            environment=options.scene.environment,
            drawing=options.scene.face_drawing,
        )
    host_ts_ns = event.host_ts_ns + round(times[0] * 1e9)
    frame = FrameMessage(
        sensor=st.name,
        seq=st.seq,
        frame_index=int(samples.frame_index[event.sample]),
        device_ts_us=int(samples.device_ts_us[event.sample]),
        host_ts_ns=host_ts_ns,
        wall_ts_ns=options.wall_origin_ns + host_ts_ns,
        joints_m=joints.astype(np.float32),
        states=states_j,
        calibration=st.calibration,
        skeleton_valid=valid,
        depth_mm=depth,
        rgb=rgb,
        player_index=(labels >= 0).astype(np.uint8) if options.with_depth else None,
    )
    truth_msg = TruthMessage(
        sensor=st.name,
        seq=st.seq,
        exposure_ns=round(exposure_s * 1e9),
        joints_world_m=pose,
    )
    st.seq += 1
    return Capture(frame=frame, truth=truth_msg)


def _capture_actors(
    event: _Event,
    samples: ClockSamples,
    states: Sequence[_SensorState],
    times: FloatArray,
    truth: FloatArray,
    face: npt.NDArray[np.uint8] | None,
    options: SessionOptions,
) -> Capture:
    """:func:`_capture` of a scene of A actors; ``truth`` is (A, K, J, 3)."""
    st = states[event.sensor]
    cal = st.calibration
    params = options.noise
    exposure_s = float(times[0] + samples.exposure_true_s[event.sample])
    poses = [truth_at(np.array([exposure_s]), times, track)[0] for track in truth]
    capsules = actor_capsules(poses)
    clean, labels = render_scene(capsules, cal, options.scene.environment)
    st.clean_depth = clean
    # Every actor's tracker observes every capture (its noise processes and draws advance
    # whether or not the sensor ends up reporting that body).
    reports = [
        tracker.observe(pose, cal, clean, actor_labels(labels, a), exposure_s)
        for a, (tracker, pose) in enumerate(zip(st.trackers, poses, strict=True))
    ]
    seen = np.array(
        [
            valid
            and hidden_fraction(pose, cal, clean, labels, a, params)
            <= params.lost_occluded_fraction
            for a, (pose, (_, _, valid)) in enumerate(zip(poses, reports, strict=True))
        ]
    )
    distances = np.array([np.linalg.norm(pose[0] - cal.position_m) for pose in poses])
    ids = st.body_ids.update(keep_nearest(seen, distances, params.max_bodies))
    bodies = [
        TrackedBody(body_id, reports[a][0].astype(np.float32), reports[a][1])
        for a, body_id in ids.items()
    ]
    depth = None
    player_index = None
    if options.with_depth:
        depth = add_depth_noise(clean, st.rng, options.scene.depth_noise)
        others = [
            (o.clean_depth, o.calibration)
            for o in states
            if o is not st and o.clean_depth is not None
        ]
        depth[interference_mask(clean, cal, others, st.rng, options.interference)] = 0
        # k = the k-th body of the frame (primary first); untracked actors read background.
        slot = np.zeros(len(poses) + 1, dtype=np.uint8)  # index A (= -1) is the background
        for k, a in enumerate(ids, start=1):
            slot[a] = k
        player_index = slot[label_owner(labels)]
    rgb = None
    if options.with_rgb:
        rgb = render_rgb_actors(
            capsules,
            cal,
            poses,
            face,
            environment=options.scene.environment,
            drawing=options.scene.face_drawing,
        )
    # Nobody tracked: the first actor's would-be report, flagged invalid, as one actor does.
    primary = (
        bodies[0] if bodies else TrackedBody(0, reports[0][0].astype(np.float32), reports[0][1])
    )
    host_ts_ns = event.host_ts_ns + round(times[0] * 1e9)
    frame = FrameMessage(
        sensor=st.name,
        seq=st.seq,
        frame_index=int(samples.frame_index[event.sample]),
        device_ts_us=int(samples.device_ts_us[event.sample]),
        host_ts_ns=host_ts_ns,
        wall_ts_ns=options.wall_origin_ns + host_ts_ns,
        joints_m=primary.joints_m,
        states=primary.states,
        calibration=cal,
        skeleton_valid=bool(bodies),
        depth_mm=depth,
        rgb=rgb,
        player_index=player_index,
        body_id=primary.body_id,
        other_bodies=tuple(bodies[1:]),
    )
    truth_msg = TruthMessage(
        sensor=st.name,
        seq=st.seq,
        exposure_ns=round(exposure_s * 1e9),
        joints_world_m=poses[0],
        other_actors_world_m=np.stack(poses[1:]),
        body_actor={body_id: a for a, body_id in ids.items()},
    )
    st.seq += 1
    return Capture(frame=frame, truth=truth_msg)
