"""Progress of long offline work (simulate, fuse, import, export).

The offline functions take an optional :class:`Progress` and report through a
:class:`Ticker`; they never know whether anybody is watching. The command line hands them
:func:`terminal_progress`'s bar, which exists only when stderr is a terminal: in CI, under
systemd or piped into a file, nothing is drawn. This is the only module importing tqdm.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from typing import Any, Protocol, TextIO

from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm


class Progress(Protocol):
    """Where work reports how far it got: ``start`` once (the total units, None when not
    known up front, and their name), then ``advance`` by the units done since."""

    def start(self, total: int | None, unit: str) -> None: ...

    def advance(self, units: int) -> None: ...


class Ticker:
    """The worker's side of a Progress: a no-op without one; positions become advances.

    ``at(done)`` reports the work done so far (clipped to the total, never backwards);
    ``add(units)`` counts units as they finish; ``finish()`` reports the rest of the total,
    so the advances always add up to it.
    """

    def __init__(self, progress: Progress | None, total: int | None, unit: str) -> None:
        self._progress = progress
        self._total = total
        self._done = 0
        if progress is not None:
            progress.start(total, unit)

    @property
    def done(self) -> int:
        return self._done

    def at(self, done: int) -> None:
        if self._total is not None:
            done = min(done, self._total)
        if done > self._done:
            self.add(done - self._done)

    def add(self, units: int = 1) -> None:
        self._done += units
        if self._progress is not None:
            self._progress.advance(units)

    def finish(self) -> None:
        if self._total is not None:
            self.at(self._total)


class _Bar:
    """A tqdm bar drawn once the work says its total and unit."""

    def __init__(self, description: str, stream: TextIO) -> None:
        self._description = description
        self._stream = stream
        self._bar: Any = None

    def start(self, total: int | None, unit: str) -> None:
        self.close()
        self._bar = tqdm(
            total=total, desc=self._description, unit=f" {unit}", file=self._stream, leave=True
        )

    def advance(self, units: int) -> None:
        if self._bar is not None:
            self._bar.update(units)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


@contextlib.contextmanager
def terminal_progress(description: str, stream: TextIO | None = None) -> Iterator[Progress | None]:
    """A progress bar on ``stream`` (default: sys.stderr) if it is a terminal, else None.

    While the bar is up, log records to the console go through tqdm so they do not tear it.
    """
    out = stream if stream is not None else sys.stderr
    isatty = getattr(out, "isatty", None)
    if isatty is None or not isatty():
        yield None
        return
    bar = _Bar(description, out)
    try:
        with logging_redirect_tqdm():
            yield bar
    finally:
        bar.close()
