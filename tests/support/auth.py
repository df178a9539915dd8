"""The researcher token the tests' servers run with, the header that carries it, and evaluator keys made with it."""

from __future__ import annotations

from typing import Protocol

from askloop.backend.core.config import DEV_RESEARCHER_TOKEN

RESEARCHER_TOKEN = DEV_RESEARCHER_TOKEN
RESEARCHER_HEADERS = {"Authorization": f"Bearer {RESEARCHER_TOKEN}"}


class _Poster(Protocol):
    def post(self, url: str, *, json: object, headers: dict[str, str]) -> object: ...


def evaluator_headers(client: _Poster, name: str = "an evaluator") -> dict[str, str]:
    """A new evaluator API key (made through ``POST /api/keys`` by the researcher), as the header that carries it."""
    response = client.post("/api/keys", json={"name": name}, headers=RESEARCHER_HEADERS)
    key = response.json()["key"]  # type: ignore[attr-defined]
    return {"Authorization": f"Bearer {key}"}
