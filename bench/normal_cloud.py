"""Own-view vs merged-cloud normals on random rigs: which should be the default cloud?

``cloud = "own"`` lets the capture processes compute the normals at the edge (features in a
compact ``frame.<sensor>``); ``"merged"`` (the paper) needs every sensor's depth in the
fusion. Each variant draws, from one seeded Generator (reproducible), a built-in motion,
3 to 8 sensors on a ring of radius 2.0-3.5 m turned by 0-360 deg, an actor offset of up to
0.6 m from the ring's centre (the rig is shifted instead: the same geometry) and a simulator
seed (bench/robustness.py's ranges, without its real captures and placement check). The
take is simulated in memory (depth, no RGB: geometric facing) and fused by the fusion modes
with both clouds, otherwise the defaults.
Prints per variant the mean per-joint error against the truth; then per mode the median
and worst of own/merged and of own - merged.

Usage: python bench/normal_cloud.py [--variants N] [--seconds S] [--seed N] [--jobs J]
       [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from kinectd.fusion.fuser import Fuser
from kinectd.fusion.params import FacingDetector, FusionMode, FusionParams, NormalCloud
from kinectd.sim.motion import ProceduralMotion
from kinectd.sim.rig import ring_rig
from kinectd.sim.scene import simulate_sequence

CLOUDS = (NormalCloud.OWN, NormalCloud.MERGED)
MODES = (FusionMode.SOLVE, FusionMode.SELECT, FusionMode.BLEND)


@dataclass(frozen=True)
class Variant:
    index: int
    motion: str
    sensors: int
    radius_m: float
    rotation_deg: float
    offset_m: tuple[float, float]
    seed: int
    seconds: float


def draw(count: int, seconds: float, seed: int) -> list[Variant]:
    rng = np.random.default_rng(seed)
    motions = [m.value for m in ProceduralMotion]
    out = []
    for i in range(count):
        r = float(rng.uniform(0.0, 0.6))
        a = float(rng.uniform(0.0, 2 * np.pi))
        out.append(
            Variant(
                index=i,
                motion=motions[int(rng.integers(len(motions)))],
                sensors=int(rng.integers(3, 9)),
                radius_m=float(rng.uniform(2.0, 3.5)),
                rotation_deg=float(rng.uniform(0.0, 360.0)),
                offset_m=(r * float(np.cos(a)), r * float(np.sin(a))),
                seed=int(rng.integers(2**31)),
                seconds=seconds,
            )
        )
    return out


def _params(mode: FusionMode, cloud: NormalCloud) -> FusionParams:
    base = FusionParams()
    return replace(
        base,
        mode=mode,
        facing=replace(base.facing, detector=FacingDetector.GEOMETRIC),
        normals=replace(base.normals, cloud=cloud),
    )


def run_variant(v: Variant) -> dict[str, Any]:
    rig = []
    for cal in ring_rig(v.sensors, radius_m=v.radius_m, first_angle_deg=v.rotation_deg):
        m = cal.world_from_sensor.copy()
        m[0, 3] -= v.offset_m[0]  # the actor offset from the centre = the rig shifted back
        m[2, 3] -= v.offset_m[1]
        rig.append(replace(cal, world_from_sensor=m))
    rng = np.random.default_rng(v.seed)
    seq = list(simulate_sequence(v.motion, v.seconds, rig, rng, with_rgb=False))
    row: dict[str, Any] = {"variant": asdict(v)}
    for mode in MODES:
        for cloud in CLOUDS:
            fuser = Fuser(_params(mode, cloud))
            errs = [
                float(np.nanmean(np.linalg.norm(fuser.step(frames).positions_m - truth, axis=1)))
                for truth, frames in seq
            ]
            row[f"{mode.value}/{cloud.value}"] = float(np.mean(errs))
    return row


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"variants": len(rows)}
    for mode in MODES:
        own = np.array([r[f"{mode.value}/own"] for r in rows])
        merged = np.array([r[f"{mode.value}/merged"] for r in rows])
        ratio, diff = own / merged, 100 * (own - merged)
        out[mode.value] = {
            "own_cm_median": 100 * float(np.median(own)),
            "own_cm_worst": 100 * float(own.max()),
            "merged_cm_median": 100 * float(np.median(merged)),
            "merged_cm_worst": 100 * float(merged.max()),
            "own_over_merged_median": float(np.median(ratio)),
            "own_over_merged_worst": float(ratio.max()),
            "own_minus_merged_cm_median": float(np.median(diff)),
            "own_minus_merged_cm_worst": float(diff.max()),
            "own_better_or_equal": int((own <= merged).sum()),
        }
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--variants", type=int, default=16)
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    variants = draw(args.variants, args.seconds, args.seed)
    context = multiprocessing.get_context("spawn")
    rows = []
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=context) as pool:
        for row in pool.map(run_variant, variants):
            v = row["variant"]
            cells = ", ".join(
                f"{m.value} own {100 * row[f'{m.value}/own']:.2f} / merged "
                f"{100 * row[f'{m.value}/merged']:.2f}"
                for m in MODES
            )
            print(
                f"v{v['index']:02d} {v['motion']:<13} {v['sensors']} sensors "
                f"r {v['radius_m']:.2f} m seed {v['seed']}: {cells} cm",
                flush=True,
            )
            rows.append(row)
    summary = summarise(rows)
    print(json.dumps(summary, indent=2))
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
