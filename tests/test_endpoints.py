"""Endpoint clashes: the pure overlap rules, and the config (every command that loads it)
rejecting two bound sockets on one port or path with both keys named."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import pytest

from kinectd.cli import main
from kinectd.config import Config, ConfigError, ServiceConfig, load_config
from kinectd.endpoints import (
    EndpointError,
    bind_address,
    clash,
    reachable_from_other_hosts,
)


@pytest.mark.parametrize(
    ("a", "b", "clashes"),
    [
        ("tcp://*:5551", "tcp://*:5551", True),
        ("tcp://*:5551", "tcp://127.0.0.1:5551", True),  # the wildcard covers loopback
        ("tcp://0.0.0.0:5551", "tcp://10.0.0.2:5551", True),
        ("tcp://[::]:5551", "tcp://127.0.0.1:5551", True),
        ("tcp://localhost:5551", "tcp://127.0.0.1:5551", True),
        ("tcp://eth0:5551", "tcp://*:5551", True),
        ("tcp://127.0.0.1:5551", "tcp://10.0.0.2:5551", False),  # distinct addresses
        ("tcp://127.0.0.1:5551", "tcp://127.0.0.1:5552", False),
        ("tcp://*:*", "tcp://*:*", False),  # ephemeral ports never clash
        ("tcp://127.0.0.1:0", "tcp://127.0.0.1:0", False),
        ("ipc:///run/kinectd/k0", "ipc:///run/kinectd//k0", True),
        ("ipc:///run/kinectd/k0", "ipc:///run/kinectd/./k0", True),
        ("ipc:///run/kinectd/k0", "ipc:///run/kinectd/k1", False),
        ("ipc://@kinectd-k0", "ipc://@kinectd-k0", True),
        ("inproc://a", "inproc://a", True),
        ("ipc:///tmp/5551", "tcp://*:5551", False),
    ],
)
def test_bind_overlap_rules(a: str, b: str, clashes: bool) -> None:
    assert clash(bind_address(a), bind_address(b)) is clashes
    assert clash(bind_address(b), bind_address(a)) is clashes


@pytest.mark.parametrize("bad", ["tcp://127.0.0.1", "tcp://:5551", "tcp://h:99999", "udp://h:1"])
def test_unparseable_endpoints_are_named(bad: str) -> None:
    with pytest.raises(EndpointError, match=r"expected|port|unknown transport"):
        bind_address(bad)


@pytest.mark.parametrize(
    ("endpoint", "exposed"),
    [
        ("tcp://127.0.0.1:5560", False),
        ("tcp://127.0.0.7:5560", False),
        ("tcp://[::1]:5560", False),
        ("tcp://localhost:5560", False),
        ("tcp://*:5560", True),
        ("tcp://0.0.0.0:5560", True),
        ("tcp://10.0.0.2:5560", True),
        ("tcp://eth0:5560", True),
        ("ipc:///run/kinectd/k0", False),
        ("inproc://k0", False),
    ],
)
def test_which_endpoints_other_hosts_can_reach(endpoint: str, exposed: bool) -> None:
    assert reachable_from_other_hosts(endpoint) is exposed


def _sensor(name: str, endpoint: str, x: float) -> str:
    line = f'endpoint = "{endpoint}"\n' if endpoint else ""
    return (
        f'[[sensors]]\nname = "{name}"\ndriver = "sim"\n{line}'
        f"position_m = [{x}, 1.0, 2.5]\ntarget_m = [0.0, 0.9, 0.0]\n"
    )


def _config(tmp_path: Path, *sensors: tuple[str, str], service: str = "") -> Path:
    path = tmp_path / "config.toml"
    body = "".join(_sensor(n, e, float(i)) for i, (n, e) in enumerate(sensors))
    path.write_text(body + (f"[service]\n{service}" if service else ""))
    return path


@pytest.mark.parametrize(
    ("sensors", "service", "words"),
    [
        (
            [("k0", "tcp://*:5551"), ("k1", "tcp://*:5551")],
            "",
            "sensors[1].endpoint (k1) and sensors[0].endpoint (k0) both bind tcp://*:5551",
        ),
        (
            [("k0", "tcp://*:5551"), ("k1", "tcp://127.0.0.1:5551")],
            "",
            "sensors[1].endpoint (k1) and sensors[0].endpoint (k0) both bind "
            "tcp://127.0.0.1:5551 and tcp://*:5551: the same port on overlapping interfaces",
        ),
        (
            # k0 takes k1's default port
            [("k0", "tcp://127.0.0.1:5561"), ("k1", "")],
            "",
            "sensors[1].endpoint (k1, default tcp://127.0.0.1:5561) and sensors[0].endpoint "
            "(k0) both bind tcp://127.0.0.1:5561",
        ),
        (
            [("k0", "tcp://0.0.0.0:5570")],
            "",
            "service.skeleton_endpoint and sensors[0].endpoint (k0) both bind "
            "tcp://127.0.0.1:5570 and tcp://0.0.0.0:5570",
        ),
        (
            [("k0", "")],
            'skeleton_endpoint = "ipc:///tmp/kd/s"\ncontrol_endpoint = "ipc:///tmp//kd/s"\n',
            "service.control_endpoint and service.skeleton_endpoint both bind "
            "ipc:///tmp//kd/s and ipc:///tmp/kd/s",
        ),
    ],
    ids=["same", "wildcard-and-loopback", "default-port", "sensor-and-fusion", "ipc-path"],
)
def test_check_config_rejects_a_clash_naming_both_keys(
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    sensors: list[tuple[str, str]],
    service: str,
    words: str,
) -> None:
    path = _config(tmp_path, *sensors, service=service)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert words in str(info.value)
    assert str(info.value).startswith(f"{path}: ")
    caplog.set_level(logging.ERROR)
    assert main(["check-config", str(path)]) == 2
    assert words in caplog.text
    # ... and so does every other command that loads the config, before starting anything.
    caplog.clear()
    assert main(["run", "--config", str(path)]) == 2
    assert words in caplog.text


def test_distinct_ports_and_hosts_pass(tmp_path: Path) -> None:
    path = _config(
        tmp_path,
        ("k0", "tcp://10.0.0.2:5560"),  # one port on two capture hosts: no clash
        ("k1", "tcp://10.0.0.3:5560"),
        ("k2", "tcp://127.0.0.1:*"),
        ("k3", "tcp://127.0.0.1:*"),
        ("k4", ""),  # 5564
    )
    cfg = load_config(path)
    assert len(cfg.sensors) == 5
    assert main(["check-config", str(path)]) == 0


def test_a_config_built_in_code_is_checked_too() -> None:
    cfg = Config()
    with pytest.raises(ValueError, match=r"service\.control_endpoint and service\.skeleton"):
        dataclasses.replace(
            cfg, service=dataclasses.replace(ServiceConfig(), control_endpoint="tcp://*:5570")
        )
    with pytest.raises(ValueError, match=r"a ZeroMQ endpoint to bind .*port"):
        dataclasses.replace(
            cfg, service=dataclasses.replace(ServiceConfig(), control_endpoint="tcp://x:70000")
        )
