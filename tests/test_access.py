"""Who may call what: every route's role, walked from the OpenAPI document; what an evaluator never sees; keys,
invitations and the researcher token of ``askloop serve``."""

from __future__ import annotations

import json
import os
import re
import socket
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

from askloop.backend.core import auth
from askloop.backend.core.config import DEV_RESEARCHER_TOKEN, Settings
from askloop.backend.core.migrate import upgrade_database
from askloop.backend.main import create_app
from askloop.backend.services.worlds import options_for
from tests.support.auth import RESEARCHER_HEADERS, evaluator_headers
from tests.support.serving import ROOT, free_port

OPEN = {
    ("get", "/api/health"),
    ("get", "/api/volunteers/consent"),
    ("post", "/api/volunteers"),
    ("post", "/api/review/session"),
    ("delete", "/api/review/session"),
}
"""Anyone: liveness, a volunteer joining (by invitation, checked by the route itself), the researcher signing in
(with the token in the body) and out."""
VOLUNTEER_OWN = {
    ("post", "/api/volunteers/observations"),  # the volunteer's session secret, in the body
    ("get", "/viser/{episode_id}/volunteer/{path}"),  # a signed capability for the offer the volunteer holds
}
"""A volunteer's own: the credential is not a token, and without it the request is refused."""
RESEARCHER_ONLY_OPERATIONS = {("post", "/api/endpoints")}
"""The researcher's operations on a path that an evaluator also reads (the endpoints, by name and model only)."""
RESEARCHER_ONLY = {
    "/api/keys",
    "/api/keys/{key_id}",
    "/api/endpoints/{name}",
    "/api/invitations",
    "/api/invitations/{invitation_id}",
    "/viser/{episode_id}/researcher/{path}",
    "/api/review/runs",
    "/api/review/runs/{run_id}",
    "/api/review/runs/{run_id}/charts/{name}",
    "/api/review/comparison",
}


@pytest.fixture
def app(tmp_path: Path) -> Iterator[Any]:
    url = f"sqlite:///{tmp_path / 'access.db'}"
    upgrade_database(url)
    application = create_app(Settings(database_url=url))
    yield application
    application.state.engine.dispose()


@pytest.fixture
def client(app: Any) -> Iterator[TestClient]:
    with TestClient(app) as test_client:  # no token of its own: each request says who sends it
        yield test_client


def role_of(operation: dict[str, Any]) -> str | None:
    """The role an operation of the OpenAPI document states: the bearer scheme it names."""
    schemes = {name for requirement in operation.get("security", []) for name in requirement}
    assert len(schemes) <= 1, schemes
    return schemes.pop() if schemes else None


@pytest.mark.slow
def test_every_route_refuses_the_roles_it_must_refuse(app: Any, client: TestClient) -> None:
    evaluator = evaluator_headers(client)
    revoked = evaluator_headers(client, "a former evaluator")
    revoked_id = client.get("/api/keys", headers=RESEARCHER_HEADERS).json()[-1]["id"]
    assert client.delete(f"/api/keys/{revoked_id}", headers=RESEARCHER_HEADERS).json()["revoked_at"]
    episode = client.post("/api/episodes", json={"env": "arm", "seed": 3}, headers=evaluator).json()["id"]
    values = {"episode_id": episode, "key_id": str(revoked_id), "path": ""}  # any other id: 1 (the role comes first)
    document = app.openapi()["paths"]
    walked = []
    for path, operations in document.items():
        for method in operations:
            url = re.sub(r"\{(\w+)\}", lambda m: values.get(m[1], "1"), path)
            request = {"method": method, "url": url} | ({"json": {}} if method in ("post", "put", "patch") else {})

            def status(headers: dict[str, str], request: dict[str, Any] = request) -> int:
                return client.request(**request, headers=headers).status_code

            if (method, path) in OPEN:
                assert role_of(operations[method]) is None and status({}) not in (401, 403), f"{method} {path} is open"
                continue
            if (method, path) in VOLUNTEER_OWN:
                assert status({}) in (401, 403, 404, 422) and status(RESEARCHER_HEADERS) != 200, f"{method} {path}"
                continue
            role = role_of(operations[method])
            assert role is not None, f"{method} {path} states no role"
            if path in RESEARCHER_ONLY or (method, path) in RESEARCHER_ONLY_OPERATIONS:
                assert role == "researcher", f"{method} {path} is for the researcher only"
            no_token = client.request(**request)
            assert no_token.status_code == 401, f"{method} {path} without a token: {no_token.text}"
            assert no_token.json()["detail"] and no_token.headers["www-authenticate"] == "Bearer"
            assert status({"Authorization": "Bearer not-a-token"}) == 401, f"{method} {path}"
            assert status(revoked) == 401, f"{method} {path} with a revoked key"
            if role == "researcher":
                assert status(evaluator) == 403, f"{method} {path} lets an evaluator in"
            else:
                assert status(evaluator) not in (401, 403), f"{method} {path} refuses its evaluator"
            assert status(RESEARCHER_HEADERS) not in (401, 403), f"{method} {path} refuses the researcher"
            walked.append((method, path, role))
    assert {path for _, path, role in walked if role == "researcher"} >= RESEARCHER_ONLY
    assert {("post", "/api/episodes"), ("post", "/api/episodes/{episode_id}/steps")} <= {(m, p) for m, p, _ in walked}
    revoked_detail = client.get(f"/api/episodes/{episode}", headers=revoked).json()["detail"]
    assert "revoked" in revoked_detail

    # The websockets, which the document does not list.
    for path in (f"/api/episodes/{episode}/events", f"/viser/{episode}", f"/viser/{episode}/researcher"):
        with pytest.raises(WebSocketDisconnect), client.websocket_connect(path) as socket:
            socket.receive_json()
    with (
        pytest.raises(WebSocketDisconnect),
        client.websocket_connect(f"/viser/{episode}/researcher", headers=evaluator) as socket,
    ):
        socket.receive_json()


def texts(responses: list[httpx.Response], events: list[dict[str, Any]]) -> list[str]:
    return [response.text for response in responses] + [json.dumps(event) for event in events]


def no_digits_of(number: int, text: str) -> bool:
    return re.search(rf"(?<![\d.]){number}(?![\d.])", text) is None


def test_a_token_that_is_not_recognised_is_told_apart_from_a_missing_or_revoked_one(client: TestClient) -> None:
    revoked = evaluator_headers(client, "a former evaluator")
    revoked_id = client.get("/api/keys", headers=RESEARCHER_HEADERS).json()[-1]["id"]
    client.delete(f"/api/keys/{revoked_id}", headers=RESEARCHER_HEADERS)
    unknown = (
        "this token is not recognised: it is neither the researcher token nor an evaluator API key "
        "(askloop keys list shows the keys there are)"
    )
    details = {
        "this needs a token: Authorization: Bearer <an evaluator API key or the researcher token>": {},
        unknown: {"Authorization": "Bearer not-a-token"},
        "this API key was revoked; ask the researcher for a new one": revoked,
    }
    for detail, headers in details.items():
        refused = client.get("/api/episodes", headers=headers)
        assert (refused.status_code, refused.json()["detail"]) == (401, detail)
    unknown_key = client.get("/api/episodes", headers={"Authorization": f"Bearer {auth.KEY_PREFIX}never-made"})
    assert unknown_key.json()["detail"] == unknown


@pytest.mark.parametrize(
    ("body", "asks"),
    [
        ({"env": "alfworld", "variant": "ambiguous"}, ["ask: Where is the mug?", "ask: Which one do you want?"]),
        ({"env": "arm", "task": "task1", "params": {"x": 3}}, ["ask: Which red block should I move?"]),
    ],
)
def test_an_evaluator_never_sees_what_rebuilds_the_hidden_facts_and_a_researcher_sees_all(
    client: TestClient, body: dict[str, Any], asks: list[str]
) -> None:
    evaluator = evaluator_headers(client)
    seen: list[httpx.Response] = []
    created = client.post("/api/episodes", json=body, headers=evaluator)
    seen.append(created)
    episode = created.json()["id"]
    assert created.json()["seed"] is None
    for text in [
        "think: what is hidden?",
        *asks,
        "look" if body["env"] == "alfworld" else "move_to(0.3, 0.1, 0.3, 0.2)",
    ]:
        seen.append(client.post(f"/api/episodes/{episode}/steps", json={"text": text}, headers=evaluator))
        assert seen[-1].status_code == 200, seen[-1].text
    read = client.get(f"/api/episodes/{episode}", headers=evaluator)
    seen += [read, client.get("/api/episodes", headers=evaluator)]
    if body["env"] == "arm":
        seen.append(client.get(f"/api/live3d/{episode}", headers=evaluator))
    with client.websocket_connect(f"/api/episodes/{episode}/events", headers=evaluator) as socket:
        events = [socket.receive_json() for _ in range(len(asks) + 2)]

    full = client.get(f"/api/episodes/{episode}", headers=RESEARCHER_HEADERS).json()
    seed, config = full["seed"], full["config"]
    assert isinstance(seed, int) and config is not None
    world = options_for(body["env"], config).make_env()
    _, info = world.reset(seed=seed)
    facts = info["privileged"]
    asked = [turn for turn in full["turns"] if turn["kind"] == "ask"]
    assert [turn["facts"] for turn in asked] == [facts] * len(asks), "the researcher sees what the answerer knew"
    hidden = [
        facts,
        *[sentence for sentence in re.split(r"(?<=\.) ", facts) if "looking for" in sentence or "to move" in sentence],
    ]
    if body["env"] == "arm":
        target = world.world.highlight()
        assert target and "to move is at" in facts
        hidden += list(target)
    shown = texts(seen, events)
    for text in shown:
        assert no_digits_of(seed, text), f"the seed is in {text[:200]}"
        assert '"seed":null' in text or '"seed"' not in text
        assert not [secret for secret in hidden if secret in text], text[:300]
        assert '"facts":"' not in text and '"config":{' not in text
    assert all(turn["facts"] is None for turn in read.json()["turns"])
    assert len(shown) > 6


def test_a_seed_the_evaluator_chose_is_echoed(client: TestClient) -> None:
    evaluator = evaluator_headers(client)
    created = client.post("/api/episodes", json={"env": "alfworld", "seed": 7}, headers=evaluator).json()
    assert created["seed"] == 7
    assert client.get(f"/api/episodes/{created['id']}", headers=evaluator).json()["seed"] == 7


def test_an_evaluator_reads_only_its_own_episodes_and_questions(client: TestClient) -> None:
    alice, bob = evaluator_headers(client, "alice"), evaluator_headers(client, "bob")
    body = {"env": "alfworld", "seed": 5, "answerer": "volunteer"}
    mine = client.post("/api/episodes", json=body, headers=alice).json()["id"]
    assert re.fullmatch(r"[A-Za-z0-9_-]{16}", mine), "an opaque, url-safe id"
    pending = client.post(
        f"/api/episodes/{mine}/steps", params={"wait": 0}, json={"text": "ask: where?"}, headers=alice
    )
    assert pending.status_code == 202
    question = pending.json()["question_id"]
    theirs = client.post("/api/episodes", json={"env": "alfworld", "seed": 6}, headers=bob).json()["id"]

    for headers, own, other in ((alice, mine, theirs), (bob, theirs, mine)):
        assert client.get(f"/api/episodes/{own}", headers=headers).status_code == 200
        refused = client.get(f"/api/episodes/{other}", headers=headers)
        assert refused.status_code == 404 and other in refused.json()["detail"]
        assert client.post(f"/api/episodes/{other}/steps", json={"text": "look"}, headers=headers).status_code == 404
        assert client.get(f"/api/live3d/{other}", headers=headers).status_code == 404
        assert [e["id"] for e in client.get("/api/episodes", headers=headers).json()["items"]] == [own]
        with (
            pytest.raises(WebSocketDisconnect),
            client.websocket_connect(f"/api/episodes/{other}/events", headers=headers) as socket,
        ):
            socket.receive_json()
    assert client.get(f"/api/questions/{question}", params={"wait": 0}, headers=bob).status_code == 404
    assert client.get(f"/api/questions/{question}", params={"wait": 0}, headers=alice).status_code == 202
    nobodys = client.get("/api/episodes/nosuchepisode", headers=bob).json()
    assert (
        nobodys["detail"].replace("nosuchepisode", mine)
        == client.get(f"/api/episodes/{mine}", headers=bob).json()["detail"]
    )
    everyone = client.get("/api/episodes", headers=RESEARCHER_HEADERS).json()
    assert sorted(e["id"] for e in everyone["items"]) == sorted([mine, theirs])
    assert client.get(f"/api/questions/{question}", params={"wait": 0}, headers=RESEARCHER_HEADERS).status_code == 202


def test_volunteers_join_by_an_invitation_with_its_limit_of_uses(client: TestClient) -> None:
    consent = client.get("/api/volunteers/consent").json()
    joining = {"consent": True, "consent_version": consent["version"]}
    without = client.post("/api/volunteers", json=joining)
    assert without.status_code == 403 and "invitation" in without.json()["detail"]
    assert client.post("/api/volunteers", json=joining | {"invite": "made-up"}).status_code == 403
    assert client.post("/api/invitations", json={}, headers=evaluator_headers(client)).status_code == 403
    invitation = client.post("/api/invitations", json={"max_uses": 2}, headers=RESEARCHER_HEADERS).json()
    assert invitation["link"] == f"/volunteer?invite={invitation['code']}" and invitation["uses"] == 0
    for _ in range(2):
        assert client.post("/api/volunteers", json=joining | {"invite": invitation["code"]}).status_code == 201
    used_up = client.post("/api/volunteers", json=joining | {"invite": invitation["code"]})
    assert used_up.status_code == 403 and "used up" in used_up.json()["detail"]
    [listed] = client.get("/api/invitations", headers=RESEARCHER_HEADERS).json()
    assert listed["uses"] == 2 and "code" not in listed
    assert client.post("/api/volunteers", json=joining, headers=RESEARCHER_HEADERS).status_code == 201


ANOTHER_PAGE = [
    {"origin": "http://testserver:8001"},  # another port of this host
    {"origin": "http://elsewhere.example"},
    {"origin": "null"},  # a sandboxed frame, a page from a file
    {"sec-fetch-site": "same-site", "origin": "http://testserver"},  # the browser's word comes first
    {"sec-fetch-site": "cross-site"},
]


@pytest.mark.parametrize("sent_by", ANOTHER_PAGE)
def test_a_cookie_counts_only_on_requests_from_the_app_s_own_pages(client: TestClient, sent_by: dict[str, str]) -> None:
    episode = client.post("/api/episodes", json={"env": "alfworld", "seed": 1}, headers=RESEARCHER_HEADERS).json()
    assert client.post("/api/review/session", json={"token": DEV_RESEARCHER_TOKEN}).status_code == 200

    refused = client.post("/api/invitations", json={}, headers=sent_by)
    assert refused.status_code == 403 and "another site" in refused.json()["detail"]
    events = f"/api/episodes/{episode['id']}/events"
    with pytest.raises(WebSocketDenialResponse) as denied, client.websocket_connect(events, headers=sent_by):
        pass  # the events socket, opened with the cookie
    assert denied.value.status_code == 403
    assert client.get("/api/invitations").json() == []  # nothing was made; a read passes: its answer stays here

    assert client.post("/api/invitations", json={}, headers=sent_by | RESEARCHER_HEADERS).status_code == 201  # a script
    for own in ({"origin": "http://testserver"}, {"sec-fetch-site": "same-origin"}, {}):
        assert client.post("/api/invitations", json={}, headers=own).status_code == 201
    assert client.delete("/api/review/session", headers=sent_by).status_code == 403  # nor is the session ended


def askloop(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "askloop.backend", *args], env=env, capture_output=True, text=True, timeout=60, cwd=ROOT
    )


@pytest.mark.slow
def test_keys_made_listed_and_revoked_from_the_command_line(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'keys.db'}"
    env = {**os.environ, "ASKLOOP_DATABASE_URL": url}
    made = askloop("keys", "create", "--name", "ci runner", env=env)
    assert made.returncode == 0, made.stderr
    key = made.stdout.splitlines()[-1]
    assert key.startswith(auth.KEY_PREFIX) and "shown this once" in made.stdout
    listed = askloop("keys", "list", env=env).stdout
    assert "ci runner" in listed and "active" in listed and key not in listed
    app = create_app(Settings(database_url=url))
    with TestClient(app) as client:
        headers = {"Authorization": f"Bearer {key}"}
        assert client.post("/api/episodes", json={"env": "alfworld"}, headers=headers).status_code == 201
        key_id = listed.split("\t")[0]
        assert askloop("keys", "revoke", key_id, env=env).returncode == 0
        assert client.get("/api/episodes", headers=headers).status_code == 401
    app.state.engine.dispose()
    assert "revoked" in askloop("keys", "list", env=env).stdout
    assert askloop("keys", "revoke", "99", env=env).returncode == 2


def serve(tmp_path: Path, **settings: str) -> subprocess.Popen[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ASKLOOP_")}
    env |= {"ASKLOOP_DATABASE_URL": f"sqlite:///{tmp_path / 'askloop.db'}", "ASKLOOP_PORT": str(free_port())}
    env |= {f"ASKLOOP_{name.upper()}": value for name, value in settings.items()}
    return subprocess.Popen(
        [sys.executable, "-m", "askloop.backend", "serve"],
        env=env,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def printed_until_the_invitation(process: subprocess.Popen[str]) -> str:
    assert process.stdout is not None
    lines = []
    for line in process.stdout:
        lines.append(line)
        if "/volunteer?invite=" in line:
            return "".join(lines)
    raise AssertionError("".join(lines))


@pytest.mark.slow
def test_serve_makes_a_token_keeps_it_owner_only_and_prints_the_urls(tmp_path: Path) -> None:
    tokens, invites = [], []
    for start in ("first", "second"):
        process = serve(tmp_path, host="127.0.0.1")
        try:
            printed = printed_until_the_invitation(process)
            token_file = tmp_path / "askloop-researcher-token"
            assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
            token = token_file.read_text().strip()
            assert len(token) >= 32 and token != DEV_RESEARCHER_TOKEN
            assert (f"made a researcher token, kept in {token_file}" in printed) == (start == "first")
            base = re.search(r"serving on (http://\S+)", printed)[1]  # type: ignore[index]
            assert f"{base}/?token={token}" in printed and f"{base}/review" in printed
            invite = re.search(r"/volunteer\?invite=(\S+)", printed)[1]  # type: ignore[index]
            for _ in range(100):
                try:
                    consent = httpx.get(f"{base}/api/volunteers/consent").json()
                    break
                except httpx.TransportError:
                    time.sleep(0.1)
            joined = httpx.post(
                f"{base}/api/volunteers",
                json={"consent": True, "consent_version": consent["version"], "invite": invite},
            )
            assert joined.status_code == 201, joined.text
            headers = {"Authorization": f"Bearer {token}"}
            assert httpx.get(f"{base}/api/keys", headers=headers).status_code == 200
            assert httpx.get(f"{base}/api/keys", headers=RESEARCHER_HEADERS).status_code == 401
            assert len(httpx.get(f"{base}/api/invitations", headers=headers).json()) == 1
            tokens.append(token)
            invites.append(invite)
        finally:
            process.terminate()
            process.wait(timeout=15)
    assert tokens[0] == tokens[1], "the second start reuses the token"
    assert invites[0] == invites[1], "the second start reuses the invitation for local trials"


@pytest.mark.slow
def test_serve_refuses_a_weak_token_beyond_loopback(tmp_path: Path) -> None:
    weak = {DEV_RESEARCHER_TOKEN: "published development token", "short-token": "shorter than 16", "": "is empty"}
    processes = {token: serve(tmp_path, host="0.0.0.0", researcher_token=token) for token in weak}
    for token, process in processes.items():
        output, _ = process.communicate(timeout=60)
        assert process.returncode == 2 and weak[token] in output and "0.0.0.0" in output, output
    assert not (tmp_path / "askloop.db").exists(), "refused before anything is done"


def test_serve_and_make_run_on_a_port_in_use_say_so_in_one_line_before_doing_anything(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        process = serve(tmp_path, host="127.0.0.1", port=str(port))
        output, _ = process.communicate(timeout=60)
        # as a person types it: not inside the make that may be running these tests
        env = {k: v for k, v in os.environ.items() if not k.startswith(("ASKLOOP_", "MAKE", "MFLAGS"))}
        env |= {"ASKLOOP_DATABASE_URL": f"sqlite:///{tmp_path / 'askloop.db'}", "ASKLOOP_PORT": str(port)}
        make = subprocess.run(
            ["make", "--silent", "--no-print-directory", "-C", str(ROOT), "run"],
            env=env,
            capture_output=True,
            text=True,
        )
    said = (
        f"askloop serve: port {port} on 127.0.0.1 is in use (is askloop already serving there?); "
        f"choose another port with ASKLOOP_PORT={port + 1} (or askloop serve --port {port + 1})"
    )
    assert (process.returncode, output) == (1, said + "\n")
    assert make.stdout == "" and make.stderr.splitlines()[0] == said, make.stderr
    assert [line for line in make.stderr.splitlines()[1:] if not line.startswith("make: ")] == []
    assert list(tmp_path.iterdir()) == [], "no database, no token file, no invitation"


def test_only_the_researcher_may_have_the_server_send_an_environment_variable_to_an_endpoint(
    client: TestClient,
) -> None:
    """The server sends ``api_key_env``'s value to the endpoint's URL: an evaluator could name the researcher token's
    variable and have it sent to a host of its own (and an evaluator gives no URL either: ``test_endpoints``)."""
    endpoint = {
        "base_url": "http://127.0.0.1:9/v1",
        "model": "m",
        "max_retries": 0,
        "api_key_env": "ASKLOOP_RESEARCHER_TOKEN",
    }
    run = {"env": "alfworld", "agent": {"name": "aba", **endpoint}, "episodes": 1}
    episode = {"env": "alfworld", "answerer": "llm_model", "answerer_llm": endpoint}
    evaluator = evaluator_headers(client)
    for path, body in (("/api/runs", run), ("/api/episodes", episode)):
        refused = client.post(path, json=body, headers=evaluator)
        assert refused.status_code == 403 and "api_key_env" in refused.json()["detail"], refused.text
        keyless = (
            {**body, "agent": {**run["agent"], "api_key_env": None}}
            if path == "/api/runs"
            else {
                **body,
                "answerer_llm": {**endpoint, "api_key_env": None},
            }
        )
        direct = client.post(path, json=keyless, headers=evaluator)  # nor may it give an address: it names one
        assert direct.status_code == 403 and "base_url" in direct.json()["detail"], direct.text
        assert client.post(path, json=keyless, headers=RESEARCHER_HEADERS).status_code in (201, 202), (
            "the researcher may"
        )
