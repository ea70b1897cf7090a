"""Waits for observable conditions, with a bounded deadline, instead of fixed sleeps.

A ZeroMQ subscription reaches its publisher some time after ``connect`` (the slow joiner):
an :class:`~kinectd.transport.XPublisher` reports it, so a test publishes once it has
arrived. Draining a subscriber "until it is quiet for a while" guesses how long the last
message takes; a marker sent after the last message ends the drain exactly, since ZeroMQ keeps
one publisher's order. A deadline fails the test only when the condition never comes, so it
is generous: a loaded machine makes things slow, not wrong.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import pytest

from kinectd.protocol.codec import encode
from kinectd.transport import Publisher, Subscriber, XPublisher

DEADLINE_S = 30.0
END_MARKER = "status.test-end"  # a topic the subscribers of these tests take in


def wait_until(
    condition: Callable[[], bool], what: str, timeout_s: float = DEADLINE_S, poll_s: float = 0.01
) -> None:
    """Return once ``condition()`` holds; fail the test if it does not within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout_s:g} s")
        time.sleep(poll_s)


def wait_subscribed(
    publisher: XPublisher, topics: Sequence[str], timeout_s: float = DEADLINE_S
) -> None:
    """Return once ``publisher`` has a subscription to each topic prefix in ``topics``."""
    pending = {t.encode("ascii") for t in topics}

    def arrived() -> bool:
        for subscribed, topic in publisher.subscription_events():
            if subscribed:
                pending.discard(topic)
        return not pending

    wait_until(arrived, f"subscriptions to {sorted(topics)}", timeout_s)


def received_until_end(
    publisher: Publisher, subscriber: Subscriber, timeout_s: float = DEADLINE_S
) -> list[list[bytes]]:
    """Every message ``subscriber`` gets from ``publisher`` up to an end marker sent now."""
    publisher.send(encode(END_MARKER, {}))
    out: list[list[bytes]] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        parts = subscriber.recv(timeout_s=0.1)
        if parts is None:
            continue
        if bytes(parts[0]) == END_MARKER.encode("ascii"):
            return out
        out.append(parts)
    pytest.fail(f"the end marker did not arrive within {timeout_s:g} s ({len(out)} messages)")


def received(
    subscriber: Subscriber, count: int, timeout_s: float = DEADLINE_S
) -> list[list[bytes]]:
    """The next ``count`` messages; fails the test if they do not all come."""
    out: list[list[bytes]] = []
    deadline = time.monotonic() + timeout_s
    while len(out) < count and time.monotonic() < deadline:
        parts = subscriber.recv(timeout_s=0.1)
        if parts is not None:
            out.append(parts)
    if len(out) < count:
        pytest.fail(f"{len(out)} of {count} messages within {timeout_s:g} s")
    return out
