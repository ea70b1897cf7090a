"""Run an iterator in a background thread, a bounded number of items ahead of its consumer.

Offline fusion reads a recording (decompression, CRC checks, decoding: C code that releases
the GIL) while the fusion works on the previous frame sets, so on a machine with two cores
the two overlap. The thread is owned by a context manager: leaving the ``with`` block (also
by an exception) stops it and joins it; an exception in the producer is re-raised in the
consumer.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Iterable, Iterator
from types import TracebackType
from typing import Generic, TypeVar

T = TypeVar("T")

_POLL_S = 0.1


class _End:
    """Marks the end of the stream (or carries the producer's exception)."""

    def __init__(self, error: BaseException | None = None) -> None:
        self.error = error


class Prefetch(Generic[T]):
    """``with Prefetch(items, ahead=8) as it: for x in it: ...``"""

    def __init__(self, items: Iterable[T], ahead: int = 8) -> None:
        if ahead < 1:
            raise ValueError(f"ahead: expected an integer >= 1, got {ahead!r}")
        self._items = items
        self._queue: queue.Queue[T | _End] = queue.Queue(maxsize=ahead)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._produce, name="kinectd-prefetch", daemon=True)

    def __enter__(self) -> Iterator[T]:
        self._thread.start()
        return self._consume()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        while self._thread.is_alive():
            with contextlib.suppress(queue.Empty):  # unblock a producer waiting on a full queue
                self._queue.get(timeout=_POLL_S)
        self._thread.join()

    def _put(self, item: T | _End) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def _produce(self) -> None:
        try:
            for item in self._items:
                if not self._put(item):
                    return
        except BaseException as exc:  # handed to the consumer, not swallowed
            self._put(_End(exc))
            return
        self._put(_End())

    def _consume(self) -> Iterator[T]:
        while True:
            item = self._queue.get()
            if isinstance(item, _End):
                if item.error is not None:
                    raise item.error
                return
            yield item
