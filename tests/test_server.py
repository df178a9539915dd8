"""The real server process: an episode driven over HTTP outlives a stop and a start; slow clients meet deadlines."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from askloop.backend.core.migrate import upgrade_database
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


def _closed_by_the_server(sockets: dict[str, socket.socket], trickled: str, within_s: float) -> set[str]:
    """The sockets the server closes within ``within_s``, while the one named ``trickled`` sends a byte every 0.2 s."""
    closed: set[str] = set()
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline and len(closed) < len(sockets):
        for name, sock in sockets.items():
            if name in closed:
                continue
            try:
                if name == trickled:
                    sock.sendall(b"a")
                sock.settimeout(0.2 / len(sockets))
                if sock.recv(1024) == b"":
                    closed.add(name)
            except TimeoutError:
                pass
            except OSError:  # reset, or a broken pipe on sending
                closed.add(name)
    return closed


def test_slow_clients_are_closed_at_their_deadlines_and_prompt_ones_served(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'slow.db'}"
    upgrade_database(url)
    deadlines = {"ASKLOOP_HEADER_TIMEOUT_S": "1", "ASKLOOP_BODY_TIMEOUT_S": "1", "ASKLOOP_VOLUNTEER_HELLO_S": "1"}
    with running_server(url, settings=deadlines) as base:
        address = ("127.0.0.1", int(base.rsplit(":", 1)[1]))
        sockets = {name: socket.create_connection(address) for name in ("silent", "trickling", "stalled body")}
        sockets["trickling"].sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
        sockets["stalled body"].sendall(
            b"POST /api/review/session HTTP/1.1\r\nHost: 127.0.0.1\r\ncontent-type: application/json\r\n"
            b'content-length: 100\r\n\r\n{"token": '
        )
        try:
            assert _closed_by_the_server(sockets, "trickling", within_s=10) == set(sockets)
        finally:
            for sock in sockets.values():
                sock.close()

        with connect(base.replace("http", "ws") + "/api/volunteers/socket") as mute:  # a socket that never says hello
            assert "no hello within 1 s" in json.loads(mute.recv(timeout=10))["detail"]
            with pytest.raises(ConnectionClosed) as closed:
                mute.recv(timeout=10)
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 4408
        assert httpx.get(f"{base}/api/health").status_code == 200
