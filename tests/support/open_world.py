"""The open world's test kit: a task to pack up an office, small photos (and false ones), and a volunteer's observation
posted."""

from __future__ import annotations

import io
import struct
import zlib
from typing import Any

from fastapi.testclient import TestClient
from PIL import Image

PACK_UP = "I'm leaving my office. Can you help me pack up?"


def png(color: tuple[int, int, int] = (200, 30, 30)) -> bytes:
    """A small one-colour PNG."""
    buffer = io.BytesIO()
    Image.new("RGB", (8, 6), color).save(buffer, format="PNG")
    return buffer.getvalue()


def jpeg() -> bytes:
    """A small JPEG of a grey gradient."""
    buffer = io.BytesIO()
    Image.linear_gradient("L").save(buffer, format="JPEG")
    return buffer.getvalue()


def png_declaring(width: int, height: int) -> bytes:
    """A PNG whose header says ``width`` x ``height`` and whose image data is a few bytes (a decompression bomb's
    header, when large)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)  # 8-bit RGB
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0")) + chunk(b"IEND", b"")


def observe(client: TestClient, volunteer: dict[str, Any], question_id: int, text: str, **photo: Any) -> Any:
    """The volunteer's ``POST /api/volunteers/observations`` of what they see, with a photo when ``photo`` is given."""
    body: dict[str, Any] = {"session": volunteer["session"], "question_id": question_id, "text": text}
    if photo:
        body["photo"] = photo
    return client.post("/api/volunteers/observations", json=body)
