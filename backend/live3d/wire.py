"""Reading what a viser server sends: one websocket message is one window of scene messages.

viser 1.1.1's wire format: an 8-byte decompressed length, an 8-byte compressed length, the
zstd-compressed msgpack of ``{"messages": [...], "timestampSec": ..., "binaryBufferLengths":
[...]}``, then the raw binary buffers. The tests and the benchmark use this to see which nodes a
viewer received and how many pose updates reached it; the server side never needs it.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

from typing import Any

import msgspec.msgpack
import viser
import zstandard

SUBPROTOCOL = f"viser-v{viser.__version__}"
POSE_MESSAGES = frozenset({"SetPositionMessage", "SetOrientationMessage"})


def decode_window(raw: bytes) -> list[dict[str, Any]]:
    """The scene messages of one websocket message from a viser server."""
    size = int.from_bytes(raw[:8], "little")
    compressed = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + compressed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


def names(window: list[dict[str, Any]]) -> set[str]:
    """Scene node names a window mentions."""
    return {m["name"] for m in window if isinstance(m.get("name"), str)}


def is_pose_update(window: list[dict[str, Any]]) -> bool:
    return any(m.get("type") in POSE_MESSAGES for m in window)
