"""The API's contract: the OpenAPI document says what the server answers, and every refusal says why."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from importlib.metadata import version
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
from fastapi import FastAPI
from fastapi.testclient import TestClient

from askloop.agents import make_agent, rollout
from askloop.backend.core.config import Settings
from askloop.backend.main import create_app
from askloop.backend.schemas.episodes import LINE_BREAKS, SPACES, STEP_TEXT_PATTERN, StepRequest
from askloop.backend.schemas.errors import ErrorBody
from tests.support.auth import RESEARCHER_HEADERS, RESEARCHER_TOKEN
from tests.support.rest_episode import RestEpisode
from tests.support.serving import free_port, running_server
from tests.support.volunteers import answer_questions, join
from tests.support.volunteers import start as start_with_volunteer

ERROR_STATUSES = {"400", "401", "403", "404", "409", "413", "415", "422", "429", "500", "503"}


def start(client: TestClient, **body: object) -> dict:
    response = client.post("/api/episodes", json={"env": "alfworld", "seed": 7, **body})
    assert response.status_code == 201, response.text
    return response.json()


def refused(response: httpx.Response, status: int) -> str:
    """The refusal's ``detail``, after checking its status and that its body is an ``ErrorBody``."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/json"
    return ErrorBody.model_validate(response.json()).detail


def test_every_error_answer_is_declared_with_the_one_error_shape(client: TestClient) -> None:
    document = client.get("/openapi.json").json()
    assert "HTTPValidationError" not in document["components"]["schemas"]
    for path, operations in document["paths"].items():
        for method, operation in operations.items():
            errors = {status: answer for status, answer in operation["responses"].items() if status in ERROR_STATUSES}
            assert {"422", "500"} <= set(errors), f"{method} {path}"
            for status, answer in errors.items():
                schema = answer["content"]["application/json"]["schema"]
                assert schema == {"$ref": "#/components/schemas/ErrorBody"}, f"{method} {path} {status}"
    steps = document["paths"]["/api/episodes/{episode_id}/steps"]["post"]["responses"]
    assert {"404", "409", "413", "415", "422"} <= set(steps)
    assert "401" in document["paths"]["/viser/{episode_id}/researcher/{path}"]["get"]["responses"]


def _bounds(value: object, where: str = "") -> Iterator[tuple[str, str, object]]:
    """Each bound in a part of the OpenAPI document: where it is, its keyword and its value."""
    if isinstance(value, dict):
        for key, item in value.items():
            if key in ("minimum", "maximum", "ge", "le", "gt", "lt"):
                yield where, key, item
            yield from _bounds(item, f"{where}/{key}")
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _bounds(item, f"{where}/{index}")


def test_bounds_are_written_as_json_schema_minimum_and_maximum_exactly(client: TestClient) -> None:
    """As ``ge``/``le`` (pydantic's names) a bound is no bound to a JSON Schema tool; FastAPI writes bounds as floats,
    exact only up to 2**53."""
    bounds = list(_bounds(client.get("/openapi.json").json()))
    assert [(where, key) for where, key, _ in bounds if key not in ("minimum", "maximum")] == []
    assert all(abs(value) <= 2**53 for _, _, value in bounds)  # type: ignore[arg-type]
    invitation = client.app.openapi()["components"]["schemas"]["InvitationCreate"]  # type: ignore[attr-defined]
    assert invitation["properties"]["max_uses"]["anyOf"][0]["minimum"] == 1
    assert client.post("/api/invitations", json={"max_uses": 0}).status_code == 422


def test_the_document_carries_the_installed_version(client: TestClient) -> None:
    assert client.get("/openapi.json").json()["info"]["version"] == version("askloop")


def test_a_422_lists_each_problem(client: TestClient) -> None:
    response = client.post("/api/episodes", json={"env": "alfworld", "seed": "seven", "colour": "red"})
    detail = refused(response, 422)
    assert "seed" in detail and "colour" in detail
    assert {(tuple(e["loc"]), e["type"]) for e in response.json()["errors"]} == {
        (("body", "alfworld", "seed"), "int_type"),
        (("body", "alfworld", "colour"), "extra_forbidden"),
    }


def test_a_missing_or_unknown_env_names_the_worlds(client: TestClient) -> None:
    missing = refused(client.post("/api/episodes", json={"seed": 1}), 422)
    assert missing == "env: Field required: the world, 'alfworld', 'arm' or 'open'"
    unknown = refused(client.post("/api/episodes", json={"env": "minecraft"}), 422)
    assert unknown == "env: 'minecraft' is no world: it takes 'alfworld', 'arm' or 'open'"


@pytest.mark.parametrize("content_type", [None, "text/plain", "application/x-www-form-urlencoded"])
def test_a_body_not_sent_as_json_is_refused_saying_so(client: TestClient, content_type: str | None) -> None:
    headers = {"content-type": content_type} if content_type else {}
    episode = start(client)
    for path in ("/api/episodes", f"/api/episodes/{episode['id']}/steps"):
        body = b'{"env": "alfworld"}' if path == "/api/episodes" else b'{"text": "look"}'
        detail = refused(client.post(path, content=body, headers=headers), 415)
        assert "content-type: application/json" in detail
        assert f"(got {content_type or 'no content-type'})" in detail
    assert client.get(f"/api/episodes/{episode['id']}").json()["turns"] == []
    assert client.get("/api/episodes").json()["total"] == 1


def test_a_body_that_is_not_json_says_where(client: TestClient) -> None:
    headers = {"content-type": "application/json"}
    detail = refused(client.post("/api/episodes", content=b'{"env": alfworld}', headers=headers), 422)
    assert detail == "the body is not valid JSON: Expecting value at character 8"
    assert refused(client.post("/api/episodes", content=b"\xff\xfe\x04", headers=headers), 400)
    assert client.get("/api/episodes").json()["total"] == 0


@pytest.mark.parametrize("line_break", ["\n", "\r\n", "\r", "\u2028", "\x1e"])
def test_a_step_is_one_line(client: TestClient, line_break: str) -> None:
    episode = start(client)
    response = client.post(
        f"/api/episodes/{episode['id']}/steps", json={"text": f"go to cabinet 1{line_break}go to cabinet 2"}
    )
    assert "a step is one line: the text has a line break" in refused(response, 422)
    assert client.get(f"/api/episodes/{episode['id']}").json()["turns"] == []


def test_the_documented_step_pattern_is_the_validators_rule() -> None:
    """The document's pattern, read by a JSON Schema validator, accepts exactly the texts the server accepts."""
    import jsonschema_rs

    assert sorted(SPACES + LINE_BREAKS) == sorted(c for c in map(chr, range(0x110000)) if c.isspace())
    assert sorted(LINE_BREAKS) == sorted(c for c in map(chr, range(0x110000)) if len(f"a{c}b".splitlines()) == 2)
    text_schema = StepRequest.model_json_schema()["properties"]["text"]
    assert text_schema["pattern"] == STEP_TEXT_PATTERN
    documented = jsonschema_rs.validator_for(text_schema)
    for code in [*range(0x3001), 0xFEFF, 0x10FFFF]:
        for text in (chr(code), f"look{chr(code)}", f"{chr(code)} look"):
            try:
                StepRequest(text=text)
                accepted = True
            except ValueError:
                accepted = False
            assert accepted == documented.is_valid(text), repr(text)


@pytest.mark.parametrize(
    "path",
    ["/api/episodes?colour=red", "/api/episodes/1?colour=red", "/api/health?colour=red", "/api/live3d/1?colour=red"],
)
def test_unknown_query_parameters_are_refused(client: TestClient, path: str) -> None:
    start(client)
    response = client.get(path)
    assert refused(response, 422) == "query.colour: Extra inputs are not permitted"
    (error,) = response.json()["errors"]
    assert error == {"loc": ["query", "colour"], "msg": "Extra inputs are not permitted", "type": "extra_forbidden"}


def test_episodes_are_listed_by_agent(client: TestClient) -> None:
    mine = [start(client, agent="mine", seed=s)["id"] for s in range(2)]
    theirs = start(client, agent="theirs")["id"]
    start(client)
    listed = client.get("/api/episodes", params={"agent": "mine"}).json()
    assert listed["total"] == 2 and [e["id"] for e in listed["items"]] == mine[::-1]
    assert [e["id"] for e in client.get("/api/episodes", params={"agent": "theirs"}).json()["items"]] == [theirs]
    assert client.get("/api/episodes", params={"agent": "nobody"}).json()["total"] == 0
    assert client.get("/api/episodes").json()["total"] == 4


@pytest.mark.parametrize(
    ("field", "value", "accepted"),
    [
        ("seed", 7.0, True),
        ("seed", 7.5, False),
        ("seed", "7", False),
        ("seed", True, False),
        ("max_steps", 20.0, True),
        ("max_steps", "20", False),
        ("max_steps", False, False),
        ("max_steps", 20.5, False),
    ],
)
def test_integers_in_bodies_are_json_numbers_with_no_fraction(
    client: TestClient, field: str, value: object, accepted: bool
) -> None:
    response = client.post("/api/episodes", json={"env": "alfworld", "seed": 7, field: value})
    if accepted:
        assert response.status_code == 201, response.text
        assert response.json()["observation"] == start(client, **{field: int(value)})["observation"]  # type: ignore[call-overload]
    else:
        assert field in refused(response, 422)


def test_a_method_a_path_does_not_take_gets_405_naming_those_it_does(client: TestClient) -> None:
    response = client.put("/api/episodes")
    assert refused(response, 405) == "PUT is not allowed here: this path takes GET, POST"
    assert response.headers["allow"] == "GET, POST"
    assert client.delete("/api/episodes/1/steps").headers["allow"] == "POST"
    assert client.get("/").status_code == 200


def test_a_page_is_served_at_its_route_with_its_headers_not_at_its_file(client: TestClient) -> None:
    review = client.get("/review")
    assert review.status_code == 200 and "frame-ancestors 'none'" in review.headers["content-security-policy"]
    for file in ("/review.html", "/volunteer.html", "/index.html"):
        assert "/review" in refused(client.get(file), 404)
    assert client.get("/volunteer").status_code == 200 and client.get("/review.js").status_code == 200


def test_no_page_may_be_framed_elsewhere_and_no_answer_is_sniffed(client: TestClient) -> None:
    for page in ("/", "/volunteer", "/review"):
        policy = client.get(page).headers["content-security-policy"]
        assert "frame-ancestors 'none'" in policy and "script-src 'self'" in policy, page
    assert client.get("/docs").headers["content-security-policy"] == "frame-ancestors 'none'"
    for path in ("/", "/play.js", "/api/health", "/openapi.json", "/no-such-file", "/api/episodes/none"):
        assert client.get(path).headers["x-content-type-options"] == "nosniff", path


@pytest.fixture
def failing_server(tmp_path: Path) -> Iterator[str]:
    """The real app on a real uvicorn server, with one more route whose handler raises."""
    app: FastAPI = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'askloop.db'}"))

    def broken() -> None:
        raise RuntimeError("a bug")

    app.router.add_api_route("/api/broken", broken)
    app.router.routes.insert(0, app.router.routes.pop())  # before the pages' catch-all
    from askloop.backend.core.migrate import upgrade_database

    upgrade_database(f"sqlite:///{tmp_path / 'askloop.db'}")
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="critical"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert time.monotonic() < deadline, "the server did not start"
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=10)
    app.state.engine.dispose()


def test_a_500_closes_the_connection_and_the_next_request_succeeds(failing_server: str) -> None:
    with httpx.Client(base_url=failing_server, headers=RESEARCHER_HEADERS) as keep_alive:
        assert keep_alive.get("/api/health").status_code == 200
        for _ in range(3):
            response = keep_alive.get("/api/broken")
            assert refused(response, 500) == "internal error; the request was not applied"
            assert response.headers["connection"] == "close" and response.headers["x-content-type-options"] == "nosniff"
            assert keep_alive.get("/api/health").json() == {"status": "ok"}
            assert keep_alive.post("/api/episodes", json={"env": "alfworld", "seed": 1}).status_code == 201


SCHEMATHESIS_CONFIG = Path(__file__).parent / "schemathesis.toml"
# Bounded for CI's time (a few minutes): examples per operation, one worker, a fixed seed.
SCHEMATHESIS_OPTIONS = ["--checks", "all", "--max-examples", "5", "--seed", "20261215", "--workers", "1"]
SCHEMATHESIS_OPTIONS += [
    "--request-timeout",
    "30",
    "--no-color",
    "--header",
    f"Authorization: Bearer {RESEARCHER_TOKEN}",
]


@pytest.mark.slow
def test_schemathesis_finds_nothing_against_the_real_server(tmp_path: Path) -> None:
    """``schemathesis run --checks all`` against ``askloop serve``: no 5xx, no answer outside the document."""
    with running_server(f"sqlite:///{tmp_path / 'askloop.db'}") as base:
        command = [sys.executable, "-m", "schemathesis.cli", "--config-file", str(SCHEMATHESIS_CONFIG), "run"]
        command += [f"{base}/openapi.json", *SCHEMATHESIS_OPTIONS]
        run = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert httpx.get(f"{base}/api/health").json() == {"status": "ok"}
    summary = run.stdout[run.stdout.rfind("SUMMARY") :]
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]
    assert "passed" in summary and "failures" not in summary and "errors" not in summary, summary


def docs_example(document: dict[str, Any], operation: dict[str, Any]) -> Any:
    """The body /docs fills in for "Try it out": the first example of the body's schema, else of the schema it names."""
    schema = operation["requestBody"]["content"]["application/json"]["schema"]
    if "$ref" in schema:
        schema = document["components"]["schemas"][schema["$ref"].rpartition("/")[2]]
    assert schema.get("examples"), f"{operation['operationId']} has no example body"
    return schema["examples"][0]


def test_every_request_body_in_the_docs_has_an_example_the_server_accepts_as_it_stands(client: TestClient) -> None:
    """Each operation's example posted unchanged, with the researcher token authorised (as in /docs), to the ids of
    real things: an episode, a finished arm episode, a volunteer and an answer of theirs."""
    volunteer = join(client, "Ada")
    asked = start_with_volunteer(client)["id"]
    answer_questions(client, volunteer, asked, [lambda offered: "on the countertop 1"])
    answer_id = client.get("/api/review/answers", params={"volunteer": volunteer["anonymous_id"]}).json()[0]["id"]
    arm = RestEpisode(client, {"env": "arm", "task": "task1", "params": {"x": 1}, "seed": 3})
    assert rollout(make_agent("arm-expert"), arm).won
    ids = {
        "episode_id": start(client)["id"],
        "volunteer_id": volunteer["anonymous_id"],
        "answer_id": str(answer_id),
        "key_id": str(client.post("/api/keys", json={"name": "an evaluator"}).json()["id"]),
    }
    document = client.get("/openapi.json").json()
    posted = {}
    for path, operations in document["paths"].items():
        for method, operation in operations.items():
            if "requestBody" not in operation:
                continue
            replayed = path == "/api/review/episodes/{episode_id}/replay"
            url = path.format(**(ids | {"episode_id": arm.id} if replayed else ids))
            response = client.request(method, url, json=docs_example(document, operation))
            posted[f"{method.upper()} {path}"] = response.status_code
            if path == "/api/volunteers/observations":  # a volunteer's own secret, which no example can know
                assert refused(response, 401) == "unknown volunteer session: join again"
            else:
                assert 200 <= response.status_code < 300, f"{method} {path}: {response.text}"
    assert len(posted) == 13 and {"POST /api/episodes", "POST /api/runs"} <= set(posted), posted
