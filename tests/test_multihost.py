"""Several hosts for real (bench/multihost.py): two capture processes, each in its own network
namespace, and the fusion worker in a third, joined by tbf-shaped veth links (198.18.0.0/15),
every socket CURVE over tcp. Skipped where network namespaces cannot be made."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType

import pytest

# A live pipeline against the wall clock: not beside other tests (./dev test).
pytestmark = pytest.mark.realtime

BENCH = Path(__file__).resolve().parents[1] / "bench" / "multihost.py"


def _load_bench() -> ModuleType:
    sys.path.insert(0, str(BENCH.parent))  # its sibling pipeline_probe, as when run
    spec = importlib.util.spec_from_file_location("bench_multihost", BENCH)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


mh = _load_bench()


@pytest.fixture(scope="module", autouse=True)
def _namespaces_possible() -> None:
    problem = mh.netns_problem()
    if problem is not None:
        pytest.skip(f"cannot make network namespaces here: {problem}")


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def _root_interfaces() -> set[str]:
    return set(os.listdir("/sys/class/net"))


def test_two_capture_hosts_fuse_over_curve_tcp_across_namespaces(tmp_path: Path) -> None:
    interfaces_before = _root_interfaces()
    options = mh.RunOptions(
        hosts=2,
        seconds=2.0,
        warm_up_s=0.5,
        frames=mh.FrameContent.DEPTH,
        take_s=2.0,
        takes=tmp_path / "takes",
        startup_timeout_s=60.0,
    )
    (tmp_path / "rig").mkdir()
    result = mh.run_rig(options, tmp_path / "rig")
    summary = mh.summarize(result)
    assert "error" not in summary, result.logs

    # Skeletons arrived in the fusion namespace, fused from both capture namespaces' frames
    # (the probe's handshake waited for one holding both; CURVE clients get nothing from a
    # server that does not speak CURVE, and vice versa).
    assert summary["skeletons"] > 0
    for name in ("k0", "k1"):
        assert summary["loss"]["sensors"][name]["frames_fused"] > 0
    # Every byte the fusion worker received came over the two links; each carried frames.
    inbox_bytes = result.probe["status_after"]["inbox"]["bytes"]
    assert inbox_bytes > 0
    link_bytes = [summary["links"][n]["rx_bytes_total"] for n in ("k0", "k1")]
    assert all(b > 0 for b in link_bytes)
    assert sum(link_bytes) >= inbox_bytes
    assert all(summary["links"][n]["rx_bytes_per_s"] > 0 for n in ("k0", "k1"))
    config = (tmp_path / "rig" / "config.toml").read_text()
    assert "curve = true" in config
    assert "tcp://198.18.0.2:5560" in config

    # Nothing left: namespaces, links, processes.
    assert result.leftover_namespaces == []
    ours = f"{mh.PREFIX}{os.getpid()}-"
    assert not [n for n in mh.our_namespaces() if n.startswith(ours)]
    assert _root_interfaces() <= interfaces_before
    assert not [p for p in result.pids if _alive(p)]


def test_sigterm_mid_run_removes_the_namespaces_and_processes(tmp_path: Path) -> None:
    env = {**os.environ, "TMPDIR": str(tmp_path)}  # the rig's folder: findable in cmdlines
    bench = subprocess.Popen(
        [sys.executable, str(BENCH), "--hosts", "2", "--seconds", "60", "--frames", "skeleton",
         "--take-seconds", "1", "--takes", str(tmp_path / "takes")],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env=env,
    )  # fmt: skip
    tag = f"{mh.PREFIX}{bench.pid}-"
    try:
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline and bench.poll() is None:
            if any(n.startswith(tag) for n in mh.our_namespaces()) and _kinectd_under(tmp_path):
                break
            time.sleep(0.2)
        assert bench.poll() is None, bench.communicate()[0]
        assert any(n.startswith(tag) for n in mh.our_namespaces())
        bench.send_signal(signal.SIGTERM)
        output, _ = bench.communicate(timeout=60)
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.wait()
    assert bench.returncode != 0
    assert not [n for n in mh.our_namespaces() if n.startswith(tag)], output
    assert _kinectd_under(tmp_path) == [], output


def _kinectd_under(folder: Path) -> list[int]:
    """Live ``python -m kinectd ...`` processes whose command line names a path under
    ``folder``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except (FileNotFoundError, ProcessLookupError):
            continue
        named = any(str(folder) in a for a in argv)
        if named and "kinectd" in argv and _alive(int(entry.name)):
            pids.append(int(entry.name))
    return pids


def test_leftovers_of_a_dead_run_are_removed_and_a_live_runs_kept() -> None:
    dead = subprocess.Popen(["true"])
    dead.wait()
    live = subprocess.Popen(["sleep", "60"])
    dead_ns, live_ns = f"{mh.PREFIX}{dead.pid}-f", f"{mh.PREFIX}{live.pid}-f"
    try:
        for name in (dead_ns, live_ns):
            subprocess.run(["ip", "netns", "add", name], check=True, timeout=10)
        removed = mh.remove_leftovers()
        assert dead_ns in removed
        assert live_ns not in removed
        assert live_ns in mh.our_namespaces()
        assert dead_ns not in mh.our_namespaces()
    finally:
        live.kill()
        live.wait()
        for name in (dead_ns, live_ns):
            subprocess.run(["ip", "netns", "del", name], check=False, timeout=10)
    assert not {dead_ns, live_ns} & set(mh.our_namespaces())
