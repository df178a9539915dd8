"""Photos of the open world: what an upload must be to be stored, and where an evaluator reads one."""

from __future__ import annotations

import io

from PIL import Image, UnidentifiedImageError

from askloop.backend.schemas.volunteers import MAX_PHOTO_BYTES
from askloop.sim.errors import AskloopError

PHOTO_TYPES = {"JPEG": "image/jpeg", "PNG": "image/png"}


class BadPhotoError(AskloopError, ValueError):
    status = 422
    """The upload is no JPEG or PNG photo of at most 5 MB; the message says what is wrong, ``kind`` which rule."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def check_photo(data: bytes, declared: str) -> str:
    """The media type of a photo that really is the JPEG or PNG it is declared to be, at most 5 MB."""
    if declared not in PHOTO_TYPES.values():
        raise BadPhotoError("wrong type", f"a photo is image/jpeg or image/png, not {declared!r}")
    if len(data) > MAX_PHOTO_BYTES:
        raise BadPhotoError("too large", f"the photo is {len(data)} bytes, over the limit of {MAX_PHOTO_BYTES} (5 MB)")
    try:
        with Image.open(io.BytesIO(data)) as image:
            found = PHOTO_TYPES.get(image.format or "")
            image.verify()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        raise BadPhotoError("unreadable", f"the photo is not a readable {declared} image") from None
    if found != declared:
        raise BadPhotoError("unreadable", f"the photo is declared {declared} but is {found or 'another kind of image'}")
    return found


def photo_url(episode_public_id: str, index: int) -> str:
    """Where the evaluator reads a turn's photo."""
    return f"/api/episodes/{episode_public_id}/turns/{index}/photo"
