"""Volunteers of a server process reached over real HTTP and WebSockets (not the in-process test client)."""

from __future__ import annotations

import json
import threading
from typing import Any

import httpx
from websockets.sync.client import connect

from tests.support.auth import RESEARCHER_HEADERS


def receive(socket: Any) -> dict[str, Any]:
    return json.loads(socket.recv(timeout=15))


def volunteer_session(base: str) -> str:
    """A volunteer that the researcher registers on the server at ``base`` (no invitation): their session."""
    version = httpx.get(f"{base}/api/volunteers/consent").json()["version"]
    joined = httpx.post(
        f"{base}/api/volunteers", json={"consent": True, "consent_version": version}, headers=RESEARCHER_HEADERS
    )
    return str(joined.json()["session"])


def volunteer_episode(base: str, **settings: Any) -> dict[str, Any]:
    """A new episode of ``settings`` on the server at ``base``, whose questions volunteers answer."""
    created = httpx.post(
        f"{base}/api/episodes", json={**settings, "answerer": "volunteer"}, headers=RESEARCHER_HEADERS, timeout=30
    )
    assert created.status_code == 201, created.text
    return dict(created.json())


def ask_without_waiting(base: str, episode_id: Any, question: str) -> dict[str, Any]:
    """The episode's agent, on the server at ``base``, asks ``question`` and does not wait for its answer."""
    asked = httpx.post(
        f"{base}/api/episodes/{episode_id}/steps",
        params={"wait": 0},
        json={"text": question},
        headers=RESEARCHER_HEADERS,
        timeout=30,
    )
    assert asked.status_code == 202, asked.text
    return dict(asked.json())


def greeted(base: str, session: str) -> Any:
    """The volunteer's socket on the server at ``base``, past its welcome."""
    socket = connect(base.replace("http", "ws") + "/api/volunteers/socket")
    socket.send(json.dumps({"type": "hello", "session": session}))
    assert receive(socket)["type"] == "welcome"
    return socket


def volunteer_answers(base: str, episode_id: Any, answer: str, *, display_name: str | None = None) -> None:
    """A volunteer joins the server at ``base``, takes the episode's question on the real socket, and answers it."""
    api = httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=30)
    version = api.get("/api/volunteers/consent").json()["version"]
    joined = api.post(
        "/api/volunteers", json={"consent": True, "consent_version": version, "display_name": display_name}
    )
    with connect(base.replace("http", "ws") + "/api/volunteers/socket") as socket:
        socket.send(json.dumps({"type": "hello", "session": joined.json()["session"]}))
        socket.recv(timeout=10)  # welcome
        step: dict[str, httpx.Response] = {}
        asking = threading.Thread(
            target=lambda: step.update(
                response=api.post(
                    f"/api/episodes/{episode_id}/steps", params={"wait": 20}, json={"text": "ask: Where is the mug?"}
                )
            )
        )
        asking.start()
        offered = json.loads(socket.recv(timeout=20))
        socket.send(json.dumps({"type": "answer", "question_id": offered["question_id"], "text": answer}))
        asking.join(timeout=25)
    assert step["response"].status_code == 200, step["response"].text
