"""The open world's test kit: a task to pack up an office, a small photo, and a volunteer's observation posted."""

from __future__ import annotations

import io
from typing import Any

from fastapi.testclient import TestClient
from PIL import Image

PACK_UP = "I'm leaving my office. Can you help me pack up?"


def png(color: tuple[int, int, int] = (200, 30, 30)) -> bytes:
    """A small one-colour PNG."""
    buffer = io.BytesIO()
    Image.new("RGB", (8, 6), color).save(buffer, format="PNG")
    return buffer.getvalue()


def observe(client: TestClient, volunteer: dict[str, Any], question_id: int, text: str, **photo: Any) -> Any:
    """The volunteer's ``POST /api/volunteers/observations`` of what they see, with a photo when ``photo`` is given."""
    body: dict[str, Any] = {"session": volunteer["session"], "question_id": question_id, "text": text}
    if photo:
        body["photo"] = photo
    return client.post("/api/volunteers/observations", json=body)
