"""Rig profiles: which real rig the simulated sensors behave like.

A profile changes how the sensors err and how their clocks run, never what they report: every
profile records Kinect v1 skeletons (20 joints, ``TrackingState`` 0/1/2), the topology the
importers map Azure Kinect's 32 joints onto. The depth and RGB images stay the simulator's
Kinect v1 images in every profile.

* ``KINECT_V1``: the NW-UCLA-fitted Kinect v1 tracker (:class:`KinectNoise` defaults),
  free-running clocks (:func:`kinectd.sim.clocks.random_clock`) and projector cross-talk.
  It is what the simulator always did, draw for draw.
* ``AZURE``: a hardware-synced pair (or more) of Azure Kinects with the Body Tracking SDK,
  fitted to two published figures of a real pair (bench/rig_profiles.py, docs/simulator.md):
  a larger constant per-sensor, per-joint bias (what makes the sensors disagree after a rigid
  alignment), small white plus correlated jitter without the Kinect v1 knee and pelvis
  structure, no mirrored back views, occluded joints at low confidence (INFERRED), joints cut
  off by the image border predicted, fewer fast-motion failures; clocks slaved to one master
  (no drift, each subordinate exposing ~1 ms after it); no cross-talk (synced time-of-flight
  sensors interleave their laser pulses).

Pure: randomness only from a passed generator.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from kinectd.sim.clocks import SensorClock, random_clock
from kinectd.sim.interference import NO_INTERFERENCE, Interference
from kinectd.sim.kinect import KinectNoise
from kinectd.validation import ParamError, check_range


class RigProfile(Enum):
    """The real rig a simulation imitates (``--rig-profile``, ``[simulator] rig_profile``)."""

    KINECT_V1 = "kinect_v1"  # NW-UCLA-like Kinect v1 sensors, free-running
    AZURE = "azure"  # hardware-synced Azure Kinects with the Body Tracking SDK


def rig_profile(name: str) -> RigProfile:
    """The profile called ``name``; ParamError naming ``rig_profile`` and the allowed names."""
    try:
        return RigProfile(name)
    except ValueError:
        allowed = ", ".join(repr(p.value) for p in RigProfile)
        raise ParamError("rig_profile", f"one of {allowed}", name) from None


@dataclass(frozen=True)
class ClockModel:
    """How a profile's sensor clocks are drawn.

    Attributes:
        hardware_sync: False: every sensor free-runs on its own oscillator
            (:func:`random_clock`: random phase, +-50 ppm drift). True: the first sensor is
            the master (random phase, no drift) and each other sensor exposes
            ``sync_offset_s`` (uniform in the range) after it, at the master's rate.
        sync_offset_s: (min, max) delay of a subordinate's exposure after the master's, s.
        drop_prob: chance that a frame starts a drop (as :class:`SensorClock`).
    """

    hardware_sync: bool = False
    sync_offset_s: tuple[float, float] = (0.0, 0.0)
    drop_prob: float = SensorClock.drop_prob

    def __post_init__(self) -> None:
        low, high = self.sync_offset_s
        check_range("sync_offset_s", low, low=0.0)
        check_range("sync_offset_s", high, low=low)
        check_range("drop_prob", self.drop_prob, low=0.0, high=1.0, high_open=True)


@dataclass(frozen=True)
class RigProfileParams:
    """Everything a profile sets: the skeleton tracker, the clocks, the cross-talk."""

    noise: KinectNoise = field(default_factory=KinectNoise)
    clocks: ClockModel = field(default_factory=ClockModel)
    interference: Interference = field(default_factory=Interference)

    @property
    def tracker_limit(self) -> int:
        """How many skeletons each sensor tracks at once (``noise.max_bodies``)."""
        return self.noise.max_bodies


# Fitted on bench/rig_profiles.py's sweep to a real Azure Kinect pair's two published
# figures (sensor disagreement after rigid alignment 2.3 cm median, bone-length std
# 6.1-6.8 mm): sigma_bias_m sets most of the first and ~5 mm of the second (a constant offset
# in the sensor frame changes a bone's length as the bone turns), the jitter (white +
# correlated, one scale for every group) the rest of the second. Everything else is a guess
# from the SDK's documented behaviour (docs/simulator.md).
AZURE_NOISE = KinectNoise(
    sigma_torso_m=0.0011,
    sigma_girdle_m=0.0011,
    sigma_limb_m=0.0013,
    sigma_knee_m=0.0013,
    sigma_knee_flexed_m=0.0013,
    sigma_extremity_m=0.0017,
    sigma_shared_m=0.005,
    sigma_pelvis_m=0.0,
    sigma_hip_vertical_m=0.0,
    sigma_bias_m=0.0093,
    sigma_white_m=0.0007,
    correlation_time_s=0.2,
    sigma_inferred_m=0.025,
    occluder_pull=0.2,
    mirror_angle_deg=180.0,
    profile_sigma_scale=1.5,
    profile_inferred_prob=0.1,
    predict_outside_image=True,
    burst_rate_per_s=0.2,
    skeleton_loss_prob=0.05,
    # The Body Tracking SDK has no fixed skeleton limit; 6 matches the Kinect's six player
    # slots and keeps crowded scenes bounded (Kinect v1: 2, the KinectNoise default).
    max_bodies=6,
)

_PROFILES = {
    RigProfile.KINECT_V1: RigProfileParams(),
    RigProfile.AZURE: RigProfileParams(
        noise=AZURE_NOISE,
        clocks=ClockModel(hardware_sync=True, sync_offset_s=(0.0008, 0.0012)),
        interference=NO_INTERFERENCE,
    ),
}


def profile_params(profile: RigProfile) -> RigProfileParams:
    """The parameters of ``profile``."""
    return _PROFILES[profile]


def profile_clocks(model: ClockModel, count: int, rng: np.random.Generator) -> list[SensorClock]:
    """``count`` sensor clocks drawn from ``rng`` as ``model`` says.

    Free-running: one :func:`random_clock` per sensor, the draws the simulator has always
    made. Synced: each sensor's device origin, host latency and jitter are drawn the same
    way; the phase is the master's (sensor 0) plus a subordinate's offset, the drift 0.
    """
    if count < 0:
        raise ValueError(f"count: expected >= 0, got {count!r}")
    if not model.hardware_sync:
        return [random_clock(rng, drop_prob=model.drop_prob) for _ in range(count)]
    clocks = [random_clock(rng, drift_ppm=0.0, drop_prob=model.drop_prob) for _ in range(count)]
    if not clocks:
        return clocks
    low, high = model.sync_offset_s
    offsets_s = np.concatenate([[0.0], rng.uniform(low, high, size=count - 1)])
    master_s = clocks[0].phase_s
    return [replace(c, phase_s=master_s + float(o)) for c, o in zip(clocks, offsets_s, strict=True)]
