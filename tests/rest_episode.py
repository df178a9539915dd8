"""An episode played over the REST API, as the rollout loop's ``Episode``."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient

from askloop.agents import Agent, calls_behind_last_turn, recorded_config
from askloop.agents.rollout import Step


class RestEpisode:
    """Starts an episode with ``body`` (``POST /api/episodes``) and takes each turn with ``POST .../steps``.

    With ``agent``, the episode records the agent's configuration and each step sends the model calls
    behind the agent's turn (``llm_calls``), as an evaluator running its own model does.
    """

    def __init__(self, client: TestClient, body: dict, agent: Agent | None = None) -> None:
        self.agent = agent
        config = recorded_config(agent) if agent is not None else None
        created = client.post("/api/episodes", json={**body, **({"agent_config": config} if config else {})})
        assert created.status_code == 201, created.text
        self.client, self.id, self.observation = client, created.json()["id"], created.json()["observation"]
        self.admissible_commands: list[str] = created.json()["admissible_commands"]

    def step(self, text: str) -> Step:
        calls = [call.as_dict() for call in calls_behind_last_turn(self.agent)] if self.agent is not None else []
        reply = self.client.post(
            f"/api/episodes/{self.id}/steps", json={"text": text, **({"llm_calls": calls} if calls else {})}
        )
        assert reply.status_code == 200, reply.text
        result = reply.json()
        return Step(
            result["kind"],
            result["observation"],
            result["reward"],
            result["done"],
            result["won"],
            {"admissible_commands": result["admissible_commands"]},
        )


def row_id(app: Any, episode_id: str) -> int:
    """The database row of the episode the API calls ``episode_id``, for tests that use the service or the 3D hub."""
    with app.state.session_factory() as session:
        row: int = app.state.episodes.resolve(session, episode_id)
        return row
