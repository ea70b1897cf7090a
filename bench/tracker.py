"""The BlazePose RGB-D tracker on the simulator's frames: lifted joints vs ground truth, cost.

Simulates a take (or reads one made by ``kinectd simulate``), runs one
:class:`~kinectd.tracking.blazepose.BlazePoseTracker` per sensor in video mode over that
sensor's RGB frames, lifts the joints with its depth (kinectd.tracking.tracker) and compares
them, in each sensor's frame, with the simulator's truth (its TruthMessages). The
simulator's own Kinect emulation (the frames' joints) is shown alongside as a reference.
Lifting variants: depth alone, restricted to the player index (the Kinect's body mask, the
simulator supplies it), restricted to BlazePose's own segmentation mask. The landmarks are
computed once (with segmentation on) and replayed for each variant.

Then the per-frame cost: BlazePose (video mode, segmentation off and on) and the lifting
on the take's 640 x 480 frames, and BlazePose in static mode on the 512 x 512 astronaut
photograph. Wall time per frame and process CPU time per frame (CPU > wall: several cores).

Usage: python bench/tracker.py [--motion builtin:walk_circle] [--seconds 4] [--sensors 4]
       [--seed 0] [--recording take.mcap]
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
from skimage import data as skimage_data

from kinectd.config import Config
from kinectd.geometry.camera import invert_rigid, transform_points
from kinectd.offline.simulate import SimulateRequest, run_simulate
from kinectd.protocol.codec import decode
from kinectd.protocol.messages import FrameMessage, TruthMessage, message_from_envelope
from kinectd.recording.mcap_file import read_recording
from kinectd.skeleton.states import TrackingState
from kinectd.skeleton.topology import KINECT_V1
from kinectd.tracking.blazepose import BlazePoseTracker
from kinectd.tracking.landmarks import Landmarks
from kinectd.tracking.tracker import SkeletonFromRgbd

FloatArray = npt.NDArray[np.float64]

GROUPS: dict[str, tuple[str, ...]] = {
    "trunk": ("HipCenter", "Spine", "ShoulderCenter"),
    "head": ("Head",),
    "shoulders, elbows": ("ShoulderLeft", "ShoulderRight", "ElbowLeft", "ElbowRight"),
    "wrists, hands": ("WristLeft", "WristRight", "HandLeft", "HandRight"),
    "hips, knees": ("HipLeft", "HipRight", "KneeLeft", "KneeRight"),
    "ankles, feet": ("AnkleLeft", "AnkleRight", "FootLeft", "FootRight"),
}


@dataclass(frozen=True)
class Capture:
    frame: FrameMessage
    truth_sensor_m: FloatArray  # (J, 3) truth in the sensor frame


def captures(path: Path) -> dict[str, list[Capture]]:
    """Per sensor, its RGB-D frames with their truth, in capture order."""
    frames: dict[tuple[str, int], FrameMessage] = {}
    truths: dict[tuple[str, int], FloatArray] = {}
    for rec in read_recording(path, ["frame.", "truth."]):
        msg = message_from_envelope(decode(rec.parts))
        if isinstance(msg, FrameMessage) and msg.rgb is not None and msg.depth_mm is not None:
            frames[msg.sensor, msg.seq] = msg
        elif isinstance(msg, TruthMessage):
            truths[msg.sensor, msg.seq] = msg.joints_world_m
    out: dict[str, list[Capture]] = {}
    for key in sorted(frames.keys() & truths.keys()):
        frame = frames[key]
        sensor_from_world = invert_rigid(frame.calibration.world_from_sensor)
        out.setdefault(key[0], []).append(
            Capture(frame, transform_points(sensor_from_world, truths[key]))
        )
    return out


class Replay:
    """A landmark source that hands out landmarks computed before, in order."""

    def __init__(self, found: list[Landmarks | None], keep_mask: bool) -> None:
        self._found = iter(found)
        self._keep_mask = keep_mask

    def landmarks(self, rgb: npt.NDArray[np.uint8]) -> Landmarks | None:
        found = next(self._found)
        if found is None or self._keep_mask:
            return found
        return replace(found, body_mask=None)


@dataclass
class Result:
    """Per-frame errors (T, J) m and states (T, J); NaN error where no position."""

    errors_m: list[FloatArray]
    states: list[npt.NDArray[np.uint8]]

    def add(self, joints_m: FloatArray, states: npt.NDArray[np.uint8], truth: FloatArray) -> None:
        self.errors_m.append(np.linalg.norm(joints_m - truth, axis=1))
        self.states.append(states)


def landmarks_of(
    caps: list[Capture], clock: Callable[[], float]
) -> tuple[list[Landmarks | None], list[float]]:
    """BlazePose (video mode, segmentation on) over one sensor's frames, and its cost (s)."""
    found: list[Landmarks | None] = []
    costs: list[float] = []
    with BlazePoseTracker(segmentation=True) as tracker:
        for cap in caps:
            rgb = cap.frame.rgb
            if rgb is None:
                continue
            start = clock()
            found.append(tracker.landmarks(rgb))
            costs.append(clock() - start)
    return found, costs


@dataclass(frozen=True)
class Variant:
    mask: str  # "none", "player index" or "BlazePose"
    model_depth: bool


VARIANTS: dict[str, Variant] = {
    "depth only": Variant("none", model_depth=False),
    "depth, model depth for hidden joints (default)": Variant("none", model_depth=True),
    "player index mask, model depth": Variant("player index", model_depth=True),
    "BlazePose mask, model depth": Variant("BlazePose", model_depth=True),
}


def lifted(
    caps: list[Capture], found: list[Landmarks | None], variant: Variant
) -> tuple[Result, list[float]]:
    tracker = SkeletonFromRgbd(
        Replay(found, keep_mask=variant.mask == "BlazePose"),
        caps[0].frame.calibration,
        time.perf_counter,
        use_model_depth=variant.model_depth,
    )
    result = Result([], [])
    costs = []
    for cap in caps:
        f = cap.frame
        if f.rgb is None or f.depth_mm is None:
            continue
        labels = f.player_index if variant.mask == "player index" else None
        skeleton = tracker.process(f.rgb, f.depth_mm, labels)
        result.add(skeleton.joints_m, skeleton.states, cap.truth_sensor_m)
        costs.append(skeleton.lifting_s)
    return result, costs


def kinect_reference(caps: list[Capture]) -> Result:
    result = Result([], [])
    for cap in caps:
        result.add(cap.frame.joints_m.astype(np.float64), cap.frame.states, cap.truth_sensor_m)
    return result


def _stats(values: FloatArray) -> str:
    if values.size == 0:
        return "      -      -"
    return f"{100 * np.median(values):6.1f} {100 * np.percentile(values, 90):6.1f}"


def report(name: str, result: Result) -> Iterator[str]:
    errors = np.array(result.errors_m)
    states = np.array(result.states)
    yield f"\n{name}: error in cm (median, p90), share of joint-frames"
    yield f"  {'group':18s} {'tracked':>13s} {'inferred':>13s}   tracked inferred none"
    for group, joints in GROUPS.items():
        idx = [KINECT_V1.index(j) for j in joints]
        e, s = errors[:, idx], states[:, idx]
        tracked = e[(s == TrackingState.TRACKED) & np.isfinite(e)]
        inferred = e[(s == TrackingState.INFERRED) & np.isfinite(e)]
        shares = [np.mean(s == st) for st in (2, 1, 0)]
        yield (
            f"  {group:18s} {_stats(tracked)} {_stats(inferred)}   "
            f"{shares[0]:6.0%} {shares[1]:7.0%} {shares[2]:5.0%}"
        )
    every = errors[(states != TrackingState.NOT_TRACKED) & np.isfinite(errors)]
    yield f"  {'all with a position':18s} {_stats(every)}"


def _ms(values: list[float]) -> str:
    v = 1e3 * np.array(values)
    return f"median {np.median(v):6.1f} ms, p90 {np.percentile(v, 90):6.1f} ms"


def cost_of(
    source: Callable[[npt.NDArray[np.uint8]], object], images: list[npt.NDArray[np.uint8]]
) -> tuple[list[float], float]:
    """Wall seconds per call, and process CPU seconds per call on average."""
    walls = []
    cpu_start = time.process_time()
    for image in images:
        start = time.perf_counter()
        source(image)
        walls.append(time.perf_counter() - start)
    return walls, (time.process_time() - cpu_start) / len(images)


def costs(caps: list[Capture]) -> Iterator[str]:
    rgb = [c.frame.rgb for c in caps if c.frame.rgb is not None]
    yield f"\nper-frame cost ({os.cpu_count()} cores), {len(rgb)} frames of one sensor:"
    for seg in (False, True):
        with BlazePoseTracker(segmentation=seg) as tracker:
            tracker.landmarks(rgb[0])  # graph start-up
            walls, cpu = cost_of(tracker.landmarks, rgb)
        label = f"BlazePose video mode 640x480, segmentation {seg!s:5s}:"
        yield f"  {label:53s} {_ms(walls)}, CPU {1e3 * cpu:.1f} ms"
    photo = np.asarray(skimage_data.astronaut(), dtype=np.uint8)  # type: ignore[no-untyped-call]
    with BlazePoseTracker(static_image_mode=True) as tracker:
        walls, cpu = cost_of(tracker.landmarks, [photo] * 20)
    label = "BlazePose static mode, astronaut 512x512 (20 runs):"
    yield f"  {label:53s} {_ms(walls)}, CPU {1e3 * cpu:.1f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motion", default="builtin:walk_circle")
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--sensors", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--recording", type=Path, help="a take made by kinectd simulate")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.recording
        if path is None:
            path = Path(tmp) / "take.mcap"
            request = SimulateRequest(
                args.motion, path, args.seconds, sensors=args.sensors, seed=args.seed
            )
            run_simulate(request, Config())
        per_sensor = captures(path)
    total = sum(map(len, per_sensor.values()))
    print(f"{args.recording or args.motion}: {total} RGB-D frames from {len(per_sensor)} sensors")
    results = {v: Result([], []) for v in VARIANTS}
    lift_costs: list[float] = []
    detected = 0
    for caps in per_sensor.values():
        found, _ = landmarks_of(caps, time.perf_counter)
        detected += sum(f is not None for f in found)
        for variant, spec in VARIANTS.items():
            result, spent = lifted(caps, found, spec)
            results[variant].errors_m += result.errors_m
            results[variant].states += result.states
            lift_costs += spent
    print(f"BlazePose found the person in {detected} of {total} frames")
    for variant in VARIANTS:
        for line in report(f"BlazePose + depth ({variant})", results[variant]):
            print(line)
    reference = Result([], [])
    for caps in per_sensor.values():
        r = kinect_reference(caps)
        reference.errors_m += r.errors_m
        reference.states += r.states
    for line in report("reference: the simulator's Kinect skeleton", reference):
        print(line)
    for line in costs(next(iter(per_sensor.values()))):
        print(line)
    print(f"  {'registration + mapping + lifting:':53s} {_ms(lift_costs)}")


if __name__ == "__main__":
    main()
