"""``kinectd keys``: secret keys are created 0600 (never readable by others, not even for a
moment), public keys 0644; the certificates load and are replaced atomically."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from kinectd.cli import main
from kinectd.transport import CurveKeys, generate_keys


@pytest.fixture
def permissive_umask() -> Iterator[None]:
    """umask 0: a file gets exactly the mode it is created with (0666 for plain open)."""
    old = os.umask(0)
    try:
        yield
    finally:
        os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_keys_writes_secret_keys_0600_and_public_keys_0644(
    tmp_path: Path, permissive_umask: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    # No chmod after the fact: a file created readable and tightened later would have been
    # world-readable in between.
    def refuse(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("a key file was chmod-ed after its creation")

    monkeypatch.setattr(os, "chmod", refuse)
    monkeypatch.setattr(os, "fchmod", refuse)
    folder = tmp_path / "keys"
    assert main(["keys", str(folder), "--client", "engine"]) == 0
    for name in ("server", "client", "engine"):
        assert _mode(folder / f"{name}.key_secret") == 0o600, name
        assert _mode(folder / f"{name}.key") == 0o644, name
    for name in ("client", "engine"):
        assert _mode(folder / "authorized" / f"{name}.key") == 0o644
    assert not list(folder.glob(".*.tmp"))  # no temporary file left behind
    keys = CurveKeys.from_files(
        folder / "server.key_secret", folder / "engine.key_secret", folder / "authorized"
    )
    assert keys.server_secret is not None
    assert len(keys.server_secret) == 40
    authorized_engine = (folder / "authorized" / "engine.key").read_text()
    assert f'public-key = "{keys.client_public.decode()}"' in authorized_engine
    assert b"secret-key" not in (folder / "engine.key").read_bytes()


def test_generating_again_replaces_the_key_and_keeps_the_modes(
    tmp_path: Path, permissive_umask: None
) -> None:
    _, secret = generate_keys(tmp_path, "server")
    first = secret.read_bytes()
    secret.chmod(0o644)  # as the old kinectd keys left it
    public, secret = generate_keys(tmp_path, "server")
    assert secret.read_bytes() != first
    assert _mode(secret) == 0o600
    assert _mode(public) == 0o644


def test_a_symlink_planted_at_the_temporary_name_is_not_followed(
    tmp_path: Path, permissive_umask: None
) -> None:
    target = tmp_path / "elsewhere"
    target.write_text("untouched")
    (tmp_path / f".server.key_secret.{os.getpid()}.tmp").symlink_to(target)
    with pytest.raises(FileExistsError):
        generate_keys(tmp_path, "server")
    assert target.read_text() == "untouched"
