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

Shapes: K truth samples, C sensors, J joints, H x W pixels.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from kinectd.fusion.types import SensorCalibration
from kinectd.protocol.messages import FrameMessage, TruthMessage
from kinectd.sim.body import body_capsules
from kinectd.sim.clocks import ClockSamples, SensorClock, frame_times, truth_at
from kinectd.sim.interference import Interference, interference_mask
from kinectd.sim.kinect import KinectNoise, SimulatedTracker
from kinectd.sim.render import add_depth_noise, face_photo, render_depth_labels, render_rgb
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
    ) -> None:
        self.name = name
        self.calibration = calibration
        self.rng = rng
        self.tracker = SimulatedTracker(noise, rng)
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
        truth_world_m: (K, J, 3) true world joints.
        rig, names, clocks: one calibration, name and clock per sensor (C each).
        rng: the session's generator; each sensor draws from its own spawned child.
        options: content and misbehaviour of the captures.
    """
    times = np.asarray(truth_times_s, dtype=np.float64)
    truth = np.asarray(truth_world_m, dtype=np.float64)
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
        _SensorState(n, cal, s, options.noise)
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
    for event in _schedule(samples):
        yield _capture(event, samples[event.sensor], states, times, truth, face, options)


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
