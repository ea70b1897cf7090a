"""The ``kinectd`` command line. The only module that calls sys.exit or reads the environment."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from kinectd import __version__

if TYPE_CHECKING:
    from kinectd.config import Config

log = logging.getLogger("kinectd")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="kinectd",
        description="Fuse several Kinect sensors around a performer into one 360-degree skeleton.",
    )
    p.add_argument("--version", action="version", version=f"kinectd {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True)

    demo = sub.add_parser(
        "demo", help="simulated sensors -> fusion -> live consumer, on this machine"
    )
    demo.add_argument(
        "--config", type=Path, default=None, help="config.toml (default: built-in defaults)"
    )
    demo.add_argument("--seconds", type=float, default=8.0, help="length of the run (default 8)")
    demo.add_argument(
        "--motion", default="walk_circle", help="walk_circle | turn_in_place | punches"
    )
    demo.add_argument(
        "--mode", choices=["select", "blend"], default=None, help="override fusion.mode"
    )
    demo.add_argument("--seed", type=int, default=1, help="simulator seed")

    check = sub.add_parser("check-config", help="load and validate a config file")
    check.add_argument("path", type=Path, nargs="?", default=None)
    _add_offline(sub)
    _add_pipeline(sub)
    return p


def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config", type=Path, default=None, help="config.toml (default: built-in defaults)"
    )


def _add_pipeline(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    cap = sub.add_parser("capture", help="run one sensor's capture process (publishes frames)")
    cap.add_argument("--sensor", required=True, help="the sensor's name in the config")
    cap.add_argument(
        "--endpoint",
        default=None,
        help="ZeroMQ endpoint to bind (default: the sensor's endpoint in the config)",
    )
    cap.add_argument("--recording", type=Path, default=None, help="for the replay driver")
    cap.add_argument("--fast", action="store_true", help="replay/sim as fast as possible")
    cap.add_argument("--once", action="store_true", help="replay/sim without looping")
    cap.add_argument(
        "--fakenect",
        type=Path,
        default=None,
        metavar="DUMP",
        help="freenect sensors: play a fakenect dump (libfreenect's fakenect-record folder) "
        "through Debian's fakenect build of libfreenect instead of a device",
    )
    # Set by `kinectd run`: end this process when that one ends (no orphans).
    cap.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)
    _add_config(cap)

    run = sub.add_parser(
        "run", help="supervise one capture process per configured sensor (restarts crashes)"
    )
    run.add_argument("--recording", type=Path, default=None, help="for replay sensors")
    run.add_argument("--fast", action="store_true", help="replay/sim as fast as possible")
    run.add_argument("--once", action="store_true", help="replay/sim without looping")
    run.add_argument(
        "--fakenect",
        action="append",
        default=[],
        metavar="SENSOR=DUMP",
        help="play a fakenect dump on that freenect sensor (repeatable)",
    )
    _add_config(run)

    rec = sub.add_parser("record", help="record a running pipeline's messages to MCAP")
    rec.add_argument("--out", type=Path, required=True)
    rec.add_argument(
        "--endpoint",
        action="append",
        default=None,
        help="endpoint(s) to subscribe to (default: every configured sensor's capture endpoint)",
    )
    rec.add_argument("--seconds", type=float, default=None, help="stop after this long")
    _add_config(rec)

    sub.add_parser("devices", help="list the Kinect v1 devices on the USB bus")
    tilt = sub.add_parser("tilt", help="tilt a Kinect model 1414 (degrees, -31 to 31)")
    tilt.add_argument("degrees", type=float)
    tilt.add_argument("--index", type=int, default=0, help="which 1414 motor (default 0)")
    led = sub.add_parser("led", help="set a Kinect model 1414's LED")
    led.add_argument(
        "mode", choices=["off", "green", "red", "yellow", "blink_green", "blink_red_yellow"]
    )
    led.add_argument("--index", type=int, default=0, help="which 1414 motor (default 0)")

    info = sub.add_parser("info", help="channels, durations, rates and drops of a recording")
    info.add_argument("recording", type=Path)


def _add_offline(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sim = sub.add_parser("simulate", help="simulate a multi-Kinect session into a recording")
    sim.add_argument(
        "--motion", required=True, help="builtin:walk_circle|turn_in_place|punches or a .bvh file"
    )
    sim.add_argument("--out", type=Path, required=True, help="recording to write (.mcap)")
    sim.add_argument(
        "--sensors", type=int, default=None, help="N sensors on a ring (default: config)"
    )
    sim.add_argument(
        "--seconds", type=float, default=None, help="length (default: 8 s / whole BVH)"
    )
    sim.add_argument("--start", type=float, default=0.0, help="seconds into a BVH to start at")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sim.add_argument("--no-rgb", action="store_true", help="leave RGB out (no face detection)")
    _add_config(sim)

    fuse = sub.add_parser("fuse", help="fuse a recording offline with the live fusion code")
    fuse.add_argument("recording", type=Path)
    fuse.add_argument("--out", type=Path, required=True, help="fused recording to write (.mcap)")
    fuse.add_argument(
        "--mode", choices=["select", "blend"], default=None, help="override fusion.mode"
    )
    fuse.add_argument(
        "--no-baselines",
        action="store_true",
        help="only the configured mode (no baselines, no bounding-box metric)",
    )
    _add_config(fuse)

    ev = sub.add_parser("evaluate", help="metrics of a fused recording against ground truth")
    ev.add_argument("fused", type=Path)
    ev.add_argument("--json", type=Path, default=None, help="write the report as JSON")
    ev.add_argument("--plots", type=Path, default=None, help="write PNG plots into this folder")

    tune = sub.add_parser("tune", help="grid search of the fusion weights over recordings")
    tune.add_argument("recordings", type=Path, nargs="+")
    tune.add_argument("--step", type=float, default=0.1, help="weight grid step, 1/n (default 0.1)")
    tune.add_argument(
        "--max-angle",
        type=float,
        nargs="*",
        default=None,
        help="also search fusion.facing.max_angle_deg over these values",
    )
    tune.add_argument(
        "--temperature", type=float, nargs="*", default=None, help="blend temperatures to search"
    )
    tune.add_argument(
        "--inlier-radius", type=float, nargs="*", default=None, help="blend inlier radii (m)"
    )
    tune.add_argument(
        "--modes", nargs="*", choices=["select", "blend"], default=["select", "blend"]
    )
    tune.add_argument(
        "--references", nargs="*", choices=["unified", "sensor"], default=["unified", "sensor"]
    )
    tune.add_argument("--json", type=Path, default=None, help="write every grid point as JSON")
    tune.add_argument("--top", type=int, default=10, help="rows to print (default 10)")
    _add_config(tune)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    from kinectd.config import ConfigError

    try:
        return _COMMANDS[args.command](args)
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    except (OSError, ValueError) as exc:
        # Bad input files (BVH, recordings) raise ValueError subclasses naming file and problem.
        log.error("%s", exc)
        return 1
    except KeyboardInterrupt:
        return 130


def _check_config(path: Path | None) -> int:
    from kinectd.config import default_config_path, load_config

    target = path or default_config_path()
    if target is None:
        sys.stderr.write("no config file given and no default config.toml found\n")
        return 2
    cfg = load_config(target)
    sys.stdout.write(
        f"{target}: ok ({len(cfg.sensors)} sensors, fusion mode {cfg.fusion.mode.value})\n"
    )
    return 0


def _config(path: Path | None) -> Config:
    from kinectd.config import Config, load_config

    return load_config(path) if path is not None else Config()


def _simulate(args: argparse.Namespace) -> int:
    from kinectd.offline.simulate import SimulateRequest, run_simulate

    request = SimulateRequest(
        motion=args.motion,
        out=args.out,
        seconds=args.seconds,
        start_s=args.start,
        sensors=args.sensors,
        seed=args.seed,
        with_rgb=not args.no_rgb,
    )
    result = run_simulate(request, _config(args.config))
    sys.stdout.write(
        f"{args.out}: {result.captures} captures, {result.seconds:.2f} s simulated "
        f"in {result.wall_s:.1f} s\n"
    )
    return 0


def _fuse(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from kinectd.fusion.params import FusionMode
    from kinectd.offline.fuse import FuseRequest, run_fuse
    from kinectd.profile import load_actor_profile, resolve_profile_path
    from kinectd.vision.faces import HaarFaceDetector

    cfg = _config(args.config)
    params = cfg.fusion if args.mode is None else replace(cfg.fusion, mode=FusionMode(args.mode))
    profile_path = resolve_profile_path(params.bone_lengths.profile, args.config)
    request = FuseRequest(
        recording=args.recording,
        out=args.out,
        params=params,
        baselines=not args.no_baselines,
        actor_profile_m=load_actor_profile(profile_path) if profile_path else None,
    )
    result = run_fuse(request, HaarFaceDetector())
    sys.stdout.write(
        f"{args.out}: {result.frame_sets} frame sets from {result.frames_read} frames in "
        f"{result.wall_s:.1f} s ({result.sets_per_s:.0f} sets/s), "
        f"{result.bad_messages} bad messages dropped\n"
    )
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from kinectd.offline.evaluate import evaluate, format_table, write_json, write_plots

    report, aligned = evaluate(args.fused)
    if args.json is not None:
        write_json(report, args.json)
    if args.plots is not None:
        write_plots(aligned, args.plots)
    sys.stdout.write(format_table(report))
    return 0


def _tune(args: argparse.Namespace) -> int:
    from kinectd.fusion.params import FusionMode, TemporalReference
    from kinectd.offline.tune import format_results, grid, run_tune, write_results

    cfg = _config(args.config)
    points = grid(
        args.step,
        modes=tuple(FusionMode(m) for m in args.modes),
        references=tuple(TemporalReference(r) for r in args.references),
        max_angles_deg=tuple(args.max_angle) if args.max_angle else (None,),
        temperatures=tuple(args.temperature) if args.temperature else (None,),
        inlier_radii_m=tuple(args.inlier_radius) if args.inlier_radius else (None,),
    )
    results = run_tune(args.recordings, cfg.fusion, points)
    if args.json is not None:
        write_results(results, args.json)
    sys.stdout.write(format_results(results, args.top))
    return 0


def _demo(args: argparse.Namespace) -> int:
    from kinectd.demo import run_demo

    return run_demo(args.config, args.seconds, args.motion, args.mode, args.seed, sys.stdout)


def _stop_on_signals() -> threading.Event:
    """SIGTERM / SIGINT only set this flag; the service loops notice it within a timeout."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    return stop


def _run(args: argparse.Namespace) -> int:
    import os

    from kinectd.clock import SystemClock
    from kinectd.services.run import RunOptions, capture_children
    from kinectd.services.supervisor import Supervisor

    dumps: dict[str, Path] = {}
    for item in args.fakenect:
        sensor, sep, folder = item.partition("=")
        if not sep or not sensor or not folder:
            log.error("--fakenect %r: expected SENSOR=DUMP_FOLDER", item)
            return 2
        dumps[sensor] = Path(folder)
    options = RunOptions(args.config, args.recording, args.fast, args.once, dumps)
    children = capture_children(_config(args.config), options, os.getpid())
    stop = _stop_on_signals()
    Supervisor(children, SystemClock()).run(should_stop=stop.is_set)
    return 0


def _capture(args: argparse.Namespace) -> int:
    import os

    from kinectd.clock import SystemClock
    from kinectd.config import SensorDriver, capture_endpoint
    from kinectd.drivers.base import DriverError
    from kinectd.services.capture import CaptureParams, CaptureService
    from kinectd.services.drivers import driver_factory, frame_geometry
    from kinectd.systemd import Notifier, watchdog_interval_s
    from kinectd.transport import Transport

    if args.parent_pid is not None:
        from kinectd.services.supervisor import die_with_parent

        die_with_parent(args.parent_pid)
    cfg = _config(args.config)
    names = [s.name for s in cfg.sensors]
    if args.sensor not in names:
        log.error("sensor %r: not in the config (its sensors: %s)", args.sensor, ", ".join(names))
        return 2
    index = names.index(args.sensor)
    sensor = cfg.sensors[index]
    endpoint = args.endpoint or capture_endpoint(cfg.sensors, index)
    stop = _stop_on_signals()
    if args.fakenect is not None:
        if not args.fakenect.is_dir():
            log.error("--fakenect %s: not a folder (expected a fakenect dump)", args.fakenect)
            return 2
        # fakenect reads its dump folder from the environment at the first process_events.
        os.environ["FAKENECT_PATH"] = str(args.fakenect)
    try:
        open_driver = driver_factory(
            cfg.sensors,
            index,
            recording=args.recording,
            fast=args.fast,
            loop=not args.once,
            fakenect=args.fakenect is not None,
        )
    except DriverError as exc:
        log.error("%s", exc)
        return 2
    transport = Transport()
    try:
        publisher = transport.publisher(endpoint)
        log.info("%s: publishing frame.%s on %s", sensor.driver.value, sensor.name, endpoint)
        params = CaptureParams(
            watchdog_interval_s=watchdog_interval_s(os.environ.get("WATCHDOG_USEC")),
            driver_name=sensor.driver.value,
            registration_name=sensor.registration.value,
            serial=sensor.serial,
        )
        notifier = Notifier(os.environ.get("NOTIFY_SOCKET"))
        calibration, registration = frame_geometry(sensor)
        service = CaptureService(
            sensor.name,
            calibration,
            open_driver,
            publisher,
            SystemClock(),
            params,
            notifier,
            registration,
        )
        service.run(should_stop=stop.is_set)
        notifier.notify(stopping=1)
        notifier.close()
    finally:
        transport.close()
    if sensor.driver is SensorDriver.OPENNI2:
        # OpenNI2 2.2 segfaults in its own exit-time teardown (kinectd.drivers.openni2).
        logging.shutdown()
        sys.stdout.flush()
        os._exit(0)
    return 0


def _record(args: argparse.Namespace) -> int:
    import time

    from kinectd.clock import SystemClock
    from kinectd.config import capture_endpoint
    from kinectd.recording.mcap_file import RecordingWriter
    from kinectd.services.record import Recorder
    from kinectd.transport import Transport

    cfg = _config(args.config)
    endpoints = args.endpoint or [capture_endpoint(cfg.sensors, i) for i in range(len(cfg.sensors))]
    stop = _stop_on_signals()
    deadline = None if args.seconds is None else time.monotonic() + args.seconds
    transport = Transport()
    try:
        subscriber = transport.subscriber(endpoints)
        with RecordingWriter(
            args.out, metadata={"generator": f"kinectd {__version__} record"}
        ) as w:
            recorder = Recorder(subscriber, w, SystemClock())
            recorder.run(
                lambda: stop.is_set() or (deadline is not None and time.monotonic() > deadline)
            )
    finally:
        transport.close()
    sys.stdout.write(
        f"{args.out}: {recorder.stats.messages} messages, {recorder.stats.dropped} dropped\n"
    )
    return 0


def _devices(args: argparse.Namespace) -> int:
    from kinectd.drivers.usb import format_devices, list_kinects

    devices = list_kinects()
    sys.stdout.write(format_devices(devices))
    return 0 if devices else 1


def _motor(args: argparse.Namespace) -> int:
    from kinectd.drivers.usb import Led, Motor, UsbKinectError

    try:
        motor = Motor.open(index=args.index)
        if args.command == "tilt":
            sent = motor.set_tilt_deg(args.degrees)
            sys.stdout.write(f"tilt set to {sent:.1f} deg\n")
        else:
            motor.set_led(Led[args.mode.upper()])
    except UsbKinectError as exc:
        log.error("%s", exc)
        return 1
    return 0


def _info(args: argparse.Namespace) -> int:
    from kinectd.offline.info import format_info, recording_info

    sys.stdout.write(format_info(recording_info(args.recording)))
    return 0


_COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "demo": _demo,
    "check-config": lambda args: _check_config(args.path),
    "simulate": _simulate,
    "fuse": _fuse,
    "evaluate": _evaluate,
    "tune": _tune,
    "info": _info,
    "devices": _devices,
    "capture": _capture,
    "run": _run,
    "record": _record,
    "tilt": _motor,
    "led": _motor,
}


if __name__ == "__main__":
    sys.exit(main())
