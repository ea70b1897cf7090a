"""Value checks for parameter dataclasses: errors that name the field and what was expected.

Parameter dataclasses check themselves in ``__post_init__`` with these helpers, whether they
are built in code or loaded from ``config.toml``; the config loader prefixes the key path.
"""

from __future__ import annotations

import math

from kinectd.errors import KinectdError


class ParamError(KinectdError, ValueError):
    """A parameter has an impossible value.

    Attributes:
        key: the field's name, or a dotted path once the config loader has prefixed it.
        expected: what would have been accepted, in words.
        got: the offending value.
    """

    def __init__(self, key: str, expected: str, got: object) -> None:
        self.key = key
        self.expected = expected
        self.got = got
        super().__init__(f"{key}: expected {expected}, got {got!r}")

    def prefixed(self, prefix: str) -> ParamError:
        return ParamError(f"{prefix}.{self.key}" if prefix else self.key, self.expected, self.got)


def check_range(
    key: str,
    value: float,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """Raise ParamError unless ``value`` is finite and within the given bounds."""
    ok = isinstance(value, (int, float)) and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        parts = []
        if low is not None:
            parts.append(f"{'>' if low_open else '>='} {low:g}")
        if high is not None:
            parts.append(f"{'<' if high_open else '<='} {high:g}")
        raise ParamError(
            key, "a finite number" + (" " + " and ".join(parts) if parts else ""), value
        )
