"""The real pipeline as a studio runs it: ``kinectd run`` (supervisor) -> capture processes
replaying a simulated take -> ``kinectd fusion`` -> subscribers (the Python client, the CLI
and the Node.js example), over ipc sockets. A capture process is killed with SIGKILL
mid-run: the supervisor restarts it and the fusion worker takes its frames again."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from kinectd.client import Subscriber
from kinectd.config import Config, ring_sensors
from kinectd.config_dump import dump_config
from kinectd.offline.simulate import SimulateRequest, run_simulate, split_paths
from kinectd.recording.mcap_file import Compression
from kinectd.services.run import replaying
from kinectd.transport import Transport

# A live pipeline against the wall clock: not beside other tests (./dev test).
pytestmark = pytest.mark.realtime


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path, str]]:
    """A running ``kinectd run`` of two looping replay sensors; (config, log, skeletons)."""
    folder = tmp_path_factory.mktemp("live")
    take = folder / "take.mcap"
    run_simulate(
        SimulateRequest(
            "builtin:walk_circle",
            take,
            seconds=3.0,
            sensors=2,
            seed=4,
            compression=Compression.LZ4,
            split_sensors=True,
        ),
        Config(),
    )
    cfg = replaying(
        replace(Config(), sensors=ring_sensors(2)), folder, split_paths(take, ["k0", "k1"])
    )
    config_path = folder / "pipeline.toml"
    config_path.write_text(dump_config(cfg))
    log_path = folder / "run.log"
    with log_path.open("wb") as log_file:
        run = subprocess.Popen(
            [sys.executable, "-m", "kinectd", "run", "--config", str(config_path)],
            stderr=log_file,
        )
    try:
        yield config_path, log_path, cfg.service.skeleton_endpoint
    finally:
        run.send_signal(signal.SIGTERM)
        try:
            code = run.wait(timeout=30)
        except subprocess.TimeoutExpired:
            run.kill()
            raise
        assert code == 0, log_path.read_text()
        pids = {int(p) for p in re.findall(r"started \(pid (\d+)", log_path.read_text())}
        assert all(not Path(f"/proc/{p}").exists() or _zombie(p) for p in pids)


def _zombie(pid: int) -> bool:
    return "\nState:\tZ" in Path(f"/proc/{pid}/status").read_text()


def _skeletons(endpoint: str, count: int, timeout_s: float = 60.0) -> list[tuple[int, int]]:
    """(seq, number of sensors fused) of the next ``count`` skeletons."""
    transport = Transport()
    try:
        sub = Subscriber(endpoint, transport=transport)
        out: list[tuple[int, int]] = []
        end = time.monotonic() + timeout_s
        while len(out) < count and time.monotonic() < end:
            m = sub.receive(timeout_s=0.5)
            if m is not None:
                out.append((m.seq, len(m.fused)))
        return out
    finally:
        transport.close()


def test_live_pipeline_fuses_both_sensors(pipeline: tuple[Path, Path, str]) -> None:
    _, log_path, endpoint = pipeline
    got = _skeletons(endpoint, 60)
    assert len(got) == 60, log_path.read_text()
    seqs = [s for s, _ in got]
    assert seqs == sorted(seqs)
    assert sum(1 for _, n in got if n == 2) > 40  # most sets hold both sensors


def test_a_killed_capture_process_is_restarted_and_rejoins(
    pipeline: tuple[Path, Path, str],
) -> None:
    _, log_path, endpoint = pipeline
    _skeletons(endpoint, 10)  # running
    text = log_path.read_text()
    pid = int(re.findall(r"capture\.k1: started \(pid (\d+)", text)[-1])
    subprocess.run(["kill", "-9", str(pid)], check=True)
    # Sets go on with k0 alone, then k1 is back (restarted after 0.5 s and its start-up).
    got = _skeletons(endpoint, 300, timeout_s=60.0)
    counts = [n for _, n in got]
    assert 1 in counts, "no set without k1 while it was down"
    first_alone = counts.index(1)
    assert 2 in counts[first_alone:], "k1 never came back"
    assert "capture.k1: killed by SIGKILL" in log_path.read_text()
    restarted = re.findall(r"capture\.k1: started \(pid (\d+), start (\d+)", log_path.read_text())
    assert restarted[-1][1] == "2"


def test_listen_and_ctl_speak_to_the_live_pipeline(pipeline: tuple[Path, Path, str]) -> None:
    config_path, _, _ = pipeline
    listen = subprocess.run(
        [
            sys.executable,
            "-m",
            "kinectd",
            "listen",
            "--config",
            str(config_path),
            "--count",
            "3",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert listen.returncode == 0, listen.stderr
    lines = [json.loads(line) for line in listen.stdout.splitlines()]
    assert len(lines) == 3
    assert len(lines[0]["positions_m"]) == 20
    assert lines[0]["joints"][0] == "HipCenter"
    ctl = subprocess.run(
        [sys.executable, "-m", "kinectd", "ctl", "--config", str(config_path), "status", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert ctl.returncode == 0, ctl.stderr
    status = json.loads(ctl.stdout)["status"]
    assert status["sets_fused"] > 0
    assert set(status["sensors"]) == {"k0", "k1"}
    assert status["subscriptions"] >= 0
    summary = subprocess.run(
        [sys.executable, "-m", "kinectd", "ctl", "--config", str(config_path), "status"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert summary.returncode == 0, summary.stderr
    lines = summary.stdout.splitlines()
    # Healthy or not depends on the machine's load; the verdict comes first either way.
    assert lines[0] in ("fusion: healthy", "fusion: UNHEALTHY"), summary.stdout
    assert [line.split()[0] for line in lines if line.startswith("  k")] == ["k0", "k1"]


def test_the_node_subscriber_decodes_the_live_pipeline(
    pipeline: tuple[Path, Path, str], node_example: Path
) -> None:
    _, _, endpoint = pipeline
    script = str(node_example / "subscriber.mjs")
    proc = subprocess.run(
        ["node", script, "--endpoint", endpoint, "--count", "5", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(lines) == 5
    assert [line["topic"] for line in lines] == ["skeleton.unified"] * 5
    assert lines[0]["joint_names"][0] == "HipCenter"
    assert len(lines[0]["positions_m"]) == 20
    assert set(lines[0]["sensors"]) <= {"k0", "k1"}
    seqs = [line["seq"] for line in lines]
    assert seqs == sorted(seqs)


def test_record_start_and_stop_through_the_control_socket(
    pipeline: tuple[Path, Path, str], tmp_path: Path
) -> None:
    from kinectd.client import Controller
    from kinectd.config import load_config
    from kinectd.recording.mcap_file import summarize

    config_path, _, _ = pipeline
    cfg = load_config(config_path)
    out = tmp_path / "session.mcap"
    transport = Transport()
    try:
        ctl = Controller(cfg.service.control_endpoint, transport=transport)
        assert ctl.command(f"record start {out}")["recording"] == str(out)
        assert ctl.command("status")["status"]["recording"] == str(out)
        # Record while the pipeline delivers 90 skeletons (3 s at 30/s, longer when loaded).
        assert len(_skeletons(cfg.service.skeleton_endpoint, 90)) == 90
        assert ctl.command("record stop")["recorded"] == str(out)
    finally:
        transport.close()
    topics = {t.topic: t.messages for t in summarize(out).topics}
    assert topics.get("skeleton.unified", 0) > 20, topics  # the bus, written down
    assert topics.get("frame.k0", 0) > 20


def _child_pid(log_path: Path, name: str) -> int:
    return int(re.findall(rf"{re.escape(name)}: started \(pid (\d+)", log_path.read_text())[-1])


def test_a_stopped_capture_process_is_not_waited_for_and_rejoins_after_sigcont(
    pipeline: tuple[Path, Path, str],
) -> None:
    """SIGSTOP (a hung process, a debugger): the others' sets go on without it; SIGCONT
    brings it back into the sets."""
    _, log_path, endpoint = pipeline
    _skeletons(endpoint, 10)
    pid = _child_pid(log_path, "capture.k1")
    os.kill(pid, signal.SIGSTOP)
    try:
        stopped = _skeletons(endpoint, 60)
    finally:
        os.kill(pid, signal.SIGCONT)
    assert len(stopped) == 60, "the sets stopped with one capture process"
    assert [n for _, n in stopped[-30:]] == [1] * 30  # k0 alone, not waiting for k1
    resumed = _skeletons(endpoint, 300)
    assert 2 in [n for _, n in resumed], "k1 never came back after SIGCONT"
    assert _child_pid(log_path, "capture.k1") == pid  # the same process: not restarted


def test_a_killed_fusion_worker_is_restarted_and_skeletons_resume(
    pipeline: tuple[Path, Path, str],
) -> None:
    _, log_path, endpoint = pipeline
    _skeletons(endpoint, 10)
    pid = _child_pid(log_path, "fusion")
    os.kill(pid, signal.SIGKILL)
    got = _skeletons(endpoint, 30, timeout_s=60.0)
    assert len(got) == 30, log_path.read_text()
    assert _child_pid(log_path, "fusion") != pid
    assert "fusion: killed by SIGKILL" in log_path.read_text()
