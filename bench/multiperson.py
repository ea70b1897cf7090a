"""Several performers, end to end: simulate -> fuse --persons many -> evaluate (issue 18).

Randomized takes (seeded), 4 sensors on a ring at a random angle, no RGB (geometric facing):

* ``apart``: two actors 1.5-3 m apart doing motions in place (punches, turn in place), so
  that they never overlap in a view for long. Each actor is also simulated **alone** at the
  same place with the same rig, seed and motion, and fused as one person: the ratio of its
  per-person MPJPE with the other actor present to its MPJPE alone is the issue's "within
  1.2 x the single-actor result". ID switches over the take are counted.
* ``around``: one actor walks the built-in circle (radius 0.8 m) around another doing
  punches near its centre, passing in front of them in every view: ID switches per minute.
* ``cross``: two actors walk circles whose paths cross (centres 1.0-1.4 m apart, the second
  turned by 180 deg): they pass each other 0.2-0.6 m apart twice a lap, the closest
  encounters kinectd sees: ID switches per minute.

* ``live`` (``--live``): three actors in place, 6 sensors replayed by ``kinectd run`` with
  ``[fusion] persons = "many"`` (capture processes, fusion worker, this subscriber): the
  skeletons per second of each person, against the issue's 29, and the pipeline's CPU.

Per take: MOTA, ID switches, each actor's MPJPE and coverage. Medians and worst cases over
the takes; the machine's core count. Usage:

    python bench/multiperson.py [--runs 6] [--seconds 6] [--only apart|around|cross]
    python bench/multiperson.py --live [--live-seconds 20]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from kinectd.client import Subscriber
from kinectd.config import Config, ring_sensors
from kinectd.config_dump import dump_config
from kinectd.fusion.params import FacingDetector, FusionParams, PersonsMode
from kinectd.offline.evaluate import evaluate
from kinectd.offline.fuse import FuseRequest, run_fuse
from kinectd.offline.simulate import SimulateRequest, run_simulate, split_paths
from kinectd.recording.mcap_file import Compression
from kinectd.services.run import replaying
from kinectd.sim.rig import sensor_names
from kinectd.transport import Transport

IN_PLACE = ("builtin:punches", "builtin:turn_in_place")


def _params(persons: PersonsMode) -> FusionParams:
    base = FusionParams()
    facing = dataclasses.replace(base.facing, detector=FacingDetector.GEOMETRIC)
    return dataclasses.replace(base, facing=facing, persons=persons)


def _simulate(
    out: Path,
    motions: list[str],
    offsets: list[tuple[float, float]],
    *,
    headings_deg: tuple[float, ...] = (),
    **rig: Any,
) -> Path:
    request = SimulateRequest(
        motions[0],
        out,
        motions=tuple(motions),
        actor_offsets_m=tuple(offsets),
        actor_headings_deg=headings_deg,
        with_rgb=False,
        **rig,
    )
    run_simulate(request, Config())
    return out


def _fuse_report(rec: Path, persons: PersonsMode) -> dict[str, Any]:
    out = rec.with_suffix(".fused.mcap")
    run_fuse(FuseRequest(rec, out, _params(persons), baselines=False), None)
    report, _ = evaluate(out)
    return report


def _unified_mpjpe(entry: dict[str, Any]) -> float:
    method = entry.get("methods", {}).get("unified", {})
    value = method.get("mpjpe_m")
    return float("nan") if value is None else float(value)


def apart(folder: Path, run: int, seconds: float, rng: np.random.Generator) -> dict[str, Any]:
    distance = float(rng.uniform(1.5, 3.0))
    angle = float(rng.uniform(0, 2 * np.pi))
    half = 0.5 * distance * np.array([np.cos(angle), np.sin(angle)])
    offsets = [(float(half[0]), float(half[1])), (float(-half[0]), float(-half[1]))]
    motions = [str(rng.choice(IN_PLACE)), str(rng.choice(IN_PLACE))]
    rig: dict[str, Any] = {
        "seconds": seconds,
        "sensors": 4,
        "seed": int(rng.integers(1 << 30)),
        "rig_rotation_deg": float(rng.uniform(0, 360)),
        "rig_radius_m": float(rng.uniform(3.0, 3.5)),
    }
    both = _fuse_report(
        _simulate(folder / f"apart{run}.mcap", motions, offsets, **rig), PersonsMode.MANY
    )
    ratios, alone_mm, with_mm = [], [], []
    for k, (motion, offset) in enumerate(zip(motions, offsets, strict=True)):
        single = _simulate(folder / f"apart{run}_alone{k}.mcap", [motion], [offset], **rig)
        alone = _unified_mpjpe(_fuse_report(single, PersonsMode.ONE))
        together = _unified_mpjpe(both["persons"][k]) if k < len(both["persons"]) else float("nan")
        ratios.append(together / alone)
        alone_mm.append(alone * 1000)
        with_mm.append(together * 1000)
    return {
        "distance_m": distance,
        "motions": motions,
        "id_switches": both["id_switches"],
        "mota": both["mota"],
        "ratios": ratios,
        "alone_mm": alone_mm,
        "with_mm": with_mm,
        "covered": [p["covered_fraction"] for p in both["persons"]],
    }


def _switch_rig(rng: np.random.Generator, seconds: float) -> dict[str, Any]:
    return {
        "seconds": seconds,
        "sensors": 4,
        "seed": int(rng.integers(1 << 30)),
        "rig_rotation_deg": float(rng.uniform(0, 360)),
        "rig_radius_m": 3.5,
    }


def around(folder: Path, run: int, seconds: float, rng: np.random.Generator) -> dict[str, Any]:
    centre = (float(rng.uniform(-0.3, 0.3)), float(rng.uniform(-0.3, 0.3)))
    motions = ["builtin:walk_circle", "builtin:punches"]
    rig = _switch_rig(rng, seconds)
    return _switches(
        _simulate(folder / f"around{run}.mcap", motions, [(0.0, 0.0), centre], **rig), seconds
    )


def cross(folder: Path, run: int, seconds: float, rng: np.random.Generator) -> dict[str, Any]:
    gap = float(rng.uniform(1.0, 1.4))
    rec = _simulate(
        folder / f"cross{run}.mcap",
        ["builtin:walk_circle", "builtin:walk_circle"],
        [(-gap / 2, 0.0), (gap / 2, 0.0)],
        headings_deg=(0.0, 180.0),
        **_switch_rig(rng, seconds),
    )
    return _switches(rec, seconds)


def _switches(rec: Path, seconds: float) -> dict[str, Any]:
    report = _fuse_report(rec, PersonsMode.MANY)
    return {
        "id_switches": report["id_switches"],
        "per_min": report["id_switches"] / (seconds / 60.0),
        "mota": report["mota"],
        "with_mm": [_unified_mpjpe(p) * 1000 for p in report["persons"]],
        "covered": [p["covered_fraction"] for p in report["persons"]],
    }


def _stats(values: list[float]) -> str:
    v = np.asarray([x for x in values if np.isfinite(x)])
    if not len(v):
        return "-"
    return f"{np.median(v):.2f} / {v.max():.2f}"


def live(folder: Path, take_s: float, window_s: float) -> dict[str, Any]:
    """Three actors, 6 replayed sensors, the live pipeline: skeletons/s per person, CPU."""
    from pipeline import WARM_UP_S, _cpu_s, _tree  # noqa: PLC0415 (bench/pipeline.py)

    names = sensor_names(6)
    take = folder / "live.mcap"
    request = SimulateRequest(
        "builtin:punches",
        take,
        motions=("builtin:punches", "builtin:turn_in_place", "builtin:punches"),
        actor_offsets_m=((-1.0, 0.0), (1.0, 0.0), (0.0, 1.0)),
        seconds=take_s,
        sensors=6,
        seed=3,
        compression=Compression.NONE,
        split_sensors=True,
    )
    run_simulate(request, Config())
    base = dataclasses.replace(Config(), sensors=ring_sensors(6))
    base = dataclasses.replace(base, fusion=_params(PersonsMode.MANY))
    cfg = replaying(base, folder, split_paths(take, names))
    config_path = folder / "live.toml"
    config_path.write_text(dump_config(cfg))
    run = subprocess.Popen(
        [sys.executable, "-m", "kinectd", "run", "--config", str(config_path)],
        stderr=(folder / "live.log").open("wb"),
    )
    transport = Transport()
    counts: Counter[int | None] = Counter()
    try:
        sub = Subscriber(cfg.service.skeleton_endpoint, transport=transport)
        deadline = time.monotonic() + 120.0
        while sub.receive(timeout_s=0.1) is None:
            if time.monotonic() > deadline or run.poll() is not None:
                raise RuntimeError("no skeleton within 120 s (see live.log)")
        warm = time.monotonic() + WARM_UP_S
        while time.monotonic() < warm:
            sub.receive(timeout_s=0.1)
        pids = _tree(run.pid)
        cpu0, t0 = _cpu_s(pids), time.monotonic()
        while time.monotonic() < t0 + window_s:
            message = sub.receive(timeout_s=0.1)
            if message is not None:
                counts[message.person_id] += 1
        elapsed = time.monotonic() - t0
        cores = (_cpu_s(pids) - cpu0) / elapsed
    finally:
        transport.close()
        run.send_signal(signal.SIGTERM)
        run.wait(timeout=30)
    return {"per_person_per_s": {k: v / elapsed for k, v in sorted(counts.items())}, "cores": cores}


def _join(values: list[float], fmt: str) -> str:
    return ", ".join(format(x, fmt) for x in values)


def print_apart(rows: list[dict[str, Any]]) -> None:
    print("\napart: | take | distance | motions | ID switches | MOTA | MPJPE alone / with, mm ")
    print("| ratio | covered |")
    for r, row in enumerate(rows):
        pair = ", ".join(
            f"{a:.0f} / {w:.0f}" for a, w in zip(row["alone_mm"], row["with_mm"], strict=True)
        )
        motions = " + ".join(m.split(":")[1] for m in row["motions"])
        print(
            f"| {r} | {row['distance_m']:.1f} m | {motions} | {row['id_switches']} "
            f"| {row['mota']:.3f} | {pair} | {_join(row['ratios'], '.2f')} "
            f"| {_join(row['covered'], '.2f')} |"
        )
    ratios = [x for row in rows for x in row["ratios"]]
    switches = [row["id_switches"] for row in rows]
    print(f"ratio median / worst: {_stats(ratios)}; ID switches: {_stats(switches)}")


def print_switches(name: str, rows: list[dict[str, Any]]) -> None:
    print(f"\n{name}: | take | ID switches | per minute | MOTA | MPJPE per actor, mm | covered |")
    for r, row in enumerate(rows):
        print(
            f"| {r} | {row['id_switches']} | {row['per_min']:.1f} | {row['mota']:.3f} "
            f"| {_join(row['with_mm'], '.0f')} | {_join(row['covered'], '.2f')} |"
        )
    print(f"switches per minute median / worst: {_stats([row['per_min'] for row in rows])}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=6)
    p.add_argument("--seconds", type=float, default=6.0)
    p.add_argument("--only", choices=["apart", "around", "cross"], default=None)
    p.add_argument("--live", action="store_true", help="only the live-pipeline scenario")
    p.add_argument("--live-seconds", type=float, default=20.0, help="the live window")
    args = p.parse_args()
    if args.live:
        with tempfile.TemporaryDirectory() as tmp:
            result = live(Path(tmp), args.seconds, args.live_seconds)
        rates = ", ".join(f"person {k}: {v:.1f}/s" for k, v in result["per_person_per_s"].items())
        print(
            f"{os.cpu_count()} cores; live, 3 actors, 6 sensors: {rates}; "
            f"{result['cores']:.2f} cores"
        )
        return 0
    print(f"machine: {os.cpu_count()} cores; {args.runs} takes per scenario of {args.seconds:g} s")
    rng = np.random.default_rng(18)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if args.only in (None, "apart"):
            print_apart([apart(folder, r, args.seconds, rng) for r in range(args.runs)])
        for name, scenario in (("around", around), ("cross", cross)):
            if args.only in (None, name):
                rows = [scenario(folder, r, args.seconds, rng) for r in range(args.runs)]
                print_switches(name, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
