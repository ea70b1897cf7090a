"""Running the kinectd CLI as if the tracker extra (mediapipe) were not installed."""

from __future__ import annotations

import subprocess
import sys

# mediapipe made unimportable before kinectd runs, exactly as `python -m kinectd` would see
# a machine without it.
_WITHOUT_MEDIAPIPE = (
    "import sys; sys.modules['mediapipe'] = None\n"
    "from kinectd.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)


def kinectd_without_mediapipe(
    args: list[str], timeout_s: float = 60.0
) -> subprocess.CompletedProcess[str]:
    """``kinectd ARGS`` in a child process in which ``import mediapipe`` fails."""
    return subprocess.run(
        [sys.executable, "-c", _WITHOUT_MEDIAPIPE, *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )
