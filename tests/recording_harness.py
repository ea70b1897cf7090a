"""Shared by the recording tests: bench/record_kill.py as a module, and a real small tmpfs."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

import pytest


def load_record_kill() -> ModuleType:
    """bench/record_kill.py: the kill -9 trial and the messages it publishes."""
    path = Path(__file__).resolve().parents[1] / "bench" / "record_kill.py"
    spec = importlib.util.spec_from_file_location("bench_record_kill", path)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@contextmanager
def mounted_tmpfs(mount: Path, size: str = "2m") -> Iterator[Path]:
    """A real tmpfs of ``size`` on the new folder ``mount`` (the test is skipped where
    mounting is not allowed), unmounted afterwards."""
    mount.mkdir()
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {result.stderr.strip()}")
    try:
        yield mount
    finally:
        # A failed test's traceback can still hold a file open there: then detach it lazily
        # (it goes once the file is closed) rather than leave the mount behind.
        if subprocess.run(["umount", str(mount)], check=False).returncode != 0:
            subprocess.run(["umount", "--lazy", str(mount)], check=True)
