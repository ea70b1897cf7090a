"""Face detectors side by side: OpenCV's Haar cascades against MediaPipe's BlazeFace.

Every detector gets the same searches in the same run (docs/tracker.md, "Face detectors"):

1. The simulator's faces: ``turn_in_place`` and ``walk_circle`` on a ring of 4 Kinects at
   2.5 m; each sensor frame's search is the fusion's own (``face_search`` around the noisy
   Head joint). Detection rate by the true facing angle (from the truth skeleton, as
   ``kinectd.sim.motion.facing_angle_deg``), and false positives where no face can be: the
   same search moved onto the torso and onto the background.
2. Real photographs shipped by installed packages: the astronaut (NASA, public domain),
   Grace Hopper (matplotlib's sample, public domain) and the cameraman (CC0, a profile), at
   full size and shrunk so the face is 30-60 px (a Kinect at 2.5 m sees ~32 px); searches
   centred on the face with the fusion's jitter. Negatives: coffee, chelsea (a cat) and the
   rocket, searched on a grid at three face sizes.
3. Time per detect() call: median over the simulator's searches (the fusion's region sizes).
4. The fusion (facing detector "face") on a turn_in_place take with Haar and three BlazeFaces:
   facing decisions against the truth, faces in front / behind, MPJPE.

Usage: python bench/faces.py [--seconds S] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import matplotlib.cbook
import matplotlib.image
import numpy as np
import numpy.typing as npt
import skimage.data
from skimage.transform import resize

from kinectd.fusion.facing import face_search
from kinectd.fusion.fuser import Fuser
from kinectd.fusion.params import FacingDetector, FacingParams, FusionParams
from kinectd.fusion.types import FaceBox, FaceDetector, FaceSearch
from kinectd.sim.motion import facing_angle_deg
from kinectd.sim.rig import ring_rig
from kinectd.sim.scene import simulate_sequence
from kinectd.skeleton.topology import KINECT_V1
from kinectd.tracking.blazepose import BlazeFaceDetector, BlazeFaceModel
from kinectd.vision.faces import HaarFaceDetector

RGB = npt.NDArray[np.uint8]
ANGLE_BINS_DEG = ((0.0, 45.0), (45.0, 90.0), (90.0, 120.0), (120.0, 180.01))
# Face widths in pixels after shrinking a photograph; None = full size.
PHOTO_FACE_PX: tuple[int | None, ...] = (None, 60, 48, 40, 35, 30)
# The fusion's search centre is the noisy head joint: search off-centre by this many faces.
JITTER_FACES = (-0.25, 0.0, 0.25)
HIT_IOU = 0.3


def _detectors() -> dict[str, FaceDetector]:
    out: dict[str, FaceDetector] = {"haar": HaarFaceDetector()}
    for model in BlazeFaceModel:
        for context in (1.0, 1.5, 2.5):
            name = f"blazeface {model.value.split('_')[0]} ctx{context}"
            out[name] = BlazeFaceDetector(model, context=context)
    return out


@dataclass
class Calls:
    """Every timed call on the simulator's face searches, in call order."""

    region_px: list[float] = field(default_factory=list)
    ms: dict[str, list[float]] = field(default_factory=dict)


@dataclass
class Tally:
    """Hits over searches, per detector, and each call's time."""

    hits: dict[str, int] = field(default_factory=dict)
    searches: int = 0
    times_ms: dict[str, list[float]] = field(default_factory=dict)

    def add(self, name: str, hit: bool, ms: float) -> None:
        self.hits[name] = self.hits.get(name, 0) + int(hit)
        self.times_ms.setdefault(name, []).append(ms)

    def rates(self) -> dict[str, float]:
        return {k: v / self.searches if self.searches else math.nan for k, v in self.hits.items()}


def _timed(detector: FaceDetector, rgb: RGB, search: FaceSearch) -> tuple[list[FaceBox], float]:
    t0 = time.perf_counter()
    boxes = detector.detect(rgb, search)
    return boxes, (time.perf_counter() - t0) * 1e3


def _shifted(search: FaceSearch, dx_px: int, dy_px: int) -> FaceSearch:
    """The same search moved (callers check that it stays inside the image)."""
    return replace(
        search,
        x0_px=search.x0_px + dx_px,
        x1_px=search.x1_px + dx_px,
        y0_px=search.y0_px + dy_px,
        y1_px=search.y1_px + dy_px,
    )


def _inside(search: FaceSearch, width: int, height: int) -> bool:
    return (
        search.x0_px >= 0
        and search.y0_px >= 0
        and search.x1_px <= width
        and (search.y1_px <= height)
    )


def simulator(
    detectors: dict[str, FaceDetector], seconds: float
) -> tuple[dict[str, Tally], Tally, Tally, Calls]:
    """Facing-angle bins, torso and background negatives, and the face searches' calls."""
    rig = ring_rig(4)
    params = FacingParams()
    head = KINECT_V1.index("Head")
    bins = {f"{lo:.0f}-{min(hi, 180):.0f}": Tally() for lo, hi in ANGLE_BINS_DEG}
    torso, scenery = Tally(), Tally()
    calls = Calls()
    rng = np.random.default_rng(3)
    for motion in ("turn_in_place", "walk_circle"):
        for truth, frames in simulate_sequence(motion, seconds, rig, rng):
            for calib, frame in zip(rig, frames, strict=True):
                if frame.rgb is None or not frame.skeleton_valid:
                    continue
                search = face_search(frame.joints_m[head], frame.calibration, params)
                if search is None:
                    continue
                angle = facing_angle_deg(truth, calib.position_m)
                label = next(
                    k for k, (lo, hi) in zip(bins, ANGLE_BINS_DEG, strict=True) if lo <= angle < hi
                )
                _run(detectors, frame.rgb, search, bins[label], calls)
                _negatives(detectors, frame.rgb, search, torso, scenery)
    return bins, torso, scenery, calls


def _run(
    detectors: dict[str, FaceDetector],
    rgb: RGB,
    search: FaceSearch,
    tally: Tally,
    calls: Calls | None = None,
) -> None:
    tally.searches += 1
    if calls is not None:
        calls.region_px.append(float(search.x1_px - search.x0_px))
    for name, det in detectors.items():
        boxes, ms = _timed(det, rgb, search)
        tally.add(name, bool(boxes), ms)
        if calls is not None:
            calls.ms.setdefault(name, []).append(ms)


def _negatives(
    detectors: dict[str, FaceDetector], rgb: RGB, search: FaceSearch, torso: Tally, scenery: Tally
) -> None:
    """The same search 2.5 region heights lower (the chest) and 3 widths aside (no body)."""
    height, width = rgb.shape[:2]
    w, h = search.x1_px - search.x0_px, search.y1_px - search.y0_px
    down = _shifted(search, 0, round(1.25 * h))
    if _inside(down, width, height):
        _run(detectors, rgb, down, torso)
    for dx in (-3 * w, 3 * w):
        aside = _shifted(search, dx, 0)
        if _inside(aside, width, height):
            _run(detectors, rgb, aside, scenery)
            break


@dataclass(frozen=True)
class Photo:
    name: str
    image: RGB
    face: FaceBox | None  # the face's box at full size (None: a negative)


def _skimage(name: str) -> RGB:
    """One of scikit-image's sample photographs as (H, W, 3) uint8 RGB."""
    image = np.asarray(getattr(skimage.data, name)(), dtype=np.uint8)
    return image if image.ndim == 3 else np.repeat(image[:, :, None], 3, axis=2)


def photos() -> list[Photo]:
    path = matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)
    grace = np.asarray(matplotlib.image.imread(path), dtype=np.uint8)
    return [
        # Boxes: OpenCV's frontal / profile cascade on the full-size photograph.
        Photo("astronaut", _skimage("astronaut"), FaceBox(177, 66, 95, 95, "frontal")),
        Photo("grace_hopper", grace, FaceBox(155, 105, 222, 222, "frontal")),
        Photo(
            "cameraman (profile)", _skimage("camera"), FaceBox(179, 101, 98, 98, "profile_right")
        ),
        Photo("coffee", _skimage("coffee"), None),
        Photo("chelsea", _skimage("chelsea"), None),
        Photo("rocket", _skimage("rocket"), None),
    ]


def _iou(a: FaceBox, b: FaceBox) -> float:
    w = min(a.x_px + a.width_px, b.x_px + b.width_px) - max(a.x_px, b.x_px)
    h = min(a.y_px + a.height_px, b.y_px + b.height_px) - max(a.y_px, b.y_px)
    inter = max(w, 0) * max(h, 0)
    return inter / (a.width_px * a.height_px + b.width_px * b.height_px - inter)


def _search(cx: float, cy: float, face_px: float, width: int, height: int) -> FaceSearch:
    """The fusion's search (FacingParams defaults) for a face of face_px centred at cx, cy."""
    p = FacingParams()
    r = p.search_radius_faces * face_px
    return FaceSearch(
        x0_px=max(0, math.floor(cx - r)),
        y0_px=max(0, math.floor(cy - r)),
        x1_px=min(width, math.ceil(cx + r)),
        y1_px=min(height, math.ceil(cy + r)),
        min_face_px=max(1, math.floor(p.min_size_ratio * face_px)),
        max_face_px=math.ceil(p.max_size_ratio * face_px),
        upscale=max(1.0, p.min_face_px / face_px),
    )


def _scaled(photo: Photo, face_px: int | None) -> tuple[RGB, FaceBox | None, float]:
    """The photograph shrunk so its face spans face_px (as is for None), its box, the scale."""
    if face_px is None or photo.face is None:
        return photo.image, photo.face, 1.0
    s = face_px / photo.face.width_px
    h, w = photo.image.shape[:2]
    small = resize(  # type: ignore[no-untyped-call]
        photo.image, (round(h * s), round(w * s), 3), anti_aliasing=True
    )
    image = np.clip(np.rint(small * 255.0), 0, 255).astype(np.uint8)
    f = photo.face
    box = FaceBox(round(f.x_px * s), round(f.y_px * s), face_px, face_px, f.kind)
    return image, box, s


def photo_faces(detectors: dict[str, FaceDetector]) -> dict[str, dict[str, Tally]]:
    """Per face photograph and face size: searches around the face with the fusion's jitter.
    Returns tallies of true hits ("hit") and of searches with a box off the face ("fp")."""
    out: dict[str, dict[str, Tally]] = {}
    for photo in photos():
        if photo.face is None:
            continue
        for face_px in PHOTO_FACE_PX:
            image, box, _ = _scaled(photo, face_px)
            if box is None:
                continue
            key = f"{photo.name} @ {'full' if face_px is None else f'{face_px} px'}"
            hits, fps = Tally(), Tally()
            for jx in JITTER_FACES:
                for jy in JITTER_FACES:
                    cx = box.x_px + box.width_px * (0.5 + jx)
                    cy = box.y_px + box.height_px * (0.5 + jy)
                    s = _search(cx, cy, box.width_px, image.shape[1], image.shape[0])
                    _photo_search(detectors, image, s, box, hits, fps)
            out[key] = {"hit": hits, "fp": fps}
    return out


def _photo_search(
    detectors: dict[str, FaceDetector],
    image: RGB,
    search: FaceSearch,
    truth: FaceBox,
    hits: Tally,
    fps: Tally,
) -> None:
    hits.searches += 1
    fps.searches += 1
    for name, det in detectors.items():
        boxes, ms = _timed(det, image, search)
        hits.add(name, any(_iou(b, truth) > HIT_IOU for b in boxes), ms)
        fps.add(name, any(_iou(b, truth) <= HIT_IOU for b in boxes), ms)


def photo_negatives(detectors: dict[str, FaceDetector]) -> dict[str, Tally]:
    """Searches on a grid over each face-free photograph, at faces of 35, 60 and 100 px."""
    out: dict[str, Tally] = {}
    for photo in photos():
        if photo.face is not None:
            continue
        h, w = photo.image.shape[:2]
        tally = Tally()
        for face_px in (35, 60, 100):
            for cy, cx in _grid(w, h, face_px):
                _run(detectors, photo.image, _search(cx, cy, face_px, w, h), tally)
        out[photo.name] = tally
    return out


def _grid(width: int, height: int, face_px: int) -> Iterator[tuple[float, float]]:
    step = face_px
    for cy in np.arange(face_px, height - face_px + 1, step):
        for cx in np.arange(face_px, width - face_px + 1, step):
            yield float(cy), float(cx)


FUSION_DETECTORS = (
    "haar",
    "blazeface short ctx1.5",
    "blazeface full ctx1.5",
    "blazeface full ctx2.5",
)


def fusion_effect(
    detectors: dict[str, FaceDetector], seconds: float
) -> dict[str, dict[str, float]]:
    """The fusion with detector "face" on one turn_in_place take (same seed) per detector:
    facing decisions that agree with the truth (angle < max_angle_deg), per sensor and
    frame set; faces seen by sensors within 30 deg of the actor's front and beyond 120 deg;
    and the fused skeleton's MPJPE against the truth."""
    rig = ring_rig(4)
    params = FusionParams(facing=FacingParams(detector=FacingDetector.FACE))
    out: dict[str, dict[str, float]] = {}
    for name in FUSION_DETECTORS:
        fuser = Fuser(params, face_detector=detectors[name])
        agree, pairs, errors_mm = 0, 0, []
        front, back = [0, 0], [0, 0]  # [faces, sensor frames]
        take = simulate_sequence("turn_in_place", seconds, rig, np.random.default_rng(5))
        for truth, frames in take:
            s = fuser.step(frames)
            for f in frames:
                angle = facing_angle_deg(truth, f.calibration.position_m)
                agree += (f.sensor in s.facing) == (angle < params.facing.max_angle_deg)
                pairs += 1
                tally = front if angle < 30.0 else back if angle > 120.0 else None
                if tally is not None:
                    tally[0] += f.sensor in s.faces_detected
                    tally[1] += 1
            errors_mm.append(1e3 * float(np.nanmean(np.linalg.norm(s.positions_m - truth, axis=1))))
        out[name] = {
            "facing agreement": agree / pairs,
            "faces within 30 deg": front[0] / max(front[1], 1),
            "faces beyond 120 deg": back[0] / max(back[1], 1),
            "MPJPE mm": float(np.mean(errors_mm)),
        }
    return out


def _fusion_table(rows: dict[str, dict[str, float]]) -> str:
    lines = ['## Fusion, facing detector "face", turn_in_place', "| | " + " | ".join(rows) + " |"]
    lines.append("|---" * (len(rows) + 1) + "|")
    for key in next(iter(rows.values())):
        cells = [
            f"{v[key]:.1f}" if key.endswith("mm") else f"{100 * v[key]:.0f}%" for v in rows.values()
        ]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _table(title: str, rows: dict[str, Tally]) -> str:
    names = list(next(iter(rows.values())).hits) if rows else []
    lines = [f"## {title}", "| | searches | " + " | ".join(names) + " |"]
    lines.append("|---" * (len(names) + 2) + "|")
    for key, t in rows.items():
        rates = t.rates()
        cells = " | ".join(f"{100 * rates[n]:.0f}%" for n in names)
        lines.append(f"| {key} | {t.searches} | {cells} |")
    return "\n".join(lines)


def _time_table(calls: Calls) -> str:
    names = list(calls.ms)
    widths = np.asarray(calls.region_px)
    lines = ["## ms per detect() on the simulator's searches (median / p90)"]
    lines.append("| region width px | searches | " + " | ".join(names) + " |")
    lines.append("|---" * (len(names) + 2) + "|")
    for lo, hi in ((0, 60), (60, 80), (80, 200)):
        sel = (widths >= lo) & (widths < hi)
        if not sel.any():
            continue
        cells = []
        for n in names:
            t = np.asarray(calls.ms[n])[sel]
            cells.append(f"{np.median(t):.2f} / {np.percentile(t, 90):.2f}")
        lines.append(f"| {lo}-{hi} | {int(sel.sum())} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="per simulated motion")
    parser.add_argument("--json", help="write the rates here too")
    args = parser.parse_args()
    detectors = _detectors()
    for det in detectors.values():  # first calls load the models: not timed below
        det.detect(_skimage("astronaut"), FaceSearch(0, 0, 512, 512, 20, 400, 1.0))
    bins, torso, scenery, calls = simulator(detectors, args.seconds)
    faces = photo_faces(detectors)
    negatives = photo_negatives(detectors)
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}\n"
    )
    sim_rows = {f"facing {k} deg": t for k, t in bins.items()}
    sim_rows |= {"torso (no face)": torso, "background (no face)": scenery}
    print(_table("Simulator: searches with a face found", sim_rows), "\n")
    print(_table("Photographs: face found (IoU > 0.3)", {k: v["hit"] for k, v in faces.items()}))
    print()
    fp_rows = {k: v["fp"] for k, v in faces.items()} | negatives
    print(_table("Photographs: searches with a box off the face", fp_rows), "\n")
    print(_time_table(calls), "\n")
    fusion = fusion_effect(detectors, args.seconds)
    print(_fusion_table(fusion))
    if args.json:
        report = {
            "cores": os.cpu_count(),
            "simulator": {k: t.rates() | {"searches": t.searches} for k, t in sim_rows.items()},
            "photo_hits": {k: v["hit"].rates() for k, v in faces.items()},
            "photo_false_positives": {k: t.rates() for k, t in fp_rows.items()},
            "median_ms": {n: float(np.median(t)) for n, t in calls.ms.items()},
            "p90_ms": {n: float(np.percentile(t, 90)) for n, t in calls.ms.items()},
            "fusion": fusion,
        }
        with open(args.json, "w", encoding="utf-8") as out:
            json.dump(report, out, indent=2)


if __name__ == "__main__":
    main()
