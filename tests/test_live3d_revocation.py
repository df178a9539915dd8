"""A revoked evaluator key's open sockets (the episode's events, the 3D view) close within a second, in whichever
server process the researcher revoked it, and its 3D-view cookie is refused from then on."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from askloop.backend.core.migrate import upgrade_database
from askloop.backend.live3d.wire import SUBPROTOCOL
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.postgres import empty_postgres
from tests.support.serving import running_server
from tests.test_live3d import ARM, MISS, _backlog

WITHIN_S = 1.0


def _closes_within(socket: ClientConnection, seconds: float) -> float | None:
    """Seconds until the server closes ``socket`` (reading what it sends meanwhile), or None if it stays open."""
    start = time.monotonic()
    while (left := start + seconds - time.monotonic()) > 0:
        try:
            socket.recv(timeout=left)
        except ConnectionClosed:
            return time.monotonic() - start
        except TimeoutError:
            return None
    return None


@contextmanager
def _evaluator_sockets(base: str, api: httpx.Client) -> Iterator[tuple[int, str, str, list[ClientConnection]]]:
    """A new evaluator key's arm episode, with the key's events socket and 3D-view socket open (the view's by the
    cookie its page set): the key's id, the key, the view's cookie, and the sockets."""
    made = api.post("/api/keys", json={"name": "to be revoked"}).json()
    evaluator = {"Authorization": f"Bearer {made['key']}"}
    episode = api.post("/api/episodes", json=ARM, headers=evaluator).json()["id"]
    api.post(f"/api/episodes/{episode}/steps", json={"text": MISS}, headers=evaluator).raise_for_status()
    cookie = f"askloop_viewer={httpx.get(f'{base}/viser/{episode}/', headers=evaluator).cookies['askloop_viewer']}"
    ws = base.replace("http://", "ws://")
    with ExitStack() as stack:
        events = stack.enter_context(connect(f"{ws}/api/episodes/{episode}/events?token={made['key']}"))
        view = stack.enter_context(
            connect(
                f"{ws}/viser/{episode}",
                subprotocols=[SUBPROTOCOL],
                max_size=None,
                additional_headers={"Cookie": cookie},
            )
        )
        assert '"turn"' in events.recv(timeout=10)
        assert "/bodies/suction" in _backlog(view)
        yield made["id"], episode, cookie, [events, view]


def _refused_after_revocation(base: str, episode: str, cookie: str) -> None:
    page = httpx.get(f"{base}/viser/{episode}/", headers={"Cookie": cookie})
    assert page.status_code == 401 and "revoked" in page.json()["detail"]
    renewed = httpx.get(f"{base}/viser/{episode}/", headers={"Cookie": cookie, **RESEARCHER_HEADERS})
    assert renewed.status_code == 200 and renewed.cookies["askloop_viewer"] != cookie.partition("=")[2]  # a token wins
    with pytest.raises(InvalidStatus) as refused:
        connect(f"{base.replace('http://', 'ws://')}/viser/{episode}", additional_headers={"Cookie": cookie})
    assert refused.value.response.status_code == 401


@pytest.mark.slow
def test_a_revoked_keys_sockets_close_within_a_second(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'askloop.db'}"
    upgrade_database(url)
    with running_server(url) as base, httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=30) as api:
        with _evaluator_sockets(base, api) as (key_id, episode, cookie, sockets):
            api.delete(f"/api/keys/{key_id}").raise_for_status()
            closed_after = [_closes_within(socket, WITHIN_S) for socket in sockets]
            assert None not in closed_after, closed_after
        _refused_after_revocation(base, episode, cookie)


def _revoke_through_the_command_line(postgres_url: str, _other: str, key_id: int) -> None:
    env = {**os.environ, "ASKLOOP_DATABASE_URL": postgres_url}
    revoked = subprocess.run(
        [sys.executable, "-m", "askloop.backend", "keys", "revoke", str(key_id)],
        env=env,
        capture_output=True,
        timeout=60,
    )
    assert revoked.returncode == 0, revoked.stderr


def _revoke_through_another_server(_postgres_url: str, other: str, key_id: int) -> None:
    httpx.delete(f"{other}/api/keys/{key_id}", headers=RESEARCHER_HEADERS).raise_for_status()


@pytest.mark.slow
@pytest.mark.postgres
@pytest.mark.parametrize("revoke", [_revoke_through_another_server, _revoke_through_the_command_line])
def test_a_key_revoked_elsewhere_closes_its_sockets_within_a_second(postgres_url: str, revoke) -> None:
    empty_postgres(postgres_url)
    with (
        running_server(postgres_url) as base,
        running_server(postgres_url) as other,
        httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=30) as api,
    ):
        with _evaluator_sockets(base, api) as (key_id, episode, cookie, sockets):
            revoke(postgres_url, other, key_id)  # a socket already closed by then counts as closed at once
            closed_after = [_closes_within(socket, WITHIN_S) for socket in sockets]
            assert None not in closed_after, closed_after
        _refused_after_revocation(base, episode, cookie)


@pytest.mark.slow
def test_signing_out_ends_the_review_sessions_3d_view_its_socket_and_any_cookie_it_was_given(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'askloop.db'}"
    upgrade_database(url)
    with running_server(url) as base, httpx.Client(base_url=base, timeout=30) as browser:
        signed_in = browser.post("/api/review/session", json={"token": RESEARCHER_HEADERS["Authorization"][7:]})
        assert signed_in.status_code == 200, signed_in.text
        episode = browser.post("/api/episodes", json=ARM).json()["id"]
        browser.post(f"/api/episodes/{episode}/steps", json={"text": MISS}).raise_for_status()
        page = browser.get(f"/viser/{episode}/researcher/")
        assert page.status_code == 200 and not page.cookies, "the session's cookie stands for the view's own"
        cookies = "; ".join(f"{name}={value}" for name, value in browser.cookies.items())
        with connect(
            f"{base.replace('http://', 'ws://')}/viser/{episode}/researcher",
            subprotocols=[SUBPROTOCOL],
            max_size=None,
            additional_headers={"Cookie": cookies},
        ) as view:
            assert "/bodies/suction" in _backlog(view)
            assert browser.delete("/api/review/session").status_code == 204
            assert _closes_within(view, 2 * WITHIN_S + 1) is not None
        refused = httpx.get(f"{base}/viser/{episode}/researcher/", headers={"Cookie": cookies})
        assert refused.status_code == 401, refused.text
