"""Volunteers through the API and the volunteers' socket, in a ``TestClient``: the app served, a volunteer joining and
connecting, a volunteer episode started, a question asked and questions answered."""

from __future__ import annotations

import json
import queue
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import anyio
import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketTestSession
from starlette.types import Message

from askloop.backend.core.config import Settings
from askloop.backend.main import create_app
from tests.support.auth import RESEARCHER_HEADERS

FAST = {"volunteer_reconnect_s": 0.2}
RECEIVE_WITHIN_S = 30.0
"""How long a test waits for the server's next message on a volunteer's socket before it fails."""


@contextmanager
def serving(database_url: str, **settings: Any) -> Iterator[TestClient]:
    """The app on ``database_url`` (a volunteer's reconnect window short), in a client sending the researcher's token."""
    app = create_app(Settings(database_url=database_url, **{**FAST, **settings}))
    with TestClient(app, headers=RESEARCHER_HEADERS) as client:
        yield client
    app.state.engine.dispose()


def join(client: TestClient, name: str | None = None) -> dict[str, Any]:
    """A new volunteer, who agreed to the current consent text: ``POST /api/volunteers``'s answer."""
    version = client.get("/api/volunteers/consent").json()["version"]
    response = client.post("/api/volunteers", json={"consent": True, "consent_version": version, "display_name": name})
    assert response.status_code == 201, response.text
    return response.json()


@contextmanager
def connected(client: TestClient, volunteer: dict[str, Any], showing: int | None = None) -> Iterator[Any]:
    """The volunteer's socket, once its hello is welcomed."""
    with client.websocket_connect("/api/volunteers/socket") as socket:
        socket.send_json({"type": "hello", "session": volunteer["session"], "showing": showing})
        welcome = receive_json(socket, waiting_for="the welcome to its hello")
        assert welcome["type"] == "welcome" and welcome["anonymous_id"] == volunteer["anonymous_id"]
        yield socket


def receive_json(socket: WebSocketTestSession, *, within: float = RECEIVE_WITHIN_S, waiting_for: str) -> Any:
    """The next message on a volunteer's ``socket``; the test fails, saying it waited for ``waiting_for``, if none comes
    within ``within`` seconds. Starlette's ``receive_json`` waits forever, so a server that never sends would hang
    the suite: the wait is cancelled on the socket's own event loop (its portal), which loses no message."""

    async def next_message() -> Message:
        with anyio.fail_after(max(within, 0.0)):
            return await socket._send_rx.receive()

    try:
        message = socket.portal.call(next_message)
    except TimeoutError:
        pytest.fail(f"the volunteer's socket sent nothing in {within:.0f} s; the test waited for {waiting_for}")
    socket._raise_on_close(message)
    return json.loads(message["text"])


def start(client: TestClient, **options: Any) -> dict[str, Any]:
    """A new household episode whose questions volunteers answer (seed 5 unless ``options`` say otherwise)."""
    response = client.post("/api/episodes", json={"env": "alfworld", "seed": 5, "answerer": "volunteer", **options})
    assert response.status_code == 201, response.text
    return response.json()


def ask(client: TestClient, episode_id: int, question: str = "ask: where is the mug?", wait: float = 0) -> Any:
    """The episode's step asking ``question``, waiting ``wait`` seconds for its answer."""
    return client.post(f"/api/episodes/{episode_id}/steps", params={"wait": wait}, json={"text": question})


def answer_questions(client: TestClient, volunteer: dict[str, Any], episode_id: int, replies: list[Any]) -> list[str]:
    """Ask one question per reply in a volunteer episode; ``reply(briefing)`` gives the volunteer's answer."""
    briefings = []
    with connected(client, volunteer) as socket:
        for reply in replies:
            assert ask(client, episode_id, "ask: Where is the pot?").status_code == 202
            offered = receive_json(socket, waiting_for="the question just asked")
            assert (offered["type"], offered["episode_id"]) == ("question", episode_id), offered
            briefings.append(offered["briefing"])
            socket.send_json({"type": "answer", "question_id": offered["question_id"], "text": reply(offered)})
            acknowledged = receive_json(socket, waiting_for="the answer's acknowledgement")
            assert acknowledged.get("type") == "answered" and acknowledged["late"] is False, acknowledged
    return briefings


def listened(socket: Any) -> queue.Queue[Any]:
    """What the volunteer's socket is sent, read by a thread (so that a test can wait with a timeout)."""
    messages: queue.Queue[Any] = queue.Queue()

    def listen() -> None:
        try:
            while True:
                messages.put(socket.receive_json())
        except Exception:  # the socket closed with the test
            return

    threading.Thread(target=listen, daemon=True).start()
    return messages
