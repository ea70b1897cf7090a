"""Read a kinectd recording with only the mcap reader, msgpack and numpy: no kinectd code.

A check that docs/recording.md says enough for a reader in another language: it follows the
document only (channels = topics, data = msgpack header + raw buffers described by the
header's "buffers" list). Prints one line per frame.

Usage: python examples/read_recording_without_kinectd.py RECORDING.mcap [--topic frame.k0]
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import msgpack
import numpy as np
import numpy.typing as npt
from mcap.reader import make_reader


def split(data: bytes) -> tuple[dict[str, Any], dict[str, npt.NDArray[Any]]]:
    """The header and the named arrays of one message's data."""
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(data)
    header: dict[str, Any] = unpacker.unpack()
    offset = unpacker.tell()
    if header["v"][0] != 1:
        raise ValueError(f"protocol major version {header['v'][0]}, this reader knows 1")
    arrays = {}
    for b in header["buffers"]:
        dtype = np.dtype(b["dtype"])
        count = int(np.prod(b["shape"])) if b["shape"] else 1
        size = count * dtype.itemsize
        arrays[b["name"]] = np.frombuffer(data, dtype, count, offset).reshape(b["shape"])
        offset += size
    return header, arrays


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("recording")
    p.add_argument("--topic", default="frame.")
    args = p.parse_args()
    with open(args.recording, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if not channel.topic.startswith(args.topic):
                continue
            header, arrays = split(message.data)
            depth = arrays.get("depth_mm")
            near = int(depth[depth > 0].min()) if depth is not None and (depth > 0).any() else 0
            sys.stdout.write(
                f"{channel.topic} seq={header['seq']} device_ts_us={header['device_ts_us']} "
                f"joints={arrays['joints_m'].shape} nearest_mm={near}\n"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
