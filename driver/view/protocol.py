"""The viewer's binary messages (server to page): a frame's layers, or the region map.

    uint32 little-endian  n, the length of the header
    n bytes               the header: UTF-8 JSON, padded with spaces to a multiple of 4
    payload               the layers, one after another, each at a multiple of 4 bytes

The header holds the message's numbers and `layers`: {name: [offset, length, dtype]}, the
offset counted from the payload's start; dtype "f32" (little-endian float32) or "u8".
Requests (page to server) are JSON text: {"type": ..., "seq": n, ...}; each is answered by
{"type": "ack", "seq": n, ...} or {"type": "error", "seq": n, "message": ...}."""

from __future__ import annotations

import json
import struct

import numpy as np

DTYPES = {"f32": np.dtype("<f4"), "u8": np.dtype("u1")}


def encode(header: dict, layers: dict[str, tuple[bytes, str]]) -> bytes:
    """One binary message: `header` plus `layers` ({name: (bytes, dtype)})."""
    index, chunks, offset = {}, [], 0
    for name, (data, dtype) in layers.items():
        if dtype not in DTYPES:
            raise ValueError(f"unknown dtype {dtype}")
        index[name] = [offset, len(data), dtype]
        pad = -len(data) % 4
        chunks.append(data + b"\0" * pad)
        offset += len(data) + pad
    head = json.dumps(dict(header, layers=index), allow_nan=False).encode()
    head += b" " * (-len(head) % 4)
    return struct.pack("<I", len(head)) + head + b"".join(chunks)


def decode(message: bytes) -> tuple[dict, dict[str, np.ndarray]]:
    """(header, {name: 1-D array}) of a message of `encode` (for tests and benchmarks)."""
    (n,) = struct.unpack_from("<I", message, 0)
    header = json.loads(message[4:4 + n].decode())
    base = 4 + n
    out = {}
    for name, (offset, length, dtype) in header["layers"].items():
        out[name] = np.frombuffer(message, DTYPES[dtype], length // DTYPES[dtype].itemsize,
                                  base + offset)
    return header, out
