"""Chat messages as they go to a model and come back: image parts, what a call's record keeps of them, and a
reply's text as it becomes an observation."""

from __future__ import annotations

import base64
import binascii
import hashlib
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from openai.types.chat import ChatCompletionContentPartImageParam


def image_part(media_type: str, data: bytes) -> ChatCompletionContentPartImageParam:
    """A chat message's image part, in the OpenAI wire format (a ``data:`` URL)."""
    return {"type": "image_url", "image_url": {"url": f"data:{media_type};base64,{base64.b64encode(data).decode()}"}}


def stand_in(url: str) -> str:
    """What a call's record keeps of an image sent as a ``data:`` URL: its type, size and SHA-256 (the photo itself is
    stored once, with its observation); any other URL as it is."""
    head, comma, encoded = url.partition(",")
    if not (url.startswith("data:") and comma and head.endswith(";base64")):
        return url
    try:
        data = base64.b64decode(encoded, validate=True)
    except binascii.Error:
        return f"{head[5:-7]} image (not base64)"
    return f"{head[5:-7]} image, {len(data)} bytes, sha256 {hashlib.sha256(data).hexdigest()}"


def recorded(message: Mapping[str, Any]) -> dict[str, Any]:
    """A message as its call's record keeps it: a copy, each image by its stand-in."""
    content = message.get("content")
    if not isinstance(content, list):
        return dict(message)
    parts = [
        {"type": "image_url", "image_url": {"url": stand_in(part["image_url"]["url"])}}
        if part.get("type") == "image_url"
        else dict(part)
        for part in content
    ]
    return {**message, "content": parts}


def reply_text(message: object) -> str:
    """A chat reply's text: "" when there is none (or it is not text), and no NUL, which PostgreSQL's text cannot hold
    (the world answers what is left as any other command)."""
    content = getattr(message, "content", None)
    return content.replace("\x00", "\ufffd") if isinstance(content, str) else ""


def finish_reason(choices: Sequence[object]) -> str | None:
    """Why the first choice ended, as the server says (None when it says nothing that is text)."""
    reason = getattr(choices[0], "finish_reason", None) if choices else None
    return reason[:32] if isinstance(reason, str) else None


def observation_line(reply: str) -> str:
    """Model text as it becomes an observation: its first line that holds any text, spaces collapsed, never a turn
    (no leading ``>``), so a reply that runs on cannot add lines, or a turn, to the agent's transcript ("" when it
    holds no text)."""
    for line in reply.splitlines():
        if kept := " ".join(line.split()).lstrip("> "):
            return kept
    return ""
