"""The real server process: an episode driven over HTTP outlives a stop and a start."""

from __future__ import annotations

import httpx
import pytest

from tests.support.auth import RESEARCHER_HEADERS
from tests.support.serving import free_port, running_server


@pytest.mark.slow
def test_episode_is_unchanged_after_the_server_restarts(database_url: str) -> None:
    port = free_port()
    with running_server(database_url, port) as base:
        created = httpx.post(
            f"{base}/api/episodes", json={"env": "alfworld", "seed": 7, "answerer": "model"}, headers=RESEARCHER_HEADERS
        ).json()
        episode_url = f"{base}/api/episodes/{created['id']}"
        obj = created["task"].split()[2]
        for text in (f"think: I need a {obj}. Let me ask that person.", f"ask: Where is the {obj}?", "look"):
            assert (
                httpx.post(f"{episode_url}/steps", json={"text": text}, headers=RESEARCHER_HEADERS).status_code == 200
            )
        before = httpx.get(episode_url, headers=RESEARCHER_HEADERS).json()
    assert [(t["kind"], t["actor"]) for t in before["turns"]] == [("think", "env"), ("ask", "model"), ("act", "env")]
    with running_server(database_url, port) as base:
        assert httpx.get(f"{base}/api/episodes/{created['id']}", headers=RESEARCHER_HEADERS).json() == before
        assert (
            httpx.post(
                f"{base}/api/episodes/{created['id']}/steps", json={"text": "inventory"}, headers=RESEARCHER_HEADERS
            ).json()["index"]
            == 3
        )
