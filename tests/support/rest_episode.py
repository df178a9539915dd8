"""An episode played over the REST API, as the rollout loop's ``Episode`` (the shipped ``RestEpisode``), and the
database row behind an episode's public id."""

from __future__ import annotations

from typing import Any

from askloop.agents.rest_episode import RestEpisode

__all__ = ["RestEpisode", "row_id"]


def row_id(app: Any, episode_id: str) -> int:
    """The database row of the episode the API calls ``episode_id``, for tests that use the service or the 3D hub."""
    with app.state.session_factory() as session:
        row: int = app.state.episodes.resolve(session, episode_id)
        return row
