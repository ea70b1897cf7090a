"""log.<component> on the bus: warnings and errors of a process, rate-limited, real sockets."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from handshake import received, wait_subscribed
from kinectd.clock import ManualClock
from kinectd.protocol.codec import decode
from kinectd.services.buslog import BusLogHandler
from kinectd.transport import DEFAULT_HWM, Subscriber, Transport


def _received(sub: Subscriber, count: int) -> list[dict[str, object]]:
    # One publisher keeps its order: a message that should not have gone out would come
    # among these, before the later ones expected.
    out = []
    for parts in received(sub, count):
        env = decode(parts)
        assert env.topic == "log.capture.k0"
        out.append(env.header)
    return out


def test_warnings_go_on_the_bus_rate_limited_and_only_from_the_owning_thread(
    tmp_path: Path,
) -> None:
    transport = Transport()
    logger = logging.getLogger("kinectd.test.buslog")
    try:
        pub = transport.xpublisher(f"ipc://{tmp_path}/log", hwm=DEFAULT_HWM)
        sub = transport.subscriber([f"ipc://{tmp_path}/log"], topics=["log."])
        wait_subscribed(pub, ["log."])
        clock = ManualClock()
        handler = BusLogHandler(pub, "capture.k0", clock, max_per_s=3)
        logger.addHandler(handler)
        logger.info("not a warning: stays off the bus")
        logger.warning("k0: USB transfer failed (%s)", "device unplugged")
        other = threading.Thread(target=lambda: logger.error("from another thread"))
        other.start()
        other.join()
        for i in range(4):
            logger.error("storm %d", i)
        first = _received(sub, 3)
        clock.advance(1.0)
        logger.error("a second later")
        second = _received(sub, 1)
    finally:
        logger.handlers.clear()
        transport.close()
    assert [h["message"] for h in first] == [
        "k0: USB transfer failed (device unplugged)",
        "storm 0",
        "storm 1",
    ]
    assert first[0]["level"] == "WARNING"
    assert first[0]["logger"] == "kinectd.test.buslog"
    assert handler.dropped == 2  # storm 2 and 3, over 3 a second
    assert [h["message"] for h in second] == ["a second later"]
