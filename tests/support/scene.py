"""How much of a screenshot of the 3D view shows the arm's scene rather than viser's empty background."""

from __future__ import annotations

import io

import numpy as np

BACKGROUND = (255, 255, 255)  # viser's default: an empty scene is white


def scene_shown(png: bytes) -> float:
    """Share of the view's middle that is not the empty background: the table, the arm, blocks and bowls."""
    from PIL import Image

    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    h, w, _ = pixels.shape
    middle = pixels[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4]
    return float(np.mean(np.abs(middle - BACKGROUND).sum(axis=2) > 24))
