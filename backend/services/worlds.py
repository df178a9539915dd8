"""The worlds of stored episodes: the options an episode was created with, read back to rebuild its world."""

from __future__ import annotations

from typing import Any

from askloop.backend.schemas.worlds import ENV_MODELS, WorldOptions


def options_for(env: str, settings: dict[str, Any], answerer: str = "model") -> WorldOptions:
    """The options of a stored episode, to rebuild its world."""
    return ENV_MODELS[env].model_validate({"env": env, "answerer": answerer, **settings})
