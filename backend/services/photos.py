"""Photos of the open world: what an upload must be to be stored, and where an evaluator reads one."""

from __future__ import annotations

import io

from PIL import Image, UnidentifiedImageError

from askloop.backend.schemas.volunteers import MAX_PHOTO_BYTES
from askloop.sim.errors import AskloopError

PHOTO_TYPES = {"JPEG": "image/jpeg", "PNG": "image/png"}
MAX_PHOTO_PIXELS = 25_000_000
"""25 megapixels: a 24 MP camera's 6000 x 4000 photo fits; decoding the largest PNG takes 100 MB at most."""


class BadPhotoError(AskloopError, ValueError):
    status = 422
    """The upload is no whole JPEG or PNG photo of at most 5 MB and 25 megapixels; the message says what is wrong,
    ``kind`` which rule."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def check_photo(data: bytes, declared: str) -> str:
    """The media type of a photo that really is the JPEG or PNG it is declared to be, at most 5 MB and 25 megapixels,
    and whole: it is decoded to its end."""
    if declared not in PHOTO_TYPES.values():
        raise BadPhotoError("wrong type", f"a photo is image/jpeg or image/png, not {declared!r}")
    if len(data) > MAX_PHOTO_BYTES:
        raise BadPhotoError("too large", f"the photo is {len(data)} bytes, over the limit of {MAX_PHOTO_BYTES} (5 MB)")
    try:
        image = Image.open(io.BytesIO(data))
    except Image.DecompressionBombError:  # over twice Pillow's own limit: it says no size
        raise BadPhotoError(
            "too many pixels",
            f"the photo's header declares far more pixels than the limit of {MAX_PHOTO_PIXELS} (a decompression bomb)",
        ) from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        raise BadPhotoError("unreadable", f"the photo is not a readable {declared} image") from None
    with image:
        found, (width, height) = PHOTO_TYPES.get(image.format or ""), image.size
    if found != declared:
        raise BadPhotoError("unreadable", f"the photo is declared {declared} but is {found or 'another kind of image'}")
    if width * height > MAX_PHOTO_PIXELS:
        raise BadPhotoError(
            "too many pixels",
            f"the photo is {width} x {height} pixels, over the limit of {MAX_PHOTO_PIXELS} (25 megapixels)",
        )
    try:
        with Image.open(io.BytesIO(data)) as whole:
            whole.verify()  # a PNG's chunks, each whole, up to its end
        with Image.open(io.BytesIO(data)) as decoded:
            decoded.draft(None, (width // 8, height // 8))  # a JPEG decoded at an eighth of its size, still to its end
            decoded.load()
    except (OSError, SyntaxError, ValueError) as error:
        raise BadPhotoError("unreadable", f"the photo is cut short or damaged: {error}") from None
    return declared


def photo_url(episode_public_id: str, index: int) -> str:
    """Where the evaluator reads a turn's photo."""
    return f"/api/episodes/{episode_public_id}/turns/{index}/photo"
