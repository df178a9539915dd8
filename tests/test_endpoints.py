"""Model endpoints the researcher registers: an evaluator's LLM human model, run agent and captioner name one, the
server calls no other address for them, and an endpoint's failure tells the evaluator nothing of the network."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from askloop.agents import llm_calls
from askloop.backend.services.endpoints import ENDPOINT_FAILURES, told
from tests.support.llm import FAST
from tests.support.openai_stub import ScriptedOpenAI, scripted_openai
from tests.support.serving import free_port
from tests.support.volunteers import serving
from tests.test_access import askloop
from tests.test_llm_data import ROOM

HUMAN_MODEL = {"env": "alfworld", "layout": ROOM, "seed": 0, "answerer": "llm_model"}


@pytest.fixture
def client(database_url: str) -> Iterator[TestClient]:
    with serving(database_url, run_concurrency=0) as test_client:  # runs stay queued
        yield test_client


@pytest.fixture
def human() -> Iterator[ScriptedOpenAI]:
    with scripted_openai() as state:
        yield state


def evaluator(client: TestClient) -> dict[str, str]:
    return {"Authorization": f"Bearer {client.post('/api/keys', json={'name': 'evaluator'}).json()['key']}"}


def register(client: TestClient, name: str, base_url: str, **fields: Any) -> dict[str, Any]:
    made = client.post("/api/endpoints", json={"name": name, "base_url": base_url, "model": "human-model", **fields})
    assert made.status_code == 201, made.text
    return made.json()


def test_the_server_and_the_command_line_import_the_openai_package_only_to_call_a_model() -> None:
    """It takes a third of a second to import: a process that calls no model (most commands, most test servers) never
    pays it."""
    imported = "import sys, askloop.backend.main, askloop.backend.cli; print('openai' in sys.modules)"
    checked = subprocess.run([sys.executable, "-c", imported], capture_output=True, text=True, check=True)
    assert checked.stdout == "False\n"


def test_endpoints_registered_by_the_researcher_are_listed_to_evaluators_without_addresses(client: TestClient) -> None:
    made = register(client, "local", "http://127.0.0.1:8001/v1", api_key_env="LOCAL_KEY")
    assert (made["name"], made["api_key_env"]) == ("local", "LOCAL_KEY") and made["created_at"]
    assert client.post("/api/endpoints", json={**made, "created_at": None}).status_code == 422
    again = client.post("/api/endpoints", json={"name": "local", "base_url": "http://h/v1", "model": "m"})
    assert again.status_code == 409 and "local" in again.json()["detail"]
    for bad in ({"base_url": "file:///etc/passwd"}, {"name": "two words"}, {"api_key_env": "not a variable"}):
        assert (
            client.post(
                "/api/endpoints", json={"name": "x", "base_url": "http://h/v1", "model": "m", **bad}
            ).status_code
            == 422
        )
    headers = evaluator(client)
    listed = client.get("/api/endpoints", headers=headers)
    assert listed.json() == [{"name": "local", "model": "human-model"}], "an evaluator is not told where it is"
    assert "127.0.0.1" not in listed.text and "LOCAL_KEY" not in listed.text
    assert (
        client.post(
            "/api/endpoints", json={"name": "mine", "base_url": "http://h/v1", "model": "m"}, headers=headers
        ).status_code
        == 403
    )
    assert client.delete("/api/endpoints/local", headers=headers).status_code == 403
    assert [row["name"] for row in client.get("/api/endpoints").json()] == ["local"]
    assert client.delete("/api/endpoints/local").json()["name"] == "local"
    assert client.delete("/api/endpoints/local").status_code == 404
    assert client.get("/api/endpoints").json() == []


def test_an_evaluators_llm_human_model_is_a_registered_endpoint_named(
    client: TestClient, human: ScriptedOpenAI
) -> None:
    headers = evaluator(client)
    direct = client.post(
        "/api/episodes",
        json={**HUMAN_MODEL, "answerer_llm": {"base_url": human.base_url, "model": "m"}},
        headers=headers,
    )
    assert direct.status_code == 403 and "answerer_llm.base_url" in direct.json()["detail"], direct.text
    unknown = client.post("/api/episodes", json={**HUMAN_MODEL, "answerer_llm": {"endpoint": "local"}}, headers=headers)
    assert unknown.status_code == 422 and "'local'" in unknown.json()["detail"], unknown.text

    register(client, "local", human.base_url)
    named = {**HUMAN_MODEL, "answerer_llm": {"endpoint": "local", "temperature": 0.5, **FAST}}
    created = client.post("/api/episodes", json=named, headers=headers)
    assert created.status_code == 201, created.text
    human.script("I mean mug 1.")
    asked = client.post(
        f"/api/episodes/{created.json()['id']}/steps", json={"text": "ask: Which mug?"}, headers=headers
    )
    assert (asked.json()["observation"], asked.json()["actor"]) == ("I mean mug 1.", "llm_model")
    sent = human.requests[-1]["body"]
    assert (sent["model"], sent["temperature"]) == ("human-model", 0.5)
    read = client.get(f"/api/episodes/{created.json()['id']}", headers=headers)
    assert read.json()["settings"]["answerer_llm"]["model"] == "human-model" and human.base_url not in read.text
    assert human.base_url in client.get(f"/api/episodes/{created.json()['id']}").text, "the researcher reads it"

    # The researcher still gives an address directly.
    researchers = client.post(
        "/api/episodes", json={**HUMAN_MODEL, "answerer_llm": {"base_url": human.base_url, "model": "m", **FAST}}
    )
    assert researchers.status_code == 201, researchers.text


def test_a_failing_endpoint_tells_the_evaluator_nothing_of_the_network(client: TestClient) -> None:
    closed = free_port()
    register(client, "down", f"http://127.0.0.1:{closed}/v1")
    headers = evaluator(client)
    named = {**HUMAN_MODEL, "answerer_llm": {"endpoint": "down", **FAST}}
    episode = client.post("/api/episodes", json=named, headers=headers).json()["id"]
    failed = client.post(f"/api/episodes/{episode}/steps", json={"text": "ask: Which mug?"}, headers=headers)
    assert failed.status_code == 502, failed.text
    detail = failed.json()["detail"]
    assert detail.startswith("the LLM human model's endpoint failed, so the turn was not stored"), detail
    for telling in (str(closed), "127.0.0.1", "Connection", "Error", "refused"):
        assert telling not in failed.text, failed.text


def test_a_runs_endpoint_failure_is_told_to_an_evaluator_without_how() -> None:
    assert set(ENDPOINT_FAILURES) == {llm_calls.LLMCallError.__name__} | {
        error.__name__ for error in (llm_calls.LLMRefusedError, llm_calls.LikelihoodUnsupportedError)
    }
    failure = "an episode failed: LLMCallError: http://10.0.0.7:5432/v1 failed 5 times; last: APIConnectionError"
    assert (
        told(failure)
        == "an episode failed: its model endpoint failed (the researcher can read why in the server's log)"
    )
    assert told("an episode failed: ValueError: no such room") == "an episode failed: ValueError: no such room"
    assert told(None) is None


def test_an_evaluators_run_names_its_agents_and_captioners_endpoints(client: TestClient) -> None:
    register(client, "agent-model", "http://127.0.0.1:8001/v1")
    headers = evaluator(client)
    run = {"env": "alfworld", "split": "id", "episodes": 1, "agent": {"name": "aba", "endpoint": "agent-model"}}
    started = client.post("/api/runs", json=run, headers=headers)
    assert started.status_code == 202, started.text
    agent = client.get(f"/api/runs/{started.json()['id']}", headers=headers).json()["agent"]
    assert agent["endpoint"]["model"] == "human-model" and "base_url" not in agent["endpoint"], "told where it is"
    agent = client.get(f"/api/runs/{started.json()['id']}").json()["agent"]
    assert agent["endpoint"]["base_url"] == "http://127.0.0.1:8001/v1", "the researcher is"
    direct = {**run, "agent": {"name": "aba", "base_url": "http://10.0.0.7:80/v1", "model": "m"}}
    assert client.post("/api/runs", json=direct, headers=headers).status_code == 403
    both = {**run, "agent": {"name": "aba", "endpoint": "agent-model", "model": "m"}}
    refused = client.post("/api/runs", json=both, headers=headers)
    assert refused.status_code == 422 and "not both" in refused.json()["detail"], refused.text

    open_run = {"env": "open", "tasks": ["Pack my bag."], "agent": {"name": "aba", "endpoint": "agent-model"}}
    captioned = {"captioner": {"base_url": "http://10.0.0.7:80/v1", "model": "vision"}}
    refused = client.post("/api/runs", json={**open_run, "agent": {**open_run["agent"], **captioned}}, headers=headers)
    assert refused.status_code == 403 and "agent.captioner.base_url" in refused.json()["detail"], refused.text
    captioned = {"captioner": {"endpoint": "agent-model"}}
    started = client.post("/api/runs", json={**open_run, "agent": {**open_run["agent"], **captioned}}, headers=headers)
    assert started.status_code == 202, started.text
    agent = client.get(f"/api/runs/{started.json()['id']}", headers=headers).json()["agent"]
    assert agent["captioner"]["endpoint"]["model"] == "human-model" and "base_url" not in agent["captioner"]["endpoint"]
    agent = client.get(f"/api/runs/{started.json()['id']}").json()["agent"]
    assert agent["captioner"]["endpoint"]["base_url"] == "http://127.0.0.1:8001/v1", agent


@pytest.mark.slow
def test_endpoints_added_listed_and_removed_from_the_command_line(tmp_path: Path) -> None:
    env = {**os.environ, "ASKLOOP_DATABASE_URL": f"sqlite:///{tmp_path / 'endpoints.db'}"}
    added = askloop("endpoints", "add", "local", "--base-url", "http://127.0.0.1:8001/v1", "--model", "m", env=env)
    assert added.returncode == 0 and "local" in added.stdout, added.stderr
    assert askloop("endpoints", "add", "local", "--base-url", "http://h/v1", "--model", "m", env=env).returncode == 2
    bad = askloop("endpoints", "add", "x", "--base-url", "ftp://h", "--model", "m", env=env)
    assert bad.returncode == 2 and "base_url" in bad.stderr
    assert "local\thttp://127.0.0.1:8001/v1\tm\tno key" in askloop("endpoints", "list", env=env).stdout
    assert askloop("endpoints", "remove", "local", env=env).returncode == 0
    assert askloop("endpoints", "remove", "local", env=env).returncode == 2
