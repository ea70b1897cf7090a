"""``sim`` driver: the simulator as a live sensor (the code of ``kinectd simulate``).

Each capture process simulates its own sensor: the same truth track (deterministic from the
motion) seen from this sensor's pose, on this sensor's own free-running clock, with noise
drawn from ``seed`` and the sensor's index, so that sensors simulated in separate processes
see the same actor but are independent. Cross-talk from the other projectors needs their
depth images, which another process does not have: a live ``sim`` sensor has none (the
offline ``kinectd simulate`` renders all sensors together and has it). Laps of the motion
repeat with a new seed when looped.
"""

from __future__ import annotations

import numpy as np

from kinectd.clock import Clock, SystemClock
from kinectd.drivers.base import Capabilities, Pacing
from kinectd.drivers.paced import Anchor, Lap, PacedDriver
from kinectd.drivers.replay import driver_frame
from kinectd.fusion.types import SensorCalibration
from kinectd.sim.clocks import random_clock
from kinectd.sim.interference import NO_INTERFERENCE
from kinectd.sim.session import SessionOptions, simulate_session
from kinectd.sim.truth import TruthTrack, load_truth


class SimDriver(PacedDriver):
    """One simulated Kinect v1: depth, RGB and an SDK-like skeleton."""

    def __init__(
        self,
        name: str,
        calibration: SensorCalibration,
        *,
        index: int = 0,
        motion: str = "builtin:walk_circle",
        seconds: float | None = 8.0,
        seed: int = 0,
        with_rgb: bool = True,
        pacing: Pacing = Pacing.REALTIME,
        loop: bool = True,
        clock: Clock | None = None,
        epoch_ns: int | None = None,
    ) -> None:
        """``epoch_ns``: the clock time at which the motion starts, shared by the processes
        simulating the other sensors (None: when this one starts)."""
        self._name = name
        self._calibration = calibration
        self._index = index
        self._seed = seed
        self._track: TruthTrack = load_truth(motion, seconds)
        self._options = SessionOptions(with_rgb=with_rgb, interference=NO_INTERFERENCE)
        super().__init__(
            Capabilities(depth=True, rgb=with_rgb, skeleton=True),
            pacing=pacing,
            loop=loop,
            clock=clock or SystemClock(),
            anchor=None
            if epoch_ns is None
            else Anchor(epoch_ns, 0, lap_ns=round(self._track.duration_s * 1e9)),
        )

    def _lap(self, lap_number: int) -> Lap:
        rng = np.random.default_rng([self._seed, self._index, lap_number])
        clock = random_clock(rng)
        captures = simulate_session(
            self._track.times_s,
            self._track.joints_world_m,
            [self._calibration],
            [self._name],
            [clock],
            rng,
            self._options,
        )
        for capture in captures:
            yield capture.frame.host_ts_ns, driver_frame(capture.frame)
